//! `C ← A·B (+ C)` for a few rows of A against a wide, cache-resident B: the gate products of
//! batched LSTM inference (A: B windows × (I+H), B: the (I+H) × 4H weights).
//!
//! For `f32` on x86-64 this is a register-blocked kernel that reads B in place (row-major, no
//! packing per call: B is reused across calls and stays in cache; the LSTM's 209 × 800 f32
//! weights, 670 KB, fit a 1–2 MiB L2 but not Zen 3's 512 KiB, where they come from L3), chosen
//! at run time:
//!
//! - with AVX-512F: tiles of 5 rows × 80 columns (25 accumulators of 16 lanes), one broadcast
//!   of A and five loads of B per k; the inner dimension in blocks of ≤ 112 so that one block
//!   of a column panel stays in the L1 cache while all rows pass over it;
//! - with AVX2 + FMA (no AVX-512F, or [`crate::KernelPath::Avx2`]): tiles of 6 rows × 16
//!   columns (12 accumulators of 8 lanes, two vectors of B and one broadcast of A: 15 of the
//!   16 ymm registers), the inner dimension in blocks of ≤ 256 (a block of a panel ≤ 16 KiB);
//!   column tails by masked loads and stores.
//!
//! Both kernels compute every element of C as the sum over k in increasing order, one FMA per
//! term (from 0, or from C when accumulating), so a row's result does not depend on how many
//! other rows are in the product (a batch gives the same bits as each window alone), and the
//! two kernels give the same bits. Other types, CPUs, transposed operands and
//! [`crate::KernelPath::Fallback`] go through [`crate::gemm()`] (faer), which does not promise
//! that: there a row alone and the same row inside a block can differ in the last bits.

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

