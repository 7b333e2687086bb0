//! The crate's one error type: every variant names the file (or URL) and what was wrong in it.

use std::path::PathBuf;

/// Everything that can go wrong reading, converting, writing or downloading weights.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The operating system refused a file operation.
    #[error("{path:?}: {action}: {source}")]
    Io {
        /// The file or folder concerned.
        path: PathBuf,
        /// What was being done (`reading`, `creating a temporary file`, ...).
        action: &'static str,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The file is not in any format this crate reads (empty, unknown magic bytes, ...).
    #[error("{path:?}: {reason}")]
    Format {
        /// The file.
        path: PathBuf,
        /// Why it was not recognised.
        reason: String,
    },
    /// The pickle stream is malformed: unknown or truncated opcode, stack underflow, missing memo entry, ...
    #[error("{path:?}: pickle at byte {offset}: {reason}")]
    Pickle {
        /// The file.
        path: PathBuf,
        /// Byte offset of the offending opcode in the pickle stream (in the file for the legacy format,
        /// in the `data.pkl` entry for the zip format).
        offset: u64,
        /// What was wrong.
        reason: String,
    },
    /// The pickle names a global that a `state_dict` does not need; it is never imported or called.
    #[error(
        "{path:?}: pickle at byte {offset}: global {module}.{name} is not allowed \
         (only OrderedDict, torch tensor rebuild functions and torch storage types are)"
    )]
    ForbiddenGlobal {
        /// The file.
        path: PathBuf,
        /// Byte offset of the GLOBAL / STACK_GLOBAL opcode.
        offset: u64,
        /// The global's module, e.g. `posix`.
        module: String,
        /// The global's name, e.g. `system`.
        name: String,
    },
    /// A pickle limit (stack depth, memo size, object count, nesting) was exceeded.
    #[error("{path:?}: pickle at byte {offset}: limit exceeded: {what}")]
    Limit {
        /// The file.
        path: PathBuf,
        /// Byte offset where the limit was reached.
        offset: u64,
        /// Which limit.
        what: String,
    },
    /// The unpickled object is not a state_dict: not a dict, a non-string key, a value that is no tensor, ...
    #[error("{path:?}: key {key:?}: {reason}")]
    Structure {
        /// The file.
        path: PathBuf,
        /// The state_dict key (empty for the top-level object).
        key: String,
        /// What was wrong.
        reason: String,
    },
    /// A tensor storage is missing, truncated, of inconsistent size, or indexed out of bounds.
    #[error("{path:?}: storage {storage:?}: {reason}")]
    Storage {
        /// The file.
        path: PathBuf,
        /// The storage key (the record name under `data/` in the zip format).
        storage: String,
        /// What was wrong.
        reason: String,
    },
    /// The zip container is corrupt.
    #[error("{path:?}: zip archive: {source}")]
    Zip {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: zip::result::ZipError,
    },
    /// A state_dict key that a safetensors file cannot hold as a tensor name: `__metadata__` is the header's
    /// metadata entry, and Python's `safetensors` refuses a file where it names a tensor.
    #[error(
        "{path:?}: key {key:?} is reserved by the safetensors format (its header's metadata entry) and \
         cannot name a tensor; leave it out with --drop {key}"
    )]
    ReservedKey {
        /// The file the key comes from (the `.pth` input, or the output for [`crate::write_safetensors`]).
        path: PathBuf,
        /// The key.
        key: String,
    },
    /// A safetensors file is malformed, or a tensor cannot be written to one.
    #[error("{path:?}: safetensors: {reason}")]
    Safetensors {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        reason: String,
    },
    /// The HTTP download failed (connection, status code, truncated body, ...).
    #[error("downloading {url}: {reason}")]
    Download {
        /// The URL.
        url: String,
        /// What went wrong.
        reason: String,
    },
    /// The downloaded file's SHA-256 does not start with the expected prefix; nothing was kept.
    #[error(
        "downloading {url}: SHA-256 {actual} does not start with the expected {expected_prefix}"
    )]
    Checksum {
        /// The URL.
        url: String,
        /// The expected hex prefix.
        expected_prefix: String,
        /// The SHA-256 of what was received, in hex.
        actual: String,
    },
}

