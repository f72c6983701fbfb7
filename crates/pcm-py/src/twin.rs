//! `pcm.Twin` and `pcm.TaskDistribution`: the physics twin and the task distribution for users
//! who want the models directly.

use numpy::{PyArray1, PyArray2, PyArrayMethods};
use pcm_core::Dynamics;
use pcm_env::TaskDistribution;
use pcm_twin::ik::{is_reachable, solve_ik, IkOptions};
use pcm_twin::{Twin, TwinConfig};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyTuple;

use crate::backend::twin_config;
use crate::convert::{array, config_json, env_err, read3, read6, reset_arm, step_arm};

/// The physics twin of the two-section arm (SPEC §3). Positions in mm, pressures in kPa.
#[pyclass(module = "pcm._pcm", name = "Twin")]
pub struct PyTwin {
    pub(crate) twin: Twin,
}

#[pymethods]
impl PyTwin {
    #[new]
    #[pyo3(signature = (config = None))]
    fn new(config: Option<&Bound<'_, PyAny>>) -> PyResult<Self> {
        let cfg = twin_config(config_json(config, "config")?.as_deref())?;
        let twin = Twin::new(cfg).map_err(|e| PyValueError::new_err(e.to_string()))?;
        Ok(Self { twin })
    }

    /// The configuration (every field, SPEC §3 units in the names) as a dict.
    #[getter]
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let text = serde_json::to_string(self.twin.config())
            .map_err(|e| PyValueError::new_err(e.to_string()))?;
        py.import("json")?.call_method1("loads", (text,))
    }

    /// Pickle support: a twin pickles as its configuration (unpickled at rest: call `reset`
    /// with a seed, which gives the same steps as the original after the same `reset`).
    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyTuple>> {
        let cfg = slf.borrow().config(slf.py())?;
        (slf.get_type(), (cfg,)).into_pyobject(slf.py())
    }

    /// Control period dt (s).
    #[getter]
    fn dt(&self) -> f64 {
        self.twin.dt()
    }

    /// Upper pressure limit p_max (kPa).
    #[getter]
    fn p_max(&self) -> f64 {
        self.twin.p_max()
    }

    /// Settle at `pressures` (default all 0) and reseed the sensor noise; returns the measured tip.
    #[pyo3(signature = (pressures = None, seed = 0))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        pressures: Option<&Bound<'py, PyAny>>,
        seed: u64,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        reset_arm(py, &mut self.twin, pressures, seed)
    }

    /// Advance one control period under the pressure set-points `command` (kPa, clamped to
    /// [0, p_max]); returns the measured tip (mm).
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        command: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        step_arm(py, &mut self.twin, command)
    }

    /// Forward kinematics: the quasi-static tip (mm) at `pressures` (kPa) — no lag, hysteresis
    /// or noise.
    fn static_tip<'py>(
        &self,
        py: Python<'py>,
        pressures: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let p = read6(pressures, "pressures")?;
        if !p.iter().all(|v| v.is_finite()) {
            return Err(PyValueError::new_err(format!(
                "non-finite pressures: {p:?}"
            )));
        }
        Ok(array(py, &self.twin.static_tip(&p)))
    }

    /// The current noise-free tip (mm).
    fn true_tip<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        array(py, &self.twin.true_tip())
    }

    /// The actual muscle pressures (kPa) after lag and delay.
    fn pressures<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        array(py, &self.twin.pressures())
    }

    /// Static inverse kinematics over the six pressures in [0, p_max]: returns
    /// (pressures kPa, tip mm, error mm).
    #[pyo3(signature = (target, restarts = 8, max_iterations = 60, tolerance_mm = 0.01, seed = 0))]
    fn inverse_kinematics<'py>(
        &self,
        py: Python<'py>,
        target: &Bound<'py, PyAny>,
        restarts: usize,
        max_iterations: usize,
        tolerance_mm: f64,
        seed: u64,
    ) -> PyResult<Bound<'py, PyTuple>> {
        let t = finite_target(target)?;
        let opts = IkOptions {
            restarts,
            max_iterations,
            tolerance_mm,
            seed,
        };
        let cfg = self.twin.config().clone();
        let sol = py.detach(|| solve_ik(&cfg, &t, &opts));
        (
            array(py, &sol.pressures),
            array(py, &sol.position),
            sol.error_mm,
        )
            .into_pyobject(py)
    }

    /// Whether `target` (mm) is statically reachable within `tol_mm`.
    #[pyo3(signature = (target, tol_mm = 0.5))]
    fn is_reachable(
        &self,
        py: Python<'_>,
        target: &Bound<'_, PyAny>,
        tol_mm: f64,
    ) -> PyResult<bool> {
        let t = finite_target(target)?;
        let cfg = self.twin.config().clone();
        Ok(py.detach(|| is_reachable(&cfg, &t, tol_mm)))
    }
}

