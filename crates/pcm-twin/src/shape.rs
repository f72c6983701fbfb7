//! The arm's shape for drawing: backbone curves of both sections and the six muscle lines, for
//! the twin's current state ([`crate::Twin::shape`]) or for given pressures through the static
//! solution ([`crate::TwinConfig::static_shape`]).
//!
//! Under piecewise constant curvature a section at q = (Δx, Δy, s) is one circular arc. The part
//! of it from its base to arc length σ·s (σ ∈ [0, 1]) is again a constant-curvature section, with
//! configuration σ·q: θ = √(Δx² + Δy²)/d scales with σ, φ = atan2(Δy, Δx) and κ = θ/s do not.
//! So the backbone point and frame at σ are the section transform ([`kinematics`]) of σ·q:
//!
//! ```text
//!   c₁(σ) = p(σ q₁),            R₁(σ) = R(σ q₁)                  (section 1, from the base)
//!   c₂(σ) = p(q₁) + R(q₁) p(σ q₂),  R₂(σ) = R(q₁) R(σ q₂)         (section 2, chained T₀₁·T₁₂)
//! ```
//!
//! with `p(q) = [s Δx g/d, s Δy g/d, s f₂]` and `R(q) = I + f₂[ω]× + g[ω]×²` of the kinematics
//! module. Muscle i of a section (angle ψᵢ = 90°, 210°, 330° from +x, radius d) runs at the
//! fixed offset d·(cos ψᵢ, sin ψᵢ, 0) in the section's cross-section frame:
//!
//! ```text
//!   mᵢ(σ) = c(σ) + R(σ) · d (cos ψᵢ, sin ψᵢ, 0)
//! ```
//!
//! (its length is then s − (Δx cos ψᵢ + Δy sin ψᵢ), the muscle length of SPEC §3). The backbone
//! starts at the base origin, section 2 starts where section 1 ends, and section 2 ends at the
//! twin's noise-free tip p₁ + R₁ p₂.

use crate::kinematics::{self, SectionQ};
use crate::{to_mm, Twin, TwinConfig};
use nalgebra::{Matrix3, Vector3};
use pcm_core::{Position, Pressures, MUSCLE_ANGLES_DEG, N_MUSCLES};

/// Points per section that [`ArmShape`] users get by default (≥ 10, as the Foxglove scene asks).
pub const DEFAULT_SHAPE_POINTS: usize = 16;

/// The drawn shape of the arm, all in mm in the base frame (+z from the base to the tip).
#[derive(Debug, Clone, PartialEq)]
pub struct ArmShape {
    /// Backbone points of section 1 and section 2, `n` each, from σ = 0 to σ = 1:
    /// `sections[0][0]` is the base origin, `sections[0][n-1] == sections[1][0]`,
    /// `sections[1][n-1]` the noise-free tip.
    pub sections: [Vec<Position>; 2],
    /// The six muscle lines in SPEC order u11, u12, u13, u21, u22, u23, `n` points each.
    pub muscles: [Vec<Position>; N_MUSCLES],
    /// Orientation of the tip frame, R₁R₂ (row-major; column 3 is the tip's backbone tangent).
    pub tip_rotation: [[f64; 3]; 3],
}

impl ArmShape {
    /// The noise-free tip (mm): the last backbone point of section 2.
    pub fn tip(&self) -> Position {
        self.sections[1].last().copied().unwrap_or([0.0; 3])
    }
}

/// The shape of a two-section arm at section configurations `q` (m) with muscle radius `d` (m),
/// `n` points per section (at least 2; smaller values are raised to 2). See the module docs for
/// the equations.
pub fn arm_shape(q: &[SectionQ; 2], d: f64, n: usize) -> ArmShape {
    let n = n.max(2);
    let offsets = MUSCLE_ANGLES_DEG.map(|a| {
        let psi = a.to_radians();
        Vector3::new(d * psi.cos(), d * psi.sin(), 0.0)
    });
    let (p1, r1) = kinematics::section_transform(&q[0], d);
    let (_, r2) = kinematics::section_transform(&q[1], d);
    let bases: [(Vector3<f64>, Matrix3<f64>); 2] =
        [(Vector3::zeros(), Matrix3::identity()), (p1, r1)];
    let mut sections: [Vec<Position>; 2] = [Vec::with_capacity(n), Vec::with_capacity(n)];
    let mut muscles: [Vec<Position>; N_MUSCLES] = std::array::from_fn(|_| Vec::with_capacity(n));
    for (j, (origin, frame)) in bases.iter().enumerate() {
        for k in 0..n {
            let sigma = k as f64 / (n - 1) as f64;
            let (p, r) = kinematics::section_transform(&(q[j] * sigma), d);
            let c = origin + frame * p;
            let rot = frame * r;
            sections[j].push(to_mm(c));
            for (i, off) in offsets.iter().enumerate() {
                muscles[3 * j + i].push(to_mm(c + rot * off));
            }
        }
    }
    // Section 2 starts exactly where section 1 ends (σ = 0 gives p = 0, but keep it bitwise).
    sections[1][0] = sections[0][n - 1];
    let rt = r1 * r2;
    ArmShape {
        sections,
        muscles,
        tip_rotation: std::array::from_fn(|i| std::array::from_fn(|k| rt[(i, k)])),
    }
}

