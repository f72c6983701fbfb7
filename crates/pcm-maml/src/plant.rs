//! Fine-tuning on the plant (SPEC §13, the lab workflow): a policy adapted on the surrogate
//! misses on the plant by the model's error at its trajectory (7.5–16.5 mm on the default
//! twin); plant episodes are what close that gap, and each one costs arm time.
//!
//! Two procedures, one [`FinetuneConfig`]:
//!
//! - [`Method::Reinforce`]: the adaptation update itself ([`crate::Adapter`], converge and
//!   stay) on plant episodes, `trajectories` per update plus one evaluation; the paper's
//!   sim-to-real step.
//! - [`Method::TargetShift`]: the surrogate refined by what the plant shows, iterative learning
//!   control on the target. Round k evaluates the policy on the plant, ē_k = mean over
//!   `eval_episodes` of x_H − x*, and moves the target the surrogate is asked to reach,
//!
//!   s_{k+1} = s_k − κ·ē_k,   t_{k+1} = x* + s_{k+1},
//!
//!   then adapts the policy (warm, from where it is) on the surrogate to t_{k+1} and goes back
//!   to the plant. Equivalently the surrogate's output is corrected by the offset
//!   b = −s that the plant episodes measured, x̂_plant = x̂_surrogate + b, and the policy is
//!   adapted on the corrected model to x* itself. Where the plant and the surrogate differ by a
//!   locally constant offset near the policy's trajectory, and the surrogate's local gain
//!   ∂x/∂t is G, the error contracts as e_{k+1} ≈ (I − κG) e_k; it needs only the evaluation
//!   episodes, so rounds are cheap in arm time, and what it cannot remove is the plant's noise
//!   and the surrogate adaptation's own repeatability.
//!
//! Both return the best policy the plant evaluations saw (keep best), so the result does not
//! wander once it has converged, and both stop when an evaluation reaches `stop_error_mm`.

use crate::adapt::{adapt, AdaptConfig, AdaptSummary};
use crate::policy::GaussianMlp;
use crate::rollout::{derive_seed, rollout, ActionMode};
use crate::MamlError;
use pcm_core::{BatchDynamics, Position};
use pcm_env::{Task, VecEnv};
use pcm_num::Float;
use serde::{Deserialize, Serialize};

/// Which fine-tuning procedure ([`FinetuneConfig::method`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// REINFORCE updates on plant episodes (the paper's fine-tuning), converge and stay.
    Reinforce,
    /// Target shift: plant evaluations correct the target of adaptation on the surrogate.
    TargetShift,
}

/// Settings of fine-tuning on the plant (TOML/JSON; unknown fields rejected, missing ones
/// defaulted). The defaults were chosen on the tuning targets of `examples/lab_workflow.rs`
/// (`--set tuning`), never on its held-out ones. A `[reinforce]` or `[surrogate]` table in a
/// file is a whole `AdaptConfig`: the fields it omits take `AdaptConfig`'s defaults, not the
/// ones below.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FinetuneConfig {
    /// The procedure.
    pub method: Method,
    /// Most plant episodes the procedure may spend, evaluations included.
    pub episodes: usize,
    /// Stop as soon as a plant evaluation's max-abs final error is ≤ this, mm (0: never).
    pub stop_error_mm: f64,
    /// [`Method::Reinforce`]: the update's settings on the plant (trajectories per update, the
    /// step, the converge-and-stay rule; `updates` is bounded by `episodes`).
    pub reinforce: AdaptConfig,
    /// [`Method::TargetShift`]: gain κ of s ← s − κ·ē.
    pub gain: f64,
    /// [`Method::TargetShift`]: plant episodes per evaluation, averaged into ē (sensor noise
    /// falls as 1/√n).
    pub eval_episodes: usize,
    /// [`Method::TargetShift`]: stop after this many rounds without a new best plant
    /// evaluation (0: never).
    pub patience: usize,
    /// [`Method::TargetShift`]: the adaptation on the surrogate in each round, warm from the
    /// current policy (its exploration starts small: the policy is already close).
    pub surrogate: AdaptConfig,
}

impl Default for FinetuneConfig {
    fn default() -> Self {
        Self {
            method: Method::TargetShift,
            episodes: 200,
            stop_error_mm: 0.0,
            reinforce: AdaptConfig {
                updates: 1000,
                trajectories: 10,
                patience: 3,
                max_shrinks: 4,
                ..AdaptConfig::measured_on_plants()
            },
            gain: 1.0,
            eval_episodes: 1,
            patience: 15,
            surrogate: AdaptConfig {
                updates: 40,
                log_std_start: -2.0,
                log_std_final: -3.5,
                log_std_anneal_updates: 15,
                ..AdaptConfig::measured_on_plants()
            },
        }
    }
}

