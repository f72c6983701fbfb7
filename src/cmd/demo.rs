//! `pcm demo`: the whole pipeline on the twin — babble → train-dynamics → meta-train → adapt,
//! MAML against random initialisation on the paper's Task 1 and Task 2 — into one run directory:
//!
//! ```text
//! DIR/babble.csv                 motor-babbling dataset (twin)
//! DIR/surrogate/                 the LSTM surrogate trained on it (+ train-dynamics.mcap)
//! DIR/meta/                      meta-trained policy checkpoint + train-00000.mcap
//! DIR/adapt-task{1,2}-{maml,random}.mcap
//! DIR/summary.md, summary.json   the comparison table
//! DIR/fig_return_task{1,2}.svg   return against update, both initialisations (paper Fig. 4/9)
//! DIR/fig_position_task{1,2}.svg tip position against step after adaptation (Fig. 5/10)
//! DIR/fig_error_task{1,2}.svg    position error against step after adaptation (Fig. 6/11)
//! ```

mod plot;

use anyhow::Context;
use pcm_env::DynamicsSource;
use pcm_env::{Task, VecEnv, PAPER_TASK_1, PAPER_TASK_2};
use pcm_maml::{AdaptConfig, AdaptSummary, GaussianMlp, MamlConfig, Trainer};
use pcm_surrogate::{self as sur, TrainConfig};
use pcm_twin::babble::{babble, BabbleConfig};
use pcm_twin::Twin;
use pcm_twin::TwinConfig;
use plot::{line_chart, Series};
use serde::Serialize;
use std::path::{Path, PathBuf};

/// Arguments of `pcm demo`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Run directory (created; an existing demo run there is replaced file by file).
    #[arg(long, default_value = "runs/demo")]
    pub out: PathBuf,
    /// `quick` (a few minutes on 2 cores) or `paper` (the paper's sizes; much longer).
    #[arg(long, default_value = "quick")]
    pub preset: String,
    /// Seed of every stage.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Dynamics for meta-training and adaptation: `surrogate` (the paper: the LSTM learned from
    /// babbling) or `twin` (skip the surrogate).
    #[arg(long, default_value = "surrogate")]
    pub train_on: String,
    /// Meta-training iterations (overrides the preset).
    #[arg(long)]
    pub iterations: Option<usize>,
    /// Adaptation updates per run (overrides the preset).
    #[arg(long)]
    pub updates: Option<usize>,
    /// No progress bars.
    #[arg(long)]
    pub quiet: bool,
}

struct Preset {
    babble_samples: usize,
    surrogate_epochs: usize,
    meta: MamlConfig,
    updates: usize,
}

fn preset(name: &str, seed: u64) -> anyhow::Result<Preset> {
    match name {
        // The full pipeline at the defaults except meta-training length: ≈ 3 min on 2 cores.
        "quick" => Ok(Preset {
            babble_samples: 21_000,
            surrogate_epochs: 30,
            meta: MamlConfig {
                iterations: 100,
                seed,
                ..MamlConfig::default()
            },
            updates: 100,
        }),
        // The defaults throughout (300 meta-iterations) and the paper's longer adaptation.
        "paper" => Ok(Preset {
            babble_samples: 21_000,
            surrogate_epochs: 30,
            meta: MamlConfig {
                seed,
                ..MamlConfig::default()
            },
            updates: 200,
        }),
        other => anyhow::bail!("--preset {other:?}: expected `quick` or `paper`"),
    }
}

/// One row of the comparison table.
#[derive(Debug, Serialize)]
struct Row {
    task: String,
    target_mm: [f64; 3],
    init: String,
    updates: usize,
    updates_to_3mm: Option<usize>,
    updates_to_plateau: usize,
    final_error_mm: [f64; 3],
    max_abs_error_mm: f64,
    euclidean_error_mm: f64,
    twin_final_error_mm: [f64; 3],
    twin_max_abs_error_mm: f64,
    wall_s: f64,
}

#[derive(Debug, Serialize)]
struct Summary {
    preset: String,
    seed: u64,
    dynamics: String,
    surrogate_val_rmse_mm: Option<f64>,
    meta_iterations: usize,
    meta_train_s: f64,
    rows: Vec<Row>,
}

