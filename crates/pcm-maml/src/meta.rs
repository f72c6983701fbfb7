//! The MAML objective through REINFORCE inner steps, and its TRPO outer step (SPEC §7).
//!
//! The paper's case, one inner step of constant α, is written out below; [`MetaProblem`]
//! generalises it to the K steps and learned step sizes α_k of an [`InnerUpdate`] (Meta-SGD),
//! with the derivatives written next to it.
//!
//! For task i with inner data D_i (normalised advantages Â) and post-adaptation data D'_i:
//! - inner loss L_in,i(θ) = −(1/N) Σ_n Â_n log π_θ(a_n|s_n), adapted θ'_i(θ) = θ − α ∇L_in,i(θ);
//! - outer surrogate L_out(θ) = −(1/n) Σ_i mean_{D'_i}[π_{θ'_i(θ)}(a|s)/π_old(a|s) · Â], where
//!   π_old = π_{θ'_i(θ₀)} is the policy that collected D'_i;
//! - meta-gradient g = (1/n) Σ_i (I − α H_i) g_i, g_i = ∇L_out,i at θ'_i, H_i = ∇²L_in,i at θ;
//! - meta-Fisher F v = (1/n) Σ_i (I − α H_i) F_i (I − α H_i) v + damping·v, F_i the Fisher of
//!   π at θ'_i on D'_i — the Hessian of the mean KL through the adaptation at θ₀.
//!
//! [`MetaProblem`] holds these at the current θ₀; [`trpo_step`] solves F s = g by conjugate
//! gradients, scales to the KL radius and line-searches with re-adaptation on the stored data.

use crate::cg::conjugate_gradient;
use crate::inner::InnerUpdate;
use crate::policy::{mean_kl, Backward, Forward, GaussianMlp, ProductScratch};
use crate::returns::AdvantageNorm;
use crate::MamlError;
use pcm_num::Float;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::sync::Mutex;

/// One task's samples, flattened over trajectories and steps (N rows).
#[derive(Debug, Clone)]
pub struct Samples<T> {
    /// Number of samples N.
    pub n: usize,
    /// Observations, N × obs_dim.
    pub obs: Vec<T>,
    /// Actions taken, N × act_dim.
    pub actions: Vec<T>,
    /// Advantage estimates Â (normalised per task), N.
    pub adv: Vec<T>,
}

/// The inner loss at one point: forward pass, weights w = Â/N, loss, gradient and the
/// back-propagated errors for Hessian-vector products.
#[derive(Debug, Clone)]
pub struct InnerEval<T> {
    /// Forward pass on the inner data.
    pub fwd: Forward<T>,
    /// Back-propagated errors (for H·v).
    pub back: Backward<T>,
    /// Sample weights w_n = Â_n/N.
    pub w: Vec<T>,
    /// L_in.
    pub loss: T,
    /// ∇L_in.
    pub grad: Vec<T>,
}

/// Inner REINFORCE loss L_in = −(1/N) Σ Â_n log π(a_n|s_n) and its gradient at `pol`.
pub fn inner_eval<T: Float>(
    pol: &GaussianMlp<T>,
    d: &Samples<T>,
) -> Result<InnerEval<T>, MamlError> {
    let fwd = pol.forward(&d.obs, d.n)?;
    let inv_n = T::ONE / T::from_f64(d.n.max(1) as f64);
    let w: Vec<T> = d.adv.iter().map(|&a| a * inv_n).collect();
    let (loss, grad, back) = pol.weighted_nll_grad(&fwd, &d.actions, &w)?;
    Ok(InnerEval {
        fwd,
        back,
        w,
        loss,
        grad,
    })
}

/// θ' = θ − α g.
pub fn sgd_params<T: Float>(theta: &[T], grad: &[T], alpha: f64) -> Vec<T> {
    let a = T::from_f64(alpha);
    theta.iter().zip(grad).map(|(&t, &g)| t - a * g).collect()
}

