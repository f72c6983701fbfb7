//! What the benchmark examples of this crate share (a module, not an example: it has no
//! `main.rs`).

/// The median of `v` (the upper of the two middle values for an even count).
///
/// # Panics
/// If `v` is empty.
pub fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The first command-line argument as a count of rounds (at least 1), or `default`.
#[allow(dead_code)] // not every example takes a count of rounds
pub fn rounds_arg(default: usize) -> usize {
    std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(default)
        .max(1)
}
