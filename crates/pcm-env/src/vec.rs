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
    /// Per step: arms whose placeholder step is a reset (next-step autoreset), then arms that
    /// reset in this step.
    resetting: Vec<bool>,
    par_arms: usize,
}

/// Arms per rayon task in the per-arm loops of [`VecEnv::step`] and [`VecEnv::step_into`] by
/// default (see [`VecEnv::set_par_arms`]): a batch of at most this many arms runs them on the
/// calling thread, so adaptation (B = 20) and the smaller batches pay no fork–join.
///
/// Chosen by measurement (`cargo bench -p pcm-env --bench env -- twin_batch_env`, the default
/// against `serial_loops`; bench/results/perf.md section 5): those loops cost some tens of
/// nanoseconds per arm on a plain step (about a twin step per arm only on the one step in
/// H + 1 that resets), so a range must hold a few hundred arms before handing half of it to
/// another thread saves more than the hand-over costs; at B = 256 the serial loops were the
/// faster in every round.
pub const VEC_PAR_ARMS: usize = 256;

/// Where the core step writes (slices into a [`VecStep`] or the caller's buffers), rows of a
/// contiguous range of arms.
struct Out<'a> {
    obs: &'a mut [f64],
    rewards: &'a mut [f64],
    truncated: Option<&'a mut [bool]>,
    info: Option<&'a mut [StepInfo]>,
    autoreset: Option<&'a mut [bool]>,
    final_obs: Option<&'a mut [f64]>,
    final_info: Option<&'a mut [StepInfo]>,
}

impl<'a> Out<'a> {
    /// The same rows, borrowed for a shorter time.
    fn reborrow(&mut self) -> Out<'_> {
        Out {
            obs: self.obs,
            rewards: self.rewards,
            truncated: self.truncated.as_deref_mut(),
            info: self.info.as_deref_mut(),
            autoreset: self.autoreset.as_deref_mut(),
            final_obs: self.final_obs.as_deref_mut(),
            final_info: self.final_info.as_deref_mut(),
        }
    }

    /// The rows of arms `..mid` and `mid..` (observation rows of `d` values).
    fn split_at(self, mid: usize, d: usize) -> (Self, Self) {
        let (obs_a, obs_b) = self.obs.split_at_mut(mid * d);
        let (rewards_a, rewards_b) = self.rewards.split_at_mut(mid);
        let (truncated_a, truncated_b) = split_opt(self.truncated, mid);
        let (info_a, info_b) = split_opt(self.info, mid);
        let (autoreset_a, autoreset_b) = split_opt(self.autoreset, mid);
        let (final_obs_a, final_obs_b) = split_opt(self.final_obs, mid * d);
        let (final_info_a, final_info_b) = split_opt(self.final_info, mid);
        (
            Out {
                obs: obs_a,
                rewards: rewards_a,
                truncated: truncated_a,
                info: info_a,
                autoreset: autoreset_a,
                final_obs: final_obs_a,
                final_info: final_info_a,
            },
            Out {
                obs: obs_b,
                rewards: rewards_b,
                truncated: truncated_b,
                info: info_b,
                autoreset: autoreset_b,
                final_obs: final_obs_b,
                final_info: final_info_b,
            },
        )
    }
}

fn split_opt<T>(s: Option<&mut [T]>, mid: usize) -> (Option<&mut [T]>, Option<&mut [T]>) {
    match s {
        Some(s) => {
            let (a, b) = s.split_at_mut(mid);
            (Some(a), Some(b))
        }
        None => (None, None),
    }
}

/// The per-arm state of a contiguous range of arms that the step's per-arm loops read and
/// write; index i is the range's i-th arm.
struct Arms<'a> {
    targets: &'a [Position],
    positions: &'a [Position],
    initial: &'a [Pressures],
    commands: &'a mut [Pressures],
    next_commands: &'a mut [Pressures],
    t: &'a mut [usize],
    seeds: &'a mut [SeedStream],
    episode_seeds: &'a mut [u64],
    resetting: &'a mut [bool],
}

