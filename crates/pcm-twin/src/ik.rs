//! Static inverse kinematics over the six pressures, bounded to [0, p_max], and the
//! reachability test for targets.
//!
//! Minimises ½‖tip(P) − x*‖² over the scaled pressures x = P/p_max ∈ [0, 1]⁶ with a projected
//! Levenberg–Marquardt iteration on the quasi-static tip ([`TwinConfig::static_tip_jacobian`]):
//!
//! ```text
//!   (J_Fᵀ J_F + λ I) δ_F = −J_Fᵀ r,   x ← clamp(x + δ, 0, 1)
//! ```
//!
//! where F are the free variables (those not at a bound that the gradient Jᵀr pushes against).
//! λ shrinks ×1/3 after an accepted step and grows ×4 after a rejected one. Restarts from seeded
//! random pressures; the best solution is returned. The arm is redundant (six pressures for three
//! coordinates), so the solution is one of many.

use crate::TwinConfig;
use nalgebra::{SMatrix, SVector};
use pcm_core::{Position, Pressures, N_MUSCLES};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Distance (mm) within which a target counts as statically reachable.
pub const REACH_TOLERANCE_MM: f64 = 0.5;

/// Options of [`solve_ik`].
#[derive(Debug, Clone, PartialEq)]
pub struct IkOptions {
    /// Number of starts (the first is the mid-range pressure vector, the rest random).
    pub restarts: usize,
    /// Levenberg–Marquardt iterations per start.
    pub max_iterations: usize,
    /// Stop as soon as the error is below this (mm).
    pub tolerance_mm: f64,
    /// Seed of the random starts.
    pub seed: u64,
}

impl Default for IkOptions {
    fn default() -> Self {
        Self {
            restarts: 8,
            max_iterations: 60,
            tolerance_mm: 0.01,
            seed: 0,
        }
    }
}

/// Result of [`solve_ik`].
#[derive(Debug, Clone, PartialEq)]
pub struct IkSolution {
    /// The pressures found (kPa), within [0, p_max].
    pub pressures: Pressures,
    /// The quasi-static tip at those pressures (mm).
    pub position: Position,
    /// ‖position − target‖ (mm).
    pub error_mm: f64,
}

fn distance(a: &Position, b: &Position) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt()
}

/// Bounded static inverse kinematics of the twin; see the module docs.
pub fn solve_ik(cfg: &TwinConfig, target: &Position, opts: &IkOptions) -> IkSolution {
    let p_max = cfg.p_max_kpa;
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let mut best: Option<IkSolution> = None;
    for start in 0..opts.restarts.max(1) {
        let x0: [f64; N_MUSCLES] = if start == 0 {
            [0.5; N_MUSCLES]
        } else {
            std::array::from_fn(|_| rng.gen_range(0.0..1.0))
        };
        let sol = levenberg_marquardt(cfg, target, x0, opts);
        if best.as_ref().is_none_or(|b| sol.error_mm < b.error_mm) {
            best = Some(sol);
        }
        if best
            .as_ref()
            .is_some_and(|b| b.error_mm <= opts.tolerance_mm)
        {
            break;
        }
    }
    let mut best = best.expect("at least one start");
    best.pressures = best.pressures.map(|p| p.clamp(0.0, p_max));
    best
}

