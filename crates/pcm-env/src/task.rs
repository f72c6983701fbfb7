//! Reaching tasks (a target position) and the task distribution p(T) of SPEC §6.

use pcm_core::Position;
use pcm_twin::babble::TASK_BOX_MM;
use pcm_twin::ik::{is_reachable, nearest_reachable, REACH_TOLERANCE_MM};
use pcm_twin::TwinConfig;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::EnvError;

/// A reaching task: drive the tip to the target x* (mm, base frame).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Task {
    /// Target position x* in mm.
    pub target: Position,
}

impl Task {
    /// A task with target `target` (mm).
    pub const fn new(target: Position) -> Self {
        Self { target }
    }
}

impl Task {
    /// Refuse a target the twin `twin` cannot reach statically (the static IK does not get
    /// within `tolerance_mm`, [`REACH_TOLERANCE_MM`] by default): an
    /// [`EnvError::Unreachable`] naming the nearest point the twin reaches and its distance, so a
    /// user can tell "unreachable" from "failed to learn". Every front end (the CLI's
    /// `--allow-unreachable`, Python's `allow_unreachable=True`) calls this unless told not to.
    pub fn check_reachable(&self, twin: &TwinConfig, tolerance_mm: f64) -> Result<(), EnvError> {
        if !self.target.iter().all(|v| v.is_finite()) {
            return Err(EnvError::NonFiniteTarget(self.target));
        }
        let sol = nearest_reachable(twin, &self.target, tolerance_mm);
        if sol.error_mm <= tolerance_mm {
            return Ok(());
        }
        Err(EnvError::Unreachable {
            target: self.target,
            nearest: sol.position,
            distance_mm: sol.error_mm,
            tolerance_mm,
        })
    }
}

/// The paper's new task 1: target (0, 80, 740) mm.
pub const PAPER_TASK_1: Task = Task::new([0.0, 80.0, 740.0]);

/// The paper's new task 2: target (22, −166, 736) mm.
pub const PAPER_TASK_2: Task = Task::new([22.0, -166.0, 736.0]);

/// The paper's hardware target (40, 80, 740) mm.
pub const HARDWARE_TASK: Task = Task::new([40.0, 80.0, 740.0]);

/// The task distribution p(T): targets uniform over an axis-aligned box, keeping only those the
/// twin reaches statically ([`pcm_twin::ik::is_reachable`] within `tolerance_mm`).
///
/// Defaults are the paper's ranges ([`TASK_BOX_MM`]): x ∈ [−200, 200], y ∈ [−200, 200], z ∈ [630, 830] mm,
/// tolerance 0.5 mm. Sampling is seeded and deterministic (the same seed gives the same tasks,
/// independent of the number of threads).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TaskDistribution {
    /// Range of x in mm, [low, high].
    pub x_mm: [f64; 2],
    /// Range of y in mm, [low, high].
    pub y_mm: [f64; 2],
    /// Range of z in mm, [low, high].
    pub z_mm: [f64; 2],
    /// A target counts as reachable when the static inverse kinematics gets within this (mm).
    pub tolerance_mm: f64,
    /// Give up after this many candidate draws per requested task.
    pub max_draws_per_task: usize,
}

impl Default for TaskDistribution {
    fn default() -> Self {
        Self {
            x_mm: TASK_BOX_MM[0],
            y_mm: TASK_BOX_MM[1],
            z_mm: TASK_BOX_MM[2],
            tolerance_mm: REACH_TOLERANCE_MM,
            max_draws_per_task: 1000,
        }
    }
}

