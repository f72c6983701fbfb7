//! `pcm inspect` (in progress).

/// Arguments of `pcm inspect`.
#[derive(Debug, clap::Args)]
pub struct Args {}

/// Run the subcommand.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`pcm inspect` is not available in this build yet")
}
