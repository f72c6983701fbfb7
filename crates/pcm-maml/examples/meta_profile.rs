//! Where the time of one meta-iteration at `MamlConfig::default()` (or the `train` fields
//! over it) goes (issue "Performance near the machine's limit", bench/results/perf.md).
//!
//! ```text
//! cargo run --release -p pcm-maml --example meta_profile -- [dynamics=twin|SURROGATE_DIR] [iterations=4] [split=1] [reps=3] [fvp_only=0]
//!     [train='TOML of MamlConfig fields']
//! ```
//!
//! First `iterations` whole meta-iterations through [`Trainer::iterate`] (the first one is
//! reported apart as the warm-up; the figures are the median of the rest). With `split=1` the
//! outer step of one further iteration is taken apart: the K + 1 rollout phases, the inner
//! gradients and the baseline fits, replayed here with the trainer's seeds; then
//! `MetaProblem::new`, the meta-gradient, one meta-Fisher product, one line-search
//! evaluation, each repeated and timed, and the single-task operations (H·v, F·v, forward,
//! backward at N = 200) on one thread. `fvp_only=R` stops after the rollouts and runs R
//! meta-Fisher products alone (for `perf record`).

use pcm_env::{DynamicsSource, Task};
use pcm_maml::meta::inner_eval;
use pcm_maml::rollout::derive_seed;
use pcm_maml::{
    rollout, trpo_step, ActionMode, GaussianMlp, MamlConfig, MamlError, MetaProblem, MetaTask,
    Samples, Trainer,
};
use pcm_twin::TwinConfig;
use std::collections::HashMap;
use std::time::Instant;

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    if v.is_empty() {
        return f64::NAN;
    }
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        0.5 * (v[m - 1] + v[m])
    }
}

fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_default()
}

/// CPU time of this process so far (all threads, user + system), s, from /proc/self/stat
/// (clock ticks of 10 ms): on a loaded machine a steadier measure of work than wall time.
fn cpu() -> f64 {
    let s = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let rest = s.rsplit_once(')').map(|(_, r)| r).unwrap_or("");
    let f: Vec<&str> = rest.split_whitespace().collect();
    let tick = |i: usize| f.get(i).and_then(|x| x.parse::<f64>().ok()).unwrap_or(0.0);
    // Fields 14 and 15 (utime, stime) are the 12th and 13th after the command name.
    (tick(11) + tick(12)) / 100.0
}

/// Median wall time of `reps` calls of `f`, s (and the mean CPU time per call beside it, in
/// the static below).
fn time<R>(reps: usize, mut f: impl FnMut() -> R) -> f64 {
    let c0 = cpu();
    let mut t: Vec<f64> = (0..reps)
        .map(|_| {
            let t0 = Instant::now();
            std::hint::black_box(f());
            t0.elapsed().as_secs_f64()
        })
        .collect();
    LAST_CPU.with(|c| c.set((cpu() - c0) / reps as f64));
    median(&mut t)
}

thread_local! {
    static LAST_CPU: std::cell::Cell<f64> = const { std::cell::Cell::new(0.0) };
}

