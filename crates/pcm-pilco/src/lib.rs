//! PILCO (Deisenroth & Rasmussen 2011, "PILCO: a model-based and data-efficient approach to
//! policy search") for the pneumatic continuum manipulator, on any [`pcm_core::Dynamics`]: the
//! baseline of the paper's Table 2.
//!
//! - [`gp`]: Gaussian-process dynamics, one SE-ARD GP per output, hyperparameters by maximising
//!   the marginal likelihood (L-BFGS, analytic gradient);
//! - [`mm`]: analytic moment matching of a Gaussian input through the GPs (mean, covariance,
//!   input–output covariance);
//! - [`policy`]: the deterministic linear policy with sin squashing, the saturating cost and its
//!   expectation, and the moment-matched H-step rollout J(θ) with its exact gradient
//!   (forward-mode dual numbers, [`scalar`]);
//! - [`learn()`]: the loop — random rollouts, fit, optimise (argmin's L-BFGS), run, repeat.
//!
//! # State and control, and why
//!
//! State: the measured tip position relative to the target, z = (x − x*)/s (3 values, s = 100 mm),
//! so the saturating cost is centred at 0. Control: the six set-point pressures as
//! v = u/p_max = (1 + sin ũ)/2 ∈ \[0, 1\]⁶, policy ũ = W z + b (24 parameters) — absolute pressures,
//! because the static map from pressures to tip decides where the arm settles: with v held, x
//! converges (pressure lags of 0.1–0.2 s against a 0.1 s step) to the static tip of u, so the bias
//! b alone can reach any reachable target and the gain W corrects from the measured position.
//!
//! The position alone is not a Markov state of this plant: the muscles' pressures lag their
//! set-points, and many pressure vectors give one tip position. A model on (z, v) alone was
//! measured to be badly over-confident (predicted cost 0.8 against 5.8 measured, policies that
//! oscillated away from the target); adding the previous control v_prev, which the pressures lag
//! behind, made predicted and measured costs agree. So the propagated state is s = (z, v_prev)
//! (9 values; v_prev = 0 at the start, the arm at rest), the GPs map (z, v_prev, v) (D = 15) to
//! Δz = z_{t+1} − z_t (3 outputs), and v becomes the next v_prev with its exact squashing moments.
//! D = 15 is still cheap for exact moment matching at a few hundred points.
//!
//! The arm is driven through [`pcm_env::ReachEnv`] with its default settings, so PILCO meets the
//! same plant as the other rows of Table 2: horizon H = 10, set-points changed by at most
//! Δu_max = 100 kPa per step (the action is (p_max v − u)/Δu_max clipped to \[−1, 1\]). The rate
//! limit and the pneumatic lags are state the model does not see (the pressures); the GP absorbs
//! them as a function of (z, v) along the trajectories the policy produces.
//!
//! The error reported is the SPEC §8 final error x_H − x* of the deterministic policy run from
//! rest on the arm (max abs over axes, and Euclidean).

#![forbid(unsafe_code)]
// Index loops over several arrays at once read like the formulas they implement.
#![allow(clippy::needless_range_loop)]

pub mod error;
pub mod gp;
pub mod learn;
pub mod linalg;
pub mod mm;
pub mod opt;
pub mod policy;
pub mod scalar;

pub use error::PilcoError;
pub use gp::{GpModel, GpOutput, SeArd};
pub use learn::{learn, EpisodeRecord, PilcoConfig, PilcoSummary};
pub use policy::{LinearPolicy, N_PARAMS};
pub use scalar::{Dual, Scalar};
