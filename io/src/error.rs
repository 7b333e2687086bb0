//! The two kinds of failure the command line tells apart by exit code.
//!
//! Anything the user can fix by changing an input (a file, a flag, a value) is wrapped in [`BadInput`] and exits
//! with code 2; everything else (an unwritable disk, a bug) exits with code 1.

use std::fmt;

/// An error caused by the user's input: exit code 2.
#[derive(Debug)]
pub struct BadInput(pub String);

impl fmt::Display for BadInput {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for BadInput {}

/// Builds an `anyhow::Error` marked as bad input, with `format!` syntax.
#[macro_export]
macro_rules! bad_input {
    ($($arg:tt)*) => {
        anyhow::Error::new($crate::error::BadInput(format!($($arg)*)))
    };
}

/// Marks any error as bad input, keeping its message (and its source chain as text).
pub fn bad(err: impl Into<anyhow::Error>) -> anyhow::Error {
    let err = err.into();
    if is_bad_input(&err) {
        return err;
    }
    anyhow::Error::new(BadInput(format!("{err:#}")))
}

/// Whether any error in the chain is bad input.
pub fn is_bad_input(err: &anyhow::Error) -> bool {
    err.chain().any(|e| e.is::<BadInput>())
}