/// TRPO outer-step settings.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct TrpoConfig {
    /// Inner step size α.
    pub alpha: f64,
    /// KL radius δ.
    pub max_kl: f64,
    /// Conjugate-gradient iterations.
    pub cg_iters: usize,
    /// Damping added to the meta-Fisher product.
    pub cg_damping: f64,
    /// Line-search trials.
    pub ls_steps: usize,
    /// Line-search backtracking ratio ω.
    pub ls_ratio: f64,
    /// Drop the (I − αH_i) factors (first-order MAML).
    pub first_order: bool,
    /// Meta-SGD: learn the per-parameter step sizes α_k of the policy's inner update in the
    /// outer step, beside θ (they are then part of the meta-parameters φ = (θ, α)).
    pub meta_sgd: bool,
    /// Take the meta-Fisher product through the first-order Jacobian (the H_k terms dropped)
    /// while the meta-gradient keeps them: the trust region's metric is then approximate (the
    /// line search still checks the true KL), and each CG iteration costs one F·v instead of
    /// 2K H·v + F·v.
    pub first_order_fisher: bool,
}

impl Default for TrpoConfig {
    fn default() -> Self {
        Self {
            alpha: 0.1,
            max_kl: 0.01,
            cg_iters: 10,
            cg_damping: 1e-5,
            ls_steps: 15,
            ls_ratio: 0.8,
            first_order: false,
            meta_sgd: false,
            first_order_fisher: false,
        }
    }
}

impl TrpoConfig {
    /// Check every value (positive, finite, ratio in (0, 1)); the message names the field.
    pub fn validate(&self) -> Result<(), MamlError> {
        let pos = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(MamlError::Config(format!(
                    "{name} must be positive and finite, got {v}"
                )))
            }
        };
        pos("alpha", self.alpha)?;
        pos("max_kl", self.max_kl)?;
        if !(self.cg_damping.is_finite() && self.cg_damping >= 0.0) {
            return Err(MamlError::Config(format!(
                "cg_damping must be ≥ 0 and finite, got {}",
                self.cg_damping
            )));
        }
        if !(self.ls_ratio > 0.0 && self.ls_ratio < 1.0) {
            return Err(MamlError::Config(format!(
                "ls_ratio must be in (0, 1), got {}",
                self.ls_ratio
            )));
        }
        if self.cg_iters == 0 || self.ls_steps == 0 {
            return Err(MamlError::Config(format!(
                "cg_iters and ls_steps must be ≥ 1, got {} and {}",
                self.cg_iters, self.ls_steps
            )));
        }
        Ok(())
    }
}

/// One task's data for the outer step: D_0 … D_{K−1}, sampled by θ_0 … θ_{K−1} for the inner
/// steps, and D_K = D', sampled by the adapted θ_K for the outer surrogate.
#[derive(Debug, Clone)]
pub struct MetaTask<T> {
    /// D_k of the inner steps, k = 0 … K − 1.
    pub inner: Vec<Samples<T>>,
    /// The post-adaptation data D'.
    pub outer: Samples<T>,
}

impl<T> From<(Samples<T>, Samples<T>)> for MetaTask<T> {
    /// One inner step: (D, D').
    fn from((d_in, d_out): (Samples<T>, Samples<T>)) -> Self {
        Self {
            inner: vec![d_in],
            outer: d_out,
        }
    }
}

/// θ_k and its inner loss on D_k.
struct StepState<T> {
    pol: GaussianMlp<T>,
    eval: InnerEval<T>,
}

struct TaskState<T> {
    steps: Vec<StepState<T>>,
    adapted: GaussianMlp<T>,
    out_fwd: Forward<T>,
    old_logp: Vec<T>,
    outer_loss: T,
    outer_grad: Vec<T>,
}

/// The inner steps of `update` from θ = `pol` on a task's D_0 … D_{K−1}: θ_0 … θ_{K−1} with
/// their inner losses, and the adapted θ_K.
fn adapt_through<T: Float>(
    pol: &GaussianMlp<T>,
    update: &InnerUpdate<T>,
    task: &MetaTask<T>,
) -> Result<(Vec<StepState<T>>, GaussianMlp<T>), MamlError> {
    if task.inner.len() != update.steps() {
        return Err(MamlError::Shape {
            what: "inner-step data sets of a task",
            expected: update.steps(),
            got: task.inner.len(),
        });
    }
    let mut cur = pol.clone();
    update.prepare(0, &mut cur);
    let mut steps = Vec::with_capacity(update.steps());
    for (k, d) in task.inner.iter().enumerate() {
        let eval = inner_eval(&cur, d)?;
        let next = cur.with_params(update.apply(k, &cur, &eval.grad, 1.0))?;
        steps.push(StepState { pol: cur, eval });
        cur = next;
    }
    Ok((steps, cur))
}

