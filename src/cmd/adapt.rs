//! `pcm adapt` (in progress).

/// Arguments of `pcm adapt`.
#[derive(Debug, clap::Args)]
pub struct Args {}

/// Run the subcommand.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`pcm adapt` is not available in this build yet")
}
