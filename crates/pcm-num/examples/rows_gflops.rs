//! GFLOP/s of [`pcm_num::gemm_rows`] (f32, 2·m·n·k FLOPs per call) on the LSTM surrogate's
//! gate products (k = I + H = 209 or, at the first step, I = 9; n = 4H = 800), for the kernel
//! [`pcm_num::KernelPath::Auto`] picks against [`pcm_num::KernelPath::Fallback`] (faer), in
//! alternated rounds in one process (so a shared machine's load hits both alike).
//!
//! ```text
//! cargo run --release -p pcm-num --example rows_gflops [-- SECONDS_PER_RUN [ROUNDS]]
//! ```
//!
//! Prints, per shape and path, the median GFLOP/s of `ROUNDS` rounds (default 3) of about
//! `SECONDS_PER_RUN` (default 0.3) each, and the median of the per-round ratios.

use pcm_num::{gemm_rows, kernel_path, with_kernel_path, KernelPath, View, ViewMut};
use std::hint::black_box;
use std::time::Instant;

mod common;
use common::median;

fn fill(n: usize, seed: u64) -> Vec<f32> {
    let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(3);
    (0..n)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 40) as f32 / (1u64 << 24) as f32) - 0.5
        })
        .collect()
}

/// GFLOP/s of `C ← A·B` (m × k times k × n) on `path`, over about `secs` seconds.
fn gflops(path: KernelPath, m: usize, k: usize, n: usize, secs: f64) -> f64 {
    let (a, b) = (fill(m * k, 1), fill(k * n, 2));
    let mut c = vec![0.0f32; m * n];
    with_kernel_path(path, || {
        let mut run = |reps: usize| {
            let t = Instant::now();
            for _ in 0..reps {
                gemm_rows(
                    View::new(black_box(&a), m, k),
                    View::new(black_box(&b), k, n),
                    ViewMut::new(&mut c, m, n),
                    false,
                );
                black_box(&mut c);
            }
            t.elapsed().as_secs_f64()
        };
        run(3);
        let mut reps = 1;
        while run(reps) < 0.02 {
            reps *= 2;
        }
        let reps = ((secs / run(reps)) * reps as f64).ceil().max(1.0) as usize;
        2.0 * (m * n * k) as f64 * reps as f64 / run(reps) / 1e9
    })
}

fn main() {
    let mut args = std::env::args().skip(1);
    let secs: f64 = args
        .next()
        .map_or(0.3, |s| s.parse().expect("SECONDS_PER_RUN"));
    let rounds: usize = args.next().map_or(3, |s| s.parse().expect("ROUNDS"));
    let auto = with_kernel_path(KernelPath::Auto, kernel_path);
    println!("gemm_rows f32, {rounds} alternated rounds of {secs} s: {auto} vs fallback (faer)");
    println!("    m     k     n   {auto:>8} GFLOP/s   faer GFLOP/s   ratio");
    for &(m, k, n) in &[
        (1, 209, 800),
        (20, 9, 800),
        (20, 209, 800),
        (64, 209, 800),
        (256, 209, 800),
    ] {
        let (mut fast, mut faer, mut ratio) = (vec![], vec![], vec![]);
        for _ in 0..rounds {
            let f = gflops(KernelPath::Auto, m, k, n, secs);
            let g = gflops(KernelPath::Fallback, m, k, n, secs);
            fast.push(f);
            faer.push(g);
            ratio.push(f / g);
        }
        println!(
            "{m:>5} {k:>5} {n:>5}   {:>15.1}   {:>12.1}   {:>5.2}",
            median(fast),
            median(faer),
            median(ratio)
        );
    }
}
