//! `pcm run-hw finetune`: fine-tuning a policy on the real arm (the paper's sim-to-real step,
//! section 5), by one of the procedures of [`pcm_maml::plant`]:
//!
//! - `target-shift` (the default): plant evaluations move the target the policy is adapted to
//!   on the surrogate (`--surrogate DIR`); each round costs `eval_episodes` arm episodes
//!   (default 1) and one adaptation on the surrogate, between episodes. Every round is
//!   checkpointed into `--out` (the best policy, the policy to continue from and
//!   `finetune-state.json`), and `--resume` continues an interrupted run from there.
//! - `reinforce`: the adaptation update on arm episodes run one after another, pooled into a
//!   batch per update ([`pcm_maml::Adapter`]: returns, linear baseline, advantages, Adam, the
//!   exploration schedule, converge and stay).
//!
//! Every episode goes through the safety supervisor ([`pcm_hw::device::Device`]) and into the
//! MCAP log (`/episode`, the arm's scene), every update or refit round into `/train/metrics`.

use super::control::{env_config, parse_target};
use super::session::{configure_and_arm, open};
use super::Common;
use crate::cmd::scene::SceneWatched;
use anyhow::{bail, Context};
use pcm_env::{DynamicsSource, ParBatch, Task, VecEnv};
use pcm_hw::watched::Watched;
use pcm_log::{EpisodeMsg, TargetMsg};
use pcm_maml::checkpoint::PolicyMeta;
use pcm_maml::plant::{self, max_abs, FinetuneConfig, Method, TargetShift};
use pcm_maml::rollout::{derive_seed, rollout, ActionMode, Rollout};
use pcm_maml::{Adapter, GaussianMlp, MamlError, Verdict};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// The fine-tuning procedure on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum MethodArg {
    /// Plant evaluations correct the target of adaptation on the surrogate (needs --surrogate).
    TargetShift,
    /// REINFORCE updates on arm episodes.
    Reinforce,
}

/// Arguments of `pcm run-hw finetune`.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    common: Common,
    /// Policy directory or file to start from (for target-shift: adapted on the surrogate to
    /// the target, as `pcm adapt --save` writes it).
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
    /// Directory for the fine-tuned policy (the best the arm's evaluations saw), and for the
    /// checkpoint that `--resume` continues from.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// The procedure [default: from --finetune, whose default is target-shift].
    #[arg(long, value_enum)]
    method: Option<MethodArg>,
    /// The model the policy was adapted on, which target-shift adapts on again: a surrogate
    /// directory, or `twin` (the --twin plant, else the default twin) or `twin:FILE.toml`.
    #[arg(long, value_name = "DIR")]
    surrogate: Option<PathBuf>,
    /// Fine-tuning settings (TOML, the fields of `FinetuneConfig`: method, episodes,
    /// stop_error_mm, gain, eval_episodes, patience, and the tables `[reinforce]` and `[surrogate]`
    /// of `AdaptConfig` fields).
    #[arg(long = "finetune", value_name = "FILE.toml")]
    finetune_config: Option<PathBuf>,
    /// Adaptation settings of the reinforce method (TOML, the fields of `AdaptConfig`, as
    /// `pcm adapt --config`; replaces the `[reinforce]` table of --finetune).
    #[arg(long, value_name = "FILE.toml")]
    adapt: Option<PathBuf>,
    /// Most arm episodes to spend, evaluations included (overrides --finetune).
    #[arg(long)]
    episodes: Option<usize>,
    /// Stop once an evaluation's max-abs error is at most this, mm (overrides --finetune).
    #[arg(long, value_name = "MM")]
    stop_error_mm: Option<f64>,
    /// reinforce: number of updates (overrides --adapt / --finetune).
    #[arg(long)]
    updates: Option<usize>,
    /// reinforce: trajectories per update, run one after another on the arm.
    #[arg(long)]
    trajectories: Option<usize>,
    /// reinforce: SGD step α of the first `sgd_first` updates or of `optimizer = "sgd"`.
    #[arg(long)]
    alpha: Option<f64>,
    /// Continue the interrupted target-shift run checkpointed in --out, with its settings
    /// (--episodes and --stop-error-mm may extend them).
    #[arg(long)]
    resume: bool,
    /// Seed of the exploration noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

