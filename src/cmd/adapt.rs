//! `pcm adapt`: adapt a policy (meta-trained or random) to a new target by REINFORCE and report
//! the SPEC §8 metrics (updates to 3 mm, updates to plateau, final error per axis, max abs and
//! Euclidean error, wall time). Writes an MCAP log (`--log`, default `adapt.mcap`) with the
//! per-update metrics and the final evaluation episode, and optionally the adapted policy.

use anyhow::{bail, Context};
use pcm_env::DynamicsSource;
use pcm_env::{EnvConfig, Task, VecEnv};
use pcm_maml::checkpoint::{self, PolicyMeta};
use pcm_maml::{AdaptConfig, AdaptSummary, GaussianMlp, MamlConfig, Optimizer, UpdateRecord};
use pcm_twin::TwinConfig;
use std::path::{Path, PathBuf};

/// Arguments of `pcm adapt`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Initial policy: a `pcm meta-train` output directory (or policy file), or `random`.
    #[arg(long)]
    pub init: String,
    /// Target position x,y,z in mm, e.g. `0,80,740` (the paper's Task 1).
    #[arg(long, allow_hyphen_values = true)]
    pub target: String,
    /// Run even if the target is not statically reachable by the twin (by default such a target
    /// is refused, with the nearest reachable point and its distance).
    #[arg(long)]
    pub allow_unreachable: bool,
    /// Number of adaptation updates (overrides the config file).
    #[arg(long)]
    pub updates: Option<usize>,
    /// Dynamics to adapt on: `twin`, `twin:PLANT.toml` (a plant: a TOML file of the twin's
    /// fields, e.g. arms/stiff.toml), or the directory of a trained LSTM surrogate.
    #[arg(long, default_value = "twin")]
    pub dynamics: String,
    /// Adaptation settings (TOML; every key optional, see `AdaptConfig`).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Seed of the sampling and of the random initialisation (overrides the config file).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Optimiser of the updates after the meta-policy's learned inner steps (and the first
    /// `sgd_first` SGD steps, none by default): `natural` (the default: natural policy
    /// gradient at a KL radius), `adam` (the paper), `sgd` or `learned` (the last learned
    /// step again).
    #[arg(long)]
    pub optimizer: Option<String>,
    /// Adam learning rate (overrides the config file).
    #[arg(long)]
    pub lr: Option<f64>,
    /// Print one JSON summary (with every update record) instead of the table.
    #[arg(long)]
    pub json: bool,
    /// MCAP log of the adaptation.
    #[arg(long, default_value = "adapt.mcap")]
    pub log: PathBuf,
    /// Save the adapted policy into this directory.
    #[arg(long)]
    pub save: Option<PathBuf>,
}

/// Parse `x,y,z` (mm), rejecting anything that is not three finite numbers.
pub fn parse_target(s: &str) -> anyhow::Result<[f64; 3]> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != 3 {
        bail!("--target {s:?}: expected three numbers x,y,z in mm, e.g. 0,80,740");
    }
    let mut t = [0.0; 3];
    for (v, p) in t.iter_mut().zip(&parts) {
        *v = p
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .with_context(|| format!("--target {s:?}: {p:?} is not a finite number"))?;
    }
    Ok(t)
}

/// The initial policy and the environment configuration it was trained for.
pub fn load_init(
    init: &str,
    seed: u64,
) -> anyhow::Result<(GaussianMlp<f32>, EnvConfig, Option<PolicyMeta>)> {
    if init == "random" {
        let cfg = MamlConfig::default();
        let pol = GaussianMlp::init(cfg.arch(), cfg.init_log_std, seed)?;
        return Ok((pol, cfg.env, None));
    }
    let (pol, meta) = checkpoint::load(Path::new(init))?;
    let env = meta
        .config
        .get("env")
        .cloned()
        .map(serde_json::from_value::<EnvConfig>)
        .transpose()
        .with_context(|| format!("{init}: environment configuration in the metadata"))?
        .unwrap_or_default();
    Ok((pol, env, Some(meta)))
}

/// Adapt `pol` to `target` on `backend` with `cfg`; `on_update` sees each record.
pub fn adapt_on(
    backend: &DynamicsSource,
    pol: &mut GaussianMlp<f32>,
    env_cfg: EnvConfig,
    target: [f64; 3],
    cfg: &AdaptConfig,
    on_update: impl FnMut(&UpdateRecord),
) -> anyhow::Result<AdaptSummary> {
    let task = Task::new(target);
    let mut env = VecEnv::new(
        backend.batch(cfg.trajectories)?,
        env_cfg,
        &vec![task; cfg.trajectories],
    )?;
    let mut eval = VecEnv::new(backend.batch(1)?, env_cfg, &[task])?;
    Ok(pcm_maml::adapt(pol, &mut env, &mut eval, cfg, on_update)?)
}

