//! `pcm babble`: motor babbling on the twin (or on a plant, `--twin FILE.toml`) → a CSV dataset
//! and its MCAP log (SPEC §4): step one of the lab workflow W1 (SPEC §13), babbling on the plant.
//!
//! The log also carries the arm's Foxglove scene (`/scene`, `/tf`): the twin's noise-free shape
//! and the measured tip's trail, downsampled to every [`SCENE_EVERY`]-th sample (5 s of
//! babbling). A scene frame is about 11 kB of JSON against about 300 B for a sample's command and
//! position, so every 50th keeps the scene to roughly two thirds of the samples' bytes (every
//! 10th would triple the log); each frame's trail holds the 50 measured tips since the previous
//! frame, so the trails together still draw the whole babbling path.

use crate::config;
use anyhow::{bail, Context};
use pcm_log::{secs_to_ns, CommandMsg, Logger, LoggerOptions, PositionMsg, PositionSource};
use pcm_twin::babble::{self, BabbleConfig, Coverage};
use pcm_twin::{Twin, TwinConfig};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Arguments of `pcm babble`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Output dataset (CSV: t,u11,u12,u13,u21,u22,u23,x,y,z). Written atomically.
    #[arg(long, value_name = "FILE.csv")]
    pub out: PathBuf,
    /// Number of samples (control periods) [default: 21000, the paper's size].
    #[arg(long, value_name = "N", allow_hyphen_values = true)]
    pub samples: Option<i64>,
    /// Seed of the babbling sequence and the camera noise.
    #[arg(long, value_name = "S")]
    pub seed: Option<u64>,
    /// MCAP log of the run [default: the output path with extension .mcap].
    #[arg(long, value_name = "FILE.mcap")]
    pub log: Option<PathBuf>,
    /// The plant to babble on: a TOML file of the twin's fields (e.g. arms/stiff.toml) [default:
    /// the default twin, or the config file's `[twin]` table; giving both is an error].
    #[arg(long, value_name = "FILE.toml")]
    pub twin: Option<PathBuf>,
    /// TOML file with `[twin]` and `[babble]` tables (and `seed`); flags override it.
    #[arg(long, value_name = "FILE.toml")]
    pub config: Option<PathBuf>,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
}

/// The configuration file of `pcm babble`.
#[derive(Debug, Default, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BabbleFile {
    /// Seed of the babbling sequence and the camera noise.
    pub seed: u64,
    /// The twin's parameters.
    pub twin: TwinConfig,
    /// The babbling parameters.
    pub babble: BabbleConfig,
}

#[derive(Debug, Serialize)]
struct Summary<'a> {
    out: &'a Path,
    log: &'a Path,
    samples: usize,
    seed: u64,
    duration_s: f64,
    coverage: Coverage,
}

