//! The Gaussian MLP policy with hand-written derivatives (SPEC §7).
//!
//! Mean μ(s) = W_L tanh(… tanh(W_1 s + b_1) …) + b_L (tanh on every hidden layer, linear output),
//! state-independent log-std vector ℓ, σ_k = e^{max(ℓ_k, ln 10⁻⁶)} (so σ ≥ 10⁻⁶; below the clamp
//! the log-std has zero derivative), and
//!
//! log π(a|s) = −Σ_k [(a_k − μ_k)²/(2σ_k²) + ℓ_k] − (K/2) log 2π.
//!
//! All parameters live in one flat vector (layer by layer: W_l row-major out×in, then b_l; the
//! log-std last), which is the view conjugate gradients and the optimisers work on.
//!
//! Derivatives, all batched over N samples as matrix products (pcm-num `gemm`):
//! - [`GaussianMlp::weighted_nll_grad`]: gradient of the weighted negative log-likelihood
//!   L = −Σ_n w_n log π(a_n|s_n), which is the REINFORCE loss with w_n = Â_n/N and the TRPO
//!   surrogate's gradient with w_n = ratio_n Â_n/N;
//! - [`GaussianMlp::r_forward`]: the Jacobian-vector product R{·} of every activation;
//! - [`GaussianMlp::weighted_nll_hvp`]: Pearlmutter's R-backward pass, H·v of L, with the tanh
//!   curvature term R δ = R e ⊙ (1 − h²) − 2 e ⊙ h ⊙ R h and the Gaussian second derivatives
//!   ∂²L/∂μ² = w/σ², ∂²L/∂μ∂ℓ = 2w(a − μ)/σ², ∂²L/∂ℓ² = 2w(a − μ)²/σ²;
//! - [`GaussianMlp::fisher_vp`]: F·v = Jᵀ M J v of the mean KL (R-forward, output error R μ/σ²,
//!   plain backprop, mean over samples, plus 2 v_ℓ for the log-std).

use crate::inner::InnerUpdate;
use crate::MamlError;
use pcm_num::{gemm, Float, Par, View, ViewMut};
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// Lower clamp of the log-std: σ ≥ 10⁻⁶.
pub const MIN_LOG_STD: f64 = -13.815_510_557_964_274;

/// Network shape: observation size, hidden layer widths, action size.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Arch {
    /// Observation (state) dimension.
    pub obs_dim: usize,
    /// Widths of the tanh hidden layers.
    pub hidden: Vec<usize>,
    /// Action dimension.
    pub act_dim: usize,
}

impl Default for Arch {
    /// The paper's 6 → 256 → 256 → 6.
    fn default() -> Self {
        Self {
            obs_dim: 6,
            hidden: vec![256, 256],
            act_dim: 6,
        }
    }
}

impl Arch {
    /// (inputs, outputs) of every affine layer, first to last.
    pub fn layer_dims(&self) -> Vec<(usize, usize)> {
        let mut sizes = vec![self.obs_dim];
        sizes.extend(&self.hidden);
        sizes.push(self.act_dim);
        sizes.windows(2).map(|w| (w[0], w[1])).collect()
    }

    /// Total number of parameters (weights, biases, log-std).
    pub fn n_params(&self) -> usize {
        self.layer_dims()
            .iter()
            .map(|&(i, o)| o * i + o)
            .sum::<usize>()
            + self.act_dim
    }

    /// Every dimension positive and the network small enough to index.
    pub fn validate(&self) -> Result<(), MamlError> {
        if self.obs_dim == 0 || self.act_dim == 0 || self.hidden.contains(&0) {
            return Err(MamlError::Config(format!(
                "policy architecture must have positive sizes, got obs_dim {}, hidden {:?}, act_dim {}",
                self.obs_dim, self.hidden, self.act_dim
            )));
        }
        if self.hidden.iter().any(|&h| h > 1 << 16) || self.obs_dim > 1 << 16 {
            return Err(MamlError::Config(format!(
                "policy architecture too large: hidden {:?}",
                self.hidden
            )));
        }
        Ok(())
    }
}

#[derive(Debug, Clone, Copy)]
struct Layer {
    n_in: usize,
    n_out: usize,
    w: usize,
    b: usize,
}

