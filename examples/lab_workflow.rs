//! The lab workflow as one benchmark (issue "Precision on the plant", SPEC §13): for each lab
//! arm (`arms/*.toml`, a twin the default pipeline never saw), the plant's error against plant
//! episodes spent, for
//!
//! - **W1** (the paper's): babble on the plant (21,000 samples), train the LSTM surrogate on
//!   that data, meta-train on it, adapt on it to the target, then fine-tune on the plant by
//!   `reinforce-today` (the fine-tune of main before this benchmark: `AdaptConfig`'s defaults,
//!   20 trajectories, the last policy returned), `reinforce` (the same update, converge and
//!   stay: [`pcm_maml::plant::Method::Reinforce`]) and `target-shift`
//!   ([`pcm_maml::plant::Method::TargetShift`]);
//! - **W2** (a new arm, no surrogate of its own): the default twin's pipeline (its surrogate
//!   and meta-policy), then on the plant `reinforce` from the meta-initialisation and from a
//!   random one, and `target-shift` on the default surrogate;
//! - the **floor**: the plant's own static IK pressures held open loop from rest for the
//!   episode (lag, hysteresis and sensor noise included): what the best constant command gets.
//!
//! Targets: `--targets N` reachable ones on each arm from p(T), with the held-out seed (never
//! looked at while choosing settings) or, with `--set tuning`, a seed of their own for tuning.
//! Each returned policy is judged by fresh plant episodes (their noise seeds unused by the
//! procedure, not counted as spent). Output: `OUT/lab.json` (every number) and `OUT/lab.md`.
//!
//! ```sh
//! cargo run --release --example lab_workflow -- --out bench/results/lab          # held out
//! cargo run --release --example lab_workflow -- --set tuning --targets 8 --reuse  # tuning
//! ```
//! `--reuse` keeps the pipelines (surrogates, meta-policies) already in OUT.

use anyhow::{bail, Context};
use pcm_core::{Dynamics, Position};
use pcm_env::{DynamicsSource, EnvConfig, Task, TaskDistribution, VecEnv};
use pcm_maml::adapt::{adapt_with, AdaptConfig};
use pcm_maml::plant::{self, max_abs, FinetuneConfig};
use pcm_maml::rollout::{rollout, ActionMode};
use pcm_maml::{GaussianMlp, MamlConfig, Trainer};
use pcm_surrogate as sur;
use pcm_twin::babble::{babble, BabbleConfig};
use pcm_twin::ik::{solve_ik, IkOptions};
use pcm_twin::{Twin, TwinConfig};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Seed of the held-out targets of this benchmark (no setting was chosen on them).
const HELD_OUT_SEED: u64 = 0x1AB_0E1D;
/// Seed of the tuning targets.
const TUNING_SEED: u64 = 0x7E57;
/// Plant-episode budgets of the table.
const BUDGETS: [usize; 6] = [0, 20, 50, 100, 200, 400];
/// The last budget of the table.
const LAST_BUDGET: usize = 400;
/// How long W2's REINFORCE runs on, for its episodes to 3 mm.
const W2_EPISODES: usize = 2100;
/// Fresh plant episodes that judge a returned policy.
const JUDGE_EPISODES: usize = 3;
/// Plant time of one babbling sample (the paper's 10 Hz).
const SAMPLE_S: f64 = 0.1;

struct Args {
    out: PathBuf,
    arms: Vec<PathBuf>,
    targets: usize,
    tuning: bool,
    reuse: bool,
    seed: u64,
    meta_iterations: usize,
    /// Fine-tuning settings (TOML of `FinetuneConfig`), else its defaults.
    finetune: Option<PathBuf>,
    /// Only the methods whose names contain one of these.
    only: Vec<String>,
}

