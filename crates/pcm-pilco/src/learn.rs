//! The PILCO loop on any [`Dynamics`], through the reach environment of `pcm-env`: random
//! rollouts, then repeatedly fit the GP model, optimise the policy on the model, run it on the
//! arm (the run is both the evaluation and new data).

use std::time::Instant;

use pcm_core::{Dynamics, Position, Pressures};
use pcm_env::{EnvConfig, ReachEnv, Task};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::error::PilcoError;
use crate::gp::{GpModel, SeArd};
use crate::opt;
use crate::policy::{self, LinearPolicy, AUG_DIM, CONTROL_DIM, INPUT_DIM, N_PARAMS, STATE_DIM};

/// PILCO settings (TOML/JSON; unknown keys rejected, missing ones default).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PilcoConfig {
    /// Episodes with random set-points (uniform in \[0, p_max\], a new one each step) before the
    /// first model is fitted.
    pub random_episodes: usize,
    /// Learned episodes: fit, optimise, run (each one is an evaluation of the current policy).
    pub episodes: usize,
    /// Width w of the saturating cost 1 − exp(−‖x − x*‖²/(2w²)), mm.
    pub cost_width_mm: f64,
    /// Scale s of the state z = (x − x*)/s, mm.
    pub state_scale_mm: f64,
    /// Standard deviation of the initial state distribution per axis, mm.
    pub init_std_mm: f64,
    /// Most training points the GP keeps (the newest).
    pub max_points: usize,
    /// L-BFGS iterations of each hyperparameter fit.
    pub gp_iters: u64,
    /// L-BFGS iterations of each policy optimisation.
    pub policy_iters: u64,
    /// Seed of the random rollouts, the initial policy and the arm's sensor noise.
    pub seed: u64,
    /// The environment: horizon H (the paper's 10) and Δu_max, which limits how fast the
    /// set-points reach the policy's pressures.
    pub env: EnvConfig,
}

impl Default for PilcoConfig {
    fn default() -> Self {
        Self {
            random_episodes: 2,
            episodes: 10,
            cost_width_mm: 50.0,
            state_scale_mm: 100.0,
            init_std_mm: 1.0,
            max_points: 200,
            gp_iters: 100,
            policy_iters: 80,
            seed: 0,
            env: EnvConfig::default(),
        }
    }
}

impl PilcoConfig {
    /// Check every field.
    pub fn validate(&self) -> Result<(), PilcoError> {
        let pos = |field: &'static str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(PilcoError::Config {
                    field,
                    value: v.to_string(),
                    expected: "a finite number > 0",
                })
            }
        };
        pos("cost_width_mm", self.cost_width_mm)?;
        pos("state_scale_mm", self.state_scale_mm)?;
        pos("init_std_mm", self.init_std_mm)?;
        if self.episodes == 0 {
            return Err(PilcoError::Config {
                field: "episodes",
                value: "0".into(),
                expected: "at least 1 learned episode",
            });
        }
        if self.random_episodes == 0 {
            return Err(PilcoError::Config {
                field: "random_episodes",
                value: "0".into(),
                expected: "at least 1 (the first model needs data)",
            });
        }
        if self.max_points < 2 * self.env.horizon {
            return Err(PilcoError::Config {
                field: "max_points",
                value: self.max_points.to_string(),
                expected: "at least two episodes' worth of transitions (2 H)",
            });
        }
        self.env.validate()?;
        Ok(())
    }
}

/// One learned episode: the policy run on the arm after the model fit and optimisation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    /// Learned episode number, 1-based.
    pub episode: usize,
    /// Arm steps so far, the random episodes included.
    pub interaction_steps: usize,
    /// Wall time since the start, s.
    pub wall_s: f64,
    /// Final error x_H − x*, mm.
    pub final_error_mm: Position,
    /// max_k |x_H − x*|_k, mm.
    pub max_abs_error_mm: f64,
    /// ‖x_H − x*‖, mm.
    pub euclidean_error_mm: f64,
    /// J(θ) predicted by the model for the policy that was run.
    pub predicted_cost: f64,
    /// Σ_t c(x_t) measured on the arm.
    pub measured_cost: f64,
    /// GP training points used.
    pub gp_points: usize,
    /// Cost evaluations of the policy optimisation.
    pub policy_evals: usize,
    /// Why the optimiser stopped early, if it did.
    pub optimizer_warning: Option<String>,
    /// Measured tip positions x_1..x_H of the episode, mm.
    pub positions: Vec<Position>,
    /// Set-points applied at steps 1..H, kPa.
    pub commands: Vec<Pressures>,
}

