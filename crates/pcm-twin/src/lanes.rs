//! One implementation of the twin's per-substep equations for one arm (`f64`) and for
//! [`LANES`] arms at once ([`F64x8`]), through the small numeric trait [`Real`].
//!
//! [`F64x8`] is an array of eight `f64` whose every operation is the `f64` operation applied
//! lane by lane (written as plain loops that the compiler vectorises), and comparisons give a
//! lane mask ([`M8`]: all ones or all zeros per lane, the layout of a SIMD comparison's result,
//! so that comparisons and selects compile to vector compares and blends) used by
//! [`Real::select`] where the scalar code branches. IEEE arithmetic
//! is exact per lane, so an equation written once over `T: Real` gives, in every lane of
//! [`F64x8`], the bits that `T = f64` gives for that arm alone: the batched twin
//! ([`crate::TwinBatch`]) and the scalar twin ([`crate::Twin`]) agree bit for bit.

use std::ops::{Add, BitAnd, BitOr, Div, Mul, Neg, Not, Sub};

/// Arms per SIMD group in [`F64x8`].
pub const LANES: usize = 8;

/// The operations the twin's equations need, on one value (`f64`) or on lanes ([`F64x8`]).
/// Every method means exactly the `f64` method of the same name, lane by lane.
pub trait Real:
    Copy
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
{
    /// A comparison's result: `bool` for `f64`, one `bool` per lane for [`F64x8`].
    type Mask: Copy
        + BitAnd<Output = Self::Mask>
        + BitOr<Output = Self::Mask>
        + Not<Output = Self::Mask>;
    /// The value `v` (in every lane).
    fn splat(v: f64) -> Self;
    /// `self < o`.
    fn less(self, o: Self) -> Self::Mask;
    /// `self <= o`.
    fn less_eq(self, o: Self) -> Self::Mask;
    /// `self > o`.
    fn greater(self, o: Self) -> Self::Mask;
    /// `self == o`.
    fn equal(self, o: Self) -> Self::Mask;
    /// `if m { a } else { b }`.
    fn select(m: Self::Mask, a: Self, b: Self) -> Self;
    /// Whether any lane of `m` is set.
    fn any(m: Self::Mask) -> bool;
    /// [`f64::max`].
    fn max(self, o: Self) -> Self;
    /// [`f64::clamp`].
    fn clamp(self, lo: f64, hi: f64) -> Self;
    /// [`f64::abs`].
    fn abs(self) -> Self;
    /// [`f64::signum`].
    fn signum(self) -> Self;
    /// [`f64::hypot`].
    fn hypot(self, o: Self) -> Self;
    /// [`f64::is_finite`].
    fn is_finite(self) -> Self::Mask;
}

impl Real for f64 {
    type Mask = bool;
    #[inline(always)]
    fn splat(v: f64) -> Self {
        v
    }
    #[inline(always)]
    fn less(self, o: Self) -> bool {
        self < o
    }
    #[inline(always)]
    fn less_eq(self, o: Self) -> bool {
        self <= o
    }
    #[inline(always)]
    fn greater(self, o: Self) -> bool {
        self > o
    }
    #[inline(always)]
    fn equal(self, o: Self) -> bool {
        self == o
    }
    #[inline(always)]
    fn select(m: bool, a: Self, b: Self) -> Self {
        if m {
            a
        } else {
            b
        }
    }
    #[inline(always)]
    fn any(m: bool) -> bool {
        m
    }
    #[inline(always)]
    fn max(self, o: Self) -> Self {
        f64::max(self, o)
    }
    #[inline(always)]
    fn clamp(self, lo: f64, hi: f64) -> Self {
        f64::clamp(self, lo, hi)
    }
    #[inline(always)]
    fn abs(self) -> Self {
        f64::abs(self)
    }
    #[inline(always)]
    fn signum(self) -> Self {
        f64::signum(self)
    }
    #[inline(always)]
    fn hypot(self, o: Self) -> Self {
        f64::hypot(self, o)
    }
    #[inline(always)]
    fn is_finite(self) -> bool {
        f64::is_finite(self)
    }
}

/// Eight `f64` lanes, one arm each.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(align(64))]
pub struct F64x8(pub [f64; LANES]);

/// A lane mask of [`F64x8`]: per lane `u64::MAX` (set) or 0 (clear), as a SIMD comparison
/// writes it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(align(64))]
pub struct M8(pub [u64; LANES]);

impl M8 {
    /// The mask of `f` per lane.
    #[inline(always)]
    pub fn from_fn(f: impl Fn(usize) -> bool) -> Self {
        M8(std::array::from_fn(|i| if f(i) { u64::MAX } else { 0 }))
    }

    /// Whether lane `i` is set.
    #[inline(always)]
    pub fn lane(self, i: usize) -> bool {
        self.0[i] != 0
    }
}

impl F64x8 {
    #[inline(always)]
    fn map2(self, o: Self, f: impl Fn(f64, f64) -> f64) -> Self {
        Self(std::array::from_fn(|i| f(self.0[i], o.0[i])))
    }
    #[inline(always)]
    fn map(self, f: impl Fn(f64) -> f64) -> Self {
        Self(self.0.map(f))
    }
    #[inline(always)]
    fn cmp(self, o: Self, f: impl Fn(f64, f64) -> bool) -> M8 {
        M8::from_fn(|i| f(self.0[i], o.0[i]))
    }
}

