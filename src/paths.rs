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

/// Write the PNG `out` atomically: `draw` renders into a temporary file next to `out` (plotters'
/// bitmap backend writes to a path), which gets the usual 0644 and is renamed over `out` only if
/// `draw` succeeded. A failure never leaves a partial PNG or destroys an old one.
pub fn write_png_atomic(
    out: &Path,
    draw: impl FnOnce(&Path) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    use anyhow::Context;
    let dir = match out.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let tmp = tempfile::Builder::new()
        .prefix(".pcm-tmp-")
        .suffix(".png")
        .tempfile_in(dir)
        .with_context(|| format!("cannot create a temporary file next to {}", out.display()))?;
    draw(tmp.path())?;
    // tempfile creates 0600; a figure is for sharing.
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(tmp.path(), std::fs::Permissions::from_mode(0o644))
            .with_context(|| format!("cannot set permissions of {}", out.display()))?;
    }
    tmp.persist(out)
        .with_context(|| format!("cannot write {}", out.display()))?;
    Ok(())
}
