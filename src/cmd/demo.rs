//! `pcm demo`: the whole pipeline on the twin — babble → train-dynamics → meta-train → adapt,
//! MAML against random initialisation on the paper's Task 1 and Task 2 and on a held-out set of
//! targets drawn from p(T) with a fixed seed ([`HELD_OUT_SEED`], used nowhere for tuning) — into
//! one run directory. Every figure is written as both `.png` and `.svg`:
//!
//! ```text
//! DIR/babble.csv                  motor-babbling dataset (twin)
//! DIR/surrogate/                  the LSTM surrogate trained on it (+ train-dynamics.mcap)
//! DIR/meta/                       meta-trained policy checkpoint + train-00000.mcap
//! DIR/adapt-task{1,2}-{maml,random}.mcap
//! DIR/summary.md, summary.json    the comparison tables (paper tasks, held-out set)
//! DIR/fig_adaptation.*            max abs error against update, both inits: held-out median and
//!                                 p10–p90 band, the paper's tasks as their own lines (Fig. 4/9)
//! DIR/fig_meta_training.*         return and final distance before/after the inner step per
//!                                 meta-iteration
//! DIR/fig_return_task{1,2}.*      sampled return against update, both inits
//! DIR/fig_error_task{1,2}.*       per-axis error against step after adaptation, full range and
//!                                 zoomed to the final error with the ±3 mm band (Fig. 6/11)
//! DIR/fig_arm_task{1,2}.*         the backbone at the episode's last step before and after
//!                                 adaptation (MAML init), x–z and y–z projections, with the target
//! ```

mod arm;
mod plot;

use anyhow::Context;
use pcm_core::{Position, Pressures};
use pcm_env::DynamicsSource;
use pcm_env::{EnvConfig, Task, TaskDistribution, VecEnv, PAPER_TASK_1, PAPER_TASK_2};
use pcm_maml::plant::{max_abs, FinetuneConfig};
use pcm_maml::rollout::derive_seed;
use pcm_maml::{ActionMode, AdaptConfig, AdaptSummary, GaussianMlp, MamlConfig, Trainer};
use pcm_surrogate::{self as sur, TrainConfig};
use pcm_twin::babble::{babble, BabbleConfig};
use pcm_twin::Twin;
use pcm_twin::TwinConfig;
use plot::{colors, Band, Figure, Panel, Series, Style};
use plotters::prelude::SeriesLabelPosition;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// Seed of the demo's held-out targets, drawn from p(T) (SPEC §6, §8). No setting anywhere was
/// tuned on this set: the adaptation defaults were chosen on the seeds of
/// bench/results/maml-heldout (999999, 4444444, 7777777, 20261212).
pub const HELD_OUT_SEED: u64 = 0x5EED_DE40;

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
    /// Held-out targets drawn from p(T) with the fixed held-out seed (overrides the preset; 0:
    /// only the paper's tasks).
    #[arg(long)]
    pub held_out: Option<usize>,
    /// No progress bars.
    #[arg(long)]
    pub quiet: bool,
}

struct Preset {
    babble_samples: usize,
    surrogate_epochs: usize,
    meta: MamlConfig,
    updates: usize,
    held_out: usize,
}

