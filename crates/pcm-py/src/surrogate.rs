//! `pcm.Surrogate`: the LSTM surrogate for users who want the model directly (load, predict,
//! step), and the error mapping of its files.

use std::path::PathBuf;

use numpy::{PyArray1, PyArray2, PyArrayMethods};
use pcm_core::Dynamics;
use pcm_surrogate::io::{JSON_FILE, WEIGHTS_FILE};
use pcm_surrogate::model::RawWindow;
use pcm_surrogate::{Surrogate, SurrogateError, SurrogateModel, Variant, WINDOW};
use pyo3::exceptions::{PyFileNotFoundError, PyOSError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyTuple};

use crate::convert::{read_floats, reset_arm, step_arm};

/// Map a surrogate error: a missing file → `FileNotFoundError`, other I/O → `OSError`, a bad
/// file or configuration → `ValueError`; the message names the file.
pub fn surrogate_err(e: SurrogateError) -> PyErr {
    match &e {
        SurrogateError::Io { cause, .. } if cause.kind() == std::io::ErrorKind::NotFound => {
            PyFileNotFoundError::new_err(e.to_string())
        }
        SurrogateError::Io { .. } => PyOSError::new_err(e.to_string()),
        _ => PyValueError::new_err(e.to_string()),
    }
}

/// The LSTM surrogate of the arm (SPEC §5): positions in mm, pressures in kPa.
#[pyclass(module = "pcm._pcm", name = "Surrogate")]
pub struct PySurrogate {
    pub(crate) arm: Surrogate,
}

#[pymethods]
impl PySurrogate {
    /// Load `DIR/surrogate.safetensors` and `DIR/surrogate.json`.
    #[staticmethod]
    fn load(py: Python<'_>, dir: PathBuf) -> PyResult<Self> {
        let arm = py.detach(|| Surrogate::load(&dir)).map_err(surrogate_err)?;
        Ok(Self { arm })
    }

    /// A model with random weights (PyTorch's default initialisation, seeded) and identity
    /// normalisation — only for tests and speed measurements, not for predictions.
    #[staticmethod]
    #[pyo3(signature = (hidden = 200, variant = "pressures", seed = 0))]
    fn untrained(hidden: usize, variant: &str, seed: u64) -> PyResult<Self> {
        let variant = match variant {
            "pressures" => Variant::Pressures,
            "narx" => Variant::Narx,
            other => {
                return Err(PyValueError::new_err(format!(
                    "variant = {other:?}: expected \"pressures\" or \"narx\""
                )))
            }
        };
        if hidden == 0 {
            return Err(PyValueError::new_err("hidden must be ≥ 1"));
        }
        Ok(Self {
            arm: Surrogate::new(SurrogateModel::untrained(variant, hidden, seed)),
        })
    }

