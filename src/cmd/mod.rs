//! One module per `pcm` subcommand: argument parsing and wiring only.

pub mod adapt;
pub mod babble;
pub mod demo;
pub mod inspect;
pub mod meta_train;
pub mod run_hw;
pub mod train_dynamics;
