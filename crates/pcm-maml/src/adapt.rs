//! Fast adaptation to a new task (paper §4.3, SPEC §7–8): REINFORCE from a given initialisation
//! (the meta-policy, or a random one as the baseline) with the same settings for both.
//!
//! Each update samples `trajectories` episodes with the current policy, fits the linear baseline,
//! forms normalised advantages and takes one step on L_in = −(1/N) Σ Â log π: the first
//! `sgd_first` updates (default none) are the meta-training inner step θ ← θ − α ∇L_in, the rest
//! use the configured optimiser (Adam, as in the paper, or SGD). After every update the
//! mean-action policy is evaluated on one episode: its final error x_H − x* is the SPEC §8
//! metric.
//!
//! Defaults beyond the paper (which gives only "Adam, 20 trajectories"), chosen by the held-out
//! experiment of bench/results/maml.md: advantages normalised per time step, and an exploration
//! schedule that anneals the log-std from −1.5 to −3.5 over 20 updates. With the paper's
//! per-task normalisation and the policy's own log-std the final error stalls near 10 mm: the
//! transient's large errors dominate the normalised gradient and σ ≈ 0.2–0.5 (20–50 kPa per
//! step) hides the last millimetres in sampling noise.

use crate::meta::{inner_eval, sgd_params};
use crate::policy::GaussianMlp;
use crate::returns::{check_discount, AdvantageNorm};
use crate::rollout::{derive_seed, rollout, ActionMode, Rollout};
use crate::MamlError;
use pcm_core::{BatchDynamics, Position};
use pcm_env::VecEnv;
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
}

/// Settings of [`adapt`] (TOML/JSON; unknown fields rejected, missing ones defaulted).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AdaptConfig {
    /// Number of updates.
    pub updates: usize,
    /// Trajectories sampled per update (paper: 20).
    pub trajectories: usize,
    /// Optimiser after the first `sgd_first` updates.
    pub optimizer: Optimizer,
    /// Adam learning rate.
    pub lr: f64,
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
    /// U: length of the anneal in updates.
    pub log_std_anneal_updates: usize,
    /// Seed of the sampling noise and the environment noise.
    pub seed: u64,
}

impl Default for AdaptConfig {
    fn default() -> Self {
        Self {
            updates: 60,
            trajectories: 20,
            optimizer: Optimizer::Adam,
            lr: 1e-3,
            sgd_first: 0,
            alpha: 0.1,
            gamma: 0.99,
            gae_lambda: 1.0,
            advantage_norm: AdvantageNorm::PerStep,
            log_std_schedule: true,
            log_std_start: -1.5,
            log_std_final: -3.5,
            log_std_anneal_updates: 20,
            seed: 0,
        }
    }
}

impl AdaptConfig {
    /// The scheduled log-std of update u: ℓ_start + (ℓ_final − ℓ_start)·min(1, u / U).
    pub fn log_std_at(&self, u: usize) -> f64 {
        let f = (u as f64 / self.log_std_anneal_updates.max(1) as f64).min(1.0);
        self.log_std_start + (self.log_std_final - self.log_std_start) * f
    }

