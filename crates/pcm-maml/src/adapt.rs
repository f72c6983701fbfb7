//! Fast adaptation to a new task (paper §4.3, SPEC §7–8): REINFORCE from a given initialisation
//! (the meta-policy, or a random one as the baseline) with the same settings for both.
//!
//! Each update samples `trajectories` episodes with the current policy, fits the linear baseline,
//! forms normalised advantages and takes one step on L_in = −(1/N) Σ Â log π. From a
//! meta-policy the first K updates are its learned inner update ([`crate::InnerUpdate`]: the
//! steps meta-training optimised, with their step sizes, normalisation and log-std), so the
//! procedure that is measured is the one that was meta-trained; the rest use the configured
//! optimiser (Adam, as in the paper, or SGD), as do all updates from a random initialisation.
//! Those steps also descend a saturation penalty ([`saturation_penalty`]) that keeps the means
//! within what the arm can apply, so the exploration noise keeps seeing every muscle.
//! After every update the mean-action policy is evaluated on one episode: its final error
//! x_H − x* is the SPEC §8 metric.
//!
//! Defaults beyond the paper (which gives only "Adam, 20 trajectories"), chosen by the held-out
//! experiment of bench/results/maml.md: advantages normalised per time step, and an exploration
//! schedule that anneals the log-std from −1.5 to −3.5 over 20 updates. With the paper's
//! per-task normalisation and the policy's own log-std the final error stalls near 10 mm: the
//! transient's large errors dominate the normalised gradient and σ ≈ 0.2–0.5 (20–50 kPa per
//! step) hides the last millimetres in sampling noise.

use crate::inner::InnerUpdate;
use crate::meta::{inner_eval, sgd_params};
use crate::policy::GaussianMlp;
use crate::returns::{check_discount, AdvantageNorm};
use crate::rollout::{derive_seed, rollout, ActionMode, Rollout};
use crate::MamlError;
use pcm_core::{BatchDynamics, Position};
use pcm_env::{RewardKind, VecEnv};
use pcm_num::{Adam, AdamConfig, Float};
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// The optimiser of the adaptation updates after the first `sgd_first`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Optimizer {
    /// Adam with learning rate `lr` (the paper).
    Adam,
    /// Plain gradient descent with step `alpha`.
    Sgd,
    /// Meta-SGD's own update: after the meta-policy's K learned inner steps, keep taking its
    /// last step (the per-parameter step sizes α_{K−1}, its normalisation and log-std ℓ_K
    /// unless the schedule is on). A policy without an inner update (a random
    /// initialisation) falls back to Adam.
    Learned,
    /// Natural policy gradient (Kakade 2001; TRPO's step without its line search): solve
    /// (F + λI) x = g by conjugate gradients, F the Fisher of the policy on the batch's
    /// states ([`GaussianMlp::fisher_vp`]), and step θ ← θ − β x with β = √(2δ / xᵀ(F + λI)x),
    /// so that the step's mean KL is δ = `natural_max_kl` (second order, up to λ‖x‖²). For the Gaussian
    /// policy the KL of a mean change is Σ_k Δμ_k² / (2σ_k²): the step in action space is
    /// ≈ σ√(2δ), so it shrinks with the exploration noise, where Adam's per-parameter
    /// steps of ≈ η on all 69k parameters do not.
    Natural,
}

/// Distance scale of [`AdaptConfig::reward`], mm (the paper's 100 mm; with normalised
/// advantages only its ratio to the errors' spread matters).
pub const ADAPT_REWARD_SCALE_MM: f64 = 100.0;

/// Settings of [`adapt`] (TOML/JSON; unknown fields rejected, missing ones defaulted).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AdaptConfig {
    /// Number of updates.
    pub updates: usize,
    /// Trajectories sampled per update (paper: 20).
    pub trajectories: usize,
    /// Optimiser after the learned inner steps and the first `sgd_first` updates (default
    /// [`Optimizer::Natural`]; the paper's is Adam).
    pub optimizer: Optimizer,
    /// Adam learning rate η (of the first update; see `lr_final`).
    pub lr: f64,
    /// Learning-rate anneal: η_u = η + (η_final − η)·min(1, u / U_η), the same shape as the
    /// log-std schedule (`None`: η throughout).
    pub lr_final: Option<f64>,
    /// U_η: length of the learning-rate anneal in updates.
    pub lr_anneal_updates: usize,
    /// δ of [`Optimizer::Natural`]: the mean KL of each step, to second order (default 1.0,
    /// chosen on the tuning targets among 0.01, 0.1, 0.3 and 1; bench/results/maml-adapt.md).
    pub natural_max_kl: f64,
    /// Conjugate-gradient iterations of [`Optimizer::Natural`].
    pub natural_cg_iters: usize,
    /// Damping λ of [`Optimizer::Natural`]'s Fisher, (F + λI).
    pub natural_damping: f64,
    /// Number of initial updates taken as the meta-training inner SGD step α.
    pub sgd_first: usize,
    /// SGD step α (the meta-training inner step size).
    pub alpha: f64,
    /// Discount γ.
    pub gamma: f64,
    /// GAE λ.
    pub gae_lambda: f64,
    /// Normalisation of the advantages: per time step by default (`per_step`); SPEC §7's
    /// meta-training normalisation is per task (`task`).
    pub advantage_norm: AdvantageNorm,
    /// Exploration schedule (not in the paper): when on, the policy's log-std ℓ (every
    /// dimension) follows ℓ_u = ℓ_start + (ℓ_final − ℓ_start)·min(1, u / U) over the updates u,
    /// overwriting its gradient steps; when off, ℓ is the initialisation's and is learned. The
    /// same schedule for both initialisations. Why: a large ℓ explores (and escapes the dead
    /// zones where a pressure sits clamped at 0 or p_max), a small one lets a 20-trajectory
    /// gradient resolve the last millimetres (see bench/results/maml.md).
    pub log_std_schedule: bool,
    /// ℓ_start: log-std of the first update (σ = e^−1.5 ≈ 0.22, i.e. 22 kPa per step).
    pub log_std_start: f64,
    /// ℓ_final: log-std from update U on (σ = e^−3.5 ≈ 0.03, 3 kPa per step).
    pub log_std_final: f64,
    /// U: length of the anneal in updates (default 40: with the exploration that follows the
    /// error, a target still far away keeps its noise longer, and one already close does not
    /// wait for it; bench/results/maml-adapt.md, round 5).
    pub log_std_anneal_updates: usize,
    /// e_ref of the exploration that follows the error (not in the paper; 0: off), mm. After
    /// each evaluation with max-abs final error e, the log-std of the next update is at most
    /// ℓ_final + ln(max(e, e_ref) / e_ref): the noise σ shrinks in proportion to the error,
    /// down to σ_final at e_ref, instead of waiting for the time schedule. With the natural
    /// step, whose size in action space is ≈ σ√(2δ), the step shrinks with it. The error is
    /// that of the policy the step started from (the evaluation comes before the update).
    /// Default 3 mm (the precision the adaptation is judged by), chosen on the tuning targets
    /// among 2, 3 and 4 mm, with and without the time schedule (round 5).
    pub log_std_error_ref_mm: f64,
    /// Converge and stay: return the best policy the evaluations saw (the lowest max-abs final
    /// error; the first of equals) instead of the last. Every update is still taken and
    /// recorded; [`AdaptSummary`]'s final figures are those of the returned policy.
    pub keep_best: bool,
    /// Updates without a new best evaluation after which the policy reverts to the best, the
    /// step (Adam's `lr` and SGD's `alpha`) is multiplied by `shrink` and Adam's moments are
    /// reset (0: never).
    pub patience: usize,
    /// Factor on the step at each such shrink, in (0, 1].
    pub shrink: f64,
    /// Stop (converged) at the shrink after this many (0: never stop on shrinks).
    pub max_shrinks: usize,
    /// Stop (converged) as soon as an evaluation's max-abs final error is ≤ this, mm (0: never).
    /// On a plant every update costs `trajectories` episodes: stopping there saves arm time.
    pub stop_error_mm: f64,
    /// Apply the meta-policy's learned inner update ([`crate::InnerUpdate`], the K steps that
    /// meta-training optimised, with their step sizes, advantage normalisation and log-std
    /// ℓ₀ … ℓ_K) as the first K updates, then continue with `optimizer` and the log-std
    /// schedule from update K + 1 on. Ignored for a policy without one (a random
    /// initialisation). The adapted policy never carries it.
    pub inner_update: bool,
    /// The reward the updates maximise, recomputed from each trajectory's measured positions
    /// and its target with a 100 mm scale (`None`: the environment's own, SPEC §6's eq. 18 by
    /// default). The records' returns stay the environment's. Default `distance`,
    /// r = −‖x − x*‖ / 100 mm: with eq. 18's r = −‖x − x*‖² / (100 mm)² the last millimetres
    /// weigh little against the transient from rest, and the updates settle 5–20 mm short of
    /// many targets (bench/results/maml-adapt.md).
    pub reward: Option<RewardKind>,
    /// Antithetic sampling ([`ActionMode::Antithetic`]): the trajectories of an update come
    /// in pairs with opposite exploration noise, which cancels much of the 20-trajectory
    /// gradient's noise near the target.
    pub antithetic: bool,
    /// c of the saturation penalty ([`saturation_penalty`]), added to the optimizer's steps
    /// (not to the learned inner steps, which meta-training optimised without it; 0: off).
    /// It pulls means that reach past the action clip or the pressure clamp back to the edge
    /// of what the arm can apply, where exploration noise can feel the reward again: without
    /// it a muscle whose mean sits at −0.7 below vented never moves, and the error stalls
    /// 4–20 mm from the target. Default 0.1, chosen on the tuning targets among 0.01, 0.05,
    /// 0.1, 0.3, 1 and 10 (bench/results/maml-adapt.md, round 4).
    pub saturation_penalty: f64,
    /// Seed of the sampling noise and the environment noise.
    pub seed: u64,
}

