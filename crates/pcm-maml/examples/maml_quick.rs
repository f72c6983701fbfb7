//! Quick experiment: meta-train on the twin for a few iterations, then adapt from the meta-init
//! and from a random init to the paper's Task 1. `cargo run --release -p pcm-maml --example
//! maml_quick -- ITERATIONS [META_BATCH] [UPDATES]`.

use pcm_dynamics::twin::{Twin, TwinConfig};
use pcm_env::{ParBatch, VecEnv, PAPER_TASK_1};
use pcm_maml::{adapt, AdaptConfig, GaussianMlp, MamlConfig, MamlError, Trainer};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let iters: usize = args.get(1).map_or(Ok(5), |s| s.parse())?;
    let meta_batch: usize = args.get(2).map_or(Ok(20), |s| s.parse())?;
    let updates: usize = args.get(3).map_or(Ok(30), |s| s.parse())?;
    let cfg = MamlConfig {
        iterations: iters,
        meta_batch,
        ..MamlConfig::default()
    };
    let make =
        |n: usize| -> Result<ParBatch<Twin>, MamlError> { Ok(ParBatch::new(Twin::default(), n)) };
    let mut tr = Trainer::new(cfg.clone(), TwinConfig::default(), make)?;
    while !tr.done() {
        let m = tr.iterate()?;
        println!(
            "it {:3} pre {:8.4} post {:8.4} dist {:6.1}->{:6.1} acc {} kl {:.4} ls {} cg_res {:.2e} roll {:.2}s trpo {:.2}s",
            m.iteration, m.pre_return, m.post_return, m.pre_distance_mm, m.post_distance_mm,
            m.step.accepted, m.step.kl, m.step.ls_steps, m.step.cg_residual, m.rollout_s, m.trpo_s
        );
    }
    for (name, init) in [
        ("maml", tr.policy().clone()),
        (
            "random",
            GaussianMlp::<f32>::init(cfg.arch(), cfg.init_log_std, 12345)?,
        ),
    ] {
        let mut pol = init;
        let acfg = AdaptConfig {
            updates,
            ..AdaptConfig::default()
        };
        let mut env = VecEnv::new(
            ParBatch::new(Twin::default(), 20),
            cfg.env,
            &[PAPER_TASK_1; 20],
        )?;
        let mut ev = VecEnv::new(ParBatch::new(Twin::default(), 1), cfg.env, &[PAPER_TASK_1])?;
        let s = adapt(&mut pol, &mut env, &mut ev, &acfg, |r| {
            if r.update % 5 == 0 {
                println!(
                    "  {name} u {:3} ret {:8.4} eval {:8.4} err {:6.1}",
                    r.update, r.sampled_return, r.eval_return, r.max_abs_error_mm
                );
            }
        })?;
        println!(
            "{name}: to3mm {:?} plateau {} final {:?} wall {:.2}s",
            s.updates_to_3mm, s.updates_to_plateau, s.final_error_mm, s.wall_s
        );
    }
    Ok(())
}
