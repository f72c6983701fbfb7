//! From datasets to training windows: the two input variants, the prediction target, and the
//! standardisation of inputs and outputs.

use super::SurrogateError;
use pcm_core::{Position, Pressures, N_MUSCLES};
use pcm_data::Dataset;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// Steps per input window: T + 1 = 4 control periods (paper: history horizon T = 3).
pub const WINDOW: usize = 4;

/// Rows needed for one window: T + 1 input rows and the row of the predicted position.
pub const MIN_ROWS: usize = WINDOW + 1;

/// What the network sees per time step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Variant {
    /// The six pressures only (I = 6).
    Pressures,
    /// Pressures and positions (eq. 19; I = 9): u11..u23, x, y, z.
    Narx,
}

impl Variant {
    /// Input features per step.
    pub fn input_size(self) -> usize {
        match self {
            Variant::Pressures => N_MUSCLES,
            Variant::Narx => N_MUSCLES + 3,
        }
    }

    /// The default target of the variant: [`Target::Delta`] for NARX, absolute otherwise.
    pub fn default_target(self) -> Target {
        match self {
            Variant::Pressures => Target::Absolute,
            Variant::Narx => Target::Delta,
        }
    }

    /// Names of the input channels, in order.
    pub fn input_names(self) -> Vec<&'static str> {
        let mut v: Vec<&'static str> = pcm_core::PRESSURE_NAMES.to_vec();
        if self == Variant::Narx {
            v.extend(["x", "y", "z"]);
        }
        v
    }
}

impl fmt::Display for Variant {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Variant::Pressures => "pressures",
            Variant::Narx => "narx",
        })
    }
}

impl FromStr for Variant {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "pressures" => Ok(Variant::Pressures),
            "narx" => Ok(Variant::Narx),
            _ => Err(format!(
                "unknown variant `{s}` (expected `narx` or `pressures`)"
            )),
        }
    }
}

/// What the network's output means.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Target {
    /// The next position x_{k+1}.
    Absolute,
    /// The increment x_{k+1} − x_k (NARX only: needs x_k as an input).
    Delta,
}

/// Per-channel standardisation v' = (v − mean) / std, fitted on the training block
/// (a channel with std < 1e-9 gets std 1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Normalisation {
    /// Mean of each input channel (kPa, then mm for NARX).
    pub input_mean: Vec<f64>,
    /// Standard deviation of each input channel.
    pub input_std: Vec<f64>,
    /// Mean of each output channel (mm; of x_{k+1} or of the increment).
    pub output_mean: [f64; 3],
    /// Standard deviation of each output channel (mm).
    pub output_std: [f64; 3],
    /// Mean of the positions x, y, z (mm).
    pub position_mean: [f64; 3],
    /// Standard deviation of the positions (mm): the unit of the "normalised" metrics.
    pub position_std: [f64; 3],
}

fn mean_std(values: impl Iterator<Item = f64> + Clone) -> (f64, f64) {
    let n = values.clone().count().max(1) as f64;
    let mean = values.clone().sum::<f64>() / n;
    let var = values.map(|v| (v - mean) * (v - mean)).sum::<f64>() / n;
    let std = var.sqrt();
    (mean, if std < 1e-9 { 1.0 } else { std })
}

impl Normalisation {
    /// Fit on a training dataset for `variant` and `target`.
    ///
    /// # Errors
    /// [`SurrogateError::TooFewRows`] below [`MIN_ROWS`] rows.
    pub fn fit(ds: &Dataset, variant: Variant, target: Target) -> Result<Self, SurrogateError> {
        check_rows("training data", ds)?;
        let n = ds.len();
        let mut input_mean = Vec::new();
        let mut input_std = Vec::new();
        for m in 0..N_MUSCLES {
            let (a, s) = mean_std(ds.u.iter().map(move |u| u[m]));
            input_mean.push(a);
            input_std.push(s);
        }
        let mut position_mean = [0.0; 3];
        let mut position_std = [0.0; 3];
        for a in 0..3 {
            (position_mean[a], position_std[a]) = mean_std(ds.x.iter().map(move |x| x[a]));
        }
        if variant == Variant::Narx {
            input_mean.extend(position_mean);
            input_std.extend(position_std);
        }
        let (output_mean, output_std) = match target {
            Target::Absolute => (position_mean, position_std),
            Target::Delta => {
                let mut m = [0.0; 3];
                let mut s = [0.0; 3];
                for a in 0..3 {
                    (m[a], s[a]) = mean_std((1..n).map(move |k| ds.x[k][a] - ds.x[k - 1][a]));
                }
                (m, s)
            }
        };
        Ok(Self {
            input_mean,
            input_std,
            output_mean,
            output_std,
            position_mean,
            position_std,
        })
    }

    /// Write the normalised input features of one step (u, and x for NARX) into `dst`.
    #[inline]
    pub fn input_into<T: pcm_num::Float>(&self, u: &Pressures, x: &Position, dst: &mut [T]) {
        for (m, d) in dst.iter_mut().enumerate().take(self.input_mean.len()) {
            let v = if m < N_MUSCLES {
                u[m]
            } else {
                x[m - N_MUSCLES]
            };
            *d = T::from_f64((v - self.input_mean[m]) / self.input_std[m]);
        }
    }

