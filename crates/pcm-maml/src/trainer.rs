//! The MAML meta-trainer (SPEC §7): per iteration, sample a meta-batch of targets from p(T);
//! for each task (in parallel) roll out B trajectories with θ, take the inner REINFORCE step to
//! θ'_i, roll out B more with θ'_i; then one TRPO outer step on the post-adaptation data.
//!
//! Every random stream of iteration i (tasks, environment noise, action noise) is derived from
//! (seed, i, task, phase) only, so a run resumed from a checkpoint at iteration i continues
//! exactly as the uninterrupted run — whatever the number of threads.

use crate::checkpoint::{self, PolicyMeta};
use crate::inner::InnerUpdate;
use crate::meta::{inner_eval, trpo_step, MetaTask, Samples, StepReport, TrpoConfig};
use crate::policy::{Arch, GaussianMlp};
use crate::returns::{check_discount, AdvantageNorm};
use crate::rollout::{derive_seed, rollout, ActionMode, Rollout};
use crate::MamlError;
use pcm_core::BatchDynamics;
use pcm_env::{EnvConfig, Task, TaskDistribution, VecEnv};
use pcm_twin::TwinConfig;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::time::Instant;

/// Meta-training configuration (TOML: unknown keys rejected, missing ones take the defaults:
/// [`MamlConfig::default`], which differs from the paper's SPEC §7 [`MamlConfig::paper`] in the
/// inner update). `[env]` and `[tasks]` are the environment and the task distribution.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MamlConfig {
    /// Meta-iterations in total (default 100; the paper's configuration 300).
    pub iterations: usize,
    /// Tasks per meta-batch n.
    pub meta_batch: usize,
    /// Trajectories per task and phase B (the horizon is `env.horizon`).
    pub trajectories: usize,
    /// Inner step size α.
    pub alpha: f64,
    /// Discount γ.
    pub gamma: f64,
    /// GAE λ.
    pub gae_lambda: f64,
    /// Normalisation of the advantages (SPEC §7: per task).
    pub advantage_norm: AdvantageNorm,
    /// KL radius δ of the outer step.
    pub max_kl: f64,
    /// Conjugate-gradient iterations.
    pub cg_iters: usize,
    /// Damping of the meta-Fisher product.
    pub cg_damping: f64,
    /// Line-search trials.
    pub ls_steps: usize,
    /// Line-search backtracking ratio.
    pub ls_ratio: f64,
    /// First-order MAML (drop the (I − αH) factors).
    pub first_order: bool,
    /// Inner steps K of the meta-objective (the paper: 1). Adaptation from the meta-policy
    /// takes the same K steps first ([`crate::InnerUpdate`]).
    pub inner_steps: usize,
    /// Meta-SGD: learn a step size per parameter and inner step in the outer loop (else every
    /// step is `alpha`).
    pub meta_sgd: bool,
    /// The trust region's meta-Fisher through the first-order Jacobian, the meta-gradient
    /// second order ([`TrpoConfig::first_order_fisher`]): CG costs one F·v per iteration.
    pub first_order_fisher: bool,
    /// Log-std ℓ₀ … ℓ_K of the policy that samples the data of inner step k (K + 1 values; the
    /// last one samples the post-adaptation data), as adaptation's exploration schedule sets it;
    /// empty: the policy's own log-std, adapted by the inner steps (the paper).
    pub inner_log_std: Vec<f64>,
    /// Hidden layer widths of the policy.
    pub hidden: Vec<usize>,
    /// Initial log-std ℓ of the random initialisation.
    pub init_log_std: f64,
    /// Write a checkpoint every this many iterations (0: only at the end).
    pub checkpoint_every: usize,
    /// Only statically reachable targets (IK on the twin); off for tests with toy dynamics.
    pub reachable_only: bool,
    /// Seed of the run.
    pub seed: u64,
    /// The environment.
    pub env: EnvConfig,
    /// The task distribution p(T).
    pub tasks: TaskDistribution,
}

