//! `pcm._pcm.read_log`: an MCAP log read by pcm-log's reader (which recovers cut-off files) into
//! per-topic columns of NumPy arrays.

use std::collections::BTreeMap;
use std::path::PathBuf;

use numpy::PyArray1;
use pcm_log::reader::{FileStatus, LogFile, ReadError};
use pyo3::exceptions::{PyFileNotFoundError, PyOSError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use serde_json::Value;

/// Map a reader error: a missing file → `FileNotFoundError`, other I/O → `OSError`, a bad file
/// → `ValueError`; every message names the file.
fn read_err(e: ReadError) -> PyErr {
    match &e {
        ReadError::Io { cause, .. } if cause.kind() == std::io::ErrorKind::NotFound => {
            PyFileNotFoundError::new_err(e.to_string())
        }
        ReadError::Io { .. } => PyOSError::new_err(e.to_string()),
        _ => PyValueError::new_err(e.to_string()),
    }
}

/// The columns of one topic: log times and every flattened field (missing values as `None`).
#[derive(Default)]
struct Topic {
    log_time: Vec<u64>,
    names: Vec<String>,
    columns: BTreeMap<String, Vec<Option<Value>>>,
}

impl Topic {
    fn push(&mut self, log_time: u64, fields: Vec<(String, Value)>) {
        let row = self.log_time.len();
        self.log_time.push(log_time);
        for (name, v) in fields {
            let col = self.columns.entry(name.clone()).or_insert_with(|| {
                self.names.push(name);
                vec![None; row]
            });
            // A repeated name in one message keeps the last value.
            col.truncate(row);
            col.push(Some(v));
        }
        for col in self.columns.values_mut() {
            col.resize(row + 1, None);
        }
    }
}

struct Read {
    topics: BTreeMap<String, Topic>,
    status: FileStatus,
    messages: u64,
}

fn read(path: &std::path::Path) -> Result<Read, ReadError> {
    let file = LogFile::open(path)?;
    let mut topics: BTreeMap<String, Topic> = BTreeMap::new();
    let mut it = file.messages();
    let mut messages = 0;
    for m in it.by_ref() {
        let m = m?;
        messages += 1;
        let mut fields = Vec::new();
        if m.channel.message_encoding == pcm_log::channels::MESSAGE_ENCODING {
            pcm_log::export::flatten("", &m.json()?, &mut fields);
        } else {
            fields.push((
                "data".to_string(),
                Value::String(pcm_log::channels::to_hex(&m.data)),
            ));
        }
        topics
            .entry(m.topic().to_string())
            .or_default()
            .push(m.log_time, fields);
    }
    let status = it.status().unwrap_or(FileStatus::Complete);
    Ok(Read {
        topics,
        status,
        messages,
    })
}

fn column<'py>(py: Python<'py>, values: &[Option<Value>]) -> PyResult<Bound<'py, PyAny>> {
    let numeric: Option<Vec<f64>> = values
        .iter()
        .map(|v| match v {
            None | Some(Value::Null) => Some(f64::NAN),
            Some(v) => pcm_log::export::numeric(v),
        })
        .collect();
    if let Some(nums) = numeric {
        return Ok(PyArray1::from_vec(py, nums).into_any());
    }
    let json = py.import("json")?;
    let list = PyList::empty(py);
    for v in values {
        match v {
            None | Some(Value::Null) => list.append(py.None())?,
            Some(Value::String(s)) => list.append(s)?,
            Some(other) => list.append(json.call_method1("loads", (other.to_string(),))?)?,
        }
    }
    py.import("numpy")?.call_method1("array", (list, "object"))
}

/// Read an MCAP log into `(topics, status)`: `topics` maps each topic to a dict of its
/// flattened fields (Foxglove message paths, e.g. `requested_kpa[0]`) as NumPy arrays (float64
/// where every value is numeric — non-finite markers and booleans included, a missing value
/// NaN — otherwise object arrays), plus `log_time` (uint64, ns); `status` is `None` for a
/// complete file or a dict `{at_byte, file_len, reason}` for a cut-off one (its messages up to
/// the cut are returned).
#[pyfunction]
pub fn read_log<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyAny>> {
    let r = py.detach(|| read(&path)).map_err(read_err)?;
    let out = PyDict::new(py);
    for (topic, t) in &r.topics {
        let d = PyDict::new(py);
        d.set_item("log_time", PyArray1::from_slice(py, &t.log_time))?;
        for name in &t.names {
            if name == "log_time" {
                continue;
            }
            d.set_item(name, column(py, &t.columns[name])?)?;
        }
        out.set_item(topic, d)?;
    }
    let status = match &r.status {
        FileStatus::Complete => py.None().into_bound(py),
        FileStatus::CutOff {
            at_byte,
            file_len,
            reason,
        } => {
            let s = PyDict::new(py);
            s.set_item("at_byte", at_byte)?;
            s.set_item("file_len", file_len)?;
            s.set_item("reason", reason)?;
            s.set_item("messages", r.messages)?;
            s.into_any()
        }
    };
    (out, status).into_pyobject(py).map(|t| t.into_any())
}