impl Error {
    /// Whether the error is a problem of the input's content (its format, structure or values: the user's
    /// file is wrong, exit 2) rather than a failure of the environment (exit 1): an operating-system error
    /// reading or writing (full disk, `ulimit -f`, read-only or missing folder, permissions), or a failed
    /// download. An [`Error::Io`] or an [`Error::Zip`] I/O error counts as bad input only when its kind is
    /// `InvalidData` or `UnexpectedEof`: reading a corrupt or truncated input (e.g. a zip entry whose deflate
    /// stream is broken) reports it that way.
    pub fn is_bad_input(&self) -> bool {
        let corrupt = |e: &std::io::Error| {
            matches!(
                e.kind(),
                std::io::ErrorKind::InvalidData | std::io::ErrorKind::UnexpectedEof
            )
        };
        match self {
            Error::Io { source, .. } => corrupt(source),
            Error::Zip {
                source: zip::result::ZipError::Io(e),
                ..
            } => corrupt(e),
            Error::Format { .. }
            | Error::Pickle { .. }
            | Error::ForbiddenGlobal { .. }
            | Error::Limit { .. }
            | Error::Structure { .. }
            | Error::Storage { .. }
            | Error::Zip { .. }
            | Error::ReservedKey { .. }
            | Error::Safetensors { .. } => true,
            // The server's or network's failure, or a checksum that does not match what was received.
            Error::Download { .. } | Error::Checksum { .. } => false,
        }
    }

    /// `path` opened for reading, if it is a regular file: it is opened without waiting and then looked at, so a
    /// FIFO (whose `open` would wait for a writer) or a device such as `/dev/zero` (read until memory runs out)
    /// is refused.
    pub(crate) fn open_regular(path: &std::path::Path) -> Result<std::fs::File, Error> {
        use std::os::unix::fs::OpenOptionsExt;
        let file = std::fs::OpenOptions::new()
            .read(true)
            .custom_flags(libc::O_NONBLOCK)
            .open(path)
            .map_err(|e| Error::io(path, "opening", e))?;
        let meta = file
            .metadata()
            .map_err(|e| Error::io(path, "reading metadata of", e))?;
        if meta.is_file() {
            return Ok(file);
        }
        Err(Error::Format {
            path: path.into(),
            reason: "not a regular file but a folder, device, FIFO or socket".into(),
        })
    }

    pub(crate) fn io(
        path: impl Into<PathBuf>,
        action: &'static str,
        source: std::io::Error,
    ) -> Self {
        Error::Io {
            path: path.into(),
            action,
            source,
        }
    }
}

#[cfg(test)]
mod tests {
    use std::io::ErrorKind;

    use super::Error;

    #[test]
    fn io_failures_are_not_bad_input() {
        for kind in [
            ErrorKind::StorageFull,
            ErrorKind::FileTooLarge,
            ErrorKind::ReadOnlyFilesystem,
            ErrorKind::PermissionDenied,
            ErrorKind::NotFound,
            ErrorKind::Interrupted,
        ] {
            let err = Error::io("out.safetensors", "writing", kind.into());
            assert!(!err.is_bad_input(), "{kind:?}: {err}");
            let zip = Error::Zip {
                path: "in.pth".into(),
                source: zip::result::ZipError::Io(kind.into()),
            };
            assert!(!zip.is_bad_input(), "{kind:?}: {zip}");
        }
        let download = Error::Download {
            url: "https://example.org/w.pth".into(),
            reason: "status 503".into(),
        };
        assert!(!download.is_bad_input());
    }

    #[test]
    fn content_problems_are_bad_input() {
        let path = || "in.pth".into();
        for err in [
            Error::Format {
                path: path(),
                reason: "empty file".into(),
            },
            Error::Structure {
                path: path(),
                key: "w".into(),
                reason: "not a tensor".into(),
            },
            Error::ReservedKey {
                path: path(),
                key: "__metadata__".into(),
            },
            Error::Zip {
                path: path(),
                source: zip::result::ZipError::InvalidArchive("no end of central directory".into()),
            },
            Error::io(path(), "reading data.pkl of", ErrorKind::InvalidData.into()),
            Error::io(
                path(),
                "reading a storage of",
                ErrorKind::UnexpectedEof.into(),
            ),
        ] {
            assert!(err.is_bad_input(), "{err}");
        }
    }
}
