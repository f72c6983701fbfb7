//! The pipeline from Python over the functions the CLI calls: motor babbling
//! ([`pcm_twin::babble::babble`]), surrogate training ([`pcm_surrogate::train`]), MAML
//! meta-training ([`pcm_maml::run_training`]), adaptation ([`pcm_maml::adapt()`]) and the
//! mean-action evaluation ([`pcm_maml::adapt::evaluate`]).
//!
//! These are the native halves of `pcm.babble`, `pcm.Surrogate.train`, `pcm.meta_train`,
//! `pcm.adapt` and `pcm.evaluate` (python/pcm/pipeline.py merges the configurations). Every
//! long call runs through [`crate::run::run`]: the GIL released, Ctrl-C honoured within
//! [`crate::run::GRACE`], progress handed to the Python callback.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use numpy::{PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2};
use pcm_data::Dataset;
use pcm_env::{DynamicsSource, EnvConfig, Task, VecEnv};
use pcm_maml::checkpoint::{PolicyMeta, WEIGHTS_FILE};
use pcm_maml::{AdaptConfig, GaussianMlp, IterationMetrics, MamlConfig, MamlError, Trainer};
use pcm_surrogate::{EpochReport, Surrogate};
use pcm_twin::babble::{self, BabbleConfig};
use pcm_twin::TwinConfig;
use pyo3::exceptions::{PyFileExistsError, PyOSError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyBool;

use crate::backend::resolve;
use crate::config::{parse_json, BabbleFile, TrainFile};
use crate::convert::{env_err, read3};
use crate::policy::{maml_err, PyPolicy};
use crate::run::{run, Interruptible};
use crate::surrogate::{surrogate_err, PySurrogate};

fn json_value<'py>(py: Python<'py>, text: &str) -> PyResult<Bound<'py, PyAny>> {
    py.import("json")?.call_method1("loads", (text,))
}

fn to_json<T: serde::Serialize>(v: &T) -> PyResult<String> {
    serde_json::to_string(v).map_err(|e| PyValueError::new_err(e.to_string()))
}

/// Call the progress callback (if any) with `args`; only a returned `False` asks for a stop.
fn call_progress<'py>(
    py: Python<'py>,
    cb: &Option<Py<PyAny>>,
    args: impl pyo3::call::PyCallArgs<'py>,
) -> PyResult<bool> {
    let Some(f) = cb else { return Ok(true) };
    let r = f.bind(py).call1(args)?;
    Ok(match r.cast::<PyBool>() {
        Ok(b) => b.is_true(),
        Err(_) => true,
    })
}

fn progress_arg(progress: Option<Bound<'_, PyAny>>) -> PyResult<Option<Py<PyAny>>> {
    match progress {
        None => Ok(None),
        Some(p) if p.is_none() => Ok(None),
        Some(p) if p.is_callable() => Ok(Some(p.unbind())),
        Some(p) => Err(pyo3::exceptions::PyTypeError::new_err(format!(
            "progress must be a callable or None, got {}",
            p.get_type()
                .name()
                .map_or_else(|_| "an unknown type".to_string(), |n| n.to_string())
        ))),
    }
}

/// A dataset's columns as NumPy arrays: t (N,), u (N, 6) kPa, x (N, 3) mm.
type Columns<'py> = (
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray2<f64>>,
);

/// The columns and a metadata record (JSON), as the dataset functions return them.
type DatasetOut<'py> = (
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray2<f64>>,
    String,
);

fn columns<'py>(py: Python<'py>, ds: &Dataset) -> PyResult<Columns<'py>> {
    let n = ds.len();
    let t = PyArray1::from_slice(py, &ds.t);
    let u = PyArray1::from_vec(py, ds.u.iter().flatten().copied().collect()).reshape([n, 6])?;
    let x = PyArray1::from_vec(py, ds.x.iter().flatten().copied().collect()).reshape([n, 3])?;
    Ok((t, u, x))
}

