//! Signals a long run must survive: Ctrl-C (SIGINT) asks a command to stop at a safe point and save its work,
//! and a file-size limit (SIGXFSZ) becomes an ordinary write error.
//!
//! Ctrl-C is only caught where a command polls [`interrupted`] (the mapping loop); elsewhere it kills the
//! process as usual, which is safe because every output is written atomically. A second Ctrl-C while the first
//! is being honoured (for instance during a long write) exits at once with code 130, leaving the previous
//! output intact.

use std::fmt;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};

use anyhow::{Context, Result};

/// The exit code of a run stopped by Ctrl-C (128 + SIGINT, as shells report it).
pub const EXIT_INTERRUPTED: u8 = 130;

static FLAG: OnceLock<Arc<AtomicBool>> = OnceLock::new();

/// Makes Ctrl-C set the flag [`interrupted`] reads instead of killing the process. Idempotent.
pub fn catch_ctrl_c() -> Result<()> {
    if FLAG.get().is_some() {
        return Ok(());
    }
    let flag = Arc::new(AtomicBool::new(false));
    use signal_hook::consts::SIGINT;
    // Registered first, so it sees the flag as it was before this signal: it exits only on the second Ctrl-C.
    signal_hook::flag::register_conditional_shutdown(
        SIGINT,
        i32::from(EXIT_INTERRUPTED),
        Arc::clone(&flag),
    )
    .context("installing the Ctrl-C handler")?;
    signal_hook::flag::register(SIGINT, Arc::clone(&flag))
        .context("installing the Ctrl-C handler")?;
    // A racing second call loses the `set` but its handlers share nothing with ours: harmless.
    let _ = FLAG.set(flag);
    Ok(())
}

/// Whether Ctrl-C was pressed since [`catch_ctrl_c`].
pub fn interrupted() -> bool {
    FLAG.get().is_some_and(|f| f.load(Ordering::Relaxed))
}

/// Makes exceeding a file-size limit (`ulimit -f`) an `EFBIG` write error, handled like a full disk (the
/// previous output stays, the temporary file is removed), instead of SIGXFSZ killing the process mid-write.
pub fn ignore_file_size_limit_signal() {
    // SAFETY: setting a signal's disposition to SIG_IGN runs no code in signal context and touches no memory.
    unsafe {
        libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
    }
}

/// The error of a run stopped by Ctrl-C after saving its work; `main` prints it and exits with
/// [`EXIT_INTERRUPTED`].
#[derive(Debug)]
pub struct Interrupted(pub String);

impl fmt::Display for Interrupted {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for Interrupted {}

/// Whether the error is an [`Interrupted`].
pub fn is_interrupted(err: &anyhow::Error) -> bool {
    err.chain().any(|e| e.is::<Interrupted>())
}