/// Gaussian MLP policy over a flat parameter vector (see the module docs for the layout).
#[derive(Debug, Clone)]
pub struct GaussianMlp<T> {
    arch: Arch,
    layers: Vec<Layer>,
    log_std: usize,
    params: Vec<T>,
    inner: Option<Arc<InnerUpdate<T>>>,
}

/// Activations of one batched forward pass, kept for the backward and R passes.
#[derive(Debug, Clone)]
pub struct Forward<T> {
    /// Number of samples N.
    pub n: usize,
    /// The inputs (N × obs_dim, row-major).
    pub obs: Vec<T>,
    /// tanh outputs h_l of every hidden layer (N × width_l).
    pub hidden: Vec<Vec<T>>,
    /// Means μ (N × act_dim).
    pub mu: Vec<T>,
    /// Clamped log-std max(ℓ, ln 10⁻⁶) per action dimension.
    pub log_std: Vec<T>,
    /// 1/σ_k² per action dimension.
    pub inv_var: Vec<T>,
    /// Whether ℓ_k is above the clamp (derivatives w.r.t. ℓ_k are zero otherwise).
    pub log_std_active: Vec<bool>,
}

/// Back-propagated errors of a weighted negative log-likelihood at one point, reused by every
/// Hessian-vector product at that point (CG calls it many times on the same data).
#[derive(Debug, Clone)]
pub struct Backward<T> {
    /// δ_l = ∂L/∂z_l for every layer (pre-activation; the output layer's is ∂L/∂μ).
    deltas: Vec<Vec<T>>,
    /// e_l = ∂L/∂h_l for every hidden layer (before multiplying by 1 − h²).
    errors: Vec<Vec<T>>,
}

/// R-forward quantities: R h_l for every hidden layer and R μ.
#[derive(Debug, Clone)]
pub struct RForward<T> {
    /// R h_l = (1 − h_l²) ⊙ R z_l per hidden layer.
    pub r_hidden: Vec<Vec<T>>,
    /// R μ = J_μ v (N × act_dim).
    pub r_mu: Vec<T>,
}

impl<T> Default for RForward<T> {
    fn default() -> Self {
        Self {
            r_hidden: Vec::new(),
            r_mu: Vec::new(),
        }
    }
}

/// Reusable work buffers of the products [`GaussianMlp::weighted_nll_hvp_into`] and
/// [`GaussianMlp::fisher_vp_into`]: the R-forward activations and the (R-)errors of one layer
/// and the next. Conjugate gradients call these products many times at the same sizes; with
/// one scratch per caller nothing is allocated after the first call (a fresh buffer of this
/// size costs page faults on every call). The results do not depend on the scratch's
/// previous contents.
#[derive(Debug, Clone)]
pub struct ProductScratch<T> {
    rf: RForward<T>,
    rd: Vec<T>,
    re: Vec<T>,
}

impl<T> Default for ProductScratch<T> {
    fn default() -> Self {
        Self {
            rf: RForward::default(),
            rd: Vec::new(),
            re: Vec::new(),
        }
    }
}

fn colsum_add<T: Float>(m: &[T], cols: usize, out: &mut [T]) {
    for row in m.chunks_exact(cols) {
        for (o, &v) in out.iter_mut().zip(row) {
            *o += v;
        }
    }
}

impl<T: Float> GaussianMlp<T> {
    /// A policy of shape `arch` with the given flat parameters.
    pub fn new(arch: Arch, params: Vec<T>) -> Result<Self, MamlError> {
        arch.validate()?;
        let mut layers = Vec::new();
        let mut off = 0;
        for (n_in, n_out) in arch.layer_dims() {
            layers.push(Layer {
                n_in,
                n_out,
                w: off,
                b: off + n_in * n_out,
            });
            off += n_in * n_out + n_out;
        }
        let expected = off + arch.act_dim;
        if params.len() != expected {
            return Err(MamlError::Shape {
                what: "policy parameters",
                expected,
                got: params.len(),
            });
        }
        Ok(Self {
            arch,
            layers,
            log_std: off,
            params,
            inner: None,
        })
    }