/// A [`Dataset`] from float64 columns, checked: matching lengths, finite values, t increasing.
fn dataset(
    t: PyReadonlyArray1<'_, f64>,
    u: PyReadonlyArray2<'_, f64>,
    x: PyReadonlyArray2<'_, f64>,
) -> PyResult<Dataset> {
    let (t, u, x) = (t.as_array(), u.as_array(), x.as_array());
    let n = t.len();
    if u.shape() != [n, 6] || x.shape() != [n, 3] {
        return Err(PyValueError::new_err(format!(
            "dataset: t has {n} rows, so u must have shape ({n}, 6) and x ({n}, 3); got u {:?}, x {:?}",
            u.shape(),
            x.shape()
        )));
    }
    let mut ds = Dataset::default();
    for i in 0..n {
        let s = pcm_data::Sample {
            t: t[i],
            u: std::array::from_fn(|k| u[[i, k]]),
            x: std::array::from_fn(|k| x[[i, k]]),
        };
        if !(s.t.is_finite() && s.u.iter().chain(&s.x).all(|v| v.is_finite())) {
            return Err(PyValueError::new_err(format!(
                "dataset: row {i} holds NaN or infinite values"
            )));
        }
        if i > 0 && s.t <= ds.t[i - 1] {
            return Err(PyValueError::new_err(format!(
                "dataset: t must increase, but row {i} has t = {} after {}",
                s.t,
                ds.t[i - 1]
            )));
        }
        ds.push(s);
    }
    Ok(ds)
}

/// Motor babbling (SPEC §4) as `pcm babble` does it: returns the columns and a metadata record
/// (JSON: seed, samples, dt_s, dynamics, config, coverage). `dynamics = None` babbles on the
/// config's `twin`; otherwise on the given dynamics (the config's `twin` must then be default).
/// `progress(done, total)` is called every 1000 samples.
#[pyfunction]
#[pyo3(signature = (dynamics, config_json, progress = None))]
pub fn _babble<'py>(
    py: Python<'py>,
    dynamics: Option<&Bound<'py, PyAny>>,
    config_json: Option<&str>,
    progress: Option<Bound<'py, PyAny>>,
) -> PyResult<DatasetOut<'py>> {
    let progress = progress_arg(progress)?;
    let file: BabbleFile = parse_json(config_json, "babble config")?;
    let cfgerr = |e: String| PyValueError::new_err(format!("babble config: {e}"));
    file.babble.validate().map_err(|e| cfgerr(e.to_string()))?;
    let src = match dynamics.filter(|d| !d.is_none()) {
        None => {
            file.twin.validate().map_err(|e| cfgerr(e.to_string()))?;
            DynamicsSource::Twin(file.twin.clone())
        }
        Some(d) => {
            if file.twin != TwinConfig::default() {
                return Err(PyValueError::new_err(
                    "babble: both dynamics and the config's twin describe the plant: give one",
                ));
            }
            resolve(py, d, None)?
        }
    };
    let interrupt = Arc::new(AtomicBool::new(false));
    let mut arm = Interruptible::new(src.arm().map_err(env_err)?, interrupt.clone());
    let cfg: BabbleConfig = file.babble.clone();
    let seed = file.seed;
    let total = cfg.samples;
    let ds = run(
        py,
        interrupt,
        move |rep| {
            let mut n = 0usize;
            babble::babble(&mut arm, &cfg, seed, |_| {
                n += 1;
                if n.is_multiple_of(1000) || n == total {
                    rep.report(n);
                }
            })
            .map(|ds| (ds, pcm_core::Dynamics::dt(&arm)))
        },
        |py, n| call_progress(py, &progress, (n, total)),
    )?;
    let (ds, dt) = ds.map_err(|e| PyValueError::new_err(format!("babble: {e}")))?;
    let meta = serde_json::json!({
        "seed": seed,
        "samples": ds.len(),
        "dt_s": dt,
        "dynamics": src.describe(),
        "config": file,
        "coverage": babble::coverage(&ds),
    });
    let (t, u, x) = columns(py, &ds)?;
    Ok((t, u, x, to_json(&meta)?))
}

