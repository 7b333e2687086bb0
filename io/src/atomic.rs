//! Writing output files without ever losing one: a regular file is written to a temporary file in the same
//! folder and renamed over the target only once it is complete and flushed, so a crash or a full disk never
//! leaves a half-written file (and a previous file at that path stays intact).
//!
//! What the user named is respected, never replaced by something else:
//! - `-` is standard output;
//! - a symbolic link (even a dangling one) is followed, and its target is replaced atomically, the link kept;
//! - a device, FIFO or socket (`/dev/null`, `/dev/stdout`, a named pipe) is written to directly, never replaced;
//! - a new file gets the mode `0666 & !umask`, like every Unix tool; a replaced file keeps its mode.
//!
//! A temporary file is named `.topomap-NAME.PID.RANDOM.tmp` after its target's name and the writing process. A
//! write also removes what earlier, killed writes of the same output left beside it: the temporary files of
//! exactly that name whose process is gone. A live writer's file is never touched, whether it is another
//! process writing the same output or the same folder's other outputs (`m.map` and `m.map.x` are told apart).

use std::fs::{File, OpenOptions, Permissions};
use std::io::{BufWriter, Write};
use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result};
use tempfile::NamedTempFile;

use crate::bad_input;

/// How many symbolic links are followed before a path is called a loop (as Linux's `MAXSYMLINKS`).
const MAX_LINKS: usize = 40;

/// Where an output goes, once links are followed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Target {
    /// `-`: standard output.
    Stdout,
    /// A device, FIFO or socket: opened and written in place.
    Special(PathBuf),
    /// A regular file, existing or new: replaced atomically.
    File(PathBuf),
}

/// Follows `path` to what a write there would really change, and refuses folders and missing parents.
pub fn resolve(path: &Path) -> Result<Target> {
    if path.as_os_str() == "-" {
        return Ok(Target::Stdout);
    }
    let mut target = path.to_path_buf();
    for _ in 0..MAX_LINKS {
        match std::fs::symlink_metadata(&target) {
            Ok(meta) if meta.file_type().is_symlink() => {
                let link = std::fs::read_link(&target)
                    .with_context(|| format!("reading the link {}", target.display()))?;
                target = match target.parent() {
                    Some(dir) => dir.join(link),
                    None => link,
                };
            }
            Ok(meta) if meta.is_dir() => {
                return Err(bad_input!(
                    "{}: is a directory, expected a file path",
                    path.display()
                ))
            }
            Ok(meta) if meta.is_file() => return checked_file(path, target),
            Ok(_) => return Ok(Target::Special(target)),
            Err(_) => return checked_file(path, target),
        }
    }
    Err(bad_input!(
        "{}: too many levels of symbolic links",
        path.display()
    ))
}

/// A regular (or new) file target, once its folder is known to exist.
fn checked_file(named: &Path, target: PathBuf) -> Result<Target> {
    let dir = folder_of(&target);
    if !dir.is_dir() {
        let what = if dir.exists() {
            "is not a folder"
        } else {
            "does not exist"
        };
        return Err(bad_input!(
            "{}: cannot write there: {} {what}",
            named.display(),
            dir.display()
        ));
    }
    Ok(Target::File(target))
}

/// Writes `path` with what `fill` writes into the buffered writer it is given (atomically for regular files).
pub fn write_atomic(path: &Path, fill: impl FnOnce(&mut dyn Write) -> Result<()>) -> Result<()> {
    let context = || format!("writing {}", path.display());
    match resolve(path)? {
        Target::Stdout => {
            check_stdout_open()?;
            let mut out = BufWriter::new(std::io::stdout().lock());
            fill(&mut out).with_context(context)?;
            out.flush().with_context(context)
        }
        Target::Special(target) => {
            let file = OpenOptions::new()
                .write(true)
                .open(&target)
                .with_context(context)?;
            let mut out = BufWriter::new(file);
            fill(&mut out).with_context(context)?;
            out.flush().with_context(context)
        }
        Target::File(target) => {
            let mut out = BufWriter::new(temp_beside(path, &target)?);
            fill(&mut out).with_context(context)?;
            let tmp = out
                .into_inner()
                .map_err(|e| e.into_error())
                .with_context(context)?;
            tmp.as_file().sync_all().with_context(context)?;
            // The persist error's message repeats its cause's: keep the cause alone.
            tmp.persist(&target)
                .map_err(|e| e.error)
                .with_context(|| format!("renaming the finished file to {}", path.display()))?;
            remove_stale_temps(&target);
            Ok(())
        }
    }
}

