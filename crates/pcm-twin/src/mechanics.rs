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

impl SectionMechanics {
    /// Muscle force Fᵢ (N) and dFᵢ/dlᵢ (N/m) at length `l` (m) and effective pressure `p` (Pa).
    #[inline]
    pub fn muscle_force(&self, l: f64, p: f64) -> (f64, f64) {
        let m = 1.0 - self.k * (self.l0 - l) / self.l0;
        let scale = self.gain * self.area * p.max(0.0);
        if m * m * self.a <= self.b || m <= 0.0 {
            return (0.0, 0.0);
        }
        let f = scale * (self.a * m * m - self.b);
        let df = scale * 2.0 * self.a * m * self.k / self.l0;
        (f, df)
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
        self.dirs.map(|(c, s)| q.z - (q.x * c + q.y * s))
    }

    /// f = Q − ∇U and K = −∂f/∂q at `q` under effective pressures `p` (Pa).
    pub fn forces(&self, q: &Vector3<f64>, p: &[f64; 3]) -> ForceState {
        let (dx, dy, s) = (q.x, q.y, q.z);
        let sd2 = s * self.d * self.d;
        let r2 = dx * dx + dy * dy;
        // −∇U
        let mut f = Vector3::new(
            -self.ei * dx / sd2,
            -self.ei * dy / sd2,
            -self.k_ax * (s - self.l0) + self.ei * r2 / (2.0 * s * sd2),
        );
        // ∇²U
        let mut k = Matrix3::new(
            self.ei / sd2,
            0.0,
            -self.ei * dx / (s * sd2),
            0.0,
            self.ei / sd2,
            -self.ei * dy / (s * sd2),
            -self.ei * dx / (s * sd2),
            -self.ei * dy / (s * sd2),
            self.k_ax + self.ei * r2 / (s * s * sd2),
        );
        let l = self.lengths(q);
        for i in 0..3 {
            let (fi, dfi) = self.muscle_force(l[i], p[i]);
            if dfi == 0.0 && fi == 0.0 {
                continue;
            }
            let (c, sn) = self.dirs[i];
            let v = Vector3::new(c, sn, -1.0);
            f += v * fi;
            // vᵢvᵢᵀ is symmetric: fill the upper triangle, mirror below.
            let (cc, cs, ss) = (c * c * dfi, c * sn * dfi, sn * sn * dfi);
            k[(0, 0)] += cc;
            k[(0, 1)] += cs;
            k[(1, 1)] += ss;
            k[(0, 2)] -= c * dfi;
            k[(1, 2)] -= sn * dfi;
            k[(2, 2)] += dfi;
        }
        k[(1, 0)] = k[(0, 1)];
        k[(2, 0)] = k[(0, 2)];
        k[(2, 1)] = k[(1, 2)];
        ForceState { f, k }
    }

    /// One linearly implicit step of length `h` (s): q ← q + (D + hK)⁻¹ h f.
    /// Falls back to holding q if the (always positive definite in range) matrix is singular.
    #[inline]
    pub fn step(&self, q: &mut Vector3<f64>, p: &[f64; 3], h: f64) {
        let fs = self.forces(q, p);
        let mut m = fs.k * h;
        m[(0, 0)] += self.c_bend;
        m[(1, 1)] += self.c_bend;
        m[(2, 2)] += self.c_axial;
        if let Some(dq) = solve3(&m, &(fs.f * h)) {
            *q += dq;
        }
        self.keep_in_range(q);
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
            self.keep_in_range(&mut q);
            h = (h * 2.0).min(1e9);
        }
        let k = self.forces(&q, p).k;
        (q, k)
    }

    /// Keep s within [0.5 L₀, 1.5 L₀] and the bending below ~π rad, far outside the physical
    /// range: a guard, never active for pressures in [0, p_max].
    #[inline]
    fn keep_in_range(&self, q: &mut Vector3<f64>) {
        q.z = q.z.clamp(0.5 * self.l0, 1.5 * self.l0);
        let r = q.x.hypot(q.y);
        let r_max = 3.0 * self.d;
        if r > r_max {
            q.x *= r_max / r;
            q.y *= r_max / r;
        }
    }
}

/// Solve the 3 × 3 system m x = b by Cramer's rule; `None` if m is (numerically) singular.
#[inline]
pub fn solve3(m: &Matrix3<f64>, b: &Vector3<f64>) -> Option<Vector3<f64>> {
    let c0 = m.column(1).cross(&m.column(2));
    let det = m.column(0).dot(&c0);
    if !det.is_finite() || det.abs() < 1e-300 {
        return None;
    }
    let inv_det = 1.0 / det;
    let x = Vector3::new(
        b.dot(&c0),
        m.column(0).dot(&b.cross(&m.column(2))),
        m.column(0).dot(&m.column(1).cross(b)),
    ) * inv_det;
    x.iter().all(|v| v.is_finite()).then_some(x)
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