/// The checkpoint of a target-shift run, `OUT/finetune-state.json` (the best policy is OUT
/// itself, the policy to continue from `OUT/current`).
#[derive(Debug, Serialize, Deserialize)]
struct State {
    /// The settings the run started with (a resumed run keeps them).
    config: FinetuneConfig,
    /// The policy the run started from.
    from: PathBuf,
    /// The surrogate it refines against.
    surrogate: PathBuf,
    /// The procedure's state after the last completed round.
    target_shift: TargetShift,
}

const STATE_FILE: &str = "finetune-state.json";

fn settings(args: &Args) -> anyhow::Result<FinetuneConfig> {
    let mut cfg: FinetuneConfig = crate::config::load_or_default(args.finetune_config.as_deref())?;
    if args.finetune_config.is_none() {
        // Without a file: the arm's default budget for reinforce is its old 10 updates.
        cfg.reinforce.updates = 10;
    }
    if let Some(p) = &args.adapt {
        cfg.reinforce = crate::config::load_toml(p)?;
    }
    match args.method {
        Some(MethodArg::TargetShift) => cfg.method = Method::TargetShift,
        Some(MethodArg::Reinforce) => cfg.method = Method::Reinforce,
        None => {}
    }
    if let Some(n) = args.episodes {
        cfg.episodes = n;
    }
    if let Some(e) = args.stop_error_mm {
        cfg.stop_error_mm = e;
        cfg.reinforce.stop_error_mm = e;
    }
    if let Some(u) = args.updates {
        cfg.reinforce.updates = u;
    }
    if let Some(n) = args.trajectories {
        cfg.reinforce.trajectories = n;
    }
    if let Some(a) = args.alpha {
        cfg.reinforce.alpha = a;
    }
    cfg.reinforce.seed = args.seed;
    cfg.surrogate.seed = args.seed;
    cfg.validate()?;
    Ok(cfg)
}

type ArmEnv = VecEnv<ParBatch<SceneWatched>>;

/// Call `f` with the arm's logger and clock, if it logs.
fn with_log(
    env: &ArmEnv,
    f: &mut dyn FnMut(&mut pcm_log::Logger, u64) -> Result<(), pcm_log::LogError>,
) -> Result<(), pcm_log::LogError> {
    env.dynamics().arms[0].with(|d| {
        let t = d.t_ns();
        d.logger().map(|l| f(l, t)).transpose()
    })?;
    Ok(())
}

/// Arm the device unless it is armed (configure, wait up to 2 s for the tracker; never after a
/// stop signal).
fn rearm(env: &ArmEnv) -> Result<(), MamlError> {
    env.dynamics().arms[0]
        .with(|d| {
            if d.state() == &pcm_hw::supervisor::SafetyState::Armed {
                return Ok(());
            }
            configure_and_arm(d, Duration::from_secs(2))
        })
        .map_err(|e| {
            let e: Box<dyn std::error::Error + Send + Sync> = e.into();
            MamlError::Env(pcm_env::EnvError::Dynamics(
                pcm_core::DynamicsError::Backend(e),
            ))
        })
}

/// One arm episode of `pol`, logged as `/episode` number `n`.
fn episode(
    env: &mut ArmEnv,
    pol: &GaussianMlp<f32>,
    seed: u64,
    mode: ActionMode,
    n: u64,
) -> Result<Rollout, MamlError> {
    let r = rollout(env, pol, seed, mode)?;
    let err = r.final_error(0);
    let msg = EpisodeMsg {
        episode: n,
        task: None,
        steps: r.horizon as u64,
        ret: r.mean_return(),
        final_distance_mm: Some(err.iter().map(|e| e * e).sum::<f64>().sqrt()),
        final_error_mm: Some(err),
    };
    with_log(env, &mut |l, t| l.episode(t, &msg))?;
    Ok(r)
}

