//! The f32 fast path against f64 on the same inputs (SPEC §2, §7).
//!
//! Training runs in f32 with the approximate tanh of pcm-num; the derivative tests check the
//! analytic gradient, H·v and F·v against finite differences in f64 only. These tests bound the
//! f32 results against the f64 ones computed from bit-identical inputs (parameters, observations,
//! actions, advantages and directions are all f32-representable), so the difference is the f32
//! arithmetic alone: relative error ‖x₃₂ − x₆₄‖ / ‖x₆₄‖ of
//!
//! - the inner-loss gradient ∇L_in ([`pcm_maml::meta::inner_eval`]),
//! - the Hessian-vector product H·v of the inner loss ([`GaussianMlp::weighted_nll_hvp`]),
//! - the Fisher-vector product F·v ([`GaussianMlp::fisher_vp`]),
//! - the meta-gradient (1/n) Σ (I − αH_i) g_i and the meta-Fisher product
//!   ([`MetaProblem::gradient`], [`MetaProblem::fisher_vp`]), also through K = 3 inner steps
//!   with Meta-SGD step sizes and a scheduled log-std,
//!
//! on the paper's 6 → 256 → 256 → 6 at N = 200 (also saturated, with small σ), on a small
//! network, under the default kernels and under the portable fallback kernels
//! ([`pcm_num::with_kernel_path`]). Each bound is the worst value measured over seeds 1–20 (the
//! tests run [`SEEDS`]; AVX-512 x86-64 machine) times a margin, both stated next to it. Each test also requires
//! the error to be above 10⁻⁹, so that it fails if the "f32" side silently computed in f64.

use pcm_maml::meta::{inner_eval, MetaProblem, MetaTask, Samples, TrpoConfig};
use pcm_maml::{AdvantageNorm, Arch, GaussianMlp, InnerUpdate};
use pcm_num::{kernel_path, with_kernel_path, KernelPath};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

const PATHS: [KernelPath; 2] = [KernelPath::Auto, KernelPath::Fallback];
const SEEDS: [u64; 8] = [1, 2, 3, 4, 5, 6, 7, 8];
/// Bounds on the relative errors of (∇L_in, H·v, F·v) for 6 → 256 → 256 → 6 at N = 200
/// (measured worst 5.8e-7, 5.7e-7, 2.4e-7; see the test).
const PAPER_BOUNDS: [f64; 3] = [6e-6, 6e-6, 3e-6];
/// Bounds on the relative errors of the K = 3 Meta-SGD meta-gradient and meta-Fisher product
/// on 3 → 5 → 4 → 2 (measured worst 6.5e-7, 1.3e-6).
const MULTI_STEP_SMALL_BOUNDS: [f64; 2] = [7e-6, 1.3e-5];
/// The same on 6 → 256 → 256 → 6 (measured worst 8.7e-7, 1.1e-6).
const MULTI_STEP_PAPER_BOUNDS: [f64; 2] = [9e-6, 1.2e-5];

/// Rounds to the nearest f32 so that both precisions see exactly the same input.
fn r32(x: f64) -> f64 {
    x as f32 as f64
}

/// ‖a − b‖ / ‖b‖ with a in f32 and the reference b in f64.
fn rel_err(a: &[f32], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    let num: f64 = a
        .iter()
        .zip(b)
        .map(|(&x, &y)| (x as f64 - y) * (x as f64 - y))
        .sum::<f64>()
        .sqrt();
    let den: f64 = b.iter().map(|y| y * y).sum::<f64>().sqrt();
    assert!(den > 0.0 && num.is_finite(), "degenerate comparison");
    num / den
}

fn cast_pol(p: &GaussianMlp<f64>) -> GaussianMlp<f32> {
    GaussianMlp::new(
        p.arch().clone(),
        p.params().iter().map(|&x| x as f32).collect(),
    )
    .unwrap()
}

fn cast_samples(d: &Samples<f64>) -> Samples<f32> {
    let c = |v: &[f64]| v.iter().map(|&x| x as f32).collect();
    Samples {
        n: d.n,
        obs: c(&d.obs),
        actions: c(&d.actions),
        adv: c(&d.adv),
    }
}

/// A policy of shape `arch` (Xavier weights, small random biases, log-std around `log_std`),
/// rounded to f32 values.
fn policy(arch: Arch, log_std: f64, seed: u64) -> GaussianMlp<f64> {
    let mut pol = GaussianMlp::<f64>::init(arch, log_std, seed).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
    let blocks = pol.blocks();
    for (name, off, shape) in blocks {
        let len: usize = shape.iter().product();
        let jitter = if name.ends_with("weight") { 0.0 } else { 0.1 };
        for x in &mut pol.params_mut()[off..off + len] {
            *x += rng.gen_range(-jitter..=jitter);
        }
    }
    for x in pol.params_mut() {
        *x = r32(*x);
    }
    pol
}

