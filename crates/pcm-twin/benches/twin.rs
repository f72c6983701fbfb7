//! Twin control steps per second (one control period of 0.1 s = 1 delay + 5 substeps), the
//! batched twin against copies of the scalar twin in rayon chunks, and the static inverse
//! kinematics used for reachability.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use pcm_core::{BatchDynamics, Dynamics, Position, Pressures};
use pcm_twin::ik::{solve_ik, IkOptions};
use pcm_twin::{Twin, TwinBatch, TwinConfig};
use rayon::prelude::*;
use std::hint::black_box;

/// Arms in the batch benchmarks.
const B: usize = 1024;

/// Commands of step `k` for `n` arms: varied, with the extremes.
fn commands(k: u32, n: usize) -> Vec<Pressures> {
    (0..n)
        .map(|b| {
            let p = (((k as usize + b) % 7) as f64) * 100.0;
            [p, 600.0 - p, 100.0, p, 50.0, 300.0]
        })
        .collect()
}

/// The baseline: `pcm_env::ParBatch<Twin>::step_all` as written there (copies of the scalar
/// twin, rayon chunks of `PAR_CHUNK` = 16 arms), restated here so that this crate's bench does
/// not build the environment crate.
fn par_batch_step(arms: &mut [Twin], cmds: &[Pressures], pos: &mut [Position]) {
    arms.par_chunks_mut(16)
        .zip(cmds.par_chunks(16))
        .zip(pos.par_chunks_mut(16))
        .for_each(|((a, c), p)| {
            for ((arm, c), p) in a.iter_mut().zip(c).zip(p.iter_mut()) {
                *p = arm.step(c).unwrap();
            }
        });
}

fn batch(c: &mut Criterion) {
    // The machine's 2 cores (a no-op if the pool exists).
    let _ = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build_global();
    let cmds: Vec<Vec<Pressures>> = (0..7).map(|k| commands(k, B)).collect();
    let mut g = c.benchmark_group("batch");
    g.throughput(Throughput::Elements(B as u64));
    g.bench_function("TwinBatch B=1024, 2 threads", |b| {
        let mut batch = TwinBatch::new(TwinConfig::default(), B).unwrap();
        let mut pos = vec![[0.0; 3]; B];
        let mut k = 0;
        b.iter(|| {
            k = (k + 1) % cmds.len();
            batch.step_all(black_box(&cmds[k]), &mut pos).unwrap();
            black_box(&pos);
        })
    });
    g.bench_function("ParBatch<Twin> B=1024, 2 threads", |b| {
        let mut arms = vec![Twin::default(); B];
        let mut pos = vec![[0.0; 3]; B];
        let mut k = 0;
        b.iter(|| {
            k = (k + 1) % cmds.len();
            par_batch_step(&mut arms, black_box(&cmds[k]), &mut pos);
            black_box(&pos);
        })
    });
    g.finish();
}

/// The batched twin on one core: B = 32 (4 groups, stepped on the calling thread), beside
/// the scalar twin's `twin/1000 control steps`.
fn batch_one_thread(c: &mut Criterion) {
    let mut g = c.benchmark_group("batch1");
    g.throughput(Throughput::Elements(32));
    let cmds: Vec<Vec<Pressures>> = (0..7).map(|k| commands(k, 32)).collect();
    g.bench_function("TwinBatch B=32, one thread", |b| {
        let mut batch = TwinBatch::new(TwinConfig::default(), 32).unwrap();
        let mut pos = vec![[0.0; 3]; 32];
        let mut k = 0;
        b.iter(|| {
            k = (k + 1) % cmds.len();
            batch.step_all(black_box(&cmds[k]), &mut pos).unwrap();
            black_box(&pos);
        })
    });
    g.finish();
}

fn twin_step(c: &mut Criterion) {
    let mut g = c.benchmark_group("twin");
    g.throughput(Throughput::Elements(1000));
    g.bench_function("1000 control steps", |b| {
        let mut twin = Twin::default();
        twin.reset(&[0.0; 6], 1).unwrap();
        let mut k = 0u32;
        b.iter(|| {
            for _ in 0..1000 {
                k = k.wrapping_add(1);
                let p = ((k % 7) as f64) * 85.0;
                black_box(
                    twin.step(black_box(&[p, 600.0 - p, 100.0, p, 50.0, 300.0]))
                        .unwrap(),
                );
            }
        })
    });
    g.finish();
    let mut g = c.benchmark_group("ik");
    g.sample_size(20);
    let cfg = TwinConfig::default();
    g.bench_function("solve_ik (0, 80, 740)", |b| {
        b.iter(|| black_box(solve_ik(&cfg, &[0.0, 80.0, 740.0], &IkOptions::default())))
    });
    g.finish();
}

criterion_group!(benches, twin_step, batch, batch_one_thread);
criterion_main!(benches);