impl Default for AdaptConfig {
    fn default() -> Self {
        Self {
            updates: 60,
            trajectories: 20,
            optimizer: Optimizer::Natural,
            lr: 1e-3,
            lr_final: None,
            lr_anneal_updates: 40,
            natural_max_kl: 1.0,
            natural_cg_iters: 10,
            natural_damping: 1e-3,
            sgd_first: 0,
            alpha: 0.1,
            gamma: 0.99,
            gae_lambda: 1.0,
            advantage_norm: AdvantageNorm::PerStep,
            log_std_schedule: true,
            log_std_start: -1.5,
            log_std_final: -3.5,
            log_std_anneal_updates: 40,
            log_std_error_ref_mm: 3.0,
            keep_best: true,
            patience: 0,
            shrink: 0.5,
            max_shrinks: 0,
            stop_error_mm: 0.0,
            inner_update: true,
            reward: Some(RewardKind::Distance),
            antithetic: false,
            saturation_penalty: 0.1,
            seed: 0,
        }
    }
}

impl AdaptConfig {
    /// The adaptation the plant fine-tuning ([`crate::plant::FinetuneConfig`]) was tuned and
    /// measured with (bench/results/lab): the defaults before the natural step, Adam at η and
    /// the environment's own reward (eq. 18). The plant procedures keep it until they are
    /// measured again with [`Optimizer::Natural`], the distance reward, the saturation
    /// penalty and the exploration that follows the error (its schedule: 20 updates).
    pub fn measured_on_plants() -> Self {
        Self {
            optimizer: Optimizer::Adam,
            reward: None,
            saturation_penalty: 0.0,
            log_std_anneal_updates: 20,
            log_std_error_ref_mm: 0.0,
            ..Self::default()
        }
    }

    /// How an update's trajectories sample their actions, with the given seed.
    pub fn sampling(&self, seed: u64) -> ActionMode {
        if self.antithetic {
            ActionMode::Antithetic(seed)
        } else {
            ActionMode::Sample(seed)
        }
    }

    /// The scheduled log-std of update u: ℓ_start + (ℓ_final − ℓ_start)·min(1, u / U).
    pub fn log_std_at(&self, u: usize) -> f64 {
        let f = (u as f64 / self.log_std_anneal_updates.max(1) as f64).min(1.0);
        self.log_std_start + (self.log_std_final - self.log_std_start) * f
    }

    /// The log-std of update u after an evaluation with max-abs error `error_mm` (`None`: none
    /// yet): min(ℓ_u, ℓ_final + ln(max(e, e_ref) / e_ref)) with
    /// [`AdaptConfig::log_std_error_ref_mm`] = e_ref, else [`AdaptConfig::log_std_at`].
    pub fn log_std_after(&self, u: usize, error_mm: Option<f64>) -> f64 {
        let timed = self.log_std_at(u);
        let e_ref = self.log_std_error_ref_mm;
        match error_mm {
            Some(e) if e_ref > 0.0 && e.is_finite() => {
                timed.min(self.log_std_final + (e.max(e_ref) / e_ref).ln())
            }
            _ => timed,
        }
    }

    /// The Adam learning rate of update u, before any shrink: η + (η_final − η)·min(1, u / U_η).
    pub fn lr_at(&self, u: usize) -> f64 {
        match self.lr_final {
            None => self.lr,
            Some(f) => {
                let t = (u as f64 / self.lr_anneal_updates.max(1) as f64).min(1.0);
                self.lr * (1.0 - t) + f * t
            }
        }
    }

