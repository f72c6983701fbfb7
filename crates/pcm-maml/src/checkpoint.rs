//! Policy files and training checkpoints: safetensors weights with a JSON metadata record.
//!
//! One file, `policy.safetensors`, holds the tensors `layers.{l}.weight` (out × in),
//! `layers.{l}.bias` and `log_std` in f32 — a meta-policy also its learned inner update's step
//! sizes `inner.alpha.{k}` (one per parameter, in the flat order of the others) — and under the safetensors metadata key `pcm` a JSON
//! [`PolicyMeta`] record: format, crate version, architecture, units, the training configuration,
//! the iteration and the random-stream state (so `--resume` continues exactly). A copy of the
//! record is written next to it as `policy.json` for people. Both are written atomically.

use crate::inner::{InnerMeta, InnerUpdate};
use crate::policy::{Arch, GaussianMlp};
use crate::MamlError;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Format tag of the metadata record.
pub const FORMAT: &str = "pcm-maml-policy/1";
/// File name of the weights inside a policy directory.
pub const WEIGHTS_FILE: &str = "policy.safetensors";
/// File name of the human-readable metadata copy.
pub const META_FILE: &str = "policy.json";

/// The random-stream state of a training run: every stream of iteration i is derived from
/// (seed, i), so the seed and the next iteration are the whole state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RngState {
    /// The run's seed.
    pub seed: u64,
    /// The next iteration to run.
    pub next_iteration: u64,
}

/// The metadata record of a policy file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyMeta {
    /// [`FORMAT`].
    pub format: String,
    /// Version of pcm-maml that wrote the file.
    pub crate_version: String,
    /// Network shape.
    pub arch: Arch,
    /// Units of the policy's inputs and outputs.
    pub units: String,
    /// Meta-training iterations completed (0 for a random or adapted policy).
    pub iteration: u64,
    /// Random-stream state for resuming.
    pub rng: RngState,
    /// The configuration that produced the policy (JSON; `null` if none).
    pub config: serde_json::Value,
    /// The settings of the policy's inner update, when it has one (a meta-policy; its step
    /// sizes are the tensors `inner.alpha.{k}`). Written by [`save`] from the policy.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub inner: Option<InnerMeta>,
}

impl PolicyMeta {
    /// A record for `arch` at `iteration` with `config`.
    pub fn new(arch: Arch, iteration: u64, seed: u64, config: serde_json::Value) -> Self {
        Self {
            format: FORMAT.into(),
            crate_version: env!("CARGO_PKG_VERSION").into(),
            arch,
            units: "observation: muscle pressures u/p_max in [0, 1] (u11..u23); action: pressure \
                    increments in units of delta_u_max (clipped to [-1, 1] by the environment)"
                .into(),
            iteration,
            rng: RngState {
                seed,
                next_iteration: iteration,
            },
            config,
            inner: None,
        }
    }
}

/// Name of the tensor of α_k.
fn alpha_tensor(k: usize) -> String {
    format!("inner.alpha.{k}")
}

fn ck_err(path: &Path, reason: impl Into<String>) -> MamlError {
    MamlError::Checkpoint {
        path: path.display().to_string(),
        reason: reason.into(),
    }
}

/// Path of the weights file for `path`: the file itself, or `path/policy.safetensors` for a
/// directory.
pub fn weights_path(path: &Path) -> PathBuf {
    if path.is_dir() {
        path.join(WEIGHTS_FILE)
    } else {
        path.to_path_buf()
    }
}