/// The MAML-TRPO objective around the current meta-parameters φ₀ = (θ₀, α) over a meta-batch.
///
/// With K inner steps θ_{k+1} = M(θ_k − α_k ⊙ g_k) + c_{k+1} ([`InnerUpdate`]), g_k = ∇L_in at
/// θ_k on D_k and H_k its Hessian, the Jacobian of θ_K is the product of
/// ∂θ_{k+1}/∂θ_k = M(I − diag(α_k) H_k) and ∂θ_{k+1}/∂α_k = −M diag(g_k). Products with it
/// and its transpose cost one H·v per step:
/// - tangent δθ_0 = M v_θ, δθ_{k+1} = M(δθ_k − α_k ⊙ H_k δθ_k − g_k ⊙ v_{α_k});
/// - adjoint from λ_K: μ = M λ_{k+1}, ∂/∂α_k = −g_k ⊙ μ, λ_k = μ − H_k (α_k ⊙ μ); ∂/∂θ = M λ_0.
///
/// The meta-gradient is the adjoint of ∇L_out,i at θ_K, the meta-Fisher product the adjoint of
/// F_i times the tangent, averaged over tasks. First order drops the H_k terms; without
/// Meta-SGD the α-components are absent (φ = θ).
pub struct MetaProblem<'a, T> {
    pol: &'a GaussianMlp<T>,
    update: InnerUpdate<T>,
    tasks: &'a [MetaTask<T>],
    cfg: &'a TrpoConfig,
    states: Vec<TaskState<T>>,
    /// One set of work buffers per task, reused by every product (CG calls them 11 times).
    scratch: Vec<Mutex<TaskScratch<T>>>,
}

/// A task's work buffers for the tangent, the Fisher product and the adjoint.
struct TaskScratch<T> {
    prod: ProductScratch<T>,
    /// H_k times a vector.
    hv: Vec<T>,
    /// The tangent δθ_k.
    tangent: Vec<T>,
    /// F_i δθ_K.
    fu: Vec<T>,
    /// α_k ⊙ μ of the adjoint.
    al: Vec<T>,
    /// The adjoint's result (∂/∂θ, ∂/∂α_0 … ∂/∂α_{K−1}).
    out: Vec<T>,
}

impl<T> Default for TaskScratch<T> {
    fn default() -> Self {
        Self {
            prod: ProductScratch::default(),
            hv: Vec::new(),
            tangent: Vec::new(),
            fu: Vec::new(),
            al: Vec::new(),
            out: Vec::new(),
        }
    }
}

fn outer_surrogate<T: Float>(
    pol: &GaussianMlp<T>,
    fwd: &Forward<T>,
    d: &Samples<T>,
    old_logp: &[T],
) -> Result<(T, Vec<T>), MamlError> {
    let logp = pol.log_prob(fwd, &d.actions)?;
    let inv_n = T::ONE / T::from_f64(d.n.max(1) as f64);
    let mut loss = T::ZERO;
    let w: Vec<T> = logp
        .iter()
        .zip(old_logp)
        .zip(&d.adv)
        .map(|((&l, &o), &a)| {
            let ratio = (l - o).exp();
            loss -= ratio * a * inv_n;
            ratio * a * inv_n
        })
        .collect();
    Ok((loss, w))
}

/// The inner update a meta-step uses: the policy's own, else the paper's one step of constant α.
fn update_of<T: Float>(
    pol: &GaussianMlp<T>,
    cfg: &TrpoConfig,
) -> Result<InnerUpdate<T>, MamlError> {
    match pol.inner() {
        Some(u) => Ok(u.clone()),
        None => InnerUpdate::constant(pol, 1, cfg.alpha, Vec::new(), AdvantageNorm::Task, false),
    }
}

