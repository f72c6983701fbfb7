//! Motor-babbling datasets: pressure commands and measured tip positions per control period,
//! stored as CSV with the columns `t,u11,u12,u13,u21,u22,u23,x,y,z` (SPEC §4).
//!
//! Row k holds the time t_k (s), the command u_k (kPa) sent at t_k and held for one control
//! period, and the tip position x_k (mm) measured at t_k, before u_k takes effect. A model
//! of eq. 19 therefore predicts x_{k+1} from rows k−T..k.

#![forbid(unsafe_code)]

pub mod mcap;

use pcm_core::fsio::write_atomic;
use pcm_core::{Position, Pressures, N_MUSCLES};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// The CSV header, in order.
pub const CSV_COLUMNS: [&str; 10] = ["t", "u11", "u12", "u13", "u21", "u22", "u23", "x", "y", "z"];

/// Errors reading a dataset; each names the file and, where there is one, the line and column.
#[derive(Debug, Error)]
pub enum DatasetError {
    /// The file could not be opened or read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The header is not the expected one.
    #[error("{path}: line 1: header is `{found}`, expected `{}`", CSV_COLUMNS.join(","))]
    Header {
        /// The file.
        path: PathBuf,
        /// The header found.
        found: String,
    },
    /// A row has the wrong number of fields.
    #[error("{path}: line {line}: {found} fields, expected {}", CSV_COLUMNS.len())]
    FieldCount {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// Number of fields found.
        found: usize,
    },
    /// A field is not a number, or not a finite one.
    #[error("{path}: line {line}, column `{column}`: `{value}` is not a finite number")]
    Value {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// Column name.
        column: &'static str,
        /// The text found.
        value: String,
    },
    /// Time does not increase.
    #[error("{path}: line {line}: t = {t} does not increase (previous {previous})")]
    Time {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// The time found.
        t: f64,
        /// The time on the previous row.
        previous: f64,
    },
    /// The file has a header but no rows.
    #[error("{path}: no data rows")]
    Empty {
        /// The file.
        path: PathBuf,
    },
}

/// One row of a dataset.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Time (s).
    pub t: f64,
    /// Commanded pressures (kPa).
    pub u: Pressures,
    /// Measured tip position (mm).
    pub x: Position,
}

/// A babbling dataset, column-wise.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Dataset {
    /// Times (s), increasing.
    pub t: Vec<f64>,
    /// Commanded pressures (kPa).
    pub u: Vec<Pressures>,
    /// Measured tip positions (mm).
    pub x: Vec<Position>,
}

impl Dataset {
    /// Number of rows.
    pub fn len(&self) -> usize {
        self.t.len()
    }

