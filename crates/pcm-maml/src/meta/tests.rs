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

fn tasks(pol: &GaussianMlp<f64>, n_tasks: usize) -> Vec<MetaTask<f64>> {
    (0..n_tasks as u64)
        .map(|i| (samples(10 + i, 9, pol), samples(50 + i, 8, pol)).into())
        .collect()
}

/// Tasks with `k` inner data sets each.
fn tasks_k(pol: &GaussianMlp<f64>, n_tasks: usize, k: usize) -> Vec<MetaTask<f64>> {
    (0..n_tasks as u64)
        .map(|i| MetaTask {
            inner: (0..k as u64)
                .map(|j| samples(10 + 13 * i + j, 9, pol))
                .collect(),
            outer: samples(50 + i, 8, pol),
        })
        .collect()
}

/// `pol` with a K-step inner update of distinct per-parameter step sizes around 0.2 (the
/// log-std scheduled when `scheduled`).
fn with_inner(mut pol: GaussianMlp<f64>, k: usize, scheduled: bool) -> GaussianMlp<f64> {
    let log_std = if scheduled {
        (0..=k).map(|j| -0.4 - 0.3 * j as f64).collect()
    } else {
        Vec::new()
    };
    let mut u = InnerUpdate::constant(&pol, k, 0.2, log_std, AdvantageNorm::Task, true).unwrap();
    let mut flat = u.alpha_flat();
    for (a, r) in flat.iter_mut().zip(rand_vec(pol.n_params() * k, 77)) {
        if *a != 0.0 {
            *a += 0.1 * r;
        }
    }
    u.set_alpha_flat(&flat);
    pol.set_inner(Some(u)).unwrap();
    pol
}

/// Central differences of `f` along every coordinate of `x`.
fn fd_grad(x: &[f64], eps: f64, f: impl Fn(&[f64]) -> f64) -> Vec<f64> {
    (0..x.len())
        .map(|i| {
            let mut p = x.to_vec();
            p[i] += eps;
            let mut m = x.to_vec();
            m[i] -= eps;
            (f(&p) - f(&m)) / (2.0 * eps)
        })
        .collect()
}

/// Central differences of the Hessian of `f` at `x` times `v`: ∂/∂x_i of vᵀ∇f.
fn fd_hvp(x: &[f64], v: &[f64], eps: f64, f: impl Fn(&[f64]) -> f64) -> Vec<f64> {
    (0..x.len())
        .map(|i| {
            let at = |su: f64, sv: f64| {
                let mut q = shifted(x, v, sv * eps);
                q[i] += su * eps;
                f(&q)
            };
            (at(1.0, 1.0) - at(1.0, -1.0) - at(-1.0, 1.0) + at(-1.0, -1.0)) / (4.0 * eps * eps)
        })
        .collect()
}

#[test]
fn multi_step_meta_sgd_gradient_matches_finite_differences() {
    for (k, scheduled) in [(2, false), (3, true), (1, true)] {
        let pol = with_inner(problem(21 + k as u64).pol, k, scheduled);
        let data = tasks_k(&pol, 2, k);
        for first_order in [false, true] {
            let cfg = TrpoConfig {
                meta_sgd: true,
                first_order,
                ..TrpoConfig::default()
            };
            let prob = MetaProblem::new(&pol, &data, &cfg).unwrap();
            assert_eq!(prob.n_meta(), pol.n_params() * (1 + k));
            let g = prob.gradient().unwrap();
            let fd = fd_grad(&prob.params(), 1e-5, |phi| prob.evaluate(phi).unwrap().0);
            let r = rel_err(&g, &fd);
            // The step-size part alone, so that a wrong θ part cannot hide it.
            let p = pol.n_params();
            let ra = rel_err(&g[p..], &fd[p..]);
            if first_order {
                assert!(
                    r > 1e-3,
                    "K = {k}: first-order gradient unexpectedly exact: {r}"
                );
            } else {
                assert!(
                    r < 1e-6 && ra < 1e-6,
                    "K = {k}, scheduled {scheduled}: {r}, α {ra}"
                );
            }
            if scheduled {
                // The log-std is set, not learned: no gradient reaches it.
                assert!(g[pol.log_std_offset()..p].iter().all(|&x| x == 0.0));
            }
        }
    }
}

#[test]
fn multi_step_meta_fisher_is_the_hessian_of_the_kl_through_the_inner_steps() {
    for (k, scheduled, meta_sgd) in [(2, false, true), (2, true, true), (3, false, false)] {
        let pol = with_inner(problem(31 + k as u64).pol, k, scheduled);
        let data = tasks_k(&pol, 2, k);
        let cfg = TrpoConfig {
            meta_sgd,
            cg_damping: 0.0,
            ..TrpoConfig::default()
        };
        let prob = MetaProblem::new(&pol, &data, &cfg).unwrap();
        let phi = prob.params();
        let v = rand_vec(phi.len(), 9);
        let fv = prob.fisher_vp(&v).unwrap();
        let fd = fd_hvp(&phi, &v, 1e-4, |q| prob.evaluate(q).unwrap().1);
        let r = rel_err(&fv, &fd);
        assert!(
            r < 1e-6,
            "K = {k}, scheduled {scheduled}, Meta-SGD {meta_sgd}: {r}"
        );
    }
}

