//! Piecewise-constant-curvature kinematics of the two sections in Clarke ("improved state")
//! coordinates q = (Δx, Δy, s), smooth through the straight pose.
//!
//! With θ = √(Δx² + Δy²)/d (bending angle), φ = atan2(Δy, Δx) (bending plane) and the even,
//! smooth functions of u = θ²
//!
//! ```text
//!   f₂(u) = sin θ / θ,          g(u) = (1 − cos θ) / θ²  (= f₁(θ)/θ),
//! ```
//!
//! the section's tip position and orientation are (no-twist form R = Rz(φ) Ry(θ) Rz(−φ))
//!
//! ```text
//!   p = [ s·Δx·g/d,  s·Δy·g/d,  s·f₂ ]        (= s·[cos φ f₁, sin φ f₁, f₂])
//!   R = I + f₂ [ω]× + g [ω]×²,   ω = (−Δy, Δx, 0)/d   (Rodrigues, axis ⟂ bending plane)
//! ```
//!
//! Neither needs φ, so nothing branches on an exact zero; below θ = 10⁻² the functions are
//! evaluated by their Taylor series. Sections chain as T₀₁·T₁₂: tip = p₁ + R₁ p₂.
//! Lengths here are in metres.

use nalgebra::{Matrix3, Vector3};

/// θ below which f₂, g and their u-derivatives are evaluated by Taylor series.
const TAYLOR_THETA: f64 = 1e-2;

/// Configuration of one section in Clarke coordinates: (Δx, Δy, s) in m.
pub type SectionQ = Vector3<f64>;

/// f₂(u) = sin θ/θ, g(u) = (1 − cos θ)/θ² and their derivatives with respect to u = θ².
#[derive(Debug, Clone, Copy)]
pub struct BendFunctions {
    /// sin θ / θ.
    pub f2: f64,
    /// (1 − cos θ) / θ².
    pub g: f64,
    /// d f₂ / du = (θ cos θ − sin θ)/(2θ³).
    pub df2: f64,
    /// d g / du = (θ sin θ − 2(1 − cos θ))/(2θ⁴).
    pub dg: f64,
}

impl BendFunctions {
    /// Evaluate at u = θ² ≥ 0.
    #[inline]
    pub fn at(u: f64) -> Self {
        let theta = u.sqrt();
        if theta < TAYLOR_THETA {
            // Series to u⁴: the first omitted terms are below 1e-20 at θ = 1e-2.
            Self {
                f2: 1.0 - u / 6.0 + u * u / 120.0 - u * u * u / 5040.0,
                g: 0.5 - u / 24.0 + u * u / 720.0 - u * u * u / 40320.0,
                df2: -1.0 / 6.0 + u / 60.0 - u * u / 1680.0 + u * u * u / 90720.0,
                dg: -1.0 / 24.0 + u / 360.0 - u * u / 13440.0 + u * u * u / 907200.0,
            }
        } else {
            let (s, c) = theta.sin_cos();
            let half = (0.5 * theta).sin();
            let one_minus_cos = 2.0 * half * half;
            Self {
                f2: s / theta,
                g: one_minus_cos / u,
                df2: (theta * c - s) / (2.0 * u * theta),
                dg: (theta * s - 2.0 * one_minus_cos) / (2.0 * u * u),
            }
        }
    }
}

/// Skew-symmetric matrix [w]× with [w]× v = w × v.
fn skew(w: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -w.z, w.y, w.z, 0.0, -w.x, -w.y, w.x, 0.0)
}

/// Tip position and orientation of one section relative to its base, with their derivatives
/// with respect to q = (Δx, Δy, s).
#[derive(Debug, Clone)]
pub struct SectionPose {
    /// Tip position p (m).
    pub p: Vector3<f64>,
    /// Orientation R.
    pub r: Matrix3<f64>,
    /// ∂p/∂q, columns Δx, Δy, s.
    pub dp: Matrix3<f64>,
    /// ∂R/∂Δx and ∂R/∂Δy (R does not depend on s).
    pub dr: [Matrix3<f64>; 2],
}

