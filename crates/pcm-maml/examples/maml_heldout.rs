//! The held-out experiment of SPEC §8: meta-train (or resume a checkpoint), then adapt from the
//! meta-initialisation and from random initialisations on held-out targets drawn from p(T) with
//! seed 999 999 (never used in meta-training, whose tasks come from the run's seed), and on the
//! paper's Task 1 and Task 2. Each adapted policy is also run on the twin (the transfer gap),
//! or on the plant `plant=twin:PLANT.toml` (e.g. `plant=twin:arms/stiff.toml`).
//!
//! ```text
//! cargo run --release -p pcm-maml --example maml_heldout -- dir=DIR [dynamics=twin|twin:PLANT.toml|SURROGATE_DIR]
//!     [plant=twin|twin:PLANT.toml]
//!     [iterations=300] [updates=100] [tasks=20] [random=1] [paper=1] [heldout_seed=999999]
//!     [trace=0|1] [train='TOML of MamlConfig fields'] [adapt='TOML of AdaptConfig fields']
//! ```
//!
//! `train` applies to a new run only (a resumed run keeps its checkpoint's configuration);
//! `reward=squared|distance` changes the adaptation environment's reward from the run's.
//! `trace=1` prints each adapted policy's evaluation episode: mean actions and commanded pressures.

use pcm_env::{DynamicsSource, Task, TaskDistribution, VecEnv, PAPER_TASK_1, PAPER_TASK_2};
use pcm_maml::{adapt, run_training, AdaptConfig, GaussianMlp, MamlConfig, MamlError, Trainer};
use pcm_twin::TwinConfig;
use std::collections::HashMap;
use std::path::PathBuf;

fn pct(v: &[f64], q: f64) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(|a, b| a.total_cmp(b));
    v[((v.len() as f64 - 1.0) * q).round() as usize]
}

/// One adaptation's outcome.
struct Outcome {
    to3: Option<usize>,
    at10: f64,
    at60: f64,
    last: f64,
    twin: f64,
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let kv: HashMap<String, String> = std::env::args()
        .skip(1)
        .map(|a| match a.split_once('=') {
            Some((k, v)) => Ok((k.to_string(), v.to_string())),
            None => Err(format!("argument {a:?}: expected key=value")),
        })
        .collect::<Result<_, _>>()?;
    let get = |k: &str, d: &str| kv.get(k).cloned().unwrap_or_else(|| d.to_string());
    let dir = PathBuf::from(get("dir", "/tmp/maml-heldout"));
    let iters: usize = get("iterations", "300").parse()?;
    let updates: usize = get("updates", "100").parse()?;
    let n_tasks: usize = get("tasks", "20").parse()?;
    let with_random = get("random", "1") == "1";
    let with_paper = get("paper", "1") == "1";
    let trace_policy = get("trace", "0") == "1";
    let backend = DynamicsSource::open(&get("dynamics", "twin"), TwinConfig::default())?;
    let twin = DynamicsSource::open(&get("plant", "twin"), TwinConfig::default())?;
    let make = |n: usize| -> Result<_, MamlError> { Ok(backend.batch(n)?) };

    let mut tr = if dir.join("policy.safetensors").exists() {
        Trainer::resume(&dir, Some(iters), backend.workspace().clone(), make)?
    } else {
        let mut cfg: MamlConfig = toml::from_str(&get("train", ""))?;
        cfg.iterations = iters;
        Trainer::new(cfg, backend.workspace().clone(), make)?
    };
    println!("dynamics: {}", backend.describe());
    let t0 = std::time::Instant::now();
    run_training(&mut tr, &dir, None, None, |m| {
        if m.iteration % 20 == 0 {
            println!(
                "it {:4} pre {:8.3} post {:8.3} dist {:6.1} -> {:6.1} kl {:.4} trpo {:.2}s total {:.2}s",
                m.iteration, m.pre_return, m.post_return, m.pre_distance_mm, m.post_distance_mm,
                m.step.kl, m.trpo_s, m.time_s
            );
        }
    })?;
    println!(
        "meta-training: {} iterations, {:.1} s this run",
        tr.iteration(),
        t0.elapsed().as_secs_f64()
    );
    let mut cfg = tr.config().clone();
    if let Some(r) = kv.get("reward") {
        cfg.env.reward = serde_json::from_value(serde_json::Value::String(r.clone()))?;
    }
    let adapt_toml: toml::Table = toml::from_str(&get("adapt", ""))?;
    let mut acfg: AdaptConfig = adapt_toml.clone().try_into()?;
    acfg.updates = updates;
    if !adapt_toml.contains_key("alpha") {
        acfg.alpha = cfg.alpha;
    }
    let ls = tr.policy().log_std_offset();
    println!(
        "meta-policy log-std {:?}\nadaptation {acfg:?}",
        &tr.policy().params()[ls..]
    );