fn markdown(s: &Summary) -> String {
    let mut t = format!(
        "# pcm demo ({} preset, seed {})\n\nDynamics for meta-training and adaptation: {}.{}\n\
         Meta-training: {} iterations in {:.1} s.\n\n\
         | task | init | updates to 3 mm | updates to plateau | final error (mm) | max abs (mm) | Euclidean (mm) | on the twin: max abs (mm) | wall (s) |\n\
         |---|---|---|---|---|---|---|---|---|\n",
        s.preset,
        s.seed,
        s.dynamics,
        s.surrogate_val_rmse_mm
            .map_or(String::new(), |r| format!(" Surrogate one-step validation RMSE {r:.2} mm.")),
        s.meta_iterations,
        s.meta_train_s
    );
    for r in &s.rows {
        let e = r.final_error_mm;
        t.push_str(&format!(
            "| {} ({}, {}, {}) | {} | {} | {} | ({:.2}, {:.2}, {:.2}) | {:.2} | {:.2} | {:.2} | {:.2} |\n",
            r.task,
            r.target_mm[0],
            r.target_mm[1],
            r.target_mm[2],
            r.init,
            r.updates_to_3mm
                .map_or(format!("not in {}", r.updates), |u| u.to_string()),
            r.updates_to_plateau,
            e[0],
            e[1],
            e[2],
            r.max_abs_error_mm,
            r.euclidean_error_mm,
            r.twin_max_abs_error_mm,
            r.wall_s
        ));
    }
    t.push_str(
        "\nFinal error: x_H − x* of the mean-action policy after the last update (SPEC §8). \
         \"On the twin\": the same adapted policy run on the physics twin (the transfer gap).\n",
    );
    t
}

fn write_text(path: &Path, text: &str) -> anyhow::Result<()> {
    pcm_core::fsio::write_atomic(path, |w| w.write_all(text.as_bytes()))
        .with_context(|| format!("cannot write {}", path.display()))
}

fn figures(
    dir: &Path,
    tag: &str,
    target: [f64; 3],
    maml: &AdaptSummary,
    random: &AdaptSummary,
) -> anyhow::Result<()> {
    let ret = |s: &AdaptSummary| {
        s.records
            .iter()
            .map(|r| (r.update as f64, r.sampled_return))
            .collect()
    };
    line_chart(
        &dir.join(format!("fig_return_{tag}.svg")),
        &format!("{tag}: return during adaptation"),
        "update",
        "mean sampled return",
        &[
            Series {
                name: "MAML init".into(),
                points: ret(maml),
                color: 0,
                dashed: false,
            },
            Series {
                name: "random init".into(),
                points: ret(random),
                color: 1,
                dashed: false,
            },
        ],
    )?;
    let steps = maml.final_positions.len();
    let mut pos = Vec::new();
    let mut err = Vec::new();
    for (k, axis) in ["x", "y", "z"].iter().enumerate() {
        pos.push(Series {
            name: axis.to_string(),
            points: maml
                .final_positions
                .iter()
                .enumerate()
                .map(|(t, p)| ((t + 1) as f64, p[k]))
                .collect(),
            color: k,
            dashed: false,
        });
        pos.push(Series {
            name: format!("{axis} target"),
            points: vec![(1.0, target[k]), (steps as f64, target[k])],
            color: k,
            dashed: true,
        });
        err.push(Series {
            name: format!("{axis} error"),
            points: maml
                .final_positions
                .iter()
                .enumerate()
                .map(|(t, p)| ((t + 1) as f64, p[k] - target[k]))
                .collect(),
            color: k,
            dashed: false,
        });
    }
    for (name, v) in [("+3 mm", 3.0), ("−3 mm", -3.0)] {
        err.push(Series {
            name: name.into(),
            points: vec![(1.0, v), (steps as f64, v)],
            color: 5,
            dashed: true,
        });
    }
    line_chart(
        &dir.join(format!("fig_position_{tag}.svg")),
        &format!("{tag}: tip position after adaptation (MAML init)"),
        "step",
        "position (mm)",
        &pos,
    )?;
    line_chart(
        &dir.join(format!("fig_error_{tag}.svg")),
        &format!("{tag}: position error after adaptation (MAML init)"),
        "step",
        "error (mm)",
        &err,
    )
}

