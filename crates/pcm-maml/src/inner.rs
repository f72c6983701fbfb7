//! The inner update of MAML: what meta-training learns besides the initialisation, and what
//! adaptation's first K updates apply — one implementation for both, so the meta-objective
//! optimises the procedure that is used.
//!
//! K steps from θ₀ = M θ + c₀ (θ the meta-policy):
//!
//! θ_{k+1} = M (θ_k − α_k ⊙ ∇L_in(θ_k; D_k)) + c_{k+1},   k = 0 … K − 1,
//!
//! where D_k is sampled by π_{θ_k} and its advantages are normalised by
//! [`InnerUpdate::advantage_norm`], and α_k ∈ ℝᴾ are per-parameter step sizes: learned in the
//! outer loop with Meta-SGD (Li et al., 2017), else the constant α of the paper. With a
//! scheduled exploration noise ℓ₀ … ℓ_K, M zeroes the log-std block and c_k puts ℓ_k there, so
//! step k's data are sampled with σ = e^{ℓ_k} whatever the parameters; without it, M = I, c = 0
//! and the log-std is adapted like any other parameter (the paper).

use crate::policy::GaussianMlp;
use crate::returns::AdvantageNorm;
use crate::MamlError;
use pcm_num::Float;
use serde::{Deserialize, Serialize};

/// The settings of an [`InnerUpdate`] besides its step sizes (the policy file's metadata).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InnerMeta {
    /// Number of steps K.
    pub steps: usize,
    /// ℓ₀ … ℓ_K (empty: the policy's own log-std).
    pub log_std: Vec<f64>,
    /// Normalisation of the advantages of D_k.
    pub advantage_norm: AdvantageNorm,
    /// Whether the step sizes were learned (Meta-SGD) or are the constant α.
    pub learned_alpha: bool,
}

/// K inner steps with their step sizes α_k and exploration noise ℓ_k (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct InnerUpdate<T> {
    alpha: Vec<Vec<T>>,
    meta: InnerMeta,
}

impl<T: Float> InnerUpdate<T> {
    /// An update from its step sizes (K vectors of the policy's parameter count) and settings;
    /// every value is checked, and the message names it.
    pub fn new(alpha: Vec<Vec<T>>, meta: InnerMeta, n_params: usize) -> Result<Self, MamlError> {
        let bad = |what: String| Err(MamlError::Config(format!("inner update: {what}")));
        if meta.steps == 0 || alpha.len() != meta.steps {
            return bad(format!(
                "steps = {} with {} step-size vectors: expected ≥ 1 and equal",
                meta.steps,
                alpha.len()
            ));
        }
        if !meta.log_std.is_empty() && meta.log_std.len() != meta.steps + 1 {
            return bad(format!(
                "log_std has {} values: expected none or steps + 1 = {}",
                meta.log_std.len(),
                meta.steps + 1
            ));
        }
        if let Some(l) = meta.log_std.iter().find(|l| !l.is_finite()) {
            return bad(format!("log_std value {l} is not finite"));
        }
        for (k, a) in alpha.iter().enumerate() {
            if a.len() != n_params {
                return bad(format!(
                    "step {k} has {} step sizes, the policy {n_params} parameters",
                    a.len()
                ));
            }
            if !pcm_num::all_finite(a) {
                return bad(format!("step {k} has non-finite step sizes"));
            }
        }
        Ok(Self { alpha, meta })
    }

    /// The constant step α on every parameter of `pol` for each of `steps` steps (0 on the
    /// log-std block when `log_std` schedules it): the start of Meta-SGD, or the fixed update.
    pub fn constant(
        pol: &GaussianMlp<T>,
        steps: usize,
        alpha: f64,
        log_std: Vec<f64>,
        advantage_norm: AdvantageNorm,
        learned_alpha: bool,
    ) -> Result<Self, MamlError> {
        let mut a = vec![T::from_f64(alpha); pol.n_params()];
        if !log_std.is_empty() {
            a[pol.log_std_offset()..].fill(T::ZERO);
        }
        Self::new(
            vec![a; steps],
            InnerMeta {
                steps,
                log_std,
                advantage_norm,
                learned_alpha,
            },
            pol.n_params(),
        )
    }

    /// Number of steps K.
    pub fn steps(&self) -> usize {
        self.meta.steps
    }

    /// The settings besides the step sizes.
    pub fn meta(&self) -> &InnerMeta {
        &self.meta
    }

    /// α_k.
    pub fn alpha(&self, k: usize) -> &[T] {
        &self.alpha[k]
    }

    /// All step sizes, step after step (the Meta-SGD part of the meta-parameters).
    pub fn alpha_flat(&self) -> Vec<T> {
        self.alpha.iter().flatten().copied().collect()
    }

    /// Replace the step sizes from `flat` ([`InnerUpdate::alpha_flat`]'s layout).
    pub fn set_alpha_flat(&mut self, flat: &[T]) {
        for (k, a) in self.alpha.iter_mut().enumerate() {
            let n = a.len();
            a.copy_from_slice(&flat[k * n..(k + 1) * n]);
        }
    }

    /// Normalisation of the advantages of D_k.
    pub fn advantage_norm(&self) -> AdvantageNorm {
        self.meta.advantage_norm
    }

    /// Whether the log-std is scheduled (ℓ_k) rather than the policy's own.
    pub fn scheduled(&self) -> bool {
        !self.meta.log_std.is_empty()
    }

    /// ℓ_k when scheduled.
    pub fn log_std_at(&self, k: usize) -> Option<f64> {
        self.meta.log_std.get(k).copied()
    }

    /// Put c_k into `params` (the log-std block := ℓ_k when scheduled; else nothing).
    pub fn prepare(&self, k: usize, pol: &mut GaussianMlp<T>) {
        let o = pol.log_std_offset();
        self.set_log_std(k, &mut pol.params_mut()[o..]);
    }

    /// The log-std block := ℓ_k when scheduled.
    fn set_log_std(&self, k: usize, log_std: &mut [T]) {
        if let Some(l) = self.log_std_at(k) {
            log_std.fill(T::from_f64(l));
        }
    }

    /// M v: zero the log-std block when scheduled.
    pub fn mask(&self, pol: &GaussianMlp<T>, v: &mut [T]) {
        if self.scheduled() {
            v[pol.log_std_offset()..].fill(T::ZERO);
        }
    }

    /// Step k from `pol` = θ_k with its inner gradient ∇L_in(θ_k; D_k): the parameters
    /// θ_{k+1} = M(θ_k − s·α_k ⊙ g) + c_{k+1} (s scales the step: 1 in meta-training, the
    /// converge-and-stay shrinks in adaptation).
    pub fn apply(&self, k: usize, pol: &GaussianMlp<T>, grad: &[T], scale: f64) -> Vec<T> {
        let s = T::from_f64(scale);
        let mut p: Vec<T> = pol
            .params()
            .iter()
            .zip(grad)
            .zip(&self.alpha[k])
            .map(|((&t, &g), &a)| t - s * a * g)
            .collect();
        self.set_log_std(k + 1, &mut p[pol.log_std_offset()..]);
        p
    }

    /// The same update in another float type.
    pub fn cast<U: Float>(&self) -> InnerUpdate<U> {
        InnerUpdate {
            alpha: self
                .alpha
                .iter()
                .map(|a| a.iter().map(|&x| U::from_f64(x.to_f64())).collect())
                .collect(),
            meta: self.meta.clone(),
        }
    }
}
