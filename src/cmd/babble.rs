//! `pcm babble` (in progress).

/// Arguments of `pcm babble`.
#[derive(Debug, clap::Args)]
pub struct Args {}

/// Run the subcommand.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`pcm babble` is not available in this build yet")
}