impl<'a, T: Float> MetaProblem<'a, T> {
    /// Adapt every task at φ₀ (`pol` and its inner update, or the paper's one step of
    /// `cfg.alpha`) and evaluate its outer surrogate and gradient; π_old of task i is π_{θ_K,i(φ₀)}.
    pub fn new(
        pol: &'a GaussianMlp<T>,
        tasks: &'a [MetaTask<T>],
        cfg: &'a TrpoConfig,
    ) -> Result<Self, MamlError> {
        let update = update_of(pol, cfg)?;
        let states = tasks
            .par_iter()
            .map(|task| {
                let (steps, adapted) = adapt_through(pol, &update, task)?;
                let dout = &task.outer;
                let out_fwd = adapted.forward(&dout.obs, dout.n)?;
                let old_logp = adapted.log_prob(&out_fwd, &dout.actions)?;
                let (outer_loss, w) = outer_surrogate(&adapted, &out_fwd, dout, &old_logp)?;
                let (_, outer_grad, _) = adapted.weighted_nll_grad(&out_fwd, &dout.actions, &w)?;
                Ok(TaskState {
                    steps,
                    adapted,
                    out_fwd,
                    old_logp,
                    outer_loss,
                    outer_grad,
                })
            })
            .collect::<Result<Vec<_>, MamlError>>()?;
        let scratch = states
            .iter()
            .map(|_| Mutex::new(TaskScratch::default()))
            .collect();
        Ok(Self {
            pol,
            update,
            tasks,
            cfg,
            states,
            scratch,
        })
    }

    /// Number of meta-parameters: θ, and with Meta-SGD the K step-size vectors.
    pub fn n_meta(&self) -> usize {
        let p = self.pol.n_params();
        if self.cfg.meta_sgd {
            p * (1 + self.update.steps())
        } else {
            p
        }
    }

    /// φ₀ = (θ₀, α₀ … α_{K−1}) (θ₀ alone without Meta-SGD).
    pub fn params(&self) -> Vec<T> {
        let mut phi = self.pol.params().to_vec();
        if self.cfg.meta_sgd {
            phi.extend(self.update.alpha_flat());
        }
        phi
    }

    /// The inner update at φ₀.
    pub fn update(&self) -> &InnerUpdate<T> {
        &self.update
    }

    /// Outer surrogate L_out(φ₀) (mean over tasks).
    pub fn loss(&self) -> f64 {
        let n = self.states.len().max(1) as f64;
        self.states
            .iter()
            .map(|s| s.outer_loss.to_f64())
            .sum::<f64>()
            / n
    }

    /// Mean pre-adaptation inner loss (diagnostic).
    pub fn inner_loss(&self) -> f64 {
        let n = self.states.len().max(1) as f64;
        self.states
            .iter()
            .map(|s| s.steps[0].eval.loss.to_f64())
            .sum::<f64>()
            / n
    }

    /// The adapted parameters θ_K,i(φ₀) of every task.
    pub fn adapted(&self) -> Vec<&GaussianMlp<T>> {
        self.states.iter().map(|s| &s.adapted).collect()
    }

    /// H_k v into `out` (the step's inner loss at θ_k on D_k).
    fn hvp_into(
        st: &StepState<T>,
        d: &Samples<T>,
        v: &[T],
        prod: &mut ProductScratch<T>,
        out: &mut Vec<T>,
    ) -> Result<(), MamlError> {
        out.resize(v.len(), T::ZERO);
        st.pol.weighted_nll_hvp_into(
            &st.eval.fwd,
            &st.eval.back,
            &d.actions,
            &st.eval.w,
            v,
            prod,
            out,
        )
    }

