//! Gaussian-process regression with the squared-exponential ARD kernel, and the fitting of its
//! hyperparameters by maximising the marginal likelihood (Rasmussen & Williams 2006, ch. 2, 5).
//!
//! Kernel: k(x, x') = σ_f² exp(−½ (x − x')ᵀ Λ⁻¹ (x − x')), Λ = diag(ℓ_1², …, ℓ_D²); noise σ_n².
//! With K = \[k(x_i, x_j)\] + σ_n² I, β = K⁻¹ y, the posterior at x* has mean k*ᵀ β and variance
//! σ_f² − k*ᵀ K⁻¹ k* (latent function, without the noise).
//!
//! Hyperparameters θ = (log ℓ_1..log ℓ_D, log σ_f, log σ_n) minimise the negative log marginal
//! likelihood plus a weak Gaussian hyperprior on θ (a MAP fit, which keeps ℓ and σ_n away from the
//! degenerate ends when the data are few):
//!
//! −log p(y | X, θ) = ½ yᵀ K⁻¹ y + ½ log |K| + (n/2) log 2π,
//! ∂/∂θ_k = −½ tr((β βᵀ − K⁻¹) ∂K/∂θ_k), with
//! ∂K/∂log ℓ_d = K_f ∘ (x_id − x_jd)² / ℓ_d², ∂K/∂log σ_f = 2 K_f, ∂K/∂log σ_n = 2 σ_n² I.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use crate::error::PilcoError;
use crate::opt;

/// Jitter added to the diagonal of every Gram matrix (on top of σ_n²), in squared output units.
pub const BASE_JITTER: f64 = 1e-8;

/// Standard deviation of the Gaussian hyperprior on each log-hyperparameter (around the
/// data-driven initial values of [`SeArd::initial`]).
pub const HYPERPRIOR_STD: f64 = 2.0;

/// Hyperparameters of one SE-ARD GP, in log space.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SeArd {
    /// log ℓ_d, one per input dimension.
    pub log_ell: Vec<f64>,
    /// log σ_f.
    pub log_sf: f64,
    /// log σ_n.
    pub log_sn: f64,
}

impl SeArd {
    /// Data-driven initial values: ℓ_d = the standard deviation of input d (at least 0.05),
    /// σ_f = std(y) (at least 1e-3), σ_n = σ_f / 10.
    pub fn initial(x: &[f64], n: usize, d: usize, y: &[f64]) -> Self {
        let std = |v: &mut dyn Iterator<Item = f64>| {
            let v: Vec<f64> = v.collect();
            let m = v.iter().sum::<f64>() / v.len().max(1) as f64;
            (v.iter().map(|a| (a - m).powi(2)).sum::<f64>() / v.len().max(1) as f64).sqrt()
        };
        let log_ell = (0..d)
            .map(|k| std(&mut (0..n).map(|i| x[i * d + k])).max(0.05).ln())
            .collect();
        let sf = std(&mut y.iter().copied()).max(1e-3);
        Self {
            log_ell,
            log_sf: sf.ln(),
            log_sn: (sf / 10.0).ln(),
        }
    }

    /// θ as a flat vector (log ℓ, log σ_f, log σ_n).
    pub fn to_vec(&self) -> Vec<f64> {
        let mut v = self.log_ell.clone();
        v.push(self.log_sf);
        v.push(self.log_sn);
        v
    }

    /// From a flat vector of length D + 2.
    pub fn from_slice(v: &[f64]) -> Self {
        let d = v.len().saturating_sub(2);
        Self {
            log_ell: v[..d].to_vec(),
            log_sf: v.get(d).copied().unwrap_or(0.0),
            log_sn: v.get(d + 1).copied().unwrap_or(-2.0),
        }
    }

    /// σ_f².
    pub fn sf2(&self) -> f64 {
        (2.0 * self.log_sf).exp()
    }

    /// σ_n².
    pub fn sn2(&self) -> f64 {
        (2.0 * self.log_sn).exp()
    }

    /// Λ⁻¹ = 1/ℓ_d², per input dimension.
    pub fn inv_ell2(&self) -> Vec<f64> {
        self.log_ell.iter().map(|l| (-2.0 * l).exp()).collect()
    }

    /// k(x, x') = σ_f² exp(−½ Σ_d (x_d − x'_d)² / ℓ_d²).
    pub fn kernel(&self, a: &[f64], b: &[f64]) -> f64 {
        let il = self.inv_ell2();
        let q: f64 = a
            .iter()
            .zip(b)
            .zip(&il)
            .map(|((x, y), l)| (x - y) * (x - y) * l)
            .sum();
        self.sf2() * (-0.5 * q).exp()
    }
}

