//! Pseudorandom motor babbling (SPEC §4): the excitation that the LSTM surrogate learns from.
//!
//! A sequence of pressure set-points, each held for a random number of control periods
//! (uniform in `hold_min..=hold_max`). Per section, a set-point is drawn as a common-mode
//! pressure c ~ U(0, p_max) plus a differential part of amplitude m ~ U(0, p_max) in a random
//! bending direction φ ~ U(0, 2π):
//!
//! ```text
//!   uᵢ = clamp(c + m cos(ψᵢ − φ), 0, p_max)
//! ```
//!
//! so that the whole z range is covered (i.i.d. uniform pressures average out and under-cover
//! it); a share `uniform_fraction` of the set-points are i.i.d. uniform per muscle instead. With
//! probability `ramp_fraction` the way to a set-point is a slow linear ramp over its hold time
//! rather than a jump, to excite hysteresis and lag.
//!
//! A share `episode_fraction` of the segments are policy-like episodes instead: the arm vents
//! and settles at rest for `episode_rest` periods, then takes `episode_steps` random pressure
//! increments Δuᵢ ~ U(−Δ, Δ) (Δ = `episode_step_kpa`, clamped to [0, p_max]) — what a reaching
//! policy does from the start state of every episode (SPEC §6). Without them the babbling
//! almost never visits low pressures on all six muscles (0.09 % of the rows), so a surrogate
//! trained on it is far off where every episode starts. With the defaults about a quarter of the
//! samples are in such episodes.

use pcm_core::{Dynamics, DynamicsError, Position, Pressures, MUSCLE_ANGLES_DEG, N_MUSCLES};
use pcm_data::{Dataset, Sample};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// The paper's motion range and task box (mm): x ∈ [−200, 200], y ∈ [−200, 200],
/// z ∈ [630, 830] (z centred on the paper's targets).
pub const TASK_BOX_MM: [[f64; 2]; 3] = [[-200.0, 200.0], [-200.0, 200.0], [630.0, 830.0]];

/// Babbling parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BabbleConfig {
    /// Number of samples (control periods); the paper used 21,000.
    pub samples: usize,
    /// Shortest hold of a set-point (control periods).
    pub hold_min: usize,
    /// Longest hold of a set-point (control periods).
    pub hold_max: usize,
    /// Share of set-points reached by a slow linear ramp instead of a jump.
    pub ramp_fraction: f64,
    /// Share of set-points drawn i.i.d. uniform per muscle instead of common + differential.
    pub uniform_fraction: f64,
    /// Share of segments that are policy-like episodes from rest instead of a set-point.
    pub episode_fraction: f64,
    /// Control periods at rest (all muscles vented) before an episode's increments.
    pub episode_rest: usize,
    /// Random increments per episode (the environment's horizon).
    pub episode_steps: usize,
    /// Largest increment per muscle and step (kPa), the environment's Δu_max.
    pub episode_step_kpa: f64,
}

impl Default for BabbleConfig {
    fn default() -> Self {
        Self {
            samples: 21_000,
            hold_min: 1,
            hold_max: 20,
            ramp_fraction: 0.15,
            uniform_fraction: 0.2,
            episode_fraction: 0.15,
            episode_rest: 10,
            episode_steps: 10,
            episode_step_kpa: 100.0,
        }
    }
}

