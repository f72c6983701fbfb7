//! The native cores of `pcm.ReachEnv` and `pcm.VecReachEnv`: the whole step runs here, Python
//! only wraps the result (see `python/pcm/env.py`).

use numpy::{PyArray1, PyArray2, PyArrayMethods};
use pcm_core::Pressures;
use pcm_env::{
    AnyArm, AnyBatch, Autoreset, EnvConfig, EnvError, ObsMode, ReachEnv, RewardKind, StepInfo,
    Task, TaskDistribution, VecEnv, VecStep, MAX_OBS_DIM, PAPER_TASK_1,
};
use pcm_twin::ik::REACH_TOLERANCE_MM;
use pcm_twin::TwinConfig;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};

use crate::backend::source;
use crate::convert::{array, config_json, env_err, read3, read6, read_floats};

/// The environment configuration from the keyword arguments of the Python constructors.
fn env_config(
    obs_mode: &str,
    horizon: usize,
    delta_u_max_kpa: f64,
    reward_scale_mm: f64,
    reward: &str,
) -> PyResult<EnvConfig> {
    let reward = match reward {
        "squared" => RewardKind::Squared,
        "distance" => RewardKind::Distance,
        other => {
            return Err(PyValueError::new_err(format!(
                "reward={other:?}: expected \"squared\" (the paper's) or \"distance\""
            )))
        }
    };
    let cfg = EnvConfig {
        horizon,
        delta_u_max_kpa,
        obs_mode: ObsMode::from_name(obs_mode).map_err(env_err)?,
        reward_scale_mm,
        reward,
    };
    cfg.validate().map_err(env_err)?;
    Ok(cfg)
}

/// A target the user gave (mm): refused with `ValueError` when the twin `workspace` does not
/// reach it statically (the message names the nearest reachable point and its distance),
/// unless `allow` (`allow_unreachable=True`).
fn user_task(target: [f64; 3], workspace: &TwinConfig, allow: bool) -> PyResult<Task> {
    let task = Task::new(target);
    if allow {
        return Ok(task);
    }
    match task.check_reachable(workspace, REACH_TOLERANCE_MM) {
        Ok(()) => Ok(task),
        Err(e @ EnvError::Unreachable { .. }) => Err(PyValueError::new_err(format!(
            "{e}; pass allow_unreachable=True to run anyway"
        ))),
        Err(e) => Err(env_err(e)),
    }
}

/// The task an environment starts with: `target` (mm, checked as [`user_task`]), else one drawn
/// from p(T) with `task_seed`, else the paper's task 1.
fn initial_task(
    target: Option<&Bound<'_, PyAny>>,
    task_seed: Option<u64>,
    dist: &TaskDistribution,
    workspace: &TwinConfig,
    allow_unreachable: bool,
) -> PyResult<Task> {
    match (target, task_seed) {
        (Some(_), Some(_)) => Err(PyValueError::new_err(
            "give either target or task_seed, not both",
        )),
        (Some(t), None) => user_task(read3(t, "target")?, workspace, allow_unreachable),
        (None, Some(seed)) => Ok(dist.sample(workspace, 1, seed).map_err(env_err)?[0]),
        (None, None) => Ok(PAPER_TASK_1),
    }
}

/// Seed of the task drawn for an episode when tasks are resampled (kept apart from the noise
/// seed of the same episode).
fn task_seed_of(episode_seed: u64) -> u64 {
    episode_seed ^ 0x7A53_C0DE_5EED_0001
}

/// The single-environment info dict: position, target, error (mm, float64 arrays), distance
/// (mm, float), pressures (commanded, kPa), t (steps taken).
fn info_dict<'py>(py: Python<'py>, info: &StepInfo) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item(pyo3::intern!(py, "position"), array(py, &info.position))?;
    d.set_item(pyo3::intern!(py, "target"), array(py, &info.target))?;
    d.set_item(pyo3::intern!(py, "distance"), info.distance_mm)?;
    d.set_item(pyo3::intern!(py, "error"), array(py, &info.error_mm))?;
    d.set_item(pyo3::intern!(py, "pressures"), array(py, &info.command_kpa))?;
    d.set_item(pyo3::intern!(py, "t"), info.t)?;
    Ok(d)
}

