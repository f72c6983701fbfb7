//! The vectorised reaching environment: B arms with their own tasks, stepped in one batched call.

use pcm_core::{BatchDynamics, Position, Pressures, N_MUSCLES};
use serde::{Deserialize, Serialize};

use crate::config::EnvConfig;
use crate::error::EnvError;
use crate::step::{
    apply_action, check_action, check_initial, check_target, outcome, write_obs, Observation,
    SeedStream, StepInfo,
};
use crate::task::Task;

/// What [`VecEnv::step`] does with an arm whose episode has ended — the three modes of Gymnasium
/// 1.x (`gymnasium.vector.AutoresetMode`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Autoreset {
    /// No automatic reset: stepping an arm whose episode is over is an error
    /// ([`EnvError::EpisodeOver`]); reset it with [`VecEnv::reset_arm`] first.
    #[default]
    Disabled,
    /// Gymnasium's default: the step *after* an episode ended resets that arm instead of
    /// stepping it (its action is ignored); it returns the reset observation, reward 0,
    /// `truncated = false`, and marks the arm in [`VecStep::autoreset`].
    NextStep,
    /// The step that ends an episode resets the arm at once: its row of [`VecStep::obs`] is the
    /// reset observation, the last observation and info of the ended episode are in
    /// [`VecStep::final_obs`] / [`VecStep::final_info`], and the arm is marked in
    /// [`VecStep::autoreset`]; reward and `truncated` are those of the ending step.
    SameStep,
}

/// Output buffers of [`VecEnv::step`], allocated once by [`VecEnv::output`] and reused, so a
/// step allocates nothing. Row b of each buffer belongs to arm b.
#[derive(Debug, Clone, PartialEq)]
pub struct VecStep {
    /// Observations, B × obs_dim, row-major.
    pub obs: Vec<f64>,
    /// Rewards r = −‖x − x*‖² / scale², B values.
    pub rewards: Vec<f64>,
    /// Always false (reaching has no terminal state), B values.
    pub terminated: Vec<bool>,
    /// True for arms whose episode reached the horizon in this step, B values.
    pub truncated: Vec<bool>,
    /// Per-arm info (position, target, distance, error, command) of the returned observation.
    pub info: Vec<StepInfo>,
    /// Arms that were reset automatically in this call (see [`Autoreset`]).
    pub autoreset: Vec<bool>,
    /// [`Autoreset::SameStep`]: the final observation of each arm marked in `autoreset`
    /// (B × obs_dim; rows of other arms are stale).
    pub final_obs: Vec<f64>,
    /// [`Autoreset::SameStep`]: the final info of each arm marked in `autoreset`.
    pub final_info: Vec<StepInfo>,
}

/// B reaching environments over one [`BatchDynamics`] backend, each with its own task, seed
/// stream and step counter, advanced by one batched `step_all` per step.
///
/// Arm b behaves exactly like a [`crate::ReachEnv`] over the same backend reset with the same
/// seeds and driven by the same actions. Actions are passed flat, B × 6 row-major (a
/// `&[[f64; 6]]` becomes that with `.as_flattened()`); observations and rewards are written into
/// caller buffers; nothing is allocated per step.
#[derive(Debug, Clone)]
pub struct VecEnv<B> {
    dynamics: B,
    config: EnvConfig,
    autoreset: Autoreset,
    targets: Vec<Position>,
    commands: Vec<Pressures>,
    next_commands: Vec<Pressures>,
    positions: Vec<Position>,
    initial: Vec<Pressures>,
    t: Vec<usize>,
    started: Vec<bool>,
    seeds: Vec<SeedStream>,
    episode_seeds: Vec<u64>,
    resetting: Vec<bool>,
}

/// Where the core step writes (slices into a [`VecStep`] or the caller's buffers).
struct Out<'a> {
    obs: &'a mut [f64],
    rewards: &'a mut [f64],
    truncated: Option<&'a mut [bool]>,
    info: Option<&'a mut [StepInfo]>,
    autoreset: Option<&'a mut [bool]>,
    final_obs: Option<&'a mut [f64]>,
    final_info: Option<&'a mut [StepInfo]>,
}