/// N samples as the rollouts produce them: observations in [−1, 1], actions drawn from the
/// policy, advantages normalised to zero mean and unit variance; all rounded to f32 values.
fn samples(pol: &GaussianMlp<f64>, n: usize, seed: u64) -> Samples<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let d = pol.arch().obs_dim;
    let obs: Vec<f64> = (0..n * d).map(|_| r32(rng.gen_range(-1.0..1.0))).collect();
    let fwd = pol.forward(&obs, n).unwrap();
    let actions = pol.sample(&fwd, &mut rng).into_iter().map(r32).collect();
    let mut adv: Vec<f64> = (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect();
    pcm_maml::returns::normalize(&mut adv);
    Samples {
        n,
        obs,
        actions,
        adv: adv.into_iter().map(r32).collect(),
    }
}

fn direction(len: usize, seed: u64) -> Vec<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..len).map(|_| r32(rng.gen_range(-1.0..1.0))).collect()
}

/// Relative errors of (∇L_in, H·v, F·v) of f32 against f64 on one policy and data set.
fn policy_errors(pol: &GaussianMlp<f64>, d: &Samples<f64>, v: &[f64]) -> [f64; 3] {
    policy_errors_with(cast_pol(pol), pol, d, v)
}

/// [`policy_errors`] with the f32 policy given (the control test perturbs it).
fn policy_errors_with(
    pol32: GaussianMlp<f32>,
    pol: &GaussianMlp<f64>,
    d: &Samples<f64>,
    v: &[f64],
) -> [f64; 3] {
    let d32 = cast_samples(d);
    let v32: Vec<f32> = v.iter().map(|&x| x as f32).collect();

    let e64 = inner_eval(pol, d).unwrap();
    let hv64 = pol
        .weighted_nll_hvp(&e64.fwd, &e64.back, &d.actions, &e64.w, v)
        .unwrap();
    let fv64 = pol.fisher_vp(&e64.fwd, v).unwrap();

    let e32 = inner_eval(&pol32, &d32).unwrap();
    let hv32 = pol32
        .weighted_nll_hvp(&e32.fwd, &e32.back, &d32.actions, &e32.w, &v32)
        .unwrap();
    let fv32 = pol32.fisher_vp(&e32.fwd, &v32).unwrap();

    [
        rel_err(&e32.grad, &e64.grad),
        rel_err(&hv32, &hv64),
        rel_err(&fv32, &fv64),
    ]
}

/// Worst (∇L_in, H·v, F·v) errors over [`SEEDS`] under `path`.
fn worst_policy_errors(arch: &Arch, n: usize, log_std: f64, path: KernelPath) -> [f64; 3] {
    worst_policy_errors_scaled(arch, n, log_std, 1.0, path)
}

/// [`worst_policy_errors`] with the weights and biases multiplied by `scale` (saturating the
/// tanh units) and the log-std set to exactly `log_std`.
fn worst_policy_errors_scaled(
    arch: &Arch,
    n: usize,
    log_std: f64,
    scale: f64,
    path: KernelPath,
) -> [f64; 3] {
    with_kernel_path(path, || {
        let mut worst = [0.0f64; 3];
        for seed in SEEDS {
            let mut pol = policy(arch.clone(), log_std, seed);
            let off = pol.log_std_offset();
            for x in &mut pol.params_mut()[..off] {
                *x = r32(*x * scale);
            }
            pol.params_mut()[off..].fill(r32(log_std));
            let d = samples(&pol, n, 100 + seed);
            let v = direction(pol.n_params(), 200 + seed);
            let e = policy_errors(&pol, &d, &v);
            for (w, x) in worst.iter_mut().zip(e) {
                *w = w.max(x);
            }
        }
        worst
    })
}

fn check(what: &str, path: KernelPath, errs: [f64; 3], bounds: [f64; 3]) {
    let names = ["gradient", "H·v", "F·v"];
    for i in 0..3 {
        eprintln!(
            "{what} [{path:?}]: {} relative error {:.3e} (bound {:.1e})",
            names[i], errs[i], bounds[i]
        );
    }
    for i in 0..3 {
        assert!(
            errs[i] < bounds[i],
            "{what} [{path:?}]: f32 {} relative error {:e} ≥ bound {:e}",
            names[i],
            errs[i],
            bounds[i]
        );
        assert!(
            errs[i] > 1e-9,
            "{what} [{path:?}]: f32 {} agrees with f64 to {:e}: not an f32 computation",
            names[i],
            errs[i]
        );
    }
}

