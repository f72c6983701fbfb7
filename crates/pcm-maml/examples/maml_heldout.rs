//! The held-out experiment of SPEC §8 on the twin: meta-train (or load a checkpoint), then
//! adapt from the meta-initialisation and from a random one on 20 held-out targets drawn from
//! p(T) with a fixed seed; report updates to 3 mm (median, p90) and final errors.
//!
//! `cargo run --release -p pcm-maml --example maml_heldout -- DIR ITERATIONS UPDATES [TASKS]
//! [OBS_MODE]` (DIR: checkpoint directory; training resumes there if it holds one; OBS_MODE
//! `pressures` (paper, default) or `pressures_position`).

use pcm_dynamics::twin::{Twin, TwinConfig};
use pcm_env::{ParBatch, TaskDistribution, VecEnv};
use pcm_maml::{adapt, run_training, AdaptConfig, GaussianMlp, MamlConfig, MamlError, Trainer};
use std::path::Path;

fn pct(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let i = ((v.len() as f64 - 1.0) * q).round() as usize;
    v[i]
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a: Vec<String> = std::env::args().collect();
    let dir = Path::new(a.get(1).map_or("/tmp/maml-heldout", |s| s.as_str())).to_path_buf();
    let iters: usize = a.get(2).map_or(Ok(100), |s| s.parse())?;
    let updates: usize = a.get(3).map_or(Ok(300), |s| s.parse())?;
    let n_tasks: usize = a.get(4).map_or(Ok(20), |s| s.parse())?;
    let obs_mode = pcm_env::ObsMode::from_name(a.get(5).map_or("pressures", |s| s.as_str()))?;
    let make =
        |n: usize| -> Result<ParBatch<Twin>, MamlError> { Ok(ParBatch::new(Twin::default(), n)) };
    let mut tr = if dir.join("policy.safetensors").exists() {
        Trainer::resume(&dir, Some(iters), TwinConfig::default(), make)?
    } else {
        let mut cfg = MamlConfig {
            iterations: iters,
            ..MamlConfig::default()
        };
        cfg.env.obs_mode = obs_mode;
        Trainer::new(cfg, TwinConfig::default(), make)?
    };
    let t0 = std::time::Instant::now();
    run_training(&mut tr, &dir, None, None, |m| {
        if m.iteration % 10 == 0 {
            println!(
                "it {:4} pre {:8.3} post {:8.3} dist {:6.1} -> {:6.1} kl {:.4} trpo {:.2}s total {:.2}s",
                m.iteration, m.pre_return, m.post_return, m.pre_distance_mm, m.post_distance_mm, m.step.kl, m.trpo_s, m.time_s
            );
        }
    })?;
    println!(
        "meta-training: {} iterations, {:.1} s this run",
        tr.iteration(),
        t0.elapsed().as_secs_f64()
    );
    let cfg = tr.config().clone();
    let held_out = TaskDistribution::default().sample(&TwinConfig::default(), n_tasks, 999_999)?;
    let acfg = AdaptConfig {
        updates,
        alpha: cfg.alpha,
        ..AdaptConfig::default()
    };
    for name in ["maml", "random"] {
        let mut to3 = Vec::new();
        let mut finals = Vec::new();
        let mut reached = 0;
        for (i, task) in held_out.iter().enumerate() {
            let mut pol = if name == "maml" {
                tr.policy().clone()
            } else {
                GaussianMlp::<f32>::init(cfg.arch(), cfg.init_log_std, 1000 + i as u64)?
            };
            let mut env = VecEnv::new(
                ParBatch::new(Twin::default(), 20),
                cfg.env,
                &vec![*task; 20],
            )?;
            let mut ev = VecEnv::new(ParBatch::new(Twin::default(), 1), cfg.env, &[*task])?;
            let c = AdaptConfig {
                seed: i as u64,
                ..acfg.clone()
            };
            let s = adapt(&mut pol, &mut env, &mut ev, &c, |_| {})?;
            let u = s.updates_to_3mm.map_or(f64::INFINITY, |u| u as f64);
            if s.updates_to_3mm.is_some() {
                reached += 1;
            }
            let best = s
                .records
                .iter()
                .map(|r| r.max_abs_error_mm)
                .fold(f64::INFINITY, f64::min);
            println!(
                "{name} task {i:2} {:?}: to3mm {:?} plateau {} final max|e| {:.2} mm (best {:.2}) eucl {:.2}",
                task.target.map(|v| v.round()), s.updates_to_3mm, s.updates_to_plateau, s.max_abs_error_mm, best, s.euclidean_error_mm
            );
            to3.push(u);
            finals.push(s.max_abs_error_mm);
        }
        println!(
            "SUMMARY {name}: reached 3 mm {reached}/{n_tasks}; updates to 3 mm median {} p90 {}; final max|e| median {:.2} p90 {:.2} mm",
            pct(&mut to3.clone(), 0.5), pct(&mut to3, 0.9), pct(&mut finals.clone(), 0.5), pct(&mut finals, 0.9)
        );
    }
    Ok(())
}