    /// Jᵀ λ for task `s` into `ws.out`: from λ_K = `lam` back to (∂/∂θ, ∂/∂α_0 … ∂/∂α_{K−1})
    /// (without the H_k terms unless `second_order`).
    fn adjoint(
        &self,
        s: &TaskState<T>,
        task: &MetaTask<T>,
        lam: &[T],
        second_order: bool,
        ws: &mut TaskScratch<T>,
    ) -> Result<(), MamlError> {
        let p = self.pol.n_params();
        let k_steps = self.update.steps();
        let TaskScratch {
            prod, hv, al, out, ..
        } = ws;
        out.clear();
        out.extend_from_slice(lam);
        if self.cfg.meta_sgd {
            out.resize(p * (1 + k_steps), T::ZERO);
        }
        let (lam, d_alpha) = out.split_at_mut(p);
        for k in (0..k_steps).rev() {
            self.update.mask(self.pol, lam);
            let st = &s.steps[k];
            let a = self.update.alpha(k);
            if self.cfg.meta_sgd {
                for ((o, &g), &l) in d_alpha[k * p..(k + 1) * p]
                    .iter_mut()
                    .zip(&st.eval.grad)
                    .zip(lam.iter())
                {
                    *o = -g * l;
                }
            }
            if second_order {
                al.clear();
                al.extend(a.iter().zip(lam.iter()).map(|(&a, &l)| a * l));
                Self::hvp_into(st, &task.inner[k], al, prod, hv)?;
                for (l, &h) in lam.iter_mut().zip(hv.iter()) {
                    *l -= h;
                }
            }
        }
        self.update.mask(self.pol, lam);
        Ok(())
    }

    /// J v for task `s` into `ws.tangent`: the change δθ_K of the adapted parameters along
    /// v = (v_θ, v_α) (without the H_k terms unless `second_order`).
    fn tangent(
        &self,
        s: &TaskState<T>,
        task: &MetaTask<T>,
        v: &[T],
        second_order: bool,
        ws: &mut TaskScratch<T>,
    ) -> Result<(), MamlError> {
        let p = self.pol.n_params();
        let TaskScratch {
            prod, hv, tangent, ..
        } = ws;
        let d = tangent;
        d.clear();
        d.extend_from_slice(&v[..p]);
        self.update.mask(self.pol, d);
        for (k, st) in s.steps.iter().enumerate() {
            let a = self.update.alpha(k);
            // H_k δθ_k is taken before δθ_k is updated in place.
            if second_order {
                Self::hvp_into(st, &task.inner[k], d, prod, hv)?;
                for ((n, &a), &h) in d.iter_mut().zip(a).zip(hv.iter()) {
                    *n -= a * h;
                }
            }
            if self.cfg.meta_sgd {
                for ((n, &g), &va) in d
                    .iter_mut()
                    .zip(&st.eval.grad)
                    .zip(&v[p * (1 + k)..p * (2 + k)])
                {
                    *n -= g * va;
                }
            }
            self.update.mask(self.pol, d);
        }
        Ok(())
    }

    /// The mean over tasks of the scratch results `out`, in task order (the same sum whatever
    /// the number of threads).
    fn mean_of_scratch(&self) -> Vec<T> {
        let mut out = vec![T::ZERO; self.n_meta()];
        for ws in &self.scratch {
            let ws = ws.lock().unwrap_or_else(|e| e.into_inner());
            for (o, &x) in out.iter_mut().zip(&ws.out) {
                *o += x;
            }
        }
        let inv = T::ONE / T::from_f64(self.scratch.len().max(1) as f64);
        for o in &mut out {
            *o *= inv;
        }
        out
    }

    /// Meta-gradient g = (1/n) Σ_i J_iᵀ ∇L_out,i (first order: the H_k terms dropped).
    pub fn gradient(&self) -> Result<Vec<T>, MamlError> {
        self.states
            .par_iter()
            .zip(self.tasks.par_iter())
            .zip(self.scratch.par_iter())
            .try_for_each(|((s, task), ws)| {
                let mut ws = ws.lock().unwrap_or_else(|e| e.into_inner());
                self.adjoint(s, task, &s.outer_grad, !self.cfg.first_order, &mut ws)
            })?;
        Ok(self.mean_of_scratch())
    }

