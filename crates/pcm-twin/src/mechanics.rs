//! Muscle forces (Tondu–Lopez), backbone energy and the first-order mechanics of one section.
//!
//! Per section, with muscles at angles ψᵢ and Clarke coordinates q = (Δx, Δy, s) (m):
//!
//! ```text
//!   lᵢ = s − (Δx cos ψᵢ + Δy sin ψᵢ)                      muscle length
//!   εᵢ = (L₀ − lᵢ)/L₀                                     contraction
//!   Fᵢ = max(0, π r₀² Pᵢ [a (1 − k εᵢ)² − b]),  a = 3/tan²α₀,  b = 1/sin²α₀
//!   Q  = Σᵢ Fᵢ vᵢ,  vᵢ = [cos ψᵢ, sin ψᵢ, −1]              generalised muscle force
//!   U  = ½ k_ax (s − L₀)² + EI (Δx² + Δy²)/(2 s d²)        backbone energy
//!   D q̇ = Q − ∇U                                           heavily damped, first order
//! ```
//!
//! The force is zero once the muscle has contracted to its free contraction
//! (1 − kε ≤ √(b/a)), so the branch of a(1 − kε)² − b beyond it is never used.
//! Integration is linearly implicit (Rosenbrock–Euler): (D + h K) Δq = h (Q − ∇U) with the
//! tangent stiffness K = −∂(Q − ∇U)/∂q = Σᵢ Fᵢ' vᵢ vᵢᵀ + ∇²U, which is stable for any step h.
//! SI units inside (m, Pa, N).

use crate::lanes::Real;
use nalgebra::{Matrix3, Vector3};

/// The constant parameters of one section's mechanics, in SI units.
#[derive(Debug, Clone)]
pub struct SectionMechanics {
    /// Muscle angles ψᵢ as (cos ψᵢ, sin ψᵢ).
    pub dirs: [(f64, f64); 3],
    /// Pitch radius d of the muscles (m).
    pub d: f64,
    /// Rest length L₀ (m).
    pub l0: f64,
    /// π r₀² (m²).
    pub area: f64,
    /// Tondu–Lopez a = 3/tan²α₀.
    pub a: f64,
    /// Tondu–Lopez b = 1/sin²α₀.
    pub b: f64,
    /// Tondu–Lopez k.
    pub k: f64,
    /// Muscle force gain (1 = nominal).
    pub gain: f64,
    /// Axial stiffness k_ax (N/m).
    pub k_ax: f64,
    /// Bending stiffness EI (N·m²).
    pub ei: f64,
    /// Damping for Δx, Δy (N·s/m).
    pub c_bend: f64,
    /// Damping for s (N·s/m).
    pub c_axial: f64,
}

/// Generalised force residual f = Q − ∇U and tangent stiffness K = −∂f/∂q.
#[derive(Debug, Clone, Copy)]
pub struct ForceState {
    /// f = Q − ∇U (N).
    pub f: Vector3<f64>,
    /// K = −∂f/∂q (N/m).
    pub k: Matrix3<f64>,
}

/// One section's configuration q = (Δx, Δy, s) (m) as plain values, one arm or lanes of arms.
pub type Q3<T> = [T; 3];

/// f = Q − ∇U and the upper triangle of the symmetric K = −∂f/∂q as
/// [K₀₀, K₀₁, K₀₂, K₁₁, K₁₂, K₂₂], one arm or lanes of arms.
pub type Forces<T> = (Q3<T>, [T; 6]);

impl SectionMechanics {
    /// Muscle force Fᵢ (N) and dFᵢ/dlᵢ (N/m) at length `l` (m) and effective pressure `p` (Pa).
    #[inline(always)]
    pub fn muscle_force<T: Real>(&self, l: T, p: T) -> (T, T) {
        let s = T::splat;
        let m = s(1.0) - s(self.k) * (s(self.l0) - l) / s(self.l0);
        let scale = s(self.gain * self.area) * p.max(s(0.0));
        let slack = (m * m * s(self.a)).less_eq(s(self.b)) | m.less_eq(s(0.0));
        let f = scale * (s(self.a) * m * m - s(self.b));
        let df = scale * s(2.0) * s(self.a) * m * s(self.k) / s(self.l0);
        (T::select(slack, s(0.0), f), T::select(slack, s(0.0), df))
    }