macro_rules! lane_op {
    ($tr:ident, $f:ident, $op:tt) => {
        impl $tr for F64x8 {
            type Output = Self;
            #[inline(always)]
            fn $f(self, o: Self) -> Self {
                self.map2(o, |a, b| a $op b)
            }
        }
    };
}
lane_op!(Add, add, +);
lane_op!(Sub, sub, -);
lane_op!(Mul, mul, *);
lane_op!(Div, div, /);

impl Neg for F64x8 {
    type Output = Self;
    #[inline(always)]
    fn neg(self) -> Self {
        self.map(|a| -a)
    }
}

macro_rules! mask_op {
    ($tr:ident, $f:ident, $op:tt) => {
        impl $tr for M8 {
            type Output = Self;
            #[inline(always)]
            fn $f(self, o: Self) -> Self {
                M8(std::array::from_fn(|i| self.0[i] $op o.0[i]))
            }
        }
    };
}
mask_op!(BitAnd, bitand, &);
mask_op!(BitOr, bitor, |);

impl Not for M8 {
    type Output = Self;
    #[inline(always)]
    fn not(self) -> Self {
        M8(self.0.map(|b| !b))
    }
}

impl Real for F64x8 {
    type Mask = M8;
    #[inline(always)]
    fn splat(v: f64) -> Self {
        Self([v; LANES])
    }
    #[inline(always)]
    fn less(self, o: Self) -> M8 {
        self.cmp(o, |a, b| a < b)
    }
    #[inline(always)]
    fn less_eq(self, o: Self) -> M8 {
        self.cmp(o, |a, b| a <= b)
    }
    #[inline(always)]
    fn greater(self, o: Self) -> M8 {
        self.cmp(o, |a, b| a > b)
    }
    #[inline(always)]
    fn equal(self, o: Self) -> M8 {
        self.cmp(o, |a, b| a == b)
    }
    #[inline(always)]
    fn select(m: M8, a: Self, b: Self) -> Self {
        // A bitwise blend: exactly a's bits where the lane is set, b's where it is clear.
        Self(std::array::from_fn(|i| {
            f64::from_bits((m.0[i] & a.0[i].to_bits()) | (!m.0[i] & b.0[i].to_bits()))
        }))
    }
    #[inline(always)]
    fn any(m: M8) -> bool {
        m.0.iter().fold(0, |acc, &b| acc | b) != 0
    }
    #[inline(always)]
    fn max(self, o: Self) -> Self {
        self.map2(o, f64::max)
    }
    #[inline(always)]
    fn clamp(self, lo: f64, hi: f64) -> Self {
        self.map(|a| a.clamp(lo, hi))
    }
    #[inline(always)]
    fn abs(self) -> Self {
        self.map(f64::abs)
    }
    #[inline(always)]
    fn signum(self) -> Self {
        self.map(f64::signum)
    }
    #[inline(always)]
    fn hypot(self, o: Self) -> Self {
        self.map2(o, f64::hypot)
    }
    #[inline(always)]
    fn is_finite(self) -> M8 {
        M8::from_fn(|i| self.0[i].is_finite())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lanes_equal_scalar_ops_bit_for_bit() {
        let xs = [
            0.0,
            -0.0,
            1.5,
            -2.25,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            1e-310,
        ];
        let a = F64x8(xs);
        let mut rot = xs;
        rot.rotate_left(3);
        let b = F64x8(rot);
        let bits = |v: F64x8| v.0.map(f64::to_bits);
        let each = |f: &dyn Fn(f64, f64) -> f64| -> [u64; LANES] {
            std::array::from_fn(|i| f(xs[i], rot[i]).to_bits())
        };
        assert_eq!(bits(a + b), each(&|x, y| x + y));
        assert_eq!(bits(a - b), each(&|x, y| x - y));
        assert_eq!(bits(a * b), each(&|x, y| x * y));
        assert_eq!(bits(a / b), each(&|x, y| x / y));
        assert_eq!(bits(Real::max(a, b)), each(&f64::max));
        assert_eq!(bits(Real::hypot(a, b)), each(&f64::hypot));
        assert_eq!(
            bits(Real::clamp(a, -1.0, 1.0)),
            each(&|x, _| x.clamp(-1.0, 1.0))
        );
        assert_eq!(bits(Real::signum(a)), each(&|x, _| x.signum()));
        let m = a.greater(b);
        assert_eq!(F64x8::any(m), (0..LANES).any(|i| xs[i] > rot[i]));
        assert!(!F64x8::any(M8([0; LANES])));
        for i in 0..LANES {
            assert_eq!(m.lane(i), xs[i] > rot[i]);
            assert_eq!(m.0[i], if xs[i] > rot[i] { u64::MAX } else { 0 });
            let s = F64x8::select(m, a, b).0[i];
            assert_eq!(
                s.to_bits(),
                if xs[i] > rot[i] { xs[i] } else { rot[i] }.to_bits()
            );
        }
    }
}