impl<B: BatchDynamics> VecEnv<B> {
    /// One environment per arm of `dynamics`, arm b with task `tasks[b]` (`tasks.len()` must be
    /// the batch size). Autoreset starts [`Autoreset::Disabled`]. Call [`VecEnv::reset_all`]
    /// before the first step.
    pub fn new(dynamics: B, config: EnvConfig, tasks: &[Task]) -> Result<Self, EnvError> {
        config.validate()?;
        let n = dynamics.len();
        if tasks.len() != n {
            return Err(EnvError::Length {
                what: "task list",
                expected: n,
                got: tasks.len(),
            });
        }
        for task in tasks {
            check_target(&task.target)?;
        }
        Ok(Self {
            dynamics,
            config,
            autoreset: Autoreset::Disabled,
            targets: tasks.iter().map(|t| t.target).collect(),
            commands: vec![[0.0; N_MUSCLES]; n],
            next_commands: vec![[0.0; N_MUSCLES]; n],
            positions: vec![[0.0; 3]; n],
            initial: vec![[0.0; N_MUSCLES]; n],
            t: vec![0; n],
            started: vec![false; n],
            seeds: vec![SeedStream::default(); n],
            episode_seeds: vec![0; n],
            resetting: vec![false; n],
        })
    }

    /// Number of arms B.
    pub fn len(&self) -> usize {
        self.targets.len()
    }

    /// True when there is no arm.
    pub fn is_empty(&self) -> bool {
        self.targets.is_empty()
    }

    /// Number of observation components per arm.
    pub fn obs_dim(&self) -> usize {
        self.config.obs_dim()
    }

    /// The configuration.
    pub fn config(&self) -> &EnvConfig {
        &self.config
    }

    /// The autoreset mode.
    pub fn autoreset(&self) -> Autoreset {
        self.autoreset
    }

    /// Set the autoreset mode (see [`Autoreset`]).
    pub fn set_autoreset(&mut self, mode: Autoreset) {
        self.autoreset = mode;
    }

    /// The dynamics backend.
    pub fn dynamics(&self) -> &B {
        &self.dynamics
    }

    /// Output buffers sized for this environment, to pass to [`VecEnv::step`] again and again.
    pub fn output(&self) -> VecStep {
        let n = self.len();
        let d = self.obs_dim();
        let blank = StepInfo::new(0, [0.0; 3], [0.0; 3], [0.0; N_MUSCLES]);
        VecStep {
            obs: vec![0.0; n * d],
            rewards: vec![0.0; n],
            terminated: vec![false; n],
            truncated: vec![false; n],
            info: vec![blank; n],
            autoreset: vec![false; n],
            final_obs: vec![0.0; n * d],
            final_info: vec![blank; n],
        }
    }

    fn arm_index(&self, arm: usize) -> Result<(), EnvError> {
        if arm < self.len() {
            Ok(())
        } else {
            Err(EnvError::ArmIndex {
                index: arm,
                len: self.len(),
            })
        }
    }

    /// The task of arm `arm`.
    pub fn task(&self, arm: usize) -> Result<Task, EnvError> {
        self.arm_index(arm)?;
        Ok(Task::new(self.targets[arm]))
    }

    /// Set the task of arm `arm` (takes effect from its next reward and observation).
    pub fn set_task(&mut self, arm: usize, task: Task) -> Result<(), EnvError> {
        self.arm_index(arm)?;
        check_target(&task.target)?;
        self.targets[arm] = task.target;
        Ok(())
    }

    /// Set the tasks of all arms (`tasks.len()` must be B).
    pub fn set_tasks(&mut self, tasks: &[Task]) -> Result<(), EnvError> {
        if tasks.len() != self.len() {
            return Err(EnvError::Length {
                what: "task list",
                expected: self.len(),
                got: tasks.len(),
            });
        }
        for task in tasks {
            check_target(&task.target)?;
        }
        for (t, task) in self.targets.iter_mut().zip(tasks) {
            *t = task.target;
        }
        Ok(())
    }

    /// The targets x* of all arms, in mm.
    pub fn targets(&self) -> &[Position] {
        &self.targets
    }

    /// The last measured tip positions of all arms, in mm.
    pub fn positions(&self) -> &[Position] {
        &self.positions
    }

    /// The commanded pressures of all arms, in kPa.
    pub fn commands(&self) -> &[Pressures] {
        &self.commands
    }

    /// Steps taken in the current episode of arm `arm` (0 for an index out of range).
    pub fn t(&self, arm: usize) -> usize {
        self.t.get(arm).copied().unwrap_or(0)
    }

    /// The seeds the current episodes were started with.
    pub fn episode_seeds(&self) -> &[u64] {
        &self.episode_seeds
    }

    /// True when arm `arm` has reached its horizon or was never reset.
    pub fn is_done(&self, arm: usize) -> bool {
        arm >= self.len() || !self.started[arm] || self.t[arm] >= self.config.horizon
    }

