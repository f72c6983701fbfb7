//! `pcm`: adaptive position control of pneumatic continuum manipulators by MAML
//! meta-reinforcement learning. One module per subcommand under `cmd/`; all logic lives in the
//! library crates under `crates/`.
//!
//! Exit status: 0, 1 on an error, and 128 + the first signal's number (130 SIGINT, 143 SIGTERM,
//! 129 SIGHUP) when a command was stopped by one (`pcm-signal`), after it has stopped, vented
//! the arm and finished its log.

#![forbid(unsafe_code)]

mod cmd;
mod config;
mod paths;
mod progress;

use clap::{Parser, Subcommand};

/// Adaptive position control of a pneumatic continuum manipulator by MAML meta-RL.
///
/// Runs on the embedded physics twin of a two-section pneumatic arm, or on a real arm over
/// Modbus RTU. Start with `pcm demo`.
#[derive(Debug, Parser)]
#[command(name = "pcm", version, about, long_about = None, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Motor babbling on the twin: write a pressure/position dataset (CSV) and its MCAP log.
    Babble(cmd::babble::Args),
    /// Train the LSTM surrogate of the arm's dynamics on a babbling dataset (or evaluate one).
    TrainDynamics(cmd::train_dynamics::Args),
    /// MAML meta-training of the reaching policy over a task distribution of targets.
    MetaTrain(cmd::meta_train::Args),
    /// Adapt a policy (meta-trained or random) to a new target by REINFORCE.
    Adapt(cmd::adapt::Args),
    /// PILCO (GP dynamics, moment matching, L-BFGS) for one target: the Table 2 baseline.
    Pilco(cmd::pilco::Args),
    /// Model-based reference (no learning): IK through a model, then Jacobian feedback on the plant.
    Reference(cmd::reference::Args),
    /// Run on the real arm (or the emulated device): check, vent, babble, control, finetune, emulate.
    RunHw(cmd::run_hw::Args),
    /// Summarise, dump, export or plot an MCAP log (also a cut-off one).
    Inspect(cmd::inspect::Args),
    /// The whole pipeline on the twin: babble, train-dynamics, meta-train, adapt (MAML vs random).
    Demo(cmd::demo::Args),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Babble(a) => cmd::babble::run(a),
        Command::TrainDynamics(a) => cmd::train_dynamics::run(a),
        Command::MetaTrain(a) => cmd::meta_train::run(a),
        Command::Adapt(a) => cmd::adapt::run(a),
        Command::Pilco(a) => cmd::pilco::run(a),
        Command::Reference(a) => cmd::reference::run(a),
        Command::RunHw(a) => cmd::run_hw::run(a),
        Command::Inspect(a) => cmd::inspect::run(a),
        Command::Demo(a) => cmd::demo::run(a),
    };
    // Stopped by SIGINT/SIGTERM/SIGHUP: the command has stopped, vented and finished its log;
    // exit with 128 + the first signal's number, whether it returned Ok or Err.
    if let Some(status) = pcm_signal::exit_status() {
        if let Err(e) = &result {
            eprintln!("error: {e:#}");
        }
        let sig = pcm_signal::first_signal().unwrap_or_default();
        eprintln!(
            "stopped by {} (exit status {status})",
            pcm_signal::signal_name(sig)
        );
        return std::process::ExitCode::from(u8::try_from(status).unwrap_or(1));
    }
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