fn parse_args() -> anyhow::Result<Args> {
    let mut a = Args {
        out: PathBuf::from("bench/results/lab"),
        arms: Vec::new(),
        targets: 20,
        tuning: false,
        reuse: false,
        seed: 0,
        meta_iterations: 100,
        finetune: None,
        only: Vec::new(),
    };
    let mut it = std::env::args().skip(1);
    while let Some(k) = it.next() {
        let mut v = || it.next().with_context(|| format!("{k} needs a value"));
        match k.as_str() {
            "--out" => a.out = v()?.into(),
            "--arms" => a.arms = v()?.split(',').map(PathBuf::from).collect(),
            "--targets" => a.targets = v()?.parse()?,
            "--set" => {
                a.tuning = match v()?.as_str() {
                    "tuning" => true,
                    "held-out" => false,
                    o => bail!("--set {o:?}: expected held-out or tuning"),
                }
            }
            "--reuse" => a.reuse = true,
            "--seed" => a.seed = v()?.parse()?,
            "--meta-iterations" => a.meta_iterations = v()?.parse()?,
            "--finetune" => a.finetune = Some(v()?.into()),
            "--only" => a.only = v()?.split(',').map(String::from).collect(),
            o => bail!("unknown argument {o:?}"),
        }
    }
    if a.arms.is_empty() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("arms");
        let mut v: Vec<PathBuf> = std::fs::read_dir(&dir)?
            .map(|e| e.map(|e| e.path()))
            .collect::<Result<_, _>>()?;
        v.retain(|p| p.extension().is_some_and(|e| e == "toml"));
        v.sort();
        a.arms = v;
    }
    Ok(a)
}

/// A surrogate and a meta-policy trained on one arm's babbling.
struct Pipeline {
    surrogate: DynamicsSource,
    meta: GaussianMlp<f32>,
    env: EnvConfig,
    random: GaussianMlp<f32>,
    report: PipelineReport,
}

#[derive(Debug, Clone, Serialize)]
struct PipelineReport {
    arm: String,
    babble_samples: usize,
    /// What babbling would cost on the arm at 0.1 s per sample.
    babble_plant_s: f64,
    surrogate_val_rmse_mm: Option<f64>,
    meta_iterations: usize,
    wall_s: f64,
    reused: bool,
}

fn pipeline(arm: &str, plant: &TwinConfig, dir: &Path, a: &Args) -> anyhow::Result<Pipeline> {
    let t0 = Instant::now();
    let sdir = dir.join("surrogate");
    let mdir = dir.join("meta");
    let samples = 21_000;
    let mcfg = MamlConfig {
        iterations: a.meta_iterations,
        seed: a.seed,
        ..MamlConfig::default()
    };
    let reused = a.reuse && sdir.join("surrogate.json").exists() && mdir.exists();
    let mut val = None;
    if !reused {
        std::fs::create_dir_all(dir)?;
        eprintln!("[{arm}] babbling {samples} samples on the plant");
        let mut twin = Twin::new(plant.clone())?;
        let bcfg = BabbleConfig {
            samples,
            ..BabbleConfig::default()
        };
        let ds = babble(&mut twin, &bcfg, a.seed, |_| {})?;
        eprintln!("[{arm}] training the surrogate");
        let tcfg = sur::TrainConfig {
            seed: a.seed,
            ..sur::TrainConfig::default()
        };
        let out = sur::train(&ds, &tcfg, |_| true)?;
        val = Some(out.val_metrics.rmse_mm);
        sur::Surrogate::new(out.model).save(&sdir)?;
    }
    let surrogate = DynamicsSource::open(&sdir.to_string_lossy(), plant.clone())?;
    let meta = if reused {
        pcm_maml::checkpoint::load(&mdir)?.0
    } else {
        eprintln!("[{arm}] meta-training {} iterations", mcfg.iterations);
        let mut tr = Trainer::new(mcfg.clone(), plant.clone(), |n| Ok(surrogate.batch(n)?))?;
        pcm_maml::run_training(&mut tr, &mdir, None, None, |_| {})?;
        tr.policy().clone()
    };
    let random = GaussianMlp::init(mcfg.arch(), mcfg.init_log_std, a.seed ^ 0x5EED)?;
    Ok(Pipeline {
        surrogate,
        meta,
        env: mcfg.env,
        random,
        report: PipelineReport {
            arm: arm.into(),
            babble_samples: samples,
            babble_plant_s: samples as f64 * SAMPLE_S,
            surrogate_val_rmse_mm: val,
            meta_iterations: mcfg.iterations,
            wall_s: t0.elapsed().as_secs_f64(),
            reused,
        },
    })
}

