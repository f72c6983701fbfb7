//! Training the surrogate: Adam with step decay over shuffled mini-batches of windows, the
//! gradient of each batch computed by BPTT with the hidden units split across the threads
//! ([`crate::split`]).

use super::data::{Normalisation, Target, Variant, WindowSet, WINDOW};
use super::io::Metadata;
use super::lstm::{Lstm, LstmShape};
use super::metrics::{one_step_metrics, predict_set, Metrics};
use super::model::SurrogateModel;
use super::split::{SplitLayout, SplitPass};
use super::SurrogateError;
use pcm_data::Dataset;
use pcm_num::{all_finite, Adam, AdamConfig, StepDecay};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// The training loss over a batch of B windows (3 outputs each, normalised units).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LossKind {
    /// √(mean squared error) — the paper's loss.
    Rmse,
    /// Mean squared error.
    Mse,
}

/// Named training schedules.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    /// The paper's: Adam, lr 0.1, ×0.5 every 5 epochs, batch 32, 30 epochs, RMSE loss.
    Paper,
    /// pcm's default: Adam, lr 2·10⁻³, ×0.5 every 10 epochs, batch 32, 30 epochs, MSE loss,
    /// gradient-norm clipping at 1.
    Default,
}

impl std::str::FromStr for Preset {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "paper" => Ok(Preset::Paper),
            "default" => Ok(Preset::Default),
            _ => Err(format!(
                "unknown preset `{s}` (expected `paper` or `default`)"
            )),
        }
    }
}

/// Everything that defines a training run (TOML: every field optional, defaults = the
/// [`Preset::Default`] schedule on the NARX variant).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Input variant.
    pub variant: Variant,
    /// Output target; `None` picks the variant's default ([`Variant::default_target`]).
    pub target: Option<Target>,
    /// LSTM hidden units (paper: 200).
    pub hidden: usize,
    /// Epochs (paper: 30).
    pub epochs: usize,
    /// Windows per mini-batch (paper: 32).
    pub batch_size: usize,
    /// Initial learning rate (paper: 0.1).
    pub lr: f64,
    /// Learning-rate factor applied every `lr_decay_every` epochs (paper: 0.5).
    pub lr_decay: f64,
    /// Epochs between two decays (paper: 5; 0 = never).
    pub lr_decay_every: usize,
    /// Loss (paper: RMSE).
    pub loss: LossKind,
    /// Adam β₁.
    pub beta1: f64,
    /// Adam β₂.
    pub beta2: f64,
    /// Adam ε.
    pub eps: f64,
    /// Clip the gradient to this Euclidean norm before each step (0 = no clipping).
    pub max_grad_norm: f64,
    /// Fraction of rows in the (first, contiguous) training block (paper: 0.8).
    pub train_fraction: f64,
    /// Seed of the initialisation and the shuffling.
    pub seed: u64,
    /// Worker threads for a batch (0 = rayon's pool size).
    pub threads: usize,
    /// Pressure limit recorded with the model (kPa).
    pub p_max_kpa: f64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self::preset(Preset::Default)
    }
}

impl TrainConfig {
    /// The configuration of a named preset (NARX variant).
    pub fn preset(p: Preset) -> Self {
        let base = Self {
            variant: Variant::Narx,
            target: None,
            hidden: 200,
            epochs: 30,
            batch_size: 32,
            lr: 2e-3,
            lr_decay: 0.5,
            lr_decay_every: 10,
            loss: LossKind::Mse,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            max_grad_norm: 1.0,
            train_fraction: 0.8,
            seed: 0,
            threads: 0,
            p_max_kpa: 600.0,
        };
        match p {
            Preset::Default => base,
            Preset::Paper => Self {
                lr: 0.1,
                lr_decay_every: 5,
                loss: LossKind::Rmse,
                max_grad_norm: 0.0,
                ..base
            },
        }
    }

    /// The target actually used.
    pub fn resolved_target(&self) -> Target {
        self.target.unwrap_or(self.variant.default_target())
    }

