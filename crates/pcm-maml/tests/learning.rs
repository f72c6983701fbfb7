//! A small learning check on the twin: meta-training must make the inner step useful and must
//! improve the post-adaptation distance to the target; fails if learning breaks.

use pcm_dynamics::twin::{Twin, TwinConfig};
use pcm_env::ParBatch;
use pcm_maml::{MamlConfig, MamlError, Trainer};

#[test]
fn meta_training_improves_post_adaptation_reaching_on_the_twin() {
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
        ..MamlConfig::default()
    };
    let make =
        |n: usize| -> Result<ParBatch<Twin>, MamlError> { Ok(ParBatch::new(Twin::default(), n)) };
    let mut tr = Trainer::new(cfg, TwinConfig::default(), make).unwrap();
    let mut log = Vec::new();
    while !tr.done() {
        let m = tr.iterate().unwrap();
        eprintln!(
            "it {} pre {:.3} post {:.3} dist {:.1} -> {:.1} accepted {} kl {:.4}",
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
    assert!(accepted >= 6, "only {accepted} of 8 outer steps accepted");
    // The inner REINFORCE step improves the return on (almost) every iteration.
    let gain: f64 = log
        .iter()
        .map(|m| m.post_return - m.pre_return)
        .sum::<f64>()
        / log.len() as f64;
    assert!(gain > 2.0, "mean inner-step gain {gain:.3}");
    // The post-adaptation distance of the last iterations beats the first ones'.
    let first = (log[0].post_distance_mm + log[1].post_distance_mm) / 2.0;
    let last = (log[6].post_distance_mm + log[7].post_distance_mm) / 2.0;
    assert!(
        last < first - 15.0,
        "post-adaptation distance {first:.1} -> {last:.1} mm"
    );
}