impl<'a> Arms<'a> {
    fn len(&self) -> usize {
        self.targets.len()
    }

    /// Arms `..mid` and `mid..`.
    fn split_at(self, mid: usize) -> (Self, Self) {
        let (targets_a, targets_b) = self.targets.split_at(mid);
        let (positions_a, positions_b) = self.positions.split_at(mid);
        let (initial_a, initial_b) = self.initial.split_at(mid);
        let (commands_a, commands_b) = self.commands.split_at_mut(mid);
        let (next_a, next_b) = self.next_commands.split_at_mut(mid);
        let (t_a, t_b) = self.t.split_at_mut(mid);
        let (seeds_a, seeds_b) = self.seeds.split_at_mut(mid);
        let (episode_a, episode_b) = self.episode_seeds.split_at_mut(mid);
        let (resetting_a, resetting_b) = self.resetting.split_at_mut(mid);
        (
            Arms {
                targets: targets_a,
                positions: positions_a,
                initial: initial_a,
                commands: commands_a,
                next_commands: next_a,
                t: t_a,
                seeds: seeds_a,
                episode_seeds: episode_a,
                resetting: resetting_a,
            },
            Arms {
                targets: targets_b,
                positions: positions_b,
                initial: initial_b,
                commands: commands_b,
                next_commands: next_b,
                t: t_b,
                seeds: seeds_b,
                episode_seeds: episode_b,
                resetting: resetting_b,
            },
        )
    }

    fn info(&self, i: usize) -> StepInfo {
        StepInfo::new(
            self.t[i],
            self.positions[i],
            self.targets[i],
            self.commands[i],
        )
    }
}

/// The constants of one step, shared by every range of arms.
struct Ctx<'a> {
    config: &'a EnvConfig,
    mode: Autoreset,
    p_max: f64,
    d: usize,
}

impl Ctx<'_> {
    fn write_obs(&self, arms: &Arms<'_>, i: usize, row: &mut [f64]) {
        write_obs(
            self.config.obs_mode,
            self.p_max,
            &arms.commands[i],
            &arms.positions[i],
            &arms.targets[i],
            row,
        );
    }

    /// After the dynamics stepped: rewards, flags, observations and info of every arm; arms
    /// that reset in this step are left marked in `resetting`, with their episode seeds drawn.
    fn outcomes(&self, a: Arms<'_>, mut out: Out<'_>) {
        let d = self.d;
        for i in 0..a.len() {
            let row = i * d..(i + 1) * d;
            if a.resetting[i] {
                // NextStep: this arm's step was a placeholder; the reset overwrites its state.
                a.episode_seeds[i] = a.seeds[i].episode_seed(None);
                out.rewards[i] = 0.0;
                set(&mut out.truncated, i, false);
                set(&mut out.autoreset, i, true);
                continue;
            }
            a.commands[i] = a.next_commands[i];
            a.t[i] += 1;
            let (reward, truncated) = outcome(self.config, &a.positions[i], &a.targets[i], a.t[i]);
            out.rewards[i] = reward;
            set(&mut out.truncated, i, truncated);
            self.write_obs(&a, i, &mut out.obs[row.clone()]);
            if let Some(info) = out.info.as_deref_mut() {
                info[i] = a.info(i);
            }
            let same_step_reset = truncated && self.mode == Autoreset::SameStep;
            set(&mut out.autoreset, i, same_step_reset);
            if same_step_reset {
                if let Some(f) = out.final_obs.as_deref_mut() {
                    f[row.clone()].copy_from_slice(&out.obs[row]);
                }
                if let Some(f) = out.final_info.as_deref_mut() {
                    f[i] = a.info(i);
                }
                a.episode_seeds[i] = a.seeds[i].episode_seed(None);
                a.resetting[i] = true;
            }
        }
    }

    /// After the resets: the new episodes of the arms marked in `resetting` (their positions
    /// are the reset measurements), their observations and info.
    fn restarted(&self, a: Arms<'_>, mut out: Out<'_>) {
        let d = self.d;
        for i in 0..a.len() {
            if !a.resetting[i] {
                continue;
            }
            a.commands[i] = a.initial[i];
            a.t[i] = 0;
            self.write_obs(&a, i, &mut out.obs[i * d..(i + 1) * d]);
            if let Some(info) = out.info.as_deref_mut() {
                info[i] = a.info(i);
            }
        }
    }
}