/// Mean max-abs final error of `pol` over fresh plant episodes (seeds of their own).
fn judge(
    pol: &GaussianMlp<f32>,
    plant: &DynamicsSource,
    env_cfg: EnvConfig,
    target: Position,
) -> anyhow::Result<f64> {
    let mut env = VecEnv::new(plant.batch(1)?, env_cfg, &[Task::new(target)])?;
    let mut s = 0.0;
    for k in 0..JUDGE_EPISODES {
        let r = rollout(&mut env, pol, 0x9D6E_0000 + k as u64, ActionMode::Mean)?;
        s += max_abs(&r.final_error(0));
    }
    Ok(s / JUDGE_EPISODES as f64)
}

/// The floor: the plant's static IK pressures held from rest over the horizon.
fn floor(plant: &TwinConfig, env_cfg: EnvConfig, target: Position) -> anyhow::Result<f64> {
    let ik = solve_ik(plant, &target, &IkOptions::default());
    let mut twin = Twin::new(plant.clone())?;
    let mut s = 0.0;
    for k in 0..JUDGE_EPISODES {
        twin.reset(&[0.0; 6], 0x9D6E_0000 + k as u64)?;
        let mut x = [0.0; 3];
        for _ in 0..env_cfg.horizon {
            x = twin.step(&ik.pressures)?;
        }
        s += max_abs(&std::array::from_fn(|i| x[i] - target[i]));
    }
    Ok(s / JUDGE_EPISODES as f64)
}

/// One procedure on one target: the judged error of what it would return at each budget, and
/// the episodes its own evaluations took to reach 3 mm.
#[derive(Debug, Clone, Serialize)]
struct Curve {
    error_at_budget_mm: Vec<f64>,
    episodes_to_3mm: Option<usize>,
    episodes_spent: usize,
    wall_s: f64,
}

/// Snapshots of the policy a procedure would return after each budget.
struct Snapshots {
    at: Vec<Option<GaussianMlp<f32>>>,
    best: f64,
    first_3mm: Option<usize>,
}

impl Snapshots {
    fn new() -> Self {
        Self {
            at: vec![None; BUDGETS.len()],
            best: f64::INFINITY,
            first_3mm: None,
        }
    }
    /// A policy the procedure evaluated itself (error `err`) once `episodes` were spent; it
    /// returns `returned` from then on.
    fn seen(&mut self, episodes: usize, err: f64, returned: &GaussianMlp<f32>) {
        if err <= 3.0 && self.first_3mm.is_none() {
            self.first_3mm = Some(episodes);
        }
        self.best = self.best.min(err);
        for (i, &b) in BUDGETS.iter().enumerate() {
            if episodes <= b {
                self.at[i] = Some(returned.clone());
            }
        }
    }
    fn curve(
        &self,
        init: &GaussianMlp<f32>,
        plant: &DynamicsSource,
        env_cfg: EnvConfig,
        target: Position,
        spent: usize,
        wall_s: f64,
    ) -> anyhow::Result<Curve> {
        // A budget without a snapshot of its own returns what the previous one did: judge each
        // distinct policy once.
        let mut out = Vec::new();
        let mut cur = init;
        let mut judged: Option<f64> = None;
        for p in &self.at {
            if let Some(p) = p {
                cur = p;
                judged = None;
            }
            let e = match judged {
                Some(e) => e,
                None => judge(cur, plant, env_cfg, target)?,
            };
            judged = Some(e);
            out.push(e);
        }
        Ok(Curve {
            error_at_budget_mm: out,
            episodes_to_3mm: self.first_3mm,
            episodes_spent: spent,
            wall_s,
        })
    }
}

