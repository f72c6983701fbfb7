//! `pcm reference`: the model-based reference controller of Table 2 (no learning) — static IK of
//! the target through a model (the LSTM surrogate or the twin), then a few steps of Jacobian
//! feedback on the position the plant measures ([`pcm_env::reference`]). Prints the SPEC §8
//! metrics of the last plant episode and writes an MCAP log (`--log`, default
//! `reference.mcap`) with one `/train/metrics` record, position and episode summary per plant
//! episode.

use anyhow::Context;
use pcm_env::{reference_control, DynamicsSource, EnvConfig, ReferenceConfig, ReferenceResult};
use pcm_twin::{Twin, TwinConfig};
use serde::Serialize;
use std::path::PathBuf;

/// Arguments of `pcm reference`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Target position x,y,z in mm, e.g. `0,80,740` (the paper's Task 1).
    #[arg(long, allow_hyphen_values = true)]
    pub target: String,
    /// Run even if the target is not statically reachable by the plant's twin (by default such
    /// a target is refused, with the nearest reachable point and its distance).
    #[arg(long)]
    pub allow_unreachable: bool,
    /// The model the IK and the Jacobians run on: the directory of a trained LSTM surrogate,
    /// `twin` or `twin:PLANT.toml` (a twin model is used without its camera noise).
    #[arg(long, default_value = "twin")]
    pub model: String,
    /// The plant the episodes run on (and are measured on): `twin`, `twin:PLANT.toml`, or the
    /// directory of a trained LSTM surrogate.
    #[arg(long, default_value = "twin")]
    pub dynamics: String,
    /// Feedback steps K after the IK episode (overrides the config file).
    #[arg(long)]
    pub feedback: Option<usize>,
    /// Gain β of the feedback step (overrides the config file).
    #[arg(long)]
    pub gain: Option<f64>,
    /// Settings (TOML; every key optional, see `ReferenceConfig`).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Seed of the IK restarts and the plant's noise (overrides the config file).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Print one JSON summary instead of the table.
    #[arg(long)]
    pub json: bool,
    /// MCAP log of the run.
    #[arg(long, default_value = "reference.mcap")]
    pub log: PathBuf,
}

/// One point of the learning-curve-like record: the error after each plant episode.
#[derive(Debug, Serialize)]
struct CurvePoint {
    episode: usize,
    interaction_steps: usize,
    wall_s: f64,
    max_abs_error_mm: f64,
    euclidean_error_mm: f64,
}

/// The `--json` summary (the fields Table 2 reads, as `pcm pilco --json` prints them).
#[derive(Debug, Serialize)]
struct Summary<'a> {
    method: &'static str,
    model: String,
    dynamics: String,
    target_mm: [f64; 3],
    wall_s: f64,
    interaction_steps: usize,
    episodes: usize,
    model_episodes: usize,
    max_abs_error_mm: f64,
    euclidean_error_mm: f64,
    final_error_mm: [f64; 3],
    ik_pressures_kpa: [f64; 6],
    ik_model_error_mm: [f64; 3],
    config: &'a ReferenceConfig,
    curve: Vec<CurvePoint>,
}

/// The model as an arm: a surrogate as it is, a twin (or plant) without its sensor noise.
fn model_arm(name: &str) -> anyhow::Result<(pcm_env::AnyArm, String)> {
    let src = DynamicsSource::open(name, TwinConfig::default())
        .with_context(|| format!("--model {name:?}"))?;
    let arm = match &src {
        DynamicsSource::Twin(c) | DynamicsSource::Plant { config: c, .. } => {
            pcm_env::AnyArm::Twin(Twin::new(TwinConfig {
                noise_mm: 0.0,
                ..c.clone()
            })?)
        }
        DynamicsSource::Surrogate { .. } => src.arm()?,
    };
    Ok((arm, src.describe()))
}

fn write_log(
    path: &std::path::Path,
    r: &ReferenceResult,
    horizon: usize,
    source: pcm_log::PositionSource,
    meta: &[(&str, String)],
) -> anyhow::Result<()> {
    let mut opts = pcm_log::LoggerOptions::default().with_metadata("command", "reference");
    for (k, v) in meta {
        opts = opts.with_metadata(k, v.clone());
    }
    let mut log = pcm_log::Logger::create(path, opts)
        .with_context(|| format!("cannot create {}", path.display()))?;
    log.target(0, &pcm_log::TargetMsg::new(r.target))?;
    for e in &r.episodes {
        let t = pcm_log::secs_to_ns(e.wall_s);
        let p = e.pressures;
        log.metrics(
            t,
            "reference",
            e.episode as u64,
            &[
                ("interaction_steps", e.interaction_steps as f64),
                ("error_x_mm", e.error_mm[0]),
                ("error_y_mm", e.error_mm[1]),
                ("error_z_mm", e.error_mm[2]),
                ("max_abs_error_mm", e.max_abs_error_mm),
                ("euclidean_error_mm", e.euclidean_error_mm),
                ("u11_kpa", p[0]),
                ("u12_kpa", p[1]),
                ("u13_kpa", p[2]),
                ("u21_kpa", p[3]),
                ("u22_kpa", p[4]),
                ("u23_kpa", p[5]),
            ],
        )?;
        log.position(t, &pcm_log::PositionMsg::new(e.position, source))?;
        log.episode(
            t,
            &pcm_log::EpisodeMsg {
                episode: e.episode as u64,
                task: None,
                steps: horizon as u64,
                ret: e.ret,
                final_distance_mm: Some(e.euclidean_error_mm),
                final_error_mm: Some(e.error_mm),
            },
        )?;
    }
    log.finish()?;
    Ok(())
}

