//! The SIMD kernels (AVX-512F, AVX2 + FMA, where this CPU has them) against the portable
//! fallback, through the public API, on random inputs of awkward sizes.
//!
//! Each comparison runs both paths in this one process through `with_kernel_path`, which sets
//! the path of the calling thread only, so the tests can run in parallel threads (and the
//! process-wide default, the best available path, is never changed here).
//!
//! Tolerances:
//! - `gemm_rows`: |SIMD − fallback| ≤ 2·(k + 2)·ε₃₂·Σ_l |A_il B_lj| (+ |C_ij| when
//!   accumulating): twice the classical bound γ_k of a k-term sum in f32 in any order, since
//!   the SIMD kernels (one FMA per term in increasing l) and faer sum in different orders. The
//!   SIMD kernels (AVX-512 and AVX2) are also checked bit for bit against a scalar `mul_add`
//!   chain in increasing l (so against each other) and for rows that do not depend on the
//!   other rows (each row alone gives the same bits as inside the block).
//! - `lstm_cell`: AVX2 and fallback run the same loop, so the bits agree; the AVX-512 kernel
//!   (own polynomial, reciprocal estimate) within 2·10⁻⁶ of the fallback for h and
//!   2·10⁻⁶·(1 + |c_{t−1}|) for c (each path is within 10⁻⁶ of the exact cell, tested in the
//!   crate).
//! - sigmoid / tanh slices: the AVX2 and the fallback loop are the same source and give the
//!   same bits (NaN for NaN).

use pcm_num::{
    gemm, gemm_rows, kernel_path, lstm_cell, sigmoid_inplace, tanh_inplace, with_kernel_path,
    KernelPath, Par, View, ViewMut,
};

/// The awkward sizes: empty, one, around one and two 16-lane vectors, larger.
const SIZES: [usize; 9] = [0, 1, 7, 15, 16, 17, 33, 81, 200];

/// Uniform in [−scale, scale) (a 64-bit LCG; deterministic per seed).
fn fill(n: usize, seed: u64, scale: f32) -> Vec<f32> {
    let mut s = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    (0..n)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0) * scale
        })
        .collect()
}

/// The paths this CPU distinguishes, widest first (every comparison runs against the
/// fallback).
fn simd_paths() -> Vec<KernelPath> {
    let mut paths = vec![KernelPath::Auto];
    if with_kernel_path(KernelPath::Auto, kernel_path) == "avx512" {
        paths.push(KernelPath::Avx2);
    }
    paths
}

/// Every SIMD path the CPU has, named explicitly (`Avx2` on an AVX2 + FMA CPU, and `Auto`
/// where that is AVX-512), for the properties only the SIMD row kernels promise.
fn simd_row_paths() -> Vec<KernelPath> {
    [KernelPath::Auto, KernelPath::Avx2]
        .into_iter()
        .filter(|&p| {
            let name = with_kernel_path(p, kernel_path);
            name != "fallback" && (p == KernelPath::Avx2 || name == "avx512")
        })
        .collect()
}

#[test]
fn auto_is_the_best_path_the_cpu_has() {
    #[cfg(target_arch = "x86_64")]
    let want = if std::is_x86_feature_detected!("avx512f") {
        "avx512"
    } else if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
        "avx2"
    } else {
        "fallback"
    };
    #[cfg(not(target_arch = "x86_64"))]
    let want = "fallback";
    assert_eq!(with_kernel_path(KernelPath::Auto, kernel_path), want);
    assert_eq!(
        with_kernel_path(KernelPath::Fallback, kernel_path),
        "fallback"
    );
    let capped = with_kernel_path(KernelPath::Avx2, kernel_path);
    assert_eq!(capped, if want == "avx512" { "avx2" } else { want });
    eprintln!("kernel paths compared on this CPU: {want} (and avx2 when capped) vs fallback");
}

#[test]
fn gemm_rows_simd_matches_fallback() {
    let ms = [0usize, 1, 2, 4, 5, 6, 7, 11];
    for &m in &ms {
        for &k in &SIZES {
            for &n in &SIZES {
                // Strided operands: the gaps must be neither read into C nor written.
                let (lda, ldb, ldc) = (k + 3, n + 5, n + 2);
                let a = fill(m * lda, (m * 1000 + k) as u64, 1.0);
                let b = fill(k * ldb, (k * 1000 + n) as u64, 1.0);
                let c0 = fill(m * ldc, 7, 1.0);
                for acc in [false, true] {
                    let run = |path| {
                        let mut c = c0.clone();
                        with_kernel_path(path, || {
                            gemm_rows(
                                View::with_stride(&a, m, k, lda),
                                View::with_stride(&b, k, n, ldb),
                                ViewMut::with_stride(&mut c, m, n, ldc),
                                acc,
                            )
                        });
                        c
                    };
                    let want = run(KernelPath::Fallback);
                    for path in simd_paths() {
                        let got = run(path);
                        for i in 0..m {
                            for j in 0..ldc {
                                let idx = i * ldc + j;
                                if j >= n {
                                    assert_eq!(got[idx].to_bits(), c0[idx].to_bits());
                                    assert_eq!(want[idx].to_bits(), c0[idx].to_bits());
                                    continue;
                                }
                                let mut mag = if acc { c0[idx].abs() as f64 } else { 0.0 };
                                for l in 0..k {
                                    mag += (a[i * lda + l] as f64 * b[l * ldb + j] as f64).abs();
                                }
                                let tol = 2.0 * (k as f64 + 2.0) * f32::EPSILON as f64 * mag;
                                let d = (got[idx] as f64 - want[idx] as f64).abs();
                                assert!(
                                    d <= tol,
                                    "{path:?} m={m} k={k} n={n} acc={acc} ({i}, {j}): {} vs {} (tol {tol:e})",
                                    got[idx],
                                    want[idx]
                                );
                            }
                        }
                    }
                }
            }
        }
    }
}

