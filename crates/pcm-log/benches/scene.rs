//! Cost of one frame of the arm's Foxglove scene: build the `/scene` update (two 16-point
//! backbones, six 16-point muscle lines, target, a 50-point trail) and the `/tf` transform,
//! serialise both to JSON and write them — per control period, against the 100 ms budget
//! (< 5 % = 5 ms).
//!
//! `cargo bench -p pcm-log --bench scene`

use criterion::{criterion_group, criterion_main, Criterion};
use pcm_log::{ArmScene, Compression, Logger, LoggerOptions, Trail};
use std::hint::black_box;
use std::time::{Duration, Instant};

const N: usize = 16;

type Line = Vec<[f64; 3]>;

/// A bent arm: two arcs of 415 mm.
fn shape(k: u64) -> ([Line; 2], Vec<Line>) {
    let bend = 0.3 + 1e-4 * k as f64;
    let arc = |j: usize, i: usize| {
        let th = bend * (j as f64 + i as f64 / (N - 1) as f64);
        [
            415.0 * (1.0 - th.cos()) / bend,
            0.0,
            415.0 * th.sin() / bend,
        ]
    };
    let sections = [0, 1].map(|j| (0..N).map(|i| arc(j, i)).collect::<Vec<_>>());
    let muscles = (0..6)
        .map(|m| {
            let j = m / 3;
            (0..N)
                .map(|i| {
                    let p = arc(j, i);
                    [p[0] + 37.5, p[1] + m as f64, p[2]]
                })
                .collect()
        })
        .collect();
    (sections, muscles)
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("scene_frame");
    g.measurement_time(Duration::from_secs(3));
    for (comp, name) in [(Compression::Zstd, "zstd"), (Compression::Lz4, "lz4")] {
        g.bench_function(format!("build_serialise_write/{name}"), |b| {
            b.iter_custom(|iters| {
                let dir = tempfile::tempdir().expect("tempdir");
                let opts = LoggerOptions::default().with_compression(comp);
                let mut log = Logger::create(dir.path().join("scene.mcap"), opts).expect("log");
                let mut trail = Trail::default();
                let shapes: Vec<_> = (0..64).map(shape).collect();
                let mut total = Duration::ZERO;
                for k in 0..iters {
                    let (sections, muscles) = &shapes[(k % 64) as usize];
                    trail.push(*sections[1].last().expect("tip"));
                    let start = Instant::now();
                    let pts = trail.points();
                    let scene = ArmScene {
                        sections: [&sections[0], &sections[1]],
                        muscles,
                        tip_rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                        target: Some([0.0, 80.0, 740.0]),
                        trail: &pts,
                        shape: "twin state (noise-free)",
                        trail_source: "measured tip (/pcm/position)",
                    };
                    log.arm_scene(black_box(k * 100_000_000), &scene)
                        .expect("log");
                    total += start.elapsed();
                }
                log.finish().expect("finish");
                total
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
