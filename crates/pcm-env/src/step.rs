//! The pieces of one environment step shared by the single and the vectorised environment:
//! applying an action to the commanded pressures, the reward, the observation and the step info.

use pcm_core::{Position, Pressures, N_MUSCLES};
use serde::{Deserialize, Serialize};

use crate::config::{normalize_position, EnvConfig, ObsMode, RewardKind, MAX_OBS_DIM};
use crate::error::EnvError;

/// An observation: up to [`MAX_OBS_DIM`] values stored inline (no allocation); dereferences to a
/// slice of [`ObsMode::dim`] values.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    values: [f64; MAX_OBS_DIM],
    len: usize,
}

impl Observation {
    /// The observation of `mode` for commanded pressures `command` (kPa), measured position
    /// `position` and target `target` (mm); see [`ObsMode`] for the layout and normalisation.
    pub fn new(
        mode: ObsMode,
        p_max: f64,
        command: &Pressures,
        position: &Position,
        target: &Position,
    ) -> Self {
        let mut values = [0.0; MAX_OBS_DIM];
        let len = mode.dim();
        write_obs(mode, p_max, command, position, target, &mut values[..len]);
        Self { values, len }
    }

    /// The values as a slice.
    pub fn as_slice(&self) -> &[f64] {
        &self.values[..self.len]
    }
}

impl std::ops::Deref for Observation {
    type Target = [f64];
    fn deref(&self) -> &[f64] {
        self.as_slice()
    }
}

/// Write the observation of `mode` into `out` (length [`ObsMode::dim`]): `u / p_max`, then the
/// normalised position and target where the mode has them.
pub(crate) fn write_obs(
    mode: ObsMode,
    p_max: f64,
    command: &Pressures,
    position: &Position,
    target: &Position,
    out: &mut [f64],
) {
    for (o, u) in out.iter_mut().zip(command) {
        *o = u / p_max;
    }
    if matches!(mode, ObsMode::PressuresPosition | ObsMode::Goal) {
        out[6..9].copy_from_slice(&normalize_position(position));
    }
    if mode == ObsMode::Goal {
        out[9..12].copy_from_slice(&normalize_position(target));
    }
}

/// What happened in a step (or, after a reset, the start state): the quantities SPEC §6 puts into
/// `info`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StepInfo {
    /// Steps taken in the current episode (0 after a reset, H at the end).
    pub t: usize,
    /// Measured tip position x in mm.
    pub position: Position,
    /// Target x* in mm.
    pub target: Position,
    /// Euclidean distance ‖x − x*‖ in mm.
    pub distance_mm: f64,
    /// Per-axis error x − x* in mm.
    pub error_mm: Position,
    /// Commanded pressures u in kPa after the action was applied.
    pub command_kpa: Pressures,
}

impl StepInfo {
    /// The info for step count `t`, measured position, target and command.
    pub fn new(t: usize, position: Position, target: Position, command_kpa: Pressures) -> Self {
        let error_mm = [
            position[0] - target[0],
            position[1] - target[1],
            position[2] - target[2],
        ];
        let distance_mm = error_mm.iter().map(|e| e * e).sum::<f64>().sqrt();
        Self {
            t,
            position,
            target,
            distance_mm,
            error_mm,
            command_kpa,
        }
    }
}

/// The result of [`crate::ReachEnv::step`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// The observation after the step.
    pub obs: Observation,
    /// r = −‖x − x*‖² / scale² (see [`reward`]).
    pub reward: f64,
    /// Always false: reaching tasks have no terminal state.
    pub terminated: bool,
    /// True at the end of the episode, after H steps.
    pub truncated: bool,
    /// Position, target, distance and per-axis error.
    pub info: StepInfo,
}

/// The reward of SPEC §6 (paper eq. 18 with its typo fixed): r = −‖x − x*‖² / scale², with the
/// scale in mm (default 100 mm), x the measured and x* the target position.
pub fn reward(position: &Position, target: &Position, scale_mm: f64) -> f64 {
    RewardKind::Squared.eval(position, target, scale_mm)
}

/// Check that an action is finite (`arm` names the arm of a vectorised environment in the error).
pub(crate) fn check_action(action: &[f64], arm: Option<usize>) -> Result<(), EnvError> {
    if action.len() != N_MUSCLES {
        return Err(EnvError::Length {
            what: "action",
            expected: N_MUSCLES,
            got: action.len(),
        });
    }
    if action.iter().all(|a| a.is_finite()) {
        Ok(())
    } else {
        Err(EnvError::NonFiniteAction {
            arm,
            values: action.to_vec(),
        })
    }
}

/// Apply a (checked, finite) action to the commanded pressures, SPEC §6:
/// u ← clamp(u + Δu_max · clip(a, −1, 1), 0, p_max), per muscle.
pub fn apply_action(command: &mut Pressures, action: &[f64], delta_u_max: f64, p_max: f64) {
    for (u, a) in command.iter_mut().zip(action) {
        *u = (*u + delta_u_max * a.clamp(-1.0, 1.0)).clamp(0.0, p_max);
    }
}

/// Check initial pressures: finite and within [0, p_max].
pub(crate) fn check_initial(p: &Pressures, p_max: f64) -> Result<(), EnvError> {
    if p.iter().all(|u| u.is_finite() && (0.0..=p_max).contains(u)) {
        Ok(())
    } else {
        Err(EnvError::InitialPressures { values: *p, p_max })
    }
}

/// Check that a target is finite.
pub(crate) fn check_target(t: &Position) -> Result<(), EnvError> {
    if t.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(EnvError::NonFiniteTarget(*t))
    }
}

/// Reward and truncation of the step that has just brought the episode to `t` steps.
pub(crate) fn outcome(
    config: &EnvConfig,
    position: &Position,
    target: &Position,
    t: usize,
) -> (f64, bool) {
    (
        config.reward.eval(position, target, config.reward_scale_mm),
        t >= config.horizon,
    )
}

/// The per-episode seed stream: a seeded reset starts a new stream at that seed, an unseeded
/// reset draws the next seed from the stream (SplitMix64), so `reset(Some(s)); reset(None)` is
/// reproducible — as Gymnasium expects. A stream that was never seeded starts at 0.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SeedStream {
    state: u64,
}

impl SeedStream {
    /// A stream started at `seed`.
    pub fn new(seed: u64) -> Self {
        Self { state: seed }
    }

    /// The seed of the next episode: `seed` when given (and the stream restarts there), else the
    /// next SplitMix64 output of the stream.
    pub fn episode_seed(&mut self, seed: Option<u64>) -> u64 {
        match seed {
            Some(s) => {
                self.state = s;
                s
            }
            None => {
                self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
                let mut z = self.state;
                z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
                z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
                z ^ (z >> 31)
            }
        }
    }
}
