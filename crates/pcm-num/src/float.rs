//! The [`Float`] trait: the scalar types (`f32`, `f64`) the networks compute in.

use std::fmt::{Debug, Display};
use std::iter::Sum;
use std::ops::{Add, AddAssign, Div, DivAssign, Mul, MulAssign, Neg, Sub, SubAssign};

/// A real floating-point scalar: `f32` (fast compute) or `f64` (gradient checks).
///
/// Carries the arithmetic the networks need and a hidden hook to faer's matrix product, so
/// generic code can call [`crate::gemm`] without naming faer's trait hierarchy.
pub trait Float:
    Copy
    + Send
    + Sync
    + Debug
    + Display
    + Default
    + PartialOrd
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + AddAssign
    + SubAssign
    + MulAssign
    + DivAssign
    + Sum
    + 'static
{
    /// 0.
    const ZERO: Self;
    /// 1.
    const ONE: Self;
    /// Machine epsilon.
    const EPSILON: Self;
    /// Name of the type as in safetensors dtypes and docs ("f32", "f64").
    const NAME: &'static str;

    /// Conversion from `f64` (rounding to nearest for `f32`).
    fn from_f64(v: f64) -> Self;
    /// Conversion to `f64` (exact).
    fn to_f64(self) -> f64;
    /// eˣ.
    fn exp(self) -> Self;
    /// Natural logarithm.
    fn ln(self) -> Self;
    /// tanh x.
    fn tanh(self) -> Self;
    /// √x.
    fn sqrt(self) -> Self;
    /// |x|.
    fn abs(self) -> Self;
    /// The larger of two values (NaN-ignoring like `f64::max`).
    fn max(self, other: Self) -> Self;
    /// The smaller of two values (NaN-ignoring like `f64::min`).
    fn min(self, other: Self) -> Self;
    /// Neither NaN nor ±inf.
    fn is_finite(self) -> bool;

    /// Logistic sigmoid σ(x) = 1 / (1 + e^(−x)), evaluated without overflow for large |x|.
    #[inline]
    fn sigmoid(self) -> Self {
        if self >= Self::ZERO {
            Self::ONE / (Self::ONE + (-self).exp())
        } else {
            let e = self.exp();
            e / (Self::ONE + e)
        }
    }

    /// σ over a slice in place (see [`crate::sigmoid_inplace`]): exact for `f64`, a fast
    /// vectorised approximation for `f32`.
    fn sigmoid_slice(x: &mut [Self]) {
        for v in x {
            *v = v.sigmoid();
        }
    }

    /// tanh over a slice in place (see [`crate::tanh_inplace`]): exact for `f64`, a fast
    /// vectorised approximation for `f32`.
    fn tanh_slice(x: &mut [Self]) {
        for v in x {
            *v = v.tanh();
        }
    }

    /// The fused LSTM cell step over one window (see [`crate::lstm_cell`], which checks the
    /// slice lengths): exact `std` arithmetic for `f64`, a fast vectorised kernel for `f32`.
    #[doc(hidden)]
    fn lstm_cell_slice(
        a: &[Self],
        bias: &[Self],
        c: &mut [Self],
        h: &mut [Self],
        first: bool,
        flush: Self,
    ) {
        crate::cell::cell_generic(a, bias, c, h, first, flush);
    }

    /// Hook used by [`crate::gemm_rows`] (shapes already checked).
    #[doc(hidden)]
    fn gemm_rows_hook(
        a: crate::View<'_, Self>,
        b: crate::View<'_, Self>,
        c: crate::ViewMut<'_, Self>,
        accumulate: bool,
    ) {
        crate::rows::rows_generic(a, b, c, accumulate);
    }

    /// Hook used by [`crate::gemm`]: `dst ← alpha·lhs·rhs (+ dst if accumulate)` in faer.
    #[doc(hidden)]
    fn faer_matmul(
        dst: faer::MatMut<'_, Self>,
        accumulate: bool,
        lhs: faer::MatRef<'_, Self>,
        rhs: faer::MatRef<'_, Self>,
        alpha: Self,
        par: faer::Par,
    );
}

macro_rules! impl_float {
    ($t:ty, $name:literal $(, $extra:item)*) => {
        impl Float for $t {
            const ZERO: Self = 0.0;
            const ONE: Self = 1.0;
            const EPSILON: Self = <$t>::EPSILON;
            const NAME: &'static str = $name;
            #[inline]
            fn from_f64(v: f64) -> Self {
                v as $t
            }
            #[inline]
            fn to_f64(self) -> f64 {
                self as f64
            }
            #[inline]
            fn exp(self) -> Self {
                <$t>::exp(self)
            }
            #[inline]
            fn ln(self) -> Self {
                <$t>::ln(self)
            }
            #[inline]
            fn tanh(self) -> Self {
                <$t>::tanh(self)
            }
            #[inline]
            fn sqrt(self) -> Self {
                <$t>::sqrt(self)
            }
            #[inline]
            fn abs(self) -> Self {
                <$t>::abs(self)
            }
            #[inline]
            fn max(self, other: Self) -> Self {
                <$t>::max(self, other)
            }
            #[inline]
            fn min(self, other: Self) -> Self {
                <$t>::min(self, other)
            }
            #[inline]
            fn is_finite(self) -> bool {
                <$t>::is_finite(self)
            }
            #[inline]
            fn faer_matmul(
                dst: faer::MatMut<'_, Self>,
                accumulate: bool,
                lhs: faer::MatRef<'_, Self>,
                rhs: faer::MatRef<'_, Self>,
                alpha: Self,
                par: faer::Par,
            ) {
                let accum = if accumulate {
                    faer::Accum::Add
                } else {
                    faer::Accum::Replace
                };
                faer::linalg::matmul::matmul(dst, accum, lhs, rhs, alpha, par);
            }
            $($extra)*
        }
    };
}

impl_float!(
    f32,
    "f32",
    fn sigmoid_slice(x: &mut [Self]) {
        crate::act::sigmoid_slice_f32(x)
    },
    fn tanh_slice(x: &mut [Self]) {
        crate::act::tanh_slice_f32(x)
    },
    fn lstm_cell_slice(
        a: &[Self],
        bias: &[Self],
        c: &mut [Self],
        h: &mut [Self],
        first: bool,
        flush: Self,
    ) {
        crate::cell::cell_f32(a, bias, c, h, first, flush)
    },
    fn gemm_rows_hook(
        a: crate::View<'_, Self>,
        b: crate::View<'_, Self>,
        c: crate::ViewMut<'_, Self>,
        accumulate: bool,
    ) {
        crate::rows::rows_f32(a, b, c, accumulate)
    }
);
impl_float!(f64, "f64");

#[cfg(test)]
mod tests {
    use super::Float;

    #[test]
    fn sigmoid_is_stable_and_symmetric() {
        for &x in &[-800.0f64, -30.0, -1.0, 0.0, 0.5, 30.0, 800.0] {
            let s = x.sigmoid();
            assert!(s.is_finite());
            assert!((s + (-x).sigmoid() - 1.0).abs() < 1e-15, "x = {x}");
        }
        assert!((0.0f32.sigmoid() - 0.5).abs() < 1e-7);
        assert!((2.0f64.sigmoid() - 1.0 / (1.0 + (-2.0f64).exp())).abs() < 1e-16);
    }

    #[test]
    fn conversions_round_trip() {
        assert_eq!(f64::from_f64(0.1).to_f64(), 0.1);
        assert_eq!(f32::from_f64(0.5).to_f64(), 0.5);
        assert_eq!(<f32 as Float>::NAME, "f32");
    }
}
