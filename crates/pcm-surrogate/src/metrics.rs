//! Accuracy of a surrogate: one-step RMSE (normalised and mm), R², and open-loop rollouts over
//! held-out data and over policy-like command sequences against a reference (the twin).

use super::data::{check_rows, Target, WindowSet, WINDOW};
use super::dynamics::SurrogateBatch;
use super::lstm::{Lstm, Workspace};
use super::model::SurrogateModel;
use super::{Normalisation, SurrogateError};
use pcm_core::{BatchDynamics, Dynamics, Position, Pressures, N_MUSCLES};
use pcm_data::Dataset;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// One-step (and optionally rollout) accuracy on a dataset.
///
/// With ê = x̂_{k+1} − x_{k+1} per window and axis a, σ_a the training positions' standard
/// deviation: `rmse_norm` = √(mean over windows and axes of (ê/σ_a)²), `rmse_mm` = √(mean ê²),
/// `r2_axis[a]` = 1 − Σ ê² / Σ (x − x̄)² (x̄ over the evaluated data), `r2` their mean.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// Windows evaluated.
    pub windows: usize,
    /// One-step RMSE in units of the position standard deviation.
    pub rmse_norm: f64,
    /// One-step RMSE over all axes, mm.
    pub rmse_mm: f64,
    /// One-step RMSE per axis x, y, z, mm.
    pub rmse_mm_axis: [f64; 3],
    /// Coefficient of determination per axis.
    pub r2_axis: [f64; 3],
    /// Mean of `r2_axis`.
    pub r2: f64,
    /// Open-loop rollouts from true histories, if requested.
    pub rollout: Option<RolloutMetrics>,
}

/// Open-loop rollout accuracy: the surrogate is started from a true history and fed only the
/// commands (its own predictions replace the positions) for `horizon` steps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RolloutMetrics {
    /// Steps per rollout.
    pub horizon: usize,
    /// Number of rollouts.
    pub rollouts: usize,
    /// RMSE over all steps and axes, mm.
    pub rmse_mm: f64,
    /// Mean Euclidean error at the last step, mm.
    pub final_mean_mm: f64,
    /// 90th percentile of the Euclidean error at the last step, mm.
    pub final_p90_mm: f64,
    /// Mean Euclidean error after each step 1..=horizon, mm.
    pub mean_mm_by_step: Vec<f64>,
}

/// What [`evaluate`] computes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalOptions {
    /// Rollout horizon (0: no rollouts).
    pub horizon: usize,
    /// Distance between the starts of two rollouts, rows.
    pub rollout_stride: usize,
}

impl Default for EvalOptions {
    fn default() -> Self {
        Self {
            horizon: 10,
            rollout_stride: 5,
        }
    }
}

/// Predicted next positions (mm) for every window of `set`, in batches of 256, the batches
/// spread over rayon's pool. Each batch is the same computation whichever thread runs it (the
/// inference kernels sum a window's products in an order that does not depend on the other
/// windows), so the predictions do not depend on the number of threads.
pub fn predict_set(
    lstm: &Lstm<f32>,
    norm: &Normalisation,
    target: Target,
    set: &WindowSet<f32>,
) -> Vec<Position> {
    use rayon::prelude::*;
    const CHUNK: usize = 256;
    let sh = lstm.shape;
    let per = WINDOW * sh.input;
    let cap = CHUNK.min(set.len().max(1));
    let batches: Vec<Vec<Position>> = (0..set.len().div_ceil(CHUNK))
        .into_par_iter()
        .map_init(
            || (Workspace::new(&sh, cap, false), vec![0.0f32; cap * 3]),
            |(ws, out), b| {
                let w0 = b * CHUNK;
                let n = CHUNK.min(set.len() - w0);
                lstm.forward(&set.inputs[w0 * per..(w0 + n) * per], n, ws, out);
                (0..n)
                    .map(|w| {
                        norm.output_to_position(
                            target,
                            &out[w * 3..w * 3 + 3],
                            &set.current[w0 + w],
                        )
                    })
                    .collect()
            },
        )
        .collect();
    batches.concat()
}

/// One-step metrics of predictions against truths.
pub fn one_step_metrics(pred: &[Position], truth: &[Position], position_std: &[f64; 3]) -> Metrics {
    let n = pred.len().min(truth.len());
    let nf = n.max(1) as f64;
    let mut sse = [0.0; 3];
    let mut mean = [0.0; 3];
    for k in 0..n {
        for a in 0..3 {
            let e = pred[k][a] - truth[k][a];
            sse[a] += e * e;
            mean[a] += truth[k][a] / nf;
        }
    }
    let mut sst = [0.0; 3];
    for t in truth.iter().take(n) {
        for a in 0..3 {
            sst[a] += (t[a] - mean[a]) * (t[a] - mean[a]);
        }
    }
    let rmse_mm_axis = sse.map(|s| (s / nf).sqrt());
    let r2_axis = [0, 1, 2].map(|a| {
        if sst[a] > 0.0 {
            1.0 - sse[a] / sst[a]
        } else {
            f64::NAN
        }
    });
    let norm_ms = (0..3)
        .map(|a| sse[a] / nf / (position_std[a] * position_std[a]))
        .sum::<f64>()
        / 3.0;
    Metrics {
        windows: n,
        rmse_norm: norm_ms.sqrt(),
        rmse_mm: (sse.iter().sum::<f64>() / (3.0 * nf)).sqrt(),
        rmse_mm_axis,
        r2_axis,
        r2: r2_axis.iter().sum::<f64>() / 3.0,
        rollout: None,
    }
}

