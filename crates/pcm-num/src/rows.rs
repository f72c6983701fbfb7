//! `C ← A·B (+ C)` for a few rows of A against a wide, cache-resident B: the gate products of
//! batched LSTM inference (A: B windows × (I+H), B: the (I+H) × 4H weights).
//!
//! For `f32` on x86-64 CPUs with AVX-512F this is a register-blocked kernel that reads B in
//! place (row-major, no packing per call: B is reused across calls and stays in the L2 cache):
//! tiles of 5 rows × 80 columns (25 accumulators of 16 lanes), one broadcast of A and five
//! loads of B per k; the inner dimension in blocks of ≤ 112 so that one block of a column panel
//! stays in the L1 cache while all rows pass over it. Every element of C is the sum over k in
//! increasing order, one FMA per term, so a row's result does not depend on how many other rows
//! are in the product (a batch gives the same bits as each window alone). Other types, CPUs,
//! transposed operands and [`crate::KernelPath::Fallback`] / [`crate::KernelPath::Avx2`] go
//! through [`crate::gemm()`] (faer), which does not promise that: there a row alone and the same
//! row inside a block can differ in the last bits.

use crate::float::sealed::{Sealed, Token};
use crate::{gemm, Float, Par, View, ViewMut};

/// `C ← A·B` (`accumulate = false`) or `C ← C + A·B` (`accumulate = true`) for non-transposed
/// row-major views: `A` is m × k, `B` is k × n, `C` is m × n.
///
/// ```text
/// C[i, j] ← [C[i, j] +] Σ_l A[i, l] · B[l, j]
/// ```
///
/// Tuned for small m (a block of windows) and a B that stays in cache between calls; the
/// previous contents of `C` are not read when `accumulate` is false.
///
/// ```
/// use pcm_num::{gemm_rows, View, ViewMut};
/// let a = [1.0f32, 2.0, 3.0, 4.0]; // [[1, 2], [3, 4]]
/// let b = [1.0f32, 0.0, 1.0, 1.0]; // [[1, 0], [1, 1]]
/// let mut c = [f32::NAN; 4];
/// gemm_rows(View::new(&a, 2, 2), View::new(&b, 2, 2), ViewMut::new(&mut c, 2, 2), false);
/// assert_eq!(c, [3.0, 2.0, 7.0, 4.0]);
/// ```
///
/// The f32 kernel is chosen at run time from the CPU and [`crate::KernelPath`]; an empty
/// product (m, n or k = 0) is handled here (k = 0: `C ← 0`, or `C` unchanged when
/// accumulating) without reaching a kernel.
///
/// # Panics
/// If the shapes are incompatible (`A.cols() != B.rows()`, or `C` is not
/// `A.rows() × B.cols()`).
#[track_caller]
pub fn gemm_rows<T: Float>(a: View<'_, T>, b: View<'_, T>, c: ViewMut<'_, T>, accumulate: bool) {
    let (m, k) = (a.rows(), a.cols());
    let (kb, n) = (b.rows(), b.cols());
    assert!(
        k == kb && c.rows() == m && c.cols() == n,
        "gemm_rows: shape mismatch: A {m}x{k}, B {kb}x{n}, C {}x{} (need A m×k, B k×n, C m×n)",
        c.rows(),
        c.cols()
    );
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            c.fill(T::ZERO);
        }
        return;
    }
    <T as Sealed>::gemm_rows_hook(Token::new(), a, b, c, accumulate);
}

/// The portable path: [`crate::gemm()`] over faer.
pub(crate) fn rows_generic<T: Float>(a: View<'_, T>, b: View<'_, T>, c: ViewMut<'_, T>, acc: bool) {
    let beta = if acc { T::ONE } else { T::ZERO };
    gemm(T::ONE, a, b, beta, c, Par::Seq);
}