    /// Check every field.
    ///
    /// # Errors
    /// [`SurrogateError::Config`] naming the field.
    pub fn validate(&self) -> Result<(), SurrogateError> {
        let bad = |field: &'static str, value: String, expected: &'static str| {
            Err(SurrogateError::Config {
                field,
                value,
                expected,
            })
        };
        if self.variant == Variant::Pressures && self.resolved_target() == Target::Delta {
            return bad(
                "target",
                "delta".into(),
                "`absolute` for the pressures variant",
            );
        }
        if self.hidden == 0 || self.hidden > 4096 {
            return bad("hidden", self.hidden.to_string(), "1..=4096");
        }
        if self.epochs == 0 {
            return bad("epochs", "0".into(), "≥ 1");
        }
        if self.batch_size == 0 {
            return bad("batch_size", "0".into(), "≥ 1");
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad("lr", self.lr.to_string(), "a finite number > 0");
        }
        if !(self.lr_decay.is_finite() && self.lr_decay > 0.0) {
            return bad("lr_decay", self.lr_decay.to_string(), "a finite number > 0");
        }
        if !(0.0..1.0).contains(&self.beta1) {
            return bad("beta1", self.beta1.to_string(), "in [0, 1)");
        }
        if !(0.0..1.0).contains(&self.beta2) {
            return bad("beta2", self.beta2.to_string(), "in [0, 1)");
        }
        if !(self.eps.is_finite() && self.eps > 0.0) {
            return bad("eps", self.eps.to_string(), "a finite number > 0");
        }
        if !(self.max_grad_norm.is_finite() && self.max_grad_norm >= 0.0) {
            return bad(
                "max_grad_norm",
                self.max_grad_norm.to_string(),
                "≥ 0 (0 = off)",
            );
        }
        if !(self.train_fraction > 0.0 && self.train_fraction < 1.0) {
            return bad(
                "train_fraction",
                self.train_fraction.to_string(),
                "in (0, 1)",
            );
        }
        if !(self.p_max_kpa.is_finite() && self.p_max_kpa > 0.0) {
            return bad(
                "p_max_kpa",
                self.p_max_kpa.to_string(),
                "a finite number > 0",
            );
        }
        Ok(())
    }
}

/// What one epoch did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpochReport {
    /// 1-based epoch.
    pub epoch: usize,
    /// Total epochs of the run.
    pub epochs: usize,
    /// Learning rate used.
    pub lr: f64,
    /// Mean training loss over the epoch's batches.
    pub train_loss: f64,
    /// RMS of the training batch errors in output-normalised units.
    pub train_rmse: f64,
    /// Validation one-step RMSE in position-normalised units (at the end of the epoch).
    pub val_rmse_norm: f64,
    /// Validation one-step RMSE, mm.
    pub val_rmse_mm: f64,
    /// Seconds since the start of training.
    pub elapsed_s: f64,
}

/// The result of [`train`].
#[derive(Debug, Clone)]
pub struct TrainOutcome {
    /// The trained model (its metadata's `training` field records config and metrics).
    pub model: SurrogateModel,
    /// One report per completed epoch.
    pub epochs: Vec<EpochReport>,
    /// One-step metrics on the training block.
    pub train_metrics: Metrics,
    /// One-step metrics on the validation block.
    pub val_metrics: Metrics,
    /// Wall time of the optimisation (s), without data preparation and final metrics.
    pub train_seconds: f64,
    /// True when the callback stopped training before the last epoch.
    pub stopped_early: bool,
}

/// Parameters per part of the finiteness check after a non-finite norm, on rayon's pool: 64 KiB
/// of f32, about ten parts for the default surrogate. Adam runs on the split pass's team, one
/// range per part.
pub(crate) const PART: usize = 16_384;

/// Fewest hidden units per part of the split training pass: smaller parts lose more to the
/// threads' meeting once per step than they gain.
const MIN_UNITS_PER_PART: usize = 32;

