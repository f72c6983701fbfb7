//! The error type of pcm-maml.

use thiserror::Error;

/// Errors of policy, training and adaptation.
#[derive(Debug, Error)]
pub enum MamlError {
    /// A slice or file had the wrong size.
    #[error("shape mismatch in {what}: expected {expected}, got {got}")]
    Shape {
        /// What was passed.
        what: &'static str,
        /// The size required.
        expected: usize,
        /// The size passed.
        got: usize,
    },
    /// An invalid configuration value (the message names the field and the value).
    #[error("invalid configuration: {0}")]
    Config(String),
    /// A checkpoint or policy file that cannot be used (missing, corrupt, other architecture).
    #[error("checkpoint {path}: {reason}")]
    Checkpoint {
        /// The file or directory.
        path: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A NaN or ±inf appeared in a loss, gradient or step (the update was rejected).
    #[error("non-finite {0}")]
    NonFinite(String),
    /// The environment or its dynamics failed; the environment's error is kept (through it a
    /// hardware backend's own error: see `pcm_core::DynamicsError::backend`).
    #[error("environment: {0}")]
    Env(#[from] pcm_env::EnvError),
    /// Writing the training log failed.
    #[error("log: {0}")]
    Log(#[from] pcm_log::LogError),
    /// The optimiser refused a step (a length mismatch between parameters and gradient).
    #[error("optimiser: {0}")]
    Optimiser(#[from] pcm_num::NumError),
    /// A configuration could not be turned into JSON for a file's metadata.
    #[error("configuration to JSON: {0}")]
    Json(#[from] serde_json::Error),
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The underlying error.
        source: std::io::Error,
    },
}