/// Run `pcm babble`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let mut file: BabbleFile = config::load_or_default(args.config.as_deref())?;
    if let Some(n) = args.samples {
        if n < 1 {
            bail!("--samples must be a positive number of samples, got {n}");
        }
        file.babble.samples = n as usize;
    }
    if let Some(seed) = args.seed {
        file.seed = seed;
    }
    if let Some(plant) = &args.twin {
        if file.twin != TwinConfig::default() {
            bail!(
                "--twin {} and the config file's [twin] table both describe the plant: give one",
                plant.display()
            );
        }
        file.twin = TwinConfig::load(plant)?;
    }
    file.babble.validate()?;
    let mut twin = ShapeTap::new(Twin::new(file.twin.clone())?);
    let shape_cell = twin.shape.clone();
    crate::paths::check_output_path(&args.out, "dataset")?;
    let log_path = args
        .log
        .clone()
        .unwrap_or_else(|| args.out.with_extension("mcap"));
    crate::paths::check_output_path(&log_path, "log")?;
    if log_path == args.out {
        bail!(
            "the log and the dataset would both be {}",
            args.out.display()
        );
    }

    let opts = LoggerOptions::default()
        .with_metadata("command", "babble")
        .with_metadata("seed", file.seed.to_string())
        .with_metadata("config", toml::to_string(&file).unwrap_or_default());
    let mut log = Logger::create(&log_path, opts)
        .with_context(|| format!("cannot create log {}", log_path.display()))?;
    let stop = pcm_signal::install()?;
    let bar = crate::progress::bar(file.babble.samples as u64, "babbling");
    let mut log_err = None;
    let mut trail = pcm_log::Trail::default();
    let ds = babble::babble(&mut twin, &file.babble, file.seed, |s| {
        let t = secs_to_ns(s.t);
        trail.push(s.x);
        let r = log
            .command(t, &CommandMsg::unfiltered(s.u))
            .and_then(|_| log.position(t, &PositionMsg::new(s.x, PositionSource::Twin)))
            .and_then(|_| match lock(&shape_cell).take() {
                // The shape of the state `s.x` was measured in (recorded every SCENE_EVERY-th).
                Some(shape) => super::scene::log_shape(
                    &mut log,
                    t,
                    &shape,
                    None,
                    &trail,
                    super::scene::TWIN_STATE,
                    super::scene::MEASURED_TIP,
                ),
                None => Ok(()),
            });
        if let Err(e) = r {
            log_err.get_or_insert(e);
        }
        bar.inc(1);
    })?;
    bar.finish_and_clear();
    if let Some(e) = log_err {
        return Err(e).context("writing the babbling log");
    }
    if stop.load(std::sync::atomic::Ordering::Relaxed) {
        log.finish()?;
        bail!(
            "interrupted: no dataset written (the log {} holds what ran)",
            log_path.display()
        );
    }
    ds.write_csv(&args.out)?;
    log.finish()?;

    let summary = Summary {
        out: &args.out,
        log: &log_path,
        samples: ds.len(),
        seed: file.seed,
        duration_s: ds.len() as f64 * file.twin.dt_s,
        coverage: babble::coverage(&ds),
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        print_summary(&summary);
    }
    Ok(())
}

/// Babbling samples per scene frame in the log (5 s at the default 0.1 s period; the trail
/// length, [`pcm_log::foxglove::DEFAULT_TRAIL_LEN`], is the same).
pub const SCENE_EVERY: u64 = 50;

/// The twin, recording its shape at every [`SCENE_EVERY`]-th state (the reset is state 0) for
/// the scene; otherwise it is the twin unchanged.
struct ShapeTap {
    twin: Twin,
    states: u64,
    shape: std::sync::Arc<std::sync::Mutex<Option<pcm_twin::ArmShape>>>,
}

/// The shape slot, also after a panic elsewhere (it only ever holds a finished value).
fn lock<T>(m: &std::sync::Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl ShapeTap {
    fn new(twin: Twin) -> Self {
        ShapeTap {
            twin,
            states: 0,
            shape: Default::default(),
        }
    }

    fn record(&mut self) {
        if self.states.is_multiple_of(SCENE_EVERY) {
            *lock(&self.shape) = Some(self.twin.shape(super::scene::SCENE_POINTS));
        }
    }
}

impl pcm_core::Dynamics for ShapeTap {
    fn dt(&self) -> f64 {
        self.twin.dt()
    }
    fn p_max(&self) -> f64 {
        self.twin.p_max()
    }
    fn reset(
        &mut self,
        pressures: &pcm_core::Pressures,
        seed: u64,
    ) -> Result<pcm_core::Position, pcm_core::DynamicsError> {
        let x = self.twin.reset(pressures, seed)?;
        self.states = 0;
        self.record();
        Ok(x)
    }
    fn step(
        &mut self,
        command: &pcm_core::Pressures,
    ) -> Result<pcm_core::Position, pcm_core::DynamicsError> {
        let x = self.twin.step(command)?;
        self.states += 1;
        self.record();
        Ok(x)
    }
}

fn print_summary(s: &Summary) {
    let c = &s.coverage;
    println!(
        "wrote {} samples ({:.0} s of babbling, seed {}) to {}",
        s.samples,
        s.duration_s,
        s.seed,
        s.out.display()
    );
    println!("log: {}", s.log.display());
    println!("coverage (mm):   min       max");
    for (a, name) in ["x", "y", "z"].iter().enumerate() {
        println!("  {name}        {:>8.1}  {:>8.1}", c.min[a], c.max[a]);
    }
    println!(
        "task box visited: {:.1} % of its 10×10×10 cells (x, y ∈ [−200, 200], z ∈ [630, 830] mm)",
        100.0 * c.box_share
    );
}