impl FinetuneConfig {
    /// Check every field; the message names the field and the value.
    pub fn validate(&self) -> Result<(), MamlError> {
        let bad = |f: &str, v: String, want: &str| {
            Err(MamlError::Config(format!("{f} = {v}: expected {want}")))
        };
        if self.episodes == 0 {
            return bad("episodes", "0".into(), "≥ 1");
        }
        if !(self.stop_error_mm.is_finite() && self.stop_error_mm >= 0.0) {
            return bad("stop_error_mm", self.stop_error_mm.to_string(), "≥ 0 mm");
        }
        if !(self.gain.is_finite() && self.gain > 0.0 && self.gain <= 2.0) {
            return bad("gain", self.gain.to_string(), "a gain in (0, 2]");
        }
        if self.eval_episodes == 0 {
            return bad("eval_episodes", "0".into(), "≥ 1");
        }
        if self.reinforce.trajectories < 2 {
            return bad(
                "reinforce.trajectories",
                self.reinforce.trajectories.to_string(),
                "≥ 2 (the baseline needs them)",
            );
        }
        let within = |table: &str, r: Result<(), MamlError>| match r {
            Err(MamlError::Config(m)) => Err(MamlError::Config(format!("{table}.{m}"))),
            other => other,
        };
        within("reinforce", self.reinforce.validate())?;
        within("surrogate", self.surrogate.validate())
    }
}

/// max over axes of |e| (NaN when any component is NaN).
pub fn max_abs(e: &[f64; 3]) -> f64 {
    if e.iter().any(|v| v.is_nan()) {
        return f64::NAN;
    }
    e.iter().fold(0.0, |m: f64, v| m.max(v.abs()))
}

/// One plant evaluation of [`TargetShift`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RoundRecord {
    /// Round k (0: the policy as given).
    pub round: usize,
    /// Target the surrogate adaptation of this round aimed at, t_k = x* + s_k, mm.
    pub surrogate_target_mm: Position,
    /// Mean final error on the plant, ē_k, mm.
    pub plant_error_mm: [f64; 3],
    /// Its max-abs, mm.
    pub max_abs_error_mm: f64,
    /// Final max-abs error of the round's adaptation on the surrogate (to t_k), mm (`None` in
    /// round 0).
    pub surrogate_error_mm: Option<f64>,
    /// Plant episodes spent so far, this round's included.
    pub episodes: usize,
    /// Whether this round's policy is the best so far.
    pub best: bool,
}

/// The state of the target-shift procedure between rounds: what `pcm run-hw finetune`
/// checkpoints to resume after an interruption (serde).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TargetShift {
    /// The target x*, mm.
    pub target: Position,
    /// The shift s_k, mm.
    pub shift_mm: [f64; 3],
    /// Plant episodes spent.
    pub episodes: usize,
    /// Round of the best plant evaluation and its max-abs error, mm.
    pub best: Option<(usize, f64)>,
    /// Every round so far.
    pub history: Vec<RoundRecord>,
}

impl TargetShift {
    /// Start at s = 0.
    pub fn new(target: Position) -> Self {
        Self {
            target,
            shift_mm: [0.0; 3],
            episodes: 0,
            best: None,
            history: Vec::new(),
        }
    }

    /// The next round's index.
    pub fn round(&self) -> usize {
        self.history.len()
    }

    /// The target the surrogate is asked to reach now, t = x* + s.
    pub fn surrogate_target(&self) -> Position {
        std::array::from_fn(|k| self.target[k] + self.shift_mm[k])
    }

    /// Report the plant evaluation of the current policy: the final errors x_H − x* of its
    /// `errors.len()` episodes. Records the round, moves the shift s ← s − κ·ē and says whether
    /// this policy is the best so far (the caller keeps it then). A non-finite error is never
    /// the best and does not move the shift.
    pub fn observe(
        &mut self,
        errors: &[[f64; 3]],
        gain: f64,
        surrogate_error_mm: Option<f64>,
    ) -> &RoundRecord {
        let n = errors.len().max(1) as f64;
        let mean: [f64; 3] = std::array::from_fn(|k| errors.iter().map(|e| e[k]).sum::<f64>() / n);
        let m = max_abs(&mean);
        let finite = mean.iter().all(|e| e.is_finite()) && !errors.is_empty();
        let best = finite && self.best.is_none_or(|(_, b)| m < b);
        let round = self.round();
        if best {
            self.best = Some((round, m));
        }
        let surrogate_target_mm = self.surrogate_target();
        if finite {
            for k in 0..3 {
                self.shift_mm[k] -= gain * mean[k];
            }
        }
        self.episodes += errors.len();
        self.history.push(RoundRecord {
            round,
            surrogate_target_mm,
            plant_error_mm: mean,
            max_abs_error_mm: m,
            surrogate_error_mm,
            episodes: self.episodes,
            best,
        });
        self.history.last().expect("just pushed")
    }