/// REINFORCE on the plant with `cfg` (the update of `pcm_maml::adapt`), from `init`.
fn reinforce(
    init: &GaussianMlp<f32>,
    plant: &DynamicsSource,
    env_cfg: EnvConfig,
    target: Position,
    cfg: &AdaptConfig,
    keep_best: bool,
    episodes: usize,
) -> anyhow::Result<Curve> {
    let t0 = Instant::now();
    let per = cfg.trajectories + 1;
    let cfg = AdaptConfig {
        updates: episodes / per - 1,
        keep_best,
        ..cfg.clone()
    };
    let task = Task::new(target);
    let mut env = VecEnv::new(
        plant.batch(cfg.trajectories)?,
        env_cfg,
        &vec![task; cfg.trajectories],
    )?;
    let mut ev = VecEnv::new(plant.batch(1)?, env_cfg, &[task])?;
    let mut pol = init.clone();
    let mut snaps = Snapshots::new();
    let mut best: Option<(f64, GaussianMlp<f32>)> = None;
    let mut spent = 0;
    // With keep_best the procedure returns its best evaluation so far, else its last policy.
    adapt_with(&mut pol, &mut env, &mut ev, &cfg, |r, p| {
        spent = (r.update + 1) * per;
        let ret = if keep_best {
            if best.as_ref().is_none_or(|(b, _)| r.max_abs_error_mm < *b) {
                best = Some((r.max_abs_error_mm, p.clone()));
            }
            best.as_ref()
                .map(|(_, p)| p.clone())
                .unwrap_or_else(|| p.clone())
        } else {
            p.clone()
        };
        snaps.seen(spent, r.max_abs_error_mm, &ret);
    })?;
    snaps.curve(
        init,
        plant,
        env_cfg,
        target,
        spent,
        t0.elapsed().as_secs_f64(),
    )
}

/// Target shift from `start` (already adapted on `surrogate` to the target).
fn target_shift(
    start: &GaussianMlp<f32>,
    surrogate: &DynamicsSource,
    plant: &DynamicsSource,
    env_cfg: EnvConfig,
    target: Position,
    cfg: &FinetuneConfig,
) -> anyhow::Result<(Curve, Vec<plant::RoundRecord>)> {
    let t0 = Instant::now();
    let cfg = FinetuneConfig {
        episodes: BUDGETS[BUDGETS.len() - 1],
        ..cfg.clone()
    };
    let n = cfg.surrogate.trajectories;
    let task = Task::new(target);
    let mut env = VecEnv::new(surrogate.batch(n)?, env_cfg, &vec![task; n])?;
    let mut ev = VecEnv::new(surrogate.batch(1)?, env_cfg, &[task])?;
    let mut plant_env = VecEnv::new(plant.batch(1)?, env_cfg, &[task])?;
    let mut pol = start.clone();
    let mut snaps = Snapshots::new();
    let k = cfg.eval_episodes;
    let state = plant::target_shift(
        &mut pol,
        None,
        target,
        &mut env,
        &mut ev,
        &cfg,
        plant::episodes_on(&mut plant_env, k, 0x7A26),
        |state, _, best| {
            if let Some(rec) = state.history.last() {
                snaps.seen(rec.episodes, rec.max_abs_error_mm, best);
            }
            Ok(true)
        },
    )?;
    let c = snaps.curve(
        start,
        plant,
        env_cfg,
        target,
        state.episodes,
        t0.elapsed().as_secs_f64(),
    )?;
    Ok((c, state.history))
}

fn adapt_on_surrogate(
    init: &GaussianMlp<f32>,
    surrogate: &DynamicsSource,
    env_cfg: EnvConfig,
    target: Position,
    seed: u64,
) -> anyhow::Result<(GaussianMlp<f32>, f64)> {
    let cfg = AdaptConfig {
        seed,
        ..AdaptConfig::default()
    };
    let task = Task::new(target);
    let n = cfg.trajectories;
    let mut env = VecEnv::new(surrogate.batch(n)?, env_cfg, &vec![task; n])?;
    let mut ev = VecEnv::new(surrogate.batch(1)?, env_cfg, &[task])?;
    let mut pol = init.clone();
    let s = pcm_maml::adapt(&mut pol, &mut env, &mut ev, &cfg, |_| {})?;
    Ok((pol, s.max_abs_error_mm))
}

#[derive(Debug, Serialize)]
struct TargetResult {
    target_mm: Position,
    floor_mm: f64,
    /// W1: error on the surrogate after adapting on it.
    w1_surrogate_mm: f64,
    /// W2: error on the default surrogate after adapting on it.
    w2_surrogate_mm: f64,
    curves: Vec<(String, Curve)>,
    target_shift_rounds: Vec<plant::RoundRecord>,
}