/// Write `pol` with `meta` into directory `dir` (created if missing): `policy.safetensors` and
/// `policy.json`, each atomically (a crash leaves the previous checkpoint intact).
pub fn save(dir: &Path, pol: &GaussianMlp<f32>, meta: &PolicyMeta) -> Result<(), MamlError> {
    if &meta.arch != pol.arch() {
        return Err(ck_err(
            dir,
            "metadata architecture differs from the policy's",
        ));
    }
    std::fs::create_dir_all(dir).map_err(|e| MamlError::Io {
        path: dir.display().to_string(),
        source: e,
    })?;
    let mut meta = meta.clone();
    meta.inner = pol.inner().map(|u| u.meta().clone());
    let meta = &meta;
    let json = serde_json::to_string(meta).map_err(|e| ck_err(dir, e.to_string()))?;
    let params = pol.params();
    let le = |v: &[f32]| v.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>();
    let mut bytes: Vec<(String, Vec<u8>, Vec<usize>)> = Vec::new();
    for (name, off, shape) in pol.blocks() {
        let len: usize = shape.iter().product();
        bytes.push((name, le(&params[off..off + len]), shape));
    }
    if let Some(u) = pol.inner() {
        for k in 0..u.steps() {
            bytes.push((alpha_tensor(k), le(u.alpha(k)), vec![pol.n_params()]));
        }
    }
    let views = bytes
        .iter()
        .map(|(name, b, shape)| {
            safetensors::tensor::TensorView::new(safetensors::Dtype::F32, shape.clone(), b)
                .map(|v| (name.clone(), v))
        })
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| ck_err(dir, e.to_string()))?;
    let mut md = HashMap::new();
    md.insert("pcm".to_string(), json);
    let buf = safetensors::serialize(views, Some(md)).map_err(|e| ck_err(dir, e.to_string()))?;
    let io = |p: PathBuf| {
        move |e: std::io::Error| MamlError::Io {
            path: p.display().to_string(),
            source: e,
        }
    };
    let wpath = dir.join(WEIGHTS_FILE);
    pcm_core::fsio::write_atomic(&wpath, |w| w.write_all(&buf)).map_err(io(wpath.clone()))?;
    let pretty = serde_json::to_string_pretty(meta).map_err(|e| ck_err(dir, e.to_string()))?;
    let mpath = dir.join(META_FILE);
    pcm_core::fsio::write_atomic(&mpath, |w| {
        w.write_all(pretty.as_bytes())?;
        w.write_all(b"\n")
    })
    .map_err(io(mpath.clone()))?;
    Ok(())
}