/// The outcome of [`learn`].
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PilcoSummary {
    /// Target x*, mm.
    pub target_mm: Position,
    /// The settings.
    pub config: PilcoConfig,
    /// One record per learned episode.
    pub curve: Vec<EpisodeRecord>,
    /// The final policy.
    pub policy: LinearPolicy,
    /// Final error of the last episode, mm.
    pub final_error_mm: Position,
    /// Its max abs error, mm.
    pub max_abs_error_mm: f64,
    /// Its Euclidean error, mm.
    pub euclidean_error_mm: f64,
    /// Total arm steps.
    pub interaction_steps: usize,
    /// Episodes on the arm (random + learned).
    pub episodes: usize,
    /// Wall time, s.
    pub wall_s: f64,
    /// Measured tip positions x_1..x_H of the last episode, mm.
    pub final_positions: Vec<Position>,
    /// Set-points of the last episode, kPa.
    pub final_commands: Vec<Pressures>,
}

/// One episode on the arm.
struct Episode {
    inputs: Vec<[f64; INPUT_DIM]>,
    targets: Vec<[f64; STATE_DIM]>,
    positions: Vec<Position>,
    commands: Vec<Pressures>,
    start: Position,
    start_v: [f64; CONTROL_DIM],
}

fn scaled(x: &Position, target: &Position, s: f64) -> [f64; STATE_DIM] {
    [
        (x[0] - target[0]) / s,
        (x[1] - target[1]) / s,
        (x[2] - target[2]) / s,
    ]
}

fn run_episode<D: Dynamics>(
    env: &mut ReachEnv<D>,
    cfg: &PilcoConfig,
    seed: u64,
    mut control: impl FnMut(&[f64; STATE_DIM]) -> [f64; CONTROL_DIM],
) -> Result<Episode, PilcoError> {
    let target = env.task().target;
    let p_max = env.dynamics().p_max();
    let du = cfg.env.delta_u_max_kpa;
    let s = cfg.state_scale_mm;
    let (_, info) = env.reset(Some(seed), None)?;
    let start = info.position;
    let mut z = scaled(&info.position, &target, s);
    let mut v_prev = [0.0; CONTROL_DIM];
    for (v, u) in v_prev.iter_mut().zip(&env.command()) {
        *v = u / p_max;
    }
    let start_v = v_prev;
    let mut ep = Episode {
        inputs: Vec::new(),
        targets: Vec::new(),
        positions: Vec::new(),
        commands: Vec::new(),
        start,
        start_v,
    };
    loop {
        let v = control(&z);
        let u = env.command();
        let action: Vec<f64> = (0..CONTROL_DIM)
            .map(|i| ((p_max * v[i] - u[i]) / du).clamp(-1.0, 1.0))
            .collect();
        let step = env.step(&action)?;
        let z2 = scaled(&step.info.position, &target, s);
        let mut inp = [0.0; INPUT_DIM];
        inp[..STATE_DIM].copy_from_slice(&z);
        inp[STATE_DIM..AUG_DIM].copy_from_slice(&v_prev);
        inp[AUG_DIM..].copy_from_slice(&v);
        v_prev = v;
        ep.inputs.push(inp);
        ep.targets.push([z2[0] - z[0], z2[1] - z[1], z2[2] - z[2]]);
        ep.positions.push(step.info.position);
        ep.commands.push(step.info.command_kpa);
        z = z2;
        if step.truncated {
            return Ok(ep);
        }
    }
}

fn saturating(x: &Position, target: &Position, w: f64) -> f64 {
    let d2: f64 = (0..3).map(|k| (x[k] - target[k]).powi(2)).sum();
    1.0 - (-d2 / (2.0 * w * w)).exp()
}

