//! One module per `pcm` subcommand: argument parsing and wiring only.

pub mod adapt;
pub mod babble;
pub mod demo;
pub mod inspect;
pub mod meta_train;
pub mod pilco;
pub mod reference;
pub mod run_hw;
pub mod scene;
pub mod train_dynamics;

/// Refuse a target the twin `workspace` does not reach statically, unless `allow` (the
/// commands' `--allow-unreachable`): the error names the nearest reachable point and its
/// distance. With `allow`, an unreachable target only gets that note on stderr.
pub fn check_target(
    target: &[f64; 3],
    workspace: &pcm_twin::TwinConfig,
    allow: bool,
) -> anyhow::Result<()> {
    let task = pcm_env::Task::new(*target);
    match task.check_reachable(workspace, pcm_twin::ik::REACH_TOLERANCE_MM) {
        Ok(()) => Ok(()),
        Err(e @ pcm_env::EnvError::Unreachable { .. }) if allow => {
            eprintln!("warning: {e} (running anyway: --allow-unreachable)");
            Ok(())
        }
        Err(e @ pcm_env::EnvError::Unreachable { .. }) => Err(anyhow::Error::new(e)
            .context("refusing the target (--allow-unreachable runs it anyway)")),
        Err(e) => Err(e.into()),
    }
}