/// The CPU time per call of the last [`time`], s.
fn last_cpu() -> f64 {
    LAST_CPU.with(|c| c.get())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let kv: HashMap<String, String> = std::env::args()
        .skip(1)
        .map(|a| match a.split_once('=') {
            Some((k, v)) => Ok((k.to_string(), v.to_string())),
            None => Err(format!("argument {a:?}: expected key=value")),
        })
        .collect::<Result<_, _>>()?;
    let get = |k: &str, d: &str| kv.get(k).cloned().unwrap_or_else(|| d.to_string());
    let iters: usize = get("iterations", "4").parse()?;
    let split = get("split", "1") == "1";
    let backend = DynamicsSource::open(&get("dynamics", "twin"), TwinConfig::default())?;
    let make = |n: usize| -> Result<_, MamlError> { Ok(backend.batch(n)?) };
    let mut cfg: MamlConfig = toml::from_str(&get("train", ""))?;
    cfg.iterations = usize::MAX;
    let mut tr = Trainer::new(cfg.clone(), backend.workspace().clone(), make)?;
    println!(
        "dynamics: {}; threads {}; load {}",
        backend.describe(),
        rayon::current_num_threads(),
        loadavg()
    );
    let (mut roll, mut trpo, mut total, mut cpus) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for i in 0..iters {
        let c0 = cpu();
        let m = tr.iterate()?;
        let c = cpu() - c0;
        println!(
            "iteration {i}: rollouts {:.3} s, trpo {:.3} s (cg {} it, ls {}), total {:.3} s, \
             CPU {c:.2} s, post {:.3}, load {}",
            m.rollout_s,
            m.trpo_s,
            m.step.cg_iterations,
            m.step.ls_steps,
            m.time_s,
            m.post_return,
            loadavg()
        );
        if i > 0 || iters == 1 {
            roll.push(m.rollout_s);
            trpo.push(m.trpo_s);
            total.push(m.time_s);
            cpus.push(c);
        }
    }
    println!(
        "median over {} iterations: rollouts {:.3} s, trpo {:.3} s, total {:.3} s, CPU {:.2} s",
        total.len(),
        median(&mut roll),
        median(&mut trpo),
        median(&mut total),
        median(&mut cpus)
    );
    if !split {
        return Ok(());
    }

    // The rollouts of one iteration, phase by phase (the trainer's loop, with timers).
    let it = tr.iteration() as u64;
    let tasks: Vec<Task> = cfg.tasks.sample(
        backend.workspace(),
        cfg.meta_batch,
        derive_seed(cfg.seed, &[it, u64::MAX]),
    )?;
    let pol = tr.policy().clone();
    let update = pol.inner().expect("a meta-policy").clone();
    let k_steps = update.steps();
    let mut t_phase = vec![0.0; k_steps + 1];
    let (mut t_samples, mut t_grad) = (0.0, 0.0);
    let mut data = Vec::new();
    let t_all = Instant::now();
    let c_all = cpu();
    for (i, task) in tasks.iter().enumerate() {
        let mut env = pcm_env::VecEnv::new(
            backend.batch(cfg.trajectories)?,
            cfg.env,
            &vec![*task; cfg.trajectories],
        )?;
        let i = i as u64;
        let mut cur = pol.clone();
        update.prepare(0, &mut cur);
        let mut inner = Vec::new();
        for (k, t_k) in t_phase.iter_mut().enumerate() {
            let t0 = Instant::now();
            let r = rollout(
                &mut env,
                &cur,
                derive_seed(cfg.seed, &[it, i, 2 * k as u64]),
                ActionMode::Sample(derive_seed(cfg.seed, &[it, i, 2 * k as u64 + 1])),
            )?;
            *t_k += t0.elapsed().as_secs_f64();
            let t0 = Instant::now();
            let norm = if k < k_steps {
                update.advantage_norm()
            } else {
                cfg.advantage_norm
            };
            let d: Samples<f32> = r.to_samples(cfg.gamma, cfg.gae_lambda, norm)?;
            t_samples += t0.elapsed().as_secs_f64();
            if k == k_steps {
                data.push(MetaTask { inner, outer: d });
                break;
            }
            let t0 = Instant::now();
            let ev = inner_eval(&cur, &d)?;
            cur = cur.with_params(update.apply(k, &cur, &ev.grad, 1.0))?;
            t_grad += t0.elapsed().as_secs_f64();
            inner.push(d);
        }
    }
    let seq = t_all.elapsed().as_secs_f64();
    println!(
        "one iteration's rollouts, sequential on one thread ({} tasks): total {seq:.3} s (CPU {:.2} s)",
        tasks.len(),
        cpu() - c_all
    );
    for (k, t) in t_phase.iter().enumerate() {
        println!("  rollout phase {k}: {t:.3} s");
    }
    println!("  returns + baseline fits + advantages: {t_samples:.4} s");
    println!("  inner gradients and steps: {t_grad:.4} s");

    // The outer step, part by part (all tasks in parallel as in trpo_step).
    let tcfg = cfg.trpo();
    let reps: usize = get("reps", "3").parse()?;
    let t_new = time(reps, || {
        MetaProblem::new(&pol, &data, &tcfg).map(|p| p.loss())
    });
    let c_new = last_cpu();
    let prob = MetaProblem::new(&pol, &data, &tcfg)?;
    let fvp_only: usize = get("fvp_only", "0").parse()?;
    if fvp_only > 0 {
        // For `perf record`: nothing but meta-Fisher products from here on.
        let g = prob.gradient()?;
        let t = time(fvp_only, || prob.fisher_vp(&g));
        println!(
            "{fvp_only} meta-Fisher products: median {t:.4} s, CPU {:.3} s each",
            last_cpu()
        );
        return Ok(());
    }
    let t_gradient = time(reps, || prob.gradient());
    let c_gradient = last_cpu();
    let g = prob.gradient()?;
    let t_fvp = time(reps, || prob.fisher_vp(&g));
    let c_fvp = last_cpu();
    let phi = prob.params();
    let gn = g.iter().map(|x| x * x).sum::<f32>().sqrt().max(1e-30);
    let cand: Vec<f32> = phi
        .iter()
        .zip(&g)
        .map(|(&p, &x)| p - 1e-3 * x / gn)
        .collect();
    let t_eval = time(reps, || prob.evaluate(&cand));
    let c_eval = last_cpu();
    let mut pol2 = pol.clone();
    let t0 = Instant::now();
    let c0 = cpu();
    let rep = trpo_step(&mut pol2, &data, &tcfg)?;
    let t_step = t0.elapsed().as_secs_f64();
    let c_step = cpu() - c0;
    println!(
        "outer step (parallel over tasks), medians of {reps} (CPU s per call): MetaProblem::new \
         {t_new:.4} s ({c_new:.3}), gradient {t_gradient:.4} s ({c_gradient:.3}), one F·v \
         {t_fvp:.4} s ({c_fvp:.3}), one line-search trial {t_eval:.4} s ({c_eval:.3}); \
         trpo_step CPU {c_step:.2} s"
    );
    // One product per CG iteration (sᵀFs comes from CG's residual; before that fix, one more).
    let products = rep.cg_iterations;
    println!(
        "trpo_step {t_step:.3} s: cg {} iterations = {products} F·v \
         ≈ {:.3} s, ls {} trials ≈ {:.3} s; load {}",
        rep.cg_iterations,
        products as f64 * t_fvp,
        rep.ls_steps,
        rep.ls_steps as f64 * t_eval,
        loadavg()
    );

    // Single-task operations on one thread, N = 200.
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    pool.install(|| -> Result<(), MamlError> {
        let d = &data[0].inner[0];
        let mut p0: GaussianMlp<f32> = pol.clone();
        update.prepare(0, &mut p0);
        let ev = inner_eval(&p0, d)?;
        let v: Vec<f32> = ev.grad.clone();
        let r = 20;
        let t_fwd = time(r, || p0.forward(&d.obs, d.n));
        let t_bwd = time(r, || p0.weighted_nll_grad(&ev.fwd, &d.actions, &ev.w));
        let t_hvp = time(r, || {
            p0.weighted_nll_hvp(&ev.fwd, &ev.back, &d.actions, &ev.w, &v)
        });
        let t_f = time(r, || p0.fisher_vp(&ev.fwd, &v));
        let t_fvp1 = time(3, || prob.fisher_vp(&g));
        // The 256 × 256 layer's products at N rows, as H·v and F·v call them.
        let (n, h) = (d.n, 256);
        let a: Vec<f32> = (0..n * h).map(|i| (i % 7) as f32 * 0.1).collect();
        let w: Vec<f32> = (0..h * h).map(|i| (i % 5) as f32 * 0.1).collect();
        let mut c = vec![0.0f32; n * h];
        let mut cw = vec![0.0f32; h * h];
        use pcm_num::{gemm, Par, View, ViewMut};
        let flop = 2.0 * (n * h * h) as f64;
        let t_nt = time(r, || {
            gemm(
                1.0,
                View::new(&a, n, h),
                View::new(&w, h, h).t(),
                1.0,
                ViewMut::new(&mut c, n, h),
                Par::Seq,
            )
        });
        let t_nn = time(r, || {
            gemm(
                1.0,
                View::new(&a, n, h),
                View::new(&w, h, h),
                0.0,
                ViewMut::new(&mut c, n, h),
                Par::Seq,
            )
        });
        let t_tn = time(r, || {
            gemm(
                1.0,
                View::new(&a, n, h).t(),
                View::new(&a, n, h),
                1.0,
                ViewMut::new(&mut cw, h, h),
                Par::Seq,
            )
        });
        println!(
            "one {n}×{h}×{h} GEMM: h Wᵀ {:.0} µs ({:.1} GFLOP/s), d W {:.0} µs ({:.1}), dᵀ h {:.0} µs ({:.1})",
            t_nt * 1e6,
            flop / t_nt * 1e-9,
            t_nn * 1e6,
            flop / t_nn * 1e-9,
            t_tn * 1e6,
            flop / t_tn * 1e-9
        );
        println!(
            "one thread, N = {}: forward {:.0} µs, backward {:.0} µs, H·v {:.0} µs, F·v {:.0} µs; \
             one meta-Fisher product over {} tasks {:.4} s",
            d.n,
            t_fwd * 1e6,
            t_bwd * 1e6,
            t_hvp * 1e6,
            t_f * 1e6,
            data.len(),
            t_fvp1
        );
        Ok(())
    })?;
    Ok(())
}