/// The f32 path: the AVX-512 kernel where it applies (non-transposed, non-empty operands, a CPU
/// with AVX-512F, a [`crate::KernelPath`] that allows it), else [`rows_generic`].
///
/// # Panics
/// If the shapes are incompatible (checked again here because the AVX-512 kernel relies on
/// them).
pub(crate) fn rows_f32(a: View<'_, f32>, b: View<'_, f32>, c: ViewMut<'_, f32>, acc: bool) {
    #[cfg(target_arch = "x86_64")]
    if !a.is_transposed()
        && !b.is_transposed()
        && crate::path::allows_avx512()
        && crate::path::x86::has_avx512()
    {
        let (m, k, n) = (a.rows(), a.cols(), b.cols());
        assert!(
            b.rows() == k && c.rows() == m && c.cols() == n,
            "gemm_rows (f32 kernel): shape mismatch"
        );
        if m > 0 && k > 0 && n > 0 {
            let (lda, ldb, ldc) = (a.stride(), b.stride(), c.stride());
            let (pa, pb) = (a.data().as_ptr(), b.data().as_ptr());
            let pc = c.into_data().as_mut_ptr();
            // SAFETY: AVX-512F is available (detected above). m, k, n ≥ 1 (checked just
            // above). The views are not transposed, so their stored shapes are the shapes
            // used, which agree (asserted above): A m × k, B k × n, C m × n. Every view holds
            // at least (rows − 1)·stride + cols elements from its pointer on, with
            // stride ≥ cols (the invariant of `View::with_stride` / `ViewMut::with_stride`,
            // whose fields are private to `gemm.rs` and never changed after construction),
            // which is what `gemm_rows_avx512` requires. C is borrowed mutably and A, B
            // shared for the whole call, so C overlaps neither.
            unsafe { x86::gemm_rows_avx512(m, k, n, pa, lda, pb, ldb, pc, ldc, acc) };
            return;
        }
    }
    rows_generic(a, b, c, acc);
}

