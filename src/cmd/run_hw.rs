//! `pcm run-hw`: the real arm (or the emulated device) over Modbus RTU and a UDP tracker, behind
//! the safety supervisor (SPEC §10). Every subcommand writes an MCAP log (SPEC §9), raw serial
//! frames included.

mod babble;
mod control;
mod emulate;
mod finetune;
mod session;

use std::path::PathBuf;

/// Arguments of `pcm run-hw`.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    command: Command,
}

/// Options every `run-hw` subcommand takes.
#[derive(Debug, Clone, clap::Args)]
pub struct Common {
    /// Hardware config (TOML, see config/hw-example.toml) [default: the built-in defaults].
    #[arg(long, value_name = "FILE.toml")]
    pub config: Option<PathBuf>,
    /// Serial port, overriding `serial.port` (e.g. the path `pcm run-hw emulate` prints).
    #[arg(long, value_name = "PATH")]
    pub port: Option<String>,
    /// Tracker address, overriding `tracker.bind` (where the driver listens / the emulator sends).
    #[arg(long, value_name = "ADDR:PORT")]
    pub tracker: Option<String>,
    /// Control period in ms, overriding `control.period_ms`.
    #[arg(long, value_name = "MS")]
    pub period_ms: Option<f64>,
    /// MCAP log of the run [default: run-hw-SUBCOMMAND.mcap, e.g. run-hw-check.mcap].
    #[arg(long, value_name = "FILE.mcap")]
    pub log: Option<PathBuf>,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, clap::Subcommand)]
enum Command {
    /// Connect, read the set-points, pressure sensors and tracker back, and report (writes nothing
    /// to the module).
    Check(session::CheckArgs),
    /// Configure the module watchdog, vent every muscle and verify by read-back.
    Vent(session::VentArgs),
    /// Motor babbling on the arm inside the safety limits; writes a training set (CSV + MCAP).
    Babble(babble::Args),
    /// Run episodes of a policy on the arm towards a target.
    Control(control::Args),
    /// REINFORCE adaptation of a policy on hardware episodes (the paper's sim-to-real step).
    Finetune(finetune::Args),
    /// Serve the register map on a pseudo-terminal, backed by the twin, with fault injection.
    Emulate(emulate::Args),
}

/// Run the subcommand.
///
/// Every subcommand but `emulate` opens the device: the signal handler is installed first, and
/// an exit hold is kept until the subcommand has returned (its device closed or dropped, so
/// vented and verified): the first SIGINT/SIGTERM/SIGHUP stops the loop, and no later one can
/// end the process before the vent. `main` then exits with 128 + the first signal's number.
pub fn run(args: Args) -> anyhow::Result<()> {
    let _hold = match &args.command {
        Command::Emulate(_) => None,
        _ => {
            pcm_signal::install()?;
            Some(pcm_signal::hold_exit())
        }
    };
    match args.command {
        Command::Check(a) => session::check(a),
        Command::Vent(a) => session::vent(a),
        Command::Babble(a) => babble::run(a),
        Command::Control(a) => control::run(a),
        Command::Finetune(a) => finetune::run(a),
        Command::Emulate(a) => emulate::run(a),
    }
}