    /// Meta-Fisher product F v = (1/n) Σ_i J_iᵀ F_i J_i v + damping·v (J_i first order with
    /// [`TrpoConfig::first_order_fisher`]).
    pub fn fisher_vp(&self, v: &[T]) -> Result<Vec<T>, MamlError> {
        if v.len() != self.n_meta() {
            return Err(MamlError::Shape {
                what: "meta-Fisher vector",
                expected: self.n_meta(),
                got: v.len(),
            });
        }
        let so = !(self.cfg.first_order || self.cfg.first_order_fisher);
        self.states
            .par_iter()
            .zip(self.tasks.par_iter())
            .zip(self.scratch.par_iter())
            .try_for_each(|((s, task), ws)| {
                let mut ws = ws.lock().unwrap_or_else(|e| e.into_inner());
                self.tangent(s, task, v, so, &mut ws)?;
                let TaskScratch {
                    prod, tangent, fu, ..
                } = &mut *ws;
                fu.resize(tangent.len(), T::ZERO);
                s.adapted.fisher_vp_into(&s.out_fwd, tangent, prod, fu)?;
                let fu = std::mem::take(fu);
                let r = self.adjoint(s, task, &fu, so, &mut ws);
                ws.fu = fu;
                r
            })?;
        let mut out = self.mean_of_scratch();
        let d = T::from_f64(self.cfg.cg_damping);
        for (o, &x) in out.iter_mut().zip(v) {
            *o += d * x;
        }
        Ok(out)
    }

    /// The policy and inner update at meta-parameters `phi` ([`MetaProblem::params`]' layout).
    pub fn at(&self, phi: &[T]) -> Result<(GaussianMlp<T>, InnerUpdate<T>), MamlError> {
        if phi.len() != self.n_meta() {
            return Err(MamlError::Shape {
                what: "meta-parameters",
                expected: self.n_meta(),
                got: phi.len(),
            });
        }
        let p = self.pol.n_params();
        let pol = self.pol.with_params(phi[..p].to_vec())?;
        let mut update = self.update.clone();
        if self.cfg.meta_sgd {
            update.set_alpha_flat(&phi[p..]);
        }
        Ok((pol, update))
    }

    /// Re-adapt every task from φ = `phi` on the stored D_k and Â, and return the outer
    /// surrogate L_out(φ) and the mean KL(π_old ‖ π_{θ_K,i(φ)}) on D'_i.
    pub fn evaluate(&self, phi: &[T]) -> Result<(f64, f64), MamlError> {
        let (pol, update) = self.at(phi)?;
        let parts = self
            .states
            .par_iter()
            .zip(self.tasks.par_iter())
            .map(|(s, task)| {
                let (_, adapted) = adapt_through(&pol, &update, task)?;
                let dout = &task.outer;
                let fwd = adapted.forward(&dout.obs, dout.n)?;
                let (loss, _) = outer_surrogate(&adapted, &fwd, dout, &s.old_logp)?;
                let kl = mean_kl(&s.out_fwd.mu, &s.out_fwd.log_std, &fwd);
                Ok((loss.to_f64(), kl.to_f64()))
            })
            .collect::<Result<Vec<_>, MamlError>>()?;
        let n = parts.len().max(1) as f64;
        Ok((
            parts.iter().map(|p| p.0).sum::<f64>() / n,
            parts.iter().map(|p| p.1).sum::<f64>() / n,
        ))
    }
}

/// What one TRPO outer step did.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct StepReport {
    /// Whether a step was taken.
    pub accepted: bool,
    /// Why no step was taken (guard or failed line search).
    pub reject_reason: Option<String>,
    /// L_out before the step.
    pub loss_before: f64,
    /// L_out after the step (= before when rejected).
    pub loss_after: f64,
    /// Mean KL of the accepted step (0 when rejected).
    pub kl: f64,
    /// Line-search trials evaluated.
    pub ls_steps: usize,
    /// Full step scale √(2δ / sᵀFs).
    pub step_scale: f64,
    /// Euclidean norm of the parameter change taken.
    pub step_norm: f64,
    /// ‖g‖.
    pub grad_norm: f64,
    /// Final CG residual norm.
    pub cg_residual: f64,
    /// CG iterations run.
    pub cg_iterations: usize,
    /// sᵀFs of the CG solution (sᵀ(g − r) with CG's tracked residual r = g − F s).
    pub shs: f64,
}

fn norm<T: Float>(v: &[T]) -> f64 {
    v.iter()
        .map(|x| x.to_f64() * x.to_f64())
        .sum::<f64>()
        .sqrt()
}