/// Run the subcommand.
pub fn run(args: Args) -> anyhow::Result<()> {
    let p = preset(&args.preset, args.seed)?;
    let dir = &args.out;
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let t_all = std::time::Instant::now();

    // 1. Motor babbling on the twin.
    eprintln!("[1/4] babbling {} samples on the twin", p.babble_samples);
    let bcfg = BabbleConfig {
        samples: p.babble_samples,
        ..BabbleConfig::default()
    };
    let mut twin = Twin::default();
    let ds = babble(&mut twin, &bcfg, args.seed, |_| {})?;
    ds.write_csv(&dir.join("babble.csv"))?;

    // 2. The LSTM surrogate (or the twin itself).
    let (spec, val_rmse) = match args.train_on.as_str() {
        "twin" => (DynamicsSource::open("twin", TwinConfig::default())?, None),
        "surrogate" => {
            eprintln!(
                "[2/4] training the LSTM surrogate ({} epochs)",
                p.surrogate_epochs
            );
            let tcfg = TrainConfig {
                epochs: p.surrogate_epochs,
                seed: args.seed,
                ..TrainConfig::default()
            };
            let mut log = pcm_log::Logger::create(
                dir.join("train-dynamics.mcap"),
                pcm_log::LoggerOptions::default().with_metadata("command", "demo/train-dynamics"),
            )?;
            let outcome = sur::train(&ds, &tcfg, |e| {
                let t = log.now_ns();
                let _ = log.metrics(
                    t,
                    "train-dynamics",
                    e.epoch as u64,
                    &[
                        ("train_rmse", e.train_rmse),
                        ("val_rmse_norm", e.val_rmse_norm),
                        ("lr", e.lr),
                    ],
                );
                if !args.quiet {
                    eprintln!(
                        "      epoch {}/{}: val RMSE {:.4} (normalised)",
                        e.epoch, e.epochs, e.val_rmse_norm
                    );
                }
                true
            })?;
            log.finish()?;
            let sdir = dir.join("surrogate");
            sur::Surrogate::new(outcome.model).save(&sdir)?;
            (
                DynamicsSource::open(&sdir.to_string_lossy(), TwinConfig::default())?,
                Some(outcome.val_metrics.rmse_mm),
            )
        }
        other => anyhow::bail!("--train-on {other:?}: expected `surrogate` or `twin`"),
    };
    let backend = spec;

    // 3. Meta-training.
    let mut mcfg = p.meta.clone();
    if let Some(n) = args.iterations {
        mcfg.iterations = n;
    }
    eprintln!(
        "[3/4] meta-training on {}: {} iterations × {} tasks",
        backend.describe(),
        mcfg.iterations,
        mcfg.meta_batch
    );
    let meta_dir = dir.join("meta");
    std::fs::create_dir_all(&meta_dir)?;
    let env_cfg = mcfg.env;
    let mut trainer = Trainer::new(mcfg, backend.workspace().clone(), |n| Ok(backend.batch(n)?))?;
    let t_meta = std::time::Instant::now();
    super::meta_train::train_with_progress(&mut trainer, &meta_dir, args.quiet, "meta-train")?;
    let meta_train_s = t_meta.elapsed().as_secs_f64();

    // 4. Adaptation, MAML against random initialisation, on the paper's tasks.
    eprintln!("[4/4] adapting on the paper's Task 1 and Task 2");
    let acfg = AdaptConfig {
        updates: args.updates.unwrap_or(p.updates),
        seed: args.seed,
        alpha: trainer.config().alpha,
        ..AdaptConfig::default()
    };
    let twin_backend = DynamicsSource::open("twin", TwinConfig::default())?;
    let mut rows = Vec::new();
    for (tag, task) in [("task1", PAPER_TASK_1), ("task2", PAPER_TASK_2)] {
        let mut results = Vec::new();
        for init in ["maml", "random"] {
            let mut pol = if init == "maml" {
                trainer.policy().clone()
            } else {
                GaussianMlp::init(
                    trainer.config().arch(),
                    trainer.config().init_log_std,
                    args.seed ^ 0x5EED,
                )?
            };
            let s =
                super::adapt::adapt_on(&backend, &mut pol, env_cfg, task.target, &acfg, |_| {})?;
            super::adapt::write_log(
                &dir.join(format!("adapt-{tag}-{init}.mcap")),
                &s,
                &[("init", init.to_string()), ("dynamics", backend.describe())],
            )?;
            let mut twin_env =
                VecEnv::new(twin_backend.batch(1)?, env_cfg, &[Task::new(task.target)])?;
            let (_, twin_err, _) = pcm_maml::adapt::evaluate(&pol, &mut twin_env, args.seed)?;
            rows.push(Row {
                task: tag.into(),
                target_mm: task.target,
                init: init.into(),
                updates: acfg.updates,
                updates_to_3mm: s.updates_to_3mm,
                updates_to_plateau: s.updates_to_plateau,
                final_error_mm: s.final_error_mm,
                max_abs_error_mm: s.max_abs_error_mm,
                euclidean_error_mm: s.euclidean_error_mm,
                twin_final_error_mm: twin_err,
                twin_max_abs_error_mm: twin_err.iter().fold(0.0, |m: f64, e| m.max(e.abs())),
                wall_s: s.wall_s,
            });
            results.push(s);
        }
        figures(dir, tag, task.target, &results[0], &results[1])?;
    }
    let summary = Summary {
        preset: args.preset.clone(),
        seed: args.seed,
        dynamics: backend.describe(),
        surrogate_val_rmse_mm: val_rmse,
        meta_iterations: trainer.iteration(),
        meta_train_s,
        rows,
    };
    let md = markdown(&summary);
    write_text(&dir.join("summary.md"), &md)?;
    write_text(
        &dir.join("summary.json"),
        &serde_json::to_string_pretty(&summary)?,
    )?;
    println!("{md}");
    println!(
        "run directory: {} ({:.1} s)",
        dir.display(),
        t_all.elapsed().as_secs_f64()
    );
    Ok(())
}
