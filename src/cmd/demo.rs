//! `pcm demo` (in progress).

/// Arguments of `pcm demo`.
#[derive(Debug, clap::Args)]
pub struct Args {}

/// Run the subcommand.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`pcm demo` is not available in this build yet")
}
