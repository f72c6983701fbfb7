//! Finite-difference checks of the meta-gradient and meta-Fisher product, and TRPO guards.

use super::*;
use crate::policy::tests::{problem, rand_vec, rel_err};
use rand::{Rng, SeedableRng};

fn samples(seed: u64, n: usize, pol: &GaussianMlp<f64>) -> Samples<f64> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let (d, k) = (pol.arch().obs_dim, pol.arch().act_dim);
    let mut adv: Vec<f64> = (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect();
    crate::returns::normalize(&mut adv);
    Samples {
        n,
        obs: (0..n * d).map(|_| rng.gen_range(-1.0..1.0)).collect(),
        actions: (0..n * k).map(|_| rng.gen_range(-1.5..1.5)).collect(),
        adv,
    }
}

fn tasks(pol: &GaussianMlp<f64>, n_tasks: usize) -> Vec<(Samples<f64>, Samples<f64>)> {
    (0..n_tasks as u64)
        .map(|i| (samples(10 + i, 9, pol), samples(50 + i, 8, pol)))
        .collect()
}

fn shifted(theta: &[f64], v: &[f64], eps: f64) -> Vec<f64> {
    theta.iter().zip(v).map(|(a, b)| a + eps * b).collect()
}

#[test]
fn meta_gradient_matches_finite_differences_of_the_post_adaptation_surrogate() {
    let pol = problem(11).pol;
    let data = tasks(&pol, 3);
    for first_order in [false, true] {
        let cfg = TrpoConfig {
            alpha: 0.3,
            first_order,
            ..TrpoConfig::default()
        };
        let prob = MetaProblem::new(&pol, &data, &cfg).unwrap();
        let g = prob.gradient().unwrap();
        let eps = 1e-5;
        let np = pol.n_params();
        let fd: Vec<f64> = (0..np)
            .map(|i| {
                let mut e = vec![0.0; np];
                e[i] = 1.0;
                let lp = prob.evaluate(&shifted(pol.params(), &e, eps)).unwrap().0;
                let lm = prob.evaluate(&shifted(pol.params(), &e, -eps)).unwrap().0;
                (lp - lm) / (2.0 * eps)
            })
            .collect();
        let r = rel_err(&g, &fd);
        if first_order {
            // The first-order gradient drops the (I − αH) factor: it must differ.
            assert!(r > 1e-3, "first-order gradient unexpectedly exact: {r}");
        } else {
            assert!(r < 1e-6, "relative error {r}");
        }
    }
}

#[test]
fn meta_fisher_product_is_the_hessian_of_the_mean_kl_through_adaptation() {
    let pol = problem(12).pol;
    let data = tasks(&pol, 2);
    let cfg = TrpoConfig {
        alpha: 0.3,
        cg_damping: 0.0,
        ..TrpoConfig::default()
    };
    let prob = MetaProblem::new(&pol, &data, &cfg).unwrap();
    let v = rand_vec(pol.n_params(), 5);
    let fv = prob.fisher_vp(&v).unwrap();
    let eps = 1e-4;
    let np = pol.n_params();
    let theta = pol.params();
    let fd: Vec<f64> = (0..np)
        .map(|i| {
            let at = |su: f64, sv: f64| {
                let mut q = shifted(theta, &v, sv * eps);
                q[i] += su * eps;
                prob.evaluate(&q).unwrap().1
            };
            (at(1.0, 1.0) - at(1.0, -1.0) - at(-1.0, 1.0) + at(-1.0, -1.0)) / (4.0 * eps * eps)
        })
        .collect();
    let r = rel_err(&fv, &fd);
    assert!(r < 1e-6, "relative error {r}");
    // Damping adds damping·v.
    let cfg_d = TrpoConfig {
        cg_damping: 0.5,
        ..cfg.clone()
    };
    let prob_d = MetaProblem::new(&pol, &data, &cfg_d).unwrap();
    let fvd = prob_d.fisher_vp(&v).unwrap();
    for i in 0..np {
        assert!((fvd[i] - fv[i] - 0.5 * v[i]).abs() < 1e-12);
    }
}

#[test]
fn accepted_steps_keep_the_kl_within_the_radius_and_improve_the_surrogate() {
    let mut pol = problem(13).pol;
    let cfg = TrpoConfig {
        max_kl: 0.01,
        ..TrpoConfig::default()
    };
    let mut accepted = 0;
    for it in 0..6 {
        let data = tasks(&pol, 3)
            .into_iter()
            .map(|(a, b)| (samples(it * 7 + a.n as u64, 12, &pol), b))
            .collect::<Vec<_>>();
        let before = pol.params().to_vec();
        let rep = trpo_step(&mut pol, &data, &cfg).unwrap();
        if rep.accepted {
            accepted += 1;
            assert!(rep.kl <= cfg.max_kl, "KL {} > δ", rep.kl);
            assert!(rep.loss_after < rep.loss_before);
            // The reported KL is the real one at the new parameters.
            let old = pol.with_params(before.clone()).unwrap();
            let prob = MetaProblem::new(&old, &data, &cfg).unwrap();
            let (loss, kl) = prob.evaluate(pol.params()).unwrap();
            assert!((kl - rep.kl).abs() < 1e-12 && (loss - rep.loss_after).abs() < 1e-12);
        } else {
            assert_eq!(pol.params(), &before[..]);
        }
    }
    assert!(accepted >= 3, "only {accepted} of 6 steps accepted");
}

#[test]
fn non_finite_data_never_reaches_the_policy() {
    let mut pol = problem(14).pol;
    let before = pol.params().to_vec();
    let mut data = tasks(&pol, 2);
    data[1].1.adv[3] = f64::NAN;
    let rep = trpo_step(&mut pol, &data, &TrpoConfig::default()).unwrap();
    assert!(!rep.accepted && rep.reject_reason.is_some());
    assert_eq!(pol.params(), &before[..]);
    let mut data = tasks(&pol, 2);
    data[0].0.adv[0] = f64::INFINITY;
    let rep = trpo_step(&mut pol, &data, &TrpoConfig::default()).unwrap();
    assert!(!rep.accepted, "{rep:?}");
    assert_eq!(pol.params(), &before[..]);
    assert!(TrpoConfig {
        ls_ratio: 1.5,
        ..TrpoConfig::default()
    }
    .validate()
    .is_err());
}