impl TaskDistribution {
    /// Check the ranges (finite, low ≤ high), the tolerance (finite, > 0) and the draw budget (≥ 1).
    pub fn validate(&self) -> Result<(), EnvError> {
        for (field, r) in [
            ("x_mm", self.x_mm),
            ("y_mm", self.y_mm),
            ("z_mm", self.z_mm),
        ] {
            if !(r[0].is_finite() && r[1].is_finite() && r[0] <= r[1]) {
                return Err(EnvError::Config {
                    field,
                    value: format!("{r:?}"),
                    expected: "a finite range [low, high] in mm with low ≤ high",
                });
            }
        }
        if !(self.tolerance_mm.is_finite() && self.tolerance_mm > 0.0) {
            return Err(EnvError::Config {
                field: "tolerance_mm",
                value: self.tolerance_mm.to_string(),
                expected: "a finite distance > 0 mm",
            });
        }
        if self.max_draws_per_task == 0 {
            return Err(EnvError::Config {
                field: "max_draws_per_task",
                value: "0".into(),
                expected: "an integer ≥ 1",
            });
        }
        Ok(())
    }

    /// Whether `p` lies inside the box (bounds included).
    pub fn contains(&self, p: &Position) -> bool {
        [self.x_mm, self.y_mm, self.z_mm]
            .iter()
            .zip(p)
            .all(|(r, v)| (r[0]..=r[1]).contains(v))
    }

    /// One candidate target, uniform over the box (not checked for reachability).
    pub fn draw<R: Rng + ?Sized>(&self, rng: &mut R) -> Position {
        let mut u = |r: [f64; 2]| r[0] + (r[1] - r[0]) * rng.gen::<f64>();
        [u(self.x_mm), u(self.y_mm), u(self.z_mm)]
    }

    /// Whether the twin with configuration `twin` reaches `target` statically within the
    /// distribution's tolerance.
    pub fn is_reachable(&self, twin: &TwinConfig, target: &Position) -> bool {
        is_reachable(twin, target, self.tolerance_mm)
    }

    /// `n` reachable tasks for the twin `twin`, drawn with seed `seed`. Candidates are drawn in
    /// order from one ChaCha8 stream and tested in parallel in blocks; the accepted ones keep
    /// the draw order, so the result depends only on the seed.
    pub fn sample(&self, twin: &TwinConfig, n: usize, seed: u64) -> Result<Vec<Task>, EnvError> {
        self.sample_filtered(n, seed, |p| self.is_reachable(twin, p))
    }

    /// As [`TaskDistribution::sample`] with a caller's reachability test (for another model of
    /// the workspace, or none: `|_| true`).
    pub fn sample_filtered<F>(
        &self,
        n: usize,
        seed: u64,
        reachable: F,
    ) -> Result<Vec<Task>, EnvError>
    where
        F: Fn(&Position) -> bool + Sync,
    {
        self.validate()?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let budget = self.max_draws_per_task.saturating_mul(n.max(1));
        let mut tasks = Vec::with_capacity(n);
        let mut drawn = 0usize;
        let block_len = (2 * n).clamp(8, 256);
        while tasks.len() < n {
            if drawn >= budget {
                return Err(EnvError::NoReachableTask { attempts: drawn });
            }
            let block: Vec<Position> = (0..block_len.min(budget - drawn))
                .map(|_| self.draw(&mut rng))
                .collect();
            drawn += block.len();
            let ok: Vec<bool> = block.par_iter().map(&reachable).collect();
            tasks.extend(
                block
                    .iter()
                    .zip(ok)
                    .filter(|(_, ok)| *ok)
                    .map(|(p, _)| Task::new(*p))
                    .take(n - tasks.len()),
            );
        }
        Ok(tasks)
    }

    /// One reachable task drawn from a caller's random stream, tested with `reachable`
    /// (sequential; for streaming use inside a training loop).
    pub fn sample_one<R, F>(&self, rng: &mut R, mut reachable: F) -> Result<Task, EnvError>
    where
        R: Rng + ?Sized,
        F: FnMut(&Position) -> bool,
    {
        self.validate()?;
        for _ in 0..self.max_draws_per_task {
            let p = self.draw(rng);
            if reachable(&p) {
                return Ok(Task::new(p));
            }
        }
        Err(EnvError::NoReachableTask {
            attempts: self.max_draws_per_task,
        })
    }
}