/// Pose of a section of radius `d` (m) at configuration `q`; see the module docs.
pub fn section_pose(q: &SectionQ, d: f64) -> SectionPose {
    let (dx, dy, s) = (q.x, q.y, q.z);
    let u = (dx * dx + dy * dy) / (d * d);
    let bf = BendFunctions::at(u);
    let c = s / d;
    let p = Vector3::new(c * dx * bf.g, c * dy * bf.g, s * bf.f2);
    let du_dx = 2.0 * dx / (d * d);
    let du_dy = 2.0 * dy / (d * d);
    let dp = Matrix3::new(
        c * (bf.g + dx * bf.dg * du_dx),
        c * dx * bf.dg * du_dy,
        dx * bf.g / d,
        c * dy * bf.dg * du_dx,
        c * (bf.g + dy * bf.dg * du_dy),
        dy * bf.g / d,
        s * bf.df2 * du_dx,
        s * bf.df2 * du_dy,
        bf.f2,
    );
    let w = skew(&Vector3::new(-dy / d, dx / d, 0.0));
    let w2 = w * w;
    let r = Matrix3::identity() + w * bf.f2 + w2 * bf.g;
    // ∂W/∂Δx = [e_y/d]×, ∂W/∂Δy = [−e_x/d]×.
    let dw = [
        skew(&Vector3::new(0.0, 1.0 / d, 0.0)),
        skew(&Vector3::new(-1.0 / d, 0.0, 0.0)),
    ];
    let du = [du_dx, du_dy];
    let dr = [0, 1].map(|k| {
        w * (bf.df2 * du[k]) + dw[k] * bf.f2 + w2 * (bf.dg * du[k]) + (dw[k] * w + w * dw[k]) * bf.g
    });
    SectionPose { p, r, dp, dr }
}

/// Tip position p (m) and orientation R of one section relative to its base: the formulas
/// of [`section_pose`] without the derivatives (the fast path of every twin step).
#[inline]
pub fn section_transform(q: &SectionQ, d: f64) -> (Vector3<f64>, Matrix3<f64>) {
    let (p, bf) = section_tip(q, d);
    let w = skew(&Vector3::new(-q.y / d, q.x / d, 0.0));
    (p, Matrix3::identity() + w * bf.f2 + w * w * bf.g)
}

/// The tip position of [`section_transform`] alone (the second section's orientation is not
/// needed for the arm's tip), and the bend functions it used.
#[inline]
fn section_tip(q: &SectionQ, d: f64) -> (Vector3<f64>, BendFunctions) {
    let (dx, dy, s) = (q.x, q.y, q.z);
    let bf = BendFunctions::at((dx * dx + dy * dy) / (d * d));
    let c = s / d;
    (Vector3::new(c * dx * bf.g, c * dy * bf.g, s * bf.f2), bf)
}

/// Tip of the two-section arm: tip = p₁ + R₁ p₂ (m).
#[inline]
pub fn tip(q1: &SectionQ, q2: &SectionQ, d: f64) -> Vector3<f64> {
    let (p1, r1) = section_transform(q1, d);
    let (p2, _) = section_tip(q2, d);
    p1 + r1 * p2
}

/// Tip and its Jacobian ∂tip/∂(q₁, q₂) (3 × 6, columns Δx₁, Δy₁, s₁, Δx₂, Δy₂, s₂).
pub fn tip_jacobian(q1: &SectionQ, q2: &SectionQ, d: f64) -> (Vector3<f64>, [[f64; 6]; 3]) {
    let a = section_pose(q1, d);
    let b = section_pose(q2, d);
    let tip = a.p + a.r * b.p;
    let d2 = a.r * b.dp;
    let cols1 = [
        a.dp.column(0) + a.dr[0] * b.p,
        a.dp.column(1) + a.dr[1] * b.p,
        a.dp.column(2).into(),
    ];
    let mut j = [[0.0; 6]; 3];
    for row in 0..3 {
        for k in 0..3 {
            j[row][k] = cols1[k][row];
            j[row][3 + k] = d2[(row, k)];
        }
    }
    (tip, j)
}

#[cfg(test)]
mod tests {
    use super::*;
    use pcm_core::MUSCLE_ANGLES_DEG;
    use rand::{Rng, SeedableRng};

    const D: f64 = 0.0375;
    const L0: f64 = 0.415;

    /// The classic three-length map (κ, φ, s from l₁..l₃), written independently of the
    /// Clarke form, with the cancellation-free 1 − cos x = 2 sin²(x/2).
    fn classic_section(l: [f64; 3]) -> (Vector3<f64>, Matrix3<f64>) {
        let [l1, l2, l3] = l;
        let s = (l1 + l2 + l3) / 3.0;
        // g = l1² + l2² + l3² − l1l2 − l1l3 − l2l3, written as ½Σ(lᵢ − lⱼ)² so that it does not
        // cancel catastrophically near the straight pose.
        let g = 0.5 * ((l1 - l2).powi(2) + (l1 - l3).powi(2) + (l2 - l3).powi(2));
        let kappa = 2.0 * g.sqrt() / (D * (l1 + l2 + l3));
        let phi = (3f64.sqrt() * (l2 + l3 - 2.0 * l1)).atan2(3.0 * (l2 - l3));
        let theta = kappa * s;
        let (sp, cp) = phi.sin_cos();
        let rz =
            |a: f64| Matrix3::new(a.cos(), -a.sin(), 0.0, a.sin(), a.cos(), 0.0, 0.0, 0.0, 1.0);
        let ry = Matrix3::new(
            theta.cos(),
            0.0,
            theta.sin(),
            0.0,
            1.0,
            0.0,
            -theta.sin(),
            0.0,
            theta.cos(),
        );
        let r = rz(phi) * ry * rz(-phi);
        let p = if kappa == 0.0 {
            Vector3::new(0.0, 0.0, s)
        } else {
            let one_minus_cos = 2.0 * (0.5 * theta).sin().powi(2);
            Vector3::new(
                cp * one_minus_cos / kappa,
                sp * one_minus_cos / kappa,
                theta.sin() / kappa,
            )
        };
        (p, r)
    }

