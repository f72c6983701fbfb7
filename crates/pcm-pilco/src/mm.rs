//! Analytic moment matching: the exact mean, covariance and input–output covariance of the GP
//! prediction f(x̃) when the input is Gaussian, x̃ ~ N(μ, Σ) (Deisenroth 2010, thesis §2.3.2;
//! Deisenroth & Rasmussen 2011, eqs. 14–23). Written over any [`Scalar`] so that the same code
//! gives values (`f64`) and exact policy gradients ([`crate::Dual`]).
//!
//! For output a with Λ_a = diag(ℓ_a²), β_a = K_a⁻¹ y_a and ν_i = x_i − μ:
//!
//! - mean: M_a = β_aᵀ q_a, q_ai = σ_f,a² |Σ Λ_a⁻¹ + I|^(−½) exp(−½ ν_iᵀ (Σ + Λ_a)⁻¹ ν_i);
//! - input–output covariance: Cov\[x̃, f_a\] = Σ (Σ + Λ_a)⁻¹ Σ_i β_ai q_ai ν_i;
//! - covariance: S_ab = β_aᵀ Q β_b − M_a M_b + δ_ab (σ_f,a² − tr(K_a⁻¹ Q)), with R = Σ(Λ_a⁻¹ + Λ_b⁻¹)
//!   + I, z_ij = Λ_a⁻¹ ν_i + Λ_b⁻¹ ν_j and
//!     Q_ij = σ_f,a² σ_f,b² |R|^(−½) exp(−½ ν_iᵀ Λ_a⁻¹ ν_i − ½ ν_jᵀ Λ_b⁻¹ ν_j + ½ z_ijᵀ R⁻¹ Σ z_ij).
//!
//! Computed stably without inverting Σ (which is singular when a control is a deterministic
//! function of the state): |Σ Λ⁻¹ + I| = |Σ + Λ| / |Λ|, and with L = Λ_a⁻¹ + Λ_b⁻¹ (diagonal),
//! B = Σ + L⁻¹: R⁻¹ Σ = L⁻¹ − L⁻¹ B⁻¹ L⁻¹ (Woodbury) and |R| = |B| |L|.

use crate::error::PilcoError;
use crate::gp::GpModel;
use crate::linalg::{chol_det, chol_inverse, chol_solve, cholesky, dot, matvec};
use crate::scalar::Scalar;

/// The moments of the GP prediction under a Gaussian input.
#[derive(Debug, Clone)]
pub struct Prediction<T> {
    /// E\[f\], length E.
    pub mean: Vec<T>,
    /// Cov\[f\], E × E row-major.
    pub cov: Vec<T>,
    /// Cov\[x̃, f\], D × E row-major.
    pub io_cov: Vec<T>,
}

