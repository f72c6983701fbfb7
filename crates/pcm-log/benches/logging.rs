//! Cost of logging at 1 kHz: one message, one control step (command + pressure + position), and
//! the flush that ends a one-second chunk, for each compression.
//!
//! `cargo bench -p pcm-log --bench logging`

use criterion::{criterion_group, criterion_main, Criterion};
use pcm_log::{CommandMsg, Compression, Logger, LoggerOptions, PositionMsg, PositionSource};
use std::hint::black_box;
use std::time::{Duration, Instant};

const COMPRESSIONS: [(Compression, &str); 3] = [
    (Compression::None, "none"),
    (Compression::Lz4, "lz4"),
    (Compression::Zstd, "zstd"),
];

fn logger(dir: &tempfile::TempDir, c: Compression) -> Logger {
    let path = dir.path().join("bench.mcap");
    Logger::create(path, LoggerOptions::default().with_compression(c)).expect("create log")
}

/// One control period's messages at step `k` (1 kHz simulated time).
fn step(log: &mut Logger, k: u64) {
    let t = k * 1_000_000;
    let x = (k as f64) * 1e-3;
    let p = [300.0 + x, 100.0, 0.5, 600.0 - x, 50.0, 12.25];
    log.command(t, &CommandMsg::unfiltered(black_box(p)))
        .expect("log");
    log.pressure(t, black_box(p)).expect("log");
    log.position(
        t,
        &PositionMsg::new([x, -x, 800.0 + x], PositionSource::Twin),
    )
    .expect("log");
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("mcap_1khz");
    g.measurement_time(Duration::from_secs(3));
    for (comp, name) in COMPRESSIONS {
        g.bench_function(format!("command_msg/{name}"), |b| {
            b.iter_custom(|iters| {
                let dir = tempfile::tempdir().expect("tempdir");
                let mut log = logger(&dir, comp);
                let start = Instant::now();
                for k in 0..iters {
                    let p = [k as f64, 1.0, 2.0, 3.0, 4.0, 5.0];
                    log.command(k * 1_000_000, &CommandMsg::unfiltered(black_box(p)))
                        .expect("log");
                }
                let t = start.elapsed();
                log.finish().expect("finish");
                t
            })
        });
        g.bench_function(format!("control_step_3msgs/{name}"), |b| {
            b.iter_custom(|iters| {
                let dir = tempfile::tempdir().expect("tempdir");
                let mut log = logger(&dir, comp);
                let start = Instant::now();
                for k in 0..iters {
                    step(&mut log, k);
                }
                let t = start.elapsed();
                log.finish().expect("finish");
                t
            })
        });
        g.bench_function(format!("flush_after_1s_at_1khz/{name}"), |b| {
            b.iter_custom(|iters| {
                let dir = tempfile::tempdir().expect("tempdir");
                let mut log = logger(&dir, comp);
                let mut total = Duration::ZERO;
                for i in 0..iters {
                    for k in 0..1000 {
                        step(&mut log, i * 1000 + k);
                    }
                    let start = Instant::now();
                    log.flush().expect("flush");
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
