//! How a Rust error reaches Python.
//!
//! ```text
//! an OS error (io::Error with an errno) anywhere in the chain  → OSError(errno, message): FileNotFoundError, …
//! anything else the crates report                                → ValueError(message)
//! ```
//!
//! The message is the one the command line prints after `topomap: `. Inputs named by a path are checked
//! first with [`readable`], so that a missing or unreadable file raises the `OSError` Python's `open` would.

use std::error::Error as StdError;
use std::path::{Path, PathBuf};

use pyo3::exceptions::{PyOSError, PyValueError};
use pyo3::prelude::*;

/// An error of the io crate (anyhow, bad input or not) as a Python exception.
pub fn from_anyhow(err: anyhow::Error) -> PyErr {
    let message = format!("{err:#}");
    match err.chain().find_map(os_errno) {
        Some(errno) => PyOSError::new_err((errno, message)),
        None => PyValueError::new_err(message),
    }
}

/// An error of one of the library crates (mapper, model, classifier) as a Python exception.
pub fn from_error(err: impl StdError + Send + Sync + 'static) -> PyErr {
    from_anyhow(anyhow::Error::new(err))
}

/// A `ValueError` with this message.
pub fn value_error(message: impl Into<String>) -> PyErr {
    PyValueError::new_err(message.into())
}

/// Refuses `value` of the argument `name` outside `range` with ValueError: the ranges of the command line's
/// flags (`topomap::limits`), so that no argument sizes memory or work without bound.
pub fn limit(name: &str, value: usize, range: std::ops::RangeInclusive<usize>) -> PyResult<()> {
    if range.contains(&value) {
        return Ok(());
    }
    Err(value_error(format!(
        "{name}={value}: must be at least {} and at most {}",
        range.start(),
        range.end()
    )))
}

/// The errno of an OS error.
fn os_errno(err: &(dyn StdError + 'static)) -> Option<i32> {
    err.downcast_ref::<std::io::Error>()?.raw_os_error()
}

/// Refuses a path that does not exist or that cannot be opened, with the `OSError` of `open(path)`
/// (`FileNotFoundError`, `PermissionError`, …). A folder passes: the reader says what it expected instead.
pub fn readable(path: &Path) -> PyResult<()> {
    let opened = std::fs::metadata(path).and_then(|meta| {
        if meta.is_file() {
            std::fs::File::open(path).map(drop)
        } else {
            Ok(())
        }
    });
    opened.map_err(|e| os_error(&e, path))
}

/// Refuses an output path that is a folder (`IsADirectoryError`) or whose folder does not exist
/// (`FileNotFoundError`), as `open(path, "wb")` would. `-` is a file of that name here, not standard output as
/// on the command line: a library prints nothing.
pub fn writable(path: &Path) -> PyResult<PathBuf> {
    let path = if path.as_os_str() == "-" {
        Path::new(".").join("-")
    } else {
        path.to_owned()
    };
    if path.is_dir() {
        return Err(os_error(&std::io::Error::from_raw_os_error(EISDIR), &path));
    }
    let folder = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    if let Err(e) = std::fs::metadata(folder) {
        return Err(os_error(&e, folder));
    }
    Ok(path)
}

/// Linux's errno for "Is a directory".
const EISDIR: i32 = 21;

/// `OSError(errno, strerror, filename)`, which Python turns into the subclass of that errno.
fn os_error(err: &std::io::Error, path: &Path) -> PyErr {
    let errno = err.raw_os_error().unwrap_or(0);
    let text = err.to_string();
    // io::Error says "No such file or directory (os error 2)"; Python's strerror has no suffix.
    let strerror = match text.rfind(" (os error ") {
        Some(at) => text[..at].to_string(),
        None => text,
    };
    PyOSError::new_err((errno, strerror, path.display().to_string()))
}
