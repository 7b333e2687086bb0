//! Signals a long run must survive: Ctrl-C (SIGINT) asks a command to stop at a safe point and save its work,
//! and a file-size limit (SIGXFSZ) becomes an ordinary write error.
//!
//! [`handle_ctrl_c`](crate::signals::handle_ctrl_c), at the start of the program, makes Ctrl-C end it at once with code 130 (even when the
//! shell started it with SIGINT ignored, as it does for background jobs); that is safe because every output
//! is written atomically. A stage that can save its work calls [`catch_ctrl_c`](crate::signals::catch_ctrl_c): from then on the first Ctrl-C
//! only sets the flag [`interrupted`](crate::signals::interrupted) reads (the mapping loop polls it, saves and stops), and a second one
//! exits at once, leaving the previous output intact.

use std::fmt;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};

use anyhow::{Context, Result};

/// The exit code of a run stopped by Ctrl-C (128 + SIGINT, as shells report it).
pub const EXIT_INTERRUPTED: u8 = 130;

/// The handler's two flags: whether the next Ctrl-C exits at once, and whether one was pressed.
struct Flags {
    exit: Arc<AtomicBool>,
    pressed: Arc<AtomicBool>,
}

static FLAGS: OnceLock<Flags> = OnceLock::new();

/// Makes Ctrl-C exit at once with code 130, until a stage that saves its work calls [`catch_ctrl_c`].
/// Idempotent.
pub fn handle_ctrl_c() -> Result<()> {
    flags().map(drop)
}

/// From now on the first Ctrl-C sets the flag [`interrupted`] reads instead of ending the program; a second
/// one exits at once.
pub fn catch_ctrl_c() -> Result<()> {
    let flags = flags()?;
    if !flags.pressed.load(Ordering::SeqCst) {
        flags.exit.store(false, Ordering::SeqCst);
    }
    Ok(())
}

fn flags() -> Result<&'static Flags> {
    if let Some(flags) = FLAGS.get() {
        return Ok(flags);
    }
    use signal_hook::consts::SIGINT;
    let flags = Flags {
        exit: Arc::new(AtomicBool::new(true)),
        pressed: Arc::new(AtomicBool::new(false)),
    };
    // Registered first, so it sees `exit` as it was before this signal: after `catch_ctrl_c` it exits only on
    // the second Ctrl-C.
    signal_hook::flag::register_conditional_shutdown(
        SIGINT,
        i32::from(EXIT_INTERRUPTED),
        Arc::clone(&flags.exit),
    )
    .context("installing the Ctrl-C handler")?;
    signal_hook::flag::register(SIGINT, Arc::clone(&flags.exit))
        .context("installing the Ctrl-C handler")?;
    signal_hook::flag::register(SIGINT, Arc::clone(&flags.pressed))
        .context("installing the Ctrl-C handler")?;
    // A racing second call loses the `set` and its handlers stay registered: both only set flags or exit.
    let _ = FLAGS.set(flags);
    Ok(FLAGS.get().expect("set above"))
}

/// Whether Ctrl-C was pressed.
pub fn interrupted() -> bool {
    FLAGS
        .get()
        .is_some_and(|f| f.pressed.load(Ordering::Relaxed))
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
