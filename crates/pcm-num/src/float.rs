//! The [`Float`] trait: the scalar types (`f32`, `f64`) the networks compute in.

use std::fmt::{Debug, Display};
use std::iter::Sum;
use std::ops::{Add, AddAssign, Div, DivAssign, Mul, MulAssign, Neg, Sub, SubAssign};

/// A real floating-point scalar: `f32` (fast compute) or `f64` (gradient checks).
///
/// Carries the arithmetic the networks need. The trait is sealed: it is implemented for `f32`
/// and `f64` only and cannot be implemented outside this crate. Its kernel hooks (the
/// type-specific bodies of [`crate::gemm()`], [`crate::gemm_rows`], [`crate::lstm_cell`],
/// [`crate::sigmoid_inplace`] and [`crate::tanh_inplace`]) live on the private supertrait and
/// take a token only this crate can make, so outside code reaches the kernels only through
/// those functions, which check the shapes.
///
/// Outside code cannot call a hook, for want of the token:
///
/// ```compile_fail
/// fn cell<T: pcm_num::Float>(a: &[T], c: &mut [T], h: &mut [T]) {
///     T::lstm_cell_slice(Default::default(), a, a, c, h, true, T::ZERO); // error: no token
/// }
/// ```
pub trait Float:
    sealed::Sealed
    + Copy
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
}

macro_rules! impl_float {
    ($t:ty, $name:literal) => {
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
        }
    };
}

impl_float!(f32, "f32");
impl_float!(f64, "f64");

/// The private supertrait of [`Float`]: seals it, and holds the kernel hooks.
pub(crate) mod sealed {
    use crate::{View, ViewMut};

    /// Proof that the caller is inside this crate: the hooks take one, and only this crate can
    /// make one ([`Token::new`] is crate-private; the type is not nameable outside).
    #[derive(Debug, Clone, Copy)]
    pub struct Token(());

    impl Token {
        /// A token, for the checked entry points of this crate.
        #[inline]
        pub(crate) const fn new() -> Self {
            Token(())
        }
    }

    /// Implemented for `f32` and `f64` only; not nameable outside the crate.
    ///
    /// Every hook expects the argument shapes already checked by its public entry point
    /// (named per hook); the f32 hooks check again what their `unsafe` code relies on.
    pub trait Sealed: Sized + Copy + 'static {
        /// σ over a slice in place ([`crate::sigmoid_inplace`]).
        fn sigmoid_slice(t: Token, x: &mut [Self]);

        /// tanh over a slice in place ([`crate::tanh_inplace`]).
        fn tanh_slice(t: Token, x: &mut [Self]);

        /// The fused LSTM cell step ([`crate::lstm_cell`]): `a`, `bias` of length 4H, `c`, `h`
        /// of length H.
        fn lstm_cell_slice(
            t: Token,
            a: &[Self],
            bias: &[Self],
            c: &mut [Self],
            h: &mut [Self],
            first: bool,
            flush: Self,
        );

        /// `C ← A·B (+ C)` ([`crate::gemm_rows`]): A m × k, B k × n, C m × n.
        fn gemm_rows_hook(
            t: Token,
            a: View<'_, Self>,
            b: View<'_, Self>,
            c: ViewMut<'_, Self>,
            accumulate: bool,
        );

        /// `dst ← alpha·lhs·rhs (+ dst if accumulate)` in faer ([`crate::gemm()`]).
        fn faer_matmul(
            t: Token,
            dst: faer::MatMut<'_, Self>,
            accumulate: bool,
            lhs: faer::MatRef<'_, Self>,
            rhs: faer::MatRef<'_, Self>,
            alpha: Self,
            par: faer::Par,
        );
    }

    macro_rules! faer_matmul {
        ($t:ty) => {
            #[inline]
            fn faer_matmul(
                _: Token,
                dst: faer::MatMut<'_, $t>,
                accumulate: bool,
                lhs: faer::MatRef<'_, $t>,
                rhs: faer::MatRef<'_, $t>,
                alpha: $t,
                par: faer::Par,
            ) {
                let accum = if accumulate {
                    faer::Accum::Add
                } else {
                    faer::Accum::Replace
                };
                // Safe code: faer checks the shapes itself.
                faer::linalg::matmul::matmul(dst, accum, lhs, rhs, alpha, par);
            }
        };
    }

    impl Sealed for f32 {
        #[inline]
        fn sigmoid_slice(_: Token, x: &mut [f32]) {
            crate::act::sigmoid_slice_f32(x)
        }

        #[inline]
        fn tanh_slice(_: Token, x: &mut [f32]) {
            crate::act::tanh_slice_f32(x)
        }

        #[inline]
        fn lstm_cell_slice(
            _: Token,
            a: &[f32],
            bias: &[f32],
            c: &mut [f32],
            h: &mut [f32],
            first: bool,
            flush: f32,
        ) {
            crate::cell::cell_f32(a, bias, c, h, first, flush)
        }

        #[inline]
        fn gemm_rows_hook(
            _: Token,
            a: View<'_, f32>,
            b: View<'_, f32>,
            c: ViewMut<'_, f32>,
            accumulate: bool,
        ) {
            crate::rows::rows_f32(a, b, c, accumulate)
        }

        faer_matmul!(f32);
    }

    impl Sealed for f64 {
        #[inline]
        fn sigmoid_slice(_: Token, x: &mut [f64]) {
            for v in x {
                *v = crate::Float::sigmoid(*v);
            }
        }

        #[inline]
        fn tanh_slice(_: Token, x: &mut [f64]) {
            for v in x {
                *v = v.tanh();
            }
        }

        #[inline]
        fn lstm_cell_slice(
            _: Token,
            a: &[f64],
            bias: &[f64],
            c: &mut [f64],
            h: &mut [f64],
            first: bool,
            flush: f64,
        ) {
            crate::cell::cell_generic(a, bias, c, h, first, flush)
        }

        #[inline]
        fn gemm_rows_hook(
            _: Token,
            a: View<'_, f64>,
            b: View<'_, f64>,
            c: ViewMut<'_, f64>,
            accumulate: bool,
        ) {
            crate::rows::rows_generic(a, b, c, accumulate)
        }

        faer_matmul!(f64);
    }
}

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
