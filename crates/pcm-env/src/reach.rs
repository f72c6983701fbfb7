//! The single reaching environment over any [`Dynamics`] backend.

use pcm_core::{Dynamics, Position, Pressures, N_MUSCLES};

use crate::config::EnvConfig;
use crate::error::EnvError;
use crate::step::{
    apply_action, check_action, check_initial, check_target, outcome, Observation, SeedStream,
    Step, StepInfo,
};
use crate::task::Task;

/// The reaching task of SPEC §6 on one arm: drive the tip to the target x* by pressure increments.
///
/// - reset: the arm settles at rest (all pressures 0) or at given initial pressures;
/// - step: u ← clamp(u + Δu_max · clip(a, −1, 1), 0, p_max); the backend advances one control
///   period under u; r = −‖x − x*‖² / (100 mm)²; `terminated` is always false, `truncated` is true
///   after H steps, and stepping further is an error until the next reset.
///
/// Same seed, same actions ⇒ the same episode (the seed goes to the backend's sensor noise).
#[derive(Debug, Clone)]
pub struct ReachEnv<D> {
    dynamics: D,
    config: EnvConfig,
    task: Task,
    command: Pressures,
    position: Position,
    t: usize,
    started: bool,
    seeds: SeedStream,
    episode_seed: u64,
}

impl<D: Dynamics> ReachEnv<D> {
    /// An environment for `task` on `dynamics`; `config` is validated. Call
    /// [`ReachEnv::reset`] before the first step.
    pub fn new(dynamics: D, config: EnvConfig, task: Task) -> Result<Self, EnvError> {
        config.validate()?;
        check_target(&task.target)?;
        Ok(Self {
            dynamics,
            config,
            task,
            command: [0.0; N_MUSCLES],
            position: [0.0; 3],
            t: 0,
            started: false,
            seeds: SeedStream::default(),
            episode_seed: 0,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &EnvConfig {
        &self.config
    }

    /// The current task.
    pub fn task(&self) -> Task {
        self.task
    }

    /// Change the task (takes effect from the next reward and observation).
    pub fn set_task(&mut self, task: Task) -> Result<(), EnvError> {
        check_target(&task.target)?;
        self.task = task;
        Ok(())
    }

    /// The dynamics backend.
    pub fn dynamics(&self) -> &D {
        &self.dynamics
    }

    /// The dynamics backend, mutably (changing its state mid-episode is the caller's business).
    pub fn dynamics_mut(&mut self) -> &mut D {
        &mut self.dynamics
    }

    /// Give back the dynamics backend.
    pub fn into_dynamics(self) -> D {
        self.dynamics
    }

    /// Number of observation components.
    pub fn obs_dim(&self) -> usize {
        self.config.obs_dim()
    }

    /// Steps taken in the current episode.
    pub fn t(&self) -> usize {
        self.t
    }

    /// The commanded pressures u in kPa.
    pub fn command(&self) -> Pressures {
        self.command
    }

    /// The last measured tip position in mm.
    pub fn position(&self) -> Position {
        self.position
    }

    /// The seed the current episode was started with.
    pub fn episode_seed(&self) -> u64 {
        self.episode_seed
    }

    /// True when the episode has reached its horizon (or no reset has happened yet).
    pub fn is_done(&self) -> bool {
        !self.started || self.t >= self.config.horizon
    }

    /// The current observation.
    pub fn observation(&self) -> Observation {
        Observation::new(
            self.config.obs_mode,
            self.dynamics.p_max(),
            &self.command,
            &self.position,
            &self.task.target,
        )
    }

    /// The current info (position, target, distance, error, command).
    pub fn info(&self) -> StepInfo {
        StepInfo::new(self.t, self.position, self.task.target, self.command)
    }

    /// Start an episode. `seed`: `Some(s)` starts the episode (and the seed stream) at `s`; `None`
    /// takes the next seed of the stream (see [`SeedStream`]). `initial`: the pressures to settle
    /// at (kPa, within [0, p_max]); `None` starts at rest (all 0).
    pub fn reset(
        &mut self,
        seed: Option<u64>,
        initial: Option<&Pressures>,
    ) -> Result<(Observation, StepInfo), EnvError> {
        let start = initial.copied().unwrap_or([0.0; N_MUSCLES]);
        check_initial(&start, self.dynamics.p_max())?;
        let episode_seed = self.seeds.episode_seed(seed);
        self.position = self.dynamics.reset(&start, episode_seed)?;
        self.episode_seed = episode_seed;
        self.command = start;
        self.t = 0;
        self.started = true;
        Ok((self.observation(), self.info()))
    }

    /// Advance one control period with `action` (six values; clipped to [−1, 1], then scaled by
    /// Δu_max and added to the commanded pressures, which are clamped to [0, p_max]).
    ///
    /// A non-finite action or a wrong length is an error and leaves the environment unchanged.
    pub fn step(&mut self, action: &[f64]) -> Result<Step, EnvError> {
        check_action(action, None)?;
        if !self.started {
            return Err(EnvError::NotReset { arm: None });
        }
        if self.t >= self.config.horizon {
            return Err(EnvError::EpisodeOver {
                arm: None,
                horizon: self.config.horizon,
            });
        }
        let mut command = self.command;
        apply_action(
            &mut command,
            action,
            self.config.delta_u_max_kpa,
            self.dynamics.p_max(),
        );
        self.position = self.dynamics.step(&command)?;
        self.command = command;
        self.t += 1;
        let (reward, truncated) = outcome(&self.config, &self.position, &self.task.target, self.t);
        Ok(Step {
            obs: self.observation(),
            reward,
            terminated: false,
            truncated,
            info: self.info(),
        })
    }
}