/// The arm's shape through the final evaluation episode: the state after the reset, then after
/// each step, and what the shapes are (see [`super::scene`]).
#[derive(Debug, Clone)]
pub struct EpisodeScene {
    /// H + 1 shapes: reset, then after steps 1..=H.
    pub shapes: Vec<pcm_twin::ArmShape>,
    /// The `shape` metadata.
    pub what: &'static str,
}

/// Replay the final evaluation episode of `pol` (the adapted policy; mean actions, the same
/// seed as [`pcm_maml::adapt()`]'s evaluation) and record the arm's shape at every state: on the
/// twin its own noise-free state (the commands re-run on a twin reset with the episode's seed:
/// the same positions), on a surrogate the twin's static solution for the commanded pressures.
pub fn final_episode_scene(
    backend: &DynamicsSource,
    pol: &GaussianMlp<f32>,
    env_cfg: EnvConfig,
    target: [f64; 3],
    cfg: &AdaptConfig,
) -> anyhow::Result<EpisodeScene> {
    use pcm_core::Dynamics;
    let n = super::scene::SCENE_POINTS;
    let mut eval = VecEnv::new(backend.batch(1)?, env_cfg, &[Task::new(target)])?;
    let seed = pcm_maml::rollout::derive_seed(cfg.seed, &[u64::MAX]);
    let r = pcm_maml::rollout(&mut eval, pol, seed, pcm_maml::ActionMode::Mean)?;
    let h = r.horizon;
    let commands = &r.commands[..h];
    let positions = &r.positions[..h];
    let ws = backend.workspace();
    if backend.surrogate_dir().is_some() {
        let mut shapes = vec![ws.static_shape(&[0.0; 6], n)];
        shapes.extend(commands.iter().map(|c| ws.static_shape(c, n)));
        return Ok(EpisodeScene {
            shapes,
            what: super::scene::STATIC_COMMANDED,
        });
    }
    let mut twin = pcm_twin::Twin::new(ws.clone())?;
    twin.reset(&[0.0; 6], eval.episode_seeds()[0])?;
    let mut shapes = vec![twin.shape(n)];
    for (k, c) in commands.iter().enumerate() {
        let p = twin.step(c)?;
        let d = (0..3)
            .map(|i| (p[i] - positions[k][i]).abs())
            .fold(0.0, f64::max);
        if d > 1e-6 {
            eprintln!(
                "warning: the scene's replay of the evaluation episode differs from it by {d:.3} mm at step {}",
                k + 1
            );
        }
        shapes.push(twin.shape(n));
    }
    Ok(EpisodeScene {
        shapes,
        what: super::scene::TWIN_STATE,
    })
}

/// Write the adaptation log: per-update metrics, the target, the final evaluation episode, and
/// (given `scene`) the arm's scene (`/scene`, `/tf`) through that episode: at its start (the
/// reset) and at each step, with the measured tip as the trail.
pub fn write_log_with_scene(
    path: &Path,
    summary: &AdaptSummary,
    meta: &[(&str, String)],
    scene: Option<&EpisodeScene>,
) -> anyhow::Result<()> {
    let mut opts = pcm_log::LoggerOptions::default().with_metadata("command", "adapt");
    for (k, v) in meta {
        opts = opts.with_metadata(k, v.clone());
    }
    let mut log = pcm_log::Logger::create(path, opts)
        .with_context(|| format!("cannot create {}", path.display()))?;
    log.target(0, &pcm_log::TargetMsg::new(summary.target))?;
    for r in &summary.records {
        let t = pcm_log::secs_to_ns(r.elapsed_s);
        log.metrics(
            t,
            "adapt",
            r.update as u64,
            &[
                ("sampled_return", r.sampled_return),
                ("eval_return", r.eval_return),
                ("error_x_mm", r.error_mm[0]),
                ("error_y_mm", r.error_mm[1]),
                ("error_z_mm", r.error_mm[2]),
                ("max_abs_error_mm", r.max_abs_error_mm),
                ("euclidean_error_mm", r.euclidean_error_mm),
            ],
        )?;
    }
    let t_end = pcm_log::secs_to_ns(summary.wall_s);
    let mut trail = pcm_log::Trail::default();
    let draw = |log: &mut pcm_log::Logger, t, k: usize, trail: &pcm_log::Trail| match scene
        .and_then(|s| s.shapes.get(k).map(|shape| (s, shape)))
    {
        Some((s, shape)) => super::scene::log_shape(
            log,
            t,
            shape,
            Some(summary.target),
            trail,
            s.what,
            if s.what == super::scene::STATIC_COMMANDED {
                super::scene::SURROGATE_TIP
            } else {
                super::scene::MEASURED_TIP
            },
        ),
        None => Ok(()),
    };
    draw(&mut log, t_end, 0, &trail)?;
    for (k, p) in summary.final_positions.iter().enumerate() {
        let t = t_end + pcm_log::secs_to_ns(0.1 * (k + 1) as f64);
        log.position(
            t,
            &pcm_log::PositionMsg::new(*p, pcm_log::PositionSource::Twin),
        )?;
        trail.push(*p);
        draw(&mut log, t, k + 1, &trail)?;
    }
    let d = summary.euclidean_error_mm;
    log.episode(
        t_end + pcm_log::secs_to_ns(0.1 * summary.final_positions.len() as f64),
        &pcm_log::EpisodeMsg {
            episode: 0,
            task: None,
            steps: summary.final_positions.len() as u64,
            ret: summary.records.last().map_or(f64::NAN, |r| r.eval_return),
            final_distance_mm: Some(d),
            final_error_mm: Some(summary.final_error_mm),
        },
    )?;
    log.finish()?;
    Ok(())
}