    /// Check every field; the message names the field and the value.
    pub fn validate(&self) -> Result<(), MamlError> {
        let bad = |f: &str, v: String, want: &str| {
            Err(MamlError::Config(format!("{f} = {v}: expected {want}")))
        };
        if self.trajectories == 0 {
            return bad("trajectories", "0".into(), "≥ 1");
        }
        for (f, v) in [
            ("lr", self.lr),
            ("lr_final", self.lr_final.unwrap_or(self.lr)),
            ("natural_max_kl", self.natural_max_kl),
            ("alpha", self.alpha),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(f, v.to_string(), "a finite value > 0");
            }
        }
        for (f, v) in [
            ("log_std_start", self.log_std_start),
            ("log_std_final", self.log_std_final),
        ] {
            if !(v.is_finite() && (-20.0..=5.0).contains(&v)) {
                return bad(f, v.to_string(), "a log-std in [-20, 5]");
            }
        }
        if !(self.natural_damping.is_finite() && self.natural_damping >= 0.0) {
            return bad(
                "natural_damping",
                self.natural_damping.to_string(),
                "a finite value ≥ 0",
            );
        }
        if !(self.saturation_penalty.is_finite() && self.saturation_penalty >= 0.0) {
            return bad(
                "saturation_penalty",
                self.saturation_penalty.to_string(),
                "a finite value ≥ 0 (0: off)",
            );
        }
        if !(self.log_std_error_ref_mm.is_finite() && self.log_std_error_ref_mm >= 0.0) {
            return bad(
                "log_std_error_ref_mm",
                self.log_std_error_ref_mm.to_string(),
                "a finite error ≥ 0 mm (0: off)",
            );
        }
        if !(self.shrink.is_finite() && self.shrink > 0.0 && self.shrink <= 1.0) {
            return bad("shrink", self.shrink.to_string(), "a factor in (0, 1]");
        }
        if !(self.stop_error_mm.is_finite() && self.stop_error_mm >= 0.0) {
            return bad(
                "stop_error_mm",
                self.stop_error_mm.to_string(),
                "a finite error ≥ 0 mm (0: off)",
            );
        }
        check_discount(self.gamma, self.gae_lambda)?;
        Ok(())
    }
}

/// The policy after `update` updates.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct UpdateRecord {
    /// Number of updates taken so far (0 = the initialisation).
    pub update: usize,
    /// Mean return of the trajectories sampled with this policy.
    pub sampled_return: f64,
    /// Return of the mean-action evaluation episode.
    pub eval_return: f64,
    /// Final error x_H − x* of the evaluation episode per axis, mm.
    pub error_mm: [f64; 3],
    /// max over axes of |error|, mm.
    pub max_abs_error_mm: f64,
    /// ‖error‖, mm.
    pub euclidean_error_mm: f64,
    /// Wall time since the start of the adaptation, s.
    pub elapsed_s: f64,
}

/// Result of [`adapt`] with the SPEC §8 metrics.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct AdaptSummary {
    /// Target, mm.
    pub target: Position,
    /// One record per policy (updates 0..=U).
    pub records: Vec<UpdateRecord>,
    /// First update after which max abs error ≤ 3 mm (`None`: never).
    pub updates_to_3mm: Option<usize>,
    /// First update at which the 5-update moving average of the sampled return has closed 95 %
    /// of the gap between its first and best values.
    pub updates_to_plateau: usize,
    /// Final error of the returned policy per axis, mm: the best evaluated with
    /// [`AdaptConfig::keep_best`], else the last.
    pub final_error_mm: [f64; 3],
    /// Its max abs error, mm.
    pub max_abs_error_mm: f64,
    /// Its Euclidean error, mm.
    pub euclidean_error_mm: f64,
    /// Index into `records` of the returned policy.
    pub returned: usize,
    /// Why the adaptation stopped before its last update (`None`: it ran them all).
    pub stopped: Option<StopReason>,
    /// Wall time of the whole adaptation, s.
    pub wall_s: f64,
    /// Tip positions of the returned policy's evaluation episode (for the position/error-vs-step
    /// figures).
    pub final_positions: Vec<Position>,
}

/// First index u with max abs error ≤ `tol_mm`.
pub fn updates_to_error(records: &[UpdateRecord], tol_mm: f64) -> Option<usize> {
    records
        .iter()
        .find(|r| r.max_abs_error_mm <= tol_mm)
        .map(|r| r.update)
}

/// SPEC §8 "updates to plateau": trailing 5-update moving average m_u of the returns (fewer
/// values at the start); the first u with m_u ≥ m_0 + 0.95 (max m − m_0).
pub fn updates_to_plateau(returns: &[f64]) -> usize {
    if returns.is_empty() {
        return 0;
    }
    let ma: Vec<f64> = (0..returns.len())
        .map(|u| {
            let lo = u.saturating_sub(4);
            returns[lo..=u].iter().sum::<f64>() / (u - lo + 1) as f64
        })
        .collect();
    let best = ma.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let goal = ma[0] + 0.95 * (best - ma[0]);
    ma.iter().position(|&m| m >= goal).unwrap_or(0)
}

/// Evaluate the mean-action policy on one episode of `eval_env` (arm 0): (return, final error,
/// positions).
pub fn evaluate<E: BatchDynamics, T: Float>(
    pol: &GaussianMlp<T>,
    eval_env: &mut VecEnv<E>,
    seed: u64,
) -> Result<(f64, [f64; 3], Vec<Position>), MamlError> {
    let r = rollout(eval_env, pol, seed, ActionMode::Mean)?;
    let h = r.horizon;
    Ok((
        r.rewards[..h].iter().sum(),
        r.final_error(0),
        r.positions[..h].to_vec(),
    ))
}

/// What an evaluation of the current policy means for the procedure ([`Adapter::evaluated`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// Take the next update on a batch sampled with the policy that was evaluated.
    Continue,
    /// `patience` evaluations without a new best: the policy was reverted to the best and the
    /// step shrunk. The batch sampled before the revert is stale: sample a new one, no update.
    Reverted,
    /// Converged: stop adapting.
    Converged(StopReason),
}

/// Why an adaptation stopped before its last update.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// An evaluation reached [`AdaptConfig::stop_error_mm`].
    ErrorReached,
    /// [`AdaptConfig::max_shrinks`] shrinks of the step brought no new best.
    NoImprovement,
}

#[derive(Debug, Clone)]
struct Best<T> {
    params: Vec<T>,
    update: usize,
    /// Index of the evaluation (0, 1, … in the order reported) that saw this policy.
    evaluation: usize,
    max_abs_error_mm: f64,
}

/// One adaptation update after another on batches of trajectories, whoever collects them: the
/// optimiser state, the exploration schedule and the converge-and-stay rule of
/// [`AdaptConfig`]. [`adapt`] drives it over a [`VecEnv`]; `pcm run-hw finetune` over episodes
/// run one after another on the real arm.
///
/// Converge and stay (the plant issue's update, one for every caller): after each evaluation
/// the caller reports the policy's max-abs final error e_u to [`Adapter::evaluated`]. The best
/// policy so far, argmin_u e_u, is kept; after `patience` evaluations without a new best the
/// policy reverts to it, the step shrinks by `shrink` (η ← shrink·η, Adam's moments reset), and
/// after `max_shrinks` such shrinks, or once e_u ≤ `stop_error_mm`, the procedure has
/// converged. [`Adapter::finish`] puts the best policy back (with `keep_best`), so what a
/// procedure returns is the best it evaluated, not wherever the last noisy step left it.
#[derive(Debug, Clone)]
pub struct Adapter<T: Float> {
    cfg: AdaptConfig,
    inner: Option<InnerUpdate<T>>,
    adam: Adam<T>,
    update: usize,
    evaluations: usize,
    step_scale: f64,
    best: Option<Best<T>>,
    since_best: usize,
    shrinks: usize,
    /// Max-abs error of the latest evaluation of the policy as it is (for the exploration
    /// that follows the error).
    error_mm: Option<f64>,
}

