//! Writing output files atomically: a temporary file in the same folder, renamed over the target only once it
//! is complete and flushed, so a crash or a full disk never leaves a half-written file (and a previous file at
//! that path stays intact).

use std::io::{BufWriter, Write};
use std::path::Path;

use anyhow::{Context, Result};
use tempfile::NamedTempFile;

/// Writes `path` atomically with what `fill` writes into the buffered writer it is given.
pub fn write_atomic(path: &Path, fill: impl FnOnce(&mut dyn Write) -> Result<()>) -> Result<()> {
    let mut out = BufWriter::new(temp_beside(path)?);
    fill(&mut out).with_context(|| format!("writing {}", path.display()))?;
    let tmp = out
        .into_inner()
        .map_err(|e| e.into_error())
        .with_context(|| format!("writing {}", path.display()))?;
    tmp.as_file()
        .sync_all()
        .with_context(|| format!("writing {}", path.display()))?;
    tmp.persist(path)
        .with_context(|| format!("renaming the finished file to {}", path.display()))?;
    Ok(())
}

/// Writes `path` atomically with a writer that wants a path of its own: `write` fills a temporary path in the
/// same folder, which is renamed over `path` once `write` succeeds (and removed otherwise).
pub fn write_atomic_with(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let tmp = temp_beside(path)?.into_temp_path();
    write(&tmp).with_context(|| format!("writing {}", path.display()))?;
    tmp.persist(path)
        .with_context(|| format!("renaming the finished file to {}", path.display()))?;
    Ok(())
}

/// Writes `bytes` to `path` atomically.
pub fn write_bytes_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic(path, |w| Ok(w.write_all(bytes)?))
}

/// Fails early, before hours of work, when `path` cannot be written: it is a folder, or its folder is missing
/// or not writable. Leaves nothing behind.
pub fn check_writable(path: &Path) -> Result<()> {
    temp_beside(path).map(drop)
}

/// A temporary file in the folder of `path` (so the final rename stays on one file system).
fn temp_beside(path: &Path) -> Result<NamedTempFile> {
    if path.is_dir() {
        return Err(crate::bad_input!(
            "{}: is a directory, expected a file path",
            path.display()
        ));
    }
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    if !dir.is_dir() {
        let what = if dir.exists() {
            "is not a folder"
        } else {
            "does not exist"
        };
        return Err(crate::bad_input!(
            "{}: cannot write there: {} {what}",
            path.display(),
            dir.display()
        ));
    }
    tempfile::Builder::new()
        .prefix(".topomap-")
        .suffix(".tmp")
        .tempfile_in(dir)
        .with_context(|| {
            format!(
                "{}: cannot create a file in {}",
                path.display(),
                dir.display()
            )
        })
}
