//! `pcm run-hw` (in progress).

/// Arguments of `pcm run-hw`.
#[derive(Debug, clap::Args)]
pub struct Args {}

/// Run the subcommand.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`pcm run-hw` is not available in this build yet")
}