fn save_policy(
    dir: &Path,
    pol: &GaussianMlp<f32>,
    args: &Args,
    extra: serde_json::Value,
) -> anyhow::Result<()> {
    let meta = PolicyMeta::new(
        pol.arch().clone(),
        0,
        args.seed,
        serde_json::json!({
            "finetuned_on": "hardware",
            "from": args.policy,
            "target_mm": args.target,
            "finetune": extra,
        }),
    );
    pcm_maml::checkpoint::save(dir, pol, &meta)?;
    Ok(())
}

/// Run `pcm run-hw finetune`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let twin = match &args.twin {
        Some(p) => pcm_twin::TwinConfig::load(p)?,
        None => pcm_twin::TwinConfig::default(),
    };
    crate::cmd::check_target(&args.target, &twin, args.allow_unreachable)?;
    let state_path = args.out.join(STATE_FILE);
    // A resumed run keeps its settings, its surrogate and its policy to continue from.
    let resumed: Option<State> = if args.resume {
        let text = std::fs::read_to_string(&state_path).with_context(|| {
            format!(
                "--resume: cannot read {} (nothing to resume there)",
                state_path.display()
            )
        })?;
        Some(serde_json::from_str(&text).with_context(|| {
            format!(
                "--resume: {} is not a fine-tuning checkpoint",
                state_path.display()
            )
        })?)
    } else {
        None
    };
    // A resumed run keeps its settings; a new budget or stop error may extend it.
    let cfg = match &resumed {
        Some(s) => {
            let mut c = s.config.clone();
            if let Some(n) = args.episodes {
                c.episodes = n;
            }
            if let Some(e) = args.stop_error_mm {
                c.stop_error_mm = e;
            }
            c.validate()?;
            c
        }
        None => settings(&args)?,
    };
    let surrogate = match (&resumed, &args.surrogate) {
        (Some(s), _) => Some(s.surrogate.clone()),
        (None, s) => s.clone(),
    };
    let surrogate = match (cfg.method, surrogate) {
        (Method::TargetShift, Some(dir)) => Some((
            DynamicsSource::open(&dir.to_string_lossy(), twin.clone())
                .with_context(|| format!("--surrogate {}", dir.display()))?,
            dir,
        )),
        (Method::TargetShift, None) => bail!(
            "the target-shift method (the default) needs --surrogate DIR, the surrogate the \
             policy was adapted on; or choose --method reinforce"
        ),
        (Method::Reinforce, _) if args.resume => {
            bail!("--resume continues target-shift runs; a reinforce run starts afresh")
        }
        (Method::Reinforce, _) => None,
    };
    let (start, from) = match &resumed {
        Some(s) => (args.out.join("current"), s.from.clone()),
        None => (args.policy.clone(), args.policy.clone()),
    };
    let (mut pol, meta) = pcm_maml::checkpoint::load(&start)
        .with_context(|| format!("loading the policy {}", start.display()))?;
    let env_cfg = env_config(&meta)?;
    let resume = match &resumed {
        Some(s) => Some(plant::Resume {
            state: s.target_shift.clone(),
            best: pcm_maml::checkpoint::load(&args.out)
                .with_context(|| format!("--resume: the best policy in {}", args.out.display()))?
                .0,
        }),
        None => None,
    };

    let (_hw, mut dev, path) = open(&args.common, "finetune")?;
    // Reinforce runs its episodes back to back, armed throughout; target-shift arms for each
    // round's episodes only (see `rearm`).
    if cfg.method == Method::Reinforce {
        configure_and_arm(&mut dev, Duration::from_secs(2))?;
    }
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
    let outcome = match (&surrogate, cfg.method) {
        (Some((sur, dir)), Method::TargetShift) => {
            target_shift(&args, &cfg, &mut env, &mut pol, resume, sur, dir, &from)
        }
        _ => reinforce(&args, &cfg, &mut env, &mut pol),
    };
    // Vent and close the log whatever happened.
    let log = env.dynamics().arms[0].with(|d| {
        d.disarm();
        d.take_logger()
    });
    drop(env);
    if let Some(mut l) = log {
        l.finish()?;
    }
    let report = outcome?;
    if args.common.json {
        let mut v = report;
        v["out"] = serde_json::json!(args.out);
        v["log"] = serde_json::json!(path);
        println!("{v}");
    } else {
        println!(
            "fine-tuned policy → {} (log {})",
            args.out.display(),
            path.display()
        );
    }
    Ok(())
}

