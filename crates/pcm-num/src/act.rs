//! Vectorised activation functions over slices: logistic sigmoid and tanh.
//!
//! For `f32` these use a branch-free exponential (range reduction x = n·ln 2 + r, |r| ≤ ln2/2,
//! degree-7 Taylor polynomial for eʳ, 2ⁿ assembled from the exponent bits) so the loops vectorise;
//! on x86-64 the loop is also compiled for AVX-512F and for AVX2 + FMA, chosen at run time
//! ([`crate::dispatch`]). Absolute error below 3·10⁻⁷ against the exact functions (tested).
//! For `f64` (gradient checks) they are the exact `std` functions. NaN inputs give NaN
//! outputs; ±∞ saturate. The f32 sigmoid flushes outputs below 10⁻²⁰ to 0 and the f32 tanh
//! never returns a subnormal number, so saturated networks do not fall into the slow
//! subnormal arithmetic of x86 CPUs.

use crate::float::sealed::{Sealed, Token};
use crate::Float;

/// σ(x) = 1 / (1 + e^(−x)) in place: exact for `f64`, the fast approximation of the module
/// docs for `f32` (AVX-512F or AVX2 + FMA where the CPU has it and [`crate::KernelPath`]
/// allows it; the same bits on every path).
///
/// ```
/// let mut x = [0.0f64, 2.0];
/// pcm_num::sigmoid_inplace(&mut x);
/// assert_eq!(x[0], 0.5);
/// ```
pub fn sigmoid_inplace<T: Float>(x: &mut [T]) {
    // No shape to check: the kernel reads and writes exactly the slice.
    <T as Sealed>::sigmoid_slice(Token::new(), x);
}

/// tanh(x) in place: exact for `f64`, the fast approximation of the module docs for `f32`
/// (AVX-512F or AVX2 + FMA where the CPU has it and [`crate::KernelPath`] allows it; the same
/// bits on every path).
///
/// ```
/// let mut x = [0.0f64, 1.0];
/// pcm_num::tanh_inplace(&mut x);
/// assert_eq!(x, [0.0, 1.0f64.tanh()]);
/// ```
pub fn tanh_inplace<T: Float>(x: &mut [T]) {
    <T as Sealed>::tanh_slice(Token::new(), x);
}

const LOG2E: f32 = std::f32::consts::LOG2_E;
const LN2_HI: f32 = 0.693_359_4; // 355/512, exact in f32
const LN2_LO: f32 = -2.121_944_4e-4; // ln 2 − LN2_HI
const ROUND_MAGIC: f32 = 12_582_912.0; // 1.5·2²³: (t + M) − M rounds t to an integer

/// Branch-free eˣ for f32 (inputs clamped to [−87, 88]; NaN propagates).
#[inline(always)]
pub(crate) fn exp_f32(x: f32) -> f32 {
    // Comparisons (not f32::max/min) so that NaN passes through.
    let x = if x < -87.0 { -87.0 } else { x };
    let x = if x > 88.0 { 88.0 } else { x };
    // t + M has n = round(t) in its low mantissa bits (|t| < 2²²).
    let shifted = x * LOG2E + ROUND_MAGIC;
    let n = shifted - ROUND_MAGIC;
    let r = (x - n * LN2_HI) - n * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0
                    + r * (1.0 / 24.0
                        + r * (1.0 / 120.0 + r * (1.0 / 720.0 + r * (1.0 / 5040.0)))))));
    // 2ⁿ: exponent field n + 127; integer ops only, so the loop vectorises.
    let n_bits = shifted.to_bits().wrapping_sub(ROUND_MAGIC.to_bits());
    let scale = f32::from_bits(n_bits.wrapping_add(127) << 23);
    p * scale
}

/// f32 sigmoid outputs below this are flushed to 0 by [`sigmoid_inplace`] (a saturated gate would
/// otherwise produce subnormal numbers, ~100× slower in the products that follow on x86).
pub const SIGMOID_FLUSH: f32 = 1e-20;

/// σ(x) for f32. Outputs below [`SIGMOID_FLUSH`] (x < −46) are flushed to 0: a saturated gate
/// would otherwise feed subnormal numbers into the following products, which run ~100× slower
/// on x86.
#[inline(always)]
pub(crate) fn sigmoid_f32(x: f32) -> f32 {
    // e^(−x) ≤ e^47 keeps the quotient ≥ 3.9e-21: normal, never a slow subnormal division.
    let e = -x;
    let e = if e > 47.0 { 47.0 } else { e };
    let s = 1.0 / (1.0 + exp_f32(e));
    if s < SIGMOID_FLUSH {
        0.0
    } else {
        s
    }
}

