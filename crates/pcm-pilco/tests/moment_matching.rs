//! Moment-matched moments against Monte Carlo.
//!
//! Tolerance (stated once for every check here): with N = 40 000 samples, a mean must agree
//! within 0.03 standard deviations of the quantity (≈ 6 Monte-Carlo standard errors), a
//! variance within 4 % relative (≈ 6 standard errors of a sample variance), and a covariance
//! within 0.03 σ_a σ_b.

mod common;

use pcm_pilco::mm::predict;
use pcm_pilco::policy::{expected_saturating_cost, squash_moments};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

const N: usize = 40_000;

/// Samples of N(mean, LLᵀ) for a lower-triangular L.
fn samples(mean: &[f64], l: &[f64], seed: u64) -> Vec<Vec<f64>> {
    let d = mean.len();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..N)
        .map(|_| {
            let e: Vec<f64> = (0..d).map(|_| StandardNormal.sample(&mut rng)).collect();
            (0..d)
                .map(|r| mean[r] + (0..=r).map(|c| l[r * d + c] * e[c]).sum::<f64>())
                .collect()
        })
        .collect()
}

fn cov_of(l: &[f64], d: usize) -> Vec<f64> {
    let mut s = vec![0.0; d * d];
    for r in 0..d {
        for c in 0..d {
            s[r * d + c] = (0..d).map(|k| l[r * d + k] * l[c * d + k]).sum();
        }
    }
    s
}

#[test]
fn gp_prediction_under_gaussian_input_matches_monte_carlo() {
    let d = 4;
    let model = common::random_model(30, d, 3, 21);
    let mean = vec![0.2, -0.1, 0.3, 0.0];
    let mut l = vec![0.0; d * d];
    for r in 0..d {
        for c in 0..=r {
            l[r * d + c] = if r == c { 0.35 } else { 0.1 };
        }
    }
    let cov = cov_of(&l, d);
    let p = predict::<f64>(&model, &mean, &cov).unwrap();
    let xs = samples(&mean, &l, 7);
    let e = 3;
    // E[f] = E[m(x)], Cov[f_a, f_b] = Cov[m_a, m_b] + δ_ab E[v_a(x)], Cov[x, f] = Cov[x, m(x)].
    let preds: Vec<Vec<(f64, f64)>> = xs.iter().map(|x| model.predict_point(x)).collect();
    let mc_mean: Vec<f64> = (0..e)
        .map(|a| preds.iter().map(|p| p[a].0).sum::<f64>() / N as f64)
        .collect();
    for a in 0..e {
        for b in 0..e {
            let mut c = preds
                .iter()
                .map(|p| (p[a].0 - mc_mean[a]) * (p[b].0 - mc_mean[b]))
                .sum::<f64>()
                / N as f64;
            if a == b {
                c += preds.iter().map(|p| p[a].1).sum::<f64>() / N as f64;
            }
            let mm = p.cov[a * e + b];
            if a == b {
                let sd = mm.sqrt();
                assert!(
                    (p.mean[a] - mc_mean[a]).abs() <= 0.03 * sd,
                    "mean[{a}]: moment matching {} vs Monte Carlo {}",
                    p.mean[a],
                    mc_mean[a]
                );
                assert!(
                    (mm - c).abs() <= 0.04 * c,
                    "var[{a}]: moment matching {mm} vs Monte Carlo {c}"
                );
            } else {
                let tol = 0.03 * (p.cov[a * e + a] * p.cov[b * e + b]).sqrt();
                assert!(
                    (mm - c).abs() <= tol,
                    "cov[{a},{b}]: moment matching {mm} vs Monte Carlo {c}"
                );
            }
        }
        for k in 0..d {
            let mx = mean[k];
            let c = xs
                .iter()
                .zip(&preds)
                .map(|(x, p)| (x[k] - mx) * (p[a].0 - mc_mean[a]))
                .sum::<f64>()
                / N as f64;
            let tol = 0.03 * (cov[k * d + k] * p.cov[a * e + a]).sqrt();
            let mm = p.io_cov[k * e + a];
            assert!(
                (mm - c).abs() <= tol,
                "Cov[x_{k}, f_{a}]: moment matching {mm} vs Monte Carlo {c}"
            );
        }
    }
}

#[test]
fn sin_squash_moments_match_monte_carlo() {
    let mu = vec![0.4, -1.2, 2.0];
    let l = vec![0.5, 0.0, 0.0, 0.3, 0.6, 0.0, -0.2, 0.1, 0.8];
    let sigma = cov_of(&l, 3);
    let (m, c, fac) = squash_moments::<f64>(&mu, &sigma);
    let xs = samples(&mu, &l, 9);
    let vs: Vec<Vec<f64>> = xs
        .iter()
        .map(|x| x.iter().map(|u| 0.5 * (1.0 + u.sin())).collect())
        .collect();
    for i in 0..3 {
        let mc = vs.iter().map(|v| v[i]).sum::<f64>() / N as f64;
        let sd = c[i * 3 + i].sqrt();
        assert!((m[i] - mc).abs() <= 0.03 * sd, "E[v_{i}] {} vs {mc}", m[i]);
        for j in 0..3 {
            let mcj = vs.iter().map(|v| v[j]).sum::<f64>() / N as f64;
            let cc = vs.iter().map(|v| (v[i] - mc) * (v[j] - mcj)).sum::<f64>() / N as f64;
            let tol = if i == j {
                0.04 * cc
            } else {
                0.03 * (c[i * 4] * c[j * 4]).sqrt()
            };
            assert!(
                (c[i * 3 + j] - cc).abs() <= tol,
                "Cov[v_{i}, v_{j}] {} vs {cc}",
                c[i * 3 + j]
            );
            // Cov[ũ_j, v_i] = Σ_ji · factor_i.
            let cu = xs
                .iter()
                .zip(&vs)
                .map(|(x, v)| (x[j] - mu[j]) * (v[i] - mc))
                .sum::<f64>()
                / N as f64;
            let mmv = sigma[j * 3 + i] * fac[i];
            let tol = 0.03 * (sigma[j * 4] * c[i * 4]).sqrt();
            assert!((mmv - cu).abs() <= tol, "Cov[ũ_{j}, v_{i}] {mmv} vs {cu}");
        }
    }
}

#[test]
fn expected_saturating_cost_matches_monte_carlo() {
    let m = vec![0.3, -0.2, 0.1];
    let l = vec![0.2, 0.0, 0.0, 0.05, 0.15, 0.0, 0.0, -0.04, 0.1];
    let s = cov_of(&l, 3);
    let w = 0.25;
    let ec = expected_saturating_cost::<f64>(&m, &s, w).unwrap();
    let xs = samples(&m, &l, 13);
    let cs: Vec<f64> = xs
        .iter()
        .map(|x| 1.0 - (-x.iter().map(|v| v * v).sum::<f64>() / (2.0 * w * w)).exp())
        .collect();
    let mc = cs.iter().sum::<f64>() / N as f64;
    let sd = (cs.iter().map(|c| (c - mc).powi(2)).sum::<f64>() / N as f64).sqrt();
    assert!(
        (ec - mc).abs() <= 0.03 * sd,
        "E[cost] {ec} vs Monte Carlo {mc} (sd {sd})"
    );
}
