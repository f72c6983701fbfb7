//! A model-based reference controller (no learning): static inverse kinematics through a
//! dynamics model, then a few steps of Jacobian feedback on the position the plant measures.
//!
//! It answers "what does learning buy?" for Table 2 (SPEC §13): the model is typically the LSTM
//! surrogate, the plant the twin (or the surrogate itself). Both are any [`Dynamics`].
//!
//! # The episode map
//!
//! Everything is measured on the same episodes the learners are scored on (SPEC §6, §8): a
//! [`ReachEnv`] episode of H control periods from rest. The reference's "policy" for a pressure
//! vector u ∈ [0, p_max]⁶ is *go to u and hold*: the action
//!
//! ```text
//!   a_t = clip((u − c_{t−1}) / Δu_max, −1, 1),   c_t = clip(c_{t−1} + Δu_max a_t, 0, p_max),  c_0 = 0
//! ```
//!
//! so the commands ramp at the environment's increment limit and then stay at u. The episode map
//! F(u) = x_H is the tip after the H-th step; the error is e = x_H − x*.
//!
//! # Static IK through the model
//!
//! In scaled pressures v = u/p_max ∈ [0, 1]⁶, with the model's map F_m, minimise
//!
//! ```text
//!   C(v) = ½ ‖F_m(p_max v) − x*‖² + ½ μ ‖v − v_ref‖²,   v_ref = (½, …, ½)
//! ```
//!
//! by projected Levenberg–Marquardt: with r = F_m − x*, J_v = p_max ∂F_m/∂u (mm per unit v) on the
//! free set F (variables not at a bound that the gradient pushes against),
//!
//! ```text
//!   (J_vᵀ J_v + (μ + λ) I)_FF δ_F = −(J_vᵀ r + μ (v − v_ref))_F,   v ← clip(v + δ, 0, 1)
//! ```
//!
//! accepting a step that lowers C (λ ← λ/3) and rejecting one that does not (λ ← 4λ). The small
//! Tikhonov term μ picks one of the many solutions of the redundant 6 → 3 map (six pressures for
//! three coordinates) and keeps the normal equations regular; its bias on the position is of order
//! μ/σ_min(J_v)², far below a micrometre for the default μ. Restarts from v_ref and seeded
//! random points; the best is kept.
//!
//! The Jacobian ∂F/∂u is taken by central finite differences on the model, one-sided at a bound:
//!
//! ```text
//!   ∂F/∂u_k ≈ (F(u + h⁺ e_k) − F(u − h⁻ e_k)) / (h⁺ + h⁻),  h± = min(h, distance to the bound)
//! ```
//!
//! (12 model episodes per Jacobian, none on the plant).
//!
//! # Feedback on the plant
//!
//! Run the plant episode with u_0 (the IK solution), measure x_0, and for k = 0 … K−1
//!
//! ```text
//!   u_{k+1} = clip(u_k + β J⁺ (x* − x_k), 0, p_max),   J⁺ = J_Fᵀ (J_F J_Fᵀ + ρ I)⁻¹
//! ```
//!
//! with J the model's Jacobian at u_k restricted to the free set (the columns whose step does not
//! push a pressure against its bound), β the gain and ρ a small damping; then run the plant
//! episode with u_{k+1} and measure x_{k+1}. The reported final error is that of the last plant
//! episode, x_K − x*: K + 1 plant episodes, (K + 1)·H interaction steps.

use std::time::Instant;

use pcm_core::{Dynamics, Position, Pressures, N_MUSCLES};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::{EnvConfig, EnvError, ReachEnv, Task};

