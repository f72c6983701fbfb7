//! Scalars the moment-matching code is written over: `f64` for values, [`Dual`] for exact
//! derivatives.
//!
//! The policy gradient dJ/dθ of the multi-step moment-matched rollout is exact (to rounding):
//! the rollout is written once, generic over [`Scalar`], and evaluated on forward-mode dual
//! numbers x + Σ_k ẋ_k ε_k (ε_k ε_l = 0) with one tangent per policy parameter. Every rule is the
//! calculus identity (d(xy) = x dy + y dx, d eˣ = eˣ dx, d sin x = cos x dx, d√x = dx / (2√x),
//! ...), so the tangent of the cost is ∂J/∂θ_k, not a finite-difference estimate. The one
//! expensive kernel, the n × n exponential sum of the predictive covariance, has its own
//! derivative rule ([`Scalar::pair_exp_sum`]) that aggregates the tangents instead of carrying
//! them through all n² terms.

use std::fmt::Debug;
use std::ops::{Add, AddAssign, Div, Mul, Neg, Sub};

/// A real number type for the generic moment-matching code: `f64` or [`Dual`].
pub trait Scalar:
    Copy
    + Debug
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + Add<f64, Output = Self>
    + Sub<f64, Output = Self>
    + Mul<f64, Output = Self>
    + Div<f64, Output = Self>
    + AddAssign
{
    /// A constant (zero tangent).
    fn cst(v: f64) -> Self;
    /// The value (the real part).
    fn val(self) -> f64;
    /// eˣ.
    fn exp(self) -> Self;
    /// ln x.
    fn ln(self) -> Self;
    /// sin x.
    fn sin(self) -> Self;
    /// cos x.
    fn cos(self) -> Self;
    /// √x.
    fn sqrt(self) -> Self;
    /// S = Σ_i Σ_j w_ij exp(ka_i + kb_j + a_i · g_j), with `a` and `g` n × d row-major, `w`
    /// n × n row-major (i the row), ka and kb of length n. The kernel of the predictive
    /// covariance (see [`crate::mm`]).
    fn pair_exp_sum(ka: &[Self], kb: &[Self], a: &[Self], g: &[Self], w: &[f64], d: usize) -> Self;
}

impl Scalar for f64 {
    fn cst(v: f64) -> Self {
        v
    }
    fn val(self) -> f64 {
        self
    }
    fn exp(self) -> Self {
        f64::exp(self)
    }
    fn ln(self) -> Self {
        f64::ln(self)
    }
    fn sin(self) -> Self {
        f64::sin(self)
    }
    fn cos(self) -> Self {
        f64::cos(self)
    }
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    fn pair_exp_sum(ka: &[f64], kb: &[f64], a: &[f64], g: &[f64], w: &[f64], d: usize) -> f64 {
        let n = ka.len();
        let mut s = 0.0;
        for i in 0..n {
            let ai = &a[i * d..(i + 1) * d];
            for j in 0..n {
                let gj = &g[j * d..(j + 1) * d];
                let e = ka[i] + kb[j] + ai.iter().zip(gj).map(|(x, y)| x * y).sum::<f64>();
                s += w[i * n + j] * e.exp();
            }
        }
        s
    }
}

/// A forward-mode dual number with `N` tangents: value `v` and derivatives `d[k]` = ∂v/∂θ_k.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dual<const N: usize> {
    /// The value.
    pub v: f64,
    /// The tangents ∂v/∂θ_k.
    pub d: [f64; N],
}

impl<const N: usize> Dual<N> {
    /// The independent variable θ_k = `v` (tangent e_k).
    pub fn var(v: f64, k: usize) -> Self {
        let mut d = [0.0; N];
        if k < N {
            d[k] = 1.0;
        }
        Self { v, d }
    }

    /// f(x) with f(x.v) = `fv` and f'(x.v) = `dfdx`: the chain rule.
    #[inline]
    fn chain(self, fv: f64, dfdx: f64) -> Self {
        let mut d = self.d;
        for t in &mut d {
            *t *= dfdx;
        }
        Self { v: fv, d }
    }
}