/// Run PILCO for `target` on `dynamics` with `cfg`; `on_episode` sees every learned episode.
///
/// The final figures are those of the last learned episode: the deterministic policy run on the
/// arm from rest, x_H − x* (SPEC §8).
pub fn learn<D: Dynamics>(
    dynamics: D,
    target: Position,
    cfg: &PilcoConfig,
    mut on_episode: impl FnMut(&EpisodeRecord),
) -> Result<PilcoSummary, PilcoError> {
    cfg.validate()?;
    let t0 = Instant::now();
    let mut env = ReachEnv::new(dynamics, cfg.env, Task::new(target))?;
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut inputs: Vec<[f64; INPUT_DIM]> = Vec::new();
    let mut targets: Vec<[f64; STATE_DIM]> = Vec::new();
    let mut steps = 0;
    let mut episode_seed = cfg.seed.wrapping_mul(1000);
    let mut start = [0.0; 3];
    let mut start_v = [0.0; CONTROL_DIM];
    for _ in 0..cfg.random_episodes {
        let ep = run_episode(&mut env, cfg, episode_seed, |_| {
            let mut v = [0.0; CONTROL_DIM];
            for x in &mut v {
                *x = rng.gen::<f64>();
            }
            v
        })?;
        episode_seed = episode_seed.wrapping_add(1);
        steps += ep.inputs.len();
        start = ep.start;
        start_v = ep.start_v;
        inputs.extend(ep.inputs);
        targets.extend(ep.targets);
    }
    // Initial policy: W small, b so that each set-point starts somewhere in (0, p_max).
    let mut theta: Vec<f64> = (0..N_PARAMS)
        .map(|k| {
            if k < CONTROL_DIM * STATE_DIM {
                0.1 * (rng.gen::<f64>() - 0.5)
            } else {
                (rng.gen::<f64>() - 0.5) * 2.0
            }
        })
        .collect();
    let s = cfg.state_scale_mm;
    let width = cfg.cost_width_mm / s;
    let sd = cfg.init_std_mm / s;
    let s0 = [sd * sd, 0.0, 0.0, 0.0, sd * sd, 0.0, 0.0, 0.0, sd * sd];
    let mut hyps: Option<Vec<SeArd>> = None;
    let mut curve = Vec::with_capacity(cfg.episodes);
    let mut last: Option<Episode> = None;
    for k in 1..=cfg.episodes {
        let n = inputs.len().min(cfg.max_points);
        let first = inputs.len() - n;
        let x: Vec<f64> = inputs[first..].iter().flatten().copied().collect();
        let ys: Vec<Vec<f64>> = (0..STATE_DIM)
            .map(|a| targets[first..].iter().map(|t| t[a]).collect())
            .collect();
        let model = GpModel::fit(x, n, INPUT_DIM, &ys, hyps.as_deref(), cfg.gp_iters)?;
        hyps = Some(model.outputs.iter().map(|o| o.hyp.clone()).collect());
        let m0 = scaled(&start, &target, s);
        let f = |th: &[f64]| {
            policy::cost_and_grad(&model, th, &m0, &s0, &start_v, cfg.env.horizon, width)
        };
        let min = opt::minimize(&f, theta.clone(), cfg.policy_iters)?;
        theta = min.x;
        let pol = LinearPolicy::new(theta.clone())?;
        let ep = run_episode(&mut env, cfg, episode_seed, |z| pol.control(z))?;
        episode_seed = episode_seed.wrapping_add(1);
        steps += ep.inputs.len();
        start = ep.start;
        start_v = ep.start_v;
        let xh = ep.positions.last().copied().unwrap_or(start);
        let err = [xh[0] - target[0], xh[1] - target[1], xh[2] - target[2]];
        let rec = EpisodeRecord {
            episode: k,
            interaction_steps: steps,
            wall_s: t0.elapsed().as_secs_f64(),
            final_error_mm: err,
            max_abs_error_mm: err.iter().fold(0.0, |m, e| f64::max(m, e.abs())),
            euclidean_error_mm: err.iter().map(|e| e * e).sum::<f64>().sqrt(),
            predicted_cost: min.value,
            measured_cost: ep
                .positions
                .iter()
                .map(|p| saturating(p, &target, cfg.cost_width_mm))
                .sum(),
            gp_points: n,
            policy_evals: min.evals,
            optimizer_warning: min.warning,
            positions: ep.positions.clone(),
            commands: ep.commands.clone(),
        };
        on_episode(&rec);
        curve.push(rec);
        inputs.extend(ep.inputs.iter().copied());
        targets.extend(ep.targets.iter().copied());
        last = Some(ep);
    }
    let (final_error_mm, max_abs_error_mm, euclidean_error_mm) = curve
        .last()
        .map_or(([f64::NAN; 3], f64::NAN, f64::NAN), |r| {
            (r.final_error_mm, r.max_abs_error_mm, r.euclidean_error_mm)
        });
    let (final_positions, final_commands) =
        last.map_or((Vec::new(), Vec::new()), |e| (e.positions, e.commands));
    Ok(PilcoSummary {
        target_mm: target,
        config: *cfg,
        curve,
        policy: LinearPolicy::new(theta)?,
        final_error_mm,
        max_abs_error_mm,
        euclidean_error_mm,
        interaction_steps: steps,
        episodes: cfg.random_episodes + cfg.episodes,
        wall_s: t0.elapsed().as_secs_f64(),
        final_positions,
        final_commands,
    })
}
