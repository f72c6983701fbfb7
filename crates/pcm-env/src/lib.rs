//! Reaching tasks, the task distribution p(T) and the reinforcement-learning environment of
//! SPEC §6 — single ([`ReachEnv`]) and vectorised ([`VecEnv`]) — over any
//! [`pcm_core::Dynamics`] backend (the twin, the LSTM surrogate, the real arm).
//!
//! # The task
//!
//! - Task: a target x* in mm ([`Task`]; the paper's [`PAPER_TASK_1`] (0, 80, 740),
//!   [`PAPER_TASK_2`] (22, −166, 736), [`HARDWARE_TASK`] (40, 80, 740)).
//! - p(T): uniform over x, y ∈ [−200, 200], z ∈ [630, 830] mm, statically reachable targets only
//!   ([`TaskDistribution::sample`], seeded).
//! - Observation ([`ObsMode`]): `u / p_max` ∈ [0, 1]⁶ (paper), optionally with the normalised
//!   measured position `(x − (0, 0, 730)) / 200 mm` and target.
//! - Action a ∈ [−1, 1]⁶, clipped, then u ← clamp(u + Δu_max · a, 0, p_max), Δu_max = 100 kPa.
//! - Reward r = −‖x − x*‖² / (100 mm)² with x the measured tip; `terminated` is always false;
//!   `truncated` after H = 10 steps.
//! - An episode starts settled at rest (all pressures 0) unless initial pressures are given.
//!
//! # Single environment
//!
//! ```
//! use pcm_env::{EnvConfig, ReachEnv, PAPER_TASK_1};
//! use pcm_twin::Twin;
//!
//! let mut env = ReachEnv::new(Twin::default(), EnvConfig::default(), PAPER_TASK_1)?;
//! let (obs, info) = env.reset(Some(7), None)?;          // seed 7, start at rest
//! assert_eq!(obs.len(), 6);
//! assert_eq!(info.t, 0);
//! loop {
//!     let step = env.step(&[0.3, 0.0, 0.1, 0.5, 0.0, 0.0])?;
//!     if step.truncated { break; }                      // after H = 10 steps
//! }
//! # Ok::<(), pcm_env::EnvError>(())
//! ```
//!
//! # Vectorised environment (rollouts)
//!
//! [`VecEnv`] holds B arms with their own tasks over one [`pcm_core::BatchDynamics`] (the
//! surrogate's native batch, the batched twin [`pcm_twin::TwinBatch`], or [`ParBatch`] of any
//! cloneable single-arm backend stepped in parallel), and steps them all
//! in one call without allocating:
//!
//! ```
//! use pcm_env::{EnvConfig, ParBatch, VecEnv, Task, PAPER_TASK_1, PAPER_TASK_2};
//! use pcm_twin::Twin;
//!
//! let tasks = [PAPER_TASK_1, PAPER_TASK_2, PAPER_TASK_1];
//! let mut env = VecEnv::new(ParBatch::new(Twin::default(), 3), EnvConfig::default(), &tasks)?;
//! let (b, d) = (env.len(), env.obs_dim());
//! let mut obs = vec![0.0; b * d];                       // caller buffers, reused
//! let mut rewards = vec![0.0; b];
//! let actions = vec![[0.1_f64; 6]; b];
//! env.reset_all(Some(42), &mut obs)?;                   // arm i gets seed 42 + i
//! for _ in 0..env.config().horizon {
//!     env.step_into(actions.as_flattened(), &mut obs, &mut rewards)?;
//! }
//! assert!((0..b).all(|arm| env.is_done(arm)));
//! env.set_task(1, Task::new([0.0, 50.0, 760.0]))?;      // per-arm tasks
//! # Ok::<(), pcm_env::EnvError>(())
//! ```
//!
//! [`DynamicsSource::open`] picks the backend by name (`"twin"`, `"twin:PLANT.toml"` or a
//! surrogate directory) and builds [`AnyArm`] / [`AnyBatch`] for it.
//!
//! [`VecEnv::step`] is the full form (Gymnasium-style output with truncation flags, infos and the
//! [`Autoreset`] modes of Gymnasium 1.x) into a [`VecStep`] from [`VecEnv::output`].
//! Arm b of a [`VecEnv`] equals a [`ReachEnv`] reset with the same seeds and driven by the same
//! actions, step by step.

#![forbid(unsafe_code)]

pub mod backend;
pub mod batch;
pub mod config;
pub mod error;
pub mod reach;
pub mod reference;
pub mod step;
pub mod task;
pub mod vec;

pub use backend::{AnyArm, AnyBatch, DynamicsSource};
pub use batch::{ParBatch, PAR_CHUNK};
pub use config::{
    normalize_position, EnvConfig, ObsMode, RewardKind, ACTION_DIM, MAX_OBS_DIM,
    POSITION_CENTER_MM, POSITION_OBS_LIMIT, POSITION_SCALE_MM,
};
pub use error::EnvError;
pub use reach::ReachEnv;
pub use reference::{reference_control, ReferenceConfig, ReferenceResult};
pub use step::{apply_action, reward, Observation, SeedStream, Step, StepInfo};
pub use task::{Task, TaskDistribution, HARDWARE_TASK, PAPER_TASK_1, PAPER_TASK_2};
pub use vec::{Autoreset, VecEnv, VecStep, VEC_PAR_ARMS};