/// Read a policy file (or `dir/policy.safetensors`): the policy and its metadata record.
/// Every problem — missing file, not safetensors, no or unknown metadata, another
/// architecture than the tensors, wrong dtype or shape — is a [`MamlError::Checkpoint`] naming
/// the file.
pub fn load(path: &Path) -> Result<(GaussianMlp<f32>, PolicyMeta), MamlError> {
    let file = weights_path(path);
    let buf = std::fs::read(&file).map_err(|e| ck_err(&file, format!("cannot read: {e}")))?;
    let (_, header) = safetensors::SafeTensors::read_metadata(&buf)
        .map_err(|e| ck_err(&file, format!("not a safetensors file: {e}")))?;
    let json = header
        .metadata()
        .as_ref()
        .and_then(|m| m.get("pcm"))
        .ok_or_else(|| ck_err(&file, "no `pcm` metadata record: not a pcm policy file"))?;
    let meta: PolicyMeta = serde_json::from_str(json)
        .map_err(|e| ck_err(&file, format!("bad metadata record: {e}")))?;
    if meta.format != FORMAT {
        return Err(ck_err(
            &file,
            format!("format {:?}, expected {FORMAT:?}", meta.format),
        ));
    }
    meta.arch
        .validate()
        .map_err(|e| ck_err(&file, e.to_string()))?;
    let st = safetensors::SafeTensors::deserialize(&buf)
        .map_err(|e| ck_err(&file, format!("not a safetensors file: {e}")))?;
    let n = meta.arch.n_params();
    let shell = GaussianMlp::<f32>::new(meta.arch.clone(), vec![0.0; n])?;
    let read = |name: &str, shape: &[usize], out: &mut [f32]| -> Result<(), MamlError> {
        let t = st.tensor(name).map_err(|_| {
            ck_err(
                &file,
                format!("missing tensor {name} for architecture {:?}", meta.arch),
            )
        })?;
        if t.dtype() != safetensors::Dtype::F32 {
            return Err(ck_err(
                &file,
                format!("tensor {name} has dtype {:?}, expected F32", t.dtype()),
            ));
        }
        if t.shape() != shape {
            return Err(ck_err(
                &file,
                format!(
                    "tensor {name} has shape {:?}, expected {shape:?}",
                    t.shape()
                ),
            ));
        }
        for (o, c) in out.iter_mut().zip(t.data().chunks_exact(4)) {
            *o = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
        }
        if !pcm_num::all_finite(out) {
            return Err(ck_err(&file, format!("non-finite values in tensor {name}")));
        }
        Ok(())
    };
    let mut params = vec![0.0f32; n];
    for (name, off, shape) in shell.blocks() {
        let len: usize = shape.iter().product();
        read(&name, &shape, &mut params[off..off + len])?;
    }
    let steps = meta.inner.as_ref().map_or(0, |m| m.steps);
    let expected = shell.blocks().len() + steps;
    if st.len() != expected {
        return Err(ck_err(
            &file,
            format!(
                "{} tensors, expected {expected} for this architecture",
                st.len()
            ),
        ));
    }
    let mut pol = shell.with_params(params)?;
    if let Some(m) = &meta.inner {
        let mut alpha = vec![vec![0.0f32; n]; m.steps];
        for (k, a) in alpha.iter_mut().enumerate() {
            read(&alpha_tensor(k), &[n], a)?;
        }
        let u = InnerUpdate::new(alpha, m.clone(), n).map_err(|e| ck_err(&file, e.to_string()))?;
        pol.set_inner(Some(u))?;
    }
    Ok((pol, meta))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small() -> GaussianMlp<f32> {
        let arch = Arch {
            obs_dim: 6,
            hidden: vec![8, 5],
            act_dim: 6,
        };
        GaussianMlp::init(arch, -0.5, 3).unwrap()
    }

    #[test]
    fn round_trip_is_exact() {
        let dir = tempfile::tempdir().unwrap();
        let p = small();
        let meta = PolicyMeta::new(p.arch().clone(), 7, 42, serde_json::json!({"a": 1}));
        save(dir.path(), &p, &meta).unwrap();
        let (q, m) = load(dir.path()).unwrap();
        assert_eq!(q.params(), p.params());
        assert_eq!(m, meta);
        assert!(dir.path().join(META_FILE).exists());
    }

    #[test]
    fn the_inner_update_round_trips_with_the_policy() {
        let dir = tempfile::tempdir().unwrap();
        let mut p = small();
        let mut u = InnerUpdate::constant(
            &p,
            2,
            0.1,
            vec![-1.5, -1.6, -1.7],
            crate::AdvantageNorm::PerStep,
            true,
        )
        .unwrap();
        let flat: Vec<f32> = (0..u.alpha_flat().len()).map(|i| 0.01 * i as f32).collect();
        u.set_alpha_flat(&flat);
        p.set_inner(Some(u.clone())).unwrap();
        let meta = PolicyMeta::new(p.arch().clone(), 7, 42, serde_json::Value::Null);
        save(dir.path(), &p, &meta).unwrap();
        let (q, m) = load(dir.path()).unwrap();
        assert_eq!(q.params(), p.params());
        assert_eq!(q.inner(), Some(&u));
        assert_eq!(m.inner.as_ref(), Some(u.meta()));
        // Saved without one, it loads without one.
        let mut plain = p.clone();
        plain.set_inner(None).unwrap();
        save(dir.path(), &plain, &meta).unwrap();
        assert!(load(dir.path()).unwrap().0.inner().is_none());
    }

    #[test]
    fn foreign_and_corrupt_files_are_clear_errors() {
        let dir = tempfile::tempdir().unwrap();
        let e = load(&dir.path().join("nope.safetensors")).unwrap_err();
        assert!(e.to_string().contains("nope.safetensors"), "{e}");
        let junk = dir.path().join("junk.safetensors");
        std::fs::write(&junk, b"hello world, not tensors").unwrap();
        assert!(load(&junk)
            .unwrap_err()
            .to_string()
            .contains("not a safetensors"));
        // Metadata claiming another architecture than the tensors.
        let p = small();
        let mut meta = PolicyMeta::new(p.arch().clone(), 0, 0, serde_json::Value::Null);
        save(dir.path(), &p, &meta).unwrap();
        let mut buf = std::fs::read(dir.path().join(WEIGHTS_FILE)).unwrap();
        meta.arch.hidden = vec![8, 6];
        let pat = b"\"hidden\\\":[8,5]";
        let at = buf
            .windows(pat.len())
            .position(|w| w == pat)
            .expect("metadata in header");
        buf[at + pat.len() - 2] = b'6';
        std::fs::write(dir.path().join(WEIGHTS_FILE), &buf).unwrap();
        let e = load(dir.path()).unwrap_err().to_string();
        assert!(e.contains("shape [5, 8], expected [6, 8]"), "{e}");
    }
}