impl Twin {
    /// The shape of the twin's current state (section configurations after the last step or
    /// reset; no camera noise): `n` backbone points per section, ending at
    /// [`Twin::true_tip`]. See [`crate::shape`] for the equations.
    pub fn shape(&self, n: usize) -> ArmShape {
        arm_shape(&self.section_vectors(), self.period().mech.d, n)
    }
}

impl TwinConfig {
    /// The quasi-static shape at pressures `p` (kPa): both sections at equilibrium as in
    /// [`TwinConfig::static_tip`] (hysteresis centred, no lag, no noise), `n` points per section.
    /// Its tip equals [`TwinConfig::static_tip`]. See [`crate::shape`] for the equations.
    pub fn static_shape(&self, p: &Pressures, n: usize) -> ArmShape {
        let m = self.section_mechanics();
        let rest = Vector3::new(0.0, 0.0, m.l0);
        let q1 = m.equilibrium(rest, &[p[0] * 1e3, p[1] * 1e3, p[2] * 1e3]).0;
        let q2 = m.equilibrium(rest, &[p[3] * 1e3, p[4] * 1e3, p[5] * 1e3]).0;
        arm_shape(&[q1, q2], m.d, n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pcm_core::Dynamics;

    fn dist(a: Position, b: Position) -> f64 {
        ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
    }

    #[test]
    fn backbone_starts_at_base_chains_and_ends_at_the_noiseless_tip() {
        let mut twin = Twin::new(TwinConfig::default()).unwrap();
        twin.reset(&[0.0; 6], 3).unwrap();
        for _ in 0..5 {
            twin.step(&[400.0, 50.0, 0.0, 0.0, 300.0, 100.0]).unwrap();
        }
        for n in [2, 10, DEFAULT_SHAPE_POINTS, 33] {
            let s = twin.shape(n);
            assert_eq!(s.sections[0].len(), n);
            assert_eq!(s.sections[1].len(), n);
            assert!(s.muscles.iter().all(|m| m.len() == n));
            assert_eq!(s.sections[0][0], [0.0; 3]);
            assert_eq!(s.sections[0][n - 1], s.sections[1][0]);
            let tip = twin.true_tip();
            assert!(dist(s.tip(), tip) < 1e-9, "{:?} vs {tip:?}", s.tip());
        }
        // Fewer than 2 points are raised to 2.
        assert_eq!(twin.shape(0).sections[0].len(), 2);
    }

    #[test]
    fn static_shape_ends_at_static_tip_and_rest_is_straight() {
        let cfg = TwinConfig::default();
        let p = [100.0, 500.0, 20.0, 250.0, 0.0, 600.0];
        let s = cfg.static_shape(&p, 12);
        assert!(dist(s.tip(), cfg.static_tip(&p)) < 1e-9);
        let rest = cfg.static_shape(&[0.0; 6], 12);
        assert!(dist(rest.tip(), [0.0, 0.0, 830.0]) < 0.1);
        for pt in rest.sections.iter().flatten() {
            assert!(pt[0].abs() < 1e-9 && pt[1].abs() < 1e-9);
        }
        // Straight: the muscles are parallel lines at d = 37.5 mm from the axis.
        for m in &rest.muscles {
            for pt in m {
                assert!(((pt[0].hypot(pt[1])) - 37.5).abs() < 1e-9);
            }
        }
        // u11 at 90° from +x: on +y.
        assert!((rest.muscles[0][0][1] - 37.5).abs() < 1e-9);
    }

    #[test]
    fn muscle_lines_have_the_spec_muscle_lengths() {
        let cfg = TwinConfig::default();
        let p = [0.0, 450.0, 120.0, 600.0, 0.0, 0.0];
        let s = cfg.static_shape(&p, 400);
        let m = cfg.section_mechanics();
        let rest = Vector3::new(0.0, 0.0, m.l0);
        let q1 = m.equilibrium(rest, &[0.0, 450e3, 120e3]).0;
        let want = m.lengths(&q1);
        for (i, (line, l)) in s.muscles.iter().zip(want).enumerate() {
            let len: f64 = line.windows(2).map(|w| dist(w[0], w[1])).sum();
            assert!(
                (len - l * 1e3).abs() < 0.05,
                "muscle {i}: {len} vs {}",
                l * 1e3
            );
        }
    }
}