    /// True when there are no rows.
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }

    /// Append a row.
    pub fn push(&mut self, s: Sample) {
        self.t.push(s.t);
        self.u.push(s.u);
        self.x.push(s.x);
    }

    /// Row `i`.
    pub fn sample(&self, i: usize) -> Sample {
        Sample {
            t: self.t[i],
            u: self.u[i],
            x: self.x[i],
        }
    }

    /// Rows `range` as a new dataset.
    pub fn slice(&self, range: std::ops::Range<usize>) -> Dataset {
        Dataset {
            t: self.t[range.clone()].to_vec(),
            u: self.u[range.clone()].to_vec(),
            x: self.x[range].to_vec(),
        }
    }

    /// Split into a training block (the first ⌊fraction·n⌋ rows) and a validation block (the
    /// rest): contiguous, never shuffled, so no validation window overlaps a training one.
    pub fn split(&self, train_fraction: f64) -> (Dataset, Dataset) {
        let n = self.len();
        let k = ((n as f64) * train_fraction.clamp(0.0, 1.0)).floor() as usize;
        (self.slice(0..k), self.slice(k..n))
    }

    /// Read a CSV file; see [`Dataset::from_reader`].
    pub fn read_csv(path: &Path) -> Result<Dataset, DatasetError> {
        let io = |source| DatasetError::Io {
            path: path.to_path_buf(),
            source,
        };
        let file = std::fs::File::open(path).map_err(io)?;
        Self::from_reader(BufReader::new(file), path)
    }

    /// Parse CSV text with the exact header [`CSV_COLUMNS`]; `path` names the source in errors.
    /// Blank lines are skipped; every value must be a finite number and t must increase.
    pub fn from_reader<R: BufRead>(reader: R, path: &Path) -> Result<Dataset, DatasetError> {
        let p = || path.to_path_buf();
        let mut lines = reader.lines().enumerate();
        let header = match lines.next() {
            Some((_, line)) => line.map_err(|source| DatasetError::Io { path: p(), source })?,
            None => return Err(DatasetError::Empty { path: p() }),
        };
        let found: Vec<&str> = header
            .trim()
            .trim_start_matches('\u{feff}')
            .split(',')
            .map(str::trim)
            .collect();
        if found != CSV_COLUMNS {
            return Err(DatasetError::Header {
                path: p(),
                found: header.trim().to_string(),
            });
        }
        let mut ds = Dataset::default();
        for (idx, line) in lines {
            let line = line.map_err(|source| DatasetError::Io { path: p(), source })?;
            let lineno = idx + 1;
            if line.trim().is_empty() {
                continue;
            }
            let fields: Vec<&str> = line.split(',').map(str::trim).collect();
            if fields.len() != CSV_COLUMNS.len() {
                return Err(DatasetError::FieldCount {
                    path: p(),
                    line: lineno,
                    found: fields.len(),
                });
            }
            let mut v = [0.0; 10];
            for (k, f) in fields.iter().enumerate() {
                v[k] = f
                    .parse::<f64>()
                    .ok()
                    .filter(|x| x.is_finite())
                    .ok_or_else(|| DatasetError::Value {
                        path: p(),
                        line: lineno,
                        column: CSV_COLUMNS[k],
                        value: f.to_string(),
                    })?;
            }
            if let Some(&prev) = ds.t.last() {
                if v[0] <= prev {
                    return Err(DatasetError::Time {
                        path: p(),
                        line: lineno,
                        t: v[0],
                        previous: prev,
                    });
                }
            }
            ds.push(Sample {
                t: v[0],
                u: std::array::from_fn(|i| v[1 + i]),
                x: [v[1 + N_MUSCLES], v[2 + N_MUSCLES], v[3 + N_MUSCLES]],
            });
        }
        if ds.is_empty() {
            return Err(DatasetError::Empty { path: p() });
        }
        Ok(ds)
    }

    /// Write CSV text (fixed precision, so equal datasets give identical bytes).
    pub fn write_to(&self, w: &mut dyn Write) -> std::io::Result<()> {
        writeln!(w, "{}", CSV_COLUMNS.join(","))?;
        for i in 0..self.len() {
            let u = &self.u[i];
            let x = &self.x[i];
            writeln!(
                w,
                "{:.4},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.4},{:.4},{:.4}",
                self.t[i], u[0], u[1], u[2], u[3], u[4], u[5], x[0], x[1], x[2]
            )?;
        }
        Ok(())
    }

    /// Write the CSV file atomically (temporary file, then rename).
    pub fn write_csv(&self, path: &Path) -> std::io::Result<()> {
        write_atomic(path, |w| self.write_to(w))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Dataset, DatasetError> {
        Dataset::from_reader(text.as_bytes(), Path::new("data.csv"))
    }

    const HEADER: &str = "t,u11,u12,u13,u21,u22,u23,x,y,z\n";

    #[test]
    fn round_trip_through_csv() {
        let mut ds = Dataset::default();
        for k in 0..5 {
            ds.push(Sample {
                t: k as f64 / 8.0,
                u: [k as f64; 6],
                x: [1.5, -2.25, 830.0 - k as f64],
            });
        }
        let mut buf = Vec::new();
        ds.write_to(&mut buf).unwrap();
        let back = parse(std::str::from_utf8(&buf).unwrap()).unwrap();
        assert_eq!(back, ds);
        let (a, b) = ds.split(0.8);
        assert_eq!((a.len(), b.len()), (4, 1));
        assert_eq!(b.t[0], ds.t[4]);
    }

    proptest::proptest! {
        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(proptest::num::u8::ANY, 0..400)) {
            let _ = Dataset::from_reader(&bytes[..], Path::new("fuzz.csv"));
        }

        #[test]
        fn arbitrary_rows_after_a_valid_header_never_panic(body in "[-0-9.,eEnaNIf \n]{0,300}") {
            let text = format!("{HEADER}{body}");
            if let Ok(ds) = parse(&text) {
                proptest::prop_assert!(ds.x.iter().flatten().all(|v| v.is_finite()));
            }
        }
    }

    #[test]
    fn bad_files_name_the_problem() {
        let cases: [(&str, &str); 7] = [
            ("", "no data rows"),
            ("t,u11,u12,u13,u21,u22,x,y,z\n0,1,2,3,4,5,6,7,8\n", "header"),
            ("time,u11,u12,u13,u21,u22,u23,x,y,z\n", "header"),
            (&format!("{HEADER}0,1,2,3,4,5,6,7,8\n"), "line 2: 9 fields"),
            (
                &format!("{HEADER}0,1,2,abc,4,5,6,7,8,9\n"),
                "column `u13`: `abc`",
            ),
            (
                &format!("{HEADER}0,1,2,3,4,5,6,7,NaN,9\n"),
                "column `y`: `NaN`",
            ),
            (
                &format!("{HEADER}0,1,2,3,4,5,6,7,8,9\n0,1,2,3,4,5,6,7,8,9\n"),
                "line 3: t = 0 does not increase",
            ),
        ];
        for (text, expected) in cases {
            let err = parse(text).unwrap_err().to_string();
            assert!(
                err.contains("data.csv") && err.contains(expected),
                "{err:?} should mention {expected:?}"
            );
        }
        assert!(parse(&format!("{HEADER}inf,1,2,3,4,5,6,7,8,9\n")).is_err());
        assert!(Dataset::read_csv(Path::new("/nonexistent/data.csv")).is_err());
    }
}