    /// ∂Fᵢ/∂Pᵢ (N/Pa) at length `l`: the force per unit pressure, zero beyond free contraction.
    #[inline]
    pub fn force_per_pressure(&self, l: f64) -> f64 {
        let m = 1.0 - self.k * (self.l0 - l) / self.l0;
        if m * m * self.a <= self.b || m <= 0.0 {
            0.0
        } else {
            self.gain * self.area * (self.a * m * m - self.b)
        }
    }

    /// Muscle lengths lᵢ = s − (Δx cos ψᵢ + Δy sin ψᵢ).
    #[inline]
    pub fn lengths(&self, q: &Vector3<f64>) -> [f64; 3] {
        self.lengths_of([q.x, q.y, q.z])
    }

    /// Muscle lengths lᵢ = s − (Δx cos ψᵢ + Δy sin ψᵢ) of plain coordinates.
    #[inline(always)]
    pub fn lengths_of<T: Real>(&self, q: Q3<T>) -> [T; 3] {
        self.dirs
            .map(|(c, s)| q[2] - (q[0] * T::splat(c) + q[1] * T::splat(s)))
    }

    /// f = Q − ∇U and K = −∂f/∂q at `q` under effective pressures `p` (Pa).
    pub fn forces(&self, q: &Vector3<f64>, p: &[f64; 3]) -> ForceState {
        let (f, [k00, k01, k02, k11, k12, k22]) = self.forces_of([q.x, q.y, q.z], *p);
        ForceState {
            f: Vector3::from(f),
            k: Matrix3::new(k00, k01, k02, k01, k11, k12, k02, k12, k22),
        }
    }

    /// [`SectionMechanics::forces`] of plain coordinates: f and the upper triangle of K.
    #[inline(always)]
    pub fn forces_of<T: Real>(&self, q: Q3<T>, p: [T; 3]) -> Forces<T> {
        let s_ = T::splat;
        let [dx, dy, s] = q;
        let ei = s_(self.ei);
        let sd2 = s * s_(self.d) * s_(self.d);
        let r2 = dx * dx + dy * dy;
        // −∇U
        let mut f = [
            s_(-self.ei) * dx / sd2,
            s_(-self.ei) * dy / sd2,
            s_(-self.k_ax) * (s - s_(self.l0)) + ei * r2 / (s_(2.0) * s * sd2),
        ];
        // ∇²U
        let mut k00 = ei / sd2;
        let mut k01 = s_(0.0);
        let mut k02 = s_(-self.ei) * dx / (s * sd2);
        let mut k11 = ei / sd2;
        let mut k12 = s_(-self.ei) * dy / (s * sd2);
        let mut k22 = s_(self.k_ax) + ei * r2 / (s * s * sd2);
        let l = self.lengths_of(q);
        for i in 0..3 {
            let (fi, dfi) = self.muscle_force(l[i], p[i]);
            let on = !(dfi.equal(s_(0.0)) & fi.equal(s_(0.0)));
            let (c, sn) = self.dirs[i];
            let add = |acc: T, v: T| T::select(on, acc + v, acc);
            let sub = |acc: T, v: T| T::select(on, acc - v, acc);
            f[0] = add(f[0], s_(c) * fi);
            f[1] = add(f[1], s_(sn) * fi);
            f[2] = add(f[2], s_(-1.0) * fi);
            // vᵢvᵢᵀ is symmetric: the upper triangle.
            k00 = add(k00, s_(c * c) * dfi);
            k01 = add(k01, s_(c * sn) * dfi);
            k11 = add(k11, s_(sn * sn) * dfi);
            k02 = sub(k02, s_(c) * dfi);
            k12 = sub(k12, s_(sn) * dfi);
            k22 = add(k22, dfi);
        }
        (f, [k00, k01, k02, k11, k12, k22])
    }

