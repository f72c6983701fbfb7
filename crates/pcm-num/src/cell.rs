//! The fused LSTM cell update for inference: bias, the four gate nonlinearities, the cell update
//! and the hidden output in one pass over a window's gate row.
//!
//! For one window with pre-activations `a` (4H, gate order i, f, g, o as in PyTorch's
//! `nn.LSTM`, bias not yet added), bias `b` (4H), previous cell state c_{t−1} (H):
//!
//! ```text
//! i = σ(a_i + b_i), f = σ(a_f + b_f), g = tanh(a_g + b_g), o = σ(a_o + b_o)
//! c_t = f ⊙ c_{t−1} + i ⊙ g        (|c_t| < flush set to 0)
//! h_t = o ⊙ tanh(c_t)
//! ```
//!
//! For `f64` this is the exact `std` arithmetic, operation for operation the same as applying
//! [`crate::sigmoid_inplace`] / [`crate::tanh_inplace`] to the gate row and updating the cell
//! element-wise. For `f32` on x86-64 CPUs with AVX-512F it is one explicit 16-lane loop
//! (degree-5 minimax polynomial for eʳ by FMA Horner, `vscalefps` for 2ⁿ, reciprocal estimate + one Newton step
//! instead of a division; absolute error below 5·10⁻⁷ against the exact functions, tested);
//! elsewhere the f32 loop of the approximations behind [`crate::sigmoid_inplace`] (AVX2 + FMA when available).
//! The f32 sigmoid outputs below [`crate::SIGMOID_FLUSH`] are 0 as in [`crate::sigmoid_inplace`];
//! NaN propagates.

use crate::float::sealed::{Sealed, Token};
use crate::Float;

/// One fused LSTM cell step for one window (see the module docs for the equations).
///
/// `a` and `bias` hold the 4H pre-activations and biases (gate order i, f, g, o); `c` holds
/// c_{t−1} on entry (ignored, taken as 0, when `first`) and c_t on return; `h` receives h_t.
/// Cell states with |c_t| < `flush` are set to 0 (keeps later products free of subnormal
/// numbers).
///
/// ```
/// let (a, b) = ([0.0f64; 4], [0.0f64; 4]);
/// let (mut c, mut h) = ([1.0f64], [0.0f64]);
/// pcm_num::lstm_cell(&a, &b, &mut c, &mut h, false, 1e-30);
/// // i = f = o = ½, g = 0: c = ½, h = ½ tanh ½.
/// assert_eq!(c[0], 0.5);
/// assert_eq!(h[0], 0.5 * 0.5f64.tanh());
/// ```
///
/// The f32 kernel is chosen at run time from the CPU and [`crate::KernelPath`].
///
/// # Panics
/// If `c.len() != h.len()` or `a`, `bias` are shorter than `4 · h.len()` (longer ones are
/// used up to `4 · h.len()`).
#[track_caller]
pub fn lstm_cell<T: Float>(a: &[T], bias: &[T], c: &mut [T], h: &mut [T], first: bool, flush: T) {
    let nh = h.len();
    // No overflow: T is f32 or f64 (sealed), so a slice holds at most isize::MAX / 4 of them.
    let n4 = 4 * nh;
    assert!(
        c.len() == nh && a.len() >= n4 && bias.len() >= n4,
        "lstm_cell: shape mismatch: a {}, bias {}, c {}, h {} (need a, bias ≥ 4·h = {n4}, c = h)",
        a.len(),
        bias.len(),
        c.len(),
        nh
    );
    if nh == 0 {
        return;
    }
    <T as Sealed>::lstm_cell_slice(Token::new(), &a[..n4], &bias[..n4], c, h, first, flush);
}