/// The SIMD row kernels (AVX2, and AVX-512 where the CPU has it) over the same sizes as above:
/// every element bit for bit the scalar chain `c ← a·b + c` (`f32::mul_add`) in increasing l,
/// from 0 or from C, and every row alone (m = 1, A and C at that row) bit for bit the same
/// row inside the block. Against a naive f64 product within 2·(k + 2)·ε₃₂·Σ |A_il B_lj|.
#[test]
fn gemm_rows_simd_rows_are_fma_chains_independent_of_the_other_rows() {
    let paths = simd_row_paths();
    eprintln!("SIMD row kernels checked: {paths:?}");
    for path in paths {
        with_kernel_path(path, || {
            for &m in &[1usize, 2, 5, 6, 7, 11, 13] {
                for &k in &SIZES[1..] {
                    for &n in &SIZES[1..] {
                        check_rows(path, m, k, n);
                    }
                }
            }
            // The LSTM surrogate's shapes (k = I + H = 209 or I = 9, n = 4H = 800) and a k
            // over one inner block of either kernel.
            for &(m, k, n) in &[(20, 209, 800), (7, 9, 800), (6, 300, 40)] {
                check_rows(path, m, k, n);
            }
        });
    }
}

fn check_rows(path: KernelPath, m: usize, k: usize, n: usize) {
    let (lda, ldb, ldc) = (k + 3, n + 5, n + 2);
    let a = fill(m * lda, (m * 1000 + k) as u64, 1.0);
    let b = fill(k * ldb, (k * 1000 + n) as u64, 1.0);
    let c0 = fill(m * ldc, 7, 1.0);
    for acc in [false, true] {
        let mut c = c0.clone();
        gemm_rows(
            View::with_stride(&a, m, k, lda),
            View::with_stride(&b, k, n, ldb),
            ViewMut::with_stride(&mut c, m, n, ldc),
            acc,
        );
        for i in 0..m {
            let mut alone = c0[i * ldc..(i + 1) * ldc].to_vec();
            gemm_rows(
                View::with_stride(&a[i * lda..], 1, k, lda),
                View::with_stride(&b, k, n, ldb),
                ViewMut::with_stride(&mut alone, 1, n, ldc),
                acc,
            );
            for j in 0..ldc {
                let (got, idx) = (c[i * ldc + j], i * ldc + j);
                let what = format!("{path:?} m={m} k={k} n={n} acc={acc} ({i}, {j})");
                if j >= n {
                    assert_eq!(got.to_bits(), c0[idx].to_bits(), "outside C: {what}");
                    assert_eq!(alone[j].to_bits(), c0[idx].to_bits(), "outside C: {what}");
                    continue;
                }
                let (mut chain, mut want, mut mag) = if acc {
                    (c0[idx], c0[idx] as f64, c0[idx].abs() as f64)
                } else {
                    (0.0f32, 0.0, 0.0)
                };
                for l in 0..k {
                    let (x, y) = (a[i * lda + l], b[l * ldb + j]);
                    chain = x.mul_add(y, chain);
                    want += x as f64 * y as f64;
                    mag += (x as f64 * y as f64).abs();
                }
                assert_eq!(
                    got.to_bits(),
                    chain.to_bits(),
                    "chain {what}: {got} vs {chain}"
                );
                assert_eq!(got.to_bits(), alone[j].to_bits(), "alone {what}");
                let tol = 2.0 * (k as f64 + 2.0) * f32::EPSILON as f64 * mag;
                assert!(
                    (got as f64 - want).abs() <= tol,
                    "f64 {what}: {got} vs {want}"
                );
            }
        }
    }
}