#[test]
fn f32_gradient_hvp_and_fvp_match_f64_on_the_paper_architecture() {
    // 6 → 256 → 256 → 6, N = 200 (20 trajectories of 10 steps), log-std 0 (the default init).
    let arch = Arch::default();
    // Measured worst over seeds 1–20 (AVX-512 machine; both paths gave identical values):
    // gradient 5.8e-7, H·v 5.7e-7, F·v 2.4e-7 (f32 ε = 1.2e-7). Bounds: 10× margin.
    let bounds = PAPER_BOUNDS;
    for path in PATHS {
        check(
            "6→256→256→6, N=200",
            path,
            worst_policy_errors(&arch, 200, 0.0, path),
            bounds,
        );
    }
}

#[test]
fn f32_gradient_hvp_and_fvp_match_f64_on_a_saturated_low_noise_paper_network() {
    // 6 → 256 → 256 → 6, N = 200, weights and biases ×5 (most tanh units saturated, |μ| of
    // order 10) and σ = e⁻² ≈ 0.14 (late in training). The gradient loses accuracy here: it
    // sums w_n (a − μ)/σ² with Σ w_n = 0, and a − μ is a difference of numbers ~|μ|/σ times
    // larger than itself, so its f32 rounding is amplified.
    // Measured worst over seeds 1–20 (both paths identical): gradient 2.1e-5, H·v 1.3e-6,
    // F·v 3.8e-7 (at ×3, σ = e^−1.5, seeds 1–8: gradient 7.1e-6). Bounds: ≥ 10× margin.
    let bounds = [2.5e-4, 1.5e-5, 4e-6];
    for path in PATHS {
        check(
            "6→256→256→6 ×5, σ=e⁻², N=200",
            path,
            worst_policy_errors_scaled(&Arch::default(), 200, -2.0, 5.0, path),
            bounds,
        );
    }
}

#[test]
fn f32_gradient_hvp_and_fvp_match_f64_on_a_small_network() {
    // 3 → 5 → 4 → 2, N = 20, log-std −0.5 (σ ≈ 0.61: larger 1/σ² weights).
    let arch = Arch {
        obs_dim: 3,
        hidden: vec![5, 4],
        act_dim: 2,
    };
    // Measured worst over seeds 1–20 (both paths identical): gradient 3.5e-7, H·v 3.8e-7,
    // F·v 1.9e-7. Bounds: 10× margin, rounded up.
    let bounds = [4e-6, 4e-6, 2e-6];
    for path in PATHS {
        check(
            "3→5→4→2, N=20",
            path,
            worst_policy_errors(&arch, 20, -0.5, path),
            bounds,
        );
    }
}

/// A meta-batch of `n_tasks` (D_i, D'_i) pairs.
fn meta_batch(pol: &GaussianMlp<f64>, n: usize, n_tasks: u64) -> Vec<MetaTask<f64>> {
    (0..n_tasks)
        .map(|i| (samples(pol, n, 300 + i), samples(pol, n, 400 + i)).into())
        .collect()
}

/// Relative errors of the meta-gradient and the meta-Fisher product (f32 vs f64), with every
/// task evaluated on a thread under `path` (a one-thread rayon pool, so that the per-thread
/// kernel setting reaches the `par_iter` over tasks in `MetaProblem`).
fn meta_errors(arch: Arch, n: usize, n_tasks: u64, path: KernelPath) -> [f64; 2] {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    pool.install(|| {
        with_kernel_path(path, || {
            // The setting is in force where the tasks run.
            let seen: Vec<&str> = (0..4).into_par_iter().map(|_| kernel_path()).collect();
            let want = kernel_path();
            assert!(seen.iter().all(|&s| s == want), "{seen:?} vs {want}");
            if path == KernelPath::Fallback {
                assert_eq!(want, "fallback");
            }
            let mut worst = [0.0f64; 2];
            for seed in SEEDS {
                let pol = policy(arch.clone(), -0.2, seed);
                let data = meta_batch(&pol, n, n_tasks);
                let v = direction(pol.n_params(), 500 + seed);
                let (pol32, v32) = (
                    cast_pol(&pol),
                    v.iter().map(|&x| x as f32).collect::<Vec<_>>(),
                );
                let data32: Vec<MetaTask<f32>> = data
                    .iter()
                    .map(|t| (cast_samples(&t.inner[0]), cast_samples(&t.outer)).into())
                    .collect();
                let cfg = TrpoConfig::default();
                let p64 = MetaProblem::new(&pol, &data, &cfg).unwrap();
                let p32 = MetaProblem::new(&pol32, &data32, &cfg).unwrap();
                let e = [
                    rel_err(&p32.gradient().unwrap(), &p64.gradient().unwrap()),
                    rel_err(&p32.fisher_vp(&v32).unwrap(), &p64.fisher_vp(&v).unwrap()),
                ];
                for (w, x) in worst.iter_mut().zip(e) {
                    *w = w.max(x);
                }
            }
            worst
        })
    })
}

