//! Checks on output paths, made before any long work starts.

use anyhow::bail;
use std::path::Path;

/// Fail early, before any work, when `path` cannot be written: its directory must exist and
/// the path must not be a directory. `what` names the file in the message ("dataset", "log").
pub fn check_output_path(path: &Path, what: &str) -> anyhow::Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    if !dir.is_dir() {
        bail!(
            "cannot write {what} {}: directory {} does not exist",
            path.display(),
            dir.display()
        );
    }
    if path.is_dir() {
        bail!("cannot write {what} {}: it is a directory", path.display());
    }
    Ok(())
}
