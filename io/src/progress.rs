//! Progress on stderr: a bar (items, rate, ETA) when stderr is a terminal and `--quiet` is off; nothing
//! otherwise, so logs and pipes stay clean.

use std::io::IsTerminal;
use std::sync::atomic::{AtomicBool, Ordering};

use indicatif::{ProgressBar, ProgressFinish, ProgressStyle};

static QUIET: AtomicBool = AtomicBool::new(false);

/// Silences progress bars and status lines for the rest of the process (`--quiet`).
pub fn set_quiet(quiet: bool) {
    QUIET.store(quiet, Ordering::Relaxed);
}

/// Whether `--quiet` was given.
pub fn quiet() -> bool {
    QUIET.load(Ordering::Relaxed)
}

/// A status line on stderr, unless `--quiet`.
#[macro_export]
macro_rules! status {
    ($($arg:tt)*) => {
        if !$crate::progress::quiet() {
            eprintln!("topomap: {}", $crate::error::terminal_text(&format!($($arg)*)));
        }
    };
}

/// A progress bar over `len` items (or bytes with `bytes`), hidden when stderr is not a terminal or when quiet.
pub fn bar(len: u64, what: &str) -> ProgressBar {
    if quiet() || !std::io::stderr().is_terminal() {
        return ProgressBar::hidden();
    }
    let style = ProgressStyle::with_template(&format!(
        "{{spinner}} {what} [{{bar:30}}] {{pos}}/{{len}} ({{per_sec}}, ETA {{eta}})"
    ))
    .expect("valid template")
    .progress_chars("=> ");
    ProgressBar::new(len).with_style(style)
}

/// A progress bar over `len` bytes.
pub fn bytes_bar(len: Option<u64>, what: &str) -> ProgressBar {
    if quiet() || !std::io::stderr().is_terminal() {
        return ProgressBar::hidden();
    }
    let template = format!("{{spinner}} {what} [{{bar:30}}] {{bytes}}/{{total_bytes}} ({{bytes_per_sec}}, ETA {{eta}})");
    let style = ProgressStyle::with_template(&template)
        .expect("valid template")
        .progress_chars("=> ");
    ProgressBar::new(len.unwrap_or(0)).with_style(style)
}

/// Wraps `reader` of a `len`-byte file so that reading it advances a bytes bar labelled `what` (hidden unless
/// stderr is a terminal); the bar clears itself when the reader is dropped, on success or error alike.
pub fn reading<R: std::io::Read>(reader: R, len: u64, what: &str) -> impl std::io::Read {
    bytes_bar(Some(len), what)
        .with_finish(ProgressFinish::AndClear)
        .wrap_read(reader)
}
