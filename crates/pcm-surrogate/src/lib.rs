//! The LSTM surrogate of the arm's dynamics (SPEC §5): one LSTM layer (200 units by default) and
//! a dense layer of 3 outputs over windows of T + 1 = 4 control periods, learned from motor
//! babbling.
//!
//! # Model
//! Dataset row k holds (u_k, x_k): the command sent at t_k and the position measured at t_k,
//! before u_k acts (see [`pcm_data`]). The surrogate predicts, for k ≥ 3,
//!
//! ```text
//! x_{k+1} = f(u_k, …, u_{k−3})                     (Variant::Pressures)
//! x_{k+1} = x_k + f(u_k…u_{k−3}, x_k…x_{k−3})      (Variant::Narx, eq. 19, Target::Delta)
//! ```
//!
//! with every input channel and the target standardised by its mean and standard deviation on
//! the training block ([`Normalisation`], stored with the model). The NARX variant predicts the
//! increment x_{k+1} − x_k by default ([`Target::Delta`]); [`Target::Absolute`] is available.
//! Predictions are always de-normalised to mm.
//!
//! # Use as dynamics
//! [`Surrogate`] implements [`pcm_core::Dynamics`] for one arm; [`SurrogateBatch`]
//! ([`Surrogate::batch`]) implements [`pcm_core::BatchDynamics`] for B arms with one matrix product
//! per time step for the whole batch — the fast path of the vectorised environment. A reset at
//! pressures p fills the input window with a settled history at p: the model's own open-loop
//! rollout from the recorded rest state (zero pressure) under the constant command p for 3 s
//! ([`SurrogateModel::settle`]; cached per p). A reset at zero pressure is the recorded rest
//! state itself. The surrogate is deterministic: the reset seed is accepted and ignored.
//!
//! # Files
//! `DIR/surrogate.safetensors` holds the weights under PyTorch names, with PyTorch's gate order
//! (i, f, g, o) and shapes: `weight_ih_l0` `[4H, I]`, `weight_hh_l0` `[4H, H]`, `bias_ih_l0` `[4H]`,
//! `bias_hh_l0` `[4H]` (a `torch.nn.LSTM(I, H, batch_first=True)`), `fc.weight` `[3, H]`, `fc.bias`
//! `[3]` (a `torch.nn.Linear(H, 3)`), all F32. `DIR/surrogate.json` is the [`Metadata`] record:
//! architecture, variant, normalisation, units, dt and p_max, the training configuration and
//! metrics, crate version. See [`io`] for loading them in PyTorch.
//!
//! # Training
//! [`train()`] runs Adam with step decay on windows from a [`pcm_data::Dataset`]
//! ([`TrainConfig`], with the paper's schedule as [`Preset::Paper`]); backpropagation through
//! time is written by hand in [`lstm`] and checked against finite differences in f64. Training
//! runs the same passes split by hidden units across the threads ([`split`]), checked against
//! [`lstm`]'s in f64 (to 10⁻¹²) and, with one part, bit for bit in f32.

#![forbid(unsafe_code)]

pub mod data;
pub mod dynamics;
pub mod error;
pub mod io;
pub mod lstm;
pub mod metrics;
pub mod model;
pub mod split;
pub mod train;

pub use data::{Normalisation, Target, Variant, WindowSet, MIN_ROWS, WINDOW};
pub use dynamics::{Surrogate, SurrogateBatch};
pub use error::SurrogateError;
pub use io::{Metadata, JSON_FILE, WEIGHTS_FILE};
pub use metrics::{evaluate, policy_like_rollouts, EvalOptions, Metrics, RolloutMetrics};
pub use model::SurrogateModel;
pub use train::{train, EpochReport, LossKind, Preset, TrainConfig, TrainOutcome};

#[cfg(test)]
mod tests;