impl<const N: usize> Add for Dual<N> {
    type Output = Self;
    #[inline]
    fn add(self, o: Self) -> Self {
        let mut d = self.d;
        for (t, u) in d.iter_mut().zip(&o.d) {
            *t += u;
        }
        Self { v: self.v + o.v, d }
    }
}
impl<const N: usize> AddAssign for Dual<N> {
    #[inline]
    fn add_assign(&mut self, o: Self) {
        self.v += o.v;
        for (t, u) in self.d.iter_mut().zip(&o.d) {
            *t += u;
        }
    }
}
impl<const N: usize> Sub for Dual<N> {
    type Output = Self;
    #[inline]
    fn sub(self, o: Self) -> Self {
        let mut d = self.d;
        for (t, u) in d.iter_mut().zip(&o.d) {
            *t -= u;
        }
        Self { v: self.v - o.v, d }
    }
}
impl<const N: usize> Mul for Dual<N> {
    type Output = Self;
    #[inline]
    fn mul(self, o: Self) -> Self {
        let mut d = [0.0; N];
        for k in 0..N {
            d[k] = self.v * o.d[k] + o.v * self.d[k];
        }
        Self { v: self.v * o.v, d }
    }
}
impl<const N: usize> Div for Dual<N> {
    type Output = Self;
    #[inline]
    fn div(self, o: Self) -> Self {
        let inv = 1.0 / o.v;
        let q = self.v * inv;
        let mut d = [0.0; N];
        for k in 0..N {
            d[k] = (self.d[k] - q * o.d[k]) * inv;
        }
        Self { v: q, d }
    }
}
impl<const N: usize> Neg for Dual<N> {
    type Output = Self;
    #[inline]
    fn neg(self) -> Self {
        self.chain(-self.v, -1.0)
    }
}
impl<const N: usize> Add<f64> for Dual<N> {
    type Output = Self;
    #[inline]
    fn add(mut self, o: f64) -> Self {
        self.v += o;
        self
    }
}
impl<const N: usize> Sub<f64> for Dual<N> {
    type Output = Self;
    #[inline]
    fn sub(mut self, o: f64) -> Self {
        self.v -= o;
        self
    }
}
impl<const N: usize> Mul<f64> for Dual<N> {
    type Output = Self;
    #[inline]
    fn mul(self, o: f64) -> Self {
        self.chain(self.v * o, o)
    }
}
impl<const N: usize> Div<f64> for Dual<N> {
    type Output = Self;
    #[inline]
    fn div(self, o: f64) -> Self {
        self.chain(self.v / o, 1.0 / o)
    }
}

impl<const N: usize> Scalar for Dual<N> {
    fn cst(v: f64) -> Self {
        Self { v, d: [0.0; N] }
    }
    fn val(self) -> f64 {
        self.v
    }
    fn exp(self) -> Self {
        let e = self.v.exp();
        self.chain(e, e)
    }
    fn ln(self) -> Self {
        self.chain(self.v.ln(), 1.0 / self.v)
    }
    fn sin(self) -> Self {
        self.chain(self.v.sin(), self.v.cos())
    }
    fn cos(self) -> Self {
        self.chain(self.v.cos(), -self.v.sin())
    }
    fn sqrt(self) -> Self {
        let r = self.v.sqrt();
        self.chain(r, 0.5 / r)
    }
    /// Value as for `f64`; tangent dS = Σ_i r_i dka_i + Σ_j c_j dkb_j + Σ_j H_j·dg_j
    /// + Σ_i H'_i·da_i with e_ij = w_ij exp(E_ij), r_i = Σ_j e_ij, c_j = Σ_i e_ij,
    ///   H_j = Σ_i e_ij a_i, H'_i = Σ_j e_ij g_j: O(n² d) work in f64, O(n d N) in tangents.
    fn pair_exp_sum(ka: &[Self], kb: &[Self], a: &[Self], g: &[Self], w: &[f64], d: usize) -> Self {
        let n = ka.len();
        let av: Vec<f64> = a.iter().map(|x| x.v).collect();
        let gv: Vec<f64> = g.iter().map(|x| x.v).collect();
        let mut s = 0.0;
        let mut r = vec![0.0; n];
        let mut c = vec![0.0; n];
        let mut h = vec![0.0; n * d];
        let mut hp = vec![0.0; n * d];
        for i in 0..n {
            let ai = &av[i * d..(i + 1) * d];
            let kai = ka[i].v;
            let mut ri = 0.0;
            let hpi = &mut hp[i * d..(i + 1) * d];
            for j in 0..n {
                let gj = &gv[j * d..(j + 1) * d];
                let mut e = kai + kb[j].v;
                for k in 0..d {
                    e += ai[k] * gj[k];
                }
                let we = w[i * n + j] * e.exp();
                ri += we;
                c[j] += we;
                let hj = &mut h[j * d..(j + 1) * d];
                for k in 0..d {
                    hj[k] += we * ai[k];
                    hpi[k] += we * gj[k];
                }
            }
            r[i] = ri;
            s += ri;
        }
        let mut out = [0.0; N];
        for i in 0..n {
            for (o, t) in out.iter_mut().zip(&ka[i].d) {
                *o += r[i] * t;
            }
            for (o, t) in out.iter_mut().zip(&kb[i].d) {
                *o += c[i] * t;
            }
        }
        for m in 0..n * d {
            for (o, t) in out.iter_mut().zip(&g[m].d) {
                *o += h[m] * t;
            }
            for (o, t) in out.iter_mut().zip(&a[m].d) {
                *o += hp[m] * t;
            }
        }
        Self { v: s, d: out }
    }
}
