//! Python binding of pcm.
use pyo3::prelude::*;

/// The native core of the `pcm` Python package.
#[pymodule]
fn _pcm(_m: &Bound<'_, PyModule>) -> PyResult<()> {
    Ok(())
}
