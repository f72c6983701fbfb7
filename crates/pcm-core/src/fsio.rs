//! Writing output files so that a failure never leaves a partial file or destroys an old one.

use std::io::{self, BufWriter, Write};
use std::path::Path;

/// Write `path` atomically: `fill` writes into a temporary file in the same directory, which is
/// flushed, synced and renamed over `path` only if `fill` succeeded. On any error the temporary
/// file is removed and an existing `path` is left untouched.
///
/// The error message names the path.
pub fn write_atomic<F>(path: &Path, fill: F) -> io::Result<()>
where
    F: FnOnce(&mut dyn Write) -> io::Result<()>,
{
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let name = |e: io::Error| io::Error::new(e.kind(), format!("{}: {e}", path.display()));
    let tmp = tempfile::Builder::new()
        .prefix(".pcm-tmp-")
        .tempfile_in(dir)
        .map_err(name)?;
    let mut w = BufWriter::new(tmp);
    fill(&mut w).map_err(name)?;
    let tmp = w.into_inner().map_err(|e| name(e.into_error()))?;
    #[cfg(unix)]
    {
        // Temporary files are created 0600; an output file gets the usual 0644.
        use std::os::unix::fs::PermissionsExt;
        tmp.as_file()
            .set_permissions(std::fs::Permissions::from_mode(0o644))
            .map_err(name)?;
    }
    tmp.as_file().sync_all().map_err(name)?;
    tmp.persist(path).map_err(|e| name(e.error))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn failure_keeps_the_old_file_and_leaves_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out.csv");
        write_atomic(&path, |w| w.write_all(b"old")).unwrap();
        let err = write_atomic(&path, |w| {
            w.write_all(b"partial")?;
            Err(io::Error::other("boom"))
        })
        .unwrap_err();
        assert!(err.to_string().contains("out.csv"), "{err}");
        assert_eq!(std::fs::read(&path).unwrap(), b"old");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn unwritable_directory_is_an_error_naming_the_path() {
        let err = write_atomic(Path::new("/nonexistent-dir/x.csv"), |_| Ok(())).unwrap_err();
        assert!(err.to_string().contains("/nonexistent-dir/x.csv"), "{err}");
    }
}