    /// Rounds since the best (0 when the last round was the best).
    pub fn since_best(&self) -> usize {
        match self.best {
            Some((b, _)) => self.round() - 1 - b,
            None => self.round(),
        }
    }

    /// Whether the procedure should stop before another round: the budget cannot pay another
    /// evaluation, the best reached `stop_error_mm`, or `patience` rounds brought no new best.
    pub fn done(&self, cfg: &FinetuneConfig) -> bool {
        let budget = self.episodes + cfg.eval_episodes > cfg.episodes;
        let reached =
            cfg.stop_error_mm > 0.0 && self.best.is_some_and(|(_, m)| m <= cfg.stop_error_mm);
        let stalled = cfg.patience > 0 && self.round() > 0 && self.since_best() >= cfg.patience;
        budget || reached || stalled
    }
}

/// Where a target-shift run picks up again: its state and the best policy so far, as the last
/// round's callback saw them (the policy to continue from is the caller's `pol`).
#[derive(Debug, Clone)]
pub struct Resume<T: Float> {
    /// The state after the last completed round.
    pub state: TargetShift,
    /// The best policy the plant evaluations saw.
    pub best: GaussianMlp<T>,
}

/// Run [`Method::TargetShift`] on `pol` (already adapted on the surrogate to the target, or
/// any initialisation), or continue a run from `resume`: round 0 evaluates `pol` on the plant,
/// every further round adapts it on the surrogate (`env`, B = `cfg.surrogate.trajectories`
/// arms, and `eval_env`, whose targets this sets) to the shifted target and evaluates it
/// again, until [`TargetShift::done`]. `plant_eval(pol, round)` runs `cfg.eval_episodes`
/// mean-action episodes of `pol` on the plant and returns their final errors x_H − x*.
/// `on_round(state, pol, best)` sees the state after every round with the policy just
/// evaluated and the best so far (checkpoint them there) and returns whether to go on (false:
/// interrupted; the state returned then resumes the run). `pol` ends as the best policy the
/// plant evaluations saw.
#[allow(clippy::too_many_arguments)]
pub fn target_shift<B: BatchDynamics, E: BatchDynamics, T: Float>(
    pol: &mut GaussianMlp<T>,
    resume: Option<Resume<T>>,
    target: Position,
    env: &mut VecEnv<B>,
    eval_env: &mut VecEnv<E>,
    cfg: &FinetuneConfig,
    mut plant_eval: impl FnMut(&GaussianMlp<T>, usize) -> Result<Vec<[f64; 3]>, MamlError>,
    mut on_round: impl FnMut(&TargetShift, &GaussianMlp<T>, &GaussianMlp<T>) -> Result<bool, MamlError>,
) -> Result<TargetShift, MamlError> {
    cfg.validate()?;
    let (mut state, mut best) = match resume {
        Some(r) => (r.state, r.best),
        None => (TargetShift::new(target), pol.clone()),
    };
    if state.target != target {
        return Err(MamlError::Config(format!(
            "resumed target {:?} mm differs from the target {target:?} mm",
            state.target
        )));
    }
    let mut go_on = true;
    if state.round() == 0 {
        let errors = plant_eval(pol, 0)?;
        if state.observe(&errors, cfg.gain, None).best {
            best.params_mut().copy_from_slice(pol.params());
        }
        go_on = on_round(&state, pol, &best)?;
    }
    while go_on && !state.done(cfg) {
        let round = state.round();
        let acfg = AdaptConfig {
            seed: derive_seed(cfg.surrogate.seed, &[round as u64]),
            ..cfg.surrogate.clone()
        };
        let summary = adapt_to(pol, state.surrogate_target(), env, eval_env, &acfg)?;
        let errors = plant_eval(pol, round)?;
        if state
            .observe(&errors, cfg.gain, Some(summary.max_abs_error_mm))
            .best
        {
            best.params_mut().copy_from_slice(pol.params());
        }
        go_on = on_round(&state, pol, &best)?;
    }
    pol.params_mut().copy_from_slice(best.params());
    Ok(state)
}