fn preset(name: &str, seed: u64) -> anyhow::Result<Preset> {
    match name {
        // The full pipeline at the defaults.
        "quick" => Ok(Preset {
            babble_samples: 21_000,
            surrogate_epochs: 30,
            meta: MamlConfig {
                iterations: 100,
                seed,
                ..MamlConfig::default()
            },
            updates: 100,
            held_out: 8,
        }),
        // The paper's meta-training (one inner step, 300 iterations) and its longer adaptation.
        "paper" => Ok(Preset {
            babble_samples: 21_000,
            surrogate_epochs: 30,
            meta: MamlConfig {
                seed,
                ..MamlConfig::paper()
            },
            updates: 200,
            held_out: 20,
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
    /// On the twin after fine-tuning on it by target shift (surrogate runs only), mm.
    twin_finetuned_max_abs_error_mm: Option<f64>,
    /// Twin episodes that fine-tuning spent.
    finetune_episodes: Option<usize>,
    wall_s: f64,
}

/// One initialisation over the held-out set.
#[derive(Debug, Serialize)]
struct HeldOutInit {
    init: String,
    /// Targets whose max abs error reached ≤ 3 mm within the updates.
    reached_3mm: usize,
    /// Median over the targets of updates to 3 mm (a target that never reached counts as
    /// never: `None` once half of them did not).
    updates_to_3mm_median: Option<f64>,
    final_max_abs_error_mm_median: f64,
    final_max_abs_error_mm_p90: f64,
    /// On the twin after fine-tuning on it (target shift, surrogate runs only): median and
    /// p90 over the targets, mm.
    twin_finetuned_max_abs_error_mm_median: Option<f64>,
    twin_finetuned_max_abs_error_mm_p90: Option<f64>,
    /// Per target, in the order of `targets_mm`.
    updates_to_3mm: Vec<Option<usize>>,
    final_max_abs_error_mm: Vec<f64>,
}

#[derive(Debug, Serialize)]
struct HeldOut {
    seed: u64,
    targets_mm: Vec<[f64; 3]>,
    inits: Vec<HeldOutInit>,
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
    held_out: HeldOut,
}

fn markdown(s: &Summary) -> String {
    let mut t = format!(
        "# pcm demo ({} preset, seed {})\n\nDynamics for meta-training and adaptation: {}.{}\n\
         Meta-training: {} iterations in {:.1} s.\n\n\
         | task | init | updates to 3 mm | updates to plateau | final error (mm) | max abs (mm) | Euclidean (mm) | on the twin: max abs (mm) | on the twin after fine-tuning (episodes) | wall (s) |\n\
         |---|---|---|---|---|---|---|---|---|---|\n",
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
            "| {} ({}, {}, {}) | {} | {} | {} | ({:.2}, {:.2}, {:.2}) | {:.2} | {:.2} | {:.2} | {} | {:.2} |\n",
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
            match (r.twin_finetuned_max_abs_error_mm, r.finetune_episodes) {
                (Some(e), Some(n)) => format!("{e:.2} ({n})"),
                _ => "–".into(),
            },
            r.wall_s
        ));
    }
    let h = &s.held_out;
    if !h.targets_mm.is_empty() {
        t.push_str(&format!(
            "\n## Held-out targets\n\n{} targets drawn from p(T) with seed {} (used nowhere for tuning).\n\n\
             | init | reached 3 mm | updates to 3 mm, median | final max abs (mm), median | p90 | on the twin after fine-tuning ({FINETUNE_EPISODES} episodes at most): median | p90 |\n\
             |---|---|---|---|---|---|---|\n",
            h.targets_mm.len(),
            h.seed
        ));
        for i in &h.inits {
            t.push_str(&format!(
                "| {} | {}/{} | {} | {:.2} | {:.2} | {} | {} |\n",
                i.init,
                i.reached_3mm,
                h.targets_mm.len(),
                i.updates_to_3mm_median
                    .map_or("not reached".to_string(), |m| format!("{m}")),
                i.final_max_abs_error_mm_median,
                i.final_max_abs_error_mm_p90,
                i.twin_finetuned_max_abs_error_mm_median
                    .map_or("–".into(), |e| format!("{e:.2}")),
                i.twin_finetuned_max_abs_error_mm_p90
                    .map_or("–".into(), |e| format!("{e:.2}")),
            ));
        }
    }
    t.push_str(
        "\nFinal error: x_H − x* of the mean-action policy the adaptation returns, the best it \
         evaluated (SPEC §8). \"On the twin\": the same adapted policy run on the physics twin \
         (the transfer gap). \"After fine-tuning\": the twin as the plant, target shift against \
         the surrogate (`pcm run-hw finetune`'s default), the best its twin evaluations saw, and \
         the twin episodes it spent.\n",
    );
    t
}

fn write_text(path: &Path, text: &str) -> anyhow::Result<()> {
    pcm_core::fsio::write_atomic(path, |w| w.write_all(text.as_bytes()))
        .with_context(|| format!("cannot write {}", path.display()))
}

/// Quantile `q` ∈ [0, 1] of `v` (linear between order statistics; NaN when empty).
fn quantile(v: &[f64], q: f64) -> f64 {
    let mut s: Vec<f64> = v.iter().copied().filter(|x| !x.is_nan()).collect();
    if s.is_empty() {
        return f64::NAN;
    }
    s.sort_by(f64::total_cmp);
    let pos = q.clamp(0.0, 1.0) * (s.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    s[lo] + (pos - lo as f64) * (s[hi] - s[lo])
}

/// Median of updates to 3 mm with "never" as +∞: `None` when the median is "never".
fn median_updates(u: &[Option<usize>]) -> Option<f64> {
    let v: Vec<f64> = u
        .iter()
        .map(|x| x.map_or(f64::INFINITY, |n| n as f64))
        .collect();
    Some(quantile(&v, 0.5)).filter(|m| m.is_finite())
}

/// One adaptation run and what the figures need of it.
struct Run {
    summary: AdaptSummary,
    /// Commands of the mean-action episode before (the initialisation) and after adaptation.
    commands_before: Vec<Pressures>,
    commands_after: Vec<Pressures>,
    /// Final tip of those episodes on the adaptation dynamics (mm).
    tip_before: Position,
    tip_after: Position,
    /// The adapted policy's final error on the twin.
    twin_error_mm: [f64; 3],
    /// After fine-tuning on the twin by target shift (adapted on a surrogate only): the best
    /// max-abs error its twin evaluations saw (mm) and the twin episodes it spent.
    finetuned: Option<(f64, usize)>,
}

/// Twin episodes the demo's fine-tuning may spend per target.
const FINETUNE_EPISODES: usize = 20;

/// The mean-action episode of `pol` on `backend` (seed as in the adaptation's evaluations):
/// its commands and its final tip.
fn episode(
    backend: &DynamicsSource,
    env_cfg: EnvConfig,
    target: Position,
    pol: &GaussianMlp<f32>,
    seed: u64,
) -> anyhow::Result<(Vec<Pressures>, Position)> {
    let mut env = VecEnv::new(backend.batch(1)?, env_cfg, &[Task::new(target)])?;
    let r = pcm_maml::rollout(&mut env, pol, seed, ActionMode::Mean)?;
    let h = r.horizon;
    Ok((r.commands[..h].to_vec(), r.positions[h - 1]))
}

struct Ctx<'a> {
    backend: &'a DynamicsSource,
    twin: &'a DynamicsSource,
    env_cfg: EnvConfig,
    acfg: &'a AdaptConfig,
}

fn adapt_one(
    c: &Ctx,
    init: &GaussianMlp<f32>,
    target: Position,
    with_episodes: bool,
) -> anyhow::Result<(Run, GaussianMlp<f32>)> {
    let mut pol = init.clone();
    let summary = super::adapt::adapt_on(c.backend, &mut pol, c.env_cfg, target, c.acfg, |_| {})?;
    let mut twin_env = VecEnv::new(c.twin.batch(1)?, c.env_cfg, &[Task::new(target)])?;
    let (_, twin_error_mm, _) = pcm_maml::adapt::evaluate(&pol, &mut twin_env, c.acfg.seed)?;
    // The sim-to-real step on the twin as the plant: target shift against the surrogate.
    let finetuned = match c.backend.surrogate_dir() {
        Some(_) => {
            let cfg = FinetuneConfig {
                episodes: FINETUNE_EPISODES,
                ..FinetuneConfig::default()
            };
            let n = cfg.surrogate.trajectories;
            let task = Task::new(target);
            let mut env = VecEnv::new(c.backend.batch(n)?, c.env_cfg, &vec![task; n])?;
            let mut ev = VecEnv::new(c.backend.batch(1)?, c.env_cfg, &[task])?;
            let mut tuned = pol.clone();
            let state = pcm_maml::plant::target_shift(
                &mut tuned,
                None,
                target,
                &mut env,
                &mut ev,
                &cfg,
                pcm_maml::plant::episodes_on(&mut twin_env, cfg.eval_episodes, c.acfg.seed),
                |_, _, _| Ok(true),
            )?;
            state.best.map(|(_, e)| (e, state.episodes))
        }
        None => None,
    };
    let seed = derive_seed(c.acfg.seed, &[u64::MAX]);
    let ((commands_before, tip_before), (commands_after, tip_after)) = if with_episodes {
        (
            episode(c.backend, c.env_cfg, target, init, seed)?,
            episode(c.backend, c.env_cfg, target, &pol, seed)?,
        )
    } else {
        ((Vec::new(), [f64::NAN; 3]), (Vec::new(), [f64::NAN; 3]))
    };
    Ok((
        Run {
            summary,
            commands_before,
            commands_after,
            tip_before,
            tip_after,
            twin_error_mm,
            finetuned,
        },
        pol,
    ))
}

fn curve(s: &AdaptSummary, f: impl Fn(&pcm_maml::UpdateRecord) -> f64) -> Vec<(f64, f64)> {
    s.records.iter().map(|r| (r.update as f64, f(r))).collect()
}

/// Error floor of the log-scale adaptation figure (mm).
const LOG_FLOOR_MM: f64 = 0.05;

fn fig_adaptation(
    dir: &Path,
    paper: &[(&str, [&Run; 2])],
    held: &[Vec<Run>; 2],
    dynamics: &str,
) -> anyhow::Result<()> {
    let mut p = Panel::new(
        &format!("max abs final error during adaptation (on {dynamics})"),
        "adaptation update",
        "max abs error (mm, log scale)",
    );
    p.log_y = true;
    let n_held = held[0].len();
    for (k, (name, color)) in [("MAML init", colors::MAML), ("random init", colors::RANDOM)]
        .into_iter()
        .enumerate()
    {
        let runs = &held[k];
        if let Some(first) = runs.first() {
            let updates: Vec<f64> = first
                .summary
                .records
                .iter()
                .map(|r| r.update as f64)
                .collect();
            let at = |u: usize, q: f64| {
                let v: Vec<f64> = runs
                    .iter()
                    .map(|r| r.summary.records[u].max_abs_error_mm.max(LOG_FLOOR_MM))
                    .collect();
                quantile(&v, q)
            };
            let band = |q: f64| -> Vec<(f64, f64)> {
                updates
                    .iter()
                    .enumerate()
                    .map(|(u, &x)| (x, at(u, q)))
                    .collect()
            };
            p.bands.push(Band {
                name: format!("{name}: held-out p10–p90"),
                lo: band(0.1),
                hi: band(0.9),
                color,
            });
            p.series.push(Series {
                name: format!("{name}: held-out median ({n_held} targets)"),
                points: band(0.5),
                color,
                style: Style::Solid,
            });
        }
    }
    let shades = [
        [colors::MAML_T1, colors::RANDOM_T1],
        [colors::MAML_T2, colors::RANDOM_T2],
    ];
    for (t, (tag, runs)) in paper.iter().enumerate() {
        for (k, init) in ["MAML init", "random init"].iter().enumerate() {
            p.series.push(Series {
                name: format!("{init}: {}", task_name(tag)),
                points: curve(&runs[k].summary, |r| r.max_abs_error_mm.max(LOG_FLOOR_MM)),
                color: shades[t % 2][k],
                style: if t == 0 { Style::Thin } else { Style::Dashed },
            });
        }
    }
    let last = paper
        .first()
        .map_or(1.0, |(_, r)| r[0].summary.records.len().max(2) as f64 - 1.0);
    p.series.push(Series {
        name: "3 mm".into(),
        points: vec![(0.0, 3.0), (last, 3.0)],
        color: colors::TARGET,
        style: Style::Dashed,
    });
    p.legend = SeriesLabelPosition::UpperRight;
    plot::write(
        dir,
        "fig_adaptation",
        &Figure {
            title: "Adaptation: MAML against random initialisation".into(),
            size: (1200, 800),
            cols: 1,
            panels: vec![p],
        },
    )
}

fn task_name(tag: &str) -> String {
    match tag {
        "task1" => "Task 1 (0, 80, 740)".into(),
        "task2" => "Task 2 (22, −166, 736)".into(),
        t => t.into(),
    }
}

/// Meta-training metrics per iteration, read back from the run's `/train/metrics`.
fn meta_metrics(
    path: &Path,
) -> anyhow::Result<Vec<(u64, std::collections::BTreeMap<String, f64>)>> {
    let file =
        pcm_log::LogFile::open(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut out = Vec::new();
    for m in file.messages() {
        let m = m?;
        if m.topic() != "/train/metrics" {
            continue;
        }
        let msg: pcm_log::MetricsMsg = serde_json::from_slice(&m.data)
            .with_context(|| format!("{}: a /train/metrics message", path.display()))?;
        if msg.source == "meta-train" {
            out.push((msg.iteration, msg.metrics));
        }
    }
    Ok(out)
}

fn fig_meta_training(dir: &Path, log: &Path, dynamics: &str) -> anyhow::Result<()> {
    let rows = meta_metrics(log)?;
    let get = |k: &str| -> Vec<(f64, f64)> {
        rows.iter()
            .filter_map(|(i, m)| m.get(k).map(|v| (*i as f64, *v)))
            .collect()
    };
    let mut ret = Panel::new(
        "mean return of the meta-batch's tasks",
        "meta-iteration",
        "mean return per episode",
    );
    ret.legend = SeriesLabelPosition::LowerRight;
    let mut dist = Panel::new(
        "mean final distance to the target",
        "meta-iteration",
        "distance (mm)",
    );
    for (p, key, unit) in [(&mut ret, "return", ""), (&mut dist, "distance_mm", "")] {
        let _ = unit;
        p.series.push(Series {
            name: "before the inner update (meta-policy)".into(),
            points: get(&format!("pre_{key}")),
            color: colors::GREY,
            style: Style::LineDots,
        });
        p.series.push(Series {
            name: "after the inner update (post-adaptation)".into(),
            points: get(&format!("post_{key}")),
            color: colors::MAML,
            style: Style::LineDots,
        });
    }
    plot::write(
        dir,
        "fig_meta_training",
        &Figure {
            title: format!("Meta-training on {dynamics} ({} iterations)", rows.len()),
            size: (1200, 900),
            cols: 1,
            panels: vec![ret, dist],
        },
    )
}

fn fig_return(dir: &Path, tag: &str, runs: [&Run; 2]) -> anyhow::Result<()> {
    let mut p = Panel::new(
        &format!("{}: sampled return during adaptation", task_name(tag)),
        "adaptation update",
        "mean sampled return per episode",
    );
    p.legend = SeriesLabelPosition::LowerRight;
    for (k, (name, color)) in [("MAML init", colors::MAML), ("random init", colors::RANDOM)]
        .into_iter()
        .enumerate()
    {
        p.series.push(Series {
            name: name.into(),
            points: curve(&runs[k].summary, |r| r.sampled_return),
            color,
            style: Style::Solid,
        });
    }
    plot::write(
        dir,
        &format!("fig_return_{tag}"),
        &Figure {
            title: format!("Return during adaptation, {}", task_name(tag)),
            size: (1000, 650),
            cols: 1,
            panels: vec![p],
        },
    )
}

fn fig_error(dir: &Path, tag: &str, target: Position, runs: [&Run; 2]) -> anyhow::Result<()> {
    let axes = [("x", colors::X), ("y", colors::Y), ("z", colors::Z)];
    let mut panels = Vec::new();
    for zoom in [false, true] {
        for (k, init) in ["MAML init", "random init"].iter().enumerate() {
            let s = &runs[k].summary;
            let steps = s.final_positions.len().max(1) as f64;
            let fin = max_abs(&s.final_error_mm);
            let title = if zoom {
                format!(
                    "{init}, zoomed: final error ({:.2}, {:.2}, {:.2}) mm",
                    s.final_error_mm[0], s.final_error_mm[1], s.final_error_mm[2]
                )
            } else {
                format!(
                    "{init} after {} updates: whole episode",
                    s.records.len().saturating_sub(1)
                )
            };
            let mut p = Panel::new(&title, "step in the episode (0.1 s)", "error x − x* (mm)");
            p.x_range = Some((0.5, steps + 0.5));
            if zoom {
                let lim = (1.6 * fin).max(5.0);
                p.y_range = Some((-lim, lim));
                p.legend = SeriesLabelPosition::LowerRight;
            }
            p.bands.push(Band {
                name: "±3 mm".into(),
                lo: vec![(0.5, -3.0), (steps + 0.5, -3.0)],
                hi: vec![(0.5, 3.0), (steps + 0.5, 3.0)],
                color: colors::Y,
            });
            for (a, (axis, color)) in axes.iter().enumerate() {
                p.series.push(Series {
                    name: format!("{axis} error"),
                    points: s
                        .final_positions
                        .iter()
                        .enumerate()
                        .map(|(t, q)| ((t + 1) as f64, q[a] - target[a]))
                        .collect(),
                    color: *color,
                    style: Style::LineDots,
                });
            }
            p.series.push(Series {
                name: String::new(),
                points: vec![(0.5, 0.0), (steps + 0.5, 0.0)],
                color: colors::GREY,
                style: Style::Thin,
            });
            panels.push(p);
        }
    }
    plot::write(
        dir,
        &format!("fig_error_{tag}"),
        &Figure {
            title: format!(
                "Per-axis error of the mean-action episode after adaptation, {}",
                task_name(tag)
            ),
            size: (1400, 1000),
            cols: 2,
            panels,
        },
    )
}

fn fig_arm(
    dir: &Path,
    tag: &str,
    target: Position,
    run: &Run,
    dynamics: &str,
    seed: u64,
) -> anyhow::Result<()> {
    let before = arm::replay(&run.commands_before, seed)?;
    let after = arm::replay(&run.commands_after, seed)?;
    let on_twin = dynamics == "twin";
    let mut panels = Vec::new();
    for (h, hname) in [(0usize, "x"), (1usize, "y")] {
        let mut p = Panel::new(
            &format!("{hname}–z projection"),
            &format!("{hname} (mm)"),
            "z (mm)",
        );
        p.equal_aspect = true;
        p.legend = SeriesLabelPosition::UpperLeft;
        let proj =
            |pts: &[Position]| -> Vec<(f64, f64)> { pts.iter().map(|q| (q[h], q[2])).collect() };
        // Lateral range: the arm's whole reach (±250 mm) and whatever the poses need.
        let lateral = before
            .sections
            .iter()
            .chain(after.sections.iter())
            .flatten()
            .map(|q| q[h].abs())
            .fold(250.0f64, f64::max)
            .max(target[h].abs() + 20.0);
        p.x_range = Some((-lateral, lateral));
        p.y_range = Some((-20.0, 1010.0));
        for (shape, name, color, style) in [
            (
                &before,
                "before adaptation (MAML init)",
                colors::GREY,
                Style::Dashed,
            ),
            (&after, "after adaptation", colors::MAML, Style::Solid),
        ] {
            for (j, sec) in shape.sections.iter().enumerate() {
                p.series.push(Series {
                    name: if j == 0 {
                        format!("{name}: backbone")
                    } else {
                        String::new()
                    },
                    points: proj(sec),
                    color,
                    style,
                });
            }
            p.series.push(Series {
                name: String::new(),
                points: vec![
                    (shape.sections[0]
                        .last()
                        .map_or((0.0, 0.0), |q| (q[h], q[2]))),
                ],
                color,
                style: Style::Dots,
            });
        }
        if !on_twin {
            p.series.push(Series {
                name: format!("tip before adaptation on {dynamics}"),
                points: vec![(run.tip_before[h], run.tip_before[2])],
                color: colors::GREY,
                style: Style::Dots,
            });
            p.series.push(Series {
                name: format!("tip after adaptation on {dynamics}"),
                points: vec![(run.tip_after[h], run.tip_after[2])],
                color: colors::RANDOM,
                style: Style::Dots,
            });
        }
        p.series.push(Series {
            name: "target".into(),
            points: vec![(target[h], target[2])],
            color: colors::TARGET,
            style: Style::Crosses,
        });
        panels.push(p);
    }
    let tip = after.tip();
    let d = [tip[0] - target[0], tip[1] - target[1], tip[2] - target[2]];
    plot::write(
        dir,
        &format!("fig_arm_{tag}"),
        &Figure {
            title: format!(
                "{}, MAML init: the arm at the last step (twin; dots: section joints); \
                 tip − target after: ({:.1}, {:.1}, {:.1}) mm",
                task_name(tag),
                d[0],
                d[1],
                d[2]
            ),
            size: (1400, 1000),
            cols: 2,
            panels,
        },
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

    // 4. Adaptation, MAML against random initialisation, on the paper's tasks and on the
    //    held-out targets.
    let n_held = args.held_out.unwrap_or(p.held_out);
    let held_targets: Vec<Position> = TaskDistribution::default()
        .sample(backend.workspace(), n_held, HELD_OUT_SEED)?
        .iter()
        .map(|t| t.target)
        .collect();
    eprintln!(
        "[4/4] adapting on the paper's Task 1 and Task 2 and on {} held-out targets \
         (p(T), seed {HELD_OUT_SEED}, used nowhere for tuning):",
        held_targets.len()
    );
    for t in &held_targets {
        eprintln!("      held out: ({:.1}, {:.1}, {:.1}) mm", t[0], t[1], t[2]);
    }
    let acfg = AdaptConfig {
        updates: args.updates.unwrap_or(p.updates),
        seed: args.seed,
        alpha: trainer.config().alpha,
        ..AdaptConfig::default()
    };
    let twin_backend = DynamicsSource::open("twin", TwinConfig::default())?;
    let ctx = Ctx {
        backend: &backend,
        twin: &twin_backend,
        env_cfg,
        acfg: &acfg,
    };
    let inits = [
        ("maml", trainer.policy().clone()),
        (
            "random",
            GaussianMlp::init(
                trainer.config().arch(),
                trainer.config().init_log_std,
                args.seed ^ 0x5EED,
            )?,
        ),
    ];
    let mut rows = Vec::new();
    let mut paper_runs: Vec<(&str, Vec<Run>)> = Vec::new();
    for (tag, task) in [("task1", PAPER_TASK_1), ("task2", PAPER_TASK_2)] {
        let mut results = Vec::new();
        for (init, init_pol) in &inits {
            let (run, adapted) = adapt_one(&ctx, init_pol, task.target, true)?;
            let s = &run.summary;
            // The arm's scene through the adapted policy's final episode, as `pcm adapt` logs it.
            let scene =
                super::adapt::final_episode_scene(&backend, &adapted, env_cfg, task.target, &acfg)?;
            super::adapt::write_log_with_scene(
                &dir.join(format!("adapt-{tag}-{init}.mcap")),
                s,
                &[("init", init.to_string()), ("dynamics", backend.describe())],
                Some(&scene),
            )?;
            rows.push(Row {
                task: tag.into(),
                target_mm: task.target,
                init: init.to_string(),
                updates: acfg.updates,
                updates_to_3mm: s.updates_to_3mm,
                updates_to_plateau: s.updates_to_plateau,
                final_error_mm: s.final_error_mm,
                max_abs_error_mm: s.max_abs_error_mm,
                euclidean_error_mm: s.euclidean_error_mm,
                twin_final_error_mm: run.twin_error_mm,
                twin_max_abs_error_mm: max_abs(&run.twin_error_mm),
                twin_finetuned_max_abs_error_mm: run.finetuned.map(|f| f.0),
                finetune_episodes: run.finetuned.map(|f| f.1),
                wall_s: s.wall_s,
            });
            results.push(run);
        }
        paper_runs.push((tag, results));
    }
    let mut held: [Vec<Run>; 2] = [Vec::new(), Vec::new()];
    for (k, (_, init_pol)) in inits.iter().enumerate() {
        for t in &held_targets {
            held[k].push(adapt_one(&ctx, init_pol, *t, false)?.0);
        }
    }
    let held_out = HeldOut {
        seed: HELD_OUT_SEED,
        targets_mm: held_targets.clone(),
        inits: inits
            .iter()
            .zip(&held)
            .map(|((name, _), runs)| {
                let u: Vec<Option<usize>> = runs.iter().map(|r| r.summary.updates_to_3mm).collect();
                let e: Vec<f64> = runs.iter().map(|r| r.summary.max_abs_error_mm).collect();
                let ft: Vec<f64> = runs
                    .iter()
                    .filter_map(|r| r.finetuned.map(|f| f.0))
                    .collect();
                let q = |p: f64| (!ft.is_empty()).then(|| quantile(&ft, p));
                HeldOutInit {
                    twin_finetuned_max_abs_error_mm_median: q(0.5),
                    twin_finetuned_max_abs_error_mm_p90: q(0.9),
                    init: name.to_string(),
                    reached_3mm: u.iter().flatten().count(),
                    updates_to_3mm_median: median_updates(&u),
                    final_max_abs_error_mm_median: quantile(&e, 0.5),
                    final_max_abs_error_mm_p90: quantile(&e, 0.9),
                    updates_to_3mm: u,
                    final_max_abs_error_mm: e,
                }
            })
            .collect(),
    };

    // Figures.
    let dyn_name = match args.train_on.as_str() {
        "twin" => "twin".to_string(),
        _ => "the LSTM surrogate".to_string(),
    };
    let paper_refs: Vec<(&str, [&Run; 2])> = paper_runs
        .iter()
        .map(|(tag, r)| (*tag, [&r[0], &r[1]]))
        .collect();
    fig_adaptation(dir, &paper_refs, &held, &dyn_name)?;
    fig_meta_training(dir, &meta_dir.join("train-00000.mcap"), &dyn_name)?;
    for ((tag, runs), (_, task)) in paper_refs
        .iter()
        .zip([("task1", PAPER_TASK_1), ("task2", PAPER_TASK_2)])
    {
        fig_return(dir, tag, *runs)?;
        fig_error(dir, tag, task.target, *runs)?;
        fig_arm(dir, tag, task.target, runs[0], &args.train_on, args.seed)?;
    }
    let summary = Summary {
        preset: args.preset.clone(),
        seed: args.seed,
        dynamics: backend.describe(),
        surrogate_val_rmse_mm: val_rmse,
        meta_iterations: trainer.iteration(),
        meta_train_s,
        rows,
        held_out,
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
