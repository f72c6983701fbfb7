//! `pcm run-hw control` (episodes of a policy on the arm) and `pcm run-hw finetune`.

use super::session::{configure_and_arm, finish, open};
use super::Common;
use crate::cmd::scene::SceneWatched;
use anyhow::{bail, Context};
use pcm_env::{EnvConfig, ReachEnv, Task};
use pcm_hw::watched::Watched;
use pcm_log::{EpisodeMsg, TargetMsg};
use std::path::PathBuf;
use std::time::Duration;

/// Parse `x,y,z` (mm).
pub fn parse_target(s: &str) -> Result<[f64; 3], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|t| t.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| format!("target {s:?}: {e}; expected x,y,z in mm"))?;
    match v[..] {
        [x, y, z] if v.iter().all(|c| c.is_finite()) => Ok([x, y, z]),
        _ => Err(format!(
            "target {s:?}: expected three finite numbers x,y,z in mm"
        )),
    }
}

/// Arguments of `pcm run-hw control`.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    common: Common,
    /// Policy directory or file (from `pcm meta-train` or `pcm adapt`).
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
    /// Number of episodes.
    #[arg(long, default_value_t = 1)]
    episodes: u64,
}

/// The environment settings a policy was trained with (its metadata's `config.env`), or the
/// defaults with the observation mode its input size implies.
pub fn env_config(meta: &pcm_maml::checkpoint::PolicyMeta) -> anyhow::Result<EnvConfig> {
    if let Some(env) = meta.config.get("env") {
        if let Ok(c) = serde_json::from_value::<EnvConfig>(env.clone()) {
            return Ok(c);
        }
    }
    let obs_mode = match meta.arch.obs_dim {
        6 => pcm_env::ObsMode::Pressures,
        9 => pcm_env::ObsMode::PressuresPosition,
        12 => pcm_env::ObsMode::Goal,
        n => bail!("policy expects {n} observations; pcm environments give 6, 9 or 12"),
    };
    Ok(EnvConfig {
        obs_mode,
        ..EnvConfig::default()
    })
}

/// Run `pcm run-hw control`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let twin = match &args.twin {
        Some(p) => pcm_twin::TwinConfig::load(p)?,
        None => pcm_twin::TwinConfig::default(),
    };
    crate::cmd::check_target(&args.target, &twin, args.allow_unreachable)?;
    let (pol, meta) = pcm_maml::checkpoint::load(&args.policy)
        .with_context(|| format!("loading the policy {}", args.policy.display()))?;
    let env_cfg = env_config(&meta)?;
    let (_cfg, mut dev, path) = open(&args.common, "control")?;
    configure_and_arm(&mut dev, Duration::from_secs(2))?;
    let t = dev.t_ns();
    if let Some(log) = dev.logger() {
        log.target(t, &TargetMsg::new(args.target))?;
    }
    // The keeper vents the arm if this loop stalls between two steps. The log gets the arm's
    // scene: the twin's static shape for the applied set-points, the measured tip, the target.
    let arm = SceneWatched::new(Watched::new(dev)?, twin, args.target);
    let mut env = ReachEnv::new(arm, env_cfg, Task::new(args.target))?;
    let mut summaries = Vec::new();
    let mut failure = None;
    'episodes: for ep in 0..args.episodes {
        let (mut obs, _) = match env.reset(None, None) {
            Ok(r) => r,
            Err(e) => {
                failure = Some(format!("reset of episode {ep}: {e}"));
                break;
            }
        };
        let mut ret = 0.0;
        let mut last = None;
        for _ in 0..env_cfg.horizon {
            let o: Vec<f32> = obs.as_slice().iter().map(|v| *v as f32).collect();
            let fwd = pol.forward(&o, 1)?;
            let action: Vec<f64> = fwd.mu.iter().map(|v| f64::from(*v)).collect();
            match env.step(&action) {
                Ok(step) => {
                    ret += step.reward;
                    obs = step.obs;
                    last = Some(step.info);
                }
                Err(e) => {
                    failure = Some(format!("episode {ep}: {e}"));
                    break 'episodes;
                }
            }
        }
        if let Some(info) = last {
            let err = [
                info.position[0] - args.target[0],
                info.position[1] - args.target[1],
                info.position[2] - args.target[2],
            ];
            let dist = (err[0] * err[0] + err[1] * err[1] + err[2] * err[2]).sqrt();
            let msg = EpisodeMsg {
                episode: ep,
                task: None,
                steps: env_cfg.horizon as u64,
                ret,
                final_distance_mm: Some(dist),
                final_error_mm: Some(err),
            };
            env.dynamics().with(|d| {
                let t = d.t_ns();
                d.logger().map(|log| log.episode(t, &msg)).transpose()
            })?;
            summaries.push(serde_json::json!({"episode": ep, "return": ret, "final_error_mm": err, "final_distance_mm": dist}));
        }
    }
    let dev = env
        .into_dynamics()
        .into_watched()
        .into_inner()
        .context("the device handle was shared")?;
    finish(dev)?;
    if args.common.json {
        println!(
            "{}",
            serde_json::json!({"target": args.target, "episodes": summaries, "log": path, "stopped": failure})
        );
    } else {
        for s in &summaries {
            println!("{s}");
        }
        println!("log: {}", path.display());
    }
    if let Some(f) = failure {
        bail!("{f}");
    }
    Ok(())
}
