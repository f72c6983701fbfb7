//! The deterministic policy, its sin squashing, the saturating cost and the moment-matched
//! multi-step rollout J(θ) with its exact gradient.
//!
//! State z = (x − x*) / s (tip position relative to the target, scaled by s =
//! `state_scale_mm`), control v = u / p_max ∈ \[0, 1\]⁶ (the set-point pressures); the propagated
//! state is s = (z, v_prev), the position and the previous control, and the GP maps
//! (z, v_prev, v) to Δz:
//!
//! - policy: ũ = W z + b (W: 6 × 3, b: 6), v = (1 + sin ũ) / 2;
//! - squashing moments for ũ ~ N(μ, Σ): E\[sin ũ_i\] = e^(−Σ_ii/2) sin μ_i,
//!   E\[sin ũ_i sin ũ_j\] = ½ (e^(−(Σ_ii+Σ_jj−2Σ_ij)/2) cos(μ_i − μ_j) − e^(−(Σ_ii+Σ_jj+2Σ_ij)/2)
//!   cos(μ_i + μ_j)), and (Stein's lemma) Cov\[z, sin ũ_i\] = Cov\[z, ũ_i\] e^(−Σ_ii/2) cos μ_i;
//! - the joint (z, v_prev, v) is taken Gaussian with those moments, the GP predicts Δ = z' − z
//!   ([`crate::mm::predict`]), z' ~ N(m + M, S + S_Δ + C + Cᵀ), C = Cov\[z, Δ\], and v becomes the
//!   next v_prev ([`step_moments`]);
//! - saturating cost c(z) = 1 − exp(−‖z‖² / (2 w²)) with expectation under N(m, S)
//!   E\[c\] = 1 − w³ |w² I + S|^(−½) exp(−½ mᵀ (w² I + S)⁻¹ m) (3 state dimensions);
//! - J(θ) = Σ_{t=1..H} E\[c(z_t)\] from z_0 ~ N(m_0, S_0).

use serde::{Deserialize, Serialize};

use crate::error::PilcoError;
use crate::gp::GpModel;
use crate::linalg::{chol_det, chol_solve, cholesky, dot};
use crate::mm;
use crate::scalar::{Dual, Scalar};

/// Position-state dimension: the tip position relative to the target (x, y, z); the GP
/// outputs are its differences.
pub const STATE_DIM: usize = 3;
/// Control dimension: the six set-point pressures.
pub const CONTROL_DIM: usize = 6;
/// Dimension of the propagated state s = (z, v_prev): position and the previous control.
pub const AUG_DIM: usize = STATE_DIM + CONTROL_DIM;
/// GP input dimension D: (z, v_prev, v).
pub const INPUT_DIM: usize = AUG_DIM + CONTROL_DIM;
/// Number of policy parameters: W (6 × 3, row-major) then b (6).
pub const N_PARAMS: usize = CONTROL_DIM * STATE_DIM + CONTROL_DIM;

/// Jitter added to the state covariance after every step (numerical floor, scaled units²).
pub const STATE_JITTER: f64 = 1e-10;

/// The linear policy with sin squashing: v = (1 + sin(W z + b)) / 2 ∈ \[0, 1\]⁶.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LinearPolicy {
    /// θ: W row-major (6 × 3), then b (6).
    pub params: Vec<f64>,
}

impl LinearPolicy {
    /// A policy from its [`N_PARAMS`] parameters.
    pub fn new(params: Vec<f64>) -> Result<Self, PilcoError> {
        if params.len() != N_PARAMS || params.iter().any(|p| !p.is_finite()) {
            return Err(PilcoError::Data(format!(
                "policy needs {N_PARAMS} finite parameters, got {}",
                params.len()
            )));
        }
        Ok(Self { params })
    }

    /// The control v for a known state z.
    pub fn control(&self, z: &[f64; STATE_DIM]) -> [f64; CONTROL_DIM] {
        let mut v = [0.0; CONTROL_DIM];
        for (i, vi) in v.iter_mut().enumerate() {
            let mut u = self.params[CONTROL_DIM * STATE_DIM + i];
            for k in 0..STATE_DIM {
                u += self.params[i * STATE_DIM + k] * z[k];
            }
            *vi = 0.5 * (1.0 + u.sin());
        }
        v
    }
}