/// Whether standard output was closed when the program started ([`note_stdout_closed`]).
static STDOUT_CLOSED: AtomicBool = AtomicBool::new(false);

/// Notes that standard output was closed when the program started (`>&-`), so that [`check_stdout_open`]
/// refuses to write results nowhere. For a binary to call before Rust's runtime starts (from an `.init_array`
/// function): the runtime reopens a closed standard descriptor on `/dev/null` before `main`, after which a
/// closed standard output cannot be told from `/dev/null` itself.
pub fn note_stdout_closed() {
    STDOUT_CLOSED.store(true, Ordering::Relaxed);
}

/// Refuses to write to a closed standard output (`>&-`): the standard library would discard every write to it
/// without an error, and the command would end as if it had written its output.
pub fn check_stdout_open() -> Result<()> {
    // SAFETY: F_GETFD only reads the descriptor's flags.
    let closed = STDOUT_CLOSED.load(Ordering::Relaxed)
        || unsafe { libc::fcntl(libc::STDOUT_FILENO, libc::F_GETFD) } == -1;
    if closed {
        return Err(std::io::Error::from_raw_os_error(libc::EBADF))
            .context("writing to standard output");
    }
    Ok(())
}

/// Writes `path` with a writer that wants a path of its own: `write` fills a temporary path in the same folder,
/// which is renamed over `path` once `write` succeeds (and removed otherwise). For standard output and special
/// files the temporary file is copied there instead.
pub fn write_atomic_with(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    match resolve(path)? {
        Target::File(target) => {
            let tmp = temp_beside(path, &target)?.into_temp_path();
            write(&tmp).with_context(|| format!("writing {}", path.display()))?;
            // The persist error's message repeats its cause's: keep the cause alone.
            tmp.persist(&target)
                .map_err(|e| e.error)
                .with_context(|| format!("renaming the finished file to {}", path.display()))?;
            remove_stale_temps(&target);
            Ok(())
        }
        Target::Stdout | Target::Special(_) => {
            let tmp = tempfile::NamedTempFile::new()
                .context("creating a temporary file")?
                .into_temp_path();
            write(&tmp).with_context(|| format!("writing {}", path.display()))?;
            let mut file = File::open(&tmp).context("reading back a temporary file")?;
            write_atomic(path, |out| {
                std::io::copy(&mut file, out)?;
                Ok(())
            })
        }
    }
}

/// Writes `bytes` to `path` atomically.
pub fn write_bytes_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic(path, |w| Ok(w.write_all(bytes)?))
}

/// Fails early, before hours of work, when `path` cannot be written: it is a folder, or its folder is missing
/// or not writable. Leaves nothing behind.
pub fn check_writable(path: &Path) -> Result<()> {
    match resolve(path)? {
        Target::File(target) => temp_beside(path, &target).map(drop),
        Target::Stdout | Target::Special(_) => Ok(()),
    }
}

/// Refuses an output that is one of the inputs (same device and inode, or same path once links are followed),
/// before any work: writing it would destroy the input. `flag` names the output in the message.
pub fn check_not_an_input(output: &Path, flag: &str, inputs: &[&Path]) -> Result<()> {
    let Target::File(target) = resolve(output)? else {
        return Ok(());
    };
    let out_meta = std::fs::metadata(&target).ok();
    let out_canonical = canonical(&target);
    for input in inputs {
        let same_inode = match (&out_meta, std::fs::metadata(input)) {
            (Some(o), Ok(i)) => o.dev() == i.dev() && o.ino() == i.ino(),
            _ => false,
        };
        let same_path = out_canonical.is_some() && out_canonical == canonical(input);
        if same_inode || same_path {
            return Err(bad_input!(
                "{flag} {}: is the input {}; writing it would destroy the input, give another file",
                output.display(),
                input.display()
            ));
        }
    }
    Ok(())
}

/// `path` with links and `..` resolved; for a file that does not exist yet, its folder's canonical path joined
/// with its name.
fn canonical(path: &Path) -> Option<PathBuf> {
    std::fs::canonicalize(path).ok().or_else(|| {
        let name = path.file_name()?;
        Some(std::fs::canonicalize(folder_of(path)).ok()?.join(name))
    })
}

fn folder_of(path: &Path) -> &Path {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    }
}

/// The name stem of the temporary files this process writes for `target`: `.topomap-NAME.PID.`.
fn temp_prefix(target: &Path) -> String {
    format!("{}{}.", temp_stem(target), std::process::id())
}

