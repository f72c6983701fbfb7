//! `pcm run-hw babble`: motor babbling on the arm, inside the safety limits. The CSV it writes
//! (`t,u11,..,u23,x,y,z`, with the set-points actually sent after the safety filter) and its MCAP
//! log are a training set for `pcm train-dynamics` as they are.

use super::session::{configure_and_arm, finish, open};
use super::Common;
use anyhow::Context;
use pcm_core::{Dynamics, DynamicsError, Position, Pressures};
use pcm_hw::device::Device;
use pcm_twin::babble::{babble, BabbleConfig};
use std::path::PathBuf;
use std::time::Duration;

/// Arguments of `pcm run-hw babble`.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    common: Common,
    /// Output dataset (CSV). Written atomically.
    #[arg(long, value_name = "FILE.csv", default_value = "hw-babble.csv")]
    out: PathBuf,
    /// Number of samples (control periods).
    #[arg(long, value_name = "N", default_value_t = 2000)]
    samples: usize,
    /// Seed of the babbling sequence.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

/// The device as the babbler sees it, remembering the set-points actually sent.
struct Recording<'a> {
    dev: &'a mut Device,
    applied: Vec<Pressures>,
}

impl Dynamics for Recording<'_> {
    fn dt(&self) -> f64 {
        self.dev.dt()
    }
    fn p_max(&self) -> f64 {
        // Babble inside the tightest channel limit, so the filter rarely has to clamp.
        self.dev
            .config()
            .limits
            .max_kpa
            .iter()
            .fold(f64::INFINITY, |a, b| a.min(*b))
    }
    fn reset(&mut self, pressures: &Pressures, seed: u64) -> Result<Position, DynamicsError> {
        self.dev.reset(pressures, seed)
    }
    fn step(&mut self, command: &Pressures) -> Result<Position, DynamicsError> {
        let pos = self.dev.step(command)?;
        let applied = self.dev.last_report().map_or(*command, |r| r.applied);
        self.applied.push(applied);
        Ok(pos)
    }
}

/// Run `pcm run-hw babble`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let (cfg, mut dev, path) = open(&args.common, "babble")?;
    configure_and_arm(&mut dev, Duration::from_secs(2))?;
    let bcfg = BabbleConfig {
        samples: args.samples,
        ..BabbleConfig::default()
    };
    let mut rec = Recording {
        dev: &mut dev,
        applied: Vec::new(),
    };
    let result = babble(&mut rec, &bcfg, args.seed, |_| {});
    let applied = std::mem::take(&mut rec.applied);
    let state = dev.state().clone();
    finish(dev)?;
    let mut ds =
        result.with_context(|| format!("babbling stopped (safety state {})", state.name()))?;
    // Row i holds the command of step i; replace the request by what the filter sent.
    for (u, a) in ds.u.iter_mut().zip(&applied) {
        *u = *a;
    }
    ds.write_csv(&args.out)
        .with_context(|| format!("writing {}", args.out.display()))?;
    if args.common.json {
        println!(
            "{}",
            serde_json::json!({"out": args.out, "log": path, "samples": ds.len(), "seed": args.seed, "dt_s": cfg.dt_s()})
        );
    } else {
        println!(
            "{} samples → {} (log {})",
            ds.len(),
            args.out.display(),
            path.display()
        );
    }
    Ok(())
}
