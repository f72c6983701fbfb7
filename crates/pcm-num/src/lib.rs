//! Numeric kernels shared by pcm's networks: dense matrix products over faer and the Adam optimiser.
//!
//! Everything here is generic over [`Float`] (implemented for `f32` and `f64`), so one network
//! implementation runs in `f32` for speed and in `f64` for finite-difference gradient checks.
//!
//! - [`gemm`]: `C ← α·op(A)·op(B) + β·C` on row-major slices ([`View`], [`ViewMut`]), with
//!   transposes as flags ([`View::t`]); a thin wrapper over `faer::linalg::matmul::matmul`.
//! - [`gemm_rows`]: `C ← A·B (+ C)` for a few rows against a cache-resident B (the gate
//!   products of batched inference; an AVX-512 kernel for f32 where available).
//! - [`Adam`] with [`AdamConfig`], and the step-decay learning-rate schedule [`StepDecay`].
//! - Activations over slices: [`sigmoid_inplace`], [`tanh_inplace`] (fast vectorised f32,
//!   exact f64).
//! - The fused LSTM cell step of inference, [`lstm_cell`] (bias, gate nonlinearities, cell
//!   update and hidden output in one pass; AVX-512 for f32 where available).
//! - Small vector kernels: [`dot`], [`axpy`], [`scale`], [`sum_sq`], [`all_finite`].
//!
//! Shape mismatches in [`gemm`] are programming errors and panic (documented per function);
//! everything that can depend on user data (parameter vector lengths in [`Adam::step`]) returns a
//! [`NumError`].

mod act;
mod adam;
mod cell;
mod float;
mod gemm;
mod rows;
mod vec;

pub use act::{sigmoid_inplace, tanh_inplace, SIGMOID_FLUSH};
pub use adam::{Adam, AdamConfig, StepDecay};
pub use cell::lstm_cell;
pub use faer::Par;
pub use float::Float;
pub use gemm::{gemm, View, ViewMut};
pub use rows::gemm_rows;
pub use vec::{all_finite, axpy, dot, scale, sum_sq};

use thiserror::Error;

/// Errors of the numeric kernels.
#[derive(Debug, Error, PartialEq, Eq)]
pub enum NumError {
    /// Two slices that must have the same length do not.
    #[error("length mismatch in {what}: expected {expected}, got {got}")]
    Length {
        /// Which argument.
        what: &'static str,
        /// The length required.
        expected: usize,
        /// The length passed.
        got: usize,
    },
}