    fn lengths(q: &SectionQ) -> [f64; 3] {
        MUSCLE_ANGLES_DEG.map(|a| {
            let psi = a.to_radians();
            q.z - (q.x * psi.cos() + q.y * psi.sin())
        })
    }

    fn random_q(rng: &mut impl Rng, scale: f64) -> SectionQ {
        Vector3::new(
            rng.gen_range(-1.0..1.0) * scale,
            rng.gen_range(-1.0..1.0) * scale,
            L0 * rng.gen_range(0.75..1.05),
        )
    }

    #[test]
    fn lengths_and_clarke_coordinates_are_inverse() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        for _ in 0..1000 {
            let q = random_q(&mut rng, 0.03);
            let l = lengths(&q);
            let s = l.iter().sum::<f64>() / 3.0;
            let mut dx = 0.0;
            let mut dy = 0.0;
            for (li, a) in l.iter().zip(MUSCLE_ANGLES_DEG) {
                dx -= 2.0 / 3.0 * li * a.to_radians().cos();
                dy -= 2.0 / 3.0 * li * a.to_radians().sin();
            }
            assert!((Vector3::new(dx, dy, s) - q).norm() < 1e-15);
        }
    }

    #[test]
    fn clarke_and_classic_forms_agree_including_near_straight() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        // Bending up to ~1.6 rad, and near-straight ones with θ < 1e-6.
        for scale in [0.06, 0.03, 1e-3, 3e-5, 1e-8] {
            for _ in 0..500 {
                let q = random_q(&mut rng, scale);
                let pose = section_pose(&q, D);
                let (p, r) = classic_section(lengths(&q));
                let (p_fast, r_fast) = section_transform(&q, D);
                assert_eq!((p_fast, r_fast), (pose.p, pose.r));
                // Positions compared in mm.
                assert!(
                    (pose.p - p).norm() * 1e3 < 1e-9,
                    "p {q:?}: {} vs {}",
                    pose.p,
                    p
                );
                assert!((pose.r - r).norm() < 1e-9, "R {q:?}");
            }
        }
        let theta_small = random_q(&mut rng, 1e-8);
        assert!((theta_small.x.hypot(theta_small.y) / D) < 1e-6);
    }

    #[test]
    fn tip_at_rest_is_830_mm_up() {
        let q = Vector3::new(0.0, 0.0, L0);
        let t = tip(&q, &q, D) * 1e3;
        assert!((t - Vector3::new(0.0, 0.0, 830.0)).norm() < 1e-9);
    }

    #[test]
    fn contracting_muscle_one_bends_towards_plus_y() {
        // Muscle 1 sits at ψ = 90°: shortening it (Δy > 0) bends the section towards +y.
        let q = Vector3::new(0.0, 0.01, L0);
        let t = tip(&q, &Vector3::new(0.0, 0.0, L0), D);
        assert!(t.y > 0.05 && t.x.abs() < 1e-12, "{t}");
    }

    #[test]
    fn jacobian_matches_central_differences() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for scale in [0.05, 1e-4, 0.0] {
            for _ in 0..50 {
                let q1 = random_q(&mut rng, scale);
                let q2 = random_q(&mut rng, scale);
                let (_, j) = tip_jacobian(&q1, &q2, D);
                let h = 1e-7;
                for k in 0..6 {
                    let mut a = [q1, q2];
                    let mut b = [q1, q2];
                    a[k / 3][k % 3] += h;
                    b[k / 3][k % 3] -= h;
                    let fd = (tip(&a[0], &a[1], D) - tip(&b[0], &b[1], D)) / (2.0 * h);
                    for row in 0..3 {
                        let err = (fd[row] - j[row][k]).abs();
                        assert!(
                            err < 1e-7 * (1.0 + fd[row].abs()),
                            "∂tip{row}/∂q{k}: {} vs {}",
                            j[row][k],
                            fd[row]
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn bend_functions_are_continuous_at_the_series_switch() {
        let below = BendFunctions::at((TAYLOR_THETA * (1.0 - 1e-9)).powi(2));
        let above = BendFunctions::at((TAYLOR_THETA * (1.0 + 1e-9)).powi(2));
        assert!((below.f2 - above.f2).abs() < 1e-12);
        assert!((below.g - above.g).abs() < 1e-12);
        assert!((below.df2 - above.df2).abs() < 1e-9);
        assert!((below.dg - above.dg).abs() < 1e-9);
    }
}