    /// De-normalise a network output into the next position (mm), given the current one.
    #[inline]
    pub fn output_to_position<T: pcm_num::Float>(
        &self,
        target: Target,
        out: &[T],
        x_now: &Position,
    ) -> Position {
        let mut p = [0.0; 3];
        for a in 0..3 {
            let v = out[a].to_f64() * self.output_std[a] + self.output_mean[a];
            p[a] = match target {
                Target::Absolute => v,
                Target::Delta => x_now[a] + v,
            };
        }
        p
    }

    /// Check the record's lengths against an input size.
    pub fn check(&self, input_size: usize) -> Result<(), String> {
        if self.input_mean.len() != input_size || self.input_std.len() != input_size {
            return Err(format!(
                "normalisation has {} input means and {} stds, the architecture has {input_size} inputs",
                self.input_mean.len(),
                self.input_std.len()
            ));
        }
        let all = self
            .input_mean
            .iter()
            .chain(&self.input_std)
            .chain(&self.output_mean)
            .chain(&self.output_std)
            .chain(&self.position_mean)
            .chain(&self.position_std);
        if all.clone().any(|v| !v.is_finite()) {
            return Err("normalisation contains a non-finite value".into());
        }
        let stds = self
            .input_std
            .iter()
            .chain(&self.output_std)
            .chain(&self.position_std);
        if stds.clone().any(|&v| v <= 0.0) {
            return Err("normalisation has a standard deviation ≤ 0".into());
        }
        Ok(())
    }
}

/// Reject data with fewer than [`MIN_ROWS`] rows or non-finite values.
pub fn check_rows(what: &str, ds: &Dataset) -> Result<(), SurrogateError> {
    if ds.len() < MIN_ROWS || ds.u.len() != ds.len() || ds.x.len() != ds.len() {
        return Err(SurrogateError::TooFewRows {
            what: what.to_string(),
            rows: ds.len().min(ds.u.len()).min(ds.x.len()),
            needed: MIN_ROWS,
        });
    }
    for k in 0..ds.len() {
        if ds.u[k].iter().chain(&ds.x[k]).any(|v| !v.is_finite()) {
            return Err(SurrogateError::NonFiniteData {
                what: what.to_string(),
                row: k,
            });
        }
    }
    Ok(())
}

/// All windows of a dataset, normalised, ready for batched forward passes.
///
/// Window w covers rows k − 3..k with k = w + 3 and predicts row k + 1.
#[derive(Debug, Clone)]
pub struct WindowSet<T> {
    /// Inputs, `inputs[(w·S + t)·I + i]`.
    pub inputs: Vec<T>,
    /// Normalised targets, `targets[w·3 + a]`.
    pub targets: Vec<T>,
    /// Current position x_k of each window (mm; the base of a delta prediction).
    pub current: Vec<Position>,
    /// True next position x_{k+1} of each window (mm).
    pub next: Vec<Position>,
    /// Input features per step I.
    pub input_size: usize,
}

impl<T: pcm_num::Float> WindowSet<T> {
    /// Build every window of `ds`.
    ///
    /// # Errors
    /// [`SurrogateError::TooFewRows`] / [`SurrogateError::NonFiniteData`] (naming `what`).
    pub fn build(
        what: &str,
        ds: &Dataset,
        variant: Variant,
        target: Target,
        norm: &Normalisation,
    ) -> Result<Self, SurrogateError> {
        check_rows(what, ds)?;
        let ni = variant.input_size();
        let n = ds.len() + 1 - MIN_ROWS;
        let mut inputs = vec![T::ZERO; n * WINDOW * ni];
        let mut targets = vec![T::ZERO; n * 3];
        let mut current = Vec::with_capacity(n);
        let mut next = Vec::with_capacity(n);
        for w in 0..n {
            let k = w + WINDOW - 1;
            for t in 0..WINDOW {
                let j = k + 1 - WINDOW + t;
                let off = (w * WINDOW + t) * ni;
                norm.input_into(&ds.u[j], &ds.x[j], &mut inputs[off..off + ni]);
            }
            for a in 0..3 {
                let v = match target {
                    Target::Absolute => ds.x[k + 1][a],
                    Target::Delta => ds.x[k + 1][a] - ds.x[k][a],
                };
                targets[w * 3 + a] = T::from_f64((v - norm.output_mean[a]) / norm.output_std[a]);
            }
            current.push(ds.x[k]);
            next.push(ds.x[k + 1]);
        }
        Ok(Self {
            inputs,
            targets,
            current,
            next,
            input_size: ni,
        })
    }

    /// Number of windows.
    pub fn len(&self) -> usize {
        self.next.len()
    }

    /// True when there is no window.
    pub fn is_empty(&self) -> bool {
        self.next.is_empty()
    }
}