impl Default for MamlConfig {
    /// The meta-training that optimises the adaptation that is used (issue "Adaptation in ≤ 10
    /// updates", bench/results/maml-adapt.md): three inner steps with per-parameter step sizes
    /// learned by Meta-SGD (from α = 0.03), the exploration noise of adaptation's first updates
    /// (ℓ = −1.5, −1.6, −1.7, −1.8) and its per-step advantage normalisation, 100 iterations.
    /// [`MamlConfig::paper`] is the paper's.
    fn default() -> Self {
        Self {
            iterations: 100,
            inner_steps: 3,
            meta_sgd: true,
            alpha: 0.03,
            inner_log_std: vec![-1.5, -1.6, -1.7, -1.8],
            advantage_norm: AdvantageNorm::PerStep,
            ..Self::paper()
        }
    }
}

impl MamlConfig {
    /// The paper's MAML (SPEC §7): one inner SGD step of α = 0.1 at the policy's own log-std,
    /// advantages normalised per task, 300 iterations.
    pub fn paper() -> Self {
        Self {
            iterations: 300,
            meta_batch: 20,
            trajectories: 20,
            alpha: 0.1,
            gamma: 0.99,
            gae_lambda: 1.0,
            advantage_norm: AdvantageNorm::Task,
            max_kl: 0.01,
            cg_iters: 10,
            cg_damping: 1e-5,
            ls_steps: 15,
            ls_ratio: 0.8,
            first_order: false,
            inner_steps: 1,
            meta_sgd: false,
            first_order_fisher: false,
            inner_log_std: Vec::new(),
            hidden: vec![256, 256],
            init_log_std: 0.0,
            checkpoint_every: 10,
            reachable_only: true,
            seed: 0,
            env: EnvConfig::default(),
            tasks: TaskDistribution::default(),
        }
    }
    /// The TRPO settings.
    pub fn trpo(&self) -> TrpoConfig {
        TrpoConfig {
            alpha: self.alpha,
            max_kl: self.max_kl,
            cg_iters: self.cg_iters,
            cg_damping: self.cg_damping,
            ls_steps: self.ls_steps,
            ls_ratio: self.ls_ratio,
            first_order: self.first_order,
            meta_sgd: self.meta_sgd,
            first_order_fisher: self.first_order_fisher,
        }
    }

    /// The inner update of a fresh run for `pol`: `inner_steps` steps of the constant `alpha`
    /// with the `inner_log_std` schedule (the start of Meta-SGD when `meta_sgd`).
    pub fn inner_update<T: pcm_num::Float>(
        &self,
        pol: &GaussianMlp<T>,
    ) -> Result<InnerUpdate<T>, MamlError> {
        InnerUpdate::constant(
            pol,
            self.inner_steps,
            self.alpha,
            self.inner_log_std.clone(),
            self.advantage_norm,
            self.meta_sgd,
        )
    }

    /// The policy architecture for this environment.
    pub fn arch(&self) -> Arch {
        Arch {
            obs_dim: self.env.obs_dim(),
            hidden: self.hidden.clone(),
            act_dim: pcm_env::ACTION_DIM,
        }
    }

    /// Check every field; errors name the field and the value.
    pub fn validate(&self) -> Result<(), MamlError> {
        let bad = |f: &str, v: String, want: &str| {
            Err(MamlError::Config(format!("{f} = {v}: expected {want}")))
        };
        if self.meta_batch == 0 {
            return bad("meta_batch", "0".into(), "≥ 1");
        }
        if self.trajectories < 2 {
            return bad("trajectories", self.trajectories.to_string(), "≥ 2");
        }
        if self.inner_steps == 0 {
            return bad("inner_steps", "0".into(), "≥ 1");
        }
        if !self.inner_log_std.is_empty() && self.inner_log_std.len() != self.inner_steps + 1 {
            return bad(
                "inner_log_std",
                format!("{:?}", self.inner_log_std),
                &format!("none or inner_steps + 1 = {} values", self.inner_steps + 1),
            );
        }
        if let Some(l) = self.inner_log_std.iter().find(|l| !l.is_finite()) {
            return bad("inner_log_std", l.to_string(), "finite values");
        }
        check_discount(self.gamma, self.gae_lambda)?;
        if !self.init_log_std.is_finite() {
            return bad(
                "init_log_std",
                self.init_log_std.to_string(),
                "a finite number",
            );
        }
        self.trpo().validate()?;
        self.arch().validate()?;
        self.env.validate()?;
        self.tasks.validate()?;
        Ok(())
    }
}

