//! A small learning check on the twin: meta-training must make the inner step useful and must
//! improve the post-adaptation distance to the target; fails if learning breaks.

use pcm_env::ParBatch;
use pcm_maml::{MamlConfig, MamlError, Trainer};
use pcm_twin::{Twin, TwinConfig};

#[test]
fn meta_training_improves_post_adaptation_reaching_on_the_twin() {
    // The paper's one inner step, and the default three Meta-SGD steps.
    for base in [MamlConfig::paper(), MamlConfig::default()] {
        meta_training_improves(base);
    }
}

fn meta_training_improves(base: MamlConfig) {
    let k = base.inner_steps;
    let cfg = MamlConfig {
        iterations: 8,
        meta_batch: 6,
        trajectories: 10,
        hidden: vec![32, 32],
        cg_iters: 8,
        reachable_only: false,
        seed: 3,
        // A smaller box keeps almost all targets reachable without the IK filter.
        tasks: pcm_env::TaskDistribution {
            x_mm: [-100.0, 100.0],
            y_mm: [-100.0, 100.0],
            z_mm: [700.0, 780.0],
            ..Default::default()
        },
        ..base
    };
    let make =
        |n: usize| -> Result<ParBatch<Twin>, MamlError> { Ok(ParBatch::new(Twin::default(), n)) };
    let mut tr = Trainer::new(cfg, TwinConfig::default(), make).unwrap();
    let mut log = Vec::new();
    while !tr.done() {
        let m = tr.iterate().unwrap();
        eprintln!(
            "K = {k}: it {} pre {:.3} post {:.3} dist {:.1} -> {:.1} accepted {} kl {:.4}",
            m.iteration,
            m.pre_return,
            m.post_return,
            m.pre_distance_mm,
            m.post_distance_mm,
            m.step.accepted,
            m.step.kl
        );
        assert!(!m.step.accepted || m.step.kl <= 0.01);
        log.push(m);
    }
    let accepted = log.iter().filter(|m| m.step.accepted).count();
    assert!(
        accepted >= 6,
        "K = {k}: only {accepted} of 8 outer steps accepted"
    );
    // The inner REINFORCE step improves the return on (almost) every iteration.
    let gain: f64 = log
        .iter()
        .map(|m| m.post_return - m.pre_return)
        .sum::<f64>()
        / log.len() as f64;
    assert!(gain > 2.0, "K = {k}: mean inner-step gain {gain:.3}");
    // The post-adaptation distance of the last iterations beats the first ones'.
    let first = (log[0].post_distance_mm + log[1].post_distance_mm) / 2.0;
    let last = (log[6].post_distance_mm + log[7].post_distance_mm) / 2.0;
    assert!(
        last < first - 15.0,
        "K = {k}: post-adaptation distance {first:.1} -> {last:.1} mm"
    );
}

/// Adaptation with the default settings (Adam, per-step advantages, the exploration anneal) on
/// the paper's Task 1 from a random initialisation must bring the final error of the
/// mean-action policy from the transient's ≈ 100 mm down to a few millimetres in 60 updates.
#[test]
fn adaptation_with_the_defaults_reaches_the_paper_task_on_the_twin() {
    use pcm_env::{EnvConfig, VecEnv, PAPER_TASK_1};
    use pcm_maml::{adapt, AdaptConfig, Arch, GaussianMlp};
    let arch = Arch {
        obs_dim: 6,
        hidden: vec![64, 64],
        act_dim: 6,
    };
    let cfg = AdaptConfig {
        updates: 60,
        ..AdaptConfig::default()
    };
    let n = cfg.trajectories;
    let mut best = Vec::new();
    for seed in 0..3u64 {
        let mut pol = GaussianMlp::<f32>::init(arch.clone(), 0.0, seed).unwrap();
        let batch = ParBatch::new(Twin::default(), n);
        let mut env = VecEnv::new(batch, EnvConfig::default(), &vec![PAPER_TASK_1; n]).unwrap();
        let one = ParBatch::new(Twin::default(), 1);
        let mut ev = VecEnv::new(one, EnvConfig::default(), &[PAPER_TASK_1]).unwrap();
        let c = AdaptConfig {
            seed,
            ..cfg.clone()
        };
        let s = adapt(&mut pol, &mut env, &mut ev, &c, |_| {}).unwrap();
        let first = s.records[0].max_abs_error_mm;
        let low = s
            .records
            .iter()
            .map(|r| r.max_abs_error_mm)
            .fold(f64::INFINITY, f64::min);
        let tail = s.records[51..]
            .iter()
            .map(|r| r.max_abs_error_mm)
            .sum::<f64>()
            / 10.0;
        eprintln!(
            "seed {seed}: max|e| {first:.1} -> last 10 mean {tail:.1}, best {low:.1} mm, to 3 mm {:?}",
            s.updates_to_3mm
        );
        assert!(
            first > 30.0,
            "the random policy starts far off: {first:.1} mm"
        );
        best.push((tail, low));
    }
    // Measured: best 2.3–3.1 mm, last-10 mean 13–20 mm over the three seeds (a broken
    // learner stays near 90 mm); the thresholds leave a margin of about 2×.
    for (tail, low) in best {
        assert!(
            tail < 30.0 && low < 6.0,
            "last-10 mean {tail:.1} mm, best {low:.1} mm"
        );
    }
}