/// The generic loop (exact `std` functions through [`Float`]).
#[inline]
pub(crate) fn cell_generic<T: Float>(
    a: &[T],
    bias: &[T],
    c: &mut [T],
    h: &mut [T],
    first: bool,
    flush: T,
) {
    let nh = h.len();
    for j in 0..nh {
        let i = (a[j] + bias[j]).sigmoid();
        let f = (a[nh + j] + bias[nh + j]).sigmoid();
        let g = (a[2 * nh + j] + bias[2 * nh + j]).tanh();
        let o = (a[3 * nh + j] + bias[3 * nh + j]).sigmoid();
        let cp = if first { T::ZERO } else { c[j] };
        let cn = f * cp + i * g;
        let cn = if cn.abs() < flush { T::ZERO } else { cn };
        c[j] = cn;
        h[j] = cn.tanh() * o;
    }
}

/// The f32 loop over [`crate::act`]'s approximations (vectorised by the compiler).
///
/// Every slice is cut to its exact length before the loop (4H for `a` and `bias`, H for `c`):
/// indexing the remainders of `a` and `bias` (which may be longer) or a `c` of unknown length
/// needs a bounds check per index, and the loop then stays scalar, one element at a time.
#[inline(always)]
fn cell_loop_f32(a: &[f32], bias: &[f32], c: &mut [f32], h: &mut [f32], first: bool, flush: f32) {
    use crate::act::{sigmoid_f32, tanh_f32};
    let nh = h.len();
    let (a, bias, c) = (&a[..4 * nh], &bias[..4 * nh], &mut c[..nh]);
    let (ai, rest) = a.split_at(nh);
    let (af, rest) = rest.split_at(nh);
    let (ag, ao) = rest.split_at(nh);
    let (bi, rest) = bias.split_at(nh);
    let (bf, rest) = rest.split_at(nh);
    let (bg, bo) = rest.split_at(nh);
    for j in 0..nh {
        let i = sigmoid_f32(ai[j] + bi[j]);
        let f = sigmoid_f32(af[j] + bf[j]);
        let g = tanh_f32(ag[j] + bg[j]);
        let o = sigmoid_f32(ao[j] + bo[j]);
        let cp = if first { 0.0 } else { c[j] };
        let cn = f * cp + i * g;
        let cn = if cn.abs() < flush { 0.0 } else { cn };
        c[j] = cn;
        h[j] = tanh_f32(cn) * o;
    }
}

/// The f32 cell step, choosing the widest instruction set the CPU and [`crate::KernelPath`]
/// allow.
///
/// # Panics
/// If the shapes are not those [`lstm_cell`] checks (`a`, `bias`: 4H; `c`, `h`: H), checked
/// again here because the AVX-512 kernel relies on them.
pub(crate) fn cell_f32(
    a: &[f32],
    bias: &[f32],
    c: &mut [f32],
    h: &mut [f32],
    first: bool,
    flush: f32,
) {
    #[cfg(target_arch = "x86_64")]
    {
        use crate::path::{self, x86::has_avx2, x86::has_avx512};
        if path::allows_avx512() && has_avx512() {
            let nh = h.len();
            assert!(
                a.len() >= 4 * nh && bias.len() >= 4 * nh && c.len() == nh,
                "lstm_cell (f32 kernel): shape mismatch"
            );
            // SAFETY: the CPU supports AVX-512F (detected just above) and the slice lengths
            // are those `cell_avx512` requires (asserted just above).
            unsafe { x86::cell_avx512(a, bias, c, h, first, flush) };
            return;
        }
        if path::allows_avx2() && has_avx2() {
            // SAFETY: the CPU supports AVX2 and FMA (detected just above); `cell_avx2` is
            // safe code over the slices otherwise (bounds-checked loop).
            unsafe { x86::cell_avx2(a, bias, c, h, first, flush) };
            return;
        }
    }
    cell_loop_f32(a, bias, c, h, first, flush);
}