fn obs_array<'py>(py: Python<'py>, obs: &[f64]) -> Bound<'py, PyArray1<f32>> {
    let mut buf = [0f32; MAX_OBS_DIM];
    for (b, o) in buf.iter_mut().zip(obs) {
        *b = *o as f32;
    }
    PyArray1::from_slice(py, &buf[..obs.len()])
}

/// Native core of `pcm.ReachEnv` (one arm).
#[pyclass(module = "pcm._pcm")]
pub struct ReachCore {
    env: ReachEnv<AnyArm>,
    dist: TaskDistribution,
    workspace: TwinConfig,
    resample_task: bool,
    allow_unreachable: bool,
}

#[pymethods]
impl ReachCore {
    #[new]
    #[pyo3(signature = (dynamics = "twin", target = None, task_seed = None, obs_mode = "pressures",
        horizon = 10, delta_u_max_kpa = 100.0, reward_scale_mm = 100.0, twin_config = None,
        resample_task = false, reward = "squared", allow_unreachable = false))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        dynamics: &str,
        target: Option<&Bound<'_, PyAny>>,
        task_seed: Option<u64>,
        obs_mode: &str,
        horizon: usize,
        delta_u_max_kpa: f64,
        reward_scale_mm: f64,
        twin_config: Option<&Bound<'_, PyAny>>,
        resample_task: bool,
        reward: &str,
        allow_unreachable: bool,
    ) -> PyResult<Self> {
        let cfg = env_config(obs_mode, horizon, delta_u_max_kpa, reward_scale_mm, reward)?;
        let src = source(
            py,
            dynamics,
            config_json(twin_config, "twin_config")?.as_deref(),
        )?;
        let workspace = src.workspace().clone();
        let dist = TaskDistribution::default();
        let task = initial_task(target, task_seed, &dist, &workspace, allow_unreachable)?;
        let env = ReachEnv::new(src.arm().map_err(env_err)?, cfg, task).map_err(env_err)?;
        Ok(Self {
            env,
            dist,
            workspace,
            resample_task,
            allow_unreachable,
        })
    }

    /// Number of observation components.
    #[getter]
    fn obs_dim(&self) -> usize {
        self.env.obs_dim()
    }

    /// Upper bound of each observation component (lower bounds are its negation, except the
    /// pressures, whose lower bound is 0).
    #[getter]
    fn obs_high(&self) -> Vec<f64> {
        self.env.config().obs_mode.high()
    }

    /// Lower bound of each observation component.
    #[getter]
    fn obs_low(&self) -> Vec<f64> {
        self.env.config().obs_mode.low()
    }

    /// Episode length H.
    #[getter]
    fn horizon(&self) -> usize {
        self.env.config().horizon
    }

    /// Upper pressure limit p_max (kPa).
    #[getter]
    fn p_max(&self) -> f64 {
        use pcm_core::Dynamics;
        self.env.dynamics().p_max()
    }

    /// Control period dt (s).
    #[getter]
    fn dt(&self) -> f64 {
        use pcm_core::Dynamics;
        self.env.dynamics().dt()
    }

    /// Steps taken in the current episode.
    #[getter]
    fn t(&self) -> usize {
        self.env.t()
    }

    /// The seed of the current episode.
    #[getter]
    fn episode_seed(&self) -> u64 {
        self.env.episode_seed()
    }

    /// The current target x* (mm).
    #[getter]
    fn get_target<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        array(py, &self.env.task().target)
    }

    /// Set the target x* (mm).
    #[setter]
    fn set_target(&mut self, target: &Bound<'_, PyAny>) -> PyResult<()> {
        let t = user_task(
            read3(target, "target")?,
            &self.workspace,
            self.allow_unreachable,
        )?;
        self.env.set_task(t).map_err(env_err)
    }

    /// Start an episode; returns (obs, info).
    #[pyo3(signature = (seed = None, initial_pressures = None, target = None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seed: Option<u64>,
        initial_pressures: Option<&Bound<'py, PyAny>>,
        target: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyTuple>> {
        let initial: Option<Pressures> = initial_pressures
            .map(|p| read6(p, "initial_pressures"))
            .transpose()?;
        if let Some(t) = target {
            let t = user_task(read3(t, "target")?, &self.workspace, self.allow_unreachable)?;
            self.env.set_task(t).map_err(env_err)?;
        }
        self.env.reset(seed, initial.as_ref()).map_err(env_err)?;
        if self.resample_task && target.is_none() {
            let seed = task_seed_of(self.env.episode_seed());
            let task = self
                .dist
                .sample(&self.workspace, 1, seed)
                .map_err(env_err)?[0];
            self.env.set_task(task).map_err(env_err)?;
        }
        let obs = obs_array(py, &self.env.observation());
        let info = info_dict(py, &self.env.info())?;
        PyTuple::new(py, [obs.into_any(), info.into_any()])
    }

    /// One step; returns (obs, reward, terminated, truncated, info).
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        action: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyTuple>> {
        let a = read6(action, "action")?;
        let s = self.env.step(&a).map_err(env_err)?;
        let obs = obs_array(py, &s.obs);
        let info = info_dict(py, &s.info)?;
        (obs, s.reward, s.terminated, s.truncated, info).into_pyobject(py)
    }
}

