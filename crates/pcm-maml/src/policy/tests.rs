//! Derivative checks of the policy in f64 against central finite differences.

use super::*;
use rand::SeedableRng;

/// A small random problem: policy 3 → 5 → 4 → 2, N = 7 samples, weights of both signs.
pub(crate) struct Problem {
    pub pol: GaussianMlp<f64>,
    pub obs: Vec<f64>,
    pub act: Vec<f64>,
    pub w: Vec<f64>,
    pub n: usize,
}

pub(crate) fn problem(seed: u64) -> Problem {
    let arch = Arch {
        obs_dim: 3,
        hidden: vec![5, 4],
        act_dim: 2,
    };
    let mut pol = GaussianMlp::<f64>::init(arch, -0.3, seed).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed + 100);
    // Non-zero biases and distinct log-stds so every term is exercised.
    for v in pol.params_mut() {
        *v += rng.gen_range(-0.3..0.3);
    }
    let n = 7;
    let obs = (0..n * 3).map(|_| rng.gen_range(-1.0..1.0)).collect();
    let act = (0..n * 2).map(|_| rng.gen_range(-1.5..1.5)).collect();
    let w = (0..n)
        .map(|_| rng.gen_range(-1.0..1.0) / n as f64)
        .collect();
    Problem {
        pol,
        obs,
        act,
        w,
        n,
    }
}

pub(crate) fn rand_vec(len: usize, seed: u64) -> Vec<f64> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..len).map(|_| rng.gen_range(-1.0..1.0)).collect()
}

pub(crate) fn rel_err(a: &[f64], b: &[f64]) -> f64 {
    let num: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt();
    let den: f64 = b.iter().map(|y| y * y).sum::<f64>().sqrt().max(1e-12);
    num / den
}

fn shifted(p: &GaussianMlp<f64>, v: &[f64], eps: f64) -> GaussianMlp<f64> {
    let q: Vec<f64> = p.params().iter().zip(v).map(|(a, b)| a + eps * b).collect();
    p.with_params(q).unwrap()
}

fn nll(pr: &Problem, p: &GaussianMlp<f64>) -> f64 {
    let f = p.forward(&pr.obs, pr.n).unwrap();
    let lp = p.log_prob(&f, &pr.act).unwrap();
    -lp.iter().zip(&pr.w).map(|(l, w)| l * w).sum::<f64>()
}

fn grad(pr: &Problem, p: &GaussianMlp<f64>) -> Vec<f64> {
    let f = p.forward(&pr.obs, pr.n).unwrap();
    p.weighted_nll_grad(&f, &pr.act, &pr.w).unwrap().1
}

#[test]
fn log_prob_matches_the_gaussian_density() {
    let pr = problem(1);
    let f = pr.pol.forward(&pr.obs, pr.n).unwrap();
    let lp = pr.pol.log_prob(&f, &pr.act).unwrap();
    let ls = &pr.pol.params()[pr.pol.log_std_offset()..];
    for s in 0..pr.n {
        let mut want = 0.0;
        for j in 0..2 {
            let sig = ls[j].exp();
            let d = pr.act[s * 2 + j] - f.mu[s * 2 + j];
            want +=
                -(d * d) / (2.0 * sig * sig) - sig.ln() - 0.5 * (2.0 * std::f64::consts::PI).ln();
        }
        assert!((lp[s] - want).abs() < 1e-12, "{} vs {want}", lp[s]);
    }
}

#[test]
fn gradient_matches_finite_differences() {
    for seed in [1, 2] {
        let pr = problem(seed);
        let g = grad(&pr, &pr.pol);
        let eps = 1e-5;
        let fd: Vec<f64> = (0..pr.pol.n_params())
            .map(|i| {
                let mut e = vec![0.0; pr.pol.n_params()];
                e[i] = 1.0;
                (nll(&pr, &shifted(&pr.pol, &e, eps)) - nll(&pr, &shifted(&pr.pol, &e, -eps)))
                    / (2.0 * eps)
            })
            .collect();
        let r = rel_err(&g, &fd);
        assert!(r < 1e-6, "seed {seed}: relative error {r}");
    }
}

#[test]
fn hessian_vector_product_matches_finite_differences_on_every_block() {
    let pr = problem(3);
    let f = pr.pol.forward(&pr.obs, pr.n).unwrap();
    let (_, _, back) = pr.pol.weighted_nll_grad(&f, &pr.act, &pr.w).unwrap();
    let full = rand_vec(pr.pol.n_params(), 7);
    let mut directions = vec![full.clone()];
    for (_, off, shape) in pr.pol.blocks() {
        let len: usize = shape.iter().product();
        let mut v = vec![0.0; pr.pol.n_params()];
        v[off..off + len].copy_from_slice(&full[off..off + len]);
        directions.push(v);
    }
    let eps = 1e-5;
    for (bi, v) in directions.iter().enumerate() {
        let hv = pr
            .pol
            .weighted_nll_hvp(&f, &back, &pr.act, &pr.w, v)
            .unwrap();
        let gp = grad(&pr, &shifted(&pr.pol, v, eps));
        let gm = grad(&pr, &shifted(&pr.pol, v, -eps));
        let fd: Vec<f64> = gp
            .iter()
            .zip(&gm)
            .map(|(a, b)| (a - b) / (2.0 * eps))
            .collect();
        let r = rel_err(&hv, &fd);
        assert!(r < 1e-6, "direction {bi}: relative error {r}");
    }
}

