//! The crate's error type.

use thiserror::Error;

/// Errors of PILCO: bad configuration or data, numerical failure, the dynamics backend.
#[derive(Debug, Error)]
pub enum PilcoError {
    /// A configuration field out of range.
    #[error("invalid PILCO setting {field} = {value}: expected {expected}")]
    Config {
        /// The field.
        field: &'static str,
        /// Its value.
        value: String,
        /// What was expected.
        expected: &'static str,
    },
    /// Training data of inconsistent shape, empty, or non-finite.
    #[error("bad GP training data: {0}")]
    Data(String),
    /// A matrix that must be symmetric positive definite is not (after jitter, where jitter
    /// applies).
    #[error("{what} is not positive definite (pivot {pivot:e})")]
    NotPositiveDefinite {
        /// Which matrix.
        what: &'static str,
        /// The failing pivot.
        pivot: f64,
    },
    /// A computed quantity is NaN or ±inf.
    #[error("non-finite {0}")]
    NonFinite(&'static str),
    /// The optimiser (argmin) failed.
    #[error("optimiser: {0}")]
    Optimizer(String),
    /// The environment or the dynamics backend failed.
    #[error(transparent)]
    Env(#[from] pcm_env::EnvError),
}