/// The f32 path: the AVX-512 kernel, else the AVX2 + FMA kernel, where it applies
/// (non-transposed operands, a CPU with the instruction set, a [`crate::KernelPath`] that
/// allows it), else [`rows_generic`].
///
/// # Panics
/// If the shapes are incompatible (checked again here because the SIMD kernels rely on
/// them).
pub(crate) fn rows_f32(a: View<'_, f32>, b: View<'_, f32>, c: ViewMut<'_, f32>, acc: bool) {
    #[cfg(target_arch = "x86_64")]
    if !a.is_transposed() && !b.is_transposed() {
        use crate::path::{self, x86::has_avx2, x86::has_avx512};
        let avx512 = path::allows_avx512() && has_avx512();
        if avx512 || (path::allows_avx2() && has_avx2()) {
            let (m, k, n) = (a.rows(), a.cols(), b.cols());
            assert!(
                b.rows() == k && c.rows() == m && c.cols() == n,
                "gemm_rows (f32 kernel): shape mismatch"
            );
            if m > 0 && k > 0 && n > 0 {
                let (lda, ldb, ldc) = (a.stride(), b.stride(), c.stride());
                let (pa, pb) = (a.data().as_ptr(), b.data().as_ptr());
                let pc = c.into_data().as_mut_ptr();
                // SAFETY: the CPU supports AVX-512F (`avx512`) or else AVX2 and FMA (detected
                // just above). m, k, n ≥ 1 (checked just above). The views are not
                // transposed, so their stored shapes are the shapes used, which agree
                // (asserted above): A m × k, B k × n, C m × n. Every view holds at least
                // (rows − 1)·stride + cols elements from its pointer on, with stride ≥ cols
                // (the invariant of `View::with_stride` / `ViewMut::with_stride`, whose
                // fields are private to `gemm.rs` and never changed after construction),
                // which is what `gemm_rows_avx512` and `gemm_rows_avx2` require. C is
                // borrowed mutably and A, B shared for the whole call, so C overlaps neither.
                unsafe {
                    if avx512 {
                        x86::gemm_rows_avx512(m, k, n, pa, lda, pb, ldb, pc, ldc, acc);
                    } else {
                        x86::gemm_rows_avx2(m, k, n, pa, lda, pb, ldb, pc, ldc, acc);
                    }
                }
                return;
            }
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
                        4 => panel::<4>(m, kl, a, lda, b, ldb, c, ldc, last, acc_b),
                        _ => panel::<5>(m, kl, a, lda, b, ldb, c, ldc, last, acc_b),
                    }
                }
                l0 += kl;
            }
        }
    }

    /// AVX2: vectors of 8 lanes per tile row.
    const NV2: usize = 2;
    /// AVX2: rows per tile. MR2 × NV2 accumulators + NV2 vectors of B + one broadcast of A
    /// = 15 of the 16 ymm registers. (4 × 3, which needs all 16, made LLVM spill an
    /// accumulator and shuffle registers every k: about half the speed on Zen 3.)
    const MR2: usize = 6;
    /// AVX2: rows of B per block of the inner dimension: a block of one column panel
    /// (KC2_MAX × 8·NV2 floats, ≤ 16 KiB) stays in the L1 cache (32 KiB on current x86 cores)
    /// while every row of A passes over it.
    const KC2_MAX: usize = 256;

    /// Loads 8 floats from `p`, or only the lanes of `mask` (the others 0, not accessed) when
    /// `MASKED`.
    ///
    /// # Safety
    /// AVX; the 8 floats from `p` on (only the lanes of `mask` when `MASKED`) readable.
    #[inline(always)]
    unsafe fn load8<const MASKED: bool>(p: *const f32, mask: __m256i) -> __m256 {
        // SAFETY: the contract: the lanes accessed are readable (`vmaskmovps` does not access
        // masked-off lanes, so they cannot fault).
        unsafe {
            if MASKED {
                _mm256_maskload_ps(p, mask)
            } else {
                _mm256_loadu_ps(p)
            }
        }
    }

    /// Stores `x` at `p`, or only the lanes of `mask` (the others not accessed) when `MASKED`.
    ///
    /// # Safety
    /// AVX; the 8 floats from `p` on (only the lanes of `mask` when `MASKED`) writable.
    #[inline(always)]
    unsafe fn store8<const MASKED: bool>(p: *mut f32, mask: __m256i, x: __m256) {
        // SAFETY: the contract (`vmaskmovps` does not access masked-off lanes).
        unsafe {
            if MASKED {
                _mm256_maskstore_ps(p, mask, x)
            } else {
                _mm256_storeu_ps(p, x)
            }
        }
    }

    /// One AVX2 tile: rows `R` (≤ MR2) × `V` vectors of 8 (≤ NV2); when `MASKED`, the last
    /// vector only the lanes of `last`.
    ///
    /// # Safety
    /// AVX2 + FMA; `pa` points at R rows of k elements `lda` apart, `pb` at k rows of
    /// w = 8·(V−1) + (lanes of `last` if `MASKED`, else 8) elements `ldb` apart, `pc` at R
    /// rows of w elements `ldc` apart (all readable; C writable and overlapping neither A nor
    /// B); when `MASKED`, `last` has lanes 0..r set (all bits) and the others clear, r ≥ 1.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    unsafe fn tile2<const R: usize, const V: usize, const MASKED: bool>(
        k: usize,
        pa: *const f32,
        lda: usize,
        pb: *const f32,
        ldb: usize,
        pc: *mut f32,
        ldc: usize,
        last: __m256i,
        acc: bool,
    ) {
        // SAFETY: the CPU supports AVX2 and FMA (contract), which the intrinsics need. r < R,
        // l < k and v < V, so every pointer formed (pc + r·ldc + 8v, pb + l·ldb + 8v,
        // pa + r·lda + l) points at an element of the rows described in the contract
        // (8v < w because the masked last vector has ≥ 1 lane); a full load or store of
        // vector v touches 8v..8v + 8 ≤ w, the masked last one only the lanes < w − 8v
        // (`load8` / `store8` with `MASKED` for v = V − 1 only).
        unsafe {
            let mut s = [[_mm256_setzero_ps(); V]; R];
            if acc {
                for (r, sr) in s.iter_mut().enumerate() {
                    for (v, sv) in sr.iter_mut().enumerate() {
                        let p = pc.add(r * ldc + 8 * v);
                        *sv = if MASKED && v + 1 == V {
                            load8::<true>(p, last)
                        } else {
                            load8::<false>(p, last)
                        };
                    }
                }
            }
            for l in 0..k {
                let brow = pb.add(l * ldb);
                let mut bv = [_mm256_setzero_ps(); V];
                for (v, b) in bv.iter_mut().enumerate() {
                    let p = brow.add(8 * v);
                    *b = if MASKED && v + 1 == V {
                        load8::<true>(p, last)
                    } else {
                        load8::<false>(p, last)
                    };
                }
                for (r, sr) in s.iter_mut().enumerate() {
                    let av = _mm256_broadcast_ss(&*pa.add(r * lda + l));
                    for (sv, &b) in sr.iter_mut().zip(&bv) {
                        *sv = _mm256_fmadd_ps(av, b, *sv);
                    }
                }
            }
            for (r, sr) in s.iter().enumerate() {
                for (v, &sv) in sr.iter().enumerate() {
                    let p = pc.add(r * ldc + 8 * v);
                    if MASKED && v + 1 == V {
                        store8::<true>(p, last, sv);
                    } else {
                        store8::<false>(p, last, sv);
                    }
                }
            }
        }
    }

    /// One AVX2 column panel (`V` vectors, the last masked by `last` when `MASKED`) of all m
    /// rows: full tiles of [`MR2`] rows, then the row tail.
    ///
    /// # Safety
    /// As [`gemm_rows_avx2`] (m, k ≥ 1), for the w columns of this panel (`pb`, `pc` at its
    /// first column) described in [`tile2`]'s contract, with `last` as there.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    unsafe fn panel2<const V: usize, const MASKED: bool>(
        m: usize,
        k: usize,
        pa: *const f32,
        lda: usize,
        pb: *const f32,
        ldb: usize,
        pc: *mut f32,
        ldc: usize,
        last: __m256i,
        acc: bool,
    ) {
        let mut i = 0;
        // SAFETY: each tile gets rows i..i + R ≤ m of A and C (pointers formed only for
        // i < m, so they point at an element of row i) and all k rows of this panel of B,
        // which is the contract of `tile2`.
        unsafe {
            while i + MR2 <= m {
                let (a, c) = (pa.add(i * lda), pc.add(i * ldc));
                tile2::<MR2, V, MASKED>(k, a, lda, pb, ldb, c, ldc, last, acc);
                i += MR2;
            }
            if i < m {
                let (a, c) = (pa.add(i * lda), pc.add(i * ldc));
                match m - i {
                    1 => tile2::<1, V, MASKED>(k, a, lda, pb, ldb, c, ldc, last, acc),
                    2 => tile2::<2, V, MASKED>(k, a, lda, pb, ldb, c, ldc, last, acc),
                    3 => tile2::<3, V, MASKED>(k, a, lda, pb, ldb, c, ldc, last, acc),
                    4 => tile2::<4, V, MASKED>(k, a, lda, pb, ldb, c, ldc, last, acc),
                    _ => tile2::<5, V, MASKED>(k, a, lda, pb, ldb, c, ldc, last, acc),
                }
            }
        }
    }

    /// `C ← [C +] A·B` on raw row-major storage (m × k, k × n, m × n with the given strides),
    /// with AVX2 + FMA.
    ///
    /// Loop order: blocks of the inner dimension of ≤ [`KC2_MAX`] (partial sums stored in C
    /// between blocks, which does not change the rounding), column panels of 8·[`NV2`], tiles
    /// of [`MR2`] rows. Each element is the sum over k in increasing order, one FMA per term,
    /// starting from 0 (or from C when accumulating): the same bits as [`gemm_rows_avx512`],
    /// and the same bits for a row whatever the other rows.
    ///
    /// # Safety
    /// AVX2 and FMA; m, k, n ≥ 1; `pa` points at m rows of k readable elements `lda` apart,
    /// `pb` at k rows of n readable elements `ldb` apart, `pc` at m rows of n writable
    /// elements `ldc` apart, and C overlaps neither A nor B.
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn gemm_rows_avx2(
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
        let blocks = k.div_ceil(KC2_MAX);
        let kc = k.div_ceil(blocks);
        let none = _mm256_setzero_si256();
        let mut l0 = 0;
        // SAFETY: l0 < k inside the loop and the column offsets j < n, so every pointer
        // formed (pa + l0, pb + l0·ldb (+ j), pc + j) points at an element of row 0 of A,
        // row l0 of B, row 0 of C. Each panel gets all m rows, the inner indices
        // l0..l0 + kl ≤ k and the columns j..j + w ≤ n: w = 8·NV2 for full panels, else
        // `left` = n − j = 8·(v − 1) + rem with 1 ≤ v ≤ NV2, 1 ≤ rem ≤ 8, unmasked when
        // rem = 8 and otherwise masked by `last`, whose lanes 0..rem are all-ones and the
        // others 0: the contract of `panel2`.
        unsafe {
            while l0 < k {
                let kl = kc.min(k - l0);
                let acc_b = acc || l0 > 0;
                let (a, b) = (pa.add(l0), pb.add(l0 * ldb));
                let mut j = 0;
                while j + 8 * NV2 <= n {
                    let (b, c) = (b.add(j), pc.add(j));
                    panel2::<NV2, false>(m, kl, a, lda, b, ldb, c, ldc, none, acc_b);
                    j += 8 * NV2;
                }
                let left = n - j;
                if left > 0 {
                    let v = left.div_ceil(8);
                    let rem = left - 8 * (v - 1);
                    let (b, c) = (b.add(j), pc.add(j));
                    if rem == 8 {
                        panel2::<1, false>(m, kl, a, lda, b, ldb, c, ldc, none, acc_b);
                    } else {
                        let lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
                        let last = _mm256_cmpgt_epi32(_mm256_set1_epi32(rem as i32), lanes);
                        match v {
                            1 => panel2::<1, true>(m, kl, a, lda, b, ldb, c, ldc, last, acc_b),
                            _ => panel2::<2, true>(m, kl, a, lda, b, ldb, c, ldc, last, acc_b),
                        }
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

    /// Every row count of the tiles (5 rows for AVX-512, 6 for AVX2) and every column tail of
    /// the panels (80 and 16 columns; k past the AVX2 block of 256), with strided operands,
    /// against a sequential f64 sum, on every path this CPU has (`Auto`, `Avx2`, `Fallback`:
    /// faer's product). On the SIMD kernels, also bit for bit against a scalar chain of
    /// `f32::mul_add` in increasing k, and the result of a row is independent of the other rows
    /// (a row block gives bit-identical rows).
    #[test]
    fn matches_a_naive_product_for_all_tails_and_strides() {
        for path in [KernelPath::Auto, KernelPath::Avx2, KernelPath::Fallback] {
            with_kernel_path(path, all_tails_and_strides);
        }
    }

    fn all_tails_and_strides() {
        let simd = crate::kernel_path() != "fallback";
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
            (9, 257, 47),
            (3, 600, 8),
            (8, 5, 23),
            (5, 7, 79),
            (20, 209, 150),
            (2, 2, 7),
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
                        let mut chain = if acc { c0[i * ldc + j] } else { 0.0f32 };
                        for l in 0..k {
                            want += a[i * lda + l] as f64 * b[l * ldb + j] as f64;
                            chain = a[i * lda + l].mul_add(b[l * ldb + j], chain);
                        }
                        let what = format!("m={m} k={k} n={n} acc={acc} ({i}, {j})");
                        assert!(
                            (got as f64 - want).abs() < 1e-5 * (1.0 + k as f64).sqrt(),
                            "{what}: {got} vs {want}"
                        );
                        if simd {
                            assert_eq!(got.to_bits(), chain.to_bits(), "{what}: {got} vs {chain}");
                        }
                    }
                }
                // SIMD kernels: every row alone gives the same bits as inside the block (faer's
                // product does not promise this).
                if !simd {
                    continue;
                }
                for i in 0..m {
                    let mut c1 = c0[i * ldc..(i + 1) * ldc].to_vec();
                    gemm_rows(
                        View::with_stride(&a[i * lda..], 1, k, lda),
                        View::with_stride(&b, k, n, ldb),
                        ViewMut::with_stride(&mut c1, 1, n, ldc),
                        acc,
                    );
                    let (alone, block) = (&c1[..n], &c[i * ldc..i * ldc + n]);
                    let same = alone
                        .iter()
                        .zip(block)
                        .all(|(x, y)| x.to_bits() == y.to_bits());
                    assert!(same, "row {i} alone, m={m} k={k} n={n} acc={acc}");
                }
            }
        }
    }

    /// The AVX2 path really is taken where the CPU has AVX2 + FMA (so the test above checks
    /// the AVX2 kernel there), and not under `Fallback`.
    #[test]
    fn avx2_cap_selects_the_avx2_kernel_where_the_cpu_has_it() {
        #[cfg(target_arch = "x86_64")]
        let want = if crate::path::x86::has_avx2() {
            "avx2"
        } else {
            "fallback"
        };
        #[cfg(not(target_arch = "x86_64"))]
        let want = "fallback";
        assert_eq!(with_kernel_path(KernelPath::Avx2, crate::kernel_path), want);
        assert_eq!(
            with_kernel_path(KernelPath::Fallback, crate::kernel_path),
            "fallback"
        );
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