/// The target-shift rounds on the arm, checkpointed after each.
#[allow(clippy::too_many_arguments)]
fn target_shift(
    args: &Args,
    cfg: &FinetuneConfig,
    env: &mut ArmEnv,
    pol: &mut GaussianMlp<f32>,
    resume: Option<plant::Resume<f32>>,
    surrogate: &DynamicsSource,
    surrogate_dir: &Path,
    from: &Path,
) -> anyhow::Result<serde_json::Value> {
    let n = cfg.surrogate.trajectories;
    let task = Task::new(args.target);
    let mut sur_env = VecEnv::new(surrogate.batch(n)?, *env.config(), &vec![task; n])?;
    let mut sur_eval = VecEnv::new(surrogate.batch(1)?, *env.config(), &[task])?;
    let episodes_before = resume.as_ref().map_or(0, |r| r.state.episodes) as u64;
    let mut episodes = episodes_before;
    let env_cell = std::cell::RefCell::new(env);
    let state = plant::target_shift(
        pol,
        resume,
        args.target,
        &mut sur_env,
        &mut sur_eval,
        cfg,
        |p, round| {
            let mut env = env_cell.borrow_mut();
            // Armed for the round's episodes only: vented while the surrogate adaptation
            // computes (seconds without a command would trip the command deadline anyway).
            rearm(&env)?;
            let errors: Result<Vec<_>, MamlError> = (0..cfg.eval_episodes)
                .map(|j| {
                    let seed = derive_seed(args.seed, &[round as u64, j as u64]);
                    let r = episode(&mut env, p, seed, ActionMode::Mean, episodes)?;
                    episodes += 1;
                    Ok(r.final_error(0))
                })
                .collect();
            env.dynamics().arms[0].with(|d| d.disarm());
            errors
        },
        |state, current, best| {
            let rec = state.history.last().expect("a round was observed");
            let env = env_cell.borrow();
            let m = [
                ("plant_max_abs_error_mm", rec.max_abs_error_mm),
                ("episodes", rec.episodes as f64),
                ("shift_x_mm", state.shift_mm[0]),
                ("shift_y_mm", state.shift_mm[1]),
                ("shift_z_mm", state.shift_mm[2]),
                (
                    "surrogate_max_abs_error_mm",
                    rec.surrogate_error_mm.unwrap_or(f64::NAN),
                ),
            ];
            with_log(&env, &mut |l, t| {
                l.metrics(t, "run-hw finetune/target-shift", rec.round as u64, &m)
            })?;
            if !args.common.json {
                println!(
                    "round {:>3}: plant error {:.2?} mm (max abs {:.2}), {} episodes{}",
                    rec.round,
                    rec.plant_error_mm,
                    rec.max_abs_error_mm,
                    rec.episodes,
                    if rec.best { ", best so far" } else { "" }
                );
            }
            // The checkpoint: best policy, the policy to continue from, the state last (a crash
            // in between leaves the previous round's state, whose policies these supersede
            // only by being better or later: resuming from it repeats one round).
            let ck = || -> anyhow::Result<()> {
                let extra = serde_json::json!({"method": "target_shift", "round": rec.round});
                save_policy(&args.out, best, args, extra.clone())?;
                save_policy(&args.out.join("current"), current, args, extra)?;
                let st = State {
                    config: cfg.clone(),
                    from: from.to_path_buf(),
                    surrogate: surrogate_dir.to_path_buf(),
                    target_shift: state.clone(),
                };
                let text = serde_json::to_string_pretty(&st)?;
                pcm_core::fsio::write_atomic(&args.out.join(STATE_FILE), |w| {
                    w.write_all(text.as_bytes())
                })?;
                Ok(())
            };
            ck().map_err(|e| {
                MamlError::Config(format!("checkpoint in {}: {e:#}", args.out.display()))
            })?;
            // A stop signal ends the run here, checkpointed; `--resume` continues it.
            Ok(!pcm_signal::stop_requested())
        },
    );
    let state = state.context("fine-tuning stopped; the last completed round is checkpointed in --out (continue with --resume)")?;
    let best = state
        .best
        .map(|(r, e)| serde_json::json!({"round": r, "max_abs_error_mm": e}));
    Ok(serde_json::json!({
        "method": "target_shift",
        "episodes": state.episodes,
        "episodes_this_run": state.episodes as u64 - episodes_before,
        "rounds": state.history,
        "best": best,
        "interrupted": pcm_signal::stop_requested(),
    }))
}

