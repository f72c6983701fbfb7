//! Converting Python arguments (NumPy arrays, sequences) into fixed-size Rust arrays, and Rust
//! errors into Python exceptions — never a panic on user input.

use numpy::{PyArray1, PyArrayDyn, PyArrayMethods, PyUntypedArray, PyUntypedArrayMethods};
use pcm_core::DynamicsError;
use pcm_env::EnvError;
use pyo3::exceptions::{PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;

/// Map an environment error to a Python exception: bad input → `ValueError`, wrong call order
/// or a failing backend → `RuntimeError`.
pub fn env_err(e: EnvError) -> PyErr {
    match e {
        EnvError::NotReset { .. }
        | EnvError::EpisodeOver { .. }
        | EnvError::NoReachableTask { .. } => PyRuntimeError::new_err(e.to_string()),
        EnvError::Dynamics(d) => dyn_err(d),
        EnvError::Surrogate(s) => crate::surrogate::surrogate_err(s),
        _ => PyValueError::new_err(e.to_string()),
    }
}

/// Map a dynamics error: non-finite or mis-sized input → `ValueError`, a backend failure →
/// `RuntimeError`.
pub fn dyn_err(e: DynamicsError) -> PyErr {
    match e {
        DynamicsError::Backend(_) => PyRuntimeError::new_err(e.to_string()),
        _ => PyValueError::new_err(e.to_string()),
    }
}

fn shape_str(shape: &[usize]) -> String {
    match shape {
        [n] => format!("({n},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(|s| s.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// Copy a float array of any shape into `out` (row-major), checking the shape first.
/// Accepts float32 and float64 arrays (any memory layout); other dtypes are a `TypeError`.
fn copy_array(
    arr: &Bound<'_, PyUntypedArray>,
    what: &str,
    shape: &[usize],
    out: &mut [f64],
) -> PyResult<()> {
    if arr.shape() != shape {
        return Err(PyValueError::new_err(format!(
            "{what} must have shape {}, got shape {}",
            shape_str(shape),
            shape_str(arr.shape())
        )));
    }
    if let Ok(a) = arr.cast::<PyArrayDyn<f64>>() {
        let r = a
            .try_readonly()
            .map_err(|e| PyValueError::new_err(e.to_string()))?;
        match r.as_slice() {
            Ok(s) => out.copy_from_slice(s),
            Err(_) => (out.iter_mut().zip(r.as_array().iter())).for_each(|(o, v)| *o = *v),
        }
        return Ok(());
    }
    if let Ok(a) = arr.cast::<PyArrayDyn<f32>>() {
        let r = a
            .try_readonly()
            .map_err(|e| PyValueError::new_err(e.to_string()))?;
        // A contiguous array (the usual case) as a slice: a plain loop, not ndarray's strided
        // iterator.
        match r.as_slice() {
            Ok(s) => out.iter_mut().zip(s).for_each(|(o, v)| *o = f64::from(*v)),
            Err(_) => {
                (out.iter_mut().zip(r.as_array().iter())).for_each(|(o, v)| *o = f64::from(*v))
            }
        }
        return Ok(());
    }
    Err(PyTypeError::new_err(format!(
        "{what} must be a float32 or float64 array, got dtype {}",
        arr.dtype()
    )))
}

/// Read `out.len()` floats from `obj` with the given shape: a float32/float64 NumPy array, or
/// (for 1-D shapes) a sequence of numbers. Wrong shape → `ValueError`; wrong type or dtype →
/// `TypeError`. Non-finite values pass through (the caller rejects them with its own message).
pub fn read_floats(
    obj: &Bound<'_, PyAny>,
    what: &str,
    shape: &[usize],
    out: &mut [f64],
) -> PyResult<()> {
    debug_assert_eq!(shape.iter().product::<usize>(), out.len());
    if let Ok(arr) = obj.cast::<PyUntypedArray>() {
        return copy_array(arr, what, shape, out);
    }
    if shape.len() == 1 {
        if obj.is_instance_of::<pyo3::types::PyString>()
            || obj.is_instance_of::<pyo3::types::PyBytes>()
        {
            return Err(PyTypeError::new_err(format!(
                "{what} must be a float array of shape {}, got a string",
                shape_str(shape)
            )));
        }
        if let Ok(v) = obj.extract::<Vec<f64>>() {
            if v.len() != out.len() {
                return Err(PyValueError::new_err(format!(
                    "{what} must have shape {}, got a sequence of length {}",
                    shape_str(shape),
                    v.len()
                )));
            }
            out.copy_from_slice(&v);
            return Ok(());
        }
    } else if let Ok(rows) = obj.extract::<Vec<Vec<f64>>>() {
        let cols = shape[1];
        if rows.len() != shape[0] || rows.iter().any(|r| r.len() != cols) {
            return Err(PyValueError::new_err(format!(
                "{what} must have shape {}, got nested sequences of another shape",
                shape_str(shape)
            )));
        }
        for (chunk, r) in out.chunks_mut(cols).zip(&rows) {
            chunk.copy_from_slice(r);
        }
        return Ok(());
    }
    Err(PyTypeError::new_err(format!(
        "{what} must be a float32/float64 array of shape {}, got {}",
        shape_str(shape),
        obj.get_type()
            .name()
            .map_or_else(|_| "an unknown type".to_string(), |n| n.to_string())
    )))
}

/// Read a 3-vector (a position in mm).
pub fn read3(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<[f64; 3]> {
    let mut v = [0.0; 3];
    read_floats(obj, what, &[3], &mut v)?;
    Ok(v)
}

/// Read a 6-vector (pressures in kPa, an action).
pub fn read6(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<[f64; 6]> {
    let mut v = [0.0; 6];
    read_floats(obj, what, &[6], &mut v)?;
    Ok(v)
}

/// A fresh float64 NumPy array of `values`.
pub fn array<'py>(py: Python<'py>, values: &[f64]) -> Bound<'py, PyArray1<f64>> {
    PyArray1::from_slice(py, values)
}

/// A configuration given as a Python dict (or `None`), as JSON text for serde: the dict goes
/// through `json.dumps`, so unknown fields and wrong types are reported by the Rust side with
/// the field's name.
pub fn config_json(obj: Option<&Bound<'_, PyAny>>, what: &str) -> PyResult<Option<String>> {
    let Some(obj) = obj else { return Ok(None) };
    if obj.is_none() {
        return Ok(None);
    }
    if !obj.is_instance_of::<pyo3::types::PyDict>() {
        return Err(PyTypeError::new_err(format!(
            "{what} must be a dict of field names to values, got {}",
            obj.get_type()
                .name()
                .map_or_else(|_| "an unknown type".to_string(), |n| n.to_string())
        )));
    }
    let json = obj.py().import("json")?;
    let text = json
        .call_method1("dumps", (obj,))
        .map_err(|e| PyValueError::new_err(format!("{what}: {e}")))?;
    Ok(Some(text.extract::<String>()?))
}

/// `reset` of a single-arm Python model: settle `arm` at `pressures` (kPa; default all 0) with
/// noise seed `seed`, and return the position (mm) as a fresh array.
pub fn reset_arm<'py>(
    py: Python<'py>,
    arm: &mut impl pcm_core::Dynamics,
    pressures: Option<&Bound<'py, PyAny>>,
    seed: u64,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let p = pressures
        .map(|p| read6(p, "pressures"))
        .transpose()?
        .unwrap_or([0.0; 6]);
    let x = arm.reset(&p, seed).map_err(dyn_err)?;
    Ok(array(py, &x))
}

/// `step` of a single-arm Python model: one control period under `command` (kPa); returns the
/// position (mm) as a fresh array.
pub fn step_arm<'py>(
    py: Python<'py>,
    arm: &mut impl pcm_core::Dynamics,
    command: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let c = read6(command, "command")?;
    let x = arm.step(&c).map_err(dyn_err)?;
    Ok(array(py, &x))
}
