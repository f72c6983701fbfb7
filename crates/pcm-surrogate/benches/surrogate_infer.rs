//! Batched inference of the LSTM surrogate (NARX, 200 units): one `step_all` of B arms, i.e. B
//! windows of 4 steps through the LSTM and the head, plus normalisation and window shifts.
//! Throughput is in window-steps/s (arms × steps per second).
//!
//! `cargo bench -p pcm-surrogate --bench surrogate_infer`

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use pcm_core::BatchDynamics;
use pcm_surrogate::{SurrogateBatch, SurrogateModel, Variant};
use std::sync::Arc;

fn bench(c: &mut Criterion) {
    let model = Arc::new(SurrogateModel::untrained(Variant::Narx, 200, 1));
    let mut g = c.benchmark_group("surrogate_step_all");
    for &b in &[1usize, 20, 64, 256] {
        let mut batch = SurrogateBatch::new(Arc::clone(&model), b);
        let cmds: Vec<[f64; 6]> = (0..b).map(|i| [(i % 7) as f64 * 50.0; 6]).collect();
        let mut pos = vec![[0.0; 3]; b];
        g.throughput(Throughput::Elements(b as u64));
        g.bench_with_input(BenchmarkId::from_parameter(b), &b, |bench, _| {
            bench.iter(|| batch.step_all(&cmds, &mut pos).expect("step"))
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
