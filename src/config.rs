//! Loading TOML configuration files: `--config FILE.toml`, then command-line flags on top.

use anyhow::Context;
use serde::de::DeserializeOwned;
use std::path::Path;

/// Read `path` as TOML into `T` (whose fields all have defaults and which denies unknown keys),
/// naming the file and the offending key or value on error.
pub fn load_toml<T: DeserializeOwned>(path: &Path) -> anyhow::Result<T> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read config file {}", path.display()))?;
    toml::from_str(&text).map_err(|e| anyhow::anyhow!("config file {}: {e}", path.display()))
}

/// `Some(file)` loaded as [`load_toml`], or `T::default()`.
pub fn load_or_default<T: DeserializeOwned + Default>(path: Option<&Path>) -> anyhow::Result<T> {
    match path {
        Some(p) => load_toml(p),
        None => Ok(T::default()),
    }
}