/// Read a dataset file as `pcm train-dynamics --data` does: a babbling run's MCAP log (by
/// extension or magic bytes, through `pcm_data::mcap`) or a CSV. Returns the columns and a
/// metadata record (JSON: path, format, and for a log its summary and notices).
#[pyfunction]
pub fn _read_dataset<'py>(py: Python<'py>, path: PathBuf) -> PyResult<DatasetOut<'py>> {
    if !path.is_file() {
        return Err(pyo3::exceptions::PyFileNotFoundError::new_err(format!(
            "{}: no such dataset file",
            path.display()
        )));
    }
    let mcap = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("mcap"))
        || pcm_data::mcap::is_mcap(&path);
    let (ds, meta) = py.detach(|| -> PyResult<_> {
        if mcap {
            let options =
                pcm_data::mcap::McapOptions::default().with_min_rows(pcm_surrogate::MIN_ROWS);
            let read = pcm_data::mcap::read(&path, &options)
                .map_err(|e| PyValueError::new_err(e.to_string()))?;
            let meta = serde_json::json!({
                "path": path.display().to_string(),
                "format": "mcap",
                "summary": read.summary(),
                "notices": read.notices(),
            });
            Ok((read.dataset, meta))
        } else {
            let ds = Dataset::read_csv(&path).map_err(|e| PyValueError::new_err(e.to_string()))?;
            let meta = serde_json::json!({ "path": path.display().to_string(), "format": "csv" });
            Ok((ds, meta))
        }
    })?;
    let (t, u, x) = columns(py, &ds)?;
    Ok((t, u, x, to_json(&meta)?))
}

/// Write the columns as the CSV of `pcm babble` (`t,u11,…,z`), atomically.
#[pyfunction]
pub fn _write_csv(
    py: Python<'_>,
    t: PyReadonlyArray1<'_, f64>,
    u: PyReadonlyArray2<'_, f64>,
    x: PyReadonlyArray2<'_, f64>,
    path: PathBuf,
) -> PyResult<()> {
    let ds = dataset(t, u, x)?;
    py.detach(|| ds.write_csv(&path))
        .map_err(|e| PyOSError::new_err(format!("{}: {e}", path.display())))
}

/// Train the LSTM surrogate on the columns with the `train-dynamics` configuration (JSON of
/// [`TrainFile`]); `progress(epoch_report)` after every epoch (returning `False` stops after
/// that epoch, keeping the model so far).
#[pyfunction]
#[pyo3(signature = (t, u, x, config_json, progress = None))]
pub fn _train_surrogate(
    py: Python<'_>,
    t: PyReadonlyArray1<'_, f64>,
    u: PyReadonlyArray2<'_, f64>,
    x: PyReadonlyArray2<'_, f64>,
    config_json: Option<&str>,
    progress: Option<Bound<'_, PyAny>>,
) -> PyResult<PySurrogate> {
    let progress = progress_arg(progress)?;
    let file: TrainFile = parse_json(config_json, "train-dynamics config")?;
    let cfg = file.resolve()?;
    let ds = dataset(t, u, x)?;
    let out = run(
        py,
        Arc::new(AtomicBool::new(false)),
        move |rep| pcm_surrogate::train(&ds, &cfg, |r| rep.report(r.clone())),
        |py, r: EpochReport| {
            let d = json_value(py, &to_json(&r)?)?;
            call_progress(py, &progress, (d,))
        },
    )?;
    let outcome = out.map_err(surrogate_err)?;
    Ok(PySurrogate {
        arm: Surrogate::new(outcome.model),
    })
}

/// What a meta-training run hands back: the policy, its metadata, every iteration's metrics
/// and the log it wrote.
type MetaOut = (GaussianMlp<f32>, PolicyMeta, Vec<IterationMetrics>, PathBuf);

