//! First-order MAML as a control (SPEC §7): the `first_order` flag must change the
//! meta-gradient, and each variant must be what it claims, rebuilt here independently from
//! the public per-task pieces:
//!
//! - first order: g_FO = (1/n) Σ_i g_i, g_i = ∇L_out,i at the adapted θ'_i;
//! - second order: g_SO = (1/n) Σ_i (I − α H_i) g_i, H_i·g_i from the public Hessian-vector
//!   product [`GaussianMlp::weighted_nll_hvp`] of task i's inner loss at θ.
//!
//! Also: the flag reaches the meta-Fisher product, the TRPO step and the trainer's config.

use pcm_maml::meta::{inner_eval, sgd_params, MetaProblem, MetaTask, Samples, TrpoConfig};
use pcm_maml::{trpo_step, Arch, GaussianMlp, MamlConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn norm(a: &[f64]) -> f64 {
    a.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// ‖a − b‖ / ‖b‖.
fn rel(a: &[f64], b: &[f64]) -> f64 {
    let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
    norm(&d) / norm(b)
}

fn policy(arch: Arch, seed: u64) -> GaussianMlp<f64> {
    let mut pol = GaussianMlp::<f64>::init(arch, -0.2, seed).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed + 1000);
    for x in pol.params_mut() {
        *x += rng.gen_range(-0.1..0.1);
    }
    pol
}

fn samples(pol: &GaussianMlp<f64>, n: usize, seed: u64) -> Samples<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let d = pol.arch().obs_dim;
    let obs: Vec<f64> = (0..n * d).map(|_| rng.gen_range(-1.0..1.0)).collect();
    let fwd = pol.forward(&obs, n).unwrap();
    let actions = pol.sample(&fwd, &mut rng);
    let mut adv: Vec<f64> = (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect();
    pcm_maml::returns::normalize(&mut adv);
    Samples {
        n,
        obs,
        actions,
        adv,
    }
}

/// The pairs as one-inner-step tasks.
fn meta_tasks(data: &[(Samples<f64>, Samples<f64>)]) -> Vec<MetaTask<f64>> {
    data.iter().cloned().map(Into::into).collect()
}

fn meta_batch(
    pol: &GaussianMlp<f64>,
    n: usize,
    n_tasks: u64,
    seed: u64,
) -> Vec<(Samples<f64>, Samples<f64>)> {
    (0..n_tasks)
        .map(|i| {
            (
                samples(pol, n, seed * 100 + i),
                samples(pol, n, seed * 100 + 50 + i),
            )
        })
        .collect()
}

/// Per task, computed without `MetaProblem`: (g_i, (I − αH_i) g_i, θ'_i).
fn per_task(
    pol: &GaussianMlp<f64>,
    data: &[(Samples<f64>, Samples<f64>)],
    alpha: f64,
) -> Vec<(Vec<f64>, Vec<f64>, Vec<f64>)> {
    data.iter()
        .map(|(din, dout)| {
            let inner = inner_eval(pol, din).unwrap();
            let theta_i = sgd_params(pol.params(), &inner.grad, alpha);
            let adapted = pol.with_params(theta_i.clone()).unwrap();
            // At θ₀ the importance ratio π_θ'/π_old is 1, so the surrogate's gradient is that of
            // the weighted NLL with w = Â/N.
            let fwd = adapted.forward(&dout.obs, dout.n).unwrap();
            let w: Vec<f64> = dout.adv.iter().map(|a| a / dout.n as f64).collect();
            let (_, g_i, _) = adapted.weighted_nll_grad(&fwd, &dout.actions, &w).unwrap();
            let hg = pol
                .weighted_nll_hvp(&inner.fwd, &inner.back, &din.actions, &inner.w, &g_i)
                .unwrap();
            let corrected: Vec<f64> = g_i.iter().zip(&hg).map(|(g, h)| g - alpha * h).collect();
            (g_i, corrected, theta_i)
        })
        .collect()
}

fn mean(vs: impl Iterator<Item = Vec<f64>>) -> Vec<f64> {
    let vs: Vec<Vec<f64>> = vs.collect();
    let mut out = vec![0.0; vs[0].len()];
    for v in &vs {
        for (o, x) in out.iter_mut().zip(v) {
            *o += x;
        }
    }
    out.iter().map(|x| x / vs.len() as f64).collect()
}

/// Checks both variants on one problem and returns ‖g_FO − g_SO‖ / ‖g_SO‖.
fn check(arch: Arch, n: usize, n_tasks: u64, seed: u64) -> f64 {
    let pol = policy(arch, seed);
    let data = meta_batch(&pol, n, n_tasks, seed);
    let so_cfg = TrpoConfig::default();
    let fo_cfg = TrpoConfig {
        first_order: true,
        ..TrpoConfig::default()
    };
    assert!(!so_cfg.first_order, "second order must be the default");
    let tasks = meta_tasks(&data);
    let so = MetaProblem::new(&pol, &tasks, &so_cfg).unwrap();
    let fo = MetaProblem::new(&pol, &tasks, &fo_cfg).unwrap();
    let g_so = so.gradient().unwrap();
    let g_fo = fo.gradient().unwrap();

    let parts = per_task(&pol, &data, so_cfg.alpha);
    // The adaptation itself does not depend on the flag.
    for (i, (_, _, theta_i)) in parts.iter().enumerate() {
        assert_eq!(so.adapted()[i].params(), &theta_i[..], "task {i}");
        assert_eq!(fo.adapted()[i].params(), &theta_i[..], "task {i}");
    }
    let want_fo = mean(parts.iter().map(|p| p.0.clone()));
    let want_so = mean(parts.iter().map(|p| p.1.clone()));
    let e_fo = rel(&g_fo, &want_fo);
    let e_so = rel(&g_so, &want_so);
    let diff = rel(&g_fo, &g_so);
    eprintln!(
        "{n_tasks} tasks, N={n}, seed {seed}: ‖g_FO − g_SO‖/‖g_SO‖ = {diff:.3e}; \
         FO vs (1/n)Σg_i {e_fo:.1e}; SO vs (1/n)Σ(I−αH_i)g_i {e_so:.1e}"
    );
    assert!(
        e_fo < 1e-12,
        "first-order gradient is not (1/n)Σ g_i: {e_fo:e}"
    );
    assert!(
        e_so < 1e-12,
        "second-order gradient is not (1/n)Σ (I − αH_i) g_i: {e_so:e}"
    );
    diff
}

#[test]
fn first_order_is_the_mean_post_adaptation_gradient_and_differs_from_second_order_small() {
    // 3 → 8 → 8 → 2, 4 tasks of N = 20, α = 0.1. Measured ‖g_FO − g_SO‖/‖g_SO‖ over seeds
    // 1–4: 5.5e-2 to 1.6e-1; both identities hold to ≤ 2e-16 (f64 noise). Bound: > 5e-3,
    // 10× below the smallest measured value, 10¹³× the f64 noise, 10⁴× the f32 path's error
    // (tests/precision.rs).
    let arch = Arch {
        obs_dim: 3,
        hidden: vec![8, 8],
        act_dim: 2,
    };
    for seed in 1..=4 {
        let diff = check(arch.clone(), 20, 4, seed);
        assert!(
            diff > 5e-3,
            "seed {seed}: first-order flag barely changes the gradient ({diff:e})"
        );
    }
}

#[test]
fn first_order_is_the_mean_post_adaptation_gradient_and_differs_from_second_order_paper() {
    // 6 → 256 → 256 → 6, 3 tasks of N = 200, α = 0.1. Measured ‖g_FO − g_SO‖/‖g_SO‖:
    // 1.8e-1 (seed 1), 2.4e-1 (seed 2); identities ≤ 3e-16. Bound: > 1e-2 (the f32 path's own
    // error on the meta-gradient is < 5e-7, tests/precision.rs).
    for seed in 1..=2 {
        let diff = check(Arch::default(), 200, 3, seed);
        assert!(
            diff > 1e-2,
            "seed {seed}: first-order flag barely changes the gradient ({diff:e})"
        );
    }
}

#[test]
fn first_order_drops_the_factors_from_the_meta_fisher_product_too() {
    let arch = Arch {
        obs_dim: 3,
        hidden: vec![8, 8],
        act_dim: 2,
    };
    let pol = policy(arch, 5);
    let data = meta_batch(&pol, 20, 3, 5);
    let damping = 1e-3;
    let so_cfg = TrpoConfig {
        cg_damping: damping,
        ..TrpoConfig::default()
    };
    let fo_cfg = TrpoConfig {
        first_order: true,
        ..so_cfg.clone()
    };
    let tasks = meta_tasks(&data);
    let so = MetaProblem::new(&pol, &tasks, &so_cfg).unwrap();
    let fo = MetaProblem::new(&pol, &tasks, &fo_cfg).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let v: Vec<f64> = (0..pol.n_params())
        .map(|_| rng.gen_range(-1.0..1.0))
        .collect();
    // Independently: (1/n) Σ F_i v + damping·v (first order) and
    // (1/n) Σ (I − αH_i) F_i (I − αH_i) v + damping·v (second order).
    let alpha = so_cfg.alpha;
    let mut fo_parts = Vec::new();
    let mut so_parts = Vec::new();
    for (din, dout) in &data {
        let inner = inner_eval(&pol, din).unwrap();
        let i_ah = |x: &[f64]| -> Vec<f64> {
            let hx = pol
                .weighted_nll_hvp(&inner.fwd, &inner.back, &din.actions, &inner.w, x)
                .unwrap();
            x.iter().zip(&hx).map(|(a, h)| a - alpha * h).collect()
        };
        let adapted = pol
            .with_params(sgd_params(pol.params(), &inner.grad, alpha))
            .unwrap();
        let fwd = adapted.forward(&dout.obs, dout.n).unwrap();
        fo_parts.push(adapted.fisher_vp(&fwd, &v).unwrap());
        so_parts.push(i_ah(&adapted.fisher_vp(&fwd, &i_ah(&v)).unwrap()));
    }
    let add_damping =
        |m: Vec<f64>| -> Vec<f64> { m.iter().zip(&v).map(|(a, x)| a + damping * x).collect() };
    let want_fo = add_damping(mean(fo_parts.into_iter()));
    let want_so = add_damping(mean(so_parts.into_iter()));
    let got_fo = fo.fisher_vp(&v).unwrap();
    let got_so = so.fisher_vp(&v).unwrap();
    let (e_fo, e_so, diff) = (
        rel(&got_fo, &want_fo),
        rel(&got_so, &want_so),
        rel(&got_fo, &got_so),
    );
    eprintln!("meta-Fisher: FO {e_fo:.1e}, SO {e_so:.1e}, ‖F_FO v − F_SO v‖/‖F_SO v‖ {diff:.3e}");
    assert!(e_fo < 1e-12 && e_so < 1e-12, "FO {e_fo:e}, SO {e_so:e}");
    // Measured 4.8e-1; identities ≤ 1e-16.
    assert!(
        diff > 5e-2,
        "first-order flag barely changes F·v ({diff:e})"
    );
}

#[test]
fn the_flag_reaches_the_trpo_step_and_the_trainer_config() {
    let arch = Arch {
        obs_dim: 3,
        hidden: vec![8, 8],
        act_dim: 2,
    };
    let start = policy(arch, 7);
    let data = meta_batch(&start, 20, 4, 7);
    let step = |first_order: bool| {
        let mut pol = start.clone();
        let cfg = TrpoConfig {
            first_order,
            ..TrpoConfig::default()
        };
        let rep = trpo_step(&mut pol, &meta_tasks(&data), &cfg).unwrap();
        assert!(rep.accepted, "first_order {first_order}: {rep:?}");
        let delta: Vec<f64> = pol
            .params()
            .iter()
            .zip(start.params())
            .map(|(a, b)| a - b)
            .collect();
        (delta, rep.grad_norm)
    };
    let (d_so, gn_so) = step(false);
    let (d_fo, gn_fo) = step(true);
    let diff = rel(&d_fo, &d_so);
    eprintln!("TRPO step: ‖Δ_FO − Δ_SO‖/‖Δ_SO‖ {diff:.3e}; ‖g‖ SO {gn_so:.4e}, FO {gn_fo:.4e}");
    // Measured 2.1e-1 (both steps accepted).
    assert!(
        diff > 2e-2,
        "first-order flag barely changes the step ({diff:e})"
    );

    // The trainer's config carries the flag into the TRPO settings, from TOML too.
    assert!(!MamlConfig::default().trpo().first_order);
    let cfg = MamlConfig {
        first_order: true,
        ..MamlConfig::default()
    };
    assert!(cfg.trpo().first_order);
    let text = toml::to_string(&cfg).unwrap();
    let back: MamlConfig = toml::from_str(&text).unwrap();
    assert!(back.trpo().first_order, "first_order lost in TOML:\n{text}");
}
