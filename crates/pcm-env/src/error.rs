//! The error type of the environment crate.

use pcm_core::DynamicsError;
use pcm_surrogate::SurrogateError;
use pcm_twin::{TwinConfigError, TwinFileError};
use thiserror::Error;

/// Everything that can go wrong in a task, a task distribution or an environment.
///
/// Every variant names the offending field or value, so the message can be shown to a user as it
/// is (the Python binding turns these into `ValueError`/`RuntimeError`).
#[derive(Debug, Error)]
pub enum EnvError {
    /// A configuration field had an invalid value.
    #[error("invalid {field} = {value}: expected {expected}")]
    Config {
        /// The field name as written in a config file (e.g. `horizon`).
        field: &'static str,
        /// The value that was given, formatted.
        value: String,
        /// What a valid value looks like.
        expected: &'static str,
    },
    /// An action contained NaN or ±inf (a clamp of NaN is still NaN, so it is rejected).
    #[error("non-finite action{}: {values:?}; every component must be a finite number in [-1, 1]", arm_suffix(*arm))]
    NonFiniteAction {
        /// The arm of a vectorised environment, `None` for a single environment.
        arm: Option<usize>,
        /// The offending action.
        values: Vec<f64>,
    },
    /// A slice (action, observation buffer, task list) had the wrong length.
    #[error("wrong length of {what}: expected {expected}, got {got}")]
    Length {
        /// What the slice holds ("action", "observation buffer", ...).
        what: &'static str,
        /// The required length.
        expected: usize,
        /// The length that was passed.
        got: usize,
    },
    /// A target position contained NaN or ±inf.
    #[error("non-finite target position {0:?} (mm)")]
    NonFiniteTarget([f64; 3]),
    /// Initial pressures outside [0, p_max] or non-finite.
    #[error("initial pressures {values:?} kPa must be finite and within [0, {p_max}] kPa")]
    InitialPressures {
        /// The pressures that were given.
        values: [f64; 6],
        /// The backend's upper pressure limit.
        p_max: f64,
    },
    /// `step` was called before the first `reset`.
    #[error("step called before reset{}: call reset first", arm_suffix(*arm))]
    NotReset {
        /// The arm of a vectorised environment, `None` for a single environment.
        arm: Option<usize>,
    },
    /// `step` was called after the episode had ended (truncated at the horizon).
    #[error("episode is over{} after {horizon} steps: call reset before stepping again", arm_suffix(*arm))]
    EpisodeOver {
        /// The arm of a vectorised environment, `None` for a single environment.
        arm: Option<usize>,
        /// The horizon H.
        horizon: usize,
    },
    /// An arm index out of range.
    #[error("arm index {index} out of range for {len} arms")]
    ArmIndex {
        /// The index that was passed.
        index: usize,
        /// The number of arms.
        len: usize,
    },
    /// The task distribution found no reachable target within its attempt budget.
    #[error("no reachable target found in {attempts} draws from the task box; is the box inside the workspace?")]
    NoReachableTask {
        /// How many candidates were drawn.
        attempts: usize,
    },
    /// A target the twin does not reach statically ([`crate::Task::check_reachable`]).
    #[error(
        "target ({:.1}, {:.1}, {:.1}) mm is not statically reachable: the nearest reachable point \
         is ({:.1}, {:.1}, {:.1}) mm, {distance_mm:.1} mm away (tolerance {tolerance_mm} mm)",
        target[0], target[1], target[2], nearest[0], nearest[1], nearest[2]
    )]
    Unreachable {
        /// The target (mm).
        target: [f64; 3],
        /// The nearest point the static inverse kinematics reaches (mm).
        nearest: [f64; 3],
        /// ‖nearest − target‖ (mm).
        distance_mm: f64,
        /// The tolerance it was judged with (mm).
        tolerance_mm: f64,
    },
    /// The dynamics backend failed.
    #[error("dynamics: {0}")]
    Dynamics(#[from] DynamicsError),
    /// A twin configuration value is out of range.
    #[error(transparent)]
    Twin(#[from] TwinConfigError),
    /// A plant file (`twin:PATH`) cannot be read, has an unknown key or an out-of-range value.
    #[error(transparent)]
    TwinFile(#[from] TwinFileError),
    /// A surrogate model could not be loaded (missing, truncated or mismatched files).
    #[error("surrogate: {0}")]
    Surrogate(#[from] SurrogateError),
}

fn arm_suffix(arm: Option<usize>) -> String {
    arm.map_or_else(String::new, |a| format!(" (arm {a})"))
}
