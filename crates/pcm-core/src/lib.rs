//! The trusted core of pcm: the facts every other crate shares about a two-section pneumatic
//! continuum manipulator (PCM), and the one interface everything that moves an arm implements.
//!
//! Everything that moves an arm — the physics twin (`pcm-twin`), the LSTM surrogate
//! (`pcm-surrogate`) and, in `pcm-hw`, the real arm — implements [`Dynamics`]: reset to a
//! pressure state, advance one control period under a six-pressure command, return the measured
//! tip position. The reinforcement-learning environment is written once against it.
//!
//! This crate is kept small on purpose (thiserror and tempfile only): the hardware driver
//! depends on it and on nothing numeric.
//!
//! Conventions (SPEC §2): positions in mm in the base frame (+z from base to tip, tip at rest at
//! (0, 0, 830) mm), pressures in kPa gauge, time in s. Muscle order everywhere:
//! u11, u12, u13, u21, u22, u23 (see [`MUSCLE_ANGLES_DEG`]).

#![forbid(unsafe_code)]

pub mod fsio;

use thiserror::Error;

/// Number of pneumatic muscles (two sections of three).
pub const N_MUSCLES: usize = 6;

/// Angles ψ of the three muscles of a section, measured from +x about +z, in degrees:
/// muscle 1 at 90°, muscle 2 at 210°, muscle 3 at 330°. The one place these are fixed.
pub const MUSCLE_ANGLES_DEG: [f64; 3] = [90.0, 210.0, 330.0];

/// Column names of the six pressures, in muscle order.
pub const PRESSURE_NAMES: [&str; N_MUSCLES] = ["u11", "u12", "u13", "u21", "u22", "u23"];

/// Six muscle pressures in kPa (gauge), in muscle order u11..u23.
pub type Pressures = [f64; N_MUSCLES];

/// A tip position (x, y, z) in mm, base frame.
pub type Position = [f64; 3];

/// Errors of a dynamics backend.
#[derive(Debug, Error)]
pub enum DynamicsError {
    /// A command or state contained NaN or ±inf.
    #[error("non-finite {what}: {values:?}")]
    NonFinite {
        /// What was non-finite ("command", "initial pressures", ...).
        what: &'static str,
        /// The offending values.
        values: Vec<f64>,
    },
    /// A batched call got slices of the wrong length.
    #[error("batch size mismatch: expected {expected}, got {got}")]
    BatchSize {
        /// The batch size of the backend.
        expected: usize,
        /// The length that was passed.
        got: usize,
    },
    /// An arm index out of range in a batched call.
    #[error("arm index {index} out of range for a batch of {len}")]
    ArmIndex {
        /// The index that was passed.
        index: usize,
        /// The batch size.
        len: usize,
    },
    /// The backend (e.g. hardware) failed. The backend's own typed error is kept as the source:
    /// a caller that must tell its cases apart gets it back with [`DynamicsError::backend`]
    /// (e.g. `pcm_hw::device::StepError`: vented after a fault, not armed, no tracker frame).
    #[error("{0}")]
    Backend(#[source] Box<dyn std::error::Error + Send + Sync + 'static>),
}

impl DynamicsError {
    /// Wrap a backend's typed error.
    pub fn from_backend(e: impl std::error::Error + Send + Sync + 'static) -> Self {
        Self::Backend(Box::new(e))
    }

    /// The backend's error as its concrete type `E`, if this is a [`DynamicsError::Backend`]
    /// holding an `E`.
    pub fn backend<E: std::error::Error + 'static>(&self) -> Option<&E> {
        match self {
            Self::Backend(b) => b.downcast_ref::<E>(),
            _ => None,
        }
    }
}

/// A model or a device that turns pressure commands into tip positions, one control period at a
/// time.
///
/// Implementations: the physics twin (`pcm_twin::Twin`), the LSTM surrogate
/// (`pcm_surrogate::Surrogate`), and the real arm in `pcm-hw`. The state is whatever the implementation keeps between steps (pressures, lags,
/// hysteresis, input history); [`Clone`] on a concrete backend clones that state.
pub trait Dynamics: Send {
    /// Control period dt in s.
    fn dt(&self) -> f64;

    /// Upper pressure limit p_max in kPa; commands are clamped to [0, p_max].
    fn p_max(&self) -> f64;

