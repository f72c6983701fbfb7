//! How close can any action sequence bring an arm to each target within one episode? The
//! ceiling that no policy adaptation can beat: for each of `tasks` targets of the default task
//! distribution (seed `seed`, reachable on the twin), a cross-entropy search over open-loop
//! action sequences (H × 6 values in [−1, 1], the episode from rest, the evaluation's seed 7)
//! for the smallest max-abs final error, on the backend `dynamics` (`twin`, `twin:PATH` or a
//! surrogate directory).
//!
//! ```sh
//! cargo run --release -p pcm-env --example reach_ceiling -- DYNAMICS SEED [TASKS] [POP] [ITERS]
//! ```
//!
//! Prints one line per target (its best error and the error of the best constant action) and
//! how many targets are within 3 mm: on a surrogate, a target it cannot bring within 3 mm is
//! one the adaptation's "updates to 3 mm" can never count.

use pcm_env::{DynamicsSource, EnvConfig, TaskDistribution, VecEnv};
use pcm_twin::TwinConfig;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let arg = |i: usize, d: &str| args.get(i).cloned().unwrap_or_else(|| d.to_string());
    let source = DynamicsSource::open(&arg(0, "twin"), TwinConfig::default())?;
    let seed: u64 = arg(1, "131301").parse()?;
    let n_tasks: usize = arg(2, "20").parse()?;
    let pop: usize = arg(3, "256").parse()?;
    let iters: usize = arg(4, "40").parse()?;
    let elites = (pop / 16).max(2);
    let cfg = EnvConfig::default();
    let (h, d) = (cfg.horizon, cfg.obs_dim());
    let tasks = TaskDistribution::default().sample(source.workspace(), n_tasks, seed)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut reached = 0;
    let mut bests = Vec::new();
    for (i, task) in tasks.iter().enumerate() {
        let mut env = VecEnv::new(source.batch(pop)?, cfg, &vec![*task; pop])?;
        let mut obs = vec![0.0; pop * d];
        let mut rewards = vec![0.0; pop];
        // Episode `seq` (pop × H × 6, row p = one open-loop sequence) → max-abs final errors.
        let mut run = |seq: &[f64]| -> Result<Vec<f64>, Box<dyn std::error::Error>> {
            env.reset_all(Some(7), &mut obs)?;
            let mut act = vec![0.0; pop * 6];
            for t in 0..h {
                for p in 0..pop {
                    act[p * 6..p * 6 + 6]
                        .copy_from_slice(&seq[(p * h + t) * 6..(p * h + t) * 6 + 6]);
                }
                env.step_into(&act, &mut obs, &mut rewards)?;
            }
            (0..pop)
                .map(|p| {
                    let e = env.info(p)?.error_mm;
                    Ok(e.iter().fold(0.0, |m: f64, v| m.max(v.abs())))
                })
                .collect()
        };
        // Best constant action (the same Δu every step): a coarse search.
        let mut seq = vec![0.0; pop * h * 6];
        for p in 0..pop {
            let a: Vec<f64> = (0..6).map(|_| rng.gen_range(-1.0..1.0)).collect();
            for t in 0..h {
                seq[(p * h + t) * 6..(p * h + t) * 6 + 6].copy_from_slice(&a);
            }
        }
        let errs = run(&seq)?;
        let c = (0..pop)
            .min_by(|&a, &b| errs[a].total_cmp(&errs[b]))
            .unwrap_or(0);
        let best_const = errs[c];
        let mut mean = seq[c * h * 6..(c + 1) * h * 6].to_vec();
        let mut std = vec![0.5; h * 6];
        let mut best = best_const;
        for _ in 0..iters {
            for p in 0..pop {
                for j in 0..h * 6 {
                    let z: f64 = if p == 0 {
                        0.0
                    } else {
                        StandardNormal.sample(&mut rng)
                    };
                    seq[p * h * 6 + j] = (mean[j] + std[j] * z).clamp(-1.0, 1.0);
                }
            }
            let errs = run(&seq)?;
            let mut order: Vec<usize> = (0..pop).collect();
            order.sort_by(|&a, &b| errs[a].total_cmp(&errs[b]));
            best = best.min(errs[order[0]]);
            for j in 0..h * 6 {
                let m = order[..elites]
                    .iter()
                    .map(|&p| seq[p * h * 6 + j])
                    .sum::<f64>()
                    / elites as f64;
                let v = order[..elites]
                    .iter()
                    .map(|&p| (seq[p * h * 6 + j] - m).powi(2))
                    .sum::<f64>()
                    / elites as f64;
                mean[j] = m;
                std[j] = v.sqrt().max(0.01);
            }
        }
        if best <= 3.0 {
            reached += 1;
        }
        bests.push(best);
        println!(
            "{i:2} {:?}: best {best:6.2} mm (best constant action {best_const:6.2})",
            task.target.map(|v| v.round())
        );
    }
    bests.sort_by(f64::total_cmp);
    println!(
        "SUMMARY {} seed {seed}: {reached}/{n_tasks} within 3 mm; best error median {:.2}, max {:.2} mm",
        source.describe(),
        bests[bests.len() / 2],
        bests[bests.len() - 1]
    );
    Ok(())
}