    /// The info of arm `arm` now.
    pub fn info(&self, arm: usize) -> Result<StepInfo, EnvError> {
        self.arm_index(arm)?;
        Ok(self.info_of(arm))
    }

    fn info_of(&self, b: usize) -> StepInfo {
        StepInfo::new(
            self.t[b],
            self.positions[b],
            self.targets[b],
            self.commands[b],
        )
    }

    /// The observation of arm `arm` now.
    pub fn observation(&self, arm: usize) -> Result<Observation, EnvError> {
        self.arm_index(arm)?;
        Ok(Observation::new(
            self.config.obs_mode,
            self.dynamics.p_max(),
            &self.commands[arm],
            &self.positions[arm],
            &self.targets[arm],
        ))
    }

    fn write_arm_obs(&self, b: usize, row: &mut [f64]) {
        write_obs(
            self.config.obs_mode,
            self.dynamics.p_max(),
            &self.commands[b],
            &self.positions[b],
            &self.targets[b],
            row,
        );
    }

    /// Reset arm `arm` as [`crate::ReachEnv::reset`]: `seed` `Some(s)` starts it (and its seed
    /// stream) at `s`, `None` draws the next seed of its stream; `initial` are the pressures to
    /// settle at (kPa; `None` = rest), also used by its later automatic resets.
    pub fn reset_arm(
        &mut self,
        arm: usize,
        seed: Option<u64>,
        initial: Option<&Pressures>,
    ) -> Result<(Observation, StepInfo), EnvError> {
        self.arm_index(arm)?;
        let start = initial.copied().unwrap_or([0.0; N_MUSCLES]);
        check_initial(&start, self.dynamics.p_max())?;
        self.initial[arm] = start;
        self.restart(arm, seed)?;
        Ok((self.observation(arm)?, self.info_of(arm)))
    }

    /// Settle arm `b` at its initial pressures with the next episode seed.
    fn restart(&mut self, b: usize, seed: Option<u64>) -> Result<(), EnvError> {
        let mut seeds = self.seeds[b];
        let episode_seed = seeds.episode_seed(seed);
        self.positions[b] = self.dynamics.reset_arm(b, &self.initial[b], episode_seed)?;
        self.seeds[b] = seeds;
        self.episode_seeds[b] = episode_seed;
        self.commands[b] = self.initial[b];
        self.t[b] = 0;
        self.started[b] = true;
        Ok(())
    }

    /// Reset every arm at rest: with `Some(s)` arm b gets seed s + b (wrapping; Gymnasium's
    /// convention), with `None` each arm draws from its own stream. Writes the observations
    /// (B × obs_dim) into `obs`.
    pub fn reset_all(&mut self, seed: Option<u64>, obs: &mut [f64]) -> Result<(), EnvError> {
        let d = self.obs_dim();
        if obs.len() != self.len() * d {
            return Err(EnvError::Length {
                what: "observation buffer",
                expected: self.len() * d,
                got: obs.len(),
            });
        }
        for b in 0..self.len() {
            self.initial[b] = [0.0; N_MUSCLES];
            self.restart(b, seed.map(|s| s.wrapping_add(b as u64)))?;
            self.write_arm_obs(b, &mut obs[b * d..(b + 1) * d]);
        }
        Ok(())
    }

    /// Step every arm under the configured [`Autoreset`] mode, writing everything into `out`
    /// (from [`VecEnv::output`]). `actions`: B × 6, row-major; each row is clipped to [−1, 1],
    /// scaled by Δu_max and added to that arm's commanded pressures (clamped to [0, p_max]).
    ///
    /// All actions and arm states are checked before anything moves: a non-finite action, a
    /// wrong length, an arm never reset or (autoreset disabled) an arm whose episode is over is
    /// an error that leaves the environment unchanged.
    pub fn step(&mut self, actions: &[f64], out: &mut VecStep) -> Result<(), EnvError> {
        let n = self.len();
        let d = self.obs_dim();
        check_len("output observation buffer", n * d, out.obs.len())?;
        check_len("output reward buffer", n, out.rewards.len())?;
        check_len("output terminated buffer", n, out.terminated.len())?;
        check_len("output truncated buffer", n, out.truncated.len())?;
        check_len("output info buffer", n, out.info.len())?;
        check_len("output autoreset buffer", n, out.autoreset.len())?;
        check_len(
            "output final observation buffer",
            n * d,
            out.final_obs.len(),
        )?;
        check_len("output final info buffer", n, out.final_info.len())?;
        out.terminated.fill(false);
        let mode = self.autoreset;
        self.step_core(
            actions,
            mode,
            Out {
                obs: &mut out.obs,
                rewards: &mut out.rewards,
                truncated: Some(&mut out.truncated),
                info: Some(&mut out.info),
                autoreset: Some(&mut out.autoreset),
                final_obs: Some(&mut out.final_obs),
                final_info: Some(&mut out.final_info),
            },
        )
    }