/// The factor s of gradient clipping by norm, g ← s·g with s = min(1, max_norm/‖g‖)
/// (`max_norm` 0: no clipping, s = 1), from Σg² = `sq`; `None` when an entry of `grad` is not
/// finite. Adam applies s as it steps ([`pcm_num::Adam::step_team_scaled`]).
///
/// `sq` ([`SplitPass::grad_sum_sq`]) is finite only if every gᵢ is (an infinity or a NaN carries
/// through a sum of squares). A non-finite `sq` is either such a gᵢ or an f32 sum that
/// overflowed; then the entries are checked, and the norm is summed again in f64.
pub(crate) fn clip_scale(sq: f64, grad: &[f32], max_norm: f64) -> Option<f32> {
    if !sq.is_finite() && !grad.par_chunks(PART).all(all_finite) {
        return None;
    }
    if max_norm > 0.0 {
        let sq = if sq.is_finite() {
            sq
        } else {
            grad.iter().map(|&g| g as f64 * g as f64).sum()
        };
        let norm = sq.sqrt();
        if norm > max_norm {
            return Some((max_norm / norm) as f32);
        }
    }
    Some(1.0)
}

/// Mean control period of a dataset (s); 0.1 if it cannot be told.
fn mean_dt(ds: &Dataset) -> f64 {
    let n = ds.len();
    if n >= 2 {
        let dt = (ds.t[n - 1] - ds.t[0]) / (n - 1) as f64;
        if dt.is_finite() && dt > 0.0 {
            return dt;
        }
    }
    0.1
}

