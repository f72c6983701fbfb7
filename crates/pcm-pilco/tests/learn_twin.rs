//! Acceptance: PILCO reaches Task 1 on the default twin within a small budget.

use pcm_env::PAPER_TASK_1;
use pcm_pilco::{learn, PilcoConfig};
use pcm_twin::Twin;

/// PILCO on the twin, Task 1 (0, 80, 740) mm, 2 random + 8 learned episodes of H = 10 steps
/// (100 arm steps, the default cost width 50 mm): the SPEC §8 final error x_H − x* of the last
/// learned episode has a max abs error ≤ 10 mm (the paper's metric) and a Euclidean error
/// ≤ 15 mm.
#[test]
fn pilco_reaches_task_1_on_the_twin_within_10_mm() {
    let cfg = PilcoConfig {
        random_episodes: 2,
        episodes: 8,
        seed: 2,
        ..PilcoConfig::default()
    };
    let s = learn(Twin::default(), PAPER_TASK_1.target, &cfg, |r| {
        eprintln!(
            "episode {} steps {} max|e| {:.2} mm ‖e‖ {:.2} mm J {:.3} (measured {:.3}) {:.1} s",
            r.episode,
            r.interaction_steps,
            r.max_abs_error_mm,
            r.euclidean_error_mm,
            r.predicted_cost,
            r.measured_cost,
            r.wall_s
        )
    })
    .unwrap();
    assert_eq!(s.interaction_steps, 100);
    assert_eq!(s.curve.len(), 8);
    assert!(
        s.max_abs_error_mm <= 10.0 && s.euclidean_error_mm <= 15.0,
        "final error {:?} mm (max abs {:.2} mm, Euclidean {:.2} mm)",
        s.final_error_mm,
        s.max_abs_error_mm,
        s.euclidean_error_mm
    );
}