#[derive(Debug, Serialize)]
struct Row {
    arm: String,
    method: String,
    median_mm: Vec<f64>,
    p90_mm: Vec<f64>,
    reached_3mm: usize,
    episodes_to_3mm_median: Option<f64>,
    /// Of the targets whose judged error reached ≤ 3 mm at some budget, the share that stayed
    /// ≤ 3 mm at every later budget.
    stayed_3mm: f64,
    wall_s_median: f64,
}

fn quantile(v: &[f64], q: f64) -> f64 {
    let mut v: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let pos = q * (v.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    v[lo] + (v[hi] - v[lo]) * (pos - lo as f64)
}

/// Median of episode counts where `None` (never) counts as infinite; `None` when the median is.
fn median_opt(v: &[Option<usize>]) -> Option<f64> {
    let mut x: Vec<f64> = v
        .iter()
        .map(|o| o.map_or(f64::INFINITY, |e| e as f64))
        .collect();
    if x.is_empty() {
        return None;
    }
    x.sort_by(f64::total_cmp);
    let pos = 0.5 * (x.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    x[hi]
        .is_finite()
        .then(|| x[lo] + (x[hi] - x[lo]) * (pos - lo as f64))
}

fn rows(arm: &str, results: &[TargetResult]) -> Vec<Row> {
    let mut out = Vec::new();
    let floor: Vec<f64> = results.iter().map(|r| r.floor_mm).collect();
    out.push(Row {
        arm: arm.into(),
        method: "floor (plant's static IK held)".into(),
        median_mm: vec![quantile(&floor, 0.5)],
        p90_mm: vec![quantile(&floor, 0.9)],
        reached_3mm: floor.iter().filter(|&&e| e <= 3.0).count(),
        episodes_to_3mm_median: None,
        stayed_3mm: f64::NAN,
        wall_s_median: 0.0,
    });
    let names: Vec<String> = results[0].curves.iter().map(|(n, _)| n.clone()).collect();
    for (i, name) in names.iter().enumerate() {
        let cs: Vec<&Curve> = results.iter().map(|r| &r.curves[i].1).collect();
        let at = |b: usize| -> Vec<f64> { cs.iter().map(|c| c.error_at_budget_mm[b]).collect() };
        let reached: Vec<&&Curve> = cs
            .iter()
            .filter(|c| c.error_at_budget_mm.iter().any(|&e| e <= 3.0))
            .collect();
        let stayed = reached
            .iter()
            .filter(|c| {
                let first = c
                    .error_at_budget_mm
                    .iter()
                    .position(|&e| e <= 3.0)
                    .unwrap_or(0);
                c.error_at_budget_mm[first..].iter().all(|&e| e <= 3.0)
            })
            .count();
        let wall: Vec<f64> = cs.iter().map(|c| c.wall_s).collect();
        out.push(Row {
            arm: arm.into(),
            method: name.clone(),
            median_mm: (0..BUDGETS.len()).map(|b| quantile(&at(b), 0.5)).collect(),
            p90_mm: (0..BUDGETS.len()).map(|b| quantile(&at(b), 0.9)).collect(),
            reached_3mm: reached.len(),
            episodes_to_3mm_median: median_opt(
                &cs.iter().map(|c| c.episodes_to_3mm).collect::<Vec<_>>(),
            ),
            stayed_3mm: if reached.is_empty() {
                f64::NAN
            } else {
                stayed as f64 / reached.len() as f64
            },
            wall_s_median: quantile(&wall, 0.5),
        });
    }
    out
}

fn markdown(rows: &[Row], pipes: &[PipelineReport], args: &Args, n: usize) -> String {
    let mut s = format!(
        "# The lab workflow on arms the default pipeline never saw\n\n\
         {} targets per arm ({} set, seed {:#x}), reachable on that arm; each returned policy \
         judged by {} fresh plant episodes (mean max-abs final error, mm). Columns: plant \
         episodes spent. `episodes to 3 mm`: median over targets of the episodes the \
         procedure's own evaluations took (∞: not for half the targets within the run: 400 episodes, 2100 for W2's reinforce). `stayed`: of the targets whose \
         judged error reached 3 mm, the share that stayed ≤ 3 mm at every later budget.\n\n\
         Command: `cargo run --release --example lab_workflow -- --out {}{}`. Plant time: one episode \
         is H = 10 periods, 1 s of arm time at 0.1 s per period (plus its reset).\n\n",
        n,
        if args.tuning { "tuning" } else { "held-out" },
        if args.tuning {
            TUNING_SEED
        } else {
            HELD_OUT_SEED
        },
        JUDGE_EPISODES,
        args.out.display(),
        if args.tuning { " --set tuning" } else { "" },
    );
    s.push_str("| arm | method | ");
    for b in BUDGETS {
        s.push_str(&format!("{b} | "));
    }
    s.push_str("p90 at 200 | episodes to 3 mm | stayed |\n|---|---|");
    for _ in 0..BUDGETS.len() + 3 {
        s.push_str("---|");
    }
    s.push('\n');
    for r in rows {
        s.push_str(&format!("| {} | {} | ", r.arm, r.method));
        if r.median_mm.len() == 1 {
            s.push_str(&format!("{:.2} (p90 {:.2}) |", r.median_mm[0], r.p90_mm[0]));
            for _ in 1..BUDGETS.len() {
                s.push_str(" |");
            }
            s.push_str(" | | |\n");
            continue;
        }
        for m in &r.median_mm {
            s.push_str(&format!("{m:.2} | "));
        }
        s.push_str(&format!(
            "{:.2} | {} | {} |\n",
            r.p90_mm[4],
            r.episodes_to_3mm_median
                .map_or("∞".to_string(), |e| format!("{e:.0}")),
            if r.stayed_3mm.is_nan() {
                "–".into()
            } else {
                format!("{:.0} %", 100.0 * r.stayed_3mm)
            }
        ));
    }
    s.push_str("\n| pipeline | babbling (plant time at 0.1 s/sample) | surrogate val RMSE (mm) | meta-iterations | wall (s) |\n|---|---|---|---|---|\n");
    for p in pipes {
        s.push_str(&format!(
            "| {} | {} samples ({:.0} min) | {} | {} | {:.0}{} |\n",
            p.arm,
            p.babble_samples,
            p.babble_plant_s / 60.0,
            p.surrogate_val_rmse_mm
                .map_or("–".into(), |v| format!("{v:.2}")),
            p.meta_iterations,
            p.wall_s,
            if p.reused { " (reused)" } else { "" }
        ));
    }
    s
}

fn main() -> anyhow::Result<()> {
    let args = parse_args()?;
    std::fs::create_dir_all(&args.out)?;
    let env_default = TwinConfig::default();
    let default_pipe = pipeline(
        "default",
        &env_default,
        &args.out.join("pipeline-default"),
        &args,
    )?;
    let ft: FinetuneConfig = match &args.finetune {
        Some(p) => toml::from_str(&std::fs::read_to_string(p)?)
            .with_context(|| format!("--finetune {}", p.display()))?,
        None => FinetuneConfig::default(),
    };
    ft.validate()?;
    let wanted =
        |name: &str| args.only.is_empty() || args.only.iter().any(|o| name.contains(o.as_str()));
    let today = AdaptConfig::default();
    let mut all_rows = Vec::new();
    let mut pipes = vec![default_pipe.report.clone()];
    let mut per_arm = Vec::new();
    for path in &args.arms {
        let arm = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let plant_cfg = TwinConfig::load(path)?;
        let plant = DynamicsSource::open(&format!("twin:{}", path.display()), env_default.clone())?;
        let pipe = pipeline(
            &arm,
            &plant_cfg,
            &args.out.join(format!("pipeline-{arm}")),
            &args,
        )?;
        pipes.push(pipe.report.clone());
        let env_cfg = pipe.env;
        let seed = if args.tuning {
            TUNING_SEED
        } else {
            HELD_OUT_SEED
        };
        let targets: Vec<Position> = TaskDistribution::default()
            .sample(&plant_cfg, args.targets, seed)?
            .iter()
            .map(|t| t.target)
            .collect();
        let mut results = Vec::new();
        for (i, &target) in targets.iter().enumerate() {
            let t0 = Instant::now();
            let floor_mm = floor(&plant_cfg, env_cfg, target)?;
            let (w1, w1_sur) =
                adapt_on_surrogate(&pipe.meta, &pipe.surrogate, env_cfg, target, i as u64)?;
            let (w2, w2_sur) = adapt_on_surrogate(
                &default_pipe.meta,
                &default_pipe.surrogate,
                env_cfg,
                target,
                i as u64,
            )?;
            let rcfg = AdaptConfig {
                seed: i as u64,
                ..ft.reinforce.clone()
            };
            let today_cfg = AdaptConfig {
                seed: i as u64,
                ..today.clone()
            };
            let mut curves = Vec::new();
            let mut rounds = Vec::new();
            let name = "W1 reinforce-today";
            if wanted(name) {
                let c = reinforce(&w1, &plant, env_cfg, target, &today_cfg, false, LAST_BUDGET)?;
                curves.push((name.to_string(), c));
            }
            let name = "W1 reinforce (converge and stay)";
            if wanted(name) {
                let c = reinforce(&w1, &plant, env_cfg, target, &rcfg, true, LAST_BUDGET)?;
                curves.push((name.to_string(), c));
            }
            let name = "W1 target-shift";
            if wanted(name) {
                let (c, r) = target_shift(&w1, &pipe.surrogate, &plant, env_cfg, target, &ft)?;
                curves.push((name.to_string(), c));
                rounds = r;
            }
            // W2 by REINFORCE on the plant from an initialisation alone: the adaptation of
            // `pcm adapt` (20 trajectories per update), run on to W2_EPISODES for the
            // episodes it takes to reach 3 mm.
            let w2cfg = AdaptConfig {
                seed: i as u64,
                ..AdaptConfig::default()
            };
            for (name, init) in [
                ("W2 reinforce from meta-init", &default_pipe.meta),
                ("W2 reinforce from random init", &default_pipe.random),
            ] {
                if wanted(name) {
                    let c = reinforce(init, &plant, env_cfg, target, &w2cfg, true, W2_EPISODES)?;
                    curves.push((name.to_string(), c));
                }
            }
            let name = "W2 target-shift (default surrogate)";
            if wanted(name) {
                let (c, _) =
                    target_shift(&w2, &default_pipe.surrogate, &plant, env_cfg, target, &ft)?;
                curves.push((name.to_string(), c));
            }
            eprintln!(
                "[{arm}] target {}/{} ({:.1}, {:.1}, {:.1}): floor {floor_mm:.2} mm; {} ({:.1} s)",
                i + 1,
                targets.len(),
                target[0],
                target[1],
                target[2],
                curves
                    .iter()
                    .map(|(n, c)| format!(
                        "{n}: {:.2}→{:.2}",
                        c.error_at_budget_mm[0], c.error_at_budget_mm[4]
                    ))
                    .collect::<Vec<_>>()
                    .join(", "),
                t0.elapsed().as_secs_f64()
            );
            results.push(TargetResult {
                target_mm: target,
                floor_mm,
                w1_surrogate_mm: w1_sur,
                w2_surrogate_mm: w2_sur,
                curves,
                target_shift_rounds: rounds,
            });
        }
        all_rows.extend(rows(&arm, &results));
        per_arm.push((arm, targets, results));
    }
    let md = markdown(&all_rows, &pipes, &args, args.targets);
    let json = serde_json::json!({
        "set": if args.tuning { "tuning" } else { "held-out" },
        "budgets": BUDGETS,
        "judge_episodes": JUDGE_EPISODES,
        "finetune": ft,
        "pipelines": pipes,
        "rows": all_rows,
        "arms": per_arm.iter().map(|(a, t, r)| serde_json::json!({"arm": a, "targets_mm": t, "results": r})).collect::<Vec<_>>(),
    });
    let tag = if args.tuning { "lab-tuning" } else { "lab" };
    let text = serde_json::to_string_pretty(&json)?;
    pcm_core::fsio::write_atomic(&args.out.join(format!("{tag}.json")), |w| {
        w.write_all(text.as_bytes())
    })?;
    pcm_core::fsio::write_atomic(&args.out.join(format!("{tag}.md")), |w| {
        w.write_all(md.as_bytes())
    })?;
    println!("{md}");
    Ok(())
}