/// MAML meta-training as `pcm meta-train` runs it: `out` gets the checkpoint
/// (`policy.safetensors` + `policy.json`, every `checkpoint_every` iterations and at the end)
/// and the log `train-NNNNN.mcap`. `resume` continues the checkpoint in `out` (its
/// configuration; `iterations` may raise the total). Returns (policy, metrics JSON list, log
/// path). `progress(metrics)` after every iteration; returning `False` stops after it (with a
/// checkpoint).
#[pyfunction]
#[pyo3(signature = (dynamics, twin_config_json, out, config_json, resume, iterations, progress = None))]
#[allow(clippy::too_many_arguments)]
pub fn _meta_train(
    py: Python<'_>,
    dynamics: &Bound<'_, PyAny>,
    twin_config_json: Option<&str>,
    out: PathBuf,
    config_json: Option<&str>,
    resume: bool,
    iterations: Option<usize>,
    progress: Option<Bound<'_, PyAny>>,
) -> PyResult<(PyPolicy, String, String)> {
    let progress = progress_arg(progress)?;
    let src = resolve(py, dynamics, twin_config_json)?;
    let cfg: MamlConfig = parse_json(config_json, "meta-train config")?;
    if resume {
        if config_json.is_some() {
            return Err(PyValueError::new_err(
                "resume=True continues with the checkpoint's configuration: give no other \
                 configuration (only iterations)",
            ));
        }
    } else {
        cfg.validate().map_err(maml_err)?;
        if out.join(WEIGHTS_FILE).exists() {
            return Err(PyFileExistsError::new_err(format!(
                "{} already holds a checkpoint: pass resume=True to continue it, or choose another out",
                out.display()
            )));
        }
    }
    if out.is_file() {
        return Err(PyValueError::new_err(format!(
            "out = {}: is a file; expected a directory",
            out.display()
        )));
    }
    let interrupt = Arc::new(AtomicBool::new(false));
    let flag = interrupt.clone();
    let describe = src.describe();
    let work =
        move |rep: crate::run::Reporter<IterationMetrics, PyResult<MetaOut>>| -> PyResult<MetaOut> {
            let make = |n: usize| -> Result<_, MamlError> {
                Ok(Interruptible::new(src.batch(n)?, flag.clone()))
            };
            let ws = src.workspace().clone();
            let mut trainer = if resume {
                Trainer::resume(&out, iterations, ws, make).map_err(maml_err)?
            } else {
                std::fs::create_dir_all(&out).map_err(|e| {
                    PyOSError::new_err(format!("cannot create {}: {e}", out.display()))
                })?;
                Trainer::new(cfg, ws, make).map_err(maml_err)?
            };
            let start = trainer.iteration();
            let log_path = out.join(format!("train-{start:05}.mcap"));
            let opts = pcm_log::LoggerOptions::default()
                .with_metadata("command", "meta-train")
                .with_metadata("via", "python")
                .with_metadata("dynamics", describe)
                .with_metadata("seed", trainer.config().seed.to_string())
                .with_metadata(
                    "config",
                    serde_json::to_string(trainer.config()).unwrap_or_default(),
                );
            let mut log = pcm_log::Logger::create(&log_path, opts).map_err(|e| {
                PyOSError::new_err(format!("cannot create {}: {e}", log_path.display()))
            })?;
            let stop = AtomicBool::new(false);
            let mut metrics = Vec::new();
            let r = pcm_maml::run_training(&mut trainer, &out, Some(&mut log), Some(&stop), |m| {
                metrics.push(m.clone());
                if !rep.report(m.clone()) {
                    stop.store(true, Ordering::Relaxed);
                }
            });
            let fin = log.finish();
            r.map_err(maml_err)?;
            fin.map_err(|e| PyOSError::new_err(format!("{}: {e}", log_path.display())))?;
            let meta = trainer.meta().map_err(maml_err)?;
            Ok((trainer.policy().clone(), meta, metrics, log_path))
        };
    let (pol, meta, metrics, log_path) = run(py, interrupt, work, |py, m: IterationMetrics| {
        let d = json_value(py, &to_json(&m)?)?;
        call_progress(py, &progress, (d,))
    })??;
    Ok((
        PyPolicy::from_parts(pol, meta),
        to_json(&metrics)?,
        log_path.display().to_string(),
    ))
}