    /// Train a surrogate on `dataset` (a `pcm.Dataset`, or the path of a CSV or MCAP babbling
    /// dataset) as `pcm train-dynamics` does; see `pcm.pipeline.train_surrogate` (this forwards
    /// to it) for `config`, `progress` and the fields.
    #[staticmethod]
    #[pyo3(signature = (dataset, *, config = None, progress = None, **fields))]
    fn train<'py>(
        py: Python<'py>,
        dataset: &Bound<'py, PyAny>,
        config: Option<&Bound<'py, PyAny>>,
        progress: Option<&Bound<'py, PyAny>>,
        fields: Option<&Bound<'py, pyo3::types::PyDict>>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let kwargs = pyo3::types::PyDict::new(py);
        kwargs.set_item("config", config)?;
        kwargs.set_item("progress", progress)?;
        if let Some(f) = fields {
            kwargs.update(f.as_mapping())?;
        }
        py.import("pcm.pipeline")?
            .getattr("train_surrogate")?
            .call((dataset,), Some(&kwargs))
    }

    /// Save the model to `dir` (created if needed; files written atomically).
    fn save(&self, py: Python<'_>, dir: PathBuf) -> PyResult<()> {
        std::fs::create_dir_all(&dir)
            .map_err(|e| PyOSError::new_err(format!("{}: {e}", dir.display())))?;
        let arm = &self.arm;
        py.detach(|| arm.save(&dir)).map_err(surrogate_err)
    }

    /// The metadata record (architecture, variant, normalisation, units, training) as a dict.
    #[getter]
    fn metadata<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let text = serde_json::to_string(&self.arm.model().meta)
            .map_err(|e| PyValueError::new_err(e.to_string()))?;
        py.import("json")?.call_method1("loads", (text,))
    }

    /// Control period dt (s).
    #[getter]
    fn dt(&self) -> f64 {
        self.arm.dt()
    }

    /// Upper pressure limit p_max (kPa).
    #[getter]
    fn p_max(&self) -> f64 {
        self.arm.p_max()
    }

    /// Pickle support: the model's two files (weights and metadata) as bytes; unpickling loads
    /// them back (the open-loop state starts afresh: call `reset`).
    fn __reduce__<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        let arm = &self.arm;
        let (w, j) = py.detach(|| {
            let dir = ScratchDir::new()?;
            arm.save(&dir.0).map_err(surrogate_err)?;
            let read = |name: &str| {
                let p = dir.0.join(name);
                std::fs::read(&p).map_err(|e| PyOSError::new_err(format!("{}: {e}", p.display())))
            };
            Ok::<_, PyErr>((read(WEIGHTS_FILE)?, read(JSON_FILE)?))
        })?;
        let f = py.import("pcm._pcm")?.getattr("_surrogate_from_files")?;
        (f, (PyBytes::new(py, &w), PyBytes::new(py, &j))).into_pyobject(py)
    }

    /// Settle at `pressures` (kPa, default all 0); returns the position (mm).
    #[pyo3(signature = (pressures = None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        pressures: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        reset_arm(py, &mut self.arm, pressures, 0)
    }

    /// One control period open loop under `command` (kPa); returns the predicted position (mm).
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        command: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        step_arm(py, &mut self.arm, command)
    }

    /// Predict x_{k+1} (mm) from windows of rows k−3..k: `pressures` of shape (N, 4, 6) (kPa)
    /// and `positions` (N, 4, 3) (mm; ignored by the pressures-only variant). Returns (N, 3).
    fn predict<'py>(
        &self,
        py: Python<'py>,
        pressures: &Bound<'py, PyAny>,
        positions: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let n = leading_len(pressures)?;
        let mut u = vec![0.0; n * WINDOW * 6];
        let mut x = vec![0.0; n * WINDOW * 3];
        read_floats(pressures, "pressures", &[n, WINDOW, 6], &mut u)?;
        read_floats(positions, "positions", &[n, WINDOW, 3], &mut x)?;
        if !u.iter().chain(&x).all(|v| v.is_finite()) {
            return Err(PyValueError::new_err("non-finite pressures or positions"));
        }
        let windows: Vec<RawWindow> = (0..n)
            .map(|w| {
                let mut win: RawWindow = ([[0.0; 6]; WINDOW], [[0.0; 3]; WINDOW]);
                for t in 0..WINDOW {
                    let o = (w * WINDOW + t) * 6;
                    win.0[t].copy_from_slice(&u[o..o + 6]);
                    let o = (w * WINDOW + t) * 3;
                    win.1[t].copy_from_slice(&x[o..o + 3]);
                }
                win
            })
            .collect();
        let model = self.arm.model();
        let result = py.detach(|| {
            let mut ws = model.workspace(n);
            let (mut inputs, mut out, mut res) = (Vec::new(), Vec::new(), Vec::new());
            model.predict(&windows, &mut ws, &mut inputs, &mut out, &mut res);
            res
        });
        let flat: Vec<f64> = result.iter().flatten().copied().collect();
        PyArray1::from_vec(py, flat).reshape([n, 3])
    }
}

fn leading_len(obj: &Bound<'_, PyAny>) -> PyResult<usize> {
    obj.len().map_err(|_| {
        pyo3::exceptions::PyTypeError::new_err("pressures must be an array of shape (N, 4, 6)")
    })
}

/// A private directory under the system's temporary directory, removed on drop.
struct ScratchDir(PathBuf);

impl ScratchDir {
    fn new() -> PyResult<Self> {
        use std::sync::atomic::{AtomicU64, Ordering};
        static NEXT: AtomicU64 = AtomicU64::new(0);
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.subsec_nanos());
        let dir = std::env::temp_dir().join(format!(
            "pcm-pickle-{}-{}-{nanos}",
            std::process::id(),
            NEXT.fetch_add(1, Ordering::Relaxed)
        ));
        std::fs::create_dir(&dir)
            .map_err(|e| PyOSError::new_err(format!("{}: {e}", dir.display())))?;
        Ok(Self(dir))
    }
}

impl Drop for ScratchDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Unpickle a `Surrogate` from its two files' bytes (see `Surrogate.__reduce__`).
#[pyfunction]
pub fn _surrogate_from_files(
    py: Python<'_>,
    weights: Vec<u8>,
    metadata: Vec<u8>,
) -> PyResult<PySurrogate> {
    let arm = py.detach(|| {
        let dir = ScratchDir::new()?;
        for (name, bytes) in [(WEIGHTS_FILE, &weights), (JSON_FILE, &metadata)] {
            let p = dir.0.join(name);
            std::fs::write(&p, bytes)
                .map_err(|e| PyOSError::new_err(format!("{}: {e}", p.display())))?;
        }
        Surrogate::load(&dir.0).map_err(surrogate_err)
    })?;
    Ok(PySurrogate { arm })
}