impl<T: Float> Adapter<T> {
    /// Start adapting `pol`: check the settings, take the policy's inner update (applied as the
    /// first updates with [`AdaptConfig::inner_update`]; removed from `pol` either way) and set
    /// the log-std of update 0.
    pub fn new(cfg: &AdaptConfig, pol: &mut GaussianMlp<T>) -> Result<Self, MamlError> {
        cfg.validate()?;
        let inner = pol.take_inner().filter(|_| cfg.inner_update);
        let adam = Adam::<T>::new(
            AdamConfig {
                lr: cfg.lr,
                ..AdamConfig::default()
            },
            pol.n_params(),
        );
        let a = Self {
            cfg: cfg.clone(),
            inner,
            adam,
            update: 0,
            evaluations: 0,
            step_scale: 1.0,
            best: None,
            since_best: 0,
            shrinks: 0,
            error_mm: None,
        };
        a.schedule(pol);
        Ok(a)
    }

    /// Whether update `u` is one of the inner update's steps.
    fn learned(&self, u: usize) -> Option<&InnerUpdate<T>> {
        self.inner.as_ref().filter(|i| u < i.steps())
    }

    /// The log-std of update u: ℓ_u of the inner update for u ≤ K (the policy's own when it
    /// schedules none), then the configured schedule.
    fn schedule(&self, pol: &mut GaussianMlp<T>) {
        if let Some(i) = self.inner.as_ref().filter(|i| self.update <= i.steps()) {
            i.prepare(self.update, pol);
        } else if self.cfg.log_std_schedule {
            let o = pol.log_std_offset();
            let l = T::from_f64(self.cfg.log_std_after(self.update, self.error_mm));
            pol.params_mut()[o..].fill(l);
        }
    }

    /// Number of updates taken so far.
    pub fn updates(&self) -> usize {
        self.update
    }

    /// The factor the shrinks have put on the step so far (1 before any).
    pub fn step_scale(&self) -> f64 {
        self.step_scale
    }

    /// The best evaluation so far: (the number of updates its policy had taken, its max-abs
    /// error in mm).
    pub fn best(&self) -> Option<(usize, f64)> {
        self.best.as_ref().map(|b| (b.update, b.max_abs_error_mm))
    }

    /// Report the evaluation of `pol` as it is now (after [`Adapter::updates`] updates): its
    /// max-abs final error in mm. Keeps it if it is the best so far; applies the patience,
    /// shrink and stop rules of the converge-and-stay update (see the type's docs). A
    /// non-finite error is never the best.
    pub fn evaluated(&mut self, pol: &mut GaussianMlp<T>, max_abs_error_mm: f64) -> Verdict {
        let better = max_abs_error_mm.is_finite()
            && self
                .best
                .as_ref()
                .is_none_or(|b| max_abs_error_mm < b.max_abs_error_mm);
        if better {
            self.best = Some(Best {
                params: pol.params().to_vec(),
                update: self.update,
                evaluation: self.evaluations,
                max_abs_error_mm,
            });
            self.since_best = 0;
        } else {
            self.since_best += 1;
        }
        self.evaluations += 1;
        // Takes effect with the next update's schedule: this update's batch is already
        // sampled at the current log-std.
        self.error_mm = Some(max_abs_error_mm);
        let c = &self.cfg;
        if c.stop_error_mm > 0.0 && max_abs_error_mm <= c.stop_error_mm {
            return Verdict::Converged(StopReason::ErrorReached);
        }
        if c.patience > 0 && self.since_best >= c.patience {
            if c.max_shrinks > 0 && self.shrinks >= c.max_shrinks {
                return Verdict::Converged(StopReason::NoImprovement);
            }
            if let Some(b) = &self.best {
                pol.params_mut().copy_from_slice(&b.params);
                self.error_mm = Some(b.max_abs_error_mm);
            }
            self.step_scale *= c.shrink;
            self.adam.reset();
            self.shrinks += 1;
            self.since_best = 0;
            self.schedule(pol);
            return Verdict::Reverted;
        }
        Verdict::Continue
    }

    /// End the procedure: with `keep_best`, put the best evaluated policy into `pol`. Returns
    /// the index of the evaluation that saw it, in the order [`Adapter::evaluated`] was called
    /// (`None`: nothing finite was evaluated, or `keep_best` is off and `pol` is the last
    /// policy). With reverts this differs from its number of updates ([`Adapter::best`]).
    pub fn finish(&self, pol: &mut GaussianMlp<T>) -> Option<usize> {
        if !self.cfg.keep_best {
            return None;
        }
        let b = self.best.as_ref()?;
        pol.params_mut().copy_from_slice(&b.params);
        Some(b.evaluation)
    }

    /// One update on trajectories sampled with `pol`: returns, baseline, advantages
    /// ([`AdaptConfig::advantage_norm`]), ∇L_in, then for the first K updates the learned inner
    /// step ([`InnerUpdate::apply`], with its own normalisation); every later step is taken on
    /// g = ∇L_in + ∇P, P the [`saturation_penalty`] with c = [`AdaptConfig::saturation_penalty`]:
    /// the SGD step θ − αg for the first `sgd_first` updates (or always with
    /// [`Optimizer::Sgd`]), else the natural step or Adam on g, all scaled by the shrinks so
    /// far; then the log-std of the next update. A non-finite loss or gradient never reaches
    /// the policy: the step is skipped (returns `false`) and the schedule still advances.
    pub fn update(&mut self, pol: &mut GaussianMlp<T>, batch: &Rollout) -> Result<bool, MamlError> {
        let c = &self.cfg;
        // The inner update's step k: its own steps first, then with `Optimizer::Learned` its
        // last one again.
        let learned = self
            .learned(self.update)
            .map(|i| (i, self.update))
            .or_else(|| {
                self.inner
                    .as_ref()
                    .filter(|_| c.optimizer == Optimizer::Learned)
                    .map(|i| (i, i.steps() - 1))
            });
        let norm = learned.map_or(c.advantage_norm, |(i, _)| i.advantage_norm());
        let samples = match c.reward {
            None => batch.to_samples::<T>(c.gamma, c.gae_lambda, norm)?,
            Some(kind) => batch
                .with_reward(kind, ADAPT_REWARD_SCALE_MM)
                .to_samples::<T>(c.gamma, c.gae_lambda, norm)?,
        };
        let mut inner = inner_eval(pol, &samples)?;
        if learned.is_none() && c.saturation_penalty > 0.0 {
            let (_, gp) = saturation_penalty(pol, &inner.fwd, batch, c.saturation_penalty)?;
            for (g, p) in inner.grad.iter_mut().zip(&gp) {
                *g += *p;
            }
        }
        let finite = inner.loss.is_finite() && pcm_num::all_finite(&inner.grad);
        if finite {
            if let Some((i, k)) = learned {
                let p = i.apply(k, pol, &inner.grad, self.step_scale);
                pol.params_mut().copy_from_slice(&p);
            } else if self.update < c.sgd_first || c.optimizer == Optimizer::Sgd {
                let p = sgd_params(pol.params(), &inner.grad, c.alpha * self.step_scale);
                pol.params_mut().copy_from_slice(&p);
            } else if c.optimizer == Optimizer::Natural {
                let p = natural_step(pol, &inner, c.natural_max_kl * self.step_scale, c)?;
                pol.params_mut().copy_from_slice(&p);
            } else {
                self.adam.set_lr(c.lr_at(self.update) * self.step_scale);
                self.adam.step(pol.params_mut(), &inner.grad)?;
            }
        }
        self.update += 1;
        self.schedule(pol);
        Ok(finite)
    }
}

