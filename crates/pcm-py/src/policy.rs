//! `pcm.Policy`: a Gaussian MLP policy written by `pcm meta-train` or `pcm adapt --save`, loaded
//! with `pcm_maml::checkpoint::load` and run with the same forward pass as the Rust rollouts.

use std::path::PathBuf;

use numpy::{PyArray1, PyArrayMethods, PyUntypedArray, PyUntypedArrayMethods};
use pcm_maml::checkpoint::{self, PolicyMeta};
use pcm_maml::{GaussianMlp, MamlError};
use pyo3::exceptions::{PyFileNotFoundError, PyOSError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyTuple};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::convert::read_floats;

/// Map a policy error: I/O → `OSError`, everything else (a bad file, wrong sizes) → `ValueError`;
/// the message names the file where there is one.
pub fn maml_err(e: MamlError) -> PyErr {
    match e {
        MamlError::Io { .. } => PyOSError::new_err(e.to_string()),
        _ => PyValueError::new_err(e.to_string()),
    }
}

fn meta_json(meta: &PolicyMeta) -> PyResult<String> {
    serde_json::to_string(meta).map_err(|e| PyValueError::new_err(e.to_string()))
}

/// A Gaussian MLP policy (SPEC §7): mean μ(obs) of the pressure increments and a
/// state-independent log-std. Observations and actions are float32.
#[pyclass(module = "pcm._pcm", name = "Policy")]
pub struct PyPolicy {
    pub(crate) pol: GaussianMlp<f32>,
    pub(crate) meta: PolicyMeta,
    /// The stream of `act` calls without a seed.
    rng: ChaCha8Rng,
}

impl PyPolicy {
    /// A policy object of a policy and its metadata record.
    pub(crate) fn from_parts(pol: GaussianMlp<f32>, meta: PolicyMeta) -> Self {
        Self {
            pol,
            meta,
            rng: ChaCha8Rng::seed_from_u64(rand::random()),
        }
    }

    /// Read `obs` ((obs_dim,) or (B, obs_dim); float32/float64 arrays or nested sequences) into
    /// f32, returning the values, B, and whether the input was a single observation.
    fn read_obs(&self, obs: &Bound<'_, PyAny>) -> PyResult<(Vec<f32>, usize, bool)> {
        let d = self.pol.arch().obs_dim;
        let given_array = obs.cast::<PyUntypedArray>().is_ok();
        let obs: Bound<'_, PyAny> = if given_array {
            obs.clone()
        } else {
            if obs.is_instance_of::<pyo3::types::PyString>()
                || obs.is_instance_of::<pyo3::types::PyBytes>()
            {
                return Err(PyTypeError::new_err(
                    "obs must be a float array of shape (obs_dim,) or (B, obs_dim), got a string",
                ));
            }
            obs.py()
                .import("numpy")?
                .call_method1("asarray", (obs, "float64"))
                .map_err(|e| {
                    PyTypeError::new_err(format!(
                        "obs must be a float array of shape (obs_dim,) or (B, obs_dim): {e}"
                    ))
                })?
        };
        let shape = obs.cast::<PyUntypedArray>()?.shape().to_vec();
        if shape.is_empty() && !given_array {
            return Err(PyTypeError::new_err(format!(
                "obs must be a float array of shape ({d},) or (B, {d}), got a scalar or None"
            )));
        }
        let (n, single) = match shape.as_slice() {
            [_] => (1, true),
            [b, _] => (*b, false),
            _ => {
                return Err(PyValueError::new_err(format!(
                    "obs must have shape ({d},) or (B, {d}), got {} dimensions",
                    shape.len()
                )))
            }
        };
        let mut buf = vec![0.0f64; n * d];
        let want: Vec<usize> = if single { vec![d] } else { vec![n, d] };
        read_floats(&obs, "obs", &want, &mut buf)?;
        if !buf.iter().all(|v| v.is_finite()) {
            return Err(PyValueError::new_err("obs contains NaN or infinite values"));
        }
        Ok((buf.iter().map(|&v| v as f32).collect(), n, single))
    }

    fn output<'py>(
        &self,
        py: Python<'py>,
        values: Vec<f32>,
        n: usize,
        single: bool,
    ) -> PyResult<Bound<'py, PyAny>> {
        let arr = PyArray1::from_vec(py, values);
        if single {
            Ok(arr.into_any())
        } else {
            Ok(arr.reshape([n, self.pol.arch().act_dim])?.into_any())
        }
    }

    fn means(&self, py: Python<'_>, obs: Vec<f32>, n: usize) -> PyResult<Vec<f32>> {
        let pol = &self.pol;
        let fwd = py.detach(|| pol.forward(&obs, n)).map_err(maml_err)?;
        Ok(fwd.mu)
    }
}

#[pymethods]
impl PyPolicy {
    /// Load a policy file or the `policy.safetensors` of a directory written by `pcm meta-train`
    /// or `pcm adapt --save`.
    #[staticmethod]
    fn load(py: Python<'_>, path: PathBuf) -> PyResult<Self> {
        let file = checkpoint::weights_path(&path);
        if !file.exists() {
            return Err(PyFileNotFoundError::new_err(format!(
                "{}: no such policy file (expected a policy.safetensors or a directory holding one)",
                file.display()
            )));
        }
        let (pol, meta) = py.detach(|| checkpoint::load(&path)).map_err(maml_err)?;
        Ok(Self::from_parts(pol, meta))
    }