    /// Random initialisation: Xavier-uniform weights U(±√(6/(in+out))), zero biases, log-std
    /// `init_log_std` in every dimension; seeded.
    pub fn init(arch: Arch, init_log_std: f64, seed: u64) -> Result<Self, MamlError> {
        use rand::SeedableRng;
        if !init_log_std.is_finite() {
            return Err(MamlError::Config(format!(
                "init_log_std must be finite, got {init_log_std}"
            )));
        }
        let n = arch.n_params();
        let mut p = Self::new(arch, vec![T::ZERO; n])?;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        for l in p.layers.clone() {
            let bound = (6.0 / (l.n_in + l.n_out) as f64).sqrt();
            for v in &mut p.params[l.w..l.w + l.n_in * l.n_out] {
                *v = T::from_f64(rng.gen_range(-bound..bound));
            }
        }
        let ls = p.log_std;
        p.params[ls..].fill(T::from_f64(init_log_std));
        Ok(p)
    }

    /// The architecture.
    pub fn arch(&self) -> &Arch {
        &self.arch
    }

    /// The flat parameter vector.
    pub fn params(&self) -> &[T] {
        &self.params
    }

    /// The flat parameter vector, mutable.
    pub fn params_mut(&mut self) -> &mut [T] {
        &mut self.params
    }

    /// Number of parameters.
    pub fn n_params(&self) -> usize {
        self.params.len()
    }

    /// The same network with other parameters (length checked).
    pub fn with_params(&self, params: Vec<T>) -> Result<Self, MamlError> {
        if params.len() != self.params.len() {
            return Err(MamlError::Shape {
                what: "policy parameters",
                expected: self.params.len(),
                got: params.len(),
            });
        }
        Ok(Self {
            arch: self.arch.clone(),
            layers: self.layers.clone(),
            log_std: self.log_std,
            params,
            inner: self.inner.clone(),
        })
    }

    /// The inner update meta-training learned with this policy (a meta-policy; `None` for a
    /// random or an adapted one): adaptation applies it as its first updates.
    pub fn inner(&self) -> Option<&InnerUpdate<T>> {
        self.inner.as_deref()
    }

    /// The inner update, mutable (the outer step changes its learned step sizes).
    pub fn inner_mut(&mut self) -> Option<&mut InnerUpdate<T>> {
        self.inner.as_mut().map(Arc::make_mut)
    }

    /// Attach (or with `None` remove) the inner update; its step sizes must match the
    /// parameter count.
    pub fn set_inner(&mut self, inner: Option<InnerUpdate<T>>) -> Result<(), MamlError> {
        if let Some(i) = &inner {
            if let Some(a) = (0..i.steps())
                .map(|k| i.alpha(k).len())
                .find(|&l| l != self.n_params())
            {
                return Err(MamlError::Shape {
                    what: "inner-update step sizes",
                    expected: self.n_params(),
                    got: a,
                });
            }
        }
        self.inner = inner.map(Arc::new);
        Ok(())
    }

    /// Remove and return the inner update.
    pub fn take_inner(&mut self) -> Option<InnerUpdate<T>> {
        self.inner.take().map(Arc::unwrap_or_clone)
    }

    /// Offset of the log-std block in the flat vector (it runs to the end).
    pub fn log_std_offset(&self) -> usize {
        self.log_std
    }

    /// Named parameter blocks (`layers.{l}.weight`, `layers.{l}.bias`, `log_std`) as
    /// (name, offset, shape), in flat order.
    pub fn blocks(&self) -> Vec<(String, usize, Vec<usize>)> {
        let mut out = Vec::new();
        for (i, l) in self.layers.iter().enumerate() {
            out.push((format!("layers.{i}.weight"), l.w, vec![l.n_out, l.n_in]));
            out.push((format!("layers.{i}.bias"), l.b, vec![l.n_out]));
        }
        out.push(("log_std".into(), self.log_std, vec![self.arch.act_dim]));
        out
    }