/// What one meta-iteration did (logged to `/train/metrics`).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct IterationMetrics {
    /// Iteration index (0-based).
    pub iteration: usize,
    /// Mean return of the pre-adaptation trajectories.
    pub pre_return: f64,
    /// Mean return of the post-adaptation trajectories.
    pub post_return: f64,
    /// Mean final distance to the target before adaptation, mm.
    pub pre_distance_mm: f64,
    /// Mean final distance after adaptation, mm.
    pub post_distance_mm: f64,
    /// The outer step.
    pub step: StepReport,
    /// Wall time of the rollouts, s.
    pub rollout_s: f64,
    /// Wall time of the outer step, s.
    pub trpo_s: f64,
    /// Wall time of the iteration, s.
    pub time_s: f64,
}

impl IterationMetrics {
    /// (name, value) pairs for the metrics log.
    pub fn pairs(&self) -> Vec<(&'static str, f64)> {
        let s = &self.step;
        vec![
            ("pre_return", self.pre_return),
            ("post_return", self.post_return),
            ("pre_distance_mm", self.pre_distance_mm),
            ("post_distance_mm", self.post_distance_mm),
            ("accepted", if s.accepted { 1.0 } else { 0.0 }),
            ("loss_before", s.loss_before),
            ("loss_after", s.loss_after),
            ("kl", s.kl),
            ("step_scale", s.step_scale),
            ("step_norm", s.step_norm),
            ("grad_norm", s.grad_norm),
            ("ls_steps", s.ls_steps as f64),
            ("cg_residual", s.cg_residual),
            ("cg_iterations", s.cg_iterations as f64),
            ("shs", s.shs),
            ("rollout_s", self.rollout_s),
            ("trpo_s", self.trpo_s),
            ("time_s", self.time_s),
        ]
    }
}

fn mean_distance(r: &Rollout) -> f64 {
    (0..r.n_traj)
        .map(|b| r.final_error(b).iter().map(|e| e * e).sum::<f64>().sqrt())
        .sum::<f64>()
        / r.n_traj.max(1) as f64
}

/// The meta-trainer: the policy, one [`VecEnv`] of B arms per task slot, and the iteration count.
pub struct Trainer<B> {
    cfg: MamlConfig,
    twin: TwinConfig,
    pol: GaussianMlp<f32>,
    envs: Vec<VecEnv<B>>,
    iteration: usize,
}

impl<B: BatchDynamics> Trainer<B> {
    /// A fresh run: random policy (seeded by `cfg.seed`), `make(B)` builds the dynamics of one
    /// task slot; `twin` is the workspace model for the reachability of sampled targets.
    pub fn new(
        cfg: MamlConfig,
        twin: TwinConfig,
        make: impl FnMut(usize) -> Result<B, MamlError>,
    ) -> Result<Self, MamlError> {
        cfg.validate()?;
        let pol = GaussianMlp::init(
            cfg.arch(),
            cfg.init_log_std,
            derive_seed(cfg.seed, &[u64::MAX - 1]),
        )?;
        Self::with_policy(cfg, twin, pol, 0, make)
    }