fn levenberg_marquardt(
    cfg: &TwinConfig,
    target: &Position,
    mut x: [f64; N_MUSCLES],
    opts: &IkOptions,
) -> IkSolution {
    let p_max = cfg.p_max_kpa;
    let pressures = |x: &[f64; N_MUSCLES]| x.map(|v| v * p_max);
    let (mut tip, mut jac) = cfg.static_tip_jacobian(&pressures(&x));
    let mut err = distance(&tip, target);
    let mut lambda = 1e-3;
    for _ in 0..opts.max_iterations {
        if err <= opts.tolerance_mm {
            break;
        }
        let r = SVector::<f64, 3>::from_fn(|i, _| tip[i] - target[i]);
        let j = SMatrix::<f64, 3, N_MUSCLES>::from_fn(|i, k| jac[i][k] * p_max);
        let grad = j.transpose() * r;
        let free: [bool; N_MUSCLES] = std::array::from_fn(|k| {
            !((x[k] <= 0.0 && grad[k] > 0.0) || (x[k] >= 1.0 && grad[k] < 0.0))
        });
        let jtj = j.transpose() * j;
        let mut accepted = false;
        while lambda < 1e12 {
            let mut a = jtj;
            let mut b = -grad;
            for k in 0..N_MUSCLES {
                if free[k] {
                    a[(k, k)] += lambda * (1.0 + jtj[(k, k)]);
                } else {
                    a.row_mut(k).fill(0.0);
                    a.column_mut(k).fill(0.0);
                    a[(k, k)] = 1.0;
                    b[k] = 0.0;
                }
            }
            let Some(delta) = a.cholesky().map(|c| c.solve(&b)) else {
                lambda *= 4.0;
                continue;
            };
            let x_new: [f64; N_MUSCLES] =
                std::array::from_fn(|k| (x[k] + delta[k]).clamp(0.0, 1.0));
            let (tip_new, jac_new) = cfg.static_tip_jacobian(&pressures(&x_new));
            let err_new = distance(&tip_new, target);
            if err_new.is_finite() && err_new < err {
                x = x_new;
                tip = tip_new;
                jac = jac_new;
                err = err_new;
                lambda = (lambda / 3.0).max(1e-12);
                accepted = true;
                break;
            }
            lambda *= 4.0;
        }
        if !accepted {
            break;
        }
    }
    IkSolution {
        pressures: pressures(&x),
        position: tip,
        error_mm: err,
    }
}

/// The statically reachable point nearest to `target` (mm), as far as the bounded inverse
/// kinematics finds it: the IK minimises ‖tip(p) − x*‖ over p ∈ [0, p_max]⁶, so its
/// solution's `position` is that point and `error_mm` its distance (0 up to `tol_mm / 2` for a
/// reachable target: the search stops there).
pub fn nearest_reachable(cfg: &TwinConfig, target: &Position, tol_mm: f64) -> IkSolution {
    let opts = IkOptions {
        tolerance_mm: 0.5 * tol_mm,
        ..IkOptions::default()
    };
    solve_ik(cfg, target, &opts)
}

/// Whether `target` (mm) is statically reachable: the inverse kinematics gets within `tol_mm`.
pub fn is_reachable(cfg: &TwinConfig, target: &Position, tol_mm: f64) -> bool {
    nearest_reachable(cfg, target, tol_mm).error_mm <= tol_mm
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jacobian_of_the_static_tip_matches_central_differences() {
        let cfg = TwinConfig::default();
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for _ in 0..20 {
            let p: Pressures = std::array::from_fn(|_| rng.gen_range(20.0..580.0));
            let (_, j) = cfg.static_tip_jacobian(&p);
            let h = 1e-3;
            for k in 0..N_MUSCLES {
                let mut a = p;
                let mut b = p;
                a[k] += h;
                b[k] -= h;
                let ta = cfg.static_tip(&a);
                let tb = cfg.static_tip(&b);
                for row in 0..3 {
                    let fd = (ta[row] - tb[row]) / (2.0 * h);
                    assert!(
                        (fd - j[row][k]).abs() < 1e-5 * (1.0 + fd.abs()),
                        "∂tip{row}/∂P{k}: {} vs {fd}",
                        j[row][k]
                    );
                }
            }
        }
    }

    #[test]
    fn paper_targets_are_reached_within_half_a_millimetre() {
        let cfg = TwinConfig::default();
        for target in [
            [0.0, 80.0, 740.0],
            [22.0, -166.0, 736.0],
            [40.0, 80.0, 740.0],
        ] {
            let sol = solve_ik(&cfg, &target, &IkOptions::default());
            assert!(sol.error_mm <= 0.5, "{target:?}: {sol:?}");
            assert!(sol
                .pressures
                .iter()
                .all(|p| (0.0..=cfg.p_max_kpa).contains(p)));
            let check = cfg.static_tip(&sol.pressures);
            assert!(distance(&check, &target) <= 0.5);
            assert!(is_reachable(&cfg, &target, REACH_TOLERANCE_MM));
        }
    }

    #[test]
    fn far_targets_are_unreachable() {
        let cfg = TwinConfig::default();
        for target in [[0.0, 0.0, 900.0], [400.0, 0.0, 700.0], [0.0, 0.0, 500.0]] {
            assert!(
                !is_reachable(&cfg, &target, REACH_TOLERANCE_MM),
                "{target:?}"
            );
        }
    }
}
