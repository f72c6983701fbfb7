//! `pcm run-hw finetune`: REINFORCE adaptation of a policy on hardware episodes (the paper's
//! sim-to-real step, section 5). One physical arm runs the trajectories one after another; each
//! update pools them into one batch and takes the same update as `pcm adapt`
//! ([`pcm_maml::Adapter`]: returns, linear baseline, advantages, Adam, the exploration schedule),
//! with the settings of `--adapt FILE.toml` (`AdaptConfig`) or its defaults.

use super::control::{env_config, parse_target};
use super::session::{configure_and_arm, open};
use super::Common;
use crate::cmd::scene::SceneWatched;
use anyhow::{bail, Context};
use pcm_env::ParBatch;
use pcm_env::{Task, VecEnv};
use pcm_hw::watched::Watched;
use pcm_log::{EpisodeMsg, TargetMsg};
use pcm_maml::rollout::{derive_seed, rollout, ActionMode, Rollout};
use pcm_maml::{AdaptConfig, Adapter};
use std::path::PathBuf;
use std::time::Duration;

/// Arguments of `pcm run-hw finetune`.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    common: Common,
    /// Policy directory or file to start from.
    #[arg(long, value_name = "DIR")]
    policy: PathBuf,
    /// Target position x,y,z in mm.
    #[arg(long, value_name = "X,Y,Z", value_parser = parse_target, allow_hyphen_values = true)]
    target: [f64; 3],
    /// Run even if the target is not statically reachable by the twin (by default such a target
    /// is refused before the arm is touched, with the nearest reachable point and its distance).
    #[arg(long)]
    allow_unreachable: bool,
    /// The plant that models this arm, for judging reachability: a TOML file of the twin's
    /// fields (e.g. arms/stiff.toml) [default: the default twin].
    #[arg(long, value_name = "FILE.toml")]
    twin: Option<PathBuf>,
    /// Directory for the fine-tuned policy.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Adaptation settings (TOML, the fields of `AdaptConfig`, as `pcm adapt --config`)
    /// [default: `AdaptConfig`'s defaults with 10 updates].
    #[arg(long, value_name = "FILE.toml")]
    adapt: Option<PathBuf>,
    /// Number of updates (overrides `--adapt`).
    #[arg(long)]
    updates: Option<usize>,
    /// Trajectories per update, run one after another on the arm (overrides `--adapt`).
    #[arg(long)]
    trajectories: Option<usize>,
    /// SGD step α of the first `sgd_first` updates or of `optimizer = "sgd"` (overrides
    /// `--adapt`).
    #[arg(long)]
    alpha: Option<f64>,
    /// Seed of the exploration noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