/// Settings of the reference controller (see the module docs for the symbols).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReferenceConfig {
    /// K: feedback steps on the plant after the IK episode (default 5).
    pub feedback_steps: usize,
    /// β: gain of the feedback step (default 1).
    pub gain: f64,
    /// ρ: damping of the feedback pseudo-inverse, added to J Jᵀ with J in mm/kPa (so in
    /// mm²/kPa²; default 1e-6).
    pub feedback_damping: f64,
    /// Starts of the IK (the first at v_ref, the rest random; default 4).
    pub ik_restarts: usize,
    /// Levenberg–Marquardt iterations per start (default 40).
    pub ik_iterations: usize,
    /// Stop a start once ‖F_m(u) − x*‖ is below this (mm; default 0.01).
    pub ik_tolerance_mm: f64,
    /// μ: Tikhonov weight towards mid-range pressures, in mm² per unit of v² (default 1e-3).
    pub regularization: f64,
    /// h: finite-difference step of the Jacobian (kPa; default 1).
    pub fd_step_kpa: f64,
    /// Seed of the IK restarts and of the plant episodes' noise.
    pub seed: u64,
}

impl Default for ReferenceConfig {
    fn default() -> Self {
        Self {
            feedback_steps: 5,
            gain: 1.0,
            feedback_damping: 1e-6,
            ik_restarts: 4,
            ik_iterations: 40,
            ik_tolerance_mm: 0.01,
            regularization: 1e-3,
            fd_step_kpa: 1.0,
            seed: 0,
        }
    }
}

impl ReferenceConfig {
    /// Check every field: gain in (0, 2], damping, μ ≥ 0 and finite, h > 0 and finite, at least
    /// one restart and one iteration, tolerance ≥ 0.
    pub fn validate(&self) -> Result<(), EnvError> {
        let bad = |field: &'static str, value: f64, expected: &'static str| {
            Err(EnvError::Config {
                field,
                value: value.to_string(),
                expected,
            })
        };
        if !(self.gain.is_finite() && self.gain > 0.0 && self.gain <= 2.0) {
            return bad("gain", self.gain, "a number in (0, 2]");
        }
        if !(self.feedback_damping.is_finite() && self.feedback_damping >= 0.0) {
            return bad(
                "feedback_damping",
                self.feedback_damping,
                "a finite number ≥ 0",
            );
        }
        if !(self.regularization.is_finite() && self.regularization >= 0.0) {
            return bad("regularization", self.regularization, "a finite number ≥ 0");
        }
        if !(self.fd_step_kpa.is_finite() && self.fd_step_kpa > 0.0) {
            return bad("fd_step_kpa", self.fd_step_kpa, "a finite number > 0 (kPa)");
        }
        if !(self.ik_tolerance_mm.is_finite() && self.ik_tolerance_mm >= 0.0) {
            return bad(
                "ik_tolerance_mm",
                self.ik_tolerance_mm,
                "a finite number ≥ 0 (mm)",
            );
        }
        if self.ik_restarts == 0 {
            return bad("ik_restarts", 0.0, "an integer ≥ 1");
        }
        if self.ik_iterations == 0 {
            return bad("ik_iterations", 0.0, "an integer ≥ 1");
        }
        Ok(())
    }
}

/// One plant episode of the reference controller.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlantEpisode {
    /// 0 for the IK episode, k for the k-th feedback step.
    pub episode: usize,
    /// Plant control steps so far, this episode included.
    pub interaction_steps: usize,
    /// Seconds since the start of [`reference_control`] at the end of this episode.
    pub wall_s: f64,
    /// The held pressures u_k (kPa).
    pub pressures: Pressures,
    /// The measured tip after the last step, x_k (mm).
    pub position: Position,
    /// The episode's return Σ_t r_t (the environment's reward).
    #[serde(rename = "return")]
    pub ret: f64,
    /// x_k − x* (mm).
    pub error_mm: [f64; 3],
    /// max_i |x_k − x*|_i (mm).
    pub max_abs_error_mm: f64,
    /// ‖x_k − x*‖ (mm).
    pub euclidean_error_mm: f64,
}

/// Result of [`reference_control`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReferenceResult {
    /// The target x* (mm).
    pub target: Position,
    /// The IK solution on the model, u_0 (kPa).
    pub ik_pressures: Pressures,
    /// F_m(u_0) − x*: the IK's residual on the model (mm).
    pub ik_model_error_mm: [f64; 3],
    /// Model episodes run (IK and Jacobians; they cost no plant time).
    pub model_episodes: usize,
    /// Every plant episode: the IK one, then one per feedback step.
    pub episodes: Vec<PlantEpisode>,
    /// Plant control steps in all: (K + 1)·H.
    pub interaction_steps: usize,
    /// The last plant episode's x_K − x* (mm).
    pub final_error_mm: [f64; 3],
    /// Its max abs error (mm).
    pub max_abs_error_mm: f64,
    /// Its Euclidean error (mm).
    pub euclidean_error_mm: f64,
    /// Wall time of the whole run (s).
    pub wall_s: f64,
}

