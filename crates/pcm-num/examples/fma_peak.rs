//! This CPU's f32 FMA peak: the throughput of independent fused multiply-add chains, on one
//! thread and on two, for the instruction set [`pcm_num::isa`] picks (the one dispatch the
//! numeric kernels use) and for every narrower one the CPU has.
//!
//! ```text
//! cargo run --release -p pcm-num --example fma_peak [-- SECONDS_PER_RUN [RUNS]]
//! ```
//!
//! Each kernel keeps [`CHAINS`] independent accumulators (more than an FMA's latency times the
//! FMA units' throughput on current x86 cores: 4 cycles × 2 units), so the FMA units, not the
//! dependency chains, bound it. An FMA counts as 2 FLOPs (a multiply and an add); the fallback
//! (SSE2, the x86-64 baseline) counts its separate
//! multiply and add as 2 FLOPs. The accumulators start from
//! [`black_box`] values and their sum goes through [`black_box`], so nothing is folded away.
//! Prints, per instruction set and thread count, the median and the best GFLOP/s of `RUNS`
//! runs (default 5) of about `SECONDS_PER_RUN` (default 0.3) each; on a loaded machine the
//! best is the better estimate of the peak.

use pcm_num::{isa, with_kernel_path, Isa, KernelPath};
use std::hint::black_box;
use std::time::Instant;

mod common;
use common::median;

/// Independent accumulator chains per kernel.
const CHAINS: usize = 12;

/// The multiplier and addend of every chain: `acc ← acc·M + A` converges to A/(1 − M) = 1,
/// far from overflow and from subnormals.
const M: f32 = 0.999_999;
const A: f32 = 1e-6;

/// f32 lanes per vector register of `isa`.
fn lanes(isa: Isa) -> usize {
    match isa {
        Isa::Avx512 => 16,
        Isa::Avx2 => 8,
        Isa::Fallback => 4,
    }
}

/// FLOPs of one iteration of the kernel of `isa`.
fn flops_per_iter(isa: Isa) -> f64 {
    (2 * CHAINS * lanes(isa)) as f64
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::{A, CHAINS, M};
    use std::arch::x86_64::*;

    /// `iters` iterations of [`CHAINS`] independent 16-lane FMAs; the sum of the lanes.
    #[target_feature(enable = "avx512f")]
    pub(super) fn avx512(iters: u64, start: f32) -> f32 {
        let (m, a) = (_mm512_set1_ps(M), _mm512_set1_ps(A));
        let mut acc = [_mm512_set1_ps(start); CHAINS];
        for (i, v) in acc.iter_mut().enumerate() {
            *v = _mm512_add_ps(*v, _mm512_set1_ps(i as f32 * 1e-3));
        }
        for _ in 0..iters {
            for v in acc.iter_mut() {
                *v = _mm512_fmadd_ps(*v, m, a);
            }
        }
        let mut s = _mm512_setzero_ps();
        for v in acc {
            s = _mm512_add_ps(s, v);
        }
        _mm512_reduce_add_ps(s)
    }

    /// [`super::fallback`] on x86-64.
    #[target_feature(enable = "sse2")]
    pub(super) fn sse2(iters: u64, start: f32) -> f32 {
        let (m, a) = (_mm_set1_ps(M), _mm_set1_ps(A));
        let mut acc = [_mm_set1_ps(start); CHAINS];
        for (i, v) in acc.iter_mut().enumerate() {
            *v = _mm_add_ps(*v, _mm_set1_ps(i as f32 * 1e-3));
        }
        for _ in 0..iters {
            for v in acc.iter_mut() {
                *v = _mm_add_ps(_mm_mul_ps(*v, m), a);
            }
        }
        let mut s = _mm_setzero_ps();
        for v in acc {
            s = _mm_add_ps(s, v);
        }
        let mut out = [0f32; 4];
        // SAFETY: `out` holds 4 f32, the 16 bytes an unaligned 128-bit store writes.
        unsafe { _mm_storeu_ps(out.as_mut_ptr(), s) };
        out.iter().sum()
    }

    /// `iters` iterations of [`CHAINS`] independent 8-lane FMAs; the sum of the lanes.
    #[target_feature(enable = "avx2,fma")]
    pub(super) fn avx2(iters: u64, start: f32) -> f32 {
        let (m, a) = (_mm256_set1_ps(M), _mm256_set1_ps(A));
        let mut acc = [_mm256_set1_ps(start); CHAINS];
        for (i, v) in acc.iter_mut().enumerate() {
            *v = _mm256_add_ps(*v, _mm256_set1_ps(i as f32 * 1e-3));
        }
        for _ in 0..iters {
            for v in acc.iter_mut() {
                *v = _mm256_fmadd_ps(*v, m, a);
            }
        }
        let mut s = _mm256_setzero_ps();
        for v in acc {
            s = _mm256_add_ps(s, v);
        }
        let mut out = [0f32; 8];
        // SAFETY: `out` holds 8 f32, the 32 bytes an unaligned 256-bit store writes.
        unsafe { _mm256_storeu_ps(out.as_mut_ptr(), s) };
        out.iter().sum()
    }
}