/// Run `pcm run-hw finetune`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let twin = match &args.twin {
        Some(p) => pcm_twin::TwinConfig::load(p)?,
        None => pcm_twin::TwinConfig::default(),
    };
    crate::cmd::check_target(&args.target, &twin, args.allow_unreachable)?;
    let mut cfg: AdaptConfig = match &args.adapt {
        Some(p) => crate::config::load_toml(p)?,
        None => AdaptConfig {
            updates: 10,
            ..AdaptConfig::default()
        },
    };
    if let Some(u) = args.updates {
        cfg.updates = u;
    }
    if let Some(n) = args.trajectories {
        cfg.trajectories = n;
    }
    if let Some(a) = args.alpha {
        cfg.alpha = a;
    }
    cfg.seed = args.seed;
    cfg.validate()?;
    if cfg.trajectories < 2 {
        bail!(
            "--trajectories must be at least 2 (the baseline needs them), got {}",
            cfg.trajectories
        );
    }
    let (mut pol, meta) = pcm_maml::checkpoint::load(&args.policy)
        .with_context(|| format!("loading the policy {}", args.policy.display()))?;
    let env_cfg = env_config(&meta)?;
    let (_cfg, mut dev, path) = open(&args.common, "finetune")?;
    configure_and_arm(&mut dev, Duration::from_secs(2))?;
    let t = dev.t_ns();
    if let Some(log) = dev.logger() {
        log.target(t, &TargetMsg::new(args.target))?;
    }
    // The log gets the arm's scene: the twin's static shape for the applied set-points, the
    // measured tip, the target.
    let arms = ParBatch {
        arms: vec![SceneWatched::new(Watched::new(dev)?, twin, args.target)],
    };
    let mut env = VecEnv::new(arms, env_cfg, &[Task::new(args.target)])?;
    let dev_log =
        |env: &VecEnv<ParBatch<SceneWatched>>,
         f: &mut dyn FnMut(&mut pcm_log::Logger, u64) -> Result<(), pcm_log::LogError>| {
            env.dynamics().arms[0].with(|d| {
                let t = d.t_ns();
                d.logger().map(|l| f(l, t)).transpose()
            })
        };
    let mut adapter = Adapter::new(&cfg, &mut pol)?;
    let mut history = Vec::new();
    let mut failure = None;
    for u in 0..=cfg.updates {
        let mut parts = Vec::with_capacity(cfg.trajectories);
        for k in 0..cfg.trajectories {
            let noise = derive_seed(args.seed, &[u as u64, k as u64]);
            match rollout(&mut env, &pol, noise, ActionMode::Sample(noise)) {
                Ok(r) => parts.push(r),
                Err(e) => {
                    failure = Some(format!("update {u}, trajectory {k}: {e}"));
                    break;
                }
            }
        }
        if failure.is_some() {
            break;
        }
        let eval = match rollout(&mut env, &pol, args.seed, ActionMode::Mean) {
            Ok(r) => r,
            Err(e) => {
                failure = Some(format!("evaluation after update {u}: {e}"));
                break;
            }
        };
        let Some(batch) = Rollout::concat(&parts) else {
            break;
        };
        let err = eval.final_error(0);
        let dist = err.iter().map(|e| e * e).sum::<f64>().sqrt();
        let sampled = batch.mean_return();
        let msg = EpisodeMsg {
            episode: u as u64,
            task: None,
            steps: env_cfg.horizon as u64,
            ret: eval.mean_return(),
            final_distance_mm: Some(dist),
            final_error_mm: Some(err),
        };
        dev_log(&env, &mut |l, t| {
            l.episode(t, &msg)?;
            l.metrics(
                t,
                "run-hw finetune",
                u as u64,
                &[("sampled_return", sampled), ("final_distance_mm", dist)],
            )
        })?;
        if !args.common.json {
            println!("update {u:>3}: sampled return {sampled:.4}, final error {err:.2?} mm ({dist:.2} mm)");
        }
        history.push(serde_json::json!({"update": u, "sampled_return": sampled, "final_error_mm": err, "final_distance_mm": dist}));
        if u == cfg.updates {
            break;
        }
        if !adapter.update(&mut pol, &batch)? {
            eprintln!("update {u}: non-finite loss or gradient, step skipped");
        }
    }
    let log = env.dynamics().arms[0].with(|d| {
        d.disarm();
        d.take_logger()
    });
    drop(env);
    if let Some(mut l) = log {
        l.finish()?;
    }
    if let Some(f) = failure {
        bail!("fine-tuning stopped, nothing saved: {f}");
    }
    let out_meta = pcm_maml::checkpoint::PolicyMeta::new(
        pol.arch().clone(),
        0,
        args.seed,
        serde_json::json!({
            "finetuned_on": "hardware",
            "from": args.policy,
            "target_mm": args.target,
            "adapt": cfg,
            "env": env_cfg,
        }),
    );
    pcm_maml::checkpoint::save(&args.out, &pol, &out_meta)?;
    if args.common.json {
        println!(
            "{}",
            serde_json::json!({"out": args.out, "log": path, "updates": history})
        );
    } else {
        println!(
            "fine-tuned policy → {} (log {})",
            args.out.display(),
            path.display()
        );
    }
    Ok(())
}
