//! Errors of the surrogate: files, data, configuration, training.

use std::path::PathBuf;
use thiserror::Error;

/// Everything that can go wrong loading, training or running the surrogate.
#[derive(Debug, Error)]
pub enum SurrogateError {
    /// A file could not be read or written.
    #[error("{path}: {cause}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        cause: std::io::Error,
    },
    /// The JSON metadata record is not valid JSON or misses/mistypes a field.
    #[error("{path}: invalid metadata: {cause}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The cause.
        cause: serde_json::Error,
    },
    /// The weight file is not a valid safetensors file (e.g. truncated).
    #[error("{path}: not a valid safetensors file ({message}); truncated or corrupt?")]
    SafeTensors {
        /// The file.
        path: PathBuf,
        /// What the safetensors reader said.
        message: String,
    },
    /// The files describe another architecture or an unsupported format.
    #[error("{path}: {message}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A tensor is missing from the weight file.
    #[error("{path}: tensor `{tensor}` is missing")]
    MissingTensor {
        /// The file.
        path: PathBuf,
        /// The tensor name.
        tensor: String,
    },
    /// A tensor has the wrong shape for the architecture in the metadata.
    #[error("{path}: tensor `{tensor}` has shape {found:?}, expected {expected:?}")]
    Shape {
        /// The file.
        path: PathBuf,
        /// The tensor name.
        tensor: String,
        /// The shape the metadata implies.
        expected: Vec<usize>,
        /// The shape in the file.
        found: Vec<usize>,
    },
    /// A tensor has another dtype than F32, or holds NaN/inf.
    #[error("{path}: tensor `{tensor}`: {message}")]
    Tensor {
        /// The file.
        path: PathBuf,
        /// The tensor name.
        tensor: String,
        /// What is wrong.
        message: String,
    },
    /// The data has too few rows for one window (T + 2 rows are needed: T + 1 inputs and the
    /// next position).
    #[error("{what}: {rows} rows, at least {needed} needed for one window")]
    TooFewRows {
        /// Which data (e.g. "training block").
        what: String,
        /// Rows found.
        rows: usize,
        /// Rows needed.
        needed: usize,
    },
    /// A data value is NaN or infinite.
    #[error("{what}: non-finite value at row {row}")]
    NonFiniteData {
        /// Which data.
        what: String,
        /// 0-based row.
        row: usize,
    },
    /// A configuration value is out of range.
    #[error("invalid configuration: `{field}` = {value}: {expected}")]
    Config {
        /// The field.
        field: &'static str,
        /// The value found.
        value: String,
        /// What was expected.
        expected: &'static str,
    },
    /// Training produced a non-finite loss or gradient and was stopped.
    #[error(
        "training stopped: non-finite {what} in epoch {epoch}, batch {batch} \
         (learning rate {lr}); try a smaller learning rate"
    )]
    NonFiniteLoss {
        /// "loss" or "gradient".
        what: &'static str,
        /// 1-based epoch.
        epoch: usize,
        /// 0-based batch index in the epoch.
        batch: usize,
        /// The learning rate in use.
        lr: f64,
    },
    /// Training was interrupted by the caller's progress callback.
    #[error("training interrupted after epoch {epoch}")]
    Interrupted {
        /// The last completed epoch.
        epoch: usize,
    },
    /// A dynamics call failed (bad command, batch size).
    #[error(transparent)]
    Dynamics(#[from] pcm_core::DynamicsError),
}