/// The "go to u and hold" action from the command `c` (see the module docs).
fn hold_action(u: &Pressures, c: &Pressures, delta_u_max: f64) -> [f64; N_MUSCLES] {
    std::array::from_fn(|k| ((u[k] - c[k]) / delta_u_max).clamp(-1.0, 1.0))
}

/// Run one episode of `env` from rest with the hold program for `u`; the tip after H steps and
/// the episode's return Σ r_t.
fn episode<D: Dynamics>(
    env: &mut ReachEnv<D>,
    u: &Pressures,
    seed: u64,
) -> Result<(Position, f64), EnvError> {
    env.reset(Some(seed), None)?;
    let dmax = env.config().delta_u_max_kpa;
    let mut ret = 0.0;
    for _ in 0..env.config().horizon {
        let a = hold_action(u, &env.command(), dmax);
        ret += env.step(&a)?.reward;
    }
    Ok((env.position(), ret))
}

/// The model side: F_m(u) and its finite-difference Jacobian, counting episodes.
struct Model<M> {
    env: ReachEnv<M>,
    p_max: f64,
    h: f64,
    episodes: usize,
}

impl<M: Dynamics> Model<M> {
    fn eval(&mut self, u: &Pressures) -> Result<Position, EnvError> {
        self.episodes += 1;
        let (x, _) = episode(&mut self.env, u, 0)?;
        if x.iter().all(|v| v.is_finite()) {
            Ok(x)
        } else {
            Err(EnvError::Dynamics(pcm_core::DynamicsError::from_backend(
                NonFinite(*u),
            )))
        }
    }

    /// ∂F/∂u (mm/kPa), column k by central differences, one-sided at a bound.
    fn jacobian(&mut self, u: &Pressures) -> Result<[[f64; N_MUSCLES]; 3], EnvError> {
        let mut j = [[0.0; N_MUSCLES]; 3];
        for k in 0..N_MUSCLES {
            let up = (u[k] + self.h).min(self.p_max);
            let dn = (u[k] - self.h).max(0.0);
            let (mut a, mut b) = (*u, *u);
            a[k] = up;
            b[k] = dn;
            let (fa, fb) = (self.eval(&a)?, self.eval(&b)?);
            for i in 0..3 {
                j[i][k] = (fa[i] - fb[i]) / (up - dn);
            }
        }
        Ok(j)
    }
}

/// The model returned a non-finite position for these pressures.
#[derive(Debug, thiserror::Error)]
#[error("the model returned a non-finite position for pressures {0:?} kPa")]
struct NonFinite(Pressures);

/// The static map's Jacobian ∂x_H/∂u (mm/kPa) of `model` at `u` under the hold program of
/// `env_cfg`, by the module's finite differences with step `h_kpa`; also returns F(u).
pub fn episode_jacobian<M: Dynamics>(
    model: M,
    env_cfg: EnvConfig,
    u: &Pressures,
    h_kpa: f64,
) -> Result<(Position, [[f64; N_MUSCLES]; 3]), EnvError> {
    let p_max = model.p_max();
    let mut m = Model {
        env: ReachEnv::new(model, env_cfg, Task::new([0.0, 0.0, 0.0]))?,
        p_max,
        h: h_kpa,
        episodes: 0,
    };
    let x = m.eval(u)?;
    Ok((x, m.jacobian(u)?))
}

