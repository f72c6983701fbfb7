//! `pcm meta-train` (in progress).

/// Arguments of `pcm meta-train`.
#[derive(Debug, clap::Args)]
pub struct Args {}

/// Run the subcommand.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`pcm meta-train` is not available in this build yet")
}