fn check_data(x: &[f64], n: usize, d: usize, y: &[f64]) -> Result<(), PilcoError> {
    if n == 0 || d == 0 {
        return Err(PilcoError::Data("no training points".into()));
    }
    if x.len() != n * d || y.len() != n {
        return Err(PilcoError::Data(format!(
            "{} inputs and {} targets for {n} points of dimension {d}",
            x.len(),
            y.len()
        )));
    }
    if x.iter().chain(y).any(|v| !v.is_finite()) {
        return Err(PilcoError::Data("a non-finite input or target".into()));
    }
    Ok(())
}

/// The Gram matrix K_f (without noise) of the n × d inputs `x`.
fn gram(x: &[f64], n: usize, d: usize, hyp: &SeArd) -> DMatrix<f64> {
    let il = hyp.inv_ell2();
    let sf2 = hyp.sf2();
    let mut k = DMatrix::zeros(n, n);
    for i in 0..n {
        k[(i, i)] = sf2;
        for j in 0..i {
            let q: f64 = (0..d)
                .map(|c| (x[i * d + c] - x[j * d + c]).powi(2) * il[c])
                .sum();
            let v = sf2 * (-0.5 * q).exp();
            k[(i, j)] = v;
            k[(j, i)] = v;
        }
    }
    k
}

/// Cholesky of K_f + (σ_n² + jitter) I, raising the jitter tenfold (up to 6 times) while the
/// factorisation fails; [`PilcoError::NotPositiveDefinite`] if it never succeeds.
fn factor(
    kf: &DMatrix<f64>,
    sn2: f64,
) -> Result<nalgebra::Cholesky<f64, nalgebra::Dyn>, PilcoError> {
    let n = kf.nrows();
    let mut jitter = BASE_JITTER;
    for _ in 0..7 {
        let mut k = kf.clone();
        for i in 0..n {
            k[(i, i)] += sn2 + jitter;
        }
        if k.iter().all(|v| v.is_finite()) {
            if let Some(c) = nalgebra::Cholesky::new(k) {
                return Ok(c);
            }
        }
        jitter *= 10.0;
    }
    Err(PilcoError::NotPositiveDefinite {
        what: "GP Gram matrix",
        pivot: f64::NAN,
    })
}

/// The fitting objective: negative log marginal likelihood of `y` under SE-ARD hyperparameters
/// `theta` (flat, [`SeArd::to_vec`]) plus the hyperprior ½ Σ_k ((θ_k − μ_k)/[`HYPERPRIOR_STD`])²
/// around `prior` (same layout), and its gradient with respect to θ.
pub fn objective(
    x: &[f64],
    n: usize,
    d: usize,
    y: &[f64],
    theta: &[f64],
    prior: &[f64],
) -> Result<(f64, Vec<f64>), PilcoError> {
    check_data(x, n, d, y)?;
    if theta.len() != d + 2 || prior.len() != d + 2 {
        return Err(PilcoError::Data(format!(
            "{} hyperparameters for inputs of dimension {d} (expected {})",
            theta.len(),
            d + 2
        )));
    }
    if theta.iter().any(|v| !v.is_finite() || v.abs() > 30.0) {
        return Err(PilcoError::NonFinite("GP hyperparameters"));
    }
    let hyp = SeArd::from_slice(theta);
    let kf = gram(x, n, d, &hyp);
    let chol = factor(&kf, hyp.sn2())?;
    let yv = DVector::from_column_slice(y);
    let beta = chol.solve(&yv);
    let logdet: f64 = 2.0 * (0..n).map(|i| chol.l_dirty()[(i, i)].ln()).sum::<f64>();
    let mut value =
        0.5 * yv.dot(&beta) + 0.5 * logdet + 0.5 * n as f64 * (2.0 * std::f64::consts::PI).ln();
    let kinv = chol.inverse();
    // W = β βᵀ − K⁻¹; ∂/∂θ_k = −½ Σ_ij W_ij (∂K/∂θ_k)_ij.
    let il = hyp.inv_ell2();
    let mut grad = vec![0.0; d + 2];
    for i in 0..n {
        for j in 0..n {
            let w = beta[i] * beta[j] - kinv[(i, j)];
            let wk = w * kf[(i, j)];
            for c in 0..d {
                let dx = x[i * d + c] - x[j * d + c];
                grad[c] -= 0.5 * wk * dx * dx * il[c];
            }
            grad[d] -= wk; // ½ · 2 K_f
        }
        grad[d + 1] -= 0.5 * (beta[i] * beta[i] - kinv[(i, i)]) * 2.0 * hyp.sn2();
    }
    for k in 0..d + 2 {
        let z = (theta[k] - prior[k]) / HYPERPRIOR_STD;
        value += 0.5 * z * z;
        grad[k] += z / HYPERPRIOR_STD;
    }
    if !value.is_finite() {
        return Err(PilcoError::NonFinite("GP marginal likelihood"));
    }
    Ok((value, grad))
}

