//! Reading inputs within bounds: an input file must be a regular file (a device such as `/dev/zero` would never
//! end, a FIFO would wait for a writer), and a text input's lines are limited in length, so a file that is no
//! table fails at its first long line rather than after gigabytes.

use std::io::Read;
use std::path::Path;

use anyhow::Result;

use crate::bad_input;

/// The longest line a CSV input may have: 16 MiB, a thousand times a row of 1024 features.
pub const MAX_LINE_BYTES: usize = 16 << 20;

/// Refuses `path` if it exists and is not a regular file (links followed); `what` names it in the message. A
/// missing file passes: opening it says so in the caller's own words.
pub fn check_regular_file(path: &Path, what: &str) -> Result<()> {
    let Ok(meta) = std::fs::metadata(path) else {
        return Ok(());
    };
    if meta.is_file() {
        return Ok(());
    }
    let kind = if meta.is_dir() {
        "a folder"
    } else {
        "not a regular file but a device, FIFO or socket"
    };
    Err(bad_input!(
        "{}: cannot read the {what}: it is {kind}",
        path.display()
    ))
}

/// The bytes of the regular file `path`.
pub fn read_regular_file(path: &Path, what: &str) -> Result<Vec<u8>> {
    check_regular_file(path, what)?;
    std::fs::read(path).map_err(|e| bad_input!("{}: cannot read the {what}: {e}", path.display()))
}

/// A reader that fails, naming the line, once a line grows longer than `max` bytes.
pub struct LineLimit<R> {
    inner: R,
    max: usize,
    line: u64,
    len: usize,
}

impl<R> LineLimit<R> {
    /// Limits the lines of `inner` to `max` bytes.
    pub fn new(inner: R, max: usize) -> Self {
        Self {
            inner,
            max,
            line: 1,
            len: 0,
        }
    }
}

impl<R: Read> Read for LineLimit<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        for &b in &buf[..n] {
            if b == b'\n' {
                self.line += 1;
                self.len = 0;
            } else {
                self.len += 1;
                if self.len > self.max {
                    return Err(std::io::Error::new(
                        std::io::ErrorKind::InvalidData,
                        format!("line {} is longer than {} bytes", self.line, self.max),
                    ));
                }
            }
        }
        Ok(n)
    }
}

/// Reads the next record of a CSV table whose header has `columns` columns into `record`: its line, or `None` at
/// the end. A record that does not parse, or has another number of fields, is bad input naming its line through
/// `at(line)`.
pub(crate) fn next_record<R: Read>(
    csv: &mut csv::Reader<R>,
    record: &mut csv::StringRecord,
    columns: usize,
    at: impl Fn(u64) -> String,
) -> Result<Option<u64>> {
    match csv.read_record(record) {
        Ok(false) => return Ok(None),
        Ok(true) => {}
        Err(e) => {
            let line = e.position().map_or(0, |p| p.line());
            return Err(bad_input!("{}: {e}", at(line)));
        }
    }
    let line = record.position().map_or(0, |p| p.line());
    if record.len() != columns {
        return Err(bad_input!(
            "{}: {} fields, but the header has {columns} columns",
            at(line),
            record.len()
        ));
    }
    Ok(Some(line))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_long_line_fails_naming_it_and_short_lines_pass() {
        let text = b"ab\ncdef\ngh\n";
        let mut out = Vec::new();
        LineLimit::new(&text[..], 4).read_to_end(&mut out).unwrap();
        assert_eq!(out, text);
        let err = LineLimit::new(&text[..], 3)
            .read_to_end(&mut Vec::new())
            .unwrap_err();
        assert!(err.to_string().contains("line 2"), "{err}");
    }

    #[test]
    fn devices_and_folders_are_not_input_files() {
        for path in ["/dev/zero", "/"] {
            let err = check_regular_file(Path::new(path), "feature table").unwrap_err();
            assert!(crate::is_bad_input(&err), "{err:#}");
        }
    }
}