/// The saturation penalty at the batch's observations and its gradient:
///
/// ```text
/// P(θ) = (c / 2N) Σ_n Σ_k s_nk² / σ_k²,   ∂P/∂μ_nk = c s_nk / (N σ_k²)
/// ```
///
/// with s = [`Rollout::mean_saturation`] of the means μ(s_n; θ) in `fwd` (s has slope 1 in μ
/// where it is not 0) and σ held fixed: the gradient moves only the means (its log-std block
/// is zero). Σ_k s_nk² / 2σ_k² is the KL from π(·|s_n) to the same Gaussian at the
/// nearest mean the arm can apply, so c weighs it against the policy-gradient loss in the
/// units of the natural step's trust region.
pub fn saturation_penalty<T: Float>(
    pol: &GaussianMlp<T>,
    fwd: &crate::policy::Forward<T>,
    batch: &Rollout,
    c: f64,
) -> Result<(f64, Vec<T>), MamlError> {
    let k = pol.arch().act_dim;
    let s = batch.mean_saturation(&fwd.mu);
    let inv_n = c / fwd.n.max(1) as f64;
    let mut p = 0.0;
    let mut dmu = vec![T::ZERO; s.len()];
    for (i, (&si, d)) in s.iter().zip(dmu.iter_mut()).enumerate() {
        let iv = fwd.inv_var[i % k].to_f64();
        let sv = si.to_f64();
        p += 0.5 * inv_n * sv * sv * iv;
        *d = T::from_f64(inv_n * sv * iv);
    }
    Ok((p, pol.mean_grad(fwd, dmu)?))
}

/// The natural-gradient step of [`Optimizer::Natural`] from the inner evaluation at `pol`:
/// x ≈ (F + λI)⁻¹ g by CG, θ − √(2δ / xᵀ(F + λI)x)·x, the curvature from CG's tracked
/// residual ([`crate::cg::CgResult::curvature`]). A direction with no curvature (≤ 0 or not
/// finite) leaves θ as it is.
fn natural_step<T: Float>(
    pol: &GaussianMlp<T>,
    inner: &crate::meta::InnerEval<T>,
    max_kl: f64,
    c: &AdaptConfig,
) -> Result<Vec<T>, MamlError> {
    let damp = T::from_f64(c.natural_damping);
    let fvp = |v: &[T]| -> Result<Vec<T>, MamlError> {
        let mut f = pol.fisher_vp(&inner.fwd, v)?;
        for (fi, &vi) in f.iter_mut().zip(v) {
            *fi += damp * vi;
        }
        Ok(f)
    };
    // With the exploration schedule the log-std is overwritten after the step: spend none of
    // the KL on it (F has no cross terms between ℓ and the mean's parameters).
    let mut g = inner.grad.clone();
    if c.log_std_schedule {
        g[pol.log_std_offset()..].fill(T::ZERO);
    }
    let cg = crate::cg::conjugate_gradient(fvp, &g, c.natural_cg_iters, 1e-10)?;
    // xᵀ(F + λI)x = xᵀ(g − r) from CG's tracked residual r: no eleventh product. (The damped
    // curvature, as in TRPO's step scale; λ‖x‖² makes the step at most slightly shorter.)
    let xfx = cg.curvature(&g);
    if !(xfx.is_finite() && xfx > 0.0) {
        return Ok(pol.params().to_vec());
    }
    let beta = (2.0 * max_kl / xfx).sqrt();
    Ok(sgd_params(pol.params(), &cg.x, beta))
}

/// Adapt `pol` in place to the task of `env` (whose B arms all carry the target; B =
/// `cfg.trajectories`), evaluating on arm 0 of `eval_env` after every update. `on_update` sees
/// every record as it is made (progress output). With `keep_best` `pol` ends as the best
/// evaluated policy; with `patience`, `max_shrinks` or `stop_error_mm` the converge-and-stay
/// rule of [`Adapter`] may stop it before `cfg.updates`.
pub fn adapt<B: BatchDynamics, E: BatchDynamics, T: Float>(
    pol: &mut GaussianMlp<T>,
    env: &mut VecEnv<B>,
    eval_env: &mut VecEnv<E>,
    cfg: &AdaptConfig,
    mut on_update: impl FnMut(&UpdateRecord),
) -> Result<AdaptSummary, MamlError> {
    adapt_with(pol, env, eval_env, cfg, |r, _| on_update(r))
}