fn parse_autoreset(name: &str) -> PyResult<Autoreset> {
    match name {
        "NextStep" | "next_step" => Ok(Autoreset::NextStep),
        "SameStep" | "same_step" => Ok(Autoreset::SameStep),
        "Disabled" | "disabled" => Ok(Autoreset::Disabled),
        other => Err(PyValueError::new_err(format!(
            "autoreset_mode = {other:?}: expected \"NextStep\", \"SameStep\" or \"Disabled\""
        ))),
    }
}

/// Native core of `pcm.VecReachEnv` (B arms, one batched step, GIL released while it runs).
#[pyclass(module = "pcm._pcm")]
pub struct VecCore {
    env: VecEnv<AnyBatch>,
    out: VecStep,
    actions: Vec<f64>,
    workspace: TwinConfig,
    allow_unreachable: bool,
}

/// A fresh (B, d) float32 array of the observations `obs` (B × d, row-major): converted in one
/// pass into the vector the array takes over (no zero fill, no second copy).
fn obs_f32<'py>(
    py: Python<'py>,
    obs: &[f64],
    n: usize,
    d: usize,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    PyArray1::from_vec(py, obs.iter().map(|v| *v as f32).collect()).reshape([n, d])
}

/// The vector info dict in Gymnasium's layout: per key one array over the arms (position,
/// target, error (B, 3) mm; distance (B,) mm; pressures (B, 6) kPa; t (B,)) and a boolean
/// `_key` mask. Rows of arms outside `mask` are zero and their mask entries false.
fn vector_info<'py>(
    py: Python<'py>,
    infos: &[StepInfo],
    mask: Option<&[bool]>,
) -> PyResult<Bound<'py, PyDict>> {
    let n = infos.len();
    let mut pos = vec![0.0; 3 * n];
    let mut tgt = vec![0.0; 3 * n];
    let mut err = vec![0.0; 3 * n];
    let mut cmd = vec![0.0; 6 * n];
    let mut dist = vec![0.0; n];
    let mut t = vec![0i64; n];
    for (b, i) in infos.iter().enumerate() {
        if mask.is_some_and(|m| !m[b]) {
            continue;
        }
        pos[3 * b..3 * b + 3].copy_from_slice(&i.position);
        tgt[3 * b..3 * b + 3].copy_from_slice(&i.target);
        err[3 * b..3 * b + 3].copy_from_slice(&i.error_mm);
        cmd[6 * b..6 * b + 6].copy_from_slice(&i.command_kpa);
        dist[b] = i.distance_mm;
        t[b] = i.t as i64;
    }
    let all = vec![true; if mask.is_none() { n } else { 0 }];
    let m = mask.unwrap_or(&all);
    let d = PyDict::new(py);
    let put = |key: &str, value: Bound<'py, PyAny>| -> PyResult<()> {
        d.set_item(key, value)?;
        d.set_item(format!("_{key}"), PyArray1::from_slice(py, m))
    };
    put(
        "position",
        PyArray1::from_vec(py, pos).reshape([n, 3])?.into_any(),
    )?;
    put(
        "target",
        PyArray1::from_vec(py, tgt).reshape([n, 3])?.into_any(),
    )?;
    put("distance", PyArray1::from_vec(py, dist).into_any())?;
    put(
        "error",
        PyArray1::from_vec(py, err).reshape([n, 3])?.into_any(),
    )?;
    put(
        "pressures",
        PyArray1::from_vec(py, cmd).reshape([n, 6])?.into_any(),
    )?;
    put("t", PyArray1::from_vec(py, t).into_any())?;
    Ok(d)
}