    /// One linearly implicit step of length `h` (s): q ← q + (D + hK)⁻¹ h f.
    /// Falls back to holding q if the (always positive definite in range) matrix is singular.
    #[inline]
    pub fn step(&self, q: &mut Vector3<f64>, p: &[f64; 3], h: f64) {
        *q = Vector3::from(self.step_of([q.x, q.y, q.z], *p, h));
    }

    /// [`SectionMechanics::step`] of plain coordinates (one arm or lanes of arms).
    #[inline(always)]
    pub fn step_of<T: Real>(&self, q: Q3<T>, p: [T; 3], h: f64) -> Q3<T> {
        let hh = T::splat(h);
        let (f, [k00, k01, k02, k11, k12, k22]) = self.forces_of(q, p);
        let m00 = k00 * hh + T::splat(self.c_bend);
        let m01 = k01 * hh;
        let m02 = k02 * hh;
        let m11 = k11 * hh + T::splat(self.c_bend);
        let m12 = k12 * hh;
        let m22 = k22 * hh + T::splat(self.c_axial);
        let cols = [[m00, m01, m02], [m01, m11, m12], [m02, m12, m22]];
        let (dq, ok) = solve3_of(cols, [f[0] * hh, f[1] * hh, f[2] * hh]);
        let q = [0, 1, 2].map(|i| T::select(ok, q[i] + dq[i], q[i]));
        self.keep_in_range_of(q)
    }

    /// Static equilibrium Q(q) = ∇U(q) under `p` (Pa) by pseudo-transient continuation from `q`:
    /// (D/h + K) Δq = f with h growing geometrically, i.e. gradient flow that turns into Newton.
    /// Returns the equilibrium and its tangent stiffness.
    pub fn equilibrium(&self, mut q: Vector3<f64>, p: &[f64; 3]) -> (Vector3<f64>, Matrix3<f64>) {
        let mut h = 0.02;
        for _ in 0..200 {
            let fs = self.forces(&q, p);
            if fs.f.norm() < 1e-10 {
                return (q, fs.k);
            }
            let mut m = fs.k;
            m[(0, 0)] += self.c_bend / h;
            m[(1, 1)] += self.c_bend / h;
            m[(2, 2)] += self.c_axial / h;
            match solve3(&m, &fs.f) {
                Some(dq) => q += dq,
                None => break,
            }
            q = Vector3::from(self.keep_in_range_of([q.x, q.y, q.z]));
            h = (h * 2.0).min(1e9);
        }
        let k = self.forces(&q, p).k;
        (q, k)
    }

    /// Keep s within [0.5 L₀, 1.5 L₀] and the bending below ~π rad, far outside the physical
    /// range: a guard, never active for pressures in [0, p_max]. The hypotenuse is only taken
    /// where Δx² + Δy² comes near the bound (the same result as always taking it).
    #[inline(always)]
    fn keep_in_range_of<T: Real>(&self, q: Q3<T>) -> Q3<T> {
        let [mut x, mut y, z] = q;
        let z = z.clamp(0.5 * self.l0, 1.5 * self.l0);
        let r_max = 3.0 * self.d;
        let near = (x * x + y * y).greater(T::splat(r_max * r_max * (1.0 - 1e-9)));
        if T::any(near) {
            let r = x.hypot(y);
            let out = r.greater(T::splat(r_max));
            x = T::select(out, x * (T::splat(r_max) / r), x);
            y = T::select(out, y * (T::splat(r_max) / r), y);
        }
        [x, y, z]
    }
}