/// Train a surrogate on `ds` (split into a contiguous training block and a validation block).
///
/// `on_epoch` is called after every epoch; returning `false` stops training early (the model so
/// far is returned).
///
/// # Errors
/// [`SurrogateError::Config`], [`SurrogateError::TooFewRows`] (either block shorter than one
/// window), [`SurrogateError::NonFiniteData`], [`SurrogateError::NonFiniteLoss`].
pub fn train(
    ds: &Dataset,
    cfg: &TrainConfig,
    mut on_epoch: impl FnMut(&EpochReport) -> bool,
) -> Result<TrainOutcome, SurrogateError> {
    cfg.validate()?;
    let target = cfg.resolved_target();
    super::data::check_rows("dataset", ds)?;
    let (train_ds, val_ds) = ds.split(cfg.train_fraction);
    let norm = Normalisation::fit(&train_ds, cfg.variant, target)?;
    let tw = WindowSet::<f32>::build("training block", &train_ds, cfg.variant, target, &norm)?;
    let vw = WindowSet::<f32>::build("validation block", &val_ds, cfg.variant, target, &norm)?;
    let shape = LstmShape {
        input: cfg.variant.input_size(),
        hidden: cfg.hidden,
        output: 3,
        steps: WINDOW,
    };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut lstm = Lstm::<f32>::init(shape, &mut rng);
    let np = shape.n_params();
    let mut opt = Adam::<f32>::new(
        AdamConfig {
            lr: cfg.lr,
            beta1: cfg.beta1,
            beta2: cfg.beta2,
            eps: cfg.eps,
        },
        np,
    );
    let schedule = StepDecay {
        initial: cfg.lr,
        factor: cfg.lr_decay,
        every: cfg.lr_decay_every,
    };
    let threads = if cfg.threads == 0 {
        rayon::current_num_threads()
    } else {
        cfg.threads
    };
    // The batch's passes split by hidden units, one part per thread (see `split`): parameters
    // and Adam's moments live in the split layout during training.
    let parts = threads.min(shape.hidden / MIN_UNITS_PER_PART).max(1);
    let mut pass = SplitPass::<f32>::new(SplitLayout::new(shape, parts), cfg.batch_size);
    let mut params = lstm.to_split(pass.layout());
    let per = WINDOW * shape.input;
    let mut x = vec![0.0f32; cfg.batch_size * per];
    let mut y_target = vec![0.0f32; cfg.batch_size * 3];
    let mut out = vec![0.0f32; cfg.batch_size * 3];
    let mut grad = vec![0.0f32; np];
    let mut order: Vec<usize> = (0..tw.len()).collect();
    let mut reports = Vec::new();
    let start = Instant::now();
    let mut stopped_early = false;
    for epoch in 0..cfg.epochs {
        let lr = schedule.lr(epoch);
        opt.set_lr(lr);
        order.shuffle(&mut rng);
        let (mut loss_sum, mut sse_sum, mut batches) = (0.0f64, 0.0f64, 0usize);
        for (bi, batch) in order.chunks(cfg.batch_size).enumerate() {
            let n = batch.len();
            for (slot, &w) in batch.iter().enumerate() {
                x[slot * per..(slot + 1) * per].copy_from_slice(&tw.inputs[w * per..(w + 1) * per]);
                y_target[slot * 3..slot * 3 + 3].copy_from_slice(&tw.targets[w * 3..w * 3 + 3]);
            }
            pass.forward(&params, &x, n, &mut out);
            let sse: f64 = (0..n * 3)
                .map(|k| {
                    let e = (out[k] - y_target[k]) as f64;
                    e * e
                })
                .sum();
            let count = (n * 3) as f64;
            let mse = sse / count;
            let loss = match cfg.loss {
                LossKind::Mse => mse,
                LossKind::Rmse => mse.sqrt(),
            };
            if !loss.is_finite() {
                return Err(SurrogateError::NonFiniteLoss {
                    what: "loss",
                    epoch: epoch + 1,
                    batch: bi,
                    lr,
                });
            }
            // dL/dy = s·(y − target): s = 2/count for the MSE, 1/(count·√mse) for the RMSE.
            let s = match cfg.loss {
                LossKind::Mse => (2.0 / count) as f32,
                LossKind::Rmse if mse > 0.0 => (1.0 / (count * mse.sqrt())) as f32,
                LossKind::Rmse => 0.0,
            };
            for k in 0..n * 3 {
                out[k] = s * (out[k] - y_target[k]);
            }
            pass.backward(&params, &out[..n * 3], &mut grad);
            let Some(clip) = clip_scale(pass.grad_sum_sq(), &grad, cfg.max_grad_norm) else {
                return Err(SurrogateError::NonFiniteLoss {
                    what: "gradient",
                    epoch: epoch + 1,
                    batch: bi,
                    lr,
                });
            };
            opt.step_team_scaled(pass.team(), &mut params, &grad, clip)
                .expect("optimiser and parameters have the same length");
            loss_sum += loss;
            sse_sum += sse;
            batches += 1;
        }
        pass.layout().unpack(&params, &mut lstm.params);
        let vpred = predict_set(&lstm, &norm, target, &vw);
        let vm = one_step_metrics(&vpred, &vw.next, &norm.position_std);
        let report = EpochReport {
            epoch: epoch + 1,
            epochs: cfg.epochs,
            lr,
            train_loss: loss_sum / batches.max(1) as f64,
            train_rmse: (sse_sum / (tw.len() * 3).max(1) as f64).sqrt(),
            val_rmse_norm: vm.rmse_norm,
            val_rmse_mm: vm.rmse_mm,
            elapsed_s: start.elapsed().as_secs_f64(),
        };
        let go_on = on_epoch(&report);
        reports.push(report);
        if !go_on {
            stopped_early = epoch + 1 < cfg.epochs;
            break;
        }
    }
    let train_seconds = start.elapsed().as_secs_f64();
    let tpred = predict_set(&lstm, &norm, target, &tw);
    let train_metrics = one_step_metrics(&tpred, &tw.next, &norm.position_std);
    let vpred = predict_set(&lstm, &norm, target, &vw);
    let val_metrics = one_step_metrics(&vpred, &vw.next, &norm.position_std);
    let mut meta = Metadata::new(
        &shape,
        cfg.variant,
        target,
        norm,
        mean_dt(ds),
        cfg.p_max_kpa,
        ds.x[0],
    );
    meta.training = serde_json::json!({
        "config": cfg,
        "rows": ds.len(),
        "train_windows": tw.len(),
        "validation_windows": vw.len(),
        "epochs_run": reports.len(),
        "train_seconds": train_seconds,
        "train": train_metrics,
        "validation": val_metrics,
    });
    Ok(TrainOutcome {
        model: SurrogateModel { lstm, meta },
        epochs: reports,
        train_metrics,
        val_metrics,
        train_seconds,
        stopped_early,
    })
}