/// k = 0 with empty (dangling-pointer) slices for A and B: C ← 0, or C unchanged when
/// accumulating, on every path; m = 0 and n = 0 leave C alone.
#[test]
fn gemm_rows_empty_products_touch_no_pointer() {
    for path in [KernelPath::Auto, KernelPath::Avx2, KernelPath::Fallback] {
        with_kernel_path(path, || {
            let empty: [f32; 0] = [];
            for (m, n) in [(3, 20), (1, 1), (6, 81)] {
                for acc in [false, true] {
                    let mut c = vec![2.5f32; m * n];
                    gemm_rows(
                        View::new(&empty, m, 0),
                        View::new(&empty, 0, n),
                        ViewMut::new(&mut c, m, n),
                        acc,
                    );
                    let want = if acc { 2.5 } else { 0.0 };
                    assert!(c.iter().all(|&v| v == want), "{path:?} m={m} n={n} {acc}");
                }
            }
            let b = fill(4 * 5, 1, 1.0);
            let mut none: [f32; 0] = [];
            gemm_rows(
                View::new(&empty, 0, 4),
                View::new(&b, 4, 5),
                ViewMut::new(&mut none, 0, 5),
                false,
            );
            let a = fill(3 * 4, 2, 1.0);
            gemm_rows(
                View::new(&a, 3, 4),
                View::new(&empty, 4, 0),
                ViewMut::new(&mut none, 3, 0),
                false,
            );
        });
    }
}

#[test]
fn lstm_cell_simd_matches_fallback() {
    for &nh in &SIZES {
        for first in [true, false] {
            for scale in [0.5f32, 4.0, 60.0] {
                let a = fill(4 * nh, nh as u64 + 11, scale);
                let bias = fill(4 * nh, 5, 1.0);
                let c0 = fill(nh, 9, 2.0);
                let run = |path| {
                    let (mut c, mut h) = (c0.clone(), vec![f32::NAN; nh]);
                    with_kernel_path(path, || lstm_cell(&a, &bias, &mut c, &mut h, first, 1e-30));
                    (c, h)
                };
                let (c_fb, h_fb) = run(KernelPath::Fallback);
                for path in simd_paths() {
                    let (c, h) = run(path);
                    let bitwise = with_kernel_path(path, kernel_path) != "avx512";
                    for j in 0..nh {
                        let what = format!("{path:?} nh={nh} first={first} scale={scale} j={j}");
                        if bitwise {
                            assert_eq!(c[j].to_bits(), c_fb[j].to_bits(), "c {what}");
                            assert_eq!(h[j].to_bits(), h_fb[j].to_bits(), "h {what}");
                        } else {
                            let cp = if first { 0.0 } else { c0[j].abs() };
                            let tol_c = 2e-6 * (1.0 + cp);
                            assert!(
                                (c[j] - c_fb[j]).abs() <= tol_c,
                                "c {what}: {} vs {}",
                                c[j],
                                c_fb[j]
                            );
                            assert!(
                                (h[j] - h_fb[j]).abs() <= 2e-6,
                                "h {what}: {} vs {}",
                                h[j],
                                h_fb[j]
                            );
                        }
                    }
                }
            }
        }
    }
}

#[test]
fn activations_simd_match_fallback() {
    let mut sizes = SIZES.to_vec();
    sizes.push(1000);
    for &n in &sizes {
        let mut x = fill(n, n as u64 + 3, 30.0);
        // Specials in the first lanes (where there are any).
        for (v, s) in x
            .iter_mut()
            .zip([f32::NAN, f32::INFINITY, f32::NEG_INFINITY, -0.0, 1e30])
        {
            *v = s;
        }
        for f in [sigmoid_inplace::<f32>, tanh_inplace::<f32>] {
            let run = |path| {
                let mut y = x.clone();
                with_kernel_path(path, || f(&mut y));
                y
            };
            let want = run(KernelPath::Fallback);
            for path in simd_paths() {
                let got = run(path);
                for (j, (g, w)) in got.iter().zip(&want).enumerate() {
                    assert!(
                        (g.is_nan() && w.is_nan()) || g.to_bits() == w.to_bits(),
                        "{path:?} n={n} x[{j}] = {}: {g} vs {w}",
                        x[j]
                    );
                }
            }
        }
    }
}

/// `gemm` always runs faer's product: the same bits whatever the kernel path.
#[test]
fn gemm_does_not_depend_on_the_kernel_path() {
    for &(m, k, n) in &[(0, 3, 4), (1, 1, 1), (7, 15, 17), (16, 33, 200), (33, 0, 5)] {
        let a = fill(m * k, 1, 1.0);
        let b = fill(k * n, 2, 1.0);
        let run = |path| {
            let mut c = fill(m * n, 3, 1.0);
            with_kernel_path(path, || {
                gemm(
                    1.5,
                    View::new(&a, m, k),
                    View::new(&b, k, n),
                    0.5,
                    ViewMut::new(&mut c, m, n),
                    Par::Seq,
                )
            });
            c
        };
        let want = run(KernelPath::Fallback);
        assert_eq!(run(KernelPath::Auto), want, "m={m} k={k} n={n}");
    }
}
