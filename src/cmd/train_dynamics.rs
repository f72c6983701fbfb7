//! `pcm train-dynamics` (in progress).

/// Arguments of `pcm train-dynamics`.
#[derive(Debug, clap::Args)]
pub struct Args {}

/// Run the subcommand.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`pcm train-dynamics` is not available in this build yet")
}