// AVX-512 intrinsics and `target_feature(enable = "avx512f")` are stable since Rust 1.89, the
// workspace's `rust-version`.
#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    /// Vectors of 16 lanes per tile row.
    const NV: usize = 5;
    /// Rows per tile.
    const MR: usize = 5;

    /// One tile: rows `R` (≤ MR) × `V` vectors (≤ NV; the last one masked by `last`).
    ///
    /// # Safety
    /// AVX-512F; `pa` points at R rows of k elements `lda` apart, `pb` at k rows of
    /// w = 16·(V−1) + popcount(last) elements `ldb` apart, `pc` at R rows of w elements `ldc`
    /// apart (all readable; C writable and overlapping neither A nor B); `last` ≠ 0.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    unsafe fn tile<const R: usize, const V: usize>(
        k: usize,
        pa: *const f32,
        lda: usize,
        pb: *const f32,
        ldb: usize,
        pc: *mut f32,
        ldc: usize,
        last: __mmask16,
        acc: bool,
    ) {
        let mask = |v: usize| if v + 1 == V { last } else { 0xffff };
        // SAFETY: the CPU supports AVX-512F (contract), which the intrinsics need. r < R,
        // l < k and v < V, so every pointer formed (pc + r·ldc + 16v, pb + l·ldb + 16v,
        // pa + r·lda + l) points at an element of the rows described in the contract
        // (16v < w because `last` ≠ 0); the lanes a masked load or store touches lie inside
        // its row (`mask(v)` has only the lanes < w − 16v set); masked-off lanes are not
        // accessed.
        unsafe {
            let mut s = [[_mm512_setzero_ps(); V]; R];
            if acc {
                for (r, sr) in s.iter_mut().enumerate() {
                    for (v, sv) in sr.iter_mut().enumerate() {
                        *sv = _mm512_maskz_loadu_ps(mask(v), pc.add(r * ldc + 16 * v));
                    }
                }
            }
            for l in 0..k {
                let brow = pb.add(l * ldb);
                let mut bv = [_mm512_setzero_ps(); V];
                for (v, b) in bv.iter_mut().enumerate() {
                    *b = _mm512_maskz_loadu_ps(mask(v), brow.add(16 * v));
                }
                for (r, sr) in s.iter_mut().enumerate() {
                    let av = _mm512_set1_ps(*pa.add(r * lda + l));
                    for (sv, &b) in sr.iter_mut().zip(&bv) {
                        *sv = _mm512_fmadd_ps(av, b, *sv);
                    }
                }
            }
            for (r, sr) in s.iter().enumerate() {
                for (v, &sv) in sr.iter().enumerate() {
                    _mm512_mask_storeu_ps(pc.add(r * ldc + 16 * v), mask(v), sv);
                }
            }
        }
    }

    /// One column panel (`V` vectors, the last masked by `last`) of all m rows: full tiles
    /// of [`MR`] rows, then the row tail.
    ///
    /// # Safety
    /// As [`gemm_rows_avx512`] (m, k ≥ 1), for the w = 16·(V−1) + popcount(last) columns of
    /// this panel (`pb`, `pc` at its first column); `last` ≠ 0.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    unsafe fn panel<const V: usize>(
        m: usize,
        k: usize,
        pa: *const f32,
        lda: usize,
        pb: *const f32,
        ldb: usize,
        pc: *mut f32,
        ldc: usize,
        last: __mmask16,
        acc: bool,
    ) {
        let mut i = 0;
        // SAFETY: each tile gets rows i..i + R ≤ m of A and C (pointers formed only for
        // i < m, so they point at an element of row i) and all k rows of this panel of B,
        // which is the contract of `tile`.
        unsafe {
            while i + MR <= m {
                let (a, c) = (pa.add(i * lda), pc.add(i * ldc));
                tile::<MR, V>(k, a, lda, pb, ldb, c, ldc, last, acc);
                i += MR;
            }
            if i < m {
                let (a, c) = (pa.add(i * lda), pc.add(i * ldc));
                match m - i {
                    1 => tile::<1, V>(k, a, lda, pb, ldb, c, ldc, last, acc),
                    2 => tile::<2, V>(k, a, lda, pb, ldb, c, ldc, last, acc),
                    3 => tile::<3, V>(k, a, lda, pb, ldb, c, ldc, last, acc),
                    _ => tile::<4, V>(k, a, lda, pb, ldb, c, ldc, last, acc),
                }
            }
        }
    }

    /// Rows of B per block of the inner dimension: a block of one column panel (KC × 80
    /// floats, ≤ 36 KiB) stays in the L1 cache while every row of A passes over it.
    const KC_MAX: usize = 112;

    /// `C ← [C +] A·B` on raw row-major storage (m × k, k × n, m × n with the given strides).
    ///
    /// Loop order: blocks of the inner dimension (partial sums stored in C between blocks,
    /// which does not change the rounding: each element is still summed in increasing k, one
    /// FMA per term), column panels of 80, tiles of 5 rows.
    ///
    /// # Safety
    /// AVX-512F; m, k, n ≥ 1; `pa` points at m rows of k readable elements `lda` apart, `pb`
    /// at k rows of n readable elements `ldb` apart, `pc` at m rows of n writable elements
    /// `ldc` apart, and C overlaps neither A nor B.
    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn gemm_rows_avx512(
        m: usize,
        k: usize,
        n: usize,
        pa: *const f32,
        lda: usize,
        pb: *const f32,
        ldb: usize,
        pc: *mut f32,
        ldc: usize,
        acc: bool,
    ) {
        debug_assert!(m >= 1 && k >= 1 && n >= 1);
        let blocks = k.div_ceil(KC_MAX);
        let kc = k.div_ceil(blocks);
        let mut l0 = 0;
        // SAFETY: l0 < k inside the loop and the column offsets j < n, so every pointer
        // formed (pa + l0, pb + l0·ldb (+ j), pc + j) points at an element of row 0 of A,
        // row l0 of B, row 0 of C. Each panel gets all m rows, the inner indices
        // l0..l0 + kl ≤ k and the columns j..j + w ≤ n (w = 80 for full panels, else
        // `left` = n − j with `last` the mask of its final 1..16 columns, never 0): the
        // contract of `panel`.
        unsafe {
            while l0 < k {
                let kl = kc.min(k - l0);
                let acc_b = acc || l0 > 0;
                let (a, b) = (pa.add(l0), pb.add(l0 * ldb));
                let mut j = 0;
                while j + 16 * NV <= n {
                    panel::<NV>(m, kl, a, lda, b.add(j), ldb, pc.add(j), ldc, 0xffff, acc_b);
                    j += 16 * NV;
                }
                let left = n - j;
                if left > 0 {
                    let v = left.div_ceil(16);
                    let rem = left - 16 * (v - 1);
                    let last = if rem == 16 {
                        0xffff
                    } else {
                        ((1u32 << rem) - 1) as __mmask16
                    };
                    let (b, c) = (b.add(j), pc.add(j));
                    match v {
                        1 => panel::<1>(m, kl, a, lda, b, ldb, c, ldc, last, acc_b),
                        2 => panel::<2>(m, kl, a, lda, b, ldb, c, ldc, last, acc_b),
                        3 => panel::<3>(m, kl, a, lda, b, ldb, c, ldc, last, acc_b),
                        _ => panel::<4>(m, kl, a, lda, b, ldb, c, ldc, last, acc_b),
                    }
                }
                l0 += kl;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{with_kernel_path, KernelPath};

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

    /// Every row count of the 5-row tiles and every column tail of the 80-column panels, with
    /// strided operands, against a sequential f64 sum (the AVX-512 kernel where the CPU has it,
    /// and faer's product); the result of a row is independent of
    /// the other rows (a row block gives bit-identical rows).
    #[test]
    fn matches_a_naive_product_for_all_tails_and_strides() {
        for path in [KernelPath::Auto, KernelPath::Fallback] {
            with_kernel_path(path, all_tails_and_strides);
        }
    }

    fn all_tails_and_strides() {
        for &(m, k, n) in &[
            (1, 9, 800),
            (6, 250, 96),
            (2, 113, 40),
            (5, 209, 800),
            (7, 3, 17),
            (13, 20, 96),
            (4, 1, 1),
            (11, 33, 161),
            (3, 0, 20),
        ] {
            let (lda, ldb, ldc) = (k + 3, n + 5, n + 2);
            let a = fill(m * lda, 1);
            let b = fill(k.max(1) * ldb, 2);
            for acc in [false, true] {
                let c0 = fill(m * ldc, 3);
                let mut c = c0.clone();
                gemm_rows(
                    View::with_stride(&a, m, k, lda),
                    View::with_stride(&b, k, n, ldb),
                    ViewMut::with_stride(&mut c, m, n, ldc),
                    acc,
                );
                for i in 0..m {
                    for j in 0..ldc {
                        let got = c[i * ldc + j];
                        if j >= n {
                            assert_eq!(got.to_bits(), c0[i * ldc + j].to_bits(), "outside C");
                            continue;
                        }
                        let mut want = if acc { c0[i * ldc + j] as f64 } else { 0.0 };
                        for l in 0..k {
                            want += a[i * lda + l] as f64 * b[l * ldb + j] as f64;
                        }
                        assert!(
                            (got as f64 - want).abs() < 1e-5 * (1.0 + k as f64).sqrt(),
                            "m={m} k={k} n={n} acc={acc} ({i}, {j}): {got} vs {want}"
                        );
                    }
                }
                // AVX-512 kernel: row 0 alone gives the same bits as row 0 inside the block
                // (faer's product does not promise this).
                if crate::kernel_path() != "avx512" {
                    continue;
                }
                let mut c1 = c0[..ldc].to_vec();
                gemm_rows(
                    View::with_stride(&a, 1, k, lda),
                    View::with_stride(&b, k, n, ldb),
                    ViewMut::with_stride(&mut c1, 1, n, ldc),
                    acc,
                );
                assert_eq!(&c1[..n], &c[..n]);
            }
        }
    }

    #[test]
    fn f64_and_transposed_operands_use_the_general_product() {
        let a = [1.0f64, 2.0, 3.0, 4.0];
        let b = [1.0f64, 0.0, 1.0, 1.0];
        let mut c = [1.0f64; 4];
        gemm_rows(
            View::new(&a, 2, 2),
            View::new(&b, 2, 2).t(),
            ViewMut::new(&mut c, 2, 2),
            true,
        );
        assert_eq!(c, [2.0, 4.0, 4.0, 8.0]);
        let a32 = [1.0f32, 2.0, 3.0, 4.0];
        let mut c32 = [0.0f32; 4];
        gemm_rows(
            View::new(&a32, 2, 2).t(),
            View::new(&a32, 2, 2),
            ViewMut::new(&mut c32, 2, 2),
            false,
        );
        assert_eq!(c32, [10.0, 14.0, 14.0, 20.0]);
    }

    #[test]
    #[should_panic(expected = "gemm_rows: shape mismatch")]
    fn shape_mismatch_panics() {
        let a = [0.0f32; 6];
        let mut c = [0.0f32; 4];
        gemm_rows(
            View::new(&a, 2, 3),
            View::new(&a, 2, 3),
            ViewMut::new(&mut c, 2, 2),
            false,
        );
    }
}