/// The moments of f(x̃) for x̃ ~ N(`mean`, `cov`) (D and D × D row-major) under `model`.
pub fn predict<T: Scalar>(
    model: &GpModel,
    mean: &[T],
    cov: &[T],
) -> Result<Prediction<T>, PilcoError> {
    let (n, d, e) = (model.n, model.d, model.e());
    if mean.len() != d || cov.len() != d * d {
        return Err(PilcoError::Data(format!(
            "input distribution of dimension {} / {} for a model with inputs of dimension {d}",
            mean.len(),
            cov.len()
        )));
    }
    let nu: Vec<T> = (0..n * d)
        .map(|m| mean[m % d] * -1.0 + model.x[m])
        .collect();
    let mut out_mean = vec![T::cst(0.0); e];
    let mut io_cov = vec![T::cst(0.0); d * e];
    // a-vectors Λ_a⁻¹ ν_i per output, and −½ νᵢᵀ Λ_a⁻¹ νᵢ.
    let mut lam_nu: Vec<Vec<T>> = Vec::with_capacity(e);
    let mut quad: Vec<Vec<T>> = Vec::with_capacity(e);
    for (a, o) in model.outputs.iter().enumerate() {
        let il = o.hyp.inv_ell2();
        let mut am = cov.to_vec();
        let mut prod_ell2 = 1.0;
        for k in 0..d {
            let l2 = 1.0 / il[k];
            am[k * d + k] = am[k * d + k] + l2;
            prod_ell2 *= l2;
        }
        let la = cholesky(&am, d, "Σ + Λ")?;
        let c = (chol_det(&la, d) / prod_ell2).sqrt();
        let c = T::cst(o.hyp.sf2()) / c;
        let mut m = T::cst(0.0);
        let mut sum_t = vec![T::cst(0.0); d];
        let mut av = Vec::with_capacity(n * d);
        let mut qv = Vec::with_capacity(n);
        for i in 0..n {
            let nui = &nu[i * d..(i + 1) * d];
            let t = chol_solve(&la, d, nui);
            let q = c * (dot(nui, &t) * -0.5).exp();
            let w = q * o.beta[i];
            m += w;
            for k in 0..d {
                sum_t[k] += w * t[k];
            }
            let mut qq = T::cst(0.0);
            for k in 0..d {
                let x = nui[k] * il[k];
                qq += x * nui[k];
                av.push(x);
            }
            qv.push(qq * -0.5);
        }
        out_mean[a] = m;
        let ct = matvec(cov, d, d, &sum_t);
        for k in 0..d {
            io_cov[k * e + a] = ct[k];
        }
        lam_nu.push(av);
        quad.push(qv);
    }
    let mut out_cov = vec![T::cst(0.0); e * e];
    let mut w = vec![0.0; n * n];
    for a in 0..e {
        for b in a..e {
            let (oa, ob) = (&model.outputs[a], &model.outputs[b]);
            let (ila, ilb) = (oa.hyp.inv_ell2(), ob.hyp.inv_ell2());
            let l: Vec<f64> = ila.iter().zip(&ilb).map(|(x, y)| x + y).collect();
            let linv: Vec<f64> = l.iter().map(|x| 1.0 / x).collect();
            let mut bm = cov.to_vec();
            for k in 0..d {
                bm[k * d + k] = bm[k * d + k] + linv[k];
            }
            let lb = cholesky(&bm, d, "Σ + (Λ_a⁻¹ + Λ_b⁻¹)⁻¹")?;
            let det_r = chol_det(&lb, d) * l.iter().product::<f64>();
            let binv = chol_inverse(&lb, d);
            let mut p = vec![T::cst(0.0); d * d];
            for r in 0..d {
                for c in 0..d {
                    let mut v = binv[r * d + c] * (-linv[r] * linv[c]);
                    if r == c {
                        v = v + linv[r];
                    }
                    p[r * d + c] = v;
                }
            }
            let av = &lam_nu[a];
            let bv = &lam_nu[b];
            let mut ka = Vec::with_capacity(n);
            let mut kb = Vec::with_capacity(n);
            let mut g = Vec::with_capacity(n * d);
            for i in 0..n {
                let ai = &av[i * d..(i + 1) * d];
                let pa = matvec(&p, d, d, ai);
                ka.push(quad[a][i] + dot(ai, &pa) * 0.5);
                let bj = &bv[i * d..(i + 1) * d];
                let gj = matvec(&p, d, d, bj);
                kb.push(quad[b][i] + dot(bj, &gj) * 0.5);
                g.extend(gj);
            }
            for i in 0..n {
                for j in 0..n {
                    let mut v = oa.beta[i] * ob.beta[j];
                    if a == b {
                        v -= oa.kinv[i * n + j];
                    }
                    w[i * n + j] = v;
                }
            }
            let s = T::pair_exp_sum(&ka, &kb, av, &g, &w, d);
            let coef = T::cst(oa.hyp.sf2() * ob.hyp.sf2()) / det_r.sqrt();
            let mut eab = coef * s;
            if a == b {
                eab = eab + oa.hyp.sf2();
            }
            let sab = eab - out_mean[a] * out_mean[b];
            out_cov[a * e + b] = sab;
            out_cov[b * e + a] = sab;
        }
    }
    if out_mean
        .iter()
        .chain(&out_cov)
        .chain(&io_cov)
        .any(|v| !v.val().is_finite())
    {
        return Err(PilcoError::NonFinite("moment-matched prediction"));
    }
    Ok(Prediction {
        mean: out_mean,
        cov: out_cov,
        io_cov,
    })
}
