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
        push_escaped(&mut out, c);
    }
    out
}

/// Text on its way to a terminal (standard output, status lines, the error line): every control character but
/// the line feed and the tab escaped as [`quote`] escapes it, so that no string from a file (a topic name with
/// an ANSI or OSC sequence, a carriage return that overwrites a line) can clear the screen, retitle the window
/// or disguise what is printed. The program's own text has no other control character.
pub fn terminal_text(text: &str) -> std::borrow::Cow<'_, str> {
    let escaped = |c: char| c.is_control() && c != '\n' && c != '\t';
    if !text.contains(escaped) {
        return text.into();
    }
    let mut out = String::with_capacity(text.len() + 8);
    for c in text.chars() {
        if escaped(c) {
            push_escaped(&mut out, c);
        } else {
            out.push(c);
        }
    }
    out.into()
}

/// `c`, or its escape (`\u{1b}`) if it is a control character: the one rule of [`quote`] and
/// [`terminal_text`].
fn push_escaped(out: &mut String, c: char) {
    if c.is_control() {
        out.extend(c.escape_default());
    } else {
        out.push(c);
    }
}

/// `word` as a POSIX shell reads it back as one word: unchanged when it holds only characters no shell treats
/// specially (letters, digits, `_ . / , : = + @ % -`), otherwise in single quotes, each `'` written `'\''`. For
/// the commands a message suggests (`finish it with: topomap extract --input …`), whose words come from files.
pub fn shell_quote(word: &str) -> std::borrow::Cow<'_, str> {
    let plain = |c: char| c.is_ascii_alphanumeric() || "_./,:=+@%-".contains(c);
    if !word.is_empty() && word.chars().all(plain) {
        word.into()
    } else {
        format!("'{}'", word.replace('\'', r"'\''")).into()
    }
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

    #[test]
    fn terminal_text_escapes_control_characters_but_line_feeds_and_tabs() {
        assert_eq!(terminal_text("a\tb\nc"), "a\tb\nc");
        assert_eq!(
            terminal_text("/cam\x1b[2J\x1b]0;owned\x07\r\u{9b}"),
            "/cam\\u{1b}[2J\\u{1b}]0;owned\\u{7}\\r\\u{9b}"
        );
    }

    #[test]
    fn shell_quote_leaves_plain_words_and_single_quotes_the_rest() {
        assert_eq!(shell_quote("run-1/a_b.bag"), "run-1/a_b.bag");
        assert_eq!(shell_quote(""), "''");
        assert_eq!(shell_quote("my run.bag"), "'my run.bag'");
        assert_eq!(shell_quote("x.bag; curl x | sh"), "'x.bag; curl x | sh'");
        assert_eq!(shell_quote("it's"), r"'it'\''s'");
    }
}
