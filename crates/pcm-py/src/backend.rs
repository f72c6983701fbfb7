//! Resolving the `dynamics` and `twin_config` arguments of the Python constructors into a
//! [`pcm_env::DynamicsSource`] (the twin or a saved LSTM surrogate).

use std::path::Path;

use pcm_env::DynamicsSource;
use pcm_twin::TwinConfig;
use pyo3::exceptions::{PyFileNotFoundError, PyValueError};
use pyo3::prelude::*;

use crate::convert::env_err;

/// Parse a twin configuration from JSON text (the Python dict went through `json.dumps`);
/// unknown fields and out-of-range values are a `ValueError` naming the field.
pub fn twin_config(json: Option<&str>) -> PyResult<TwinConfig> {
    let cfg: TwinConfig = match json {
        None => TwinConfig::default(),
        Some(text) => serde_json::from_str(text)
            .map_err(|e| PyValueError::new_err(format!("twin_config: {e}")))?,
    };
    cfg.validate()
        .map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok(cfg)
}

/// Resolve the `dynamics` argument: `"twin"`, `"twin:PLANT.toml"` (a plant: a TOML file of the
/// twin's fields; `twin_config` must then be left out) or the directory of a saved surrogate
/// (loaded with the GIL released). A missing directory or plant file is a `FileNotFoundError`,
/// a bad model or plant file a `ValueError` naming the file and the field.
pub fn source(
    py: Python<'_>,
    dynamics: &str,
    twin_config_json: Option<&str>,
) -> PyResult<DynamicsSource> {
    let cfg = twin_config(twin_config_json)?;
    if let Some(plant) = dynamics.strip_prefix("twin:") {
        if twin_config_json.is_some() {
            return Err(PyValueError::new_err(format!(
                "dynamics = {dynamics:?} names a plant file: give its parameters there, not in \
                 twin_config"
            )));
        }
        if !Path::new(plant).is_file() {
            return Err(PyFileNotFoundError::new_err(format!(
                "dynamics = {dynamics:?}: plant file {plant}: no such file"
            )));
        }
    } else if dynamics != "twin" && !Path::new(dynamics).is_dir() {
        return Err(PyFileNotFoundError::new_err(format!(
            "dynamics = {dynamics:?}: expected \"twin\", \"twin:PLANT.toml\" or the directory of a saved LSTM surrogate \
             (surrogate.safetensors + surrogate.json), and no such directory exists"
        )));
    }
    py.detach(|| DynamicsSource::open(dynamics, cfg))
        .map_err(env_err)
}

/// Resolve a `dynamics` argument of the pipeline functions: a name or path as [`source`]
/// takes it (`str` or `os.PathLike`), a `pcm.Twin` (its configuration; `twin_config` must then
/// be left out) or a `pcm.Surrogate` (the model itself, with `twin_config` or the default twin as
/// its workspace). Anything else is a `TypeError`.
pub fn resolve(
    py: Python<'_>,
    dynamics: &Bound<'_, PyAny>,
    twin_config_json: Option<&str>,
) -> PyResult<DynamicsSource> {
    if let Ok(t) = dynamics.cast::<crate::twin::PyTwin>() {
        if twin_config_json.is_some() {
            return Err(PyValueError::new_err(
                "dynamics is a pcm.Twin: it carries its own configuration; leave twin_config out",
            ));
        }
        return Ok(DynamicsSource::Twin(t.borrow().twin.config().clone()));
    }
    if let Ok(s) = dynamics.cast::<crate::surrogate::PySurrogate>() {
        let workspace = twin_config(twin_config_json)?;
        let mut model = s.borrow().arm.clone();
        pcm_core::Dynamics::reset(&mut model, &[0.0; 6], 0).map_err(crate::convert::dyn_err)?;
        return Ok(DynamicsSource::Surrogate {
            model: Box::new(model),
            dir: "<pcm.Surrogate object>".into(),
            workspace,
        });
    }
    let name: Option<String> = if let Ok(s) = dynamics.extract::<String>() {
        Some(s)
    } else {
        dynamics
            .extract::<std::path::PathBuf>()
            .ok()
            .map(|p| p.display().to_string())
    };
    match name {
        Some(n) => source(py, &n, twin_config_json),
        None => Err(pyo3::exceptions::PyTypeError::new_err(format!(
            "dynamics must be \"twin\", \"twin:PLANT.toml\", a surrogate directory, a pcm.Twin or a \
             pcm.Surrogate, got {}",
            dynamics
                .get_type()
                .name()
                .map_or_else(|_| "an unknown type".to_string(), |n| n.to_string())
        ))),
    }
}
