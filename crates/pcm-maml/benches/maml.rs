//! Benchmarks of SPEC §12 for the policy and MAML: per-call cost of forward, backward, H·v and
//! F·v at N = 200 samples (one task's data), one meta-iteration at the defaults (2 threads), and
//! 60 adaptation updates on one core (twin and LSTM surrogate).
//!
//! `cargo bench -p pcm-maml --bench maml`

use criterion::{criterion_group, criterion_main, Criterion};
use pcm_env::{EnvConfig, ParBatch, VecEnv, PAPER_TASK_1};
use pcm_maml::{adapt, AdaptConfig, Arch, GaussianMlp, MamlConfig, MamlError, Trainer};
use pcm_surrogate::{Surrogate, SurrogateModel, Variant};
use pcm_twin::{Twin, TwinConfig};
use std::hint::black_box;

fn policy_ops(c: &mut Criterion) {
    let n = 200;
    let pol = GaussianMlp::<f32>::init(Arch::default(), 0.0, 1).unwrap();
    let obs: Vec<f32> = (0..n * 6)
        .map(|i| ((i * 37 % 101) as f32) / 101.0)
        .collect();
    let act: Vec<f32> = (0..n * 6)
        .map(|i| ((i * 53 % 97) as f32) / 97.0 - 0.5)
        .collect();
    let w: Vec<f32> = (0..n)
        .map(|i| ((i * 13 % 7) as f32 - 3.0) / n as f32)
        .collect();
    let v: Vec<f32> = (0..pol.n_params())
        .map(|i| ((i * 29 % 89) as f32) / 89.0 - 0.5)
        .collect();
    let fwd = pol.forward(&obs, n).unwrap();
    let (_, _, back) = pol.weighted_nll_grad(&fwd, &act, &w).unwrap();
    let mut g = c.benchmark_group("policy_n200_f32");
    g.bench_function("forward", |b| {
        b.iter(|| black_box(pol.forward(&obs, n).unwrap()))
    });
    g.bench_function("backward", |b| {
        b.iter(|| black_box(pol.weighted_nll_grad(&fwd, &act, &w).unwrap()))
    });
    g.bench_function("hvp", |b| {
        b.iter(|| black_box(pol.weighted_nll_hvp(&fwd, &back, &act, &w, &v).unwrap()))
    });
    g.bench_function("fvp", |b| {
        b.iter(|| black_box(pol.fisher_vp(&fwd, &v).unwrap()))
    });
    g.finish();
}

fn meta_iteration(c: &mut Criterion) {
    let cfg = MamlConfig {
        iterations: usize::MAX,
        ..MamlConfig::default()
    };
    let make =
        |n: usize| -> Result<ParBatch<Twin>, MamlError> { Ok(ParBatch::new(Twin::default(), n)) };
    let mut tr = Trainer::new(cfg, TwinConfig::default(), make).unwrap();
    let mut g = c.benchmark_group("meta_iteration_defaults_twin");
    g.sample_size(10);
    g.bench_function("iterate", |b| b.iter(|| black_box(tr.iterate().unwrap())));
    g.finish();
}

fn adaptation(c: &mut Criterion) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let env_cfg = EnvConfig::default();
    let cfg = AdaptConfig::default(); // 60 updates × 20 trajectories
    let init = GaussianMlp::<f32>::init(Arch::default(), 0.0, 1).unwrap();
    let mut g = c.benchmark_group("adapt_60_updates_1_core");
    g.sample_size(10);
    g.bench_function("twin", |b| {
        b.iter(|| {
            pool.install(|| {
                let mut pol = init.clone();
                let mut env = VecEnv::new(
                    ParBatch::new(Twin::default(), 20),
                    env_cfg,
                    &[PAPER_TASK_1; 20],
                )
                .unwrap();
                let mut ev =
                    VecEnv::new(ParBatch::new(Twin::default(), 1), env_cfg, &[PAPER_TASK_1])
                        .unwrap();
                black_box(adapt(&mut pol, &mut env, &mut ev, &cfg, |_| {}).unwrap())
            })
        })
    });
    let sur = Surrogate::new(SurrogateModel::untrained(Variant::Narx, 200, 1));
    // The default (natural-gradient) updates, the paper's Adam for the ratio, and the default
    // without the saturation penalty (its cost: one more backprop per update).
    let adam = AdaptConfig {
        optimizer: pcm_maml::Optimizer::Adam,
        ..cfg.clone()
    };
    let no_penalty = AdaptConfig {
        saturation_penalty: 0.0,
        ..cfg.clone()
    };
    for (name, cfg) in [
        ("lstm_surrogate", &cfg),
        ("lstm_surrogate_adam", &adam),
        ("lstm_surrogate_no_saturation_penalty", &no_penalty),
    ] {
        g.bench_function(name, |b| {
            b.iter(|| {
                pool.install(|| {
                    let mut pol = init.clone();
                    let mut env = VecEnv::new(sur.batch(20), env_cfg, &[PAPER_TASK_1; 20]).unwrap();
                    let mut ev = VecEnv::new(sur.batch(1), env_cfg, &[PAPER_TASK_1]).unwrap();
                    black_box(adapt(&mut pol, &mut env, &mut ev, cfg, |_| {}).unwrap())
                })
            })
        });
    }
    g.finish();
}

criterion_group!(benches, policy_ops, meta_iteration, adaptation);
criterion_main!(benches);