#[test]
fn fisher_vector_product_is_the_hessian_of_the_mean_kl() {
    let pr = problem(4);
    let f0 = pr.pol.forward(&pr.obs, pr.n).unwrap();
    let kl = |p: &GaussianMlp<f64>| {
        let f = p.forward(&pr.obs, pr.n).unwrap();
        mean_kl(&f0.mu, &f0.log_std, &f)
    };
    let v = rand_vec(pr.pol.n_params(), 9);
    let fv = pr.pol.fisher_vp(&f0, &v).unwrap();
    let eps = 1e-4;
    let np = pr.pol.n_params();
    let fd: Vec<f64> = (0..np)
        .map(|i| {
            let mut u = v.iter().map(|x| x * eps).collect::<Vec<_>>();
            let at = |su: f64, sv: f64| {
                let mut q = pr.pol.params().to_vec();
                for (j, qj) in q.iter_mut().enumerate() {
                    *qj += sv * u[j];
                }
                q[i] += su * eps;
                kl(&pr.pol.with_params(q).unwrap())
            };
            let val =
                (at(1.0, 1.0) - at(1.0, -1.0) - at(-1.0, 1.0) + at(-1.0, -1.0)) / (4.0 * eps * eps);
            u.clear();
            val
        })
        .collect();
    let r = rel_err(&fv, &fd);
    assert!(r < 1e-6, "relative error {r}");
    // And the KL is zero with zero gradient at the current point.
    assert!(kl(&pr.pol).abs() < 1e-15);
}

#[test]
fn bad_shapes_are_errors() {
    let pr = problem(5);
    assert!(pr.pol.forward(&pr.obs[1..], pr.n).is_err());
    let f = pr.pol.forward(&pr.obs, pr.n).unwrap();
    assert!(pr.pol.log_prob(&f, &pr.act[1..]).is_err());
    assert!(pr.pol.weighted_nll_grad(&f, &pr.act, &pr.w[1..]).is_err());
    assert!(pr.pol.fisher_vp(&f, &[1.0]).is_err());
    assert!(pr.pol.with_params(vec![0.0; 3]).is_err());
    let bad = Arch {
        obs_dim: 0,
        hidden: vec![4],
        act_dim: 2,
    };
    assert!(GaussianMlp::<f64>::init(bad, 0.0, 1).is_err());
}

#[test]
fn log_std_is_clamped_at_one_micro() {
    let pr = problem(6);
    let mut p = pr.pol.clone();
    let off = p.log_std_offset();
    p.params_mut()[off] = -50.0;
    let f = p.forward(&pr.obs, pr.n).unwrap();
    assert!((f.log_std[0] - MIN_LOG_STD).abs() < 1e-12);
    assert!(!f.log_std_active[0] && f.log_std_active[1]);
    let (_, g, _) = p.weighted_nll_grad(&f, &pr.act, &pr.w).unwrap();
    assert_eq!(g[off], 0.0);
}

#[test]
fn products_into_a_used_scratch_equal_fresh_ones_bit_for_bit() {
    // One scratch, used first on a network of other widths and another N, then on `pr`;
    // outputs pre-filled with NaN: every entry must be written, and equal the fresh call's.
    let pr = problem(21);
    let other = {
        let arch = Arch {
            obs_dim: 3,
            hidden: vec![9, 2, 6],
            act_dim: 2,
        };
        let pol = GaussianMlp::<f64>::init(arch, 0.2, 5).unwrap();
        let n = 11;
        let obs = rand_vec(n * 3, 6);
        let act = rand_vec(n * 2, 7);
        let w = rand_vec(n, 8);
        (pol, obs, act, w, n)
    };
    let mut scratch = ProductScratch::default();
    let (op, oo, oa, ow, on) = &other;
    let ofwd = op.forward(oo, *on).unwrap();
    let (_, _, oback) = op.weighted_nll_grad(&ofwd, oa, ow).unwrap();
    let ov = rand_vec(op.n_params(), 9);
    let mut junk = vec![f64::NAN; op.n_params()];
    op.weighted_nll_hvp_into(&ofwd, &oback, oa, ow, &ov, &mut scratch, &mut junk)
        .unwrap();
    op.fisher_vp_into(&ofwd, &ov, &mut scratch, &mut junk)
        .unwrap();

    let fwd = pr.pol.forward(&pr.obs, pr.n).unwrap();
    let (_, _, back) = pr.pol.weighted_nll_grad(&fwd, &pr.act, &pr.w).unwrap();
    for seed in [30, 31] {
        let v = rand_vec(pr.pol.n_params(), seed);
        let mut hv = vec![f64::NAN; v.len()];
        pr.pol
            .weighted_nll_hvp_into(&fwd, &back, &pr.act, &pr.w, &v, &mut scratch, &mut hv)
            .unwrap();
        let fresh = pr
            .pol
            .weighted_nll_hvp(&fwd, &back, &pr.act, &pr.w, &v)
            .unwrap();
        assert_eq!(hv, fresh);
        let mut fv = vec![f64::NAN; v.len()];
        pr.pol
            .fisher_vp_into(&fwd, &v, &mut scratch, &mut fv)
            .unwrap();
        assert_eq!(fv, pr.pol.fisher_vp(&fwd, &v).unwrap());
        let mut rf = RForward::default();
        op.r_forward_into(&ofwd, &ov, &mut rf).unwrap();
        pr.pol.r_forward_into(&fwd, &v, &mut rf).unwrap();
        let fresh_rf = pr.pol.r_forward(&fwd, &v).unwrap();
        assert_eq!(rf.r_mu, fresh_rf.r_mu);
        assert_eq!(rf.r_hidden, fresh_rf.r_hidden);
    }
    // Wrong output lengths are shape errors, not panics.
    let v = rand_vec(pr.pol.n_params(), 32);
    let mut short = vec![0.0; v.len() - 1];
    assert!(pr
        .pol
        .fisher_vp_into(&fwd, &v, &mut scratch, &mut short)
        .is_err());
}