fn fmt_opt(u: Option<usize>) -> String {
    u.map_or("not reached".into(), |u| u.to_string())
}

/// Run the subcommand.
pub fn run(args: Args) -> anyhow::Result<()> {
    let target = parse_target(&args.target)?;
    let mut cfg: AdaptConfig = crate::config::load_or_default(args.config.as_deref())?;
    if let Some(u) = args.updates {
        cfg.updates = u;
    }
    if let Some(s) = args.seed {
        cfg.seed = s;
    }
    if let Some(lr) = args.lr {
        cfg.lr = lr;
    }
    if let Some(o) = &args.optimizer {
        cfg.optimizer = match o.as_str() {
            "natural" => Optimizer::Natural,
            "adam" => Optimizer::Adam,
            "sgd" => Optimizer::Sgd,
            "learned" => Optimizer::Learned,
            other => bail!("--optimizer {other:?}: expected `natural`, `adam`, `sgd` or `learned`"),
        };
    }
    cfg.validate()?;
    let backend = DynamicsSource::open(&args.dynamics, TwinConfig::default())?;
    super::check_target(&target, backend.workspace(), args.allow_unreachable)?;
    let (mut pol, env_cfg, meta) = load_init(&args.init, cfg.seed)?;
    // Without a config file, the SGD step is the meta-training inner step the policy was trained
    // for.
    if args.config.is_none() {
        if let Some(alpha) = meta
            .as_ref()
            .and_then(|m| m.config.get("alpha"))
            .and_then(|a| a.as_f64())
        {
            cfg.alpha = alpha;
        }
    }
    if !args.json {
        println!(
            "adapting {} to target ({}, {}, {}) mm on {}: {} updates × {} trajectories",
            args.init,
            target[0],
            target[1],
            target[2],
            backend.describe(),
            cfg.updates,
            cfg.trajectories
        );
        println!("update   return  eval-return   err x    err y    err z  max|err|  (mm)");
    }
    let json = args.json;
    let summary = adapt_on(&backend, &mut pol, env_cfg, target, &cfg, |r| {
        if !json {
            println!(
                "{:6} {:8.3} {:12.3} {:8.2} {:8.2} {:8.2} {:8.2}",
                r.update,
                r.sampled_return,
                r.eval_return,
                r.error_mm[0],
                r.error_mm[1],
                r.error_mm[2],
                r.max_abs_error_mm
            );
        }
    })?;
    let scene = final_episode_scene(&backend, &pol, env_cfg, target, &cfg)?;
    write_log_with_scene(
        &args.log,
        &summary,
        &[
            ("init", args.init.clone()),
            ("dynamics", backend.describe()),
            ("config", serde_json::to_string(&cfg)?),
        ],
        Some(&scene),
    )?;
    if let Some(dir) = &args.save {
        let m = PolicyMeta::new(
            pol.arch().clone(),
            meta.as_ref().map_or(0, |m| m.iteration),
            cfg.seed,
            serde_json::json!({ "adapted_from": args.init, "adapt": cfg, "env": env_cfg, "target_mm": target }),
        );
        checkpoint::save(dir, &pol, &m)?;
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        let e = summary.final_error_mm;
        println!("updates to 3 mm:    {}", fmt_opt(summary.updates_to_3mm));
        println!("updates to plateau: {}", summary.updates_to_plateau);
        println!(
            "final error:        ({:.2}, {:.2}, {:.2}) mm",
            e[0], e[1], e[2]
        );
        println!("max abs error:      {:.2} mm", summary.max_abs_error_mm);
        println!("euclidean error:    {:.2} mm", summary.euclidean_error_mm);
        println!("wall time:          {:.2} s", summary.wall_s);
    }
    Ok(())
}