/// Solve A x = b (n ≤ 6) by Gaussian elimination with partial pivoting; `None` when singular.
fn solve(mut a: Vec<Vec<f64>>, mut b: Vec<f64>) -> Option<Vec<f64>> {
    let n = b.len();
    for c in 0..n {
        let p = (c..n).max_by(|&i, &j| a[i][c].abs().total_cmp(&a[j][c].abs()))?;
        if a[p][c].abs() < 1e-300 || !a[p][c].is_finite() {
            return None;
        }
        a.swap(c, p);
        b.swap(c, p);
        let (top, rest) = a.split_at_mut(c + 1);
        let pivot = &top[c];
        for (i, row) in rest.iter_mut().enumerate() {
            let f = row[c] / pivot[c];
            for (x, p) in row[c..].iter_mut().zip(&pivot[c..]) {
                *x -= f * p;
            }
            b[c + 1 + i] -= f * b[c];
        }
    }
    let mut x = vec![0.0; n];
    for r in (0..n).rev() {
        let s: f64 = (r + 1..n).map(|k| a[r][k] * x[k]).sum();
        x[r] = (b[r] - s) / a[r][r];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

fn sub3(a: &Position, b: &Position) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn norm3(e: &[f64; 3]) -> f64 {
    (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt()
}

fn max_abs3(e: &[f64; 3]) -> f64 {
    e.iter().fold(0.0, |m: f64, v| m.max(v.abs()))
}

/// Projected Levenberg–Marquardt from `v0` (scaled pressures); returns (u, F_m(u)).
fn ik_from<M: Dynamics>(
    m: &mut Model<M>,
    target: &Position,
    v0: [f64; N_MUSCLES],
    cfg: &ReferenceConfig,
) -> Result<(Pressures, Position), EnvError> {
    let p_max = m.p_max;
    let mu = cfg.regularization;
    let cost = |x: &Position, v: &[f64; N_MUSCLES]| {
        let r = sub3(x, target);
        0.5 * (r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
            + 0.5 * mu * v.iter().map(|vk| (vk - 0.5) * (vk - 0.5)).sum::<f64>()
    };
    let mut v = v0;
    let to_u = |v: &[f64; N_MUSCLES]| -> Pressures { std::array::from_fn(|k| v[k] * p_max) };
    let mut x = m.eval(&to_u(&v))?;
    let mut c = cost(&x, &v);
    let mut lambda = 1e-2;
    for _ in 0..cfg.ik_iterations {
        let r = sub3(&x, target);
        if norm3(&r) < cfg.ik_tolerance_mm {
            break;
        }
        let ju = m.jacobian(&to_u(&v))?;
        // J_v = p_max J_u; gradient g = J_vᵀ r + μ (v − v_ref).
        let jv: [[f64; N_MUSCLES]; 3] =
            std::array::from_fn(|i| std::array::from_fn(|k| ju[i][k] * p_max));
        let g: [f64; N_MUSCLES] = std::array::from_fn(|k| {
            (0..3).map(|i| jv[i][k] * r[i]).sum::<f64>() + mu * (v[k] - 0.5)
        });
        // Free set: not at a bound the descent direction −g pushes against.
        let free: Vec<usize> = (0..N_MUSCLES)
            .filter(|&k| !((v[k] <= 0.0 && g[k] > 0.0) || (v[k] >= 1.0 && g[k] < 0.0)))
            .collect();
        if free.is_empty() {
            break;
        }
        let mut accepted = false;
        for _ in 0..8 {
            let a: Vec<Vec<f64>> = free
                .iter()
                .map(|&p| {
                    free.iter()
                        .map(|&q| {
                            let jtj: f64 = (0..3).map(|i| jv[i][p] * jv[i][q]).sum();
                            jtj + if p == q { mu + lambda } else { 0.0 }
                        })
                        .collect()
                })
                .collect();
            let b: Vec<f64> = free.iter().map(|&p| -g[p]).collect();
            let Some(d) = solve(a, b) else {
                lambda *= 4.0;
                continue;
            };
            let mut vn = v;
            for (&k, dk) in free.iter().zip(&d) {
                vn[k] = (v[k] + dk).clamp(0.0, 1.0);
            }
            let xn = m.eval(&to_u(&vn))?;
            let cn = cost(&xn, &vn);
            if cn < c {
                v = vn;
                x = xn;
                c = cn;
                lambda = (lambda / 3.0).max(1e-9);
                accepted = true;
                break;
            }
            lambda *= 4.0;
        }
        if !accepted {
            break;
        }
    }
    Ok((to_u(&v), x))
}

/// The damped pseudo-inverse step δu = β J_Fᵀ (J_F J_Fᵀ + ρ I)⁻¹ e on the free columns of `j`
/// (mm/kPa) at `u`: a column is dropped when its step would push a pressure already at a bound
/// further out, and the step is recomputed without it.
fn feedback_step(
    j: &[[f64; N_MUSCLES]; 3],
    u: &Pressures,
    e: &[f64; 3],
    p_max: f64,
    cfg: &ReferenceConfig,
) -> Pressures {
    let mut free = [true; N_MUSCLES];
    let mut du = [0.0; N_MUSCLES];
    for _ in 0..=N_MUSCLES {
        // A = J_F J_Fᵀ + ρ I (3 × 3), y = A⁻¹ e, δu_F = β J_Fᵀ y.
        let a: Vec<Vec<f64>> = (0..3)
            .map(|i| {
                (0..3)
                    .map(|l| {
                        let s: f64 = (0..N_MUSCLES)
                            .filter(|&k| free[k])
                            .map(|k| j[i][k] * j[l][k])
                            .sum();
                        s + if i == l { cfg.feedback_damping } else { 0.0 }
                    })
                    .collect()
            })
            .collect();
        let Some(y) = solve(a, e.to_vec()) else {
            return [0.0; N_MUSCLES];
        };
        du = std::array::from_fn(|k| {
            if free[k] {
                cfg.gain * (0..3).map(|i| j[i][k] * y[i]).sum::<f64>()
            } else {
                0.0
            }
        });
        let mut changed = false;
        for k in 0..N_MUSCLES {
            if free[k] && ((u[k] <= 0.0 && du[k] < 0.0) || (u[k] >= p_max && du[k] > 0.0)) {
                free[k] = false;
                changed = true;
            }
        }
        if !changed || !free.iter().any(|&f| f) {
            break;
        }
    }
    du
}

/// Seed of plant episode `k` (a SplitMix64 step of the base seed).
fn plant_seed(seed: u64, k: usize) -> u64 {
    let mut z = seed.wrapping_add(0x9E37_79B9_7F4A_7C15u64.wrapping_mul(k as u64 + 1));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Run the reference controller (see the module docs): static IK of `target` through `model`,
/// then `cfg.feedback_steps` Jacobian feedback steps on `plant`'s measured position, every
/// episode an `env_cfg` episode from rest. `model` and `plant` must share p_max.
///
/// Errors: an invalid `cfg` or `env_cfg`, a non-finite target, a p_max mismatch, or a dynamics
/// failure (including a model that returns a non-finite position).
pub fn reference_control<M: Dynamics, P: Dynamics>(
    model: M,
    plant: P,
    env_cfg: EnvConfig,
    target: Position,
    cfg: &ReferenceConfig,
) -> Result<ReferenceResult, EnvError> {
    let start = Instant::now();
    cfg.validate()?;
    env_cfg.validate()?;
    if !target.iter().all(|v| v.is_finite()) {
        return Err(EnvError::NonFiniteTarget(target));
    }
    let p_max = model.p_max();
    if plant.p_max() != p_max {
        return Err(EnvError::Config {
            field: "p_max",
            value: format!("{} (plant) vs {p_max} (model)", plant.p_max()),
            expected: "the same pressure limit for model and plant",
        });
    }
    let task = Task::new(target);
    let mut m = Model {
        env: ReachEnv::new(model, env_cfg, task)?,
        p_max,
        h: cfg.fd_step_kpa,
        episodes: 0,
    };
    let mut plant = ReachEnv::new(plant, env_cfg, task)?;

    // Static IK through the model, with restarts.
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut best: Option<(Pressures, Position)> = None;
    for s in 0..cfg.ik_restarts {
        let v0: [f64; N_MUSCLES] = if s == 0 {
            [0.5; N_MUSCLES]
        } else {
            std::array::from_fn(|_| rng.gen_range(0.0..1.0))
        };
        let (u, x) = ik_from(&mut m, &target, v0, cfg)?;
        let better = best
            .as_ref()
            .is_none_or(|(_, bx)| norm3(&sub3(&x, &target)) < norm3(&sub3(bx, &target)));
        if better {
            best = Some((u, x));
        }
        if norm3(&sub3(&x, &target)) < cfg.ik_tolerance_mm {
            break;
        }
    }
    let (ik_u, ik_x) = best.expect("at least one restart (validated)");

    // Plant episodes: u_0, then K feedback steps.
    let h = env_cfg.horizon;
    let mut episodes = Vec::with_capacity(cfg.feedback_steps + 1);
    let mut u = ik_u;
    for k in 0..=cfg.feedback_steps {
        let (x, ret) = episode(&mut plant, &u, plant_seed(cfg.seed, k))?;
        let e = sub3(&x, &target);
        episodes.push(PlantEpisode {
            episode: k,
            interaction_steps: (k + 1) * h,
            wall_s: start.elapsed().as_secs_f64(),
            pressures: u,
            position: x,
            ret,
            error_mm: e,
            max_abs_error_mm: max_abs3(&e),
            euclidean_error_mm: norm3(&e),
        });
        if k == cfg.feedback_steps {
            break;
        }
        let j = m.jacobian(&u)?;
        let minus_e = [-e[0], -e[1], -e[2]];
        let du = feedback_step(&j, &u, &minus_e, p_max, cfg);
        u = std::array::from_fn(|i| (u[i] + du[i]).clamp(0.0, p_max));
    }
    let last = episodes.last().expect("K + 1 ≥ 1 episodes").clone();
    Ok(ReferenceResult {
        target,
        ik_pressures: ik_u,
        ik_model_error_mm: sub3(&ik_x, &target),
        model_episodes: m.episodes,
        interaction_steps: last.interaction_steps,
        final_error_mm: last.error_mm,
        max_abs_error_mm: last.max_abs_error_mm,
        euclidean_error_mm: last.euclidean_error_mm,
        episodes,
        wall_s: start.elapsed().as_secs_f64(),
    })
}

impl ReferenceResult {
    /// True when every held pressure of every plant episode lies in [0, `p_max`].
    pub fn pressures_within(&self, p_max: f64) -> bool {
        self.episodes
            .iter()
            .flat_map(|e| e.pressures)
            .chain(self.ik_pressures)
            .all(|u| (0.0..=p_max).contains(&u))
    }
}

#[cfg(test)]
// Index loops over the small fixed matrices read like the equations they check.
#[allow(clippy::needless_range_loop)]
mod tests {
    use super::*;
    use crate::{PAPER_TASK_1, PAPER_TASK_2};
    use pcm_core::DynamicsError;
    use pcm_twin::{Twin, TwinConfig};

    /// x = b + A (c − ...) with a first-order lag: a smooth, exactly known linear plant.
    #[derive(Debug, Clone)]
    struct Linear {
        a: [[f64; N_MUSCLES]; 3],
        b: Position,
        lag: f64,
        c: Pressures,
    }

    impl Linear {
        fn new() -> Self {
            let a = [
                [0.10, -0.05, -0.05, 0.20, -0.10, -0.10],
                [0.00, 0.08, -0.08, 0.00, 0.17, -0.17],
                [-0.05, -0.05, -0.05, -0.06, -0.06, -0.06],
            ];
            Self {
                a,
                b: [0.0, 0.0, 830.0],
                lag: 0.5,
                c: [0.0; N_MUSCLES],
            }
        }
        fn x(&self) -> Position {
            std::array::from_fn(|i| {
                self.b[i]
                    + (0..N_MUSCLES)
                        .map(|k| self.a[i][k] * self.c[k])
                        .sum::<f64>()
            })
        }
    }

    impl Dynamics for Linear {
        fn dt(&self) -> f64 {
            0.1
        }
        fn p_max(&self) -> f64 {
            600.0
        }
        fn reset(&mut self, p: &Pressures, _seed: u64) -> Result<Position, DynamicsError> {
            self.c = *p;
            Ok(self.x())
        }
        fn step(&mut self, cmd: &Pressures) -> Result<Position, DynamicsError> {
            for k in 0..N_MUSCLES {
                self.c[k] += self.lag * (cmd[k] - self.c[k]);
            }
            Ok(self.x())
        }
    }

    /// The episode map of a linear lagged plant is linear: its FD Jacobian must equal the exact
    /// one, A·g with g the lag's settled fraction after the ramp (computed here independently).
    #[test]
    fn jacobian_of_a_linear_plant_is_exact() {
        let lin = Linear::new();
        let cfg = EnvConfig::default();
        let u = [100.0, 250.0, 50.0, 300.0, 150.0, 80.0];
        let (x, j) = episode_jacobian(lin.clone(), cfg, &u, 1.0).unwrap();
        // Exact: run the ramp on one muscle's state alone with and without a unit change.
        let settle = |uk: f64| {
            let (mut c, mut s) = (0.0f64, 0.0f64);
            for _ in 0..cfg.horizon {
                c = (c + (uk - c).clamp(-100.0, 100.0)).clamp(0.0, 600.0);
                s += lin.lag * (c - s);
            }
            s
        };
        for k in 0..N_MUSCLES {
            let g = settle(u[k] + 1.0) - settle(u[k] - 1.0);
            for i in 0..3 {
                let exact = lin.a[i][k] * g / 2.0;
                assert!(
                    (j[i][k] - exact).abs() < 1e-9,
                    "J[{i}][{k}] = {} vs {exact}",
                    j[i][k]
                );
            }
        }
        let xs: Position = std::array::from_fn(|i| {
            lin.b[i]
                + (0..N_MUSCLES)
                    .map(|k| lin.a[i][k] * settle(u[k]))
                    .sum::<f64>()
        });
        for i in 0..3 {
            assert!((x[i] - xs[i]).abs() < 1e-9);
        }
    }

    /// On the twin, the episode map's FD Jacobian agrees with the analytic quasi-static Jacobian
    /// of the twin (settled after 10 periods, hysteresis a constant offset) to within a few %.
    #[test]
    fn jacobian_on_the_twin_matches_the_static_jacobian() {
        let tc = TwinConfig {
            noise_mm: 0.0,
            ..TwinConfig::default()
        };
        let u = [200.0, 120.0, 60.0, 250.0, 100.0, 180.0];
        let (_, j) = episode_jacobian(
            Twin::new(tc.clone()).unwrap(),
            EnvConfig::default(),
            &u,
            1.0,
        )
        .unwrap();
        let (_, js) = tc.static_tip_jacobian(&u);
        let scale = js.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
        for i in 0..3 {
            for k in 0..N_MUSCLES {
                assert!(
                    (j[i][k] - js[i][k]).abs() < 0.1 * scale,
                    "J[{i}][{k}] = {} vs static {} (scale {scale})",
                    j[i][k],
                    js[i][k]
                );
            }
        }
    }

    #[test]
    fn exact_model_of_a_linear_plant_reaches_the_target() {
        let target = [10.0, -20.0, 780.0];
        let r = reference_control(
            Linear::new(),
            Linear::new(),
            EnvConfig::default(),
            target,
            &ReferenceConfig::default(),
        )
        .unwrap();
        assert!(r.euclidean_error_mm < 0.05, "{r:?}");
        assert_eq!(r.episodes.len(), 6);
        assert_eq!(r.interaction_steps, 60);
    }

    /// Feedback corrects a model that is wrong: the plant's gains are 20 % off the model's.
    #[test]
    fn feedback_corrects_a_wrong_model() {
        let target = [10.0, -20.0, 780.0];
        let mut plant = Linear::new();
        for row in &mut plant.a {
            for v in row.iter_mut() {
                *v *= 1.2;
            }
        }
        let r = reference_control(
            Linear::new(),
            plant,
            EnvConfig::default(),
            target,
            &ReferenceConfig::default(),
        )
        .unwrap();
        let first = &r.episodes[0];
        assert!(
            first.euclidean_error_mm > 1.0,
            "the wrong model should miss at first: {first:?}"
        );
        assert!(
            r.euclidean_error_mm < 0.05 * first.euclidean_error_mm,
            "{r:?}"
        );
    }

    #[test]
    fn twin_as_model_and_noise_free_plant_reaches_task_1_within_1mm() {
        let tc = TwinConfig {
            noise_mm: 0.0,
            ..TwinConfig::default()
        };
        let r = reference_control(
            Twin::new(tc.clone()).unwrap(),
            Twin::new(tc).unwrap(),
            EnvConfig::default(),
            PAPER_TASK_1.target,
            &ReferenceConfig::default(),
        )
        .unwrap();
        assert!(r.euclidean_error_mm < 1.0, "{r:?}");
        assert!(r.pressures_within(600.0));
    }

    /// The default (noisy) twin as plant: the measured error includes the camera noise
    /// (σ = 0.5 mm per axis), so the bound is looser.
    #[test]
    fn noise_free_model_and_noisy_plant_on_both_paper_tasks() {
        let model = TwinConfig {
            noise_mm: 0.0,
            ..TwinConfig::default()
        };
        for task in [PAPER_TASK_1, PAPER_TASK_2] {
            let r = reference_control(
                Twin::new(model.clone()).unwrap(),
                Twin::default(),
                EnvConfig::default(),
                task.target,
                &ReferenceConfig::default(),
            )
            .unwrap();
            assert!(r.max_abs_error_mm < 2.5, "{task:?}: {r:?}");
        }
    }

    /// The reference's plant episode is the environment's episode: replaying its held pressures
    /// as actions in a fresh [`ReachEnv`] with the same seed gives the same final position.
    #[test]
    fn plant_episode_is_an_environment_episode() {
        let r = reference_control(
            Twin::default(),
            Twin::default(),
            EnvConfig::default(),
            PAPER_TASK_2.target,
            &ReferenceConfig {
                feedback_steps: 1,
                ..ReferenceConfig::default()
            },
        )
        .unwrap();
        let last = r.episodes.last().unwrap();
        let mut env = ReachEnv::new(Twin::default(), EnvConfig::default(), PAPER_TASK_2).unwrap();
        env.reset(Some(plant_seed(0, 1)), None).unwrap();
        let mut info = None;
        for _ in 0..10 {
            let a = hold_action(&last.pressures, &env.command(), 100.0);
            info = Some(env.step(&a).unwrap().info);
        }
        assert_eq!(info.unwrap().position, last.position);
    }

    #[test]
    fn bad_inputs_are_errors_not_panics() {
        let ok = ReferenceConfig::default();
        let lin = Linear::new;
        let e = EnvConfig::default();
        assert!(reference_control(lin(), lin(), e, [f64::NAN, 0.0, 800.0], &ok).is_err());
        for bad in [
            ReferenceConfig { gain: 0.0, ..ok },
            ReferenceConfig {
                gain: f64::NAN,
                ..ok
            },
            ReferenceConfig {
                fd_step_kpa: 0.0,
                ..ok
            },
            ReferenceConfig {
                regularization: -1.0,
                ..ok
            },
            ReferenceConfig {
                ik_restarts: 0,
                ..ok
            },
            ReferenceConfig {
                ik_iterations: 0,
                ..ok
            },
            ReferenceConfig {
                feedback_damping: f64::INFINITY,
                ..ok
            },
        ] {
            assert!(
                reference_control(lin(), lin(), e, [0.0, 0.0, 800.0], &bad).is_err(),
                "{bad:?}"
            );
        }
        let e0 = EnvConfig { horizon: 0, ..e };
        assert!(reference_control(lin(), lin(), e0, [0.0, 0.0, 800.0], &ok).is_err());
        // An unreachable target is no error: the controller returns its best effort.
        let r = reference_control(lin(), lin(), e, [500.0, 0.0, 300.0], &ok).unwrap();
        assert!(r.euclidean_error_mm.is_finite() && r.euclidean_error_mm > 10.0);
        assert!(r.pressures_within(600.0));
    }
}