fn check_meta(what: &str, path: KernelPath, errs: [f64; 2], bounds: [f64; 2]) {
    let names = ["meta-gradient (I − αH)g", "meta-Fisher product"];
    for i in 0..2 {
        eprintln!(
            "{what} [{path:?}]: {} relative error {:.3e} (bound {:.1e})",
            names[i], errs[i], bounds[i]
        );
    }
    for i in 0..2 {
        assert!(
            errs[i] < bounds[i] && errs[i] > 1e-9,
            "{what} [{path:?}]: f32 {} relative error {:e} outside (1e-9, {:e})",
            names[i],
            errs[i],
            bounds[i]
        );
    }
}

#[test]
fn f32_meta_gradient_and_meta_fisher_match_f64_on_a_small_problem() {
    // 3 → 5 → 4 → 2, 4 tasks of N = 20 inner and 20 outer samples, α = 0.1.
    let arch = Arch {
        obs_dim: 3,
        hidden: vec![5, 4],
        act_dim: 2,
    };
    // Measured worst over seeds 1–20 (both paths identical): meta-gradient 2.6e-7,
    // meta-Fisher 1.3e-7. Bounds: 10× margin, rounded up.
    let bounds = [3e-6, 2e-6];
    for path in PATHS {
        check_meta(
            "meta 3→5→4→2, 4 tasks, N=20",
            path,
            meta_errors(arch.clone(), 20, 4, path),
            bounds,
        );
    }
}

#[test]
fn f32_meta_gradient_and_meta_fisher_match_f64_on_the_paper_architecture() {
    // 6 → 256 → 256 → 6, 2 tasks of N = 200 inner and 200 outer samples, α = 0.1.
    // Measured worst over seeds 1–20 (both paths identical): meta-gradient 4.1e-7,
    // meta-Fisher 2.0e-7. Bounds: 10× margin, rounded up.
    let bounds = [5e-6, 3e-6];
    for path in PATHS {
        check_meta(
            "meta 6→256→256→6, 2 tasks, N=200",
            path,
            meta_errors(Arch::default(), 200, 2, path),
            bounds,
        );
    }
}

#[test]
fn the_fallback_kernels_compute_what_the_default_kernels_compute() {
    // Not a requirement, a finding made visible: the policy uses only `tanh_inplace` (whose
    // AVX2 loop and portable loop are the same source, documented to give the same bits) and
    // `gemm` (faer, not affected by the kernel path), so both paths give the same f32 bits.
    // If this starts failing, the two paths diverged and the bounds above hold per path.
    let pol = policy(Arch::default(), 0.0, 7);
    let d = cast_samples(&samples(&pol, 200, 8));
    let pol32 = cast_pol(&pol);
    let v: Vec<f32> = direction(pol.n_params(), 9)
        .into_iter()
        .map(|x| x as f32)
        .collect();
    let run = |path| {
        with_kernel_path(path, || {
            let e = inner_eval(&pol32, &d).unwrap();
            let hv = pol32
                .weighted_nll_hvp(&e.fwd, &e.back, &d.actions, &e.w, &v)
                .unwrap();
            let fv = pol32.fisher_vp(&e.fwd, &v).unwrap();
            (e.grad, hv, fv)
        })
    };
    let (a, b) = (run(KernelPath::Auto), run(KernelPath::Fallback));
    let differ = |x: &[f32], y: &[f32]| x.iter().zip(y).filter(|(p, q)| p != q).count();
    eprintln!(
        "Auto ({}) vs Fallback: differing entries grad {}, H·v {}, F·v {}",
        with_kernel_path(KernelPath::Auto, kernel_path),
        differ(&a.0, &b.0),
        differ(&a.1, &b.1),
        differ(&a.2, &b.2)
    );
    assert!(a == b, "kernel paths give different f32 derivatives");
}