/// A babbling parameter out of range, or the arm failing.
#[derive(Debug, Error)]
pub enum BabbleError {
    /// A parameter is out of range.
    #[error("babble config: {field} = {value} is out of range: expected {expected}")]
    Config {
        /// The field name.
        field: &'static str,
        /// Its value, as text.
        value: String,
        /// What was expected.
        expected: &'static str,
    },
    /// The dynamics backend failed.
    #[error(transparent)]
    Dynamics(#[from] DynamicsError),
}

impl BabbleConfig {
    /// Check every field.
    pub fn validate(&self) -> Result<(), BabbleError> {
        let err = |field, value: String, expected| {
            Err(BabbleError::Config {
                field,
                value,
                expected,
            })
        };
        if self.samples == 0 {
            return err("samples", self.samples.to_string(), "samples >= 1");
        }
        if self.samples > 100_000_000 {
            return err("samples", self.samples.to_string(), "samples <= 100000000");
        }
        if self.hold_min == 0 || self.hold_min > self.hold_max {
            return err(
                "hold_min",
                self.hold_min.to_string(),
                "1 <= hold_min <= hold_max",
            );
        }
        if self.hold_max > 10_000 {
            return err("hold_max", self.hold_max.to_string(), "hold_max <= 10000");
        }
        if self.episode_fraction > 0.0 && self.episode_steps == 0 {
            return err(
                "episode_steps",
                "0".into(),
                "episode_steps >= 1 when episode_fraction > 0",
            );
        }
        if self.episode_rest > 10_000 || self.episode_steps > 10_000 {
            let v = self.episode_steps.max(self.episode_rest);
            return err(
                "episode_steps",
                v.to_string(),
                "episode_rest, episode_steps <= 10000",
            );
        }
        if !(self.episode_step_kpa.is_finite() && self.episode_step_kpa > 0.0) {
            return err(
                "episode_step_kpa",
                self.episode_step_kpa.to_string(),
                "episode_step_kpa > 0",
            );
        }
        for (field, v) in [
            ("ramp_fraction", self.ramp_fraction),
            ("uniform_fraction", self.uniform_fraction),
            ("episode_fraction", self.episode_fraction),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return err(field, v.to_string(), "a fraction in [0, 1]");
            }
        }
        Ok(())
    }
}

/// Draw one babbling set-point.
fn set_point(rng: &mut ChaCha8Rng, cfg: &BabbleConfig, p_max: f64) -> Pressures {
    if rng.gen_bool(cfg.uniform_fraction) {
        return std::array::from_fn(|_| rng.gen_range(0.0..=p_max));
    }
    let mut u = [0.0; N_MUSCLES];
    for sec in 0..2 {
        let c = rng.gen_range(0.0..=p_max);
        let m = rng.gen_range(0.0..=p_max);
        let phi = rng.gen_range(0.0..std::f64::consts::TAU);
        for (i, psi) in MUSCLE_ANGLES_DEG.iter().enumerate() {
            u[3 * sec + i] = (c + m * (psi.to_radians() - phi).cos()).clamp(0.0, p_max);
        }
    }
    u
}

/// The commands of one policy-like episode: rest, then random increments from zero.
fn episode_segment(rng: &mut ChaCha8Rng, cfg: &BabbleConfig, p_max: f64) -> Vec<Pressures> {
    let mut u = [0.0; N_MUSCLES];
    let mut seg = vec![u; cfg.episode_rest];
    for _ in 0..cfg.episode_steps {
        for v in &mut u {
            let du = rng.gen_range(-1.0..=1.0) * cfg.episode_step_kpa;
            *v = (*v + du).clamp(0.0, p_max);
        }
        seg.push(u);
    }
    seg
}

/// Babble `cfg.samples` control periods on `arm` from rest (reset with `seed`); the same seed
/// and arm give the same dataset. `on_sample` sees every row as it is produced (for logging).
pub fn babble<D: Dynamics>(
    arm: &mut D,
    cfg: &BabbleConfig,
    seed: u64,
    mut on_sample: impl FnMut(&Sample),
) -> Result<Dataset, BabbleError> {
    cfg.validate()?;
    let p_max = arm.p_max();
    let dt = arm.dt();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut x = arm.reset(&[0.0; N_MUSCLES], seed ^ 0x9e37_79b9_7f4a_7c15)?;
    let mut current = [0.0; N_MUSCLES];
    let mut ds = Dataset::default();
    while ds.len() < cfg.samples {
        let segment: Vec<Pressures> = if rng.gen_bool(cfg.episode_fraction) {
            episode_segment(&mut rng, cfg, p_max)
        } else {
            let next = set_point(&mut rng, cfg, p_max);
            let hold = rng.gen_range(cfg.hold_min..=cfg.hold_max);
            let ramp = rng.gen_bool(cfg.ramp_fraction);
            (1..=hold)
                .map(|k| {
                    if ramp {
                        let a = k as f64 / hold as f64;
                        std::array::from_fn(|i| current[i] + a * (next[i] - current[i]))
                    } else {
                        next
                    }
                })
                .collect()
        };
        for &u in &segment {
            if ds.len() == cfg.samples {
                break;
            }
            let s = Sample {
                t: ds.len() as f64 * dt,
                u,
                x,
            };
            on_sample(&s);
            ds.push(s);
            x = arm.step(&u)?;
        }
        current = segment.last().copied().unwrap_or(current);
    }
    Ok(ds)
}