fn rollout_metrics(horizon: usize, errors: &[Vec<[f64; 3]>]) -> RolloutMetrics {
    let n = errors.len();
    let mut sum_sq = 0.0;
    let mut by_step = vec![0.0; horizon];
    let mut finals = Vec::with_capacity(n);
    for e in errors {
        for (s, v) in e.iter().enumerate() {
            let d2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2];
            sum_sq += d2;
            by_step[s] += d2.sqrt() / n.max(1) as f64;
        }
        if let Some(v) = e.last() {
            finals.push((v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt());
        }
    }
    finals.sort_by(f64::total_cmp);
    let p90 = if finals.is_empty() {
        f64::NAN
    } else {
        finals[((finals.len() - 1) as f64 * 0.9).round() as usize]
    };
    RolloutMetrics {
        horizon,
        rollouts: n,
        rmse_mm: (sum_sq / (3.0 * (n * horizon).max(1) as f64)).sqrt(),
        final_mean_mm: finals.iter().sum::<f64>() / finals.len().max(1) as f64,
        final_p90_mm: p90,
        mean_mm_by_step: by_step,
    }
}

/// One-step metrics of `model` on every window of `ds`, plus (if `opts.horizon > 0` and the data
/// is long enough) open-loop rollouts of `opts.horizon` steps started every
/// `opts.rollout_stride` rows from the true history.
///
/// # Errors
/// [`SurrogateError::TooFewRows`] / [`SurrogateError::NonFiniteData`].
pub fn evaluate(
    model: &SurrogateModel,
    ds: &Dataset,
    opts: &EvalOptions,
) -> Result<Metrics, SurrogateError> {
    check_rows("evaluation data", ds)?;
    let norm = &model.meta.normalisation;
    let set =
        WindowSet::<f32>::build("evaluation data", ds, model.variant(), model.target(), norm)?;
    let pred = predict_set(&model.lstm, norm, model.target(), &set);
    let mut m = one_step_metrics(&pred, &set.next, &norm.position_std);
    let h = opts.horizon;
    if h > 0 && ds.len() > WINDOW + h {
        let starts: Vec<usize> = (WINDOW - 1..ds.len() - h)
            .step_by(opts.rollout_stride.max(1))
            .collect();
        let mut batch = SurrogateBatch::new(Arc::new(model.clone()), starts.len());
        for (arm, &k0) in starts.iter().enumerate() {
            let u: [Pressures; WINDOW - 1] = std::array::from_fn(|j| ds.u[k0 + 1 - WINDOW + j]);
            let x: [Position; WINDOW - 1] = std::array::from_fn(|j| ds.x[k0 + 1 - WINDOW + j]);
            batch.set_history(arm, &u, &x, ds.x[k0])?;
        }
        let mut errors = vec![Vec::with_capacity(h); starts.len()];
        let mut cmds = vec![[0.0; N_MUSCLES]; starts.len()];
        let mut pos = vec![[0.0; 3]; starts.len()];
        for s in 0..h {
            for (c, &k0) in cmds.iter_mut().zip(&starts) {
                *c = ds.u[k0 + s];
            }
            batch.step_all(&cmds, &mut pos)?;
            for (arm, &k0) in starts.iter().enumerate() {
                let t = ds.x[k0 + s + 1];
                errors[arm].push([0, 1, 2].map(|a| pos[arm][a] - t[a]));
            }
        }
        m.rollout = Some(rollout_metrics(h, &errors));
    }
    Ok(m)
}

/// Open-loop rollouts on policy-like command sequences: every episode starts settled at zero
/// pressure and applies `horizon` random increments Δu ~ U[−du_max, du_max]⁶ (clamped to
/// [0, p_max]), as a policy does in an episode; the surrogate's positions are compared with
/// `reference`'s (pass a noise-free twin for a clean comparison).
///
/// # Errors
/// A failing `reference` step, as [`SurrogateError::Dynamics`].
pub fn policy_like_rollouts<D: Dynamics + Clone>(
    model: &SurrogateModel,
    reference: &D,
    episodes: usize,
    horizon: usize,
    du_max: f64,
    seed: u64,
) -> Result<RolloutMetrics, SurrogateError> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let p_max = model.meta.p_max_kpa.min(reference.p_max());
    let mut cmds = vec![vec![[0.0; N_MUSCLES]; episodes]; horizon];
    let mut truth = vec![vec![[0.0; 3]; episodes]; horizon];
    for e in 0..episodes {
        let mut arm = reference.clone();
        arm.reset(&[0.0; N_MUSCLES], seed.wrapping_add(e as u64))?;
        let mut u = [0.0; N_MUSCLES];
        for s in 0..horizon {
            for v in &mut u {
                *v = (*v + rng.gen_range(-du_max..=du_max)).clamp(0.0, p_max);
            }
            cmds[s][e] = u;
            truth[s][e] = arm.step(&u)?;
        }
    }
    let mut batch = SurrogateBatch::new(Arc::new(model.clone()), episodes);
    let mut pos = vec![[0.0; 3]; episodes];
    let mut errors = vec![Vec::with_capacity(horizon); episodes];
    for s in 0..horizon {
        batch.step_all(&cmds[s], &mut pos)?;
        for e in 0..episodes {
            errors[e].push([0, 1, 2].map(|a| pos[e][a] - truth[s][e][a]));
        }
    }
    Ok(rollout_metrics(horizon, &errors))
}