    /// Save into directory `dir` (created if needed) as `policy.safetensors` + `policy.json`,
    /// each written atomically, as the CLI does.
    fn save(&self, py: Python<'_>, dir: PathBuf) -> PyResult<()> {
        if dir.extension().is_some_and(|e| e == "safetensors") {
            return Err(PyValueError::new_err(format!(
                "{}: give a directory; the policy is written as DIR/policy.safetensors + DIR/policy.json",
                dir.display()
            )));
        }
        let (pol, meta) = (&self.pol, &self.meta);
        py.detach(|| checkpoint::save(&dir, pol, meta))
            .map_err(maml_err)
    }

    /// Mean actions μ(obs): float32 of shape (act_dim,) for one observation (obs_dim,), or
    /// (B, act_dim) for a batch (B, obs_dim).
    fn mean<'py>(&self, py: Python<'py>, obs: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
        let (o, n, single) = self.read_obs(obs)?;
        let mu = self.means(py, o, n)?;
        self.output(py, mu, n, single)
    }

    /// Actions: the mean if `deterministic`, otherwise a sample μ + σ ε. With `seed`, the noise
    /// comes from a fresh generator seeded with it (ChaCha8, as `pcm`'s rollouts: the same seed
    /// gives the same actions); without, from the policy's own stream.
    #[pyo3(signature = (obs, seed = None, deterministic = false))]
    fn act<'py>(
        &mut self,
        py: Python<'py>,
        obs: &Bound<'py, PyAny>,
        seed: Option<u64>,
        deterministic: bool,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (o, n, single) = self.read_obs(obs)?;
        if deterministic {
            let mu = self.means(py, o, n)?;
            return self.output(py, mu, n, single);
        }
        let mut fresh = seed.map(ChaCha8Rng::seed_from_u64);
        let rng = fresh.as_mut().unwrap_or(&mut self.rng);
        let pol = &self.pol;
        let a = py
            .detach(|| pol.forward(&o, n).map(|fwd| pol.sample(&fwd, rng)))
            .map_err(maml_err)?;
        self.output(py, a, n, single)
    }

    /// The log-std vector ℓ (float32, (act_dim,)); σ = e^ℓ. Settable (a copy is taken).
    #[getter]
    fn log_std<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f32>> {
        PyArray1::from_slice(py, &self.pol.params()[self.pol.log_std_offset()..])
    }

    #[setter]
    fn set_log_std(&mut self, value: &Bound<'_, PyAny>) -> PyResult<()> {
        let k = self.pol.arch().act_dim;
        let mut v = vec![0.0f64; k];
        read_floats(value, "log_std", &[k], &mut v)?;
        if !v.iter().all(|x| x.is_finite()) {
            return Err(PyValueError::new_err("log_std must be finite"));
        }
        let off = self.pol.log_std_offset();
        for (p, x) in self.pol.params_mut()[off..].iter_mut().zip(&v) {
            *p = *x as f32;
        }
        Ok(())
    }

    /// Observation size.
    #[getter]
    fn obs_dim(&self) -> usize {
        self.pol.arch().obs_dim
    }

    /// Action size.
    #[getter]
    fn act_dim(&self) -> usize {
        self.pol.arch().act_dim
    }

    /// Widths of the tanh hidden layers.
    #[getter]
    fn hidden(&self) -> Vec<usize> {
        self.pol.arch().hidden.clone()
    }

    /// Number of parameters.
    #[getter]
    fn n_params(&self) -> usize {
        self.pol.n_params()
    }

    /// The metadata record (the file's `policy.json`: format, architecture, units, iteration,
    /// random-stream state, training configuration) as a dict.
    #[getter]
    fn metadata<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        py.import("json")?
            .call_method1("loads", (meta_json(&self.meta)?,))
    }

    fn __repr__(&self) -> String {
        let a = self.pol.arch();
        format!(
            "Policy(obs_dim={}, hidden={:?}, act_dim={}, iteration={})",
            a.obs_dim, a.hidden, a.act_dim, self.meta.iteration
        )
    }

    /// Pickle support (every protocol): the flat float32 parameters (little-endian bytes) and
    /// the metadata JSON, rebuilt by `_policy_from_state`.
    fn __reduce__<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        let bytes: Vec<u8> = self
            .pol
            .params()
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let f = py.import("pcm._pcm")?.getattr("_policy_from_state")?;
        (f, (PyBytes::new(py, &bytes), meta_json(&self.meta)?)).into_pyobject(py)
    }
}

/// Unpickle a `Policy` from its parameters' bytes and metadata JSON (see `Policy.__reduce__`).
#[pyfunction]
pub fn _policy_from_state(params: Vec<u8>, metadata: &str) -> PyResult<PyPolicy> {
    let meta: PolicyMeta = serde_json::from_str(metadata)
        .map_err(|e| PyValueError::new_err(format!("bad pickled policy metadata: {e}")))?;
    if !params.chunks_exact(4).remainder().is_empty() {
        return Err(PyValueError::new_err(
            "bad pickled policy parameters: not a whole number of float32 values",
        ));
    }
    let params: Vec<f32> = params
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    let pol = GaussianMlp::new(meta.arch.clone(), params).map_err(maml_err)?;
    Ok(PyPolicy::from_parts(pol, meta))
}