/// Fit SE-ARD hyperparameters to (x, y) by L-BFGS on [`objective`], from `start` (or the data's
/// [`SeArd::initial`]), with the hyperprior centred on [`SeArd::initial`].
pub fn fit_hyper(
    x: &[f64],
    n: usize,
    d: usize,
    y: &[f64],
    start: Option<&SeArd>,
    iters: u64,
) -> Result<SeArd, PilcoError> {
    check_data(x, n, d, y)?;
    let init = SeArd::initial(x, n, d, y);
    let prior = init.to_vec();
    let x0 = match start {
        Some(s) if s.log_ell.len() == d => s.to_vec(),
        _ => prior.clone(),
    };
    let f = |t: &[f64]| objective(x, n, d, y, t, &prior);
    let m = opt::minimize(&f, x0, iters)?;
    Ok(SeArd::from_slice(&m.x))
}

/// One fitted output dimension: hyperparameters, β = K⁻¹ y and K⁻¹ (K with noise and jitter).
#[derive(Debug, Clone)]
pub struct GpOutput {
    /// The hyperparameters.
    pub hyp: SeArd,
    /// β = K⁻¹ y.
    pub beta: Vec<f64>,
    /// K⁻¹, n × n row-major.
    pub kinv: Vec<f64>,
}

/// E independent GPs on the same n × D training inputs (one per output dimension): the
/// dynamics model of PILCO.
#[derive(Debug, Clone)]
pub struct GpModel {
    /// Input dimension D.
    pub d: usize,
    /// Number of training points n.
    pub n: usize,
    /// Training inputs, n × D row-major.
    pub x: Vec<f64>,
    /// One GP per output.
    pub outputs: Vec<GpOutput>,
}

impl GpModel {
    /// Build the model for inputs `x` (n × d) and targets `ys[e]` (n each) with the given
    /// hyperparameters (one per output).
    pub fn new(
        x: Vec<f64>,
        n: usize,
        d: usize,
        ys: &[Vec<f64>],
        hyps: &[SeArd],
    ) -> Result<Self, PilcoError> {
        if ys.len() != hyps.len() || ys.is_empty() {
            return Err(PilcoError::Data(format!(
                "{} target columns and {} hyperparameter sets",
                ys.len(),
                hyps.len()
            )));
        }
        let mut outputs = Vec::with_capacity(ys.len());
        for (y, h) in ys.iter().zip(hyps) {
            check_data(&x, n, d, y)?;
            if h.log_ell.len() != d {
                return Err(PilcoError::Data(format!(
                    "{} length-scales for inputs of dimension {d}",
                    h.log_ell.len()
                )));
            }
            let kf = gram(&x, n, d, h);
            let chol = factor(&kf, h.sn2())?;
            let beta = chol.solve(&DVector::from_column_slice(y));
            let kinv = chol.inverse();
            let mut k = vec![0.0; n * n];
            for i in 0..n {
                for j in 0..n {
                    k[i * n + j] = kinv[(i, j)];
                }
            }
            outputs.push(GpOutput {
                hyp: h.clone(),
                beta: beta.iter().copied().collect(),
                kinv: k,
            });
        }
        Ok(Self { d, n, x, outputs })
    }

    /// Fit every output's hyperparameters ([`fit_hyper`], warm-started from `start` when given)
    /// and build the model.
    pub fn fit(
        x: Vec<f64>,
        n: usize,
        d: usize,
        ys: &[Vec<f64>],
        start: Option<&[SeArd]>,
        iters: u64,
    ) -> Result<Self, PilcoError> {
        let mut hyps = Vec::with_capacity(ys.len());
        for (e, y) in ys.iter().enumerate() {
            hyps.push(fit_hyper(&x, n, d, y, start.and_then(|s| s.get(e)), iters)?);
        }
        Self::new(x, n, d, ys, &hyps)
    }

    /// Number of outputs E.
    pub fn e(&self) -> usize {
        self.outputs.len()
    }

    /// Posterior mean and latent variance of every output at a deterministic input `xs`
    /// (m_a = k*ᵀ β_a, v_a = σ_f,a² − k*ᵀ K_a⁻¹ k*).
    pub fn predict_point(&self, xs: &[f64]) -> Vec<(f64, f64)> {
        let (n, d) = (self.n, self.d);
        self.outputs
            .iter()
            .map(|o| {
                let ks: Vec<f64> = (0..n)
                    .map(|i| o.hyp.kernel(&self.x[i * d..(i + 1) * d], xs))
                    .collect();
                let m: f64 = ks.iter().zip(&o.beta).map(|(a, b)| a * b).sum();
                let mut q = 0.0;
                for i in 0..n {
                    let mut s = 0.0;
                    for j in 0..n {
                        s += o.kinv[i * n + j] * ks[j];
                    }
                    q += ks[i] * s;
                }
                (m, (o.hyp.sf2() - q).max(0.0))
            })
            .collect()
    }
}