    /// The lean lock-step form for rollouts (e.g. MAML): step every arm with `actions`
    /// (B × 6), write observations (B × obs_dim) into `obs` and rewards (B) into `rewards`.
    /// Never resets automatically, whatever the mode: every arm must be mid-episode. After H
    /// calls from a [`VecEnv::reset_all`] every arm is done.
    pub fn step_into(
        &mut self,
        actions: &[f64],
        obs: &mut [f64],
        rewards: &mut [f64],
    ) -> Result<(), EnvError> {
        check_len("observation buffer", self.len() * self.obs_dim(), obs.len())?;
        check_len("reward buffer", self.len(), rewards.len())?;
        self.step_core(
            actions,
            Autoreset::Disabled,
            Out {
                obs,
                rewards,
                truncated: None,
                info: None,
                autoreset: None,
                final_obs: None,
                final_info: None,
            },
        )
    }

    fn step_core(
        &mut self,
        actions: &[f64],
        mode: Autoreset,
        mut out: Out<'_>,
    ) -> Result<(), EnvError> {
        let n = self.len();
        let d = self.obs_dim();
        let h = self.config.horizon;
        check_len("action batch (B × 6)", n * N_MUSCLES, actions.len())?;
        // Check everything before any state changes.
        for b in 0..n {
            let a = &actions[b * N_MUSCLES..(b + 1) * N_MUSCLES];
            check_action(a, Some(b))?;
            if !self.started[b] {
                return Err(EnvError::NotReset { arm: Some(b) });
            }
            let over = self.t[b] >= h;
            if over && mode != Autoreset::NextStep {
                return Err(EnvError::EpisodeOver {
                    arm: Some(b),
                    horizon: h,
                });
            }
            self.resetting[b] = over;
        }
        let p_max = self.dynamics.p_max();
        let du = self.config.delta_u_max_kpa;
        for b in 0..n {
            let mut c = self.commands[b];
            if !self.resetting[b] {
                apply_action(
                    &mut c,
                    &actions[b * N_MUSCLES..(b + 1) * N_MUSCLES],
                    du,
                    p_max,
                );
            }
            self.next_commands[b] = c;
        }
        self.dynamics
            .step_all(&self.next_commands, &mut self.positions)?;
        for b in 0..n {
            let row = b * d..(b + 1) * d;
            if self.resetting[b] {
                // NextStep: this arm's step was a placeholder; the reset overwrites its state.
                self.restart(b, None)?;
                self.write_arm_obs(b, &mut out.obs[row]);
                out.rewards[b] = 0.0;
                set(&mut out.truncated, b, false);
                set(&mut out.autoreset, b, true);
                if let Some(info) = out.info.as_deref_mut() {
                    info[b] = self.info_of(b);
                }
                continue;
            }
            self.commands[b] = self.next_commands[b];
            self.t[b] += 1;
            let (reward, truncated) = outcome(
                &self.config,
                &self.positions[b],
                &self.targets[b],
                self.t[b],
            );
            out.rewards[b] = reward;
            set(&mut out.truncated, b, truncated);
            self.write_arm_obs(b, &mut out.obs[row.clone()]);
            if let Some(info) = out.info.as_deref_mut() {
                info[b] = self.info_of(b);
            }
            let same_step_reset = truncated && mode == Autoreset::SameStep;
            set(&mut out.autoreset, b, same_step_reset);
            if same_step_reset {
                if let Some(f) = out.final_obs.as_deref_mut() {
                    f[row.clone()].copy_from_slice(&out.obs[row.clone()]);
                }
                if let Some(f) = out.final_info.as_deref_mut() {
                    f[b] = self.info_of(b);
                }
                self.restart(b, None)?;
                self.write_arm_obs(b, &mut out.obs[row]);
                if let Some(info) = out.info.as_deref_mut() {
                    info[b] = self.info_of(b);
                }
            }
        }
        Ok(())
    }
}

fn set(buf: &mut Option<&mut [bool]>, i: usize, v: bool) {
    if let Some(b) = buf.as_deref_mut() {
        b[i] = v;
    }
}

fn check_len(what: &'static str, expected: usize, got: usize) -> Result<(), EnvError> {
    if expected == got {
        Ok(())
    } else {
        Err(EnvError::Length {
            what,
            expected,
            got,
        })
    }
}
