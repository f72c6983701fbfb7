//! Python binding of pcm: the native module `pcm._pcm` behind the `pcm` package (maturin mixed
//! layout, Python sources in `python/pcm/`).
//!
//! Classes: `ReachCore` and `VecCore` (the native cores of `pcm.ReachEnv` and
//! `pcm.VecReachEnv`, which add the Gymnasium layer in Python), `Twin`, `TaskDistribution`,
//! `Surrogate`, `Policy`; the function `read_log` (MCAP logs); the native halves of the
//! pipeline (`pcm.babble`, `pcm.Surrogate.train`, `pcm.meta_train`, `pcm.adapt`,
//! `pcm.evaluate`, `pcm.config`), whose long calls run on a worker thread while the caller
//! waits with the GIL released and honours Ctrl-C (see `run`).
//! Every error on user input becomes a Python exception (`ValueError`, `TypeError`,
//! `RuntimeError`), never a crash; batched work runs with the GIL released.

#![forbid(unsafe_code)]

mod backend;
mod config;
mod convert;
mod env;
mod logs;
mod pipeline;
mod policy;
mod run;
mod surrogate;
mod twin;

use pyo3::prelude::*;

/// The native core of the `pcm` Python package.
#[pymodule]
fn _pcm(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<env::ReachCore>()?;
    m.add_class::<env::VecCore>()?;
    m.add_class::<twin::PyTwin>()?;
    m.add_class::<twin::PyTaskDistribution>()?;
    m.add_class::<surrogate::PySurrogate>()?;
    m.add_class::<policy::PyPolicy>()?;
    m.add_function(wrap_pyfunction!(surrogate::_surrogate_from_files, m)?)?;
    m.add_function(wrap_pyfunction!(policy::_policy_from_state, m)?)?;
    m.add_function(wrap_pyfunction!(logs::read_log, m)?)?;
    m.add_function(wrap_pyfunction!(pipeline::_babble, m)?)?;
    m.add_function(wrap_pyfunction!(pipeline::_read_dataset, m)?)?;
    m.add_function(wrap_pyfunction!(pipeline::_write_csv, m)?)?;
    m.add_function(wrap_pyfunction!(pipeline::_train_surrogate, m)?)?;
    m.add_function(wrap_pyfunction!(pipeline::_meta_train, m)?)?;
    m.add_function(wrap_pyfunction!(pipeline::_adapt, m)?)?;
    m.add_function(wrap_pyfunction!(pipeline::_evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(config::_config_check, m)?)?;
    m.add_function(wrap_pyfunction!(config::_config_from_toml, m)?)?;
    m.add_function(wrap_pyfunction!(config::_config_to_toml, m)?)?;
    m.add("PAPER_TASK_1", pcm_env::PAPER_TASK_1.target)?;
    m.add("PAPER_TASK_2", pcm_env::PAPER_TASK_2.target)?;
    m.add("HARDWARE_TASK", pcm_env::HARDWARE_TASK.target)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
