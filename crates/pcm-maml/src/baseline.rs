//! The linear feature baseline (SPEC §7): b(s_t) = βᵀ φ(s_t, t), fitted per task by ridge least
//! squares on the discounted returns.
//!
//! Features φ = [s, s², t/H, (t/H)², (t/H)³, 1] (time scaled by the horizon H so the time columns
//! stay well conditioned). Normal equations (ΦᵀΦ + ρ I) β = Φᵀ G solved by Cholesky in f64; the
//! ridge ρ starts at 10⁻⁵ and grows ×10 (up to 10 times) while the factorisation fails or the
//! solution is not finite.

use crate::MamlError;

/// A fitted linear baseline.
#[derive(Debug, Clone, PartialEq)]
pub struct LinearBaseline {
    obs_dim: usize,
    horizon: usize,
    coef: Vec<f64>,
    /// The ridge ρ that was used in the successful solve.
    pub ridge: f64,
}

fn features(obs: &[f64], t: usize, horizon: usize, out: &mut Vec<f64>) {
    out.clear();
    out.extend_from_slice(obs);
    out.extend(obs.iter().map(|s| s * s));
    let tau = t as f64 / horizon as f64;
    out.extend([tau, tau * tau, tau * tau * tau, 1.0]);
}

/// Cholesky solve of the SPD system A x = b (A n × n row-major); `None` if a pivot is not
/// positive and finite.
fn cholesky_solve(a: &[f64], b: &[f64], n: usize) -> Option<Vec<f64>> {
    let mut l = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..=i {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= l[i * n + k] * l[j * n + k];
            }
            if i == j {
                if !(s > 0.0 && s.is_finite()) {
                    return None;
                }
                l[i * n + i] = s.sqrt();
            } else {
                l[i * n + j] = s / l[j * n + j];
            }
        }
    }
    let mut y = vec![0.0; n];
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= l[i * n + k] * y[k];
        }
        y[i] = s / l[i * n + i];
    }
    let mut x = vec![0.0; n];
    for i in (0..n).rev() {
        let mut s = y[i];
        for k in i + 1..n {
            s -= l[k * n + i] * x[k];
        }
        x[i] = s / l[i * n + i];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

impl LinearBaseline {
    /// Number of features for an observation dimension d: 2d + 4.
    pub fn n_features(obs_dim: usize) -> usize {
        2 * obs_dim + 4
    }

    /// Fit on `obs` (N·H × d, trajectory-major) and `returns` (N·H).
    pub fn fit(
        obs: &[f64],
        returns: &[f64],
        obs_dim: usize,
        horizon: usize,
    ) -> Result<Self, MamlError> {
        let rows = returns.len();
        if obs_dim == 0 || horizon == 0 || obs.len() != rows * obs_dim {
            return Err(MamlError::Shape {
                what: "baseline observations",
                expected: rows * obs_dim,
                got: obs.len(),
            });
        }
        let p = Self::n_features(obs_dim);
        let mut ata = vec![0.0; p * p];
        let mut atb = vec![0.0; p];
        let mut phi = Vec::with_capacity(p);
        for (r, g) in returns.iter().enumerate() {
            features(
                &obs[r * obs_dim..(r + 1) * obs_dim],
                r % horizon,
                horizon,
                &mut phi,
            );
            for i in 0..p {
                atb[i] += phi[i] * g;
                for j in 0..=i {
                    ata[i * p + j] += phi[i] * phi[j];
                }
            }
        }
        for i in 0..p {
            for j in 0..i {
                ata[j * p + i] = ata[i * p + j];
            }
        }
        let mut ridge = 1e-5;
        for _ in 0..=10 {
            let mut a = ata.clone();
            for i in 0..p {
                a[i * p + i] += ridge;
            }
            if let Some(coef) = cholesky_solve(&a, &atb, p) {
                return Ok(Self {
                    obs_dim,
                    horizon,
                    coef,
                    ridge,
                });
            }
            ridge *= 10.0;
        }
        Err(MamlError::NonFinite(format!(
            "baseline fit: normal equations not solvable up to ridge {ridge:e} (non-finite returns or observations?)"
        )))
    }

    /// Predicted values b(s_t) for every row of `obs` (trajectory-major, horizon as fitted).
    pub fn predict(&self, obs: &[f64]) -> Vec<f64> {
        let mut phi = Vec::new();
        obs.chunks_exact(self.obs_dim)
            .enumerate()
            .map(|(r, s)| {
                features(s, r % self.horizon, self.horizon, &mut phi);
                phi.iter().zip(&self.coef).map(|(a, b)| a * b).sum()
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_a_linear_function_of_the_features() {
        let (d, h, n) = (2, 5, 6);
        let mut obs = Vec::new();
        let mut ret = Vec::new();
        for i in 0..n {
            for t in 0..h {
                let s = [0.1 * i as f64 + 0.05 * t as f64, (i * t) as f64 * 0.03];
                obs.extend(s);
                let tau = t as f64 / h as f64;
                ret.push(1.0 + 2.0 * s[0] - s[1] + 0.5 * s[1] * s[1] + 3.0 * tau - tau * tau);
            }
        }
        let b = LinearBaseline::fit(&obs, &ret, d, h).unwrap();
        let pred = b.predict(&obs);
        for (p, r) in pred.iter().zip(&ret) {
            assert!((p - r).abs() < 1e-3, "{p} vs {r}");
        }
    }

    #[test]
    fn constant_observations_still_fit_and_bad_data_is_an_error() {
        // Collinear features (all observations equal): the ridge makes it solvable.
        let obs = vec![0.5; 2 * 10];
        let ret: Vec<f64> = (0..10).map(|i| -(i % 5) as f64).collect();
        let b = LinearBaseline::fit(&obs, &ret, 2, 5).unwrap();
        assert!(b.predict(&obs).iter().all(|v| v.is_finite()));
        let mut bad = ret.clone();
        bad[3] = f64::NAN;
        assert!(LinearBaseline::fit(&obs, &bad, 2, 5).is_err());
        assert!(LinearBaseline::fit(&obs[1..], &ret, 2, 5).is_err());
    }
}