/// `iters` iterations of [`CHAINS`] independent 4-lane multiply-adds (not fused) in the
/// baseline instruction set: SSE2 `mulps` + `addps` on x86-64 (written with intrinsics: LLVM
/// packs and unpacks the equivalent portable loop every iteration), portable code elsewhere;
/// the sum of the lanes.
fn fallback(iters: u64, start: f32) -> f32 {
    #[cfg(target_arch = "x86_64")]
    {
        // SAFETY: SSE2 is part of the x86-64 baseline, on every CPU this binary runs on.
        unsafe { x86::sse2(iters, start) }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let mut acc: [f32; 4 * CHAINS] = std::array::from_fn(|i| start + (i / 4) as f32 * 1e-3);
        for _ in 0..iters {
            for x in acc.iter_mut() {
                *x = *x * M + A;
            }
        }
        acc.iter().sum()
    }
}

/// Runs the kernel of `isa` for `iters` iterations.
fn kernel(isa: Isa, iters: u64) -> f32 {
    let start = black_box(0.5f32);
    match isa {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `isa` is `Avx512` only where `pcm_num::isa()` detected AVX-512F on this CPU
        // (`main` runs only the instruction sets it reported, or narrower ones).
        Isa::Avx512 => unsafe { x86::avx512(iters, start) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `isa` is `Avx2` only where `pcm_num::isa()` (capped at AVX2 in `supported`)
        // detected AVX2 and FMA on this CPU.
        Isa::Avx2 => unsafe { x86::avx2(iters, start) },
        _ => fallback(iters, start),
    }
}

/// GFLOP/s of `threads` threads each running `iters` iterations of the kernel of `isa`
/// (wall time from the first start to the last end).
fn run(isa: Isa, threads: usize, iters: u64) -> f64 {
    let t0 = Instant::now();
    let sums: Vec<f32> = std::thread::scope(|s| {
        let hs: Vec<_> = (0..threads)
            .map(|_| s.spawn(move || kernel(isa, black_box(iters))))
            .collect();
        hs.into_iter().map(|h| h.join().unwrap()).collect()
    });
    let secs = t0.elapsed().as_secs_f64();
    assert!(
        sums.iter().all(|v| v.is_finite()),
        "non-finite sum {sums:?}"
    );
    black_box(sums);
    threads as f64 * iters as f64 * flops_per_iter(isa) / secs / 1e9
}

/// The instruction sets to measure: what [`isa`] picks and every narrower one the CPU has.
fn supported() -> Vec<Isa> {
    let best = isa();
    let avx2 = with_kernel_path(KernelPath::Avx2, isa);
    let mut out = vec![best];
    if avx2 != best {
        out.push(avx2);
    }
    if avx2 != Isa::Fallback {
        out.push(Isa::Fallback);
    }
    out
}

fn main() {
    let mut args = std::env::args().skip(1);
    let secs: f64 = args
        .next()
        .map_or(0.3, |a| a.parse().expect("SECONDS_PER_RUN"));
    let runs: usize = args.next().map_or(5, |a| a.parse().expect("RUNS"));
    println!(
        "f32 FMA peak: {CHAINS} independent chains, isa() = {} (kernel path in force)",
        isa().name()
    );
    for isa in supported() {
        // Calibrate the iteration count to about `secs` on one thread.
        let probe = 1_000_000u64;
        let t0 = Instant::now();
        black_box(kernel(isa, probe));
        let per_iter = t0.elapsed().as_secs_f64() / probe as f64;
        let iters = ((secs / per_iter) as u64).max(probe);
        for threads in [1, 2] {
            let g: Vec<f64> = (0..runs).map(|_| run(isa, threads, iters)).collect();
            let best = g.iter().copied().fold(0.0, f64::max);
            println!(
                "{:>8} ({:>2} f32 lanes), {threads} thread{}: median {:7.1} GFLOP/s, best {:7.1} GFLOP/s ({:.1} per thread)",
                isa.name(),
                lanes(isa),
                if threads == 1 { " " } else { "s" },
                median(g),
                best,
                best / threads as f64,
            );
        }
    }
}