fn finite_target(target: &Bound<'_, PyAny>) -> PyResult<[f64; 3]> {
    let t = read3(target, "target")?;
    if t.iter().all(|v| v.is_finite()) {
        Ok(t)
    } else {
        Err(PyValueError::new_err(format!("non-finite target: {t:?}")))
    }
}

/// The task distribution p(T): targets uniform over a box, statically reachable ones only.
#[pyclass(module = "pcm._pcm", name = "TaskDistribution")]
pub struct PyTaskDistribution {
    dist: TaskDistribution,
    workspace: TwinConfig,
}

#[pymethods]
impl PyTaskDistribution {
    #[new]
    #[pyo3(signature = (x_mm = (-200.0, 200.0), y_mm = (-200.0, 200.0), z_mm = (630.0, 830.0),
        tolerance_mm = 0.5, twin_config = None))]
    fn new(
        x_mm: (f64, f64),
        y_mm: (f64, f64),
        z_mm: (f64, f64),
        tolerance_mm: f64,
        twin_config: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let dist = TaskDistribution {
            x_mm: [x_mm.0, x_mm.1],
            y_mm: [y_mm.0, y_mm.1],
            z_mm: [z_mm.0, z_mm.1],
            tolerance_mm,
            ..TaskDistribution::default()
        };
        dist.validate().map_err(env_err)?;
        Ok(Self {
            dist,
            workspace: crate::backend::twin_config(
                config_json(twin_config, "twin_config")?.as_deref(),
            )?,
        })
    }

    /// Pickle support: the constructor's arguments.
    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyTuple>> {
        let py = slf.py();
        let me = slf.borrow();
        let d = &me.dist;
        let text = serde_json::to_string(&me.workspace)
            .map_err(|e| PyValueError::new_err(e.to_string()))?;
        let ws = py.import("json")?.call_method1("loads", (text,))?;
        let args = (
            (d.x_mm[0], d.x_mm[1]),
            (d.y_mm[0], d.y_mm[1]),
            (d.z_mm[0], d.z_mm[1]),
            d.tolerance_mm,
            ws,
        );
        (slf.get_type(), args).into_pyobject(py)
    }

    /// The box bounds ((x_lo, x_hi), (y_lo, y_hi), (z_lo, z_hi)) in mm.
    #[getter]
    fn bounds(&self) -> ((f64, f64), (f64, f64), (f64, f64)) {
        let d = &self.dist;
        (
            (d.x_mm[0], d.x_mm[1]),
            (d.y_mm[0], d.y_mm[1]),
            (d.z_mm[0], d.z_mm[1]),
        )
    }

    /// `n` reachable targets drawn with `seed`, as an (n, 3) float64 array in mm.
    #[pyo3(signature = (n, seed = 0))]
    fn sample<'py>(
        &self,
        py: Python<'py>,
        n: usize,
        seed: u64,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let (dist, ws) = (&self.dist, &self.workspace);
        let tasks = py.detach(|| dist.sample(ws, n, seed)).map_err(env_err)?;
        let flat: Vec<f64> = tasks.iter().flat_map(|t| t.target).collect();
        PyArray1::from_vec(py, flat).reshape([n, 3])
    }

    /// Whether `target` lies inside the box.
    fn contains(&self, target: &Bound<'_, PyAny>) -> PyResult<bool> {
        Ok(self.dist.contains(&read3(target, "target")?))
    }

    /// Whether `target` is statically reachable (within the tolerance).
    fn is_reachable(&self, py: Python<'_>, target: &Bound<'_, PyAny>) -> PyResult<bool> {
        let t = finite_target(target)?;
        let (dist, ws) = (&self.dist, &self.workspace);
        Ok(py.detach(|| dist.is_reachable(ws, &t)))
    }
}