/// REINFORCE updates on arm episodes (not resumable: Adam's moments are not checkpointed).
fn reinforce(
    args: &Args,
    cfg: &FinetuneConfig,
    env: &mut ArmEnv,
    pol: &mut GaussianMlp<f32>,
) -> anyhow::Result<serde_json::Value> {
    let rcfg = &cfg.reinforce;
    let mut adapter = Adapter::new(rcfg, pol)?;
    let mut history = Vec::new();
    let mut episodes = 0u64;
    let per = rcfg.trajectories as u64 + 1;
    let mut u = 0;
    loop {
        if episodes + per > cfg.episodes as u64 {
            break;
        }
        let mut parts = Vec::with_capacity(rcfg.trajectories);
        for k in 0..rcfg.trajectories {
            let noise = derive_seed(args.seed, &[u as u64, k as u64]);
            let r = episode(env, pol, noise, ActionMode::Sample(noise), episodes).with_context(
                || format!("fine-tuning stopped, nothing saved: update {u}, trajectory {k}"),
            )?;
            parts.push(r);
            episodes += 1;
        }
        let eval = episode(env, pol, args.seed, ActionMode::Mean, episodes).with_context(|| {
            format!("fine-tuning stopped, nothing saved: evaluation after update {u}")
        })?;
        episodes += 1;
        let Some(batch) = Rollout::concat(&parts) else {
            break;
        };
        let err = eval.final_error(0);
        let dist = err.iter().map(|e| e * e).sum::<f64>().sqrt();
        let sampled = batch.mean_return();
        with_log(env, &mut |l, t| {
            l.metrics(
                t,
                "run-hw finetune",
                u as u64,
                &[
                    ("sampled_return", sampled),
                    ("final_distance_mm", dist),
                    ("max_abs_error_mm", max_abs(&err)),
                ],
            )
        })?;
        if !args.common.json {
            println!("update {u:>3}: sampled return {sampled:.4}, final error {err:.2?} mm ({dist:.2} mm)");
        }
        history.push(serde_json::json!({"update": u, "sampled_return": sampled, "final_error_mm": err, "final_distance_mm": dist, "episodes": episodes}));
        let verdict = adapter.evaluated(pol, max_abs(&err));
        if u == rcfg.updates || matches!(verdict, Verdict::Converged(_)) {
            break;
        }
        if verdict == Verdict::Continue && !adapter.update(pol, &batch)? {
            eprintln!("update {u}: non-finite loss or gradient, step skipped");
        }
        u += 1;
    }
    let returned = adapter.finish(pol);
    save_policy(
        &args.out,
        pol,
        args,
        serde_json::json!({"method": "reinforce", "adapt": rcfg, "returned_update": returned}),
    )?;
    Ok(serde_json::json!({
        "method": "reinforce",
        "episodes": episodes,
        "updates": history,
        "returned_update": returned,
    }))
}