/// [`adapt()`], with `on_update` also seeing the policy each record evaluated (to snapshot
/// what a procedure stopped at that point would return, as the plant benchmarks do).
pub fn adapt_with<B: BatchDynamics, E: BatchDynamics, T: Float>(
    pol: &mut GaussianMlp<T>,
    env: &mut VecEnv<B>,
    eval_env: &mut VecEnv<E>,
    cfg: &AdaptConfig,
    mut on_update: impl FnMut(&UpdateRecord, &GaussianMlp<T>),
) -> Result<AdaptSummary, MamlError> {
    if env.len() != cfg.trajectories {
        return Err(MamlError::Config(format!(
            "adaptation environment has {} arms but trajectories = {}",
            env.len(),
            cfg.trajectories
        )));
    }
    // Checks the settings before it touches the policy.
    let mut adapter = Adapter::new(cfg, pol)?;
    let start = Instant::now();
    let eval_seed = derive_seed(cfg.seed, &[u64::MAX]);
    let mut records: Vec<UpdateRecord> = Vec::with_capacity(cfg.updates + 1);
    let mut positions_of = Vec::with_capacity(cfg.updates + 1);
    let mut stopped = None;
    for u in 0..=cfg.updates {
        let batch = rollout(
            env,
            pol,
            derive_seed(cfg.seed, &[u as u64, 0]),
            cfg.sampling(derive_seed(cfg.seed, &[u as u64, 1])),
        )?;
        let (eval_return, err, positions) = evaluate(pol, eval_env, eval_seed)?;
        let rec = UpdateRecord {
            update: u,
            sampled_return: batch.mean_return(),
            eval_return,
            error_mm: err,
            max_abs_error_mm: crate::plant::max_abs(&err),
            euclidean_error_mm: err.iter().map(|e| e * e).sum::<f64>().sqrt(),
            elapsed_s: start.elapsed().as_secs_f64(),
        };
        on_update(&rec, pol);
        let verdict = adapter.evaluated(pol, rec.max_abs_error_mm);
        records.push(rec);
        positions_of.push(positions);
        match verdict {
            Verdict::Converged(why) => {
                stopped = Some(why);
                break;
            }
            _ if u == cfg.updates => break,
            Verdict::Reverted => {}
            Verdict::Continue => {
                adapter.update(pol, &batch)?;
            }
        }
    }
    // The returned policy: the best evaluated with `keep_best` (one record per evaluation, so
    // its evaluation index is its record), else the last.
    let returned = adapter
        .finish(pol)
        .unwrap_or(records.len().saturating_sub(1));
    let last = records
        .get(returned)
        .cloned()
        .ok_or_else(|| MamlError::Config("no records".into()))?;
    let returns: Vec<f64> = records.iter().map(|r| r.sampled_return).collect();
    Ok(AdaptSummary {
        target: env.targets().first().copied().unwrap_or([0.0; 3]),
        updates_to_3mm: updates_to_error(&records, 3.0),
        updates_to_plateau: updates_to_plateau(&returns),
        final_error_mm: last.error_mm,
        max_abs_error_mm: last.max_abs_error_mm,
        euclidean_error_mm: last.euclidean_error_mm,
        returned,
        stopped,
        wall_s: start.elapsed().as_secs_f64(),
        records,
        final_positions: positions_of.swap_remove(returned),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plateau_and_threshold_metrics() {
        let r = [-10.0, -8.0, -5.0, -2.0, -1.0, -1.0, -1.0, -1.0, -1.0, -1.0];
        let u = updates_to_plateau(&r);
        // moving averages: -10, -9, -7.67, -6.25, -5.2, -3.4, -2, -1.2, -1, -1; goal -1.45
        assert_eq!(u, 7);
        assert_eq!(updates_to_plateau(&[-1.0, -1.0]), 0);
        let rec = |u: usize, e: f64| UpdateRecord {
            update: u,
            sampled_return: 0.0,
            eval_return: 0.0,
            error_mm: [e, 0.0, 0.0],
            max_abs_error_mm: e,
            euclidean_error_mm: e,
            elapsed_s: 0.0,
        };
        let recs = [rec(0, 10.0), rec(1, 4.0), rec(2, 2.9), rec(3, 3.5)];
        assert_eq!(updates_to_error(&recs, 3.0), Some(2));
        assert_eq!(updates_to_error(&recs, 1.0), None);
    }

    #[test]
    fn bad_settings_are_named() {
        let e = AdaptConfig {
            lr: -1.0,
            ..AdaptConfig::default()
        }
        .validate()
        .unwrap_err();
        assert!(e.to_string().contains("lr"), "{e}");
        assert!(toml::from_str::<AdaptConfig>("updates = 3\nfoo = 1").is_err());
        let e = AdaptConfig {
            log_std_final: f64::NAN,
            ..AdaptConfig::default()
        }
        .validate()
        .unwrap_err();
        assert!(e.to_string().contains("log_std_final"), "{e}");
    }

    fn small_env(n: usize) -> VecEnv<pcm_env::ParBatch<pcm_twin::Twin>> {
        use pcm_twin::Twin;
        let b = pcm_env::ParBatch::new(Twin::default(), n);
        VecEnv::new(
            b,
            pcm_env::EnvConfig::default(),
            &vec![pcm_env::PAPER_TASK_1; n],
        )
        .unwrap()
    }

    #[test]
    fn exploration_schedule_owns_the_log_std() {
        let cfg = AdaptConfig {
            updates: 3,
            trajectories: 4,
            log_std_start: -1.0,
            log_std_final: -3.0,
            log_std_anneal_updates: 2,
            // Adam's steps of ≈ η bound how far the learned log-std can move.
            optimizer: Optimizer::Adam,
            ..AdaptConfig::default()
        };
        assert_eq!(cfg.log_std_at(0), -1.0);
        assert_eq!(cfg.log_std_at(1), -2.0);
        assert_eq!(cfg.log_std_at(2), -3.0);
        assert_eq!(cfg.log_std_at(50), -3.0);
        let arch = crate::Arch {
            obs_dim: 6,
            hidden: vec![8],
            act_dim: 6,
        };
        let init = GaussianMlp::<f64>::init(arch, 0.0, 1).unwrap();
        let run = |cfg: &AdaptConfig| {
            let mut pol = init.clone();
            let (mut env, mut ev) = (small_env(cfg.trajectories), small_env(1));
            let mut seen = Vec::new();
            adapt(&mut pol, &mut env, &mut ev, cfg, |r| seen.push(r.update)).unwrap();
            assert_eq!(seen, vec![0, 1, 2, 3]);
            let o = pol.log_std_offset();
            pol.params()[o..].to_vec()
        };
        // On: after the anneal every dimension sits at ℓ_final exactly.
        assert!(run(&cfg).iter().all(|&l| l == -3.0));
        // Off: the log-std is learned from the initialisation's 0.
        let off = run(&AdaptConfig {
            log_std_schedule: false,
            ..cfg.clone()
        });
        assert!(off.iter().all(|&l| l != -3.0 && l.abs() < 0.1), "{off:?}");
        assert!(off.iter().any(|&l| l != 0.0), "{off:?}");
    }

    #[test]
    fn learning_rate_anneal() {
        let c = AdaptConfig {
            lr: 2e-3,
            lr_final: Some(2e-4),
            lr_anneal_updates: 10,
            ..AdaptConfig::default()
        };
        assert_eq!(c.lr_at(0), 2e-3);
        assert!((c.lr_at(5) - 1.1e-3).abs() < 1e-15);
        assert_eq!(c.lr_at(10), 2e-4);
        assert_eq!(c.lr_at(99), 2e-4);
        assert_eq!(AdaptConfig::default().lr_at(99), 1e-3);
        let bad = AdaptConfig {
            lr_final: Some(0.0),
            ..c
        };
        assert!(bad.validate().unwrap_err().to_string().contains("lr_final"));
    }

    #[test]
    fn natural_step_spends_the_kl_radius() {
        // θ' = θ − √(2δ/xᵀFx)·x with x = (F + λI)⁻¹g: the step's true mean KL is δ to second
        // order, and it descends L_in (gᵀΔθ < 0). The log-std, overwritten by the schedule,
        // does not move.
        let pol = small_policy();
        let mut env = small_env(6);
        let batch = rollout(&mut env, &pol, 3, ActionMode::Sample(4)).unwrap();
        let d = batch
            .to_samples::<f64>(0.99, 1.0, AdvantageNorm::PerStep)
            .unwrap();
        let inner = inner_eval(&pol, &d).unwrap();
        for delta in [1e-5, 1e-4] {
            let c = AdaptConfig::default();
            let p = natural_step(&pol, &inner, delta, &c).unwrap();
            let new = pol.with_params(p.clone()).unwrap();
            let fwd = new.forward(&d.obs, d.n).unwrap();
            let kl = crate::policy::mean_kl(&inner.fwd.mu, &inner.fwd.log_std, &fwd);
            assert!((kl - delta).abs() < 0.05 * delta, "δ {delta}: KL {kl}");
            let step: f64 = p
                .iter()
                .zip(pol.params())
                .zip(&inner.grad)
                .map(|((a, b), g)| (a - b) * g)
                .sum();
            assert!(step < 0.0, "not a descent step: gᵀΔθ = {step}");
            let o = pol.log_std_offset();
            assert_eq!(&p[o..], &pol.params()[o..]);
        }
    }

    /// [`small_policy`] with its output biases pushing muscle 0 below vented and muscle 1 past
    /// the action clip: both means sit in dead zones from the first step on.
    fn saturating_policy() -> GaussianMlp<f64> {
        let mut pol = small_policy();
        let (_, b, _) = pol
            .blocks()
            .into_iter()
            .find(|(n, _, _)| n == "layers.1.bias")
            .unwrap();
        pol.params_mut()[b] = -1.5;
        pol.params_mut()[b + 1] = 2.0;
        pol
    }

    #[test]
    fn saturation_penalty_gradient_matches_central_differences() {
        // P(θ) = (c/2N) Σ s²/σ² with s the means' reach past the clamp: ∂P/∂θ by backprop
        // against central differences of P in f64, every parameter of the means (σ is held:
        // the penalty moves only the means, its log-std block is zero).
        let pol = saturating_policy();
        let mut env = small_env(4);
        let batch = rollout(&mut env, &pol, 3, ActionMode::Sample(5)).unwrap();
        let n = batch.n_traj * batch.horizon;
        let c = 2.0;
        let p_at = |theta: &[f64]| {
            let q = pol.with_params(theta.to_vec()).unwrap();
            let fwd = q.forward(&batch.obs, n).unwrap();
            saturation_penalty(&q, &fwd, &batch, c).unwrap()
        };
        let (p, g) = p_at(pol.params());
        assert!(p > 0.1, "the policy should start in dead zones: P = {p}");
        let o = pol.log_std_offset();
        assert!(g[o..].iter().all(|&v| v == 0.0));
        let h = 1e-6;
        let mut err2 = 0.0;
        let mut norm2 = 0.0;
        for i in 0..o {
            let mut t = pol.params().to_vec();
            t[i] += h;
            let up = p_at(&t).0;
            t[i] -= 2.0 * h;
            let down = p_at(&t).0;
            let fd = (up - down) / (2.0 * h);
            err2 += (fd - g[i]).powi(2);
            norm2 += g[i] * g[i];
        }
        let rel = (err2 / norm2).sqrt();
        assert!(rel < 1e-6, "relative error {rel:e}");
    }

    #[test]
    fn the_saturation_penalty_pulls_means_out_of_the_dead_zones() {
        // Five natural-gradient updates from a policy whose means start past the clamp: with
        // the penalty the mean policy's saturation falls well below where it started and
        // below the same updates' without it (whose policy gradient cannot see the clamped
        // muscles at all).
        let start = saturating_policy();
        let saturation = |pol: &GaussianMlp<f64>| {
            let mut ev = small_env(1);
            let r = rollout(&mut ev, pol, 7, ActionMode::Mean).unwrap();
            let fwd = pol.forward(&r.obs, r.horizon).unwrap();
            r.mean_saturation(&fwd.mu)
                .iter()
                .map(|s| s * s)
                .sum::<f64>()
        };
        let run = |c: f64| {
            let cfg = AdaptConfig {
                trajectories: 6,
                saturation_penalty: c,
                ..AdaptConfig::default()
            };
            let mut pol = start.clone();
            let mut adapter = Adapter::new(&cfg, &mut pol).unwrap();
            let mut env = small_env(cfg.trajectories);
            for u in 0..5 {
                let batch = rollout(&mut env, &pol, u, ActionMode::Sample(100 + u)).unwrap();
                assert!(adapter.update(&mut pol, &batch).unwrap());
            }
            saturation(&pol)
        };
        let (before, off, on) = (saturation(&start), run(0.0), run(1.0));
        assert!(on < 0.5 * before, "before {before}, with the penalty {on}");
        assert!(on < 0.5 * off, "without {off}, with the penalty {on}");
    }

    fn small_policy() -> GaussianMlp<f64> {
        let arch = crate::Arch {
            obs_dim: 6,
            hidden: vec![8],
            act_dim: 6,
        };
        GaussianMlp::<f64>::init(arch, 0.0, 1).unwrap()
    }

    #[test]
    fn the_learned_inner_update_is_applied_first_then_the_optimiser() {
        // A meta-policy with K = 2 learned steps (distinct per-parameter step sizes, its own
        // normalisation and log-std ℓ₀ … ℓ₂), adapted with Adam: updates 0 and 1 must be
        // exactly InnerUpdate::apply on the batch's gradient, update 2 Adam with the schedule.
        let mut meta = small_policy();
        let mut u = InnerUpdate::constant(
            &meta,
            2,
            0.05,
            vec![-1.0, -1.3, -1.7],
            AdvantageNorm::Task,
            true,
        )
        .unwrap();
        let flat: Vec<f64> = u
            .alpha_flat()
            .iter()
            .enumerate()
            .map(|(i, &a)| a * (1.0 + (i % 7) as f64 / 7.0))
            .collect();
        u.set_alpha_flat(&flat);
        meta.set_inner(Some(u.clone())).unwrap();
        let cfg = AdaptConfig {
            updates: 3,
            trajectories: 4,
            optimizer: Optimizer::Adam,
            ..AdaptConfig::default()
        };
        let mut pol = meta.clone();
        let mut a = Adapter::new(&cfg, &mut pol).unwrap();
        assert!(
            pol.inner().is_none(),
            "the adapted policy must not carry the update"
        );
        let o = pol.log_std_offset();
        let mut env = small_env(4);
        for k in 0..3 {
            let want_ls = u.log_std_at(k).unwrap();
            assert!(
                pol.params()[o..].iter().all(|&l| l == want_ls),
                "update {k}"
            );
            let batch = rollout(
                &mut env,
                &pol,
                10 + k as u64,
                ActionMode::Sample(20 + k as u64),
            )
            .unwrap();
            let before = pol.clone();
            a.update(&mut pol, &batch).unwrap();
            if k < 2 {
                // The default reward: distances recomputed from the batch's positions.
                let d = batch
                    .with_reward(RewardKind::Distance, ADAPT_REWARD_SCALE_MM)
                    .to_samples::<f64>(0.99, 1.0, AdvantageNorm::Task)
                    .unwrap();
                let g = inner_eval(&before, &d).unwrap().grad;
                assert_eq!(pol.params(), &u.apply(k, &before, &g, 1.0)[..], "step {k}");
            } else {
                // Adam (a step of ≈ lr per parameter), then the schedule's log-std of update 3.
                let moved = pol.params()[..o]
                    .iter()
                    .zip(&before.params()[..o])
                    .map(|(x, y)| (x - y).abs())
                    .fold(0.0, f64::max);
                assert!(moved > 0.0 && moved <= 1.01 * cfg.lr, "Adam step {moved}");
                assert!(pol.params()[o..].iter().all(|&l| l == cfg.log_std_at(3)));
            }
        }
        // Off: the same policy is adapted by Adam from the first update.
        let mut pol = meta.clone();
        let off = AdaptConfig {
            inner_update: false,
            ..cfg.clone()
        };
        let mut a = Adapter::new(&off, &mut pol).unwrap();
        assert!(pol.inner().is_none());
        assert!(pol.params()[o..].iter().all(|&l| l == off.log_std_at(0)));
        let batch = rollout(&mut env, &pol, 10, ActionMode::Sample(20)).unwrap();
        let before = pol.clone();
        a.update(&mut pol, &batch).unwrap();
        let moved = pol.params()[..o]
            .iter()
            .zip(&before.params()[..o])
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max);
        assert!(moved <= 1.01 * off.lr, "{moved}");
    }

    #[test]
    fn exploration_follows_the_error_once_evaluated() {
        let cfg = AdaptConfig {
            trajectories: 4,
            log_std_start: -1.5,
            log_std_final: -3.5,
            log_std_anneal_updates: 20,
            log_std_error_ref_mm: 3.0,
            ..AdaptConfig::default()
        };
        // By hand: ℓ_final = −3.5; 15 mm is 5 × e_ref, so −3.5 + ln 5 ≈ −1.89, below update 0's
        // −1.5; at or below e_ref, ℓ_final; never above the time schedule (update 20's is
        // ℓ_final); off (e_ref = 0) or before any evaluation, the schedule.
        assert_eq!(cfg.log_std_after(5, None), cfg.log_std_at(5));
        assert!((cfg.log_std_after(0, Some(15.0)) - (-3.5 + 5f64.ln())).abs() < 1e-12);
        assert_eq!(cfg.log_std_after(20, Some(15.0)), -3.5);
        assert_eq!(cfg.log_std_after(7, Some(1.0)), -3.5);
        assert_eq!(cfg.log_std_after(0, Some(500.0)), cfg.log_std_start);
        assert_eq!(cfg.log_std_after(7, Some(f64::NAN)), cfg.log_std_at(7));
        let off = AdaptConfig {
            log_std_error_ref_mm: 0.0,
            ..cfg.clone()
        };
        assert_eq!(off.log_std_after(7, Some(1.0)), off.log_std_at(7));
        // The Adapter: the evaluation before an update sets the log-std the next batch samples
        // with; the batch already sampled keeps its own.
        let mut pol = small_policy();
        let o = pol.log_std_offset();
        let mut env = small_env(4);
        let mut a = Adapter::new(&cfg, &mut pol).unwrap();
        assert!(pol.params()[o..].iter().all(|&l| l == cfg.log_std_at(0)));
        a.evaluated(&mut pol, 6.0);
        assert!(pol.params()[o..].iter().all(|&l| l == cfg.log_std_at(0)));
        let batch = rollout(&mut env, &pol, 10, ActionMode::Sample(20)).unwrap();
        a.update(&mut pol, &batch).unwrap();
        let want = -3.5 + 2f64.ln();
        assert!(want < cfg.log_std_at(1));
        assert!(pol.params()[o..].iter().all(|&l| (l - want).abs() < 1e-12));
        // Validation names the field.
        let bad = AdaptConfig {
            log_std_error_ref_mm: -1.0,
            ..cfg
        };
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains("log_std_error_ref_mm = -1"), "{e}");
    }

    #[test]
    fn keep_best_returns_the_best_evaluated_policy() {
        let cfg = AdaptConfig {
            updates: 12,
            trajectories: 4,
            lr: 3e-2,
            reward: None,
            ..AdaptConfig::default()
        };
        for keep_best in [true, false] {
            let mut pol = small_policy();
            let (mut env, mut ev) = (small_env(4), small_env(1));
            let cfg = AdaptConfig {
                keep_best,
                ..cfg.clone()
            };
            let s = adapt(&mut pol, &mut env, &mut ev, &cfg, |_| {}).unwrap();
            assert_eq!(s.records.len(), 13);
            let best = s
                .records
                .iter()
                .map(|r| r.max_abs_error_mm)
                .fold(f64::INFINITY, f64::min);
            let last = s.records.last().unwrap().max_abs_error_mm;
            // The returned policy, evaluated again exactly as the records were.
            let (_, err, _) = evaluate(&pol, &mut ev, derive_seed(cfg.seed, &[u64::MAX])).unwrap();
            let again = crate::plant::max_abs(&err);
            if keep_best {
                assert_eq!(again, best);
                assert_eq!(s.max_abs_error_mm, best);
                assert_eq!(s.records[s.returned].max_abs_error_mm, best);
            } else {
                // The setting is one where the last policy is not the best (else this test
                // could not tell keep_best from its absence).
                assert!(best < last, "best {best}, last {last}");
                assert_eq!(again, last);
                assert_eq!(s.returned, 12);
            }
        }
    }

    #[test]
    fn patience_reverts_shrinks_and_stops() {
        // A step far too large: the evaluations get worse, patience runs out, the policy
        // reverts to the best and the step shrinks, until max_shrinks stops it.
        let cfg = AdaptConfig {
            updates: 200,
            trajectories: 4,
            lr: 5.0,
            patience: 2,
            shrink: 0.1,
            max_shrinks: 2,
            ..AdaptConfig::default()
        };
        let mut pol = small_policy();
        let (mut env, mut ev) = (small_env(4), small_env(1));
        let mut a = Adapter::new(&cfg, &mut pol.clone()).unwrap();
        assert_eq!(a.step_scale(), 1.0);
        let s = adapt(&mut pol, &mut env, &mut ev, &cfg, |_| {}).unwrap();
        assert_eq!(
            s.stopped,
            Some(StopReason::NoImprovement),
            "{} records",
            s.records.len()
        );
        assert!(s.records.len() < 60, "{} records", s.records.len());
        let best = s
            .records
            .iter()
            .map(|r| r.max_abs_error_mm)
            .fold(f64::INFINITY, f64::min);
        assert_eq!(s.max_abs_error_mm, best);
        // The Adapter on its own: two evaluations without a new best revert and shrink.
        let mut p = small_policy();
        let before = p.params().to_vec();
        assert_eq!(a.evaluated(&mut p, 5.0), Verdict::Continue);
        p.params_mut()[0] += 1.0;
        assert_eq!(a.evaluated(&mut p, 6.0), Verdict::Continue);
        assert_eq!(a.evaluated(&mut p, 7.0), Verdict::Reverted);
        let o = p.log_std_offset();
        assert_eq!(&p.params()[..o], &before[..o], "reverted to the best");
        assert!((a.step_scale() - 0.1).abs() < 1e-15);
        assert_eq!(a.best(), Some((0, 5.0)));
        // A non-finite evaluation is never the best.
        assert_eq!(a.evaluated(&mut p, f64::NAN), Verdict::Continue);
        assert_eq!(a.best(), Some((0, 5.0)));
    }

    #[test]
    fn stop_error_stops_at_the_first_evaluation_that_reaches_it() {
        let cfg = AdaptConfig {
            updates: 10,
            trajectories: 4,
            stop_error_mm: 1e6,
            ..AdaptConfig::default()
        };
        let mut pol = small_policy();
        let (mut env, mut ev) = (small_env(4), small_env(1));
        let s = adapt(&mut pol, &mut env, &mut ev, &cfg, |_| {}).unwrap();
        assert_eq!(s.records.len(), 1);
        assert_eq!(s.stopped, Some(StopReason::ErrorReached));
        let e = AdaptConfig {
            shrink: 1.5,
            ..AdaptConfig::default()
        }
        .validate()
        .unwrap_err();
        assert!(e.to_string().contains("shrink"), "{e}");
    }
}
