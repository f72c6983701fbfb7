//! Twin control steps per second (one control period of 0.1 s = 11 substeps), and the static
//! inverse kinematics used for reachability.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use pcm_core::Dynamics;
use pcm_twin::ik::{solve_ik, IkOptions};
use pcm_twin::{Twin, TwinConfig};
use std::hint::black_box;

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

criterion_group!(benches, twin_step);
criterion_main!(benches);