/// The name stem of every process's temporary files for `target`: `.topomap-NAME.`.
fn temp_stem(target: &Path) -> String {
    let name = target
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    format!(".topomap-{name}.")
}

/// The process that wrote the temporary file `file_name` for `target`, if it is one: `.topomap-NAME.PID.RANDOM.tmp`
/// with NAME exactly the target's name (the random part, from [`tempfile`], holds no dot).
fn temp_writer(target: &Path, file_name: &str) -> Option<u32> {
    let rest = file_name.strip_prefix(&temp_stem(target))?;
    let rest = rest.strip_suffix(".tmp")?;
    let (pid, random) = rest.split_once('.')?;
    let random_ok = !random.is_empty() && random.bytes().all(|b| b.is_ascii_alphanumeric());
    let pid_ok = !pid.is_empty() && pid.bytes().all(|b| b.is_ascii_digit());
    (random_ok && pid_ok).then(|| pid.parse().ok()).flatten()
}

/// Whether the process `pid` has ended (a process that exists but is not ours to signal still runs).
fn process_gone(pid: u32) -> bool {
    let Ok(pid) = libc::pid_t::try_from(pid) else {
        return false;
    };
    // SAFETY: signal 0 checks for the process and sends nothing.
    let alive = unsafe { libc::kill(pid, 0) } == 0;
    !alive && std::io::Error::last_os_error().raw_os_error() == Some(libc::ESRCH)
}

/// A temporary file in the folder of `target` (so the final rename stays on one file system), created with
/// the mode of the file it replaces, else `0666 & !umask`.
fn temp_beside(named: &Path, target: &Path) -> Result<NamedTempFile> {
    let dir = folder_of(target);
    let tmp = tempfile::Builder::new()
        .prefix(&temp_prefix(target))
        .suffix(".tmp")
        .permissions(Permissions::from_mode(0o666))
        .tempfile_in(dir)
        .with_context(|| {
            format!(
                "{}: cannot create a file in {}",
                named.display(),
                dir.display()
            )
        })?;
    if let Ok(existing) = std::fs::metadata(target) {
        let mode = existing.permissions().mode() & 0o7777;
        tmp.as_file()
            .set_permissions(Permissions::from_mode(mode))
            .with_context(|| format!("{}: setting the file mode", named.display()))?;
    }
    Ok(tmp)
}