    /// Reset to a settled state at `pressures` (all muscles held there long enough for every lag
    /// to have died out) and reseed the backend's noise with `seed`. Returns the measured tip
    /// position.
    fn reset(&mut self, pressures: &Pressures, seed: u64) -> Result<Position, DynamicsError>;

    /// Advance one control period with the pressure set-points `command` (kPa) and return the
    /// measured tip position at the end of the period.
    fn step(&mut self, command: &Pressures) -> Result<Position, DynamicsError>;
}

impl<D: Dynamics + ?Sized> Dynamics for Box<D> {
    fn dt(&self) -> f64 {
        (**self).dt()
    }
    fn p_max(&self) -> f64 {
        (**self).p_max()
    }
    fn reset(&mut self, pressures: &Pressures, seed: u64) -> Result<Position, DynamicsError> {
        (**self).reset(pressures, seed)
    }
    fn step(&mut self, command: &Pressures) -> Result<Position, DynamicsError> {
        (**self).step(command)
    }
}

/// Many arms stepped together in one call: the fast path of the vectorised environment.
///
/// `pcm_env::ParBatch` gives this form to any cloneable [`Dynamics`] (stepped in parallel); the LSTM
/// surrogate implements it natively, with one matrix product per gate block per step for the
/// whole batch.
pub trait BatchDynamics: Send {
    /// Number of arms B.
    fn len(&self) -> usize;

    /// True when the batch holds no arm.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Control period dt in s.
    fn dt(&self) -> f64;

    /// Upper pressure limit p_max in kPa.
    fn p_max(&self) -> f64;

    /// Reset arm `arm` as [`Dynamics::reset`]; returns its measured tip position.
    fn reset_arm(
        &mut self,
        arm: usize,
        pressures: &Pressures,
        seed: u64,
    ) -> Result<Position, DynamicsError>;

    /// Step every arm: `commands[b]` drives arm b, its position is written to `positions[b]`.
    /// Both slices must have length [`BatchDynamics::len`].
    fn step_all(
        &mut self,
        commands: &[Pressures],
        positions: &mut [Position],
    ) -> Result<(), DynamicsError>;

    /// Reset every arm b with `mask[b]` as [`BatchDynamics::reset_arm`] with `pressures[b]`
    /// and `seeds[b]`, writing its measured tip to `positions[b]`; other arms and their rows
    /// are left alone. All four slices must have length [`BatchDynamics::len`].
    ///
    /// The provided method resets the arms one after another, in index order, and stops at the
    /// first error. A backend may override it to reset them in parallel; every arm must then
    /// end exactly as this serial loop leaves it, and an error must be the lowest failing
    /// arm's.
    fn reset_masked(
        &mut self,
        mask: &[bool],
        pressures: &[Pressures],
        seeds: &[u64],
        positions: &mut [Position],
    ) -> Result<(), DynamicsError> {
        check_masked(
            self.len(),
            mask.len(),
            pressures.len(),
            seeds.len(),
            positions.len(),
        )?;
        for (b, m) in mask.iter().enumerate() {
            if *m {
                positions[b] = self.reset_arm(b, &pressures[b], seeds[b])?;
            }
        }
        Ok(())
    }
}

/// Check that the four slices of [`BatchDynamics::reset_masked`] have the batch's length.
pub fn check_masked(
    len: usize,
    mask: usize,
    pressures: usize,
    seeds: usize,
    positions: usize,
) -> Result<(), DynamicsError> {
    for got in [mask, pressures, seeds, positions] {
        if got != len {
            return Err(DynamicsError::BatchSize { expected: len, got });
        }
    }
    Ok(())
}

/// Check that both slices of a batched call have the batch's length.
pub fn check_batch(len: usize, commands: usize, positions: usize) -> Result<(), DynamicsError> {
    if commands != len {
        return Err(DynamicsError::BatchSize {
            expected: len,
            got: commands,
        });
    }
    if positions != len {
        return Err(DynamicsError::BatchSize {
            expected: len,
            got: positions,
        });
    }
    Ok(())
}

/// Reject a pressure vector containing NaN or ±inf.
pub fn check_finite(what: &'static str, values: &Pressures) -> Result<(), DynamicsError> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(DynamicsError::NonFinite {
            what,
            values: values.to_vec(),
        })
    }
}
