//! Environment steps per second on the twin: the single environment and the vectorised one at
//! B = 64 and 256 (parallel twin batch), in the lock-step rollout form and the full
//! Gymnasium-style form; the same on the LSTM surrogate (200 units) at B = 1, 20, 64, 256; and
//! the Gymnasium-style step over the batched twin ([`TwinBatch`], the backend of
//! `pcm.VecReachEnv`) at B = 20, 64 and 1024.
//! Run: `cargo bench -p pcm-env --bench env` (`-- twin_batch_env` for the last group alone).

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use pcm_env::{Autoreset, EnvConfig, ParBatch, ReachEnv, VecEnv, PAPER_TASK_1, VEC_PAR_ARMS};
use pcm_twin::{Twin, TwinBatch};
use std::hint::black_box;

fn single(c: &mut Criterion) {
    let mut g = c.benchmark_group("twin_env_single");
    g.throughput(Throughput::Elements(10));
    let mut env = ReachEnv::new(Twin::default(), EnvConfig::default(), PAPER_TASK_1).unwrap();
    let action = [0.1, -0.2, 0.3, 0.05, 0.0, -0.1];
    g.bench_function("episode_of_10_steps", |b| {
        b.iter(|| {
            env.reset(None, None).unwrap();
            for _ in 0..10 {
                black_box(env.step(black_box(&action)).unwrap());
            }
        })
    });
    g.finish();
}

fn vectorised(c: &mut Criterion) {
    let mut g = c.benchmark_group("twin_env_vec");
    for n in [64usize, 256] {
        g.throughput(Throughput::Elements(n as u64));
        let tasks = vec![PAPER_TASK_1; n];
        let actions = vec![0.1; n * 6];

        let mut env = VecEnv::new(
            ParBatch::new(Twin::default(), n),
            EnvConfig::default(),
            &tasks,
        )
        .unwrap();
        env.set_autoreset(Autoreset::NextStep);
        let mut out = env.output();
        let mut obs = vec![0.0; n * 6];
        env.reset_all(Some(0), &mut obs).unwrap();
        g.bench_with_input(
            BenchmarkId::new("parallel_step_autoreset", n),
            &n,
            |b, _| b.iter(|| env.step(black_box(&actions), &mut out).unwrap()),
        );

        let mut env = VecEnv::new(
            ParBatch::new(Twin::default(), n),
            EnvConfig::default(),
            &tasks,
        )
        .unwrap();
        let mut rewards = vec![0.0; n];
        g.throughput(Throughput::Elements(10 * n as u64));
        g.bench_with_input(BenchmarkId::new("parallel_rollout_of_10", n), &n, |b, _| {
            b.iter(|| {
                env.reset_all(None, &mut obs).unwrap();
                for _ in 0..10 {
                    env.step_into(black_box(&actions), &mut obs, &mut rewards)
                        .unwrap();
                }
            })
        });
    }
    g.finish();
}

fn surrogate(c: &mut Criterion) {
    use pcm_surrogate::{Surrogate, SurrogateModel, Variant};
    // The paper's size: one LSTM layer of 200 units (untrained weights: speed only).
    let arm = Surrogate::new(SurrogateModel::untrained(Variant::Pressures, 200, 0));
    let mut g = c.benchmark_group("surrogate_env");
    g.throughput(Throughput::Elements(10));
    let mut env = ReachEnv::new(arm.clone(), EnvConfig::default(), PAPER_TASK_1).unwrap();
    let action = [0.1, -0.2, 0.3, 0.05, 0.0, -0.1];
    g.bench_function("single_episode_of_10_steps", |b| {
        b.iter(|| {
            env.reset(None, None).unwrap();
            for _ in 0..10 {
                black_box(env.step(black_box(&action)).unwrap());
            }
        })
    });
    for n in [1usize, 20, 64, 256] {
        g.throughput(Throughput::Elements(n as u64));
        let tasks = vec![PAPER_TASK_1; n];
        let actions = vec![0.1; n * 6];
        let mut env = VecEnv::new(arm.batch(n), EnvConfig::default(), &tasks).unwrap();
        env.set_autoreset(Autoreset::NextStep);
        let mut out = env.output();
        let mut obs = vec![0.0; n * 6];
        env.reset_all(Some(0), &mut obs).unwrap();
        g.bench_with_input(BenchmarkId::new("vec_step_autoreset", n), &n, |b, _| {
            b.iter(|| env.step(black_box(&actions), &mut out).unwrap())
        });
    }
    g.finish();
}

/// `VecEnv::step` over [`TwinBatch`] with next-step autoreset and horizon 10: every arm resets
/// on one step in 11, as in `pcm.VecReachEnv`'s default configuration. `step_autoreset`: the
/// default threading of the env's per-arm loops ([`VEC_PAR_ARMS`]); `serial_loops`: those loops
/// on the calling thread (`usize::MAX`); `ranges_of_32`: in ranges of 32 arms — the
/// measurement behind the default.
fn twin_batch(c: &mut Criterion) {
    let mut g = c.benchmark_group("twin_batch_env");
    for n in [20usize, 64, 128, 256, 1024] {
        g.throughput(Throughput::Elements(n as u64));
        let tasks = vec![PAPER_TASK_1; n];
        let actions = vec![0.1; n * 6];
        for (name, par_arms) in [
            ("step_autoreset", VEC_PAR_ARMS),
            ("serial_loops", usize::MAX),
            ("ranges_of_32", 32),
        ] {
            let batch = TwinBatch::new(Default::default(), n).unwrap();
            let mut env = VecEnv::new(batch, EnvConfig::default(), &tasks).unwrap();
            env.set_autoreset(Autoreset::NextStep);
            env.set_par_arms(par_arms);
            let mut out = env.output();
            let mut obs = vec![0.0; n * 6];
            env.reset_all(Some(0), &mut obs).unwrap();
            g.bench_with_input(BenchmarkId::new(name, n), &n, |b, _| {
                b.iter(|| env.step(black_box(&actions), &mut out).unwrap())
            });
        }
    }
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20).measurement_time(std::time::Duration::from_secs(3));
    targets = single, vectorised, surrogate, twin_batch
}
criterion_main!(benches);