    fn input_of<'a>(&self, fwd: &'a Forward<T>, l: usize) -> &'a [T] {
        if l == 0 {
            &fwd.obs
        } else {
            &fwd.hidden[l - 1]
        }
    }

    /// Batched forward pass over `n` observations (`obs` is N × obs_dim, row-major).
    ///
    /// z_l = h_{l−1} W_lᵀ + b_l, h_l = tanh z_l on hidden layers, μ = z_L.
    pub fn forward(&self, obs: &[T], n: usize) -> Result<Forward<T>, MamlError> {
        if obs.len() != n * self.arch.obs_dim {
            return Err(MamlError::Shape {
                what: "observations",
                expected: n * self.arch.obs_dim,
                got: obs.len(),
            });
        }
        let n_layers = self.layers.len();
        let mut hidden: Vec<Vec<T>> = Vec::with_capacity(n_layers - 1);
        let mut mu = Vec::new();
        for (li, l) in self.layers.iter().enumerate() {
            let input: &[T] = if li == 0 { obs } else { &hidden[li - 1] };
            let bias = &self.params[l.b..l.b + l.n_out];
            let mut z: Vec<T> = Vec::with_capacity(n * l.n_out);
            for _ in 0..n {
                z.extend_from_slice(bias);
            }
            gemm(
                T::ONE,
                View::new(input, n, l.n_in),
                View::new(&self.params[l.w..l.w + l.n_in * l.n_out], l.n_out, l.n_in).t(),
                T::ONE,
                ViewMut::new(&mut z, n, l.n_out),
                Par::Seq,
            );
            if li + 1 < n_layers {
                pcm_num::tanh_inplace(&mut z);
                hidden.push(z);
            } else {
                mu = z;
            }
        }
        let min_ls = T::from_f64(MIN_LOG_STD);
        let raw = &self.params[self.log_std..];
        let log_std: Vec<T> = raw.iter().map(|&l| l.max(min_ls)).collect();
        let log_std_active = raw.iter().map(|&l| l > min_ls).collect();
        let inv_var = log_std
            .iter()
            .map(|&l| (-(l + l)).exp())
            .collect::<Vec<_>>();
        Ok(Forward {
            n,
            obs: obs.to_vec(),
            hidden,
            mu,
            log_std,
            inv_var,
            log_std_active,
        })
    }

    fn check_actions(
        &self,
        fwd: &Forward<T>,
        actions: &[T],
        w: Option<&[T]>,
    ) -> Result<(), MamlError> {
        let k = self.arch.act_dim;
        if actions.len() != fwd.n * k {
            return Err(MamlError::Shape {
                what: "actions",
                expected: fwd.n * k,
                got: actions.len(),
            });
        }
        if let Some(w) = w {
            if w.len() != fwd.n {
                return Err(MamlError::Shape {
                    what: "sample weights",
                    expected: fwd.n,
                    got: w.len(),
                });
            }
        }
        Ok(())
    }

    /// log π(a_n|s_n) for every sample.
    pub fn log_prob(&self, fwd: &Forward<T>, actions: &[T]) -> Result<Vec<T>, MamlError> {
        self.check_actions(fwd, actions, None)?;
        let k = self.arch.act_dim;
        let c = T::from_f64(0.5 * k as f64 * (2.0 * std::f64::consts::PI).ln());
        let sum_ls: T = fwd.log_std.iter().copied().sum();
        let half = T::from_f64(0.5);
        Ok(actions
            .chunks_exact(k)
            .zip(fwd.mu.chunks_exact(k))
            .map(|(a, m)| {
                let mut q = T::ZERO;
                for j in 0..k {
                    let d = a[j] - m[j];
                    q += d * d * fwd.inv_var[j];
                }
                -(half * q) - sum_ls - c
            })
            .collect())
    }

    /// Draw one action per sample: a = μ + σ ⊙ ε, ε ~ N(0, I).
    pub fn sample<R: Rng + ?Sized>(&self, fwd: &Forward<T>, rng: &mut R) -> Vec<T> {
        let k = self.arch.act_dim;
        let sigma: Vec<T> = fwd.log_std.iter().map(|&l| l.exp()).collect();
        fwd.mu
            .iter()
            .enumerate()
            .map(|(i, &m)| {
                let e: f64 = StandardNormal.sample(rng);
                m + sigma[i % k] * T::from_f64(e)
            })
            .collect()
    }

    /// Plain backprop of output errors δ_L = `e_out` (∂L/∂μ) into the weight and bias blocks of
    /// `grad` (accumulated): ∂L/∂W_l = δ_lᵀ h_{l−1}, ∂L/∂b_l = Σ_n δ_l,
    /// e_{l−1} = δ_l W_l, δ_{l−1} = e_{l−1} ⊙ (1 − h_{l−1}²).
    fn backprop(&self, fwd: &Forward<T>, e_out: Vec<T>, grad: &mut [T], keep: bool) -> Backward<T> {
        let n = fwd.n;
        let n_layers = self.layers.len();
        let mut deltas: Vec<Vec<T>> = vec![Vec::new(); n_layers];
        let mut errors: Vec<Vec<T>> = vec![Vec::new(); n_layers - 1];
        let mut d = e_out;
        for li in (0..n_layers).rev() {
            let l = self.layers[li];
            let input = self.input_of(fwd, li);
            gemm(
                T::ONE,
                View::new(&d, n, l.n_out).t(),
                View::new(input, n, l.n_in),
                T::ONE,
                ViewMut::new(&mut grad[l.w..l.w + l.n_out * l.n_in], l.n_out, l.n_in),
                Par::Seq,
            );
            colsum_add(&d, l.n_out, &mut grad[l.b..l.b + l.n_out]);
            if li > 0 {
                let mut e = vec![T::ZERO; n * l.n_in];
                gemm(
                    T::ONE,
                    View::new(&d, n, l.n_out),
                    View::new(&self.params[l.w..l.w + l.n_out * l.n_in], l.n_out, l.n_in),
                    T::ZERO,
                    ViewMut::new(&mut e, n, l.n_in),
                    Par::Seq,
                );
                let h = &fwd.hidden[li - 1];
                let next: Vec<T> = e
                    .iter()
                    .zip(h)
                    .map(|(&ev, &hv)| ev * (T::ONE - hv * hv))
                    .collect();
                if keep {
                    errors[li - 1] = e;
                    deltas[li] = std::mem::replace(&mut d, next);
                } else {
                    d = next;
                }
            } else if keep {
                deltas[0] = std::mem::take(&mut d);
            }
        }
        Backward { deltas, errors }
    }

    /// The gradient ∂L/∂θ of any loss L(μ) of the means at `fwd`'s observations, given
    /// `dl_dmu` = ∂L/∂μ (N × act_dim): plain backprop, ∂L/∂W_l = δ_lᵀ h_{l−1}, ∂L/∂b_l = Σ_n δ_l
    /// (zero on the log-std block).
    pub fn mean_grad(&self, fwd: &Forward<T>, dl_dmu: Vec<T>) -> Result<Vec<T>, MamlError> {
        if dl_dmu.len() != fwd.n * self.arch.act_dim {
            return Err(MamlError::Shape {
                what: "∂L/∂μ",
                expected: fwd.n * self.arch.act_dim,
                got: dl_dmu.len(),
            });
        }
        let mut grad = vec![T::ZERO; self.params.len()];
        self.backprop(fwd, dl_dmu, &mut grad, false);
        Ok(grad)
    }

    /// [`Self::backprop`] without keeping the errors, in the buffers `d` (holding δ_L = ∂L/∂μ
    /// on entry; overwritten) and `e`: the same gradient, bit for bit.
    fn backprop_plain(&self, fwd: &Forward<T>, d: &mut Vec<T>, e: &mut Vec<T>, grad: &mut [T]) {
        let n = fwd.n;
        for li in (0..self.layers.len()).rev() {
            let l = self.layers[li];
            let input = self.input_of(fwd, li);
            gemm(
                T::ONE,
                View::new(d, n, l.n_out).t(),
                View::new(input, n, l.n_in),
                T::ONE,
                ViewMut::new(&mut grad[l.w..l.w + l.n_out * l.n_in], l.n_out, l.n_in),
                Par::Seq,
            );
            colsum_add(d, l.n_out, &mut grad[l.b..l.b + l.n_out]);
            if li > 0 {
                e.clear();
                e.resize(n * l.n_in, T::ZERO);
                gemm(
                    T::ONE,
                    View::new(d, n, l.n_out),
                    View::new(&self.params[l.w..l.w + l.n_out * l.n_in], l.n_out, l.n_in),
                    T::ZERO,
                    ViewMut::new(e, n, l.n_in),
                    Par::Seq,
                );
                let h = &fwd.hidden[li - 1];
                d.clear();
                d.extend(e.iter().zip(h).map(|(&ev, &hv)| ev * (T::ONE - hv * hv)));
            }
        }
    }

    /// Weighted negative log-likelihood L = −Σ_n w_n log π(a_n|s_n), its gradient, and the
    /// back-propagated errors for [`Self::weighted_nll_hvp`] at the same point.
    ///
    /// Output errors: ∂L/∂μ_nk = −w_n (a_nk − μ_nk)/σ_k²; log-std:
    /// ∂L/∂ℓ_k = −Σ_n w_n [(a_nk − μ_nk)²/σ_k² − 1].
    pub fn weighted_nll_grad(
        &self,
        fwd: &Forward<T>,
        actions: &[T],
        w: &[T],
    ) -> Result<(T, Vec<T>, Backward<T>), MamlError> {
        self.check_actions(fwd, actions, Some(w))?;
        let k = self.arch.act_dim;
        let logp = self.log_prob(fwd, actions)?;
        let loss = -logp.iter().zip(w).map(|(&l, &wn)| l * wn).sum::<T>();
        let mut grad = vec![T::ZERO; self.params.len()];
        let mut e_out = vec![T::ZERO; fwd.n * k];
        let mut g_ls = vec![T::ZERO; k];
        for n in 0..fwd.n {
            for j in 0..k {
                let i = n * k + j;
                let d = actions[i] - fwd.mu[i];
                e_out[i] = -w[n] * d * fwd.inv_var[j];
                g_ls[j] -= w[n] * (d * d * fwd.inv_var[j] - T::ONE);
            }
        }
        for j in 0..k {
            if fwd.log_std_active[j] {
                grad[self.log_std + j] = g_ls[j];
            }
        }
        let back = self.backprop(fwd, e_out, &mut grad, true);
        Ok((loss, grad, back))
    }

    /// R-forward pass: R z_l = h_{l−1} V_lᵀ + R h_{l−1} W_lᵀ + v_{b_l}, R h_l = (1 − h_l²) ⊙ R z_l,
    /// R μ = R z_L (R h_0 = 0: the observations do not depend on θ).
    pub fn r_forward(&self, fwd: &Forward<T>, v: &[T]) -> Result<RForward<T>, MamlError> {
        let mut rf = RForward::default();
        self.r_forward_into(fwd, v, &mut rf)?;
        Ok(rf)
    }

    /// [`Self::r_forward`] into `rf`, reusing its buffers (the same values, bit for bit).
    pub fn r_forward_into(
        &self,
        fwd: &Forward<T>,
        v: &[T],
        rf: &mut RForward<T>,
    ) -> Result<(), MamlError> {
        self.check_vec(v)?;
        let n = fwd.n;
        let n_layers = self.layers.len();
        rf.r_hidden.resize_with(n_layers - 1, Vec::new);
        for (li, l) in self.layers.iter().enumerate() {
            let input = self.input_of(fwd, li);
            let vb = &v[l.b..l.b + l.n_out];
            let (done, rest) = rf.r_hidden.split_at_mut(li.min(n_layers - 1));
            let rz: &mut Vec<T> = if li + 1 < n_layers {
                &mut rest[0]
            } else {
                &mut rf.r_mu
            };
            rz.clear();
            rz.reserve(n * l.n_out);
            for _ in 0..n {
                rz.extend_from_slice(vb);
            }
            gemm(
                T::ONE,
                View::new(input, n, l.n_in),
                View::new(&v[l.w..l.w + l.n_in * l.n_out], l.n_out, l.n_in).t(),
                T::ONE,
                ViewMut::new(rz, n, l.n_out),
                Par::Seq,
            );
            if li > 0 {
                gemm(
                    T::ONE,
                    View::new(&done[li - 1], n, l.n_in),
                    View::new(&self.params[l.w..l.w + l.n_in * l.n_out], l.n_out, l.n_in).t(),
                    T::ONE,
                    ViewMut::new(rz, n, l.n_out),
                    Par::Seq,
                );
            }
            if li + 1 < n_layers {
                for (r, &h) in rz.iter_mut().zip(&fwd.hidden[li]) {
                    *r *= T::ONE - h * h;
                }
            }
        }
        Ok(())
    }

    fn check_vec(&self, v: &[T]) -> Result<(), MamlError> {
        if v.len() != self.params.len() {
            return Err(MamlError::Shape {
                what: "parameter-space vector",
                expected: self.params.len(),
                got: v.len(),
            });
        }
        Ok(())
    }

    /// Hessian-vector product H·v of L = −Σ_n w_n log π(a_n|s_n) at the point of `fwd`/`back`
    /// (Pearlmutter's R-operator; see the module docs for the equations).
    ///
    /// R-backward: R δ_L = (w/σ²) R μ + 2w(a − μ)/σ² v_ℓ; R ∂L/∂W_l = R δ_lᵀ h_{l−1} + δ_lᵀ R h_{l−1};
    /// R e_{l−1} = R δ_l W_l + δ_l V_l; R δ_{l−1} = R e_{l−1} ⊙ (1 − h²) − 2 e_{l−1} ⊙ h ⊙ R h;
    /// R ∂L/∂ℓ_k = Σ_n [2w(a − μ)/σ² R μ + 2w(a − μ)²/σ² v_ℓ].
    pub fn weighted_nll_hvp(
        &self,
        fwd: &Forward<T>,
        back: &Backward<T>,
        actions: &[T],
        w: &[T],
        v: &[T],
    ) -> Result<Vec<T>, MamlError> {
        let mut hv = vec![T::ZERO; self.params.len()];
        self.weighted_nll_hvp_into(
            fwd,
            back,
            actions,
            w,
            v,
            &mut ProductScratch::default(),
            &mut hv,
        )?;
        Ok(hv)
    }

    /// [`Self::weighted_nll_hvp`] into `hv` (overwritten; the parameter count long), with the
    /// work buffers of `scratch`: the same values, bit for bit, and no allocation once the
    /// scratch has grown to the sizes.
    #[allow(clippy::too_many_arguments)]
    pub fn weighted_nll_hvp_into(
        &self,
        fwd: &Forward<T>,
        back: &Backward<T>,
        actions: &[T],
        w: &[T],
        v: &[T],
        scratch: &mut ProductScratch<T>,
        hv: &mut [T],
    ) -> Result<(), MamlError> {
        self.check_actions(fwd, actions, Some(w))?;
        self.check_vec(hv)?;
        let ProductScratch { rf, rd, re } = scratch;
        self.r_forward_into(fwd, v, rf)?;
        let n = fwd.n;
        let k = self.arch.act_dim;
        let two = T::from_f64(2.0);
        let v_ls: Vec<T> = (0..k)
            .map(|j| {
                if fwd.log_std_active[j] {
                    v[self.log_std + j]
                } else {
                    T::ZERO
                }
            })
            .collect();
        hv.fill(T::ZERO);
        rd.clear();
        rd.resize(n * k, T::ZERO);
        let mut h_ls = vec![T::ZERO; k];
        for s in 0..n {
            for j in 0..k {
                let i = s * k + j;
                let d = actions[i] - fwd.mu[i];
                let wiv = w[s] * fwd.inv_var[j];
                rd[i] = wiv * rf.r_mu[i] + two * wiv * d * v_ls[j];
                h_ls[j] += two * wiv * d * rf.r_mu[i] + two * wiv * d * d * v_ls[j];
            }
        }
        for j in 0..k {
            if fwd.log_std_active[j] {
                hv[self.log_std + j] = h_ls[j];
            }
        }
        for li in (0..self.layers.len()).rev() {
            let l = self.layers[li];
            let input = self.input_of(fwd, li);
            let d = &back.deltas[li];
            let gw = &mut hv[l.w..l.w + l.n_out * l.n_in];
            gemm(
                T::ONE,
                View::new(rd, n, l.n_out).t(),
                View::new(input, n, l.n_in),
                T::ONE,
                ViewMut::new(gw, l.n_out, l.n_in),
                Par::Seq,
            );
            if li > 0 {
                gemm(
                    T::ONE,
                    View::new(d, n, l.n_out).t(),
                    View::new(&rf.r_hidden[li - 1], n, l.n_in),
                    T::ONE,
                    ViewMut::new(gw, l.n_out, l.n_in),
                    Par::Seq,
                );
            }
            colsum_add(rd, l.n_out, &mut hv[l.b..l.b + l.n_out]);
            if li > 0 {
                re.clear();
                re.resize(n * l.n_in, T::ZERO);
                gemm(
                    T::ONE,
                    View::new(rd, n, l.n_out),
                    View::new(&self.params[l.w..l.w + l.n_out * l.n_in], l.n_out, l.n_in),
                    T::ZERO,
                    ViewMut::new(re, n, l.n_in),
                    Par::Seq,
                );
                gemm(
                    T::ONE,
                    View::new(d, n, l.n_out),
                    View::new(&v[l.w..l.w + l.n_out * l.n_in], l.n_out, l.n_in),
                    T::ONE,
                    ViewMut::new(re, n, l.n_in),
                    Par::Seq,
                );
                let h = &fwd.hidden[li - 1];
                let rh = &rf.r_hidden[li - 1];
                let e = &back.errors[li - 1];
                rd.clear();
                rd.extend(
                    re.iter()
                        .zip(h)
                        .zip(rh)
                        .zip(e)
                        .map(|(((&rev, &hv_), &rhv), &ev)| {
                            rev * (T::ONE - hv_ * hv_) - two * ev * hv_ * rhv
                        }),
                );
            }
        }
        Ok(())
    }

    /// Fisher-vector product of the mean KL at the current point,
    /// F v = (1/N) Σ_n J_nᵀ diag(1/σ²) J_n v + 2 v_ℓ: R-forward to R μ, output error R μ/(N σ²),
    /// plain backprop (no curvature terms), plus 2 v_ℓ on the (unclamped) log-std.
    pub fn fisher_vp(&self, fwd: &Forward<T>, v: &[T]) -> Result<Vec<T>, MamlError> {
        let mut fv = vec![T::ZERO; self.params.len()];
        self.fisher_vp_into(fwd, v, &mut ProductScratch::default(), &mut fv)?;
        Ok(fv)
    }

    /// [`Self::fisher_vp`] into `fv` (overwritten; the parameter count long), with the work
    /// buffers of `scratch`: the same values, bit for bit.
    pub fn fisher_vp_into(
        &self,
        fwd: &Forward<T>,
        v: &[T],
        scratch: &mut ProductScratch<T>,
        fv: &mut [T],
    ) -> Result<(), MamlError> {
        self.check_vec(fv)?;
        let ProductScratch { rf, rd, re } = scratch;
        self.r_forward_into(fwd, v, rf)?;
        let k = self.arch.act_dim;
        let inv_n = T::ONE / T::from_f64(fwd.n.max(1) as f64);
        rd.clear();
        rd.extend(
            rf.r_mu
                .iter()
                .enumerate()
                .map(|(i, &r)| r * fwd.inv_var[i % k] * inv_n),
        );
        fv.fill(T::ZERO);
        self.backprop_plain(fwd, rd, re, fv);
        for j in 0..k {
            if fwd.log_std_active[j] {
                fv[self.log_std + j] = T::from_f64(2.0) * v[self.log_std + j];
            }
        }
        Ok(())
    }
}

/// Mean over samples of KL(π_old(·|s_n) ‖ π_new(·|s_n)) for diagonal Gaussians:
/// Σ_k [ℓ_new − ℓ_old + (σ_old² + (μ_old − μ_new)²)/(2σ_new²) − 1/2].
pub fn mean_kl<T: Float>(old_mu: &[T], old_log_std: &[T], new: &Forward<T>) -> T {
    let k = old_log_std.len();
    if k == 0 || new.n == 0 {
        return T::ZERO;
    }
    let half = T::from_f64(0.5);
    let mut total = T::ZERO;
    for (mo, mn) in old_mu.chunks_exact(k).zip(new.mu.chunks_exact(k)) {
        for j in 0..k {
            let var_old = (old_log_std[j] + old_log_std[j]).exp();
            let d = mo[j] - mn[j];
            total +=
                new.log_std[j] - old_log_std[j] + half * (var_old + d * d) * new.inv_var[j] - half;
        }
    }
    total / T::from_f64(new.n as f64)
}

#[cfg(test)]
pub(crate) mod tests;