/// Removes the temporary files that killed writes of `target` left beside it: those named for exactly `target`
/// by a process that has ended. Best effort: a file that cannot be removed is left alone.
fn remove_stale_temps(target: &Path) {
    let Ok(entries) = std::fs::read_dir(folder_of(target)) else {
        return;
    };
    let me = std::process::id();
    for entry in entries.flatten() {
        let name = entry.file_name();
        let stale = name
            .to_str()
            .and_then(|name| temp_writer(target, name))
            .is_some_and(|pid| pid != me && process_gone(pid));
        if stale {
            std::fs::remove_file(entry.path()).ok();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::FileTypeExt;

    fn umask() -> u32 {
        // SAFETY: umask only swaps the process's mask; it is set back at once.
        unsafe {
            let old = libc::umask(0o022);
            libc::umask(old);
            old
        }
    }

    #[test]
    fn a_new_file_gets_0666_less_the_umask_and_a_replaced_file_keeps_its_mode() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("new.txt");
        write_bytes_atomic(&path, b"a").unwrap();
        let mode = std::fs::metadata(&path).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o666 & !umask());
        std::fs::set_permissions(&path, Permissions::from_mode(0o640)).unwrap();
        write_bytes_atomic(&path, b"b").unwrap();
        let mode = std::fs::metadata(&path).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o640);
        assert_eq!(std::fs::read(&path).unwrap(), b"b");
    }

    #[test]
    fn a_link_is_kept_and_its_target_replaced_even_when_dangling() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("target.txt");
        let link = dir.path().join("link.txt");
        std::os::unix::fs::symlink("target.txt", &link).unwrap();
        write_bytes_atomic(&link, b"first").unwrap();
        assert!(std::fs::symlink_metadata(&link)
            .unwrap()
            .file_type()
            .is_symlink());
        assert_eq!(std::fs::read(&target).unwrap(), b"first");
        write_bytes_atomic(&link, b"second").unwrap();
        assert_eq!(std::fs::read(&target).unwrap(), b"second");
    }

    #[test]
    fn a_device_is_written_in_place_never_replaced() {
        assert_eq!(
            resolve(Path::new("/dev/null")).unwrap(),
            Target::Special("/dev/null".into())
        );
        write_bytes_atomic(Path::new("/dev/null"), b"gone").unwrap();
        let meta = std::fs::metadata("/dev/null").unwrap();
        assert!(meta.file_type().is_char_device());
    }

    #[test]
    fn a_fifo_is_written_in_place() {
        let dir = tempfile::tempdir().unwrap();
        let fifo = dir.path().join("pipe");
        let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        // SAFETY: a valid NUL-terminated path.
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        let reader = {
            let fifo = fifo.clone();
            std::thread::spawn(move || std::fs::read(fifo).unwrap())
        };
        write_bytes_atomic(&fifo, b"through the pipe").unwrap();
        assert_eq!(reader.join().unwrap(), b"through the pipe");
        assert!(std::fs::symlink_metadata(&fifo)
            .unwrap()
            .file_type()
            .is_fifo());
    }

    #[test]
    fn an_output_that_is_an_input_is_refused_by_inode_and_by_path() {
        let dir = tempfile::tempdir().unwrap();
        let input = dir.path().join("in.csv");
        std::fs::write(&input, "x").unwrap();
        let hard = dir.path().join("hard.csv");
        std::fs::hard_link(&input, &hard).unwrap();
        let sub = dir.path().join("sub");
        std::fs::create_dir(&sub).unwrap();
        let dotted = sub.join("../in.csv");
        for out in [&input, &hard, &dotted] {
            let err = check_not_an_input(out, "--output", &[&input]).unwrap_err();
            assert!(crate::error::is_bad_input(&err), "{err:#}");
            assert!(format!("{err:#}").contains("is the input"), "{err:#}");
        }
        check_not_an_input(&dir.path().join("other.csv"), "--output", &[&input]).unwrap();
    }

    /// The pid of a process that has ended (a child that was waited for).
    fn ended_pid() -> u32 {
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let pid = child.id();
        child.wait().unwrap();
        pid
    }

    #[test]
    fn a_write_removes_only_what_ended_writers_of_exactly_that_output_left() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.map");
        let at = |name: String| dir.path().join(name);
        let gone = ended_pid();
        let mut live = std::process::Command::new("sleep")
            .arg("30")
            .spawn()
            .unwrap();
        let stale = at(format!(".topomap-a.map.{gone}.XyZ123.tmp"));
        let kept = [
            // Another process writing the same output right now.
            at(format!(".topomap-a.map.{}.XyZ123.tmp", live.id())),
            // This process's own other write.
            at(format!(".topomap-a.map.{}.XyZ123.tmp", std::process::id())),
            // The temporary files of other outputs, whose names start the same.
            at(format!(".topomap-a.map.x.{gone}.XyZ123.tmp")),
            at(format!(".topomap-b.map.{gone}.XyZ123.tmp")),
            // An older writer's name, without a pid: nothing proves it stale.
            at(".topomap-a.map.XyZ123.tmp".into()),
        ];
        std::fs::write(&stale, "half").unwrap();
        for k in &kept {
            std::fs::write(k, "half").unwrap();
        }
        write_bytes_atomic(&path, b"whole").unwrap();
        live.kill().ok();
        live.wait().ok();
        assert!(!stale.exists(), "a killed write's file stays behind");
        for k in &kept {
            assert!(k.exists(), "{} is not a stale file of a.map", k.display());
        }
        assert_eq!(std::fs::read(&path).unwrap(), b"whole");
    }

    #[test]
    fn temporary_names_are_told_apart_exactly() {
        let t = Path::new("/d/m.map");
        assert_eq!(temp_writer(t, ".topomap-m.map.42.aB3.tmp"), Some(42));
        assert_eq!(temp_writer(t, ".topomap-m.map.x.42.aB3.tmp"), None);
        assert_eq!(temp_writer(t, ".topomap-m.map.42.a.b.tmp"), None);
        assert_eq!(temp_writer(t, ".topomap-m.map.aB3.tmp"), None);
        assert_eq!(temp_writer(t, ".topomap-m.map.42..tmp"), None);
        assert_eq!(temp_writer(t, ".topomap-m.map.42.aB3.tmp.x"), None);
        let dir = tempfile::tempdir().unwrap();
        let tmp = temp_beside(&dir.path().join("m.map"), &dir.path().join("m.map")).unwrap();
        let name = tmp
            .path()
            .file_name()
            .unwrap()
            .to_str()
            .unwrap()
            .to_string();
        assert_eq!(
            temp_writer(&dir.path().join("m.map"), &name),
            Some(std::process::id()),
            "{name}"
        );
    }
}
