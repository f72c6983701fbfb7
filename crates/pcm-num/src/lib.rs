//! Numeric kernels shared by pcm's networks: dense matrix products over faer and the Adam optimiser.
//!
//! Everything here is generic over [`Float`] (implemented for `f32` and `f64`), so one network
//! implementation runs in `f32` for speed and in `f64` for finite-difference gradient checks.
//!
//! - [`gemm()`]: `C ← α·op(A)·op(B) + β·C` on row-major slices ([`View`], [`ViewMut`]), with
//!   transposes as flags ([`View::t`]); a thin wrapper over `faer::linalg::matmul::matmul`.
//! - [`gemm_rows`]: `C ← A·B (+ C)` for a few rows against a cache-resident B (the gate
//!   products of batched inference; AVX-512 and AVX2 + FMA kernels for f32 where available).
//! - [`Adam`] with [`AdamConfig`], and the step-decay learning-rate schedule [`StepDecay`].
//! - Activations over slices: [`sigmoid_inplace`], [`tanh_inplace`] (fast vectorised f32,
//!   exact f64).
//! - The fused LSTM cell step of inference, [`lstm_cell`] (bias, gate nonlinearities, cell
//!   update and hidden output in one pass; AVX-512 for f32 where available).
//! - [`Team`]: a fork-join team of threads that spin between short parallel regions (the
//!   per-step meetings of LSTM training), with a fixed member per index.
//! - Small vector kernels: [`dot`], [`axpy`], [`scale`], [`sum_sq`], [`all_finite`].
//! - The kernel switch: [`KernelPath`], [`set_kernel_path`], [`with_kernel_path`] (force the
//!   portable fallback, or cap at AVX2, for the process or one thread; also
//!   `PCM_NUM_FORCE_FALLBACK=1`) and [`kernel_path`] (which path is active); [`isa`], the
//!   same choice as an [`Isa`], and [`dispatch`], which runs safe code compiled for it (other
//!   crates' run-time dispatch, without `unsafe` of their own).
//!
//! Shape mismatches in the products, the cell step and the vector kernels are programming errors
//! and panic with a message naming the function and the sizes (documented per function), in
//! release builds too: the checks are O(1) per call and guard the `unsafe` SIMD kernels, which
//! are reachable only through these checked functions ([`Float`] is sealed). Everything that can
//! depend on user data (parameter vector lengths in [`Adam::step`]) returns a [`NumError`].

#![deny(missing_docs, unsafe_op_in_unsafe_fn)]
#![warn(clippy::undocumented_unsafe_blocks, clippy::missing_safety_doc)]

mod act;
mod adam;
mod cell;
mod float;
mod gemm;
mod path;
mod rows;
mod team;
mod vec;

pub use act::{sigmoid_inplace, tanh_inplace, SIGMOID_FLUSH};
pub use adam::{Adam, AdamConfig, StepDecay};
pub use cell::lstm_cell;
pub use faer::Par;
pub use float::Float;
pub use gemm::{gemm, View, ViewMut};
pub use path::{dispatch, isa, kernel_path, set_kernel_path, with_kernel_path, Isa, KernelPath};
pub use rows::gemm_rows;
pub use team::{Team, SPIN_BEFORE_PARK};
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
