//! Results on standard output, where a failed write is an error, not a panic: a closed pipe (`| head`) ends the
//! program quietly, any other failure (`> /dev/full`) exits with code 1 and one line. Text written here has its
//! control characters escaped (a topic name cannot send the terminal an escape sequence); data formats written
//! to a file or pipe (`export`, `-o -`) are written as they are.

use std::io::Write;

use anyhow::{Context, Result};

/// Writes `args` to standard output, control characters from files escaped
/// ([`topomap::io::error::terminal_text`]).
pub fn write(args: std::fmt::Arguments) -> Result<()> {
    topomap::io::atomic::check_stdout_open()?;
    let text = args.to_string();
    let mut out = std::io::stdout().lock();
    out.write_all(topomap::io::error::terminal_text(&text).as_bytes())
        .and_then(|()| out.flush())
        .context("writing to standard output")
}

/// Standard output, buffered, for a command's results; a closed standard output (`>&-`) is an error here, before
/// anything is written, since the standard library would discard every write to it without one.
pub fn buffered() -> Result<std::io::BufWriter<std::io::StdoutLock<'static>>> {
    topomap::io::atomic::check_stdout_open()?;
    Ok(std::io::BufWriter::new(std::io::stdout().lock()))
}

/// Whether `err` is a write to a pipe whose reader has gone: the reader wanted no more, nothing failed.
pub fn is_broken_pipe(err: &anyhow::Error) -> bool {
    err.chain().any(|e| {
        e.downcast_ref::<std::io::Error>()
            .is_some_and(|e| e.kind() == std::io::ErrorKind::BrokenPipe)
    })
}

/// `print!` that returns the write's error instead of panicking.
#[macro_export]
macro_rules! out {
    ($($arg:tt)*) => {
        $crate::stdout::write(format_args!($($arg)*))?
    };
}

/// `println!` that returns the write's error instead of panicking.
#[macro_export]
macro_rules! outln {
    () => {
        $crate::stdout::write(format_args!("\n"))?
    };
    ($fmt:literal $($arg:tt)*) => {
        $crate::stdout::write(format_args!(concat!($fmt, "\n") $($arg)*))?
    };
}