#[test]
fn one_constant_step_is_the_papers_maml() {
    // The inner update of one step of α on every parameter gives exactly the objective of a
    // policy without one (the paper's θ − α∇L_in).
    let pol = problem(41).pol;
    let data = tasks(&pol, 2);
    let cfg = TrpoConfig {
        alpha: 0.3,
        ..TrpoConfig::default()
    };
    let plain = MetaProblem::new(&pol, &data, &cfg).unwrap();
    let mut with = pol.clone();
    with.set_inner(Some(
        InnerUpdate::constant(&pol, 1, 0.3, Vec::new(), AdvantageNorm::Task, false).unwrap(),
    ))
    .unwrap();
    let same = MetaProblem::new(&with, &data, &cfg).unwrap();
    assert_eq!(plain.loss(), same.loss());
    assert_eq!(plain.gradient().unwrap(), same.gradient().unwrap());
}

#[test]
fn meta_sgd_steps_move_the_step_sizes_within_the_radius() {
    let mut pol = with_inner(problem(43).pol, 2, true);
    let cfg = TrpoConfig {
        meta_sgd: true,
        ..TrpoConfig::default()
    };
    let mut moved = 0;
    for it in 0..4u64 {
        let data: Vec<MetaTask<f64>> = tasks_k(&pol, 3, 2)
            .into_iter()
            .enumerate()
            .map(|(i, mut t)| {
                t.inner[0] = samples(it * 31 + i as u64, 12, &pol);
                t
            })
            .collect();
        let before = pol.inner().unwrap().alpha_flat();
        let old = pol.clone();
        let rep = trpo_step(&mut pol, &data, &cfg).unwrap();
        let after = pol.inner().unwrap().alpha_flat();
        if rep.accepted {
            assert!(rep.kl <= cfg.max_kl);
            // The reported loss and KL are those of the new (θ, α).
            let prob = MetaProblem::new(&old, &data, &cfg).unwrap();
            let mut phi = pol.params().to_vec();
            phi.extend(&after);
            let (loss, kl) = prob.evaluate(&phi).unwrap();
            assert!((kl - rep.kl).abs() < 1e-12 && (loss - rep.loss_after).abs() < 1e-12);
            if before != after {
                moved += 1;
            }
        } else {
            assert_eq!(before, after);
        }
    }
    assert!(
        moved >= 2,
        "the step sizes moved in only {moved} of 4 steps"
    );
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
        let fd = fd_grad(pol.params(), 1e-5, |th| prob.evaluate(th).unwrap().0);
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
    let np = pol.n_params();
    let fd = fd_hvp(pol.params(), &v, 1e-4, |th| prob.evaluate(th).unwrap().1);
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
            .map(|mut t| {
                t.inner[0] = samples(it * 7 + t.inner[0].n as u64, 12, &pol);
                t
            })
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
    data[1].outer.adv[3] = f64::NAN;
    let rep = trpo_step(&mut pol, &data, &TrpoConfig::default()).unwrap();
    assert!(!rep.accepted && rep.reject_reason.is_some());
    assert_eq!(pol.params(), &before[..]);
    let mut data = tasks(&pol, 2);
    data[0].inner[0].adv[0] = f64::INFINITY;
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

#[test]
fn a_first_order_fisher_keeps_the_second_order_gradient() {
    let pol = with_inner(problem(45).pol, 2, true);
    let data = tasks_k(&pol, 2, 2);
    let base = TrpoConfig {
        meta_sgd: true,
        ..TrpoConfig::default()
    };
    let mixed_cfg = TrpoConfig {
        first_order_fisher: true,
        ..base.clone()
    };
    let fo_cfg = TrpoConfig {
        first_order: true,
        ..base.clone()
    };
    let mixed = MetaProblem::new(&pol, &data, &mixed_cfg).unwrap();
    let so = MetaProblem::new(&pol, &data, &base).unwrap();
    let fo = MetaProblem::new(&pol, &data, &fo_cfg).unwrap();
    let v = rand_vec(so.n_meta(), 3);
    assert_eq!(mixed.gradient().unwrap(), so.gradient().unwrap());
    assert_eq!(mixed.fisher_vp(&v).unwrap(), fo.fisher_vp(&v).unwrap());
    // And the two Fisher products differ, so the flag is not a no-op.
    assert!(rel_err(&so.fisher_vp(&v).unwrap(), &fo.fisher_vp(&v).unwrap()) > 1e-3);
}

#[test]
fn products_reusing_the_task_buffers_do_not_depend_on_earlier_calls() {
    // The per-task work buffers are reused by every product: a product must not depend on
    // which products (or gradients) ran before it, nor on the order the tasks ran in.
    let pol = with_inner(problem(41).pol, 3, true);
    let data = tasks_k(&pol, 3, 3);
    let cfg = TrpoConfig {
        meta_sgd: true,
        ..TrpoConfig::default()
    };
    let prob = MetaProblem::new(&pol, &data, &cfg).unwrap();
    let n = prob.n_meta();
    let (v1, v2) = (rand_vec(n, 1), rand_vec(n, 2));
    let first = prob.fisher_vp(&v1).unwrap();
    let g = prob.gradient().unwrap();
    let _ = prob.fisher_vp(&v2).unwrap();
    assert_eq!(prob.fisher_vp(&v1).unwrap(), first);
    assert_eq!(prob.gradient().unwrap(), g);
    // The same on one thread (tasks in order) as on the pool.
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let fresh = MetaProblem::new(&pol, &data, &cfg).unwrap();
    one.install(|| {
        assert_eq!(fresh.gradient().unwrap(), g);
        assert_eq!(fresh.fisher_vp(&v1).unwrap(), first);
    });
}
