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

/// Input text as an error message shows it: at most [`QUOTE_CHARS`] characters (then `…`), control characters
/// escaped (`\u{0}`, `\u{1b}`), so that a 10 MB field or a terminal escape never reaches the user's terminal whole.
pub fn quote(text: &str) -> String {
    let mut out = String::new();
    for (i, c) in text.chars().enumerate() {
        if i == QUOTE_CHARS {
            out.push('…');
            break;
        }
        if c.is_control() {
            out.extend(c.escape_default());
        } else {
            out.push(c);
        }
    }
    out
}

/// How many characters of an input [`quote`] shows.
pub const QUOTE_CHARS: usize = 80;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quotes_are_short_and_escape_control_characters() {
        assert_eq!(quote("inf"), "inf");
        assert_eq!(quote("a\0b\x1b[31m"), "a\\u{0}b\\u{1b}[31m");
        let long = "x".repeat(10_000);
        assert_eq!(quote(&long), format!("{}…", "x".repeat(QUOTE_CHARS)));
    }
}
