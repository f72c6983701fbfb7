//! MAML meta-reinforcement learning for position control of a pneumatic continuum manipulator
//! (SPEC §7–8), all derivatives written by hand:
//!
//! - [`policy`]: the Gaussian MLP (6 → 256 → 256 → 6, tanh, state-independent log-std) with
//!   batched forward, backprop, R-forward, Pearlmutter Hessian-vector and Fisher-vector products;
//! - [`baseline`], [`returns`]: the linear feature baseline, discounted returns, GAE(λ),
//!   advantage normalisation;
//! - [`cg`]: conjugate gradients;
//! - [`inner`]: the inner update — K REINFORCE steps with per-parameter step sizes (learned
//!   with Meta-SGD) and a scheduled exploration noise — that meta-training optimises and
//!   adaptation applies first;
//! - [`meta`]: the MAML objective through the inner update, the second-order meta-gradient,
//!   the meta-Fisher product and the TRPO outer step with its line search;
//! - [`mod@rollout`]: batched trajectories through a `pcm_env::VecEnv`;
//! - [`trainer`]: the meta-trainer with checkpoints and resume ([`checkpoint`]);
//! - [`mod@adapt`]: fast adaptation to a new target by REINFORCE, with the SPEC §8 metrics.
//!
//! Everything numeric is generic over [`pcm_num::Float`]: training runs in `f32`, the
//! derivative tests in `f64`.

#![forbid(unsafe_code)]
// Index loops read like the equations they implement.
#![allow(clippy::needless_range_loop)]

pub mod adapt;
pub mod baseline;
pub mod cg;
pub mod checkpoint;
mod error;
pub mod inner;
pub mod meta;
pub mod plant;
pub mod policy;
pub mod returns;
pub mod rollout;
pub mod trainer;

pub use adapt::{
    adapt, adapt_with, AdaptConfig, AdaptSummary, Adapter, Optimizer, StopReason, UpdateRecord,
    Verdict,
};
pub use error::MamlError;
pub use inner::{InnerMeta, InnerUpdate};
pub use meta::{trpo_step, MetaProblem, MetaTask, Samples, StepReport, TrpoConfig};
pub use policy::{mean_kl, Arch, Backward, Forward, GaussianMlp, ProductScratch, RForward};
pub use returns::AdvantageNorm;
pub use rollout::{rollout, ActionMode, Rollout};
pub use trainer::{run_training, IterationMetrics, MamlConfig, Trainer};