/// One MAML-TRPO outer step on `pol`, in place; the parameters change only when a line-search
/// trial is accepted (finite, improves L_out, KL ≤ δ). Every non-finite or non-positive-curvature
/// case rejects the step and says so in the report; the policy is then unchanged.
///
/// With Meta-SGD the step is taken in φ = (θ, α) and the policy's inner update gets the new
/// step sizes (a policy without one gets the paper's one step of `cfg.alpha` to start from).
pub fn trpo_step<T: Float>(
    pol: &mut GaussianMlp<T>,
    tasks: &[MetaTask<T>],
    cfg: &TrpoConfig,
) -> Result<StepReport, MamlError> {
    cfg.validate()?;
    let (report, new_params) = {
        let prob = MetaProblem::new(pol, tasks, cfg)?;
        let loss_before = prob.loss();
        let mut report = StepReport {
            accepted: false,
            reject_reason: None,
            loss_before,
            loss_after: loss_before,
            kl: 0.0,
            ls_steps: 0,
            step_scale: 0.0,
            step_norm: 0.0,
            grad_norm: 0.0,
            cg_residual: f64::NAN,
            cg_iterations: 0,
            shs: f64::NAN,
        };
        let reject = |mut r: StepReport, why: String| {
            r.reject_reason = Some(why);
            Ok((r, None))
        };
        let step: Result<(StepReport, Option<Vec<T>>), MamlError> = (|| {
            if !loss_before.is_finite() {
                return reject(
                    report.clone(),
                    format!("non-finite surrogate loss {loss_before}"),
                );
            }
            let g = prob.gradient()?;
            report.grad_norm = norm(&g);
            if !report.grad_norm.is_finite() {
                return reject(report.clone(), "non-finite meta-gradient".into());
            }
            if report.grad_norm == 0.0 {
                return reject(report.clone(), "zero meta-gradient".into());
            }
            let cg = match conjugate_gradient(|v| prob.fisher_vp(v), &g, cfg.cg_iters, 1e-10) {
                Ok(c) => c,
                Err(e) => return reject(report.clone(), format!("conjugate gradients: {e}")),
            };
            report.cg_residual = cg.residual;
            report.cg_iterations = cg.iterations;
            // sᵀF s = sᵀ(g − r) from CG's tracked residual r = g − F s: no twelfth product.
            let shs = cg.curvature(&g);
            report.shs = shs;
            if !(shs.is_finite() && shs > 0.0 && pcm_num::all_finite(&cg.x)) {
                return reject(report.clone(), format!("bad curvature sᵀFs = {shs:e}"));
            }
            let scale = (2.0 * cfg.max_kl / shs).sqrt();
            report.step_scale = scale;
            let theta = prob.params();
            let mut frac = 1.0;
            for trial in 0..cfg.ls_steps {
                report.ls_steps = trial + 1;
                let s = T::from_f64(scale * frac);
                let cand: Vec<T> = theta.iter().zip(&cg.x).map(|(&t, &x)| t - s * x).collect();
                if pcm_num::all_finite(&cand) {
                    let (loss, kl) = prob.evaluate(&cand)?;
                    if loss.is_finite() && kl.is_finite() && loss < loss_before && kl <= cfg.max_kl
                    {
                        report.accepted = true;
                        report.loss_after = loss;
                        report.kl = kl;
                        report.step_norm = scale * frac * norm(&cg.x);
                        return Ok((report.clone(), Some(cand)));
                    }
                }
                frac *= cfg.ls_ratio;
            }
            reject(
                report.clone(),
                format!("line search failed after {} trials", cfg.ls_steps),
            )
        })();
        step?
    };
    if let Some(phi) = new_params {
        let n = pol.n_params();
        pol.params_mut().copy_from_slice(&phi[..n]);
        if cfg.meta_sgd {
            match pol.inner_mut() {
                Some(u) => u.set_alpha_flat(&phi[n..]),
                None => {
                    let mut u = update_of(pol, cfg)?;
                    u.set_alpha_flat(&phi[n..]);
                    pol.set_inner(Some(u))?;
                }
            }
        }
    }
    Ok(report)
}

#[cfg(test)]
mod tests;