#[pymethods]
impl VecCore {
    #[new]
    #[pyo3(signature = (num_envs, dynamics = "twin", targets = None, task_seed = None,
        obs_mode = "pressures", horizon = 10, delta_u_max_kpa = 100.0, reward_scale_mm = 100.0,
        twin_config = None, autoreset_mode = "NextStep", reward = "squared",
        allow_unreachable = false))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        num_envs: usize,
        dynamics: &str,
        targets: Option<&Bound<'_, PyAny>>,
        task_seed: Option<u64>,
        obs_mode: &str,
        horizon: usize,
        delta_u_max_kpa: f64,
        reward_scale_mm: f64,
        twin_config: Option<&Bound<'_, PyAny>>,
        autoreset_mode: &str,
        reward: &str,
        allow_unreachable: bool,
    ) -> PyResult<Self> {
        if num_envs == 0 {
            return Err(PyValueError::new_err("num_envs must be ≥ 1"));
        }
        let cfg = env_config(obs_mode, horizon, delta_u_max_kpa, reward_scale_mm, reward)?;
        let mode = parse_autoreset(autoreset_mode)?;
        let src = source(
            py,
            dynamics,
            config_json(twin_config, "twin_config")?.as_deref(),
        )?;
        let workspace = src.workspace().clone();
        let tasks = vec_tasks(targets, task_seed, num_envs, &workspace, allow_unreachable)?;
        let mut env =
            VecEnv::new(src.batch(num_envs).map_err(env_err)?, cfg, &tasks).map_err(env_err)?;
        env.set_autoreset(mode);
        let out = env.output();
        Ok(Self {
            out,
            actions: vec![0.0; num_envs * 6],
            env,
            workspace,
            allow_unreachable,
        })
    }

    /// Number of arms B.
    #[getter]
    fn num_envs(&self) -> usize {
        self.env.len()
    }

    /// Number of observation components per arm.
    #[getter]
    fn obs_dim(&self) -> usize {
        self.env.obs_dim()
    }

    /// Lower bound of each observation component.
    #[getter]
    fn obs_low(&self) -> Vec<f64> {
        self.env.config().obs_mode.low()
    }

    /// Upper bound of each observation component.
    #[getter]
    fn obs_high(&self) -> Vec<f64> {
        self.env.config().obs_mode.high()
    }

    /// Episode length H.
    #[getter]
    fn horizon(&self) -> usize {
        self.env.config().horizon
    }

    /// The autoreset mode's Gymnasium name ("NextStep", "SameStep", "Disabled").
    #[getter]
    fn autoreset_mode(&self) -> &'static str {
        match self.env.autoreset() {
            Autoreset::NextStep => "NextStep",
            Autoreset::SameStep => "SameStep",
            Autoreset::Disabled => "Disabled",
        }
    }

    /// The targets of all arms, (B, 3) in mm.
    #[getter]
    fn get_targets<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let flat: Vec<f64> = self.env.targets().as_flattened().to_vec();
        PyArray1::from_vec(py, flat).reshape([self.env.len(), 3])
    }

    /// Set the targets of all arms from a (B, 3) array (or one (3,) target for all).
    #[setter]
    fn set_targets(&mut self, targets: &Bound<'_, PyAny>) -> PyResult<()> {
        let tasks = read_targets(
            targets,
            self.env.len(),
            &self.workspace,
            self.allow_unreachable,
        )?;
        self.env.set_tasks(&tasks).map_err(env_err)
    }

    /// Reset the arms selected by `mask` (all when `None`); `seeds[b]` is arm b's seed or None
    /// (next of its stream). Returns (obs (B, d) float32, vector info dict).
    #[pyo3(signature = (seeds, mask = None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seeds: Vec<Option<u64>>,
        mask: Option<Vec<bool>>,
    ) -> PyResult<Bound<'py, PyTuple>> {
        let n = self.env.len();
        if seeds.len() != n {
            return Err(PyValueError::new_err(format!(
                "seeds must have length num_envs = {n}, got {}",
                seeds.len()
            )));
        }
        if let Some(m) = &mask {
            if m.len() != n {
                return Err(PyValueError::new_err(format!(
                    "reset_mask must have shape ({n},), got length {}",
                    m.len()
                )));
            }
        }
        let env = &mut self.env;
        let infos = py
            .detach(|| -> Result<Vec<StepInfo>, pcm_env::EnvError> {
                let mut infos = Vec::with_capacity(n);
                for (b, seed) in seeds.iter().enumerate() {
                    if mask.as_ref().is_none_or(|m| m[b]) {
                        env.reset_arm(b, *seed, None)?;
                    }
                    infos.push(env.info(b)?);
                }
                Ok(infos)
            })
            .map_err(env_err)?;
        let d = self.env.obs_dim();
        let mut obs = vec![0.0; n * d];
        for b in 0..n {
            let o = self.env.observation(b).map_err(env_err)?;
            obs[b * d..(b + 1) * d].copy_from_slice(&o);
        }
        let obs = obs_f32(py, &obs, n, d)?;
        let info = vector_info(py, &infos, mask.as_deref())?;
        PyTuple::new(py, [obs.into_any(), info.into_any()])
    }

    /// Step all arms with actions (B, 6). Returns (obs, rewards, terminated, truncated, vector
    /// info dict, autoreset mask, final obs or None, final info dict or None).
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyTuple>> {
        let n = self.env.len();
        read_floats(actions, "actions", &[n, 6], &mut self.actions)?;
        let VecCore {
            env, out, actions, ..
        } = self;
        py.detach(|| env.step(actions, out)).map_err(env_err)?;
        let out = &self.out;
        let d = self.env.obs_dim();
        let obs = obs_f32(py, &out.obs, n, d)?;
        let rewards = PyArray1::from_slice(py, &out.rewards);
        let terminated = PyArray1::from_slice(py, &out.terminated);
        let truncated = PyArray1::from_slice(py, &out.truncated);
        let info = vector_info(py, &out.info, None)?;
        let autoreset = PyArray1::from_slice(py, &out.autoreset);
        let (final_obs, final_info) =
            if out.autoreset.iter().any(|a| *a) && self.env.autoreset() == Autoreset::SameStep {
                (
                    obs_f32(py, &out.final_obs, n, d)?.into_any(),
                    vector_info(py, &out.final_info, Some(&out.autoreset))?.into_any(),
                )
            } else {
                (py.None().into_bound(py), py.None().into_bound(py))
            };
        PyTuple::new(
            py,
            [
                obs.into_any(),
                rewards.into_any(),
                terminated.into_any(),
                truncated.into_any(),
                info.into_any(),
                autoreset.into_any(),
                final_obs,
                final_info,
            ],
        )
    }
}