#[inline(always)]
pub(crate) fn tanh_f32(x: f32) -> f32 {
    // e^(2x) ≤ e^80 keeps 2/(e^(2x) + 1) normal.
    let e = 2.0 * x;
    let e = if e > 80.0 { 80.0 } else { e };
    1.0 - 2.0 / (exp_f32(e) + 1.0)
}

#[inline(always)]
fn sigmoid_loop(x: &mut [f32]) {
    for v in x {
        *v = sigmoid_f32(*v);
    }
}

#[inline(always)]
fn tanh_loop(x: &mut [f32]) {
    for v in x {
        *v = tanh_f32(*v);
    }
}

/// σ over an f32 slice, compiled for the widest instruction set the CPU and
/// [`crate::KernelPath`] allow ([`crate::dispatch`]: the same bits on every path).
///
/// On AVX-512 the clamps and the flush compile to mask registers and masked moves instead of
/// AVX2's `vblendvps`, and the constants stay in the 32 vector registers. On a Zen 4 core,
/// which splits every 512-bit operation into two 256-bit halves, that is still 1.56× AVX2's
/// rate on long slices (0.56 against 0.87 ns an element) and 1.76× on the LSTM's slices of 100
/// (`cargo run --release -p pcm-num --example act_rate`).
pub(crate) fn sigmoid_slice_f32(x: &mut [f32]) {
    crate::dispatch(
        crate::isa(),
        #[inline(always)]
        || sigmoid_loop(x),
    );
}

/// tanh over an f32 slice, compiled for the widest instruction set the CPU and
/// [`crate::KernelPath`] allow (as [`sigmoid_slice_f32`]).
pub(crate) fn tanh_slice_f32(x: &mut [f32]) {
    crate::dispatch(
        crate::isa(),
        #[inline(always)]
        || tanh_loop(x),
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid() -> Vec<f32> {
        let mut v: Vec<f32> = (-4000..=4000).map(|i| i as f32 * 0.01).collect();
        v.extend([
            -200.0, -88.5, -87.0, -1e-6, 0.0, 1e-6, 87.0, 88.5, 200.0, 1e30, -1e30,
        ]);
        v
    }

    #[test]
    fn f32_sigmoid_and_tanh_are_accurate() {
        let xs = grid();
        let mut s = xs.clone();
        sigmoid_inplace(&mut s);
        let mut t = xs.clone();
        tanh_inplace(&mut t);
        let mut s_scalar = xs.clone();
        sigmoid_loop(&mut s_scalar);
        for (k, &x) in xs.iter().enumerate() {
            let xe = x as f64;
            let se = 1.0 / (1.0 + (-xe).exp());
            assert!(
                (s[k] as f64 - se).abs() < 3e-7,
                "sigmoid({x}) = {} vs {se}",
                s[k]
            );
            assert!(
                (t[k] as f64 - xe.tanh()).abs() < 3e-7,
                "tanh({x}) = {} vs {}",
                t[k],
                xe.tanh()
            );
            assert_eq!(
                s[k].to_bits(),
                s_scalar[k].to_bits(),
                "dispatch changes the result at {x}"
            );
        }
        assert!((exp_f32(1.0) - std::f32::consts::E).abs() < 1e-6);
        assert!((exp_f32(-20.0) as f64 / (-20.0f64).exp() - 1.0).abs() < 1e-6);
    }

    #[test]
    fn nan_propagates_and_infinities_saturate() {
        let mut v = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY];
        let mut w = v;
        sigmoid_inplace(&mut v);
        tanh_inplace(&mut w);
        assert!(v[0].is_nan() && w[0].is_nan());
        assert_eq!(v[1], 1.0);
        assert!(v[2] >= 0.0 && v[2] < 1e-30);
        assert_eq!(w[1], 1.0);
        assert_eq!(w[2], -1.0);
    }

    #[test]
    fn f64_is_exact() {
        let mut v = [0.3f64, -2.0];
        sigmoid_inplace(&mut v);
        assert_eq!(v[0], 1.0 / (1.0 + (-0.3f64).exp()));
        let mut w = [0.3f64, -2.0];
        tanh_inplace(&mut w);
        assert_eq!(w, [0.3f64.tanh(), (-2.0f64).tanh()]);
    }
}