/// Run the subcommand.
pub fn run(args: Args) -> anyhow::Result<()> {
    let target = super::adapt::parse_target(&args.target)?;
    let mut cfg: ReferenceConfig = crate::config::load_or_default(args.config.as_deref())?;
    if let Some(k) = args.feedback {
        cfg.feedback_steps = k;
    }
    if let Some(g) = args.gain {
        cfg.gain = g;
    }
    if let Some(s) = args.seed {
        cfg.seed = s;
    }
    cfg.validate()?;
    let plant_src = DynamicsSource::open(&args.dynamics, TwinConfig::default())
        .with_context(|| format!("--dynamics {:?}", args.dynamics))?;
    super::check_target(&target, plant_src.workspace(), args.allow_unreachable)?;
    let (model, model_name) = model_arm(&args.model)?;
    let plant = plant_src.arm()?;
    let env_cfg = EnvConfig::default();
    let r = reference_control(model, plant, env_cfg, target, &cfg)?;
    let source = if plant_src.surrogate_dir().is_some() {
        pcm_log::PositionSource::Surrogate
    } else {
        pcm_log::PositionSource::Twin
    };
    write_log(
        &args.log,
        &r,
        env_cfg.horizon,
        source,
        &[
            ("model", model_name.clone()),
            ("dynamics", plant_src.describe()),
            ("config", serde_json::to_string(&cfg)?),
        ],
    )?;
    if args.json {
        let s = Summary {
            method: "reference",
            model: model_name,
            dynamics: plant_src.describe(),
            target_mm: target,
            wall_s: r.wall_s,
            interaction_steps: r.interaction_steps,
            episodes: r.episodes.len(),
            model_episodes: r.model_episodes,
            max_abs_error_mm: r.max_abs_error_mm,
            euclidean_error_mm: r.euclidean_error_mm,
            final_error_mm: r.final_error_mm,
            ik_pressures_kpa: r.ik_pressures,
            ik_model_error_mm: r.ik_model_error_mm,
            config: &cfg,
            curve: r
                .episodes
                .iter()
                .map(|e| CurvePoint {
                    episode: e.episode,
                    interaction_steps: e.interaction_steps,
                    wall_s: e.wall_s,
                    max_abs_error_mm: e.max_abs_error_mm,
                    euclidean_error_mm: e.euclidean_error_mm,
                })
                .collect(),
        };
        println!("{}", serde_json::to_string_pretty(&s)?);
        return Ok(());
    }
    println!(
        "reference controller for target ({}, {}, {}) mm: IK through {model_name}, {} feedback steps on {}",
        target[0],
        target[1],
        target[2],
        cfg.feedback_steps,
        plant_src.describe()
    );
    let ik = r.ik_model_error_mm;
    println!(
        "IK on the model: residual ({:.3}, {:.3}, {:.3}) mm after {} model episodes",
        ik[0], ik[1], ik[2], r.model_episodes
    );
    println!("episode  steps    err x    err y    err z  max|err|  ‖err‖  (mm)");
    for e in &r.episodes {
        println!(
            "{:7} {:6} {:8.2} {:8.2} {:8.2} {:8.2} {:7.2}",
            e.episode,
            e.interaction_steps,
            e.error_mm[0],
            e.error_mm[1],
            e.error_mm[2],
            e.max_abs_error_mm,
            e.euclidean_error_mm
        );
    }
    let e = r.final_error_mm;
    println!(
        "final error:        ({:.2}, {:.2}, {:.2}) mm",
        e[0], e[1], e[2]
    );
    println!("max abs error:      {:.2} mm", r.max_abs_error_mm);
    println!("euclidean error:    {:.2} mm", r.euclidean_error_mm);
    println!(
        "plant time:         {} episodes, {} steps",
        r.episodes.len(),
        r.interaction_steps
    );
    println!("wall time:          {:.2} s", r.wall_s);
    Ok(())
}
