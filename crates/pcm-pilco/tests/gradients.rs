//! Every analytic gradient against central finite differences in f64.

mod common;

use pcm_pilco::gp::{objective, SeArd};
use pcm_pilco::policy::{cost_and_grad, rollout, N_PARAMS};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn assert_close(what: &str, analytic: &[f64], fd: &[f64], rel: f64, abs: f64) {
    assert_eq!(analytic.len(), fd.len());
    for (k, (a, f)) in analytic.iter().zip(fd).enumerate() {
        let tol = abs + rel * a.abs().max(f.abs());
        assert!(
            (a - f).abs() <= tol,
            "{what}[{k}]: analytic {a:e} vs finite differences {f:e} (tolerance {tol:e})"
        );
    }
}

/// The GP hyperparameter objective (negative log marginal likelihood + hyperprior): gradient vs
/// central differences, h = 1e-5, relative tolerance 1e-5.
#[test]
fn marginal_likelihood_gradient_matches_central_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let (n, d) = (30, 4);
    let x: Vec<f64> = (0..n * d).map(|_| rng.gen_range(-1.0..1.0)).collect();
    let y: Vec<f64> = (0..n)
        .map(|i| (x[i * d] * 2.0).sin() + 0.5 * x[i * d + 1] + rng.gen_range(-0.05..0.05))
        .collect();
    let prior = SeArd::initial(&x, n, d, &y).to_vec();
    let theta: Vec<f64> = prior.iter().map(|p| p + rng.gen_range(-0.5..0.5)).collect();
    let (_, g) = objective(&x, n, d, &y, &theta, &prior).unwrap();
    let h = 1e-5;
    let fd: Vec<f64> = (0..theta.len())
        .map(|k| {
            let mut tp = theta.clone();
            tp[k] += h;
            let mut tm = theta.clone();
            tm[k] -= h;
            let fp = objective(&x, n, d, &y, &tp, &prior).unwrap().0;
            let fm = objective(&x, n, d, &y, &tm, &prior).unwrap().0;
            (fp - fm) / (2.0 * h)
        })
        .collect();
    assert_close("dNLML/dθ", &g, &fd, 1e-5, 1e-7);
}

/// The policy gradient dJ/dθ through the whole 5-step moment-matched rollout (squashing, moment
/// matching, state update, saturating cost) vs central differences of the f64 rollout,
/// h = 1e-6, relative tolerance 1e-5.
#[test]
fn policy_cost_gradient_matches_central_differences() {
    let model = common::random_model(25, 15, 3, 11);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let theta: Vec<f64> = (0..N_PARAMS).map(|_| rng.gen_range(-0.8..0.8)).collect();
    let m0 = [0.3, -0.4, 0.6];
    let s0 = [0.01, 0.002, 0.0, 0.002, 0.02, 0.001, 0.0, 0.001, 0.015];
    let v0 = [0.1, 0.5, 0.0, 0.9, 0.3, 0.2];
    let (horizon, width) = (5, 0.4);
    let (j, g) = cost_and_grad(&model, &theta, &m0, &s0, &v0, horizon, width).unwrap();
    let j64 = rollout::<f64>(&model, &theta, &m0, &s0, &v0, horizon, width)
        .unwrap()
        .cost;
    assert!((j - j64).abs() < 1e-12, "dual value {j} vs f64 value {j64}");
    assert!(
        g.iter().any(|v| v.abs() > 1e-3),
        "gradient is trivially zero: {g:?}"
    );
    let h = 1e-6;
    let fd: Vec<f64> = (0..N_PARAMS)
        .map(|k| {
            let mut tp = theta.clone();
            tp[k] += h;
            let mut tm = theta.clone();
            tm[k] -= h;
            let fp = rollout::<f64>(&model, &tp, &m0, &s0, &v0, horizon, width)
                .unwrap()
                .cost;
            let fm = rollout::<f64>(&model, &tm, &m0, &s0, &v0, horizon, width)
                .unwrap()
                .cost;
            (fp - fm) / (2.0 * h)
        })
        .collect();
    assert_close("dJ/dθ", &g, &fd, 1e-5, 1e-8);
}