    let heldout_seed: u64 = get("heldout_seed", "999999").parse()?;
    let held_out =
        TaskDistribution::default().sample(backend.workspace(), n_tasks, heldout_seed)?;
    let mut sets: Vec<(&str, Vec<Task>)> = vec![("held-out", held_out)];
    if with_paper {
        sets.push(("paper", vec![PAPER_TASK_1, PAPER_TASK_2]));
    }
    let inits: &[&str] = if with_random {
        &["maml", "random"]
    } else {
        &["maml"]
    };
    for (set, tasks) in sets.iter().filter(|(_, t)| !t.is_empty()) {
        for &init in inits {
            let mut out = Vec::new();
            for (i, task) in tasks.iter().enumerate() {
                let mut pol = if init == "maml" {
                    tr.policy().clone()
                } else {
                    GaussianMlp::<f32>::init(cfg.arch(), cfg.init_log_std, 1000 + i as u64)?
                };
                let n = acfg.trajectories;
                let mut env = VecEnv::new(backend.batch(n)?, cfg.env, &vec![*task; n])?;
                let mut ev = VecEnv::new(backend.batch(1)?, cfg.env, &[*task])?;
                let c = AdaptConfig {
                    seed: acfg.seed + i as u64,
                    ..acfg.clone()
                };
                let s = adapt(&mut pol, &mut env, &mut ev, &c, |_| {})?;
                if trace_policy {
                    // The adapted mean policy's evaluation episode: its unclipped mean actions
                    // and the commanded pressures they lead to (kPa), step by step.
                    let r = pcm_maml::rollout(&mut ev, &pol, 7, pcm_maml::ActionMode::Mean)?;
                    for t in 0..r.horizon {
                        let a = &r.actions[t * r.act_dim..(t + 1) * r.act_dim];
                        println!(
                            "  t {t} mean action {:?} command {:?}",
                            a.iter()
                                .map(|v| (v * 100.0).round() / 100.0)
                                .collect::<Vec<_>>(),
                            r.commands[t].map(|u| u.round())
                        );
                    }
                }
                let mut tw = VecEnv::new(twin.batch(1)?, cfg.env, &[*task])?;
                let (_, e_twin, _) = pcm_maml::adapt::evaluate(&pol, &mut tw, 7)?;
                let o = Outcome {
                    to3: s.updates_to_3mm,
                    at10: s.records.get(10).map_or(f64::NAN, |r| r.max_abs_error_mm),
                    at60: s.records.get(60).map_or(f64::NAN, |r| r.max_abs_error_mm),
                    last: s.max_abs_error_mm,
                    twin: e_twin.iter().fold(0.0, |m, e| f64::max(m, e.abs())),
                };
                let trace: Vec<String> = s
                    .records
                    .iter()
                    .step_by(if updates <= 100 { 5 } else { 10 })
                    .map(|r| format!("{:.1}", r.max_abs_error_mm))
                    .collect();
                println!(
                    "{set} {init} {i:2} {:?}: to3mm {:?} final {:.2} twin {:.2} at10 {:.2} | {}",
                    task.target.map(|v| v.round()),
                    o.to3,
                    o.last,
                    o.twin,
                    o.at10,
                    trace.join(" ")
                );
                out.push(o);
            }
            let to3: Vec<f64> = out
                .iter()
                .map(|o| o.to3.map_or(f64::INFINITY, |u| u as f64))
                .collect();
            let col = |f: fn(&Outcome) -> f64| out.iter().map(f).collect::<Vec<_>>();
            let (at10, at60, last, tw) = (
                col(|o| o.at10),
                col(|o| o.at60),
                col(|o| o.last),
                col(|o| o.twin),
            );
            let within = |n: f64| to3.iter().filter(|&&u| u <= n).count();
            println!(
                "SUMMARY {set} {init}: reached 3 mm {}/{} (within 20: {}, within 100: {}); \
                 updates to 3 mm median {} p90 {}; max|e| at update 10 median {:.2} p90 {:.2}; \
                 at update 60 median {:.2} p90 {:.2}; final ({updates}) median {:.2} p90 {:.2}; \
                 on the twin median {:.2} p90 {:.2} mm",
                to3.iter().filter(|u| u.is_finite()).count(),
                out.len(),
                within(20.0),
                within(100.0),
                pct(&to3, 0.5),
                pct(&to3, 0.9),
                pct(&at10, 0.5),
                pct(&at10, 0.9),
                pct(&at60, 0.5),
                pct(&at60, 0.9),
                pct(&last, 0.5),
                pct(&last, 0.9),
                pct(&tw, 0.5),
                pct(&tw, 0.9)
            );
        }
    }
    Ok(())
}