/// The environment a policy was trained for (its metadata's `config.env`; the default without).
fn policy_env(meta: Option<&PolicyMeta>) -> PyResult<EnvConfig> {
    meta.and_then(|m| m.config.get("env").cloned())
        .map(serde_json::from_value::<EnvConfig>)
        .transpose()
        .map_err(|e| {
            PyValueError::new_err(format!(
                "policy metadata: environment configuration (config.env): {e}"
            ))
        })
        .map(Option::unwrap_or_default)
}

/// Refuse a target the workspace twin does not reach statically, unless `allow` (as the CLI's
/// `--allow-unreachable`).
fn check_target(py: Python<'_>, target: [f64; 3], ws: &TwinConfig, allow: bool) -> PyResult<()> {
    let task = Task::new(target);
    match py.detach(|| task.check_reachable(ws, pcm_twin::ik::REACH_TOLERANCE_MM)) {
        Ok(()) => Ok(()),
        Err(pcm_env::EnvError::Unreachable { .. }) if allow => Ok(()),
        Err(e @ pcm_env::EnvError::Unreachable { .. }) => Err(PyValueError::new_err(format!(
            "{e} (allow_unreachable=True runs it anyway)"
        ))),
        Err(e) => Err(env_err(e)),
    }
}

/// Adaptation as `pcm adapt` runs it ([`pcm_maml::adapt()`] over a `VecEnv` of `trajectories`
/// arms and a one-arm evaluation env), from `policy` (a `pcm.Policy`, left unchanged) or
/// `"random"` (the CLI's random initialisation, seeded by the config's seed). With
/// `alpha_from_policy`, the SGD step α is the policy's meta-training inner step (the CLI's rule
/// without a config file). Returns (adapted policy, summary JSON, the configuration used as
/// JSON). `progress(record)` after every update.
#[pyfunction]
#[pyo3(signature = (policy, dynamics, twin_config_json, target, config_json, alpha_from_policy, allow_unreachable, progress = None))]
#[allow(clippy::too_many_arguments)]
pub fn _adapt(
    py: Python<'_>,
    policy: &Bound<'_, PyAny>,
    dynamics: &Bound<'_, PyAny>,
    twin_config_json: Option<&str>,
    target: &Bound<'_, PyAny>,
    config_json: Option<&str>,
    alpha_from_policy: bool,
    allow_unreachable: bool,
    progress: Option<Bound<'_, PyAny>>,
) -> PyResult<(PyPolicy, String, String)> {
    let progress = progress_arg(progress)?;
    let target = read3(target, "target")?;
    if !target.iter().all(|v| v.is_finite()) {
        return Err(PyValueError::new_err(format!(
            "target = {target:?}: expected three finite numbers (mm)"
        )));
    }
    let mut cfg: AdaptConfig = parse_json(config_json, "adapt config")?;
    cfg.validate().map_err(maml_err)?;
    let (pol, meta, init) = init_policy(policy, cfg.seed)?;
    if alpha_from_policy {
        if let Some(a) = meta
            .as_ref()
            .and_then(|m| m.config.get("alpha"))
            .and_then(|a| a.as_f64())
        {
            cfg.alpha = a;
        }
    }
    let env_cfg = policy_env(meta.as_ref())?;
    let src = resolve(py, dynamics, twin_config_json)?;
    check_target(py, target, src.workspace(), allow_unreachable)?;
    let interrupt = Arc::new(AtomicBool::new(false));
    let flag = interrupt.clone();
    let task = Task::new(target);
    let c = cfg.clone();
    let work = move |rep: crate::run::Reporter<pcm_maml::UpdateRecord, _>| -> PyResult<_> {
        let mut pol = pol;
        let batch = |n| -> PyResult<_> {
            Ok(Interruptible::new(
                src.batch(n).map_err(env_err)?,
                flag.clone(),
            ))
        };
        let mut env = VecEnv::new(batch(c.trajectories)?, env_cfg, &vec![task; c.trajectories])
            .map_err(env_err)?;
        let mut eval = VecEnv::new(batch(1)?, env_cfg, &[task]).map_err(env_err)?;
        let summary = pcm_maml::adapt(&mut pol, &mut env, &mut eval, &c, |r| {
            rep.report(r.clone());
        })
        .map_err(maml_err)?;
        Ok((pol, summary))
    };
    let (pol, summary) = run(py, interrupt, work, |py, r| {
        let d = json_value(py, &to_json(&r)?)?;
        call_progress(py, &progress, (d,))
    })??;
    let m = PolicyMeta::new(
        pol.arch().clone(),
        meta.as_ref().map_or(0, |m| m.iteration),
        cfg.seed,
        serde_json::json!({ "adapted_from": init, "adapt": cfg, "env": env_cfg, "target_mm": target }),
    );
    Ok((
        PyPolicy::from_parts(pol, m),
        to_json(&summary)?,
        to_json(&cfg)?,
    ))
}