/// Moments of v = (1 + sin ũ)/2 for ũ ~ N(`mu`, `sigma`) (n × n): E\[v\] (n), Cov\[v\] (n × n) and
/// the per-component factors ½ e^(−Σ_ii/2) cos μ_i with Cov\[y, v_i\] = Cov\[y, ũ_i\] · factor_i for
/// any y jointly Gaussian with ũ.
pub fn squash_moments<T: Scalar>(mu: &[T], sigma: &[T]) -> (Vec<T>, Vec<T>, Vec<T>) {
    let n = mu.len();
    let mut mean = Vec::with_capacity(n);
    let mut es = Vec::with_capacity(n);
    let mut fac = Vec::with_capacity(n);
    for i in 0..n {
        let damp = (sigma[i * n + i] * -0.5).exp();
        let s = damp * mu[i].sin();
        es.push(s);
        mean.push((s + 1.0) * 0.5);
        fac.push(damp * mu[i].cos() * 0.5);
    }
    let mut cov = vec![T::cst(0.0); n * n];
    for i in 0..n {
        for j in 0..=i {
            let sii = sigma[i * n + i] + sigma[j * n + j];
            let sij = sigma[i * n + j] * 2.0;
            let e_minus = ((sii - sij) * -0.5).exp() * (mu[i] - mu[j]).cos();
            let e_plus = ((sii + sij) * -0.5).exp() * (mu[i] + mu[j]).cos();
            let ess = (e_minus - e_plus) * 0.5;
            let c = (ess - es[i] * es[j]) * 0.25;
            cov[i * n + j] = c;
            cov[j * n + i] = c;
        }
    }
    (mean, cov, fac)
}

/// E\[1 − exp(−‖z‖²/(2w²))\] for z ~ N(`m`, `s`) (3 and 3 × 3):
/// 1 − w³ |w² I + S|^(−½) exp(−½ mᵀ (w² I + S)⁻¹ m).
pub fn expected_saturating_cost<T: Scalar>(m: &[T], s: &[T], width: f64) -> Result<T, PilcoError> {
    let d = m.len();
    let w2 = width * width;
    let mut a = s.to_vec();
    for k in 0..d {
        a[k * d + k] = a[k * d + k] + w2;
    }
    let l = cholesky(&a, d, "w²I + S")?;
    let q = dot(m, &chol_solve(&l, d, m));
    let det = chol_det(&l, d);
    Ok(T::cst(1.0) - (q * -0.5).exp() * width.powi(d as i32) / det.sqrt())
}

/// One moment-matched step of the closed loop: from s = (z, v_prev) ~ N(m, S) (AUG_DIM and
/// AUG_DIM², z scaled) to the distribution of s' = (z + Δ, v) under the policy `theta` and the
/// model (which maps (z, v_prev, v) to Δ):
/// Cov\[z'\] = S_zz + S_Δ + C_zΔ + C_zΔᵀ, Cov\[z', v\] = Cov\[z, v\] + Cov\[Δ, v\], Cov\[v\] from the
/// squashing.
pub fn step_moments<T: Scalar>(
    model: &GpModel,
    theta: &[T],
    m: &[T],
    s: &[T],
) -> Result<(Vec<T>, Vec<T>), PilcoError> {
    const SD: usize = STATE_DIM;
    const AD: usize = AUG_DIM;
    const CD: usize = CONTROL_DIM;
    const D: usize = INPUT_DIM;
    // ũ = W z + b: mean, covariance W S_zz Wᵀ, Cov[s, ũ] = S_{s,z} Wᵀ.
    let wm = &theta[..CD * SD];
    let mut mu = vec![T::cst(0.0); CD];
    let mut swt = [T::cst(0.0); AD * CD]; // S_{s,z} Wᵀ, AD × CD
    for i in 0..CD {
        let mut u = theta[CD * SD + i];
        for k in 0..SD {
            u += wm[i * SD + k] * m[k];
        }
        mu[i] = u;
        for r in 0..AD {
            let mut v = T::cst(0.0);
            for k in 0..SD {
                v += s[r * AD + k] * wm[i * SD + k];
            }
            swt[r * CD + i] = v;
        }
    }
    let mut su = vec![T::cst(0.0); CD * CD];
    for i in 0..CD {
        for j in 0..CD {
            let mut v = T::cst(0.0);
            for k in 0..SD {
                v += wm[i * SD + k] * swt[k * CD + j];
            }
            su[i * CD + j] = v;
        }
    }
    let (vm, vc, fac) = squash_moments(&mu, &su);
    // Cov[s, v] = Cov[s, ũ] ∘ factor.
    let mut csv = [T::cst(0.0); AD * CD];
    for r in 0..AD {
        for i in 0..CD {
            csv[r * CD + i] = swt[r * CD + i] * fac[i];
        }
    }
    let mut xm = Vec::with_capacity(D);
    xm.extend_from_slice(m);
    xm.extend_from_slice(&vm);
    let mut xc = vec![T::cst(0.0); D * D];
    for r in 0..AD {
        for c in 0..AD {
            xc[r * D + c] = s[r * AD + c];
        }
        for i in 0..CD {
            let v = csv[r * CD + i];
            xc[r * D + AD + i] = v;
            xc[(AD + i) * D + r] = v;
        }
    }
    for i in 0..CD {
        for j in 0..CD {
            xc[(AD + i) * D + AD + j] = vc[i * CD + j];
        }
    }
    let p = mm::predict(model, &xm, &xc)?;
    let e = model.e();
    let mut m2 = vec![T::cst(0.0); AD];
    let mut s2 = vec![T::cst(0.0); AD * AD];
    for a in 0..SD {
        m2[a] = m[a] + p.mean[a];
        for b in 0..SD {
            s2[a * AD + b] =
                s[a * AD + b] + p.cov[a * e + b] + p.io_cov[a * e + b] + p.io_cov[b * e + a];
        }
        for i in 0..CD {
            // Cov[z'_a, v_i] = Cov[z_a, v_i] + Cov[Δ_a, v_i].
            let v = csv[a * CD + i] + p.io_cov[(AD + i) * e + a];
            s2[a * AD + SD + i] = v;
            s2[(SD + i) * AD + a] = v;
        }
    }
    for i in 0..CD {
        m2[SD + i] = vm[i];
        for j in 0..CD {
            s2[(SD + i) * AD + SD + j] = vc[i * CD + j];
        }
    }
    for a in 0..AD {
        for b in 0..a {
            let v = (s2[a * AD + b] + s2[b * AD + a]) * 0.5;
            s2[a * AD + b] = v;
            s2[b * AD + a] = v;
        }
        s2[a * AD + a] = s2[a * AD + a] + STATE_JITTER;
    }
    Ok((m2, s2))
}

