//! `pcm pilco`: PILCO (GP dynamics, moment matching, L-BFGS policy search; `pcm-pilco`) for one
//! target on any dynamics, the PILCO row of the paper's Table 2. Prints a table of the learned
//! episodes (or, with `--json`, one JSON object) and writes an MCAP log (`--log`, default
//! `pilco.mcap`): `/pcm/target`, per-episode `/train/metrics` (source `pilco`), and every
//! learned episode's set-points (`/pcm/command`), tip positions (`/pcm/position`) and summary
//! (`/pcm/episode`), flushed per episode.

use anyhow::Context;
use pcm_env::DynamicsSource;
use pcm_pilco::{EpisodeRecord, PilcoConfig};
use pcm_twin::TwinConfig;
use std::path::PathBuf;

/// Arguments of `pcm pilco`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Target position x,y,z in mm, e.g. `0,80,740` (the paper's Task 1).
    #[arg(long, allow_hyphen_values = true)]
    pub target: String,
    /// Run even if the target is not statically reachable by the twin.
    #[arg(long)]
    pub allow_unreachable: bool,
    /// Dynamics to learn on: `twin`, `twin:PLANT.toml`, or the directory of a trained LSTM
    /// surrogate.
    #[arg(long, default_value = "twin")]
    pub dynamics: String,
    /// PILCO settings (TOML; every key optional, see `PilcoConfig`).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Learned episodes (fit, optimise, run), after the random ones (overrides the config file).
    #[arg(long)]
    pub episodes: Option<usize>,
    /// Random episodes before the first fit (overrides the config file).
    #[arg(long)]
    pub random_episodes: Option<usize>,
    /// Width of the saturating cost in mm (overrides the config file).
    #[arg(long)]
    pub cost_width_mm: Option<f64>,
    /// Seed of the random episodes, the initial policy and the sensor noise (overrides the
    /// config file).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
    /// MCAP log of the run.
    #[arg(long, default_value = "pilco.mcap")]
    pub log: PathBuf,
}

/// Log one learned episode at log time max(its wall time, `*t_next`) (log times never go back),
/// and advance `*t_next` past its last message.
fn log_episode(
    log: &mut pcm_log::Logger,
    r: &EpisodeRecord,
    target: [f64; 3],
    reward_scale_mm: f64,
    dt: f64,
    t_next: &mut u64,
) -> anyhow::Result<()> {
    let t = pcm_log::secs_to_ns(r.wall_s).max(*t_next);
    log.metrics(
        t,
        "pilco",
        r.episode as u64,
        &[
            ("interaction_steps", r.interaction_steps as f64),
            ("max_abs_error_mm", r.max_abs_error_mm),
            ("euclidean_error_mm", r.euclidean_error_mm),
            ("error_x_mm", r.final_error_mm[0]),
            ("error_y_mm", r.final_error_mm[1]),
            ("error_z_mm", r.final_error_mm[2]),
            ("predicted_cost", r.predicted_cost),
            ("measured_cost", r.measured_cost),
            ("gp_points", r.gp_points as f64),
            ("policy_evals", r.policy_evals as f64),
        ],
    )?;
    let mut ret = 0.0;
    for (k, (p, c)) in r.positions.iter().zip(&r.commands).enumerate() {
        let tk = t + pcm_log::secs_to_ns(dt * (k + 1) as f64);
        log.command(tk, &pcm_log::CommandMsg::unfiltered(*c))?;
        log.position(
            tk,
            &pcm_log::PositionMsg::new(*p, pcm_log::PositionSource::Twin),
        )?;
        ret += pcm_env::reward(p, &target, reward_scale_mm);
    }
    let t_end = t + pcm_log::secs_to_ns(dt * r.positions.len() as f64);
    *t_next = t_end;
    log.episode(
        t_end,
        &pcm_log::EpisodeMsg {
            episode: r.episode as u64,
            task: None,
            steps: r.positions.len() as u64,
            ret,
            final_distance_mm: Some(r.euclidean_error_mm),
            final_error_mm: Some(r.final_error_mm),
        },
    )?;
    Ok(())
}