    /// Check every field; the message names the field and the value.
    pub fn validate(&self) -> Result<(), MamlError> {
        let bad = |f: &str, v: String, want: &str| {
            Err(MamlError::Config(format!("{f} = {v}: expected {want}")))
        };
        if self.trajectories == 0 {
            return bad("trajectories", "0".into(), "≥ 1");
        }
        for (f, v) in [("lr", self.lr), ("alpha", self.alpha)] {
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
    /// Final error of the last policy per axis, mm.
    pub final_error_mm: [f64; 3],
    /// Its max abs error, mm.
    pub max_abs_error_mm: f64,
    /// Its Euclidean error, mm.
    pub euclidean_error_mm: f64,
    /// Wall time of the whole adaptation, s.
    pub wall_s: f64,
    /// Tip positions of the final evaluation episode (for the position/error-vs-step figures).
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

/// One adaptation update after another on batches of trajectories, whoever collects them: the
/// optimiser state and the exploration schedule of [`AdaptConfig`]. [`adapt`] drives it over a
/// [`VecEnv`]; `pcm run-hw finetune` over episodes run one after another on the real arm.
#[derive(Debug, Clone)]
pub struct Adapter<T: Float> {
    cfg: AdaptConfig,
    adam: Adam<T>,
    update: usize,
}

impl<T: Float> Adapter<T> {
    /// Start adapting `pol`: check the settings and set the log-std of update 0 when the
    /// exploration schedule is on.
    pub fn new(cfg: &AdaptConfig, pol: &mut GaussianMlp<T>) -> Result<Self, MamlError> {
        cfg.validate()?;
        let adam = Adam::<T>::new(
            AdamConfig {
                lr: cfg.lr,
                ..AdamConfig::default()
            },
            pol.n_params(),
        );
        let a = Self {
            cfg: cfg.clone(),
            adam,
            update: 0,
        };
        a.schedule(pol);
        Ok(a)
    }

    fn schedule(&self, pol: &mut GaussianMlp<T>) {
        if self.cfg.log_std_schedule {
            let o = pol.log_std_offset();
            let l = T::from_f64(self.cfg.log_std_at(self.update));
            pol.params_mut()[o..].fill(l);
        }
    }

    /// One update on trajectories sampled with `pol`: returns, baseline, advantages
    /// ([`AdaptConfig::advantage_norm`]), ∇L_in, then the SGD step θ − α∇L_in for the first
    /// `sgd_first` updates (or always with [`Optimizer::Sgd`]) and Adam otherwise; then the
    /// scheduled log-std of the next update. A non-finite loss or gradient never reaches the
    /// policy: the step is skipped (returns `false`) and the schedule still advances.
    pub fn update(&mut self, pol: &mut GaussianMlp<T>, batch: &Rollout) -> Result<bool, MamlError> {
        let c = &self.cfg;
        let samples = batch.to_samples::<T>(c.gamma, c.gae_lambda, c.advantage_norm)?;
        let inner = inner_eval(pol, &samples)?;
        let finite = inner.loss.is_finite() && pcm_num::all_finite(&inner.grad);
        if finite {
            if self.update < c.sgd_first || c.optimizer == Optimizer::Sgd {
                let p = sgd_params(pol.params(), &inner.grad, c.alpha);
                pol.params_mut().copy_from_slice(&p);
            } else {
                self.adam.step(pol.params_mut(), &inner.grad)?;
            }
        }
        self.update += 1;
        self.schedule(pol);
        Ok(finite)
    }
}

/// Adapt `pol` in place to the task of `env` (whose B arms all carry the target; B =
/// `cfg.trajectories`), evaluating on arm 0 of `eval_env` after every update. `on_update` sees
/// every record as it is made (progress output).
pub fn adapt<B: BatchDynamics, E: BatchDynamics, T: Float>(
    pol: &mut GaussianMlp<T>,
    env: &mut VecEnv<B>,
    eval_env: &mut VecEnv<E>,
    cfg: &AdaptConfig,
    mut on_update: impl FnMut(&UpdateRecord),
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
    let mut records = Vec::with_capacity(cfg.updates + 1);
    let mut final_positions = Vec::new();
    for u in 0..=cfg.updates {
        let batch = rollout(
            env,
            pol,
            derive_seed(cfg.seed, &[u as u64, 0]),
            ActionMode::Sample(derive_seed(cfg.seed, &[u as u64, 1])),
        )?;
        let (eval_return, err, positions) = evaluate(pol, eval_env, eval_seed)?;
        let rec = UpdateRecord {
            update: u,
            sampled_return: batch.mean_return(),
            eval_return,
            error_mm: err,
            max_abs_error_mm: err.iter().fold(0.0, |m, e| f64::max(m, e.abs())),
            euclidean_error_mm: err.iter().map(|e| e * e).sum::<f64>().sqrt(),
            elapsed_s: start.elapsed().as_secs_f64(),
        };
        on_update(&rec);
        records.push(rec);
        final_positions = positions;
        if u == cfg.updates {
            break;
        }
        adapter.update(pol, &batch)?;
    }
    let last = records
        .last()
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
        wall_s: start.elapsed().as_secs_f64(),
        records,
        final_positions,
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
}
