//! Per-operation timings of the paper-size policy at N = 200 samples (one task's data):
//! `cargo run --release -p pcm-maml --example maml_ops`.

use pcm_maml::{Arch, GaussianMlp};
use std::time::Instant;

fn time<F: FnMut()>(name: &str, n: usize, reps: usize, mut f: F) {
    if let Some(only) = std::env::args().nth(1) {
        if only != name {
            return;
        }
    }
    f();
    let mut best = f64::INFINITY;
    let mut all = Vec::new();
    for _ in 0..5 {
        let t = Instant::now();
        for _ in 0..reps {
            f();
        }
        let s = t.elapsed().as_secs_f64() / reps as f64;
        best = best.min(s);
        all.push(s);
    }
    all.sort_by(|a, b| a.partial_cmp(b).unwrap());
    println!(
        "{name:10} median {:8.1} µs/call {:7.3} µs/sample (best {:8.1} µs)",
        all[2] * 1e6,
        all[2] * 1e6 / n as f64,
        best * 1e6
    );
}

fn main() {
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
    time("forward", n, 50, || {
        std::hint::black_box(pol.forward(&obs, n).unwrap());
    });
    time("backward", n, 50, || {
        std::hint::black_box(pol.weighted_nll_grad(&fwd, &act, &w).unwrap());
    });
    time("r_forward", n, 50, || {
        std::hint::black_box(pol.r_forward(&fwd, &v).unwrap());
    });
    time("hvp", n, 50, || {
        std::hint::black_box(pol.weighted_nll_hvp(&fwd, &back, &act, &w, &v).unwrap());
    });
    time("fvp", n, 50, || {
        std::hint::black_box(pol.fisher_vp(&fwd, &v).unwrap());
    });
    // One 200x256x256 product alone, for the FLOP rate.
    let a = vec![0.5f32; n * 256];
    let b = vec![0.25f32; 256 * 256];
    let mut c = vec![0.0f32; n * 256];
    time("gemm256", n, 200, || {
        pcm_num::gemm(
            1.0,
            pcm_num::View::new(&a, n, 256),
            pcm_num::View::new(&b, 256, 256).t(),
            0.0,
            pcm_num::ViewMut::new(&mut c, n, 256),
            pcm_num::Par::Seq,
        );
    });
}
