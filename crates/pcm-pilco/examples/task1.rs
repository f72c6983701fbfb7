//! PILCO on the default twin for Task 1, settings from the environment (for tuning):
//! `PILCO_WIDTH` (mm), `PILCO_EPISODES`, `PILCO_RANDOM`, `PILCO_SEED`, `PILCO_POINTS`.

use pcm_pilco::{learn, PilcoConfig};

fn var<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn main() -> Result<(), pcm_pilco::PilcoError> {
    let d = PilcoConfig::default();
    let cfg = PilcoConfig {
        cost_width_mm: var("PILCO_WIDTH", d.cost_width_mm),
        episodes: var("PILCO_EPISODES", d.episodes),
        random_episodes: var("PILCO_RANDOM", d.random_episodes),
        seed: var("PILCO_SEED", d.seed),
        max_points: var("PILCO_POINTS", d.max_points),
        env: pcm_env::EnvConfig {
            delta_u_max_kpa: var("PILCO_DU", d.env.delta_u_max_kpa),
            ..d.env
        },
        ..d
    };
    let s = learn(
        pcm_twin::Twin::default(),
        pcm_env::PAPER_TASK_1.target,
        &cfg,
        |r| {
            println!(
            "episode {:2} steps {:4} max|e| {:7.2} mm ‖e‖ {:7.2} mm J {:.3} (measured {:.3}) evals {} {:.1} s {}",
            r.episode,
            r.interaction_steps,
            r.max_abs_error_mm,
            r.euclidean_error_mm,
            r.predicted_cost,
            r.measured_cost,
            r.policy_evals,
            r.wall_s,
            r.optimizer_warning.as_deref().unwrap_or("")
        )
        },
    )?;
    println!(
        "final {:?} positions {:?}",
        s.final_error_mm, s.final_positions
    );
    Ok(())
}