/// Solve the 3 × 3 system m x = b by Cramer's rule; `None` if m is (numerically) singular.
#[inline]
pub fn solve3(m: &Matrix3<f64>, b: &Vector3<f64>) -> Option<Vector3<f64>> {
    let col = |j: usize| [m[(0, j)], m[(1, j)], m[(2, j)]];
    let (x, ok) = solve3_of([col(0), col(1), col(2)], [b.x, b.y, b.z]);
    ok.then(|| Vector3::from(x))
}

#[inline(always)]
fn cross<T: Real>(a: [T; 3], b: [T; 3]) -> [T; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

#[inline(always)]
fn dot<T: Real>(a: [T; 3], b: [T; 3]) -> T {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// [`solve3`] of the columns `m` of the matrix: x and whether it is valid (the determinant
/// finite and not below 1e-300 in magnitude, every component finite).
#[inline(always)]
pub fn solve3_of<T: Real>(m: [[T; 3]; 3], b: [T; 3]) -> ([T; 3], T::Mask) {
    let c0 = cross(m[1], m[2]);
    let det = dot(m[0], c0);
    let inv_det = T::splat(1.0) / det;
    let x = [
        dot(b, c0) * inv_det,
        dot(m[0], cross(b, m[2])) * inv_det,
        dot(m[0], cross(m[1], b)) * inv_det,
    ];
    let ok = det.is_finite()
        & !det.abs().less(T::splat(1e-300))
        & x[0].is_finite()
        & x[1].is_finite()
        & x[2].is_finite();
    (x, ok)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::TwinConfig;
    use rand::{Rng, SeedableRng};

    fn mech() -> SectionMechanics {
        TwinConfig::default().section_mechanics()
    }

    #[test]
    fn solve3_solves() {
        let m = Matrix3::new(4.0, 1.0, 0.5, 1.0, 3.0, 0.2, 0.5, 0.2, 2.0);
        let b = Vector3::new(1.0, -2.0, 0.5);
        let x = solve3(&m, &b).unwrap();
        assert!((m * x - b).norm() < 1e-14);
        assert!(solve3(&Matrix3::zeros(), &b).is_none());
    }

    #[test]
    fn free_contraction_is_about_25_percent() {
        let m = mech();
        let p = 300e3;
        // Force vanishes between 24 % and 26 % contraction.
        assert!(m.muscle_force(m.l0 * 0.76, p).0 > 0.0);
        assert_eq!(m.muscle_force(m.l0 * 0.74, p).0, 0.0);
    }

    #[test]
    fn stiffness_is_minus_the_jacobian_of_the_force() {
        let m = mech();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for _ in 0..200 {
            let q = Vector3::new(
                rng.gen_range(-0.02..0.02),
                rng.gen_range(-0.02..0.02),
                m.l0 * rng.gen_range(0.85..1.0),
            );
            let p = [
                rng.gen_range(0.0..6e5),
                rng.gen_range(0.0..6e5),
                rng.gen_range(0.0..6e5),
            ];
            let k = m.forces(&q, &p).k;
            let h = 1e-6;
            let k_max = k.abs().max();
            for j in 0..3 {
                let mut a = q;
                let mut b = q;
                a[j] += h;
                b[j] -= h;
                let fd = -(m.forces(&a, &p).f - m.forces(&b, &p).f) / (2.0 * h);
                for i in 0..3 {
                    assert!(
                        (fd[i] - k[(i, j)]).abs() < 1e-6 * k_max,
                        "K[{i},{j}] {} vs {}",
                        k[(i, j)],
                        fd[i]
                    );
                }
            }
        }
    }

    #[test]
    fn equilibrium_balances_the_forces() {
        let m = mech();
        let (q, _) = m.equilibrium(Vector3::new(0.0, 0.0, m.l0), &[6e5, 1e5, 0.0]);
        assert!(m.forces(&q, &[6e5, 1e5, 0.0]).f.norm() < 1e-8);
        assert!(
            q.y > 0.0,
            "pressurised muscle 1 (ψ = 90°) bends towards +y: {q}"
        );
    }
}