/// Run the subcommand.
pub fn run(args: Args) -> anyhow::Result<()> {
    let target = super::adapt::parse_target(&args.target)?;
    let mut cfg: PilcoConfig = crate::config::load_or_default(args.config.as_deref())?;
    if let Some(e) = args.episodes {
        cfg.episodes = e;
    }
    if let Some(e) = args.random_episodes {
        cfg.random_episodes = e;
    }
    if let Some(w) = args.cost_width_mm {
        cfg.cost_width_mm = w;
    }
    if let Some(s) = args.seed {
        cfg.seed = s;
    }
    cfg.validate()?;
    crate::paths::check_output_path(&args.log, "log")?;
    let backend = DynamicsSource::open(&args.dynamics, TwinConfig::default())?;
    super::check_target(&target, backend.workspace(), args.allow_unreachable)?;
    let arm = backend.arm()?;
    let dt = pcm_core::Dynamics::dt(&arm);
    let opts = pcm_log::LoggerOptions::default()
        .with_metadata("command", "pilco")
        .with_metadata("dynamics", backend.describe())
        .with_metadata("config", serde_json::to_string(&cfg)?);
    let mut log = pcm_log::Logger::create(&args.log, opts)
        .with_context(|| format!("cannot create {}", args.log.display()))?;
    log.target(0, &pcm_log::TargetMsg::new(target))?;
    let json = args.json;
    if !json {
        println!(
            "PILCO to target ({}, {}, {}) mm on {}: {} random + {} learned episodes of {} steps",
            target[0],
            target[1],
            target[2],
            backend.describe(),
            cfg.random_episodes,
            cfg.episodes,
            cfg.env.horizon
        );
        println!("episode  steps    err x    err y    err z  max|err|  ‖err‖ (mm)  J pred  J meas   wall s");
    }
    let bar = crate::progress::bar(cfg.episodes as u64, "pilco");
    let mut log_err: Option<anyhow::Error> = None;
    let scale = cfg.env.reward_scale_mm;
    let mut t_next = 0;
    let summary = pcm_pilco::learn(arm, target, &cfg, |r| {
        if log_err.is_none() {
            if let Err(e) = log_episode(&mut log, r, target, scale, dt, &mut t_next) {
                log_err = Some(e);
            }
        }
        if !json {
            // A hidden bar (stderr not a terminal) prints nothing: print the row directly.
            let row = format!(
                "{:7} {:6} {:8.2} {:8.2} {:8.2} {:8.2} {:8.2}   {:7.3} {:7.3} {:8.1}",
                r.episode,
                r.interaction_steps,
                r.final_error_mm[0],
                r.final_error_mm[1],
                r.final_error_mm[2],
                r.max_abs_error_mm,
                r.euclidean_error_mm,
                r.predicted_cost,
                r.measured_cost,
                r.wall_s
            );
            if bar.is_hidden() {
                println!("{row}");
            } else {
                bar.println(row);
            }
        }
        bar.set_message(format!("pilco {:.1} mm", r.max_abs_error_mm));
        bar.inc(1);
    });
    bar.finish_and_clear();
    let finish = log.finish();
    let summary = summary?;
    if let Some(e) = log_err {
        return Err(e.context(format!("writing {}", args.log.display())));
    }
    finish.with_context(|| format!("finishing {}", args.log.display()))?;
    if json {
        let curve: Vec<serde_json::Value> = summary
            .curve
            .iter()
            .map(|r| {
                serde_json::json!({
                    "episode": r.episode,
                    "interaction_steps": r.interaction_steps,
                    "wall_s": r.wall_s,
                    "max_abs_error_mm": r.max_abs_error_mm,
                    "euclidean_error_mm": r.euclidean_error_mm,
                    "final_error_mm": r.final_error_mm,
                    "predicted_cost": r.predicted_cost,
                    "measured_cost": r.measured_cost,
                })
            })
            .collect();
        let out = serde_json::json!({
            "method": "pilco",
            "target_mm": target,
            "dynamics": backend.describe(),
            "wall_s": summary.wall_s,
            "interaction_steps": summary.interaction_steps,
            "episodes": summary.episodes,
            "max_abs_error_mm": summary.max_abs_error_mm,
            "euclidean_error_mm": summary.euclidean_error_mm,
            "final_error_mm": summary.final_error_mm,
            "final_positions_mm": summary.final_positions,
            "curve": curve,
            "config": cfg,
            "policy": summary.policy,
            "log": args.log.display().to_string(),
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        let e = summary.final_error_mm;
        println!(
            "final error:        ({:.2}, {:.2}, {:.2}) mm",
            e[0], e[1], e[2]
        );
        println!("max abs error:      {:.2} mm", summary.max_abs_error_mm);
        println!("euclidean error:    {:.2} mm", summary.euclidean_error_mm);
        println!(
            "interaction:        {} steps in {} episodes",
            summary.interaction_steps, summary.episodes
        );
        println!("wall time:          {:.1} s", summary.wall_s);
        println!("log:                {}", args.log.display());
    }
    Ok(())
}
