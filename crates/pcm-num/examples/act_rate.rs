//! Nanoseconds per element of the f32 activations [`pcm_num::sigmoid_inplace`] and
//! [`pcm_num::tanh_inplace`] on every kernel path this CPU has, in alternated rounds in one
//! process (so a shared machine's load hits every path alike).
//!
//! ```text
//! cargo run --release -p pcm-num --example act_rate [-- ROUNDS]
//! ```
//!
//! Each round runs every (function, slice length, path) over a 32 × 400 block (the LSTM
//! surrogate's gate block of one step: 32 windows, 4 gates of 100 units per part), in slices of
//! 100 (one gate of one window, as the training's forward pass calls it) and of the whole
//! block. The inputs are restored before every pass, so they stay in [−5, 5] and never become
//! subnormal. Prints the median over `ROUNDS` (default 5) rounds, and each path's median
//! per-round ratio to the widest path.

use pcm_num::{kernel_path, sigmoid_inplace, tanh_inplace, with_kernel_path, KernelPath};
use std::time::Instant;

mod common;
use common::{median, rounds_arg};

/// An activation over a slice in place.
type Activation = fn(&mut [f32]);

/// ns per element of `f` over `x` cut into slices of `len`, on `path` (best of 3 passes of
/// 500 repetitions).
fn rate(path: KernelPath, f: Activation, orig: &[f32], len: usize) -> f64 {
    let mut x = orig.to_vec();
    with_kernel_path(path, || {
        let reps = 500;
        (0..3)
            .map(|_| {
                let t = Instant::now();
                for _ in 0..reps {
                    x.copy_from_slice(orig);
                    for c in x.chunks_mut(len) {
                        f(c);
                    }
                }
                t.elapsed().as_secs_f64() * 1e9 / (reps * orig.len()) as f64
            })
            .fold(f64::INFINITY, f64::min)
    })
}

fn main() {
    let rounds = rounds_arg(5);
    let n = 32 * 400;
    let orig: Vec<f32> = (0..n)
        .map(|i| ((i * 7919) % 1000) as f32 * 0.01 - 5.0)
        .collect();
    // The distinct paths, widest first.
    let mut paths: Vec<(KernelPath, &str)> = Vec::new();
    for p in [KernelPath::Auto, KernelPath::Avx2, KernelPath::Fallback] {
        let name = with_kernel_path(p, kernel_path);
        if !paths.iter().any(|&(_, q)| q == name) {
            paths.push((p, name));
        }
    }
    let funcs: [(&str, Activation); 2] = [
        ("sigmoid", sigmoid_inplace::<f32>),
        ("tanh", tanh_inplace::<f32>),
    ];
    for (fname, f) in funcs {
        for len in [100, n] {
            let mut times = vec![Vec::new(); paths.len()];
            for _ in 0..rounds {
                for (k, &(p, _)) in paths.iter().enumerate() {
                    times[k].push(rate(p, f, &orig, len));
                }
            }
            for (k, &(_, name)) in paths.iter().enumerate() {
                let ratio = median(times[k].iter().zip(&times[0]).map(|(t, w)| t / w).collect());
                println!(
                    "{fname:7} slices of {len:5}  {name:8}  {:.3} ns/element  ({ratio:.2}x the widest path's time)",
                    median(times[k].clone())
                );
            }
        }
    }
}