/// The initial policy of an adaptation: a copy of a `pcm.Policy` (with its metadata and a
/// description), or the CLI's random initialisation for `"random"`.
fn init_policy(
    policy: &Bound<'_, PyAny>,
    seed: u64,
) -> PyResult<(GaussianMlp<f32>, Option<PolicyMeta>, String)> {
    if let Ok(p) = policy.cast::<PyPolicy>() {
        let p = p.borrow();
        return Ok((
            p.pol.clone(),
            Some(p.meta.clone()),
            format!("policy of iteration {}", p.meta.iteration),
        ));
    }
    if policy.extract::<String>().is_ok_and(|s| s == "random") {
        let c = MamlConfig::default();
        let pol = GaussianMlp::init(c.arch(), c.init_log_std, seed).map_err(maml_err)?;
        return Ok((pol, None, "random".into()));
    }
    Err(pyo3::exceptions::PyTypeError::new_err(format!(
        "policy must be a pcm.Policy or \"random\", got {}",
        policy
            .repr()
            .map_or_else(|_| "an unprintable object".to_string(), |r| r.to_string())
    )))
}

/// One mean-action episode of `policy` on `dynamics` towards `target` (the SPEC §8 final error,
/// as [`pcm_maml::adapt::evaluate`] measures it after every adaptation update): JSON with
/// `return`, `error_mm`, `max_abs_error_mm`, `euclidean_error_mm`, `positions`.
#[pyfunction]
#[pyo3(signature = (policy, dynamics, twin_config_json, target, seed, allow_unreachable))]
pub fn _evaluate(
    py: Python<'_>,
    policy: PyRef<'_, PyPolicy>,
    dynamics: &Bound<'_, PyAny>,
    twin_config_json: Option<&str>,
    target: &Bound<'_, PyAny>,
    seed: u64,
    allow_unreachable: bool,
) -> PyResult<String> {
    let target = read3(target, "target")?;
    if !target.iter().all(|v| v.is_finite()) {
        return Err(PyValueError::new_err(format!(
            "target = {target:?}: expected three finite numbers (mm)"
        )));
    }
    let env_cfg = policy_env(Some(&policy.meta))?;
    let src = resolve(py, dynamics, twin_config_json)?;
    check_target(py, target, src.workspace(), allow_unreachable)?;
    let pol = &policy.pol;
    let (ret, err, positions) = py.detach(|| -> PyResult<_> {
        let mut env = VecEnv::new(
            src.batch(1).map_err(env_err)?,
            env_cfg,
            &[Task::new(target)],
        )
        .map_err(env_err)?;
        pcm_maml::adapt::evaluate(pol, &mut env, seed).map_err(maml_err)
    })?;
    to_json(&serde_json::json!({
        "return": ret,
        "error_mm": err,
        "max_abs_error_mm": err.iter().fold(0.0f64, |m, e| m.max(e.abs())),
        "euclidean_error_mm": err.iter().map(|e| e * e).sum::<f64>().sqrt(),
        "positions": positions,
    }))
}