    /// Continue from a policy at `iteration` (a checkpoint); the architecture must match `cfg`.
    pub fn with_policy(
        cfg: MamlConfig,
        twin: TwinConfig,
        mut pol: GaussianMlp<f32>,
        iteration: usize,
        mut make: impl FnMut(usize) -> Result<B, MamlError>,
    ) -> Result<Self, MamlError> {
        cfg.validate()?;
        match pol.inner() {
            None => {
                let u = cfg.inner_update(&pol)?;
                pol.set_inner(Some(u))?;
            }
            Some(u) => {
                let m = u.meta();
                if m.steps != cfg.inner_steps
                    || m.log_std != cfg.inner_log_std
                    || m.learned_alpha != cfg.meta_sgd
                {
                    return Err(MamlError::Config(format!(
                        "the policy's inner update {m:?} does not match the configuration's \
                         (inner_steps {}, inner_log_std {:?}, meta_sgd {})",
                        cfg.inner_steps, cfg.inner_log_std, cfg.meta_sgd
                    )));
                }
            }
        }
        if pol.arch() != &cfg.arch() {
            return Err(MamlError::Config(format!(
                "policy architecture {:?} does not match the configuration's {:?}",
                pol.arch(),
                cfg.arch()
            )));
        }
        let placeholder = vec![Task::new([0.0, 0.0, 830.0]); cfg.trajectories];
        let envs = (0..cfg.meta_batch)
            .map(|_| {
                let dyns = make(cfg.trajectories)?;
                VecEnv::new(dyns, cfg.env, &placeholder).map_err(MamlError::Env)
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self {
            cfg,
            twin,
            pol,
            envs,
            iteration,
        })
    }

    /// Resume from the checkpoint in `dir` (its configuration, policy and iteration), with the
    /// total number of iterations optionally changed.
    pub fn resume(
        dir: &Path,
        iterations: Option<usize>,
        twin: TwinConfig,
        make: impl FnMut(usize) -> Result<B, MamlError>,
    ) -> Result<Self, MamlError> {
        let (pol, meta) = checkpoint::load(dir)?;
        let mut cfg: MamlConfig =
            serde_json::from_value(meta.config.clone()).map_err(|e| MamlError::Checkpoint {
                path: dir.display().to_string(),
                reason: format!("training configuration in the checkpoint: {e}"),
            })?;
        if let Some(n) = iterations {
            cfg.iterations = n;
        }
        if meta.rng.seed != cfg.seed {
            return Err(MamlError::Checkpoint {
                path: dir.display().to_string(),
                reason: format!(
                    "seed {} in the rng state differs from the config's {}",
                    meta.rng.seed, cfg.seed
                ),
            });
        }
        Self::with_policy(cfg, twin, pol, meta.rng.next_iteration as usize, make)
    }

    /// The configuration.
    pub fn config(&self) -> &MamlConfig {
        &self.cfg
    }

    /// The current policy θ.
    pub fn policy(&self) -> &GaussianMlp<f32> {
        &self.pol
    }

    /// Iterations completed.
    pub fn iteration(&self) -> usize {
        self.iteration
    }

    /// Whether the configured number of iterations is done.
    pub fn done(&self) -> bool {
        self.iteration >= self.cfg.iterations
    }

    /// The metadata record of the current state.
    pub fn meta(&self) -> Result<PolicyMeta, MamlError> {
        let config = serde_json::to_value(&self.cfg)?;
        Ok(PolicyMeta::new(
            self.pol.arch().clone(),
            self.iteration as u64,
            self.cfg.seed,
            config,
        ))
    }

    /// Write the checkpoint (policy + metadata) into `dir`, atomically.
    pub fn save(&self, dir: &Path) -> Result<(), MamlError> {
        checkpoint::save(dir, &self.pol, &self.meta()?)
    }

    /// The meta-batch of iteration `it`.
    fn sample_tasks(&self, it: usize) -> Result<Vec<Task>, MamlError> {
        let seed = derive_seed(self.cfg.seed, &[it as u64, u64::MAX]);
        let n = self.cfg.meta_batch;
        let r = if self.cfg.reachable_only {
            self.cfg.tasks.sample(&self.twin, n, seed)
        } else {
            self.cfg.tasks.sample_filtered(n, seed, |_| true)
        };
        r.map_err(MamlError::Env)
    }

    /// One meta-iteration, top to bottom.
    pub fn iterate(&mut self) -> Result<IterationMetrics, MamlError> {
        let t0 = Instant::now();
        let it = self.iteration;
        let cfg = &self.cfg;
        let seed = cfg.seed;
        let (gamma, lambda) = (cfg.gamma, cfg.gae_lambda);
        let norm = cfg.advantage_norm;

        // 1. A meta-batch of targets from p(T).
        let tasks = self.sample_tasks(it)?;

        // 2. Per task, in parallel: D_0 with θ_0, the inner step to θ_1, D_1 with θ_1, … and the
        //    post-adaptation D' with θ_K (the inner update of `crate::inner`).
        let pol = &self.pol;
        let update = pol
            .inner()
            .ok_or_else(|| MamlError::Config("the meta-policy has no inner update".into()))?;
        let per_task = self
            .envs
            .par_iter_mut()
            .zip(tasks.par_iter())
            .enumerate()
            .map(|(i, (env, task))| {
                let (i, it) = (i as u64, it as u64);
                env.set_tasks(&vec![*task; env.len()])
                    .map_err(MamlError::Env)?;
                let mut phase = |pol: &GaussianMlp<f32>, k: u64| {
                    rollout(
                        env,
                        pol,
                        derive_seed(seed, &[it, i, 2 * k]),
                        ActionMode::Sample(derive_seed(seed, &[it, i, 2 * k + 1])),
                    )
                };
                let mut cur = pol.clone();
                update.prepare(0, &mut cur);
                let mut inner = Vec::with_capacity(update.steps());
                let mut pre_stats = [0.0; 2];
                for k in 0..update.steps() {
                    let r = phase(&cur, k as u64)?;
                    if k == 0 {
                        pre_stats = [r.mean_return(), mean_distance(&r)];
                    }
                    let d: Samples<f32> = r.to_samples(gamma, lambda, update.advantage_norm())?;
                    let ev = inner_eval(&cur, &d)?;
                    cur = cur.with_params(update.apply(k, &cur, &ev.grad, 1.0))?;
                    inner.push(d);
                }
                let post = phase(&cur, update.steps() as u64)?;
                let outer: Samples<f32> = post.to_samples(gamma, lambda, norm)?;
                Ok((
                    MetaTask { inner, outer },
                    [
                        pre_stats[0],
                        post.mean_return(),
                        pre_stats[1],
                        mean_distance(&post),
                    ],
                ))
            })
            .collect::<Result<Vec<_>, MamlError>>()?;
        let rollout_s = t0.elapsed().as_secs_f64();
        let (data, stats): (Vec<_>, Vec<_>) = per_task.into_iter().unzip();
        let n = stats.len().max(1) as f64;
        let avg = |k: usize| stats.iter().map(|s: &[f64; 4]| s[k]).sum::<f64>() / n;

        // 3. The TRPO outer step on the post-adaptation surrogate (rejected steps leave θ as is).
        let t1 = Instant::now();
        let step = trpo_step(&mut self.pol, &data, &self.cfg.trpo())?;
        let trpo_s = t1.elapsed().as_secs_f64();

        self.iteration += 1;
        Ok(IterationMetrics {
            iteration: it,
            pre_return: avg(0),
            post_return: avg(1),
            pre_distance_mm: avg(2),
            post_distance_mm: avg(3),
            step,
            rollout_s,
            trpo_s,
            time_s: t0.elapsed().as_secs_f64(),
        })
    }
}

/// Run `trainer` to its configured number of iterations: after every iteration log the metrics
/// to `/train/metrics` (source `meta-train`) when a logger is given, call `on_iteration`, and
/// write a checkpoint into `out_dir` every `checkpoint_every` iterations and at the end.
/// `stop` is polled between iterations (Ctrl-C): the run then checkpoints and returns early.
pub fn run_training<B: BatchDynamics>(
    trainer: &mut Trainer<B>,
    out_dir: &Path,
    mut logger: Option<&mut pcm_log::Logger>,
    stop: Option<&std::sync::atomic::AtomicBool>,
    mut on_iteration: impl FnMut(&IterationMetrics),
) -> Result<(), MamlError> {
    let every = trainer.config().checkpoint_every;
    while !trainer.done() {
        if stop.is_some_and(|s| s.load(std::sync::atomic::Ordering::Relaxed)) {
            break;
        }
        let m = trainer.iterate()?;
        if let Some(log) = logger.as_deref_mut() {
            let t = log.now_ns();
            log.metrics(t, "meta-train", m.iteration as u64, &m.pairs())?;
        }
        on_iteration(&m);
        if every > 0 && trainer.iteration().is_multiple_of(every) {
            trainer.save(out_dir)?;
        }
    }
    trainer.save(out_dir)
}