// AVX-512 intrinsics and `target_feature(enable = "avx512f")` are stable since Rust 1.89, the
// workspace's `rust-version`.
#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    /// [`super::cell_loop_f32`] compiled for AVX2 + FMA (safe code; only the CPU features are
    /// the caller's to check).
    #[target_feature(enable = "avx2,fma")]
    pub(super) fn cell_avx2(
        a: &[f32],
        bias: &[f32],
        c: &mut [f32],
        h: &mut [f32],
        first: bool,
        flush: f32,
    ) {
        super::cell_loop_f32(a, bias, c, h, first, flush);
    }

    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_4; // 355/512, exact in f32
    const LN2_LO: f32 = -2.121_944_4e-4; // ln 2 − LN2_HI
    /// eʳ ≈ Σ Eₖ rᵏ on |r| ≤ ln2/2: minimax for the relative error (7.5·10⁻⁸; 2·10⁻⁷ with
    /// f32 rounding).
    const E: [f32; 6] = [
        1.000_000_1,
        0.999_999_7,
        0.499_988_9,
        0.166_675_76,
        0.041_915_625,
        0.008_297_608,
    ];

    /// Σ cₖ qᵏ (Horner, FMA).
    #[inline]
    #[target_feature(enable = "avx512f")]
    fn poly(q: __m512, c: [f32; 6]) -> __m512 {
        let mut p = _mm512_set1_ps(c[5]);
        for &ck in c[..5].iter().rev() {
            p = _mm512_fmadd_ps(p, q, _mm512_set1_ps(ck));
        }
        p
    }

    /// 1/d on 16 lanes: reciprocal estimate (rel. error 2⁻¹⁴) and one Newton step.
    #[inline]
    #[target_feature(enable = "avx512f")]
    fn recip16(d: __m512) -> __m512 {
        let r = _mm512_rcp14_ps(d);
        let e = _mm512_fnmadd_ps(d, r, _mm512_set1_ps(1.0));
        _mm512_fmadd_ps(r, e, r)
    }

    /// σ(x) = 1 / (1 + e^(−x)) on 16 lanes, outputs below `SIGMOID_FLUSH` set to 0.
    ///
    /// x is clamped to [−47, 87] (e^(−x) ∈ [e^(−87), e^47]: normal numbers only; NaN passes:
    /// `max(lo, x)` returns its second operand for a NaN). With −x = n ln2 + r, r = −q for
    /// q = x + n ln2, so e^(−x) = 2ⁿ Σ (−1)ᵏ Eₖ qᵏ: no negation.
    #[inline]
    #[target_feature(enable = "avx512f")]
    fn sigmoid16(x: __m512) -> __m512 {
        let x = _mm512_max_ps(_mm512_set1_ps(-47.0), x);
        let x = _mm512_min_ps(_mm512_set1_ps(87.0), x);
        let n = _mm512_roundscale_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(
            _mm512_mul_ps(x, _mm512_set1_ps(-LOG2E)),
        );
        let q = _mm512_fmadd_ps(n, _mm512_set1_ps(LN2_HI), x);
        let q = _mm512_fmadd_ps(n, _mm512_set1_ps(LN2_LO), q);
        let p = poly(q, [E[0], -E[1], E[2], -E[3], E[4], -E[5]]);
        let s = recip16(_mm512_add_ps(_mm512_set1_ps(1.0), _mm512_scalef_ps(p, n)));
        let small = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(s, _mm512_set1_ps(crate::SIGMOID_FLUSH));
        _mm512_mask_mov_ps(s, small, _mm512_setzero_ps())
    }

    /// tanh x = 1 − 2 / (e^(2x) + 1) on 16 lanes.
    ///
    /// x is clamped to [−43.5, 40] (e^(2x) ∈ [e^(−87), e^80]). With 2x = n ln2 + r, r = 2q for
    /// q = x − n ln2/2, so e^(2x) = 2ⁿ Σ 2ᵏ Eₖ qᵏ.
    #[inline]
    #[target_feature(enable = "avx512f")]
    fn tanh16(x: __m512) -> __m512 {
        let x = _mm512_max_ps(_mm512_set1_ps(-43.5), x);
        let x = _mm512_min_ps(_mm512_set1_ps(40.0), x);
        let n = _mm512_roundscale_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(
            _mm512_mul_ps(x, _mm512_set1_ps(2.0 * LOG2E)),
        );
        let q = _mm512_fnmadd_ps(n, _mm512_set1_ps(0.5 * LN2_HI), x);
        let q = _mm512_fnmadd_ps(n, _mm512_set1_ps(0.5 * LN2_LO), q);
        let p = poly(
            q,
            [
                E[0],
                2.0 * E[1],
                4.0 * E[2],
                8.0 * E[3],
                16.0 * E[4],
                32.0 * E[5],
            ],
        );
        let r = recip16(_mm512_add_ps(_mm512_scalef_ps(p, n), _mm512_set1_ps(1.0)));
        _mm512_fnmadd_ps(_mm512_set1_ps(2.0), r, _mm512_set1_ps(1.0))
    }

    /// σ and tanh of `x` through the 16-lane functions (tests only).
    ///
    /// # Safety
    /// The CPU must support AVX-512F.
    ///
    /// # Panics
    /// Unless `x.len()` = `s.len()` = `t.len()`, a multiple of 16.
    #[cfg(test)]
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn sig_tanh16(x: &[f32], s: &mut [f32], t: &mut [f32]) {
        assert!(x.len() == s.len() && x.len() == t.len() && x.len().is_multiple_of(16));
        for k in (0..x.len()).step_by(16) {
            // SAFETY: k + 16 ≤ len for all three slices (multiples of 16, equal lengths).
            unsafe {
                let v = _mm512_loadu_ps(x.as_ptr().add(k));
                _mm512_storeu_ps(s.as_mut_ptr().add(k), sigmoid16(v));
                _mm512_storeu_ps(t.as_mut_ptr().add(k), tanh16(v));
            }
        }
    }

    /// The fused cell step on 16 hidden units at a time (masked tail).
    ///
    /// # Safety
    /// The CPU must support AVX-512F; `a.len()`, `bias.len()` ≥ 4·`h.len()`, `c.len()` =
    /// `h.len()`.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn cell_avx512(
        a: &[f32],
        bias: &[f32],
        c: &mut [f32],
        h: &mut [f32],
        first: bool,
        flush: f32,
    ) {
        let nh = h.len();
        debug_assert!(a.len() >= 4 * nh && bias.len() >= 4 * nh && c.len() == nh);
        let (pa, pb, pc, ph) = (a.as_ptr(), bias.as_ptr(), c.as_mut_ptr(), h.as_mut_ptr());
        let flush_v = _mm512_set1_ps(flush);
        let mut j = 0;
        while j < nh {
            let left = nh - j;
            let m: __mmask16 = if left >= 16 {
                0xffff
            } else {
                ((1u32 << left) - 1) as __mmask16
            };
            // SAFETY: j < nh and g ≤ 3, so every pointer formed (pa/pb + g·nh + j, pc/ph + j)
            // points at an element of its slice (a, bias ≥ 4·nh, c = h = nh by the contract);
            // the lanes loaded or stored are j..j + popcount(m) ≤ nh of the gate's block of nh
            // (masked-off lanes are not accessed). `c` and `h` are distinct `&mut` borrows, `a`
            // and `bias` shared ones, so no write aliases a read of another slice.
            unsafe {
                let pre = |g: usize| {
                    _mm512_add_ps(
                        _mm512_maskz_loadu_ps(m, pa.add(g * nh + j)),
                        _mm512_maskz_loadu_ps(m, pb.add(g * nh + j)),
                    )
                };
                let i = sigmoid16(pre(0));
                let g = tanh16(pre(2));
                let o = sigmoid16(pre(3));
                let ig = _mm512_mul_ps(i, g);
                // c_{−1} = 0: the forget gate is not needed at the first step.
                let cn = if first {
                    ig
                } else {
                    let f = sigmoid16(pre(1));
                    _mm512_fmadd_ps(f, _mm512_maskz_loadu_ps(m, pc.add(j)), ig)
                };
                let tiny = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(_mm512_abs_ps(cn), flush_v);
                let cn = _mm512_mask_mov_ps(cn, tiny, _mm512_setzero_ps());
                _mm512_mask_storeu_ps(pc.add(j), m, cn);
                _mm512_mask_storeu_ps(ph.add(j), m, _mm512_mul_ps(tanh16(cn), o));
            }
            j += 16;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{with_kernel_path, KernelPath};

    fn fill(n: usize, seed: u64, scale: f64) -> Vec<f64> {
        let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
        (0..n)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (((s >> 33) as f64 / (1u64 << 31) as f64) - 0.5) * 2.0 * scale
            })
            .collect()
    }

    type CellFn = fn(&[f32], &[f32], &mut [f32], &mut [f32], bool, f32);

    /// f32 (every kernel path, and the portable loop called directly) against the exact f64
    /// cell, for sizes with and without a tail of the 16-lane loop, both with and without a
    /// previous cell state.
    #[test]
    fn f32_cell_matches_the_exact_f64_cell() {
        for nh in [1usize, 5, 15, 16, 17, 33, 200] {
            for first in [true, false] {
                for scale in [0.5, 4.0, 60.0] {
                    let a = fill(4 * nh, nh as u64, scale);
                    let b = fill(4 * nh, 7, 1.0);
                    let c0 = fill(nh, 9, 2.0);
                    let a32: Vec<f32> = a.iter().map(|&v| v as f32).collect();
                    let b32: Vec<f32> = b.iter().map(|&v| v as f32).collect();
                    let c32_0: Vec<f32> = c0.iter().map(|&v| v as f32).collect();
                    // Reference in f64 from the f32-rounded inputs.
                    let (a_r, b_r, c_r): (Vec<f64>, Vec<f64>, Vec<f64>) = (
                        a32.iter().map(|&v| v as f64).collect(),
                        b32.iter().map(|&v| v as f64).collect(),
                        c32_0.iter().map(|&v| v as f64).collect(),
                    );
                    let (mut c_ref, mut h_ref) = (c_r, vec![0.0; nh]);
                    cell_generic(&a_r, &b_r, &mut c_ref, &mut h_ref, first, 1e-30);
                    let paths: [(&str, KernelPath, CellFn); 4] = [
                        ("auto", KernelPath::Auto, lstm_cell::<f32>),
                        ("avx2", KernelPath::Avx2, lstm_cell::<f32>),
                        ("fallback", KernelPath::Fallback, lstm_cell::<f32>),
                        ("loop", KernelPath::Auto, cell_loop_f32),
                    ];
                    // The portable loop's bits: the AVX2 and fallback kernels compile the same
                    // IEEE operations, so they must give exactly these (AVX-512 has its own
                    // approximations and is held to the tolerance only).
                    let (mut c_loop, mut h_loop) = (c32_0.clone(), vec![0.0f32; nh]);
                    cell_loop_f32(&a32, &b32, &mut c_loop, &mut h_loop, first, 1e-30);
                    for (name, path, f) in paths {
                        let (mut c, mut h) = (c32_0.clone(), vec![0.0f32; nh]);
                        with_kernel_path(path, || f(&a32, &b32, &mut c, &mut h, first, 1e-30));
                        if matches!(path, KernelPath::Avx2 | KernelPath::Fallback) {
                            let bits =
                                |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                            assert_eq!(
                                bits(&c),
                                bits(&c_loop),
                                "{name} nh={nh}: c differs from the loop"
                            );
                            assert_eq!(
                                bits(&h),
                                bits(&h_loop),
                                "{name} nh={nh}: h differs from the loop"
                            );
                        }
                        for j in 0..nh {
                            // |c| ≤ 1 + |c_{t−1}|: absolute tolerance scaled with it.
                            let tol_c = 1e-6 * (1.0 + c_ref[j].abs());
                            assert!(
                                (c[j] as f64 - c_ref[j]).abs() < tol_c,
                                "{name} nh={nh} first={first} scale={scale} c[{j}]: {} vs {}",
                                c[j],
                                c_ref[j]
                            );
                            assert!(
                                (h[j] as f64 - h_ref[j]).abs() < 1e-6,
                                "{name} nh={nh} first={first} scale={scale} h[{j}]: {} vs {}",
                                h[j],
                                h_ref[j]
                            );
                        }
                    }
                }
            }
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn avx512_sigmoid_and_tanh_are_accurate_over_the_whole_range() {
        if !crate::path::x86::has_avx512() {
            return;
        }
        let mut x: Vec<f32> = (-5000..5000).map(|i| i as f32 * 0.011).collect();
        x.extend([
            -1e30, -200.0, -88.0, -47.5, -43.7, 40.2, 87.5, 200.0, 1e30, 0.0, -0.0, 1e-8,
        ]);
        x.extend([f32::INFINITY, f32::NEG_INFINITY, 1e-30, -1e-30]);
        while !x.len().is_multiple_of(16) {
            x.push(0.5);
        }
        let (mut s, mut t) = (vec![0.0f32; x.len()], vec![0.0f32; x.len()]);
        // SAFETY: AVX-512F detected above (the lengths are asserted by `sig_tanh16`).
        unsafe { x86::sig_tanh16(&x, &mut s, &mut t) };
        let (mut worst_s, mut worst_t) = (0.0f64, 0.0f64);
        for (k, &v) in x.iter().enumerate() {
            let xe = v as f64;
            let se = 1.0 / (1.0 + (-xe).exp());
            worst_s = worst_s.max((s[k] as f64 - se).abs());
            worst_t = worst_t.max((t[k] as f64 - xe.tanh()).abs());
            assert!(
                s[k] == 0.0 || s[k] >= crate::SIGMOID_FLUSH,
                "sigmoid({v}) = {}",
                s[k]
            );
            assert!(
                t[k] == 0.0 || t[k].abs() >= f32::MIN_POSITIVE,
                "tanh({v}) = {}",
                t[k]
            );
        }
        assert!(
            worst_s < 5e-7 && worst_t < 5e-7,
            "σ {worst_s:e}, tanh {worst_t:e}"
        );
    }

    #[test]
    fn f64_cell_is_the_exact_arithmetic_and_flushes_tiny_cells() {
        let nh = 3;
        let a = fill(4 * nh, 3, 2.0);
        let b = fill(4 * nh, 4, 1.0);
        let mut c = vec![0.3, -1.2, 2.0];
        let c0 = c.clone();
        let mut h = vec![0.0; nh];
        lstm_cell(&a, &b, &mut c, &mut h, false, 1e-30);
        for j in 0..nh {
            let s = |v: f64| v.sigmoid();
            let (i, f, g, o) = (
                s(a[j] + b[j]),
                s(a[nh + j] + b[nh + j]),
                (a[2 * nh + j] + b[2 * nh + j]).tanh(),
                s(a[3 * nh + j] + b[3 * nh + j]),
            );
            let cn = f * c0[j] + i * g;
            assert_eq!(c[j], cn);
            assert_eq!(h[j], cn.tanh() * o);
        }
        // i ≈ 1, g = tanh 1e-31 = 1e-31, first step: |c| < flush gives c = 0 exactly, h = 0.
        let mut a = vec![0.0f64; 4];
        a[0] = 50.0;
        a[2] = 1e-31;
        let (mut c, mut h) = (vec![5.0], vec![1.0]);
        lstm_cell(&a, &[0.0; 4], &mut c, &mut h, true, 1e-30);
        assert_eq!((c[0], h[0]), (0.0, 0.0));
        lstm_cell(&a, &[0.0; 4], &mut c, &mut h, true, 0.0);
        assert!(c[0] > 0.0);
    }

    #[test]
    fn nan_propagates_through_the_f32_cell() {
        let nh = 17;
        let mut a = vec![0.1f32; 4 * nh];
        a[16] = f32::NAN; // gate i of the tail lane
        let (mut c, mut h) = (vec![0.5f32; nh], vec![0.0f32; nh]);
        lstm_cell(&a, &vec![0.0; 4 * nh], &mut c, &mut h, false, 1e-30);
        assert!(c[16].is_nan() && h[16].is_nan());
        assert!(c[..16].iter().chain(&h[..16]).all(|v| v.is_finite()));
    }

    #[test]
    #[should_panic(expected = "lstm_cell")]
    fn short_slices_panic_with_message() {
        let (mut c, mut h) = (vec![0.0f32; 2], vec![0.0f32; 2]);
        lstm_cell(&[0.0f32; 7], &[0.0f32; 8], &mut c, &mut h, true, 0.0);
    }
}
