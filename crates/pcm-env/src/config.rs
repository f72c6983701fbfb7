//! The environment's configuration: horizon, action scale, observation mode, reward.

use serde::{Deserialize, Serialize};

use crate::error::EnvError;

/// What the agent observes (SPEC §6).
///
/// All modes start with the six commanded pressures normalised to [0, 1], `u / p_max`, in muscle
/// order u11..u23. Positions (measured tip, target) are normalised by [`normalize_position`]:
/// `(x − c) / 200 mm` with `c` = [`POSITION_CENTER_MM`] = (0, 0, 730) mm, the centre of the task
/// box — one common scale for all axes, so normalised distances stay Euclidean — and clipped to
/// [−[`POSITION_OBS_LIMIT`], +[`POSITION_OBS_LIMIT`]] (±400 mm around the centre, which the twin
/// never leaves).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObsMode {
    /// The paper's state: `u / p_max` ∈ [0, 1]⁶ (6 values). The target is not observed, which is
    /// what MAML adapts to.
    #[default]
    Pressures,
    /// `u / p_max` and the normalised measured tip position (9 values): closed-loop control.
    PressuresPosition,
    /// `u / p_max`, the normalised measured position and the normalised target (12 values):
    /// goal-conditioned control; not for MAML, whose point is that the target is not observed.
    Goal,
}

impl ObsMode {
    /// Number of observation components in this mode (6, 9 or 12).
    pub const fn dim(self) -> usize {
        match self {
            ObsMode::Pressures => 6,
            ObsMode::PressuresPosition => 9,
            ObsMode::Goal => 12,
        }
    }

    /// The name used in config files and by the Python package (`pressures`,
    /// `pressures_position`, `goal`).
    pub const fn name(self) -> &'static str {
        match self {
            ObsMode::Pressures => "pressures",
            ObsMode::PressuresPosition => "pressures_position",
            ObsMode::Goal => "goal",
        }
    }

    /// Parse a mode from its [`ObsMode::name`].
    pub fn from_name(name: &str) -> Result<Self, EnvError> {
        match name {
            "pressures" => Ok(ObsMode::Pressures),
            "pressures_position" => Ok(ObsMode::PressuresPosition),
            "goal" => Ok(ObsMode::Goal),
            other => Err(EnvError::Config {
                field: "obs_mode",
                value: format!("{other:?}"),
                expected: "one of \"pressures\", \"pressures_position\", \"goal\"",
            }),
        }
    }

    /// Lower bounds of every component, in order ([`ObsMode::bounds`]).
    pub fn low(self) -> Vec<f64> {
        (0..self.dim()).map(|i| self.bounds(i).0).collect()
    }

    /// Upper bounds of every component, in order ([`ObsMode::bounds`]).
    pub fn high(self) -> Vec<f64> {
        (0..self.dim()).map(|i| self.bounds(i).1).collect()
    }

    /// Lower and upper bound of observation component `i` in this mode: [0, 1] for the pressures,
    /// ±[`POSITION_OBS_LIMIT`] for positions.
    pub fn bounds(self, i: usize) -> (f64, f64) {
        if i < 6 {
            (0.0, 1.0)
        } else {
            (-POSITION_OBS_LIMIT, POSITION_OBS_LIMIT)
        }
    }
}

/// Largest number of observation components of any [`ObsMode`].
pub const MAX_OBS_DIM: usize = 12;

/// Number of action components (one pressure increment per muscle).
pub const ACTION_DIM: usize = 6;

/// Centre c of the position normalisation, in mm: the centre of the task box of SPEC §6.
pub const POSITION_CENTER_MM: [f64; 3] = [0.0, 0.0, 730.0];

/// Scale of the position normalisation, in mm (the same on every axis).
pub const POSITION_SCALE_MM: f64 = 200.0;

/// Normalised positions are clipped to [−limit, limit] (±400 mm around the centre).
pub const POSITION_OBS_LIMIT: f64 = 2.0;

/// Normalise a position for an observation: `clip((x − c) / 200 mm, −2, 2)` per axis.
pub fn normalize_position(x: &[f64; 3]) -> [f64; 3] {
    let mut out = [0.0; 3];
    for k in 0..3 {
        out[k] = ((x[k] - POSITION_CENTER_MM[k]) / POSITION_SCALE_MM)
            .clamp(-POSITION_OBS_LIMIT, POSITION_OBS_LIMIT);
    }
    out
}

/// The reward's shape as a function of the distance d = ‖x − x*‖ to the target (SPEC §6).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RewardKind {
    /// The paper's eq. 18: r = −d² / scale². Its slope 2d/scale² vanishes at the target, so over
    /// a 10-step episode the last millimetres weigh little against the transient from rest.
    #[default]
    Squared,
    /// r = −d / scale (not the paper's): the same ordering of positions, with a slope 1/scale
    /// that does not vanish near the target, so the final millimetres keep their weight.
    Distance,
}

impl RewardKind {
    /// The reward of a measured position for a target, with the distance scale in mm.
    pub fn eval(self, position: &[f64; 3], target: &[f64; 3], scale_mm: f64) -> f64 {
        let d2: f64 = (0..3).map(|k| (position[k] - target[k]).powi(2)).sum();
        match self {
            RewardKind::Squared => -d2 / (scale_mm * scale_mm),
            RewardKind::Distance => -d2.sqrt() / scale_mm,
        }
    }
}

/// Configuration of a [`crate::ReachEnv`] or [`crate::VecEnv`] (TOML/JSON via serde; unknown
/// fields are rejected, missing ones take the paper's values).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnvConfig {
    /// Episode length H in control periods (paper: 10). The episode is truncated after H steps.
    pub horizon: usize,
    /// Δu_max in kPa: an action component of ±1 changes that pressure by ±Δu_max (default 100).
    pub delta_u_max_kpa: f64,
    /// What the agent observes (default: the paper's pressures).
    pub obs_mode: ObsMode,
    /// Distance scale of the reward in mm: r = −‖x − x*‖² / scale² (paper: 100 mm).
    pub reward_scale_mm: f64,
    /// Shape of the reward (default: the paper's squared distance).
    pub reward: RewardKind,
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            horizon: 10,
            delta_u_max_kpa: 100.0,
            obs_mode: ObsMode::Pressures,
            reward_scale_mm: 100.0,
            reward: RewardKind::Squared,
        }
    }
}

impl EnvConfig {
    /// Check every field: horizon ≥ 1, Δu_max and the reward scale finite and > 0.
    pub fn validate(&self) -> Result<(), EnvError> {
        if self.horizon == 0 {
            return Err(EnvError::Config {
                field: "horizon",
                value: "0".into(),
                expected: "an integer ≥ 1",
            });
        }
        if !(self.delta_u_max_kpa.is_finite() && self.delta_u_max_kpa > 0.0) {
            return Err(EnvError::Config {
                field: "delta_u_max_kpa",
                value: self.delta_u_max_kpa.to_string(),
                expected: "a finite pressure step > 0 kPa",
            });
        }
        if !(self.reward_scale_mm.is_finite() && self.reward_scale_mm > 0.0) {
            return Err(EnvError::Config {
                field: "reward_scale_mm",
                value: self.reward_scale_mm.to_string(),
                expected: "a finite distance > 0 mm",
            });
        }
        Ok(())
    }

    /// Number of observation components, [`ObsMode::dim`] of the configured mode.
    pub fn obs_dim(&self) -> usize {
        self.obs_mode.dim()
    }
}