/// How much of the workspace a dataset visits.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Coverage {
    /// Smallest x, y, z visited (mm).
    pub min: Position,
    /// Largest x, y, z visited (mm).
    pub max: Position,
    /// Share of the cells of [`TASK_BOX_MM`] (10 × 10 × 10 grid) holding at least one sample.
    pub box_share: f64,
}

/// Coverage of the positions of `ds`.
pub fn coverage(ds: &Dataset) -> Coverage {
    const N: usize = 10;
    let mut min = [f64::INFINITY; 3];
    let mut max = [f64::NEG_INFINITY; 3];
    let mut seen = vec![false; N * N * N];
    for x in &ds.x {
        let mut cell = 0;
        let mut inside = true;
        for a in 0..3 {
            min[a] = min[a].min(x[a]);
            max[a] = max[a].max(x[a]);
            let [lo, hi] = TASK_BOX_MM[a];
            let f = (x[a] - lo) / (hi - lo);
            inside &= (0.0..=1.0).contains(&f);
            cell = cell * N + ((f * N as f64) as usize).min(N - 1);
        }
        if inside {
            seen[cell] = true;
        }
    }
    Coverage {
        min,
        max,
        box_share: seen.iter().filter(|&&s| s).count() as f64 / seen.len() as f64,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Twin;

    fn small(samples: usize) -> BabbleConfig {
        BabbleConfig {
            samples,
            ..BabbleConfig::default()
        }
    }

    #[test]
    fn same_seed_same_bytes_other_seed_differs() {
        let bytes = |seed| {
            let ds = babble(&mut Twin::default(), &small(500), seed, |_| {}).unwrap();
            let mut buf = Vec::new();
            ds.write_to(&mut buf).unwrap();
            buf
        };
        assert_eq!(bytes(1), bytes(1));
        assert_ne!(bytes(1), bytes(2));
    }

    #[test]
    fn babbling_covers_the_z_range_and_stays_in_pressure_limits() {
        let mut twin = Twin::default();
        let mut seen = 0;
        let ds = babble(&mut twin, &small(3000), 5, |_| seen += 1).unwrap();
        assert_eq!((ds.len(), seen), (3000, 3000));
        assert!(ds.u.iter().flatten().all(|p| (0.0..=600.0).contains(p)));
        let c = coverage(&ds);
        assert!(c.max[2] - c.min[2] > 140.0, "{c:?}");
        assert!(
            c.min[0] < -150.0 && c.max[0] > 150.0 && c.min[1] < -150.0 && c.max[1] > 150.0,
            "{c:?}"
        );
        assert!(c.box_share > 0.1, "{c:?}");
        // Policy-like episodes from rest: low pressures on all six muscles are visited.
        let low = ds.u.iter().filter(|u| u.iter().all(|&p| p < 100.0)).count();
        assert!(
            low as f64 > 0.05 * ds.len() as f64,
            "{low} of {} rows below 100 kPa",
            ds.len()
        );
        // Rows are (t_k, u_k, x_k) with x_k measured before u_k acts: the first row is at rest.
        assert!((ds.x[0][2] - 830.0).abs() < 3.0);
        assert!((ds.t[1] - 0.1).abs() < 1e-12);
    }

    #[test]
    fn bad_config_is_rejected_with_the_field_name() {
        let err = babble(&mut Twin::default(), &small(0), 0, |_| {}).unwrap_err();
        assert!(err.to_string().contains("samples = 0"), "{err}");
        let bad = BabbleConfig {
            hold_min: 5,
            hold_max: 2,
            ..BabbleConfig::default()
        };
        assert!(bad.validate().unwrap_err().to_string().contains("hold_min"));
    }
}
