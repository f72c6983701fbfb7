//! The configurations of the pipeline, the same serde structs as the CLI's TOML files, between
//! Python dicts (as JSON text), TOML text and the Rust structs. Kinds:
//!
//! - `"babble"`: `pcm babble --config` — `seed`, `[twin]` ([`TwinConfig`]), `[babble]`
//!   ([`BabbleConfig`]);
//! - `"train-dynamics"`: `pcm train-dynamics --config` — `preset`, `[train]` (any fields of
//!   [`TrainConfig`], on top of the preset), `[eval]` ([`EvalOptions`]);
//! - `"meta-train"`: `pcm meta-train --config` — [`MamlConfig`];
//! - `"adapt"`: `pcm adapt --config` — [`AdaptConfig`];
//! - `"twin"`: a plant file (`twin:PLANT.toml`) — [`TwinConfig`].
//!
//! Unknown keys and wrong types are a `ValueError` naming the key (serde's message); values out
//! of range are a `ValueError` from the struct's own `validate`.

use pcm_maml::{AdaptConfig, MamlConfig};
use pcm_surrogate::{EvalOptions, Preset, TrainConfig};
use pcm_twin::babble::BabbleConfig;
use pcm_twin::TwinConfig;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use serde::{de::DeserializeOwned, Deserialize, Serialize};

/// The configuration file of `pcm babble` (the CLI's `BabbleFile`, field for field).
#[derive(Debug, Default, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BabbleFile {
    /// Seed of the babbling sequence and the camera noise.
    pub seed: u64,
    /// The twin's parameters.
    pub twin: TwinConfig,
    /// The babbling parameters.
    pub babble: BabbleConfig,
}

/// The configuration file of `pcm train-dynamics` (the CLI's `TrainFile`): a preset, the
/// `[train]` fields laid on it, and the evaluation options.
#[derive(Debug, Default, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainFile {
    /// `paper` or `default` (when absent: `default`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub preset: Option<Preset>,
    /// Fields of [`TrainConfig`] over the preset's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub train: Option<serde_json::Map<String, serde_json::Value>>,
    /// Rollout options of the evaluation.
    pub eval: EvalOptions,
}

impl TrainFile {
    /// The training configuration: the preset's with the `[train]` fields on top, validated.
    pub fn resolve(&self) -> PyResult<TrainConfig> {
        let base = TrainConfig::preset(self.preset.unwrap_or(Preset::Default));
        let cfg = match &self.train {
            None => base,
            Some(table) => {
                let mut merged = match serde_json::to_value(&base) {
                    Ok(serde_json::Value::Object(m)) => m,
                    _ => return Err(PyValueError::new_err("cannot serialise the preset")),
                };
                for (k, v) in table {
                    merged.insert(k.clone(), v.clone());
                }
                serde_json::from_value(serde_json::Value::Object(merged)).map_err(|e| {
                    PyValueError::new_err(format!("train-dynamics config: train: {e}"))
                })?
            }
        };
        cfg.validate()
            .map_err(|e| PyValueError::new_err(format!("train-dynamics config: train: {e}")))?;
        Ok(cfg)
    }
}

/// Parse JSON text (a Python dict through `json.dumps`) into `T`; `what` names the config.
/// serde's messages name unknown keys but not the key of a value of the wrong type; then the
/// top-level keys are tried one by one (every field of these structs has a default) and the
/// message names the first that fails on its own.
pub fn parse_json<T: DeserializeOwned + Default>(text: Option<&str>, what: &str) -> PyResult<T> {
    let Some(t) = text else {
        return Ok(T::default());
    };
    let e = match serde_json::from_str::<T>(t) {
        Ok(v) => return Ok(v),
        Err(e) => e,
    };
    if let Ok(serde_json::Value::Object(map)) = serde_json::from_str::<serde_json::Value>(t) {
        for (k, v) in map {
            let one = serde_json::Value::Object([(k.clone(), v)].into_iter().collect());
            if let Err(e1) = serde_json::from_value::<T>(one) {
                let msg = e1.to_string();
                if msg.contains(&format!("`{k}`")) {
                    return Err(PyValueError::new_err(format!("{what}: {msg}")));
                }
                return Err(PyValueError::new_err(format!("{what}: {k}: {msg}")));
            }
        }
    }
    Err(PyValueError::new_err(format!("{what}: {e}")))
}