/// Run `f` over `arms` and `out` on the calling thread when there are at most `chunk` arms,
/// else split them into ranges of about `chunk` arms run in parallel (rayon's fork–join;
/// nothing is allocated). `d`: observation components per arm.
fn for_ranges<F>(chunk: usize, d: usize, arms: Arms<'_>, out: Out<'_>, f: &F)
where
    F: Fn(Arms<'_>, Out<'_>) + Sync,
{
    let n = arms.len();
    if n <= chunk {
        return f(arms, out);
    }
    let mid = (n / chunk / 2).max(1) * chunk;
    let (arms_a, arms_b) = arms.split_at(mid);
    let (out_a, out_b) = out.split_at(mid, d);
    rayon::join(
        || for_ranges(chunk, d, arms_a, out_a, f),
        || for_ranges(chunk, d, arms_b, out_b, f),
    );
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
            par_arms: VEC_PAR_ARMS,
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

    /// Arms per rayon task in the per-arm loops of a step (default [`VEC_PAR_ARMS`]).
    pub fn par_arms(&self) -> usize {
        self.par_arms
    }

    /// Set the arms per rayon task in the per-arm loops of a step (clipping and adding the
    /// actions; rewards, observations and info; automatic resets): a batch of at most `arms`
    /// arms runs them on the calling thread, one arm after another, and resets its arms with
    /// [`BatchDynamics::reset_arm`]; a larger one splits them into ranges of about `arms` arms
    /// on rayon's threads and resets with [`BatchDynamics::reset_masked`]. `usize::MAX` keeps
    /// every batch serial; 0 counts as 1. The results are the same bit for bit either way. The
    /// backend's `step_all` has its own threading.
    pub fn set_par_arms(&mut self, arms: usize) {
        self.par_arms = arms.max(1);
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
        let p_max = self.dynamics.p_max();
        let du = self.config.delta_u_max_kpa;
        // Check everything before any state changes (`next_commands` and `resetting` are
        // scratch), and form the new commands: each arm's action clipped, scaled and added
        // (an arm about to reset keeps its command). A few nanoseconds per arm: on the calling
        // thread.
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
            let mut c = self.commands[b];
            if !over {
                apply_action(&mut c, a, du, p_max);
            }
            self.next_commands[b] = c;
        }
        let ctx = Ctx {
            config: &self.config,
            mode,
            p_max,
            d,
        };
        let parallel = n > self.par_arms;
        let chunk = self.par_arms;
        macro_rules! arms {
            () => {
                Arms {
                    targets: &self.targets,
                    positions: &self.positions,
                    initial: &self.initial,
                    commands: &mut self.commands,
                    next_commands: &mut self.next_commands,
                    t: &mut self.t,
                    seeds: &mut self.seeds,
                    episode_seeds: &mut self.episode_seeds,
                    resetting: &mut self.resetting,
                }
            };
        }
        self.dynamics
            .step_all(&self.next_commands, &mut self.positions)?;
        for_ranges(chunk, d, arms!(), out.reborrow(), &|a, o| {
            ctx.outcomes(a, o)
        });
        if !self.resetting.iter().any(|r| *r) {
            return Ok(());
        }
        if parallel {
            self.dynamics.reset_masked(
                &self.resetting,
                &self.initial,
                &self.episode_seeds,
                &mut self.positions,
            )?;
        } else {
            for b in 0..n {
                if self.resetting[b] {
                    self.positions[b] =
                        self.dynamics
                            .reset_arm(b, &self.initial[b], self.episode_seeds[b])?;
                }
            }
        }
        for_ranges(chunk, d, arms!(), out, &|a, o| ctx.restarted(a, o));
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