/// The predicted state distributions and J(θ) = Σ_{t=1..H} E\[c(z_t)\].
#[derive(Debug, Clone)]
pub struct Rollout<T> {
    /// J(θ).
    pub cost: T,
    /// (mean, covariance) of s_1..s_H, s = (z, v_prev).
    pub states: Vec<(Vec<T>, Vec<T>)>,
}

/// The moment-matched rollout of `theta` for `horizon` steps from z_0 ~ N(`m0`, `s0`) and the
/// previous control v_0 = `v0` (known: the set-points the episode starts from, / p_max), with the
/// saturating cost of width `width` (scaled units) on z.
pub fn rollout<T: Scalar>(
    model: &GpModel,
    theta: &[T],
    m0: &[f64; STATE_DIM],
    s0: &[f64; STATE_DIM * STATE_DIM],
    v0: &[f64; CONTROL_DIM],
    horizon: usize,
    width: f64,
) -> Result<Rollout<T>, PilcoError> {
    if theta.len() != N_PARAMS {
        return Err(PilcoError::Data(format!(
            "policy needs {N_PARAMS} parameters, got {}",
            theta.len()
        )));
    }
    if model.d != INPUT_DIM || model.e() != STATE_DIM {
        return Err(PilcoError::Data(format!(
            "model maps {} inputs to {} outputs, expected {INPUT_DIM} → {STATE_DIM}",
            model.d,
            model.e()
        )));
    }
    let mut m: Vec<T> = m0.iter().chain(v0).map(|v| T::cst(*v)).collect();
    let mut s = vec![T::cst(0.0); AUG_DIM * AUG_DIM];
    for r in 0..STATE_DIM {
        for c in 0..STATE_DIM {
            s[r * AUG_DIM + c] = T::cst(s0[r * STATE_DIM + c]);
        }
    }
    let mut cost = T::cst(0.0);
    let mut states = Vec::with_capacity(horizon);
    for _ in 0..horizon {
        let (m2, s2) = step_moments(model, theta, &m, &s)?;
        let sz: Vec<T> = (0..STATE_DIM * STATE_DIM)
            .map(|k| s2[(k / STATE_DIM) * AUG_DIM + k % STATE_DIM])
            .collect();
        cost += expected_saturating_cost(&m2[..STATE_DIM], &sz, width)?;
        m = m2;
        s = s2;
        states.push((m.clone(), s.clone()));
    }
    if !cost.val().is_finite() {
        return Err(PilcoError::NonFinite("predicted cost"));
    }
    Ok(Rollout { cost, states })
}

/// J(θ) and its exact gradient dJ/dθ (forward-mode dual numbers through the whole rollout).
pub fn cost_and_grad(
    model: &GpModel,
    theta: &[f64],
    m0: &[f64; STATE_DIM],
    s0: &[f64; STATE_DIM * STATE_DIM],
    v0: &[f64; CONTROL_DIM],
    horizon: usize,
    width: f64,
) -> Result<(f64, Vec<f64>), PilcoError> {
    if theta.len() != N_PARAMS {
        return Err(PilcoError::Data(format!(
            "policy needs {N_PARAMS} parameters, got {}",
            theta.len()
        )));
    }
    let th: Vec<Dual<N_PARAMS>> = theta
        .iter()
        .enumerate()
        .map(|(k, v)| Dual::var(*v, k))
        .collect();
    let r = rollout(model, &th, m0, s0, v0, horizon, width)?;
    Ok((r.cost.v, r.cost.d.to_vec()))
}