#[test]
fn the_bounds_catch_an_f32_path_that_is_off_by_one_part_in_ten_thousand() {
    // Control: the f32 side computed at parameters off by a relative 10⁻⁴ (what a kernel with
    // ~10⁻⁴ relative error would do to the activations) must break every policy bound above.
    let pol = policy(Arch::default(), 0.0, 1);
    let d = samples(&pol, 200, 101);
    let v = direction(pol.n_params(), 201);
    let mut rng = ChaCha8Rng::seed_from_u64(77);
    let bad: Vec<f32> = pol
        .params()
        .iter()
        .map(|&x| (x * (1.0 + 1e-4 * rng.gen_range(-1.0..1.0))) as f32)
        .collect();
    let e = policy_errors_with(pol32_from(&pol, bad), &pol, &d, &v);
    eprintln!("perturbed f32 path: relative errors {e:?}");
    let bounds = PAPER_BOUNDS;
    for i in 0..3 {
        assert!(
            e[i] > bounds[i],
            "quantity {i}: {:e} within the bound",
            e[i]
        );
    }
}

fn pol32_from(pol: &GaussianMlp<f64>, params: Vec<f32>) -> GaussianMlp<f32> {
    GaussianMlp::new(pol.arch().clone(), params).unwrap()
}

/// Relative errors (f32 vs f64) of the meta-gradient and meta-Fisher product through K inner
/// steps with Meta-SGD step sizes and a scheduled log-std, worst over `seeds`. The step
/// sizes are f32-representable, so both precisions see the same inputs.
fn multi_step_meta_errors(arch: Arch, n: usize, n_tasks: u64, k: usize, seeds: &[u64]) -> [f64; 2] {
    let mut worst = [0.0f64; 2];
    for &seed in seeds {
        let mut pol = policy(arch.clone(), -0.2, seed);
        let log_std = (0..=k).map(|j| -1.5 - 0.125 * j as f64).collect();
        let mut u =
            InnerUpdate::constant(&pol, k, 0.05, log_std, AdvantageNorm::PerStep, true).unwrap();
        let flat: Vec<f64> = u
            .alpha_flat()
            .iter()
            .zip(direction(pol.n_params() * k, 900 + seed))
            .map(|(&a, r)| ((a * (1.0 + 0.5 * r)) as f32) as f64)
            .collect();
        u.set_alpha_flat(&flat);
        let data: Vec<MetaTask<f64>> = (0..n_tasks)
            .map(|i| MetaTask {
                inner: (0..k as u64)
                    .map(|j| samples(&pol, n, 300 + 10 * i + j))
                    .collect(),
                outer: samples(&pol, n, 400 + i),
            })
            .collect();
        let mut pol32 = cast_pol(&pol);
        pol32.set_inner(Some(u.cast())).unwrap();
        pol.set_inner(Some(u)).unwrap();
        let data32: Vec<MetaTask<f32>> = data
            .iter()
            .map(|t| MetaTask {
                inner: t.inner.iter().map(cast_samples).collect(),
                outer: cast_samples(&t.outer),
            })
            .collect();
        let cfg = TrpoConfig {
            meta_sgd: true,
            ..TrpoConfig::default()
        };
        let p64 = MetaProblem::new(&pol, &data, &cfg).unwrap();
        let p32 = MetaProblem::new(&pol32, &data32, &cfg).unwrap();
        let v = direction(p64.n_meta(), 500 + seed);
        let v32: Vec<f32> = v.iter().map(|&x| x as f32).collect();
        let e = [
            rel_err(&p32.gradient().unwrap(), &p64.gradient().unwrap()),
            rel_err(&p32.fisher_vp(&v32).unwrap(), &p64.fisher_vp(&v).unwrap()),
        ];
        for (w, x) in worst.iter_mut().zip(e) {
            *w = w.max(x);
        }
    }
    worst
}

#[test]
fn f32_multi_step_meta_sgd_products_match_f64() {
    // K = 3 steps of per-parameter step sizes around 0.05, log-std −1.5 … −1.875, per-step
    // normalised advantages; the meta-parameters are (θ, α₀, α₁, α₂). Bounds: the worst
    // measured (AMD EPYC, AVX2; seeds 1–8, the paper network 1–3) times 10, rounded up.
    let small = Arch {
        obs_dim: 3,
        hidden: vec![5, 4],
        act_dim: 2,
    };
    check_meta(
        "meta K=3 Meta-SGD 3→5→4→2, 4 tasks, N=20",
        KernelPath::Auto,
        multi_step_meta_errors(small, 20, 4, 3, &SEEDS),
        MULTI_STEP_SMALL_BOUNDS,
    );
    check_meta(
        "meta K=3 Meta-SGD 6→256→256→6, 2 tasks, N=200",
        KernelPath::Auto,
        multi_step_meta_errors(Arch::default(), 200, 2, 3, &SEEDS[..3]),
        MULTI_STEP_PAPER_BOUNDS,
    );
}