fn to_json<T: Serialize>(v: &T) -> PyResult<String> {
    serde_json::to_string(v).map_err(|e| PyValueError::new_err(e.to_string()))
}

fn to_toml<T: Serialize>(v: &T, what: &str) -> PyResult<String> {
    toml::to_string(v).map_err(|e| PyValueError::new_err(format!("{what}: cannot write TOML: {e}")))
}

fn from_toml<T: DeserializeOwned>(text: &str, what: &str) -> PyResult<T> {
    toml::from_str(text).map_err(|e| PyValueError::new_err(format!("{what}: {e}")))
}

/// Check a configuration of each kind (parse and validate).
fn check(kind: &str, json: Option<&str>) -> PyResult<String> {
    let v =
        |r: Result<(), String>| r.map_err(|e| PyValueError::new_err(format!("{kind} config: {e}")));
    match kind {
        "babble" => {
            let f: BabbleFile = parse_json(json, "babble config")?;
            v(f.twin.validate().map_err(|e| e.to_string()))?;
            v(f.babble.validate().map_err(|e| e.to_string()))?;
            to_json(&f)
        }
        "train-dynamics" => {
            let f: TrainFile = parse_json(json, "train-dynamics config")?;
            f.resolve()?;
            to_json(&f)
        }
        "meta-train" => {
            let c: MamlConfig = parse_json(json, "meta-train config")?;
            v(c.validate().map_err(|e| e.to_string()))?;
            to_json(&c)
        }
        "adapt" => {
            let c: AdaptConfig = parse_json(json, "adapt config")?;
            v(c.validate().map_err(|e| e.to_string()))?;
            to_json(&c)
        }
        "twin" => {
            let c: TwinConfig = parse_json(json, "twin config")?;
            v(c.validate().map_err(|e| e.to_string()))?;
            to_json(&c)
        }
        other => Err(unknown_kind(other)),
    }
}

fn unknown_kind(kind: &str) -> PyErr {
    PyValueError::new_err(format!(
        "unknown configuration kind {kind:?}: expected \"babble\", \"train-dynamics\", \
         \"meta-train\", \"adapt\" or \"twin\""
    ))
}

/// The configuration of `kind` as JSON text, completed with every default and validated
/// (`json = None`: all defaults).
#[pyfunction]
#[pyo3(signature = (kind, json = None))]
pub fn _config_check(kind: &str, json: Option<&str>) -> PyResult<String> {
    check(kind, json)
}

/// TOML text of `kind` (as the CLI reads it) → JSON text of the complete configuration.
#[pyfunction]
pub fn _config_from_toml(kind: &str, text: &str) -> PyResult<String> {
    let what = format!("{kind} TOML");
    let json = match kind {
        "babble" => to_json(&from_toml::<BabbleFile>(text, &what)?)?,
        "train-dynamics" => to_json(&from_toml::<TrainFile>(text, &what)?)?,
        "meta-train" => to_json(&from_toml::<MamlConfig>(text, &what)?)?,
        "adapt" => to_json(&from_toml::<AdaptConfig>(text, &what)?)?,
        "twin" => to_json(&from_toml::<TwinConfig>(text, &what)?)?,
        other => return Err(unknown_kind(other)),
    };
    check(kind, Some(&json))
}

/// JSON text of a configuration of `kind` → TOML text the CLI's `--config` reads (every field,
/// defaults filled in).
#[pyfunction]
pub fn _config_to_toml(kind: &str, json: &str) -> PyResult<String> {
    let json = check(kind, Some(json))?;
    let what = format!("{kind} config");
    match kind {
        "babble" => to_toml(&parse_json::<BabbleFile>(Some(&json), &what)?, &what),
        "train-dynamics" => to_toml(&parse_json::<TrainFile>(Some(&json), &what)?, &what),
        "meta-train" => to_toml(&parse_json::<MamlConfig>(Some(&json), &what)?, &what),
        "adapt" => to_toml(&parse_json::<AdaptConfig>(Some(&json), &what)?, &what),
        "twin" => to_toml(&parse_json::<TwinConfig>(Some(&json), &what)?, &what),
        other => Err(unknown_kind(other)),
    }
}