/// Targets of a vectorised environment: a (B, 3) array or one (3,) target for all, each checked
/// as [`user_task`] (a repeated target once).
fn read_targets(
    targets: &Bound<'_, PyAny>,
    n: usize,
    workspace: &TwinConfig,
    allow_unreachable: bool,
) -> PyResult<Vec<Task>> {
    let mut one = [0.0; 3];
    if read_floats(targets, "targets", &[3], &mut one).is_ok() {
        return Ok(vec![user_task(one, workspace, allow_unreachable)?; n]);
    }
    let mut flat = vec![0.0; n * 3];
    read_floats(targets, "targets", &[n, 3], &mut flat)?;
    let mut tasks: Vec<Task> = Vec::with_capacity(n);
    for (b, c) in flat.chunks_exact(3).enumerate() {
        let t = [c[0], c[1], c[2]];
        match tasks.iter().find(|k| k.target == t) {
            Some(k) => tasks.push(*k),
            None => tasks.push(user_task(t, workspace, allow_unreachable).map_err(|e| {
                PyValueError::new_err(format!("targets[{b}]: {}", e.value(targets.py())))
            })?),
        }
    }
    Ok(tasks)
}

fn vec_tasks(
    targets: Option<&Bound<'_, PyAny>>,
    task_seed: Option<u64>,
    n: usize,
    workspace: &TwinConfig,
    allow_unreachable: bool,
) -> PyResult<Vec<Task>> {
    match (targets, task_seed) {
        (Some(_), Some(_)) => Err(PyValueError::new_err(
            "give either targets or task_seed, not both",
        )),
        (Some(t), None) => read_targets(t, n, workspace, allow_unreachable),
        (None, Some(seed)) => TaskDistribution::default()
            .sample(workspace, n, seed)
            .map_err(env_err),
        (None, None) => Ok(vec![PAPER_TASK_1; n]),
    }
}