/// The plant evaluation of [`target_shift`] on a simulated plant (arm 0 of `plant`): `n`
/// mean-action episodes per round, their noise seeds derived from `seed`, the round and the
/// episode; their final errors x_H − x*.
pub fn episodes_on<P: BatchDynamics, T: Float>(
    plant: &mut VecEnv<P>,
    n: usize,
    seed: u64,
) -> impl FnMut(&GaussianMlp<T>, usize) -> Result<Vec<[f64; 3]>, MamlError> + '_ {
    move |pol, round| {
        (0..n)
            .map(|j| {
                let s = derive_seed(seed, &[round as u64, j as u64]);
                Ok(rollout(plant, pol, s, ActionMode::Mean)?.final_error(0))
            })
            .collect()
    }
}

/// Adapt `pol` on `env`/`eval_env` to `target` (sets their tasks), with `cfg` and a seed of
/// its own per target.
pub fn adapt_to<B: BatchDynamics, E: BatchDynamics, T: Float>(
    pol: &mut GaussianMlp<T>,
    target: Position,
    env: &mut VecEnv<B>,
    eval_env: &mut VecEnv<E>,
    cfg: &AdaptConfig,
) -> Result<AdaptSummary, MamlError> {
    let task = Task::new(target);
    env.set_tasks(&vec![task; env.len()])?;
    eval_env.set_tasks(&vec![task; eval_env.len()])?;
    adapt(pol, env, eval_env, cfg, |_| {})
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shift_integrates_the_plant_error_and_keeps_the_best() {
        let cfg = FinetuneConfig {
            episodes: 5,
            gain: 0.5,
            eval_episodes: 2,
            patience: 0,
            ..FinetuneConfig::default()
        };
        let mut s = TargetShift::new([0.0, 80.0, 740.0]);
        let r = s.observe(&[[4.0, -2.0, 0.0], [2.0, -2.0, 0.0]], cfg.gain, None);
        assert!(r.best);
        assert_eq!(r.plant_error_mm, [3.0, -2.0, 0.0]);
        assert_eq!(r.surrogate_target_mm, [0.0, 80.0, 740.0]);
        assert_eq!(s.surrogate_target(), [-1.5, 81.0, 740.0]);
        assert!(!s.done(&cfg), "4 of 5 episodes left");
        let r = s.observe(&[[5.0, 0.0, 0.0], [5.0, 0.0, 0.0]], cfg.gain, Some(1.0));
        assert!(!r.best);
        assert_eq!(s.best, Some((0, 3.0)));
        assert_eq!(s.since_best(), 1);
        assert_eq!(s.surrogate_target(), [-4.0, 81.0, 740.0]);
        assert!(
            s.done(&cfg),
            "4 episodes spent, an evaluation costs 2, budget 5"
        );
        // A non-finite evaluation is neither the best nor a move of the shift.
        let r = s.observe(&[[f64::NAN, 0.0, 0.0]], cfg.gain, None);
        assert!(!r.best);
        assert_eq!(s.surrogate_target(), [-4.0, 81.0, 740.0]);
        // Stop rules: reached, stalled.
        let reached = FinetuneConfig {
            stop_error_mm: 3.0,
            episodes: 100,
            ..cfg.clone()
        };
        assert!(s.done(&reached));
        let stalled = FinetuneConfig {
            stop_error_mm: 0.0,
            episodes: 100,
            patience: 2,
            ..cfg.clone()
        };
        assert!(s.done(&stalled));
        assert!(!s.done(&FinetuneConfig {
            patience: 3,
            ..stalled
        }));
    }

    #[test]
    fn bad_settings_are_named() {
        for (cfg, field) in [
            (
                FinetuneConfig {
                    gain: 0.0,
                    ..FinetuneConfig::default()
                },
                "gain",
            ),
            (
                FinetuneConfig {
                    eval_episodes: 0,
                    ..FinetuneConfig::default()
                },
                "eval_episodes",
            ),
            (
                FinetuneConfig {
                    surrogate: AdaptConfig {
                        lr: f64::NAN,
                        ..AdaptConfig::default()
                    },
                    ..FinetuneConfig::default()
                },
                "surrogate.",
            ),
        ] {
            let e = cfg.validate().unwrap_err().to_string();
            assert!(e.contains(field), "{e}");
        }
        assert!(toml::from_str::<FinetuneConfig>("method = \"target_shift\"\nfoo = 1").is_err());
        let c: FinetuneConfig =
            toml::from_str("method = \"reinforce\"\n[reinforce]\ntrajectories = 4").unwrap();
        assert_eq!(c.method, Method::Reinforce);
        assert_eq!(c.reinforce.trajectories, 4);
    }
}
