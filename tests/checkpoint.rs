//! End to end: `topomap map --checkpoint-every`, `--resume` after SIGKILL, Ctrl-C, and a full disk, through the
//! real binary. Every resumed run must end in the very bytes of an uninterrupted run.

mod common;

use std::io::Read;
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::tempdir;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use topomap_io::frames::Frames;
use topomap_io::{features, mapfile};

/// Frames per input of the fixture; two inputs, so a run crosses from one file to the next.
const FRAMES: [usize; 2] = [3000, 2000];
/// Feature dimensions of the fixture: enough that a checkpoint takes a while to write, so kills land both
/// between and during writes.
const DIMS: usize = 128;
const EVERY: u64 = 200;
/// A child that has not finished by then is stuck.
const TIMEOUT: Duration = Duration::from_secs(120);

/// A boustrophedon walk at 3 cm per frame (many nodes, many consolidations), with features drawn from `seed`.
fn walk(path: &Path, n: usize, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut positions = Vec::with_capacity(2 * n);
    for k in 0..n {
        let t = 0.03 * k as f64;
        let lane = (t / 10.0).floor();
        let along = t % 10.0;
        let x = if lane as i64 % 2 == 0 {
            along
        } else {
            10.0 - along
        };
        positions.extend([x, 0.7 * lane + 0.1 * seed as f64]);
    }
    let frames = Frames {
        source: path.to_path_buf(),
        position_dims: 2,
        positions,
        feature_dims: DIMS,
        features: (0..n * DIMS).map(|_| rng.random::<f32>()).collect(),
        feature_names: Vec::new(),
        labels: Default::default(),
        images: (0..n).map(|k| format!("frame{k}")).collect(),
    };
    features::save(&frames, path).expect("write the fixture");
}

struct Fixture {
    _dir: tempfile::TempDir,
    dir: PathBuf,
    inputs: Vec<PathBuf>,
    /// The map of one uninterrupted run over the inputs.
    whole: Vec<u8>,
}

fn fixture() -> Fixture {
    let dir = tempdir();
    let d = dir.path().to_path_buf();
    let inputs: Vec<PathBuf> = FRAMES
        .iter()
        .enumerate()
        .map(|(i, &n)| {
            let p = d.join(format!("part{i}.safetensors"));
            walk(&p, n, i as u64);
            p
        })
        .collect();
    let whole = d.join("whole.map");
    let out = map_command(&inputs, &whole, &[]).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    Fixture {
        whole: std::fs::read(&whole).unwrap(),
        _dir: dir,
        dir: d,
        inputs,
    }
}

fn map_command(inputs: &[PathBuf], output: &Path, extra: &[&str]) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_topomap"));
    cmd.arg("map");
    for i in inputs {
        cmd.arg("--input").arg(i);
    }
    cmd.arg("--output").arg(output).args(extra);
    cmd.stdout(Stdio::null()).stderr(Stdio::piped());
    cmd
}

/// The `steps` and `checkpoint` metadata of a map file, read from its header alone (cheap enough to poll).
fn header(path: &Path) -> Option<(u64, Option<String>)> {
    let mut file = std::fs::File::open(path).ok()?;
    let mut len = [0u8; 8];
    file.read_exact(&mut len).ok()?;
    let mut text = vec![0u8; u64::from_le_bytes(len) as usize];
    file.read_exact(&mut text).ok()?;
    let json: serde_json::Value = serde_json::from_slice(&text).ok()?;
    let meta = &json["__metadata__"];
    Some((
        meta["steps"].as_str()?.parse().ok()?,
        meta["checkpoint"].as_str().map(str::to_string),
    ))
}

/// Polls until the child has checkpointed at least `steps` steps; `false` when it exited first.
fn wait_for_checkpoint(child: &mut Child, map: &Path, steps: u64) -> bool {
    let start = Instant::now();
    loop {
        if header(map).is_some_and(|(s, c)| c.is_some() && s >= steps) {
            return true;
        }
        if child.try_wait().unwrap().is_some() {
            return false;
        }
        assert!(start.elapsed() < TIMEOUT, "no checkpoint of {steps} steps");
        std::thread::sleep(Duration::from_micros(200));
    }
}

fn stderr_of(child: Child) -> (std::process::ExitStatus, String) {
    let out = child.wait_with_output().unwrap();
    (
        out.status,
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn temp_files(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".tmp"))
        .collect()
}

#[test]
fn killed_at_seeded_random_points_then_resumed_equals_an_uninterrupted_run() {
    let f = fixture();
    let map = f.dir.join("run.map");
    let total: u64 = FRAMES.iter().sum::<usize>() as u64;
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    // Increasing kill points over the whole run, each a little after a checkpoint of at least that many steps,
    // plus a random delay so the kill lands anywhere in the next interval (mapping or mid-write).
    let mut targets: Vec<u64> = (0..5)
        .map(|_| rng.random_range(EVERY..total - 2 * EVERY))
        .collect();
    targets.sort_unstable();
    let mut kills = 0;
    for target in targets {
        let resume = map.exists();
        let mut extra = vec!["--checkpoint-every".to_string(), EVERY.to_string()];
        if resume {
            extra.extend(["--resume".to_string(), map.display().to_string()]);
        }
        let extra: Vec<&str> = extra.iter().map(String::as_str).collect();
        let mut child = map_command(&f.inputs, &map, &extra).spawn().unwrap();
        if wait_for_checkpoint(&mut child, &map, target) {
            std::thread::sleep(Duration::from_micros(rng.random_range(0..3000)));
            child.kill().unwrap(); // SIGKILL
        }
        let (status, stderr) = stderr_of(child);
        eprintln!(
            "target {target}: {status:?}, map at {:?}",
            header(&map).map(|h| h.0)
        );
        match status.signal() {
            Some(libc::SIGKILL) => kills += 1,
            _ => assert!(status.success(), "run failed: {stderr}"),
        }
        // Whatever the kill interrupted, the file at the output is a complete map.
        mapfile::load_checkpoint(&map).expect("a readable map after SIGKILL");
    }
    assert!(
        kills >= 3,
        "only {kills} of 5 kills landed before the run ended"
    );
    // The last run may have finished before its kill landed (on a loaded machine): then the map is whole
    // already, and resuming a finished map would feed its inputs again.
    if header(&map).unwrap() == (total, None) {
        assert!(std::fs::read(&map).unwrap() == f.whole);
        return;
    }
    let out = map_command(
        &f.inputs,
        &map,
        &[
            "--resume",
            map.to_str().unwrap(),
            "--checkpoint-every",
            "200",
        ],
    )
    .output()
    .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        std::fs::read(&map).unwrap() == f.whole,
        "the resumed map differs from the uninterrupted one"
    );
    assert_eq!(header(&map).unwrap(), (total, None), "a finished map");
}

#[test]
fn ctrl_c_finishes_the_step_writes_the_map_and_exits_130() {
    let f = fixture();
    let map = f.dir.join("run.map");
    let mut child = map_command(&f.inputs, &map, &["--checkpoint-every", "100"])
        .spawn()
        .unwrap();
    assert!(wait_for_checkpoint(&mut child, &map, 100), "the run ended");
    // SAFETY: kill(2) on our own child's pid.
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGINT) }, 0);
    let (status, stderr) = stderr_of(child);
    assert_eq!(status.code(), Some(130), "{stderr}");
    let msg = stderr.trim_end();
    assert_eq!(msg.lines().count(), 1, "{msg}");
    assert!(
        msg.starts_with("topomap: interrupted after frame") && msg.contains("--resume"),
        "{msg}"
    );
    let (steps, checkpoint) = header(&map).unwrap();
    assert!(checkpoint.is_some(), "the interrupted map is a checkpoint");
    assert!(steps >= 100 && steps < FRAMES.iter().sum::<usize>() as u64);
    assert_eq!(temp_files(&f.dir), Vec::<String>::new());

    let out = map_command(&f.inputs, &map, &["--resume", map.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(out.status.success());
    assert!(std::fs::read(&map).unwrap() == f.whole);
}

/// Runs `cmd` with its largest writable file limited to `bytes` (RLIMIT_FSIZE): writes past it fail with
/// EFBIG, as on a full disk (topomap ignores SIGXFSZ so that the failing write returns an error).
fn with_file_size_limit(cmd: &mut Command, bytes: u64) -> &mut Command {
    let limit = libc::rlimit {
        rlim_cur: bytes,
        rlim_max: bytes,
    };
    // SAFETY: setrlimit is async-signal-safe, and the closure allocates nothing.
    unsafe {
        cmd.pre_exec(move || {
            if libc::setrlimit(libc::RLIMIT_FSIZE, &limit) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        })
    }
}

#[test]
fn a_full_disk_fails_and_leaves_the_previous_map_intact() {
    let f = fixture();
    let map = f.dir.join("run.map");
    let previous = &f.whole[..];
    std::fs::write(&map, previous).unwrap();
    let limit = previous.len() as u64 / 4;

    // The final write fails: the previous file stays byte for byte.
    let out = with_file_size_limit(&mut map_command(&f.inputs, &map, &[]), limit)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    let msg = stderr.trim_end();
    assert_eq!(msg.lines().count(), 1, "{msg}");
    assert!(
        msg.starts_with("topomap: ") && msg.contains("run.map") && msg.contains("too large"),
        "{msg}"
    );
    assert!(std::fs::read(&map).unwrap() == previous);
    assert_eq!(temp_files(&f.dir), Vec::<String>::new());

    // With checkpoints, the run stops at the first checkpoint that no longer fits; the last one that did stays,
    // and resuming from it once there is room again ends in the uninterrupted map.
    std::fs::remove_file(&map).unwrap();
    let out = with_file_size_limit(
        &mut map_command(&f.inputs, &map, &["--checkpoint-every", "100"]),
        limit,
    )
    .output()
    .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("checkpoint after"), "{stderr}");
    let (steps, checkpoint) = header(&map).expect("the last checkpoint that fitted");
    assert!(checkpoint.is_some() && steps >= 100);
    assert_eq!(temp_files(&f.dir), Vec::<String>::new());
    let out = map_command(&f.inputs, &map, &["--resume", map.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(out.status.success());
    assert!(std::fs::read(&map).unwrap() == f.whole);
}

#[test]
fn a_checkpoint_resumes_only_with_the_inputs_of_its_run() {
    let f = fixture();
    let map = f.dir.join("run.map");
    let mut child = map_command(&f.inputs, &map, &["--checkpoint-every", "100"])
        .spawn()
        .unwrap();
    assert!(wait_for_checkpoint(&mut child, &map, 100));
    child.kill().unwrap();
    child.wait().unwrap();
    let before = std::fs::read(&map).unwrap();
    let swapped: Vec<PathBuf> = f.inputs.iter().rev().cloned().collect();
    let out = map_command(&swapped, &map, &["--resume", map.to_str().unwrap()])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("a checkpoint of a run over ")
            && stderr.contains("part0.safetensors (3000 frames), ")
            && stderr.contains(
                "part1.safetensors (2000 frames); to continue it give the same --input files"
            ),
        "{stderr}"
    );
    assert!(
        std::fs::read(&map).unwrap() == before,
        "checkpoint untouched"
    );
}

/// Runs `cmd` with stderr on a fresh pseudo-terminal (120 columns) and returns what it wrote there.
fn stderr_on_a_terminal(cmd: &mut Command) -> (std::process::ExitStatus, String) {
    use std::os::fd::FromRawFd;
    let (mut master, mut slave) = (0, 0);
    let size = libc::winsize {
        ws_row: 24,
        ws_col: 120,
        ws_xpixel: 0,
        ws_ypixel: 0,
    };
    // SAFETY: openpty writes two file descriptors into the given integers; name and termios may be null.
    let rc = unsafe {
        libc::openpty(
            &mut master,
            &mut slave,
            std::ptr::null_mut(),
            std::ptr::null(),
            &size,
        )
    };
    assert_eq!(rc, 0, "openpty: {}", std::io::Error::last_os_error());
    // SAFETY: both descriptors were just opened and are owned by nothing else.
    let (mut master, slave) = unsafe {
        (
            std::fs::File::from_raw_fd(master),
            std::fs::File::from_raw_fd(slave),
        )
    };
    let mut child = cmd.stderr(Stdio::from(slave)).spawn().unwrap();
    // The parent's copy of the slave end lives in `cmd`; replace it so that reads end when the child exits.
    cmd.stderr(Stdio::null());
    let mut bytes = Vec::new();
    // Reading a pty whose other end is closed fails with EIO: that is the end of the output.
    let _ = master.read_to_end(&mut bytes);
    let status = child.wait().unwrap();
    (status, String::from_utf8_lossy(&bytes).into_owned())
}

#[test]
fn map_draws_a_progress_bar_on_a_terminal_only() {
    let f = fixture();
    let map = f.dir.join("run.map");
    let (status, tty) = stderr_on_a_terminal(&mut map_command(&f.inputs, &map, &[]));
    assert!(status.success(), "{tty}");
    assert!(
        tty.contains("mapping") && tty.contains("/5000") && tty.contains("ETA"),
        "no bar with items, rate and ETA on the terminal: {tty:?}"
    );
    let out = map_command(&f.inputs, &map, &[]).output().unwrap();
    let piped = String::from_utf8_lossy(&out.stderr);
    assert!(
        !piped.contains("mapping") && !piped.contains('\r'),
        "{piped:?}"
    );
    assert!(piped.starts_with("topomap: 5000 frames -> "), "{piped:?}");
    let (status, quiet) = stderr_on_a_terminal(&mut map_command(&f.inputs, &map, &["--quiet"]));
    assert!(status.success());
    assert_eq!(quiet, "", "--quiet prints nothing");
}

#[test]
fn a_checkpoint_at_the_end_of_its_inputs_resumes_to_the_finished_map() {
    let dir = tempdir();
    let walk = common::write(dir.path(), "walk.csv", "x,y,f0\n0,0,1\n0.5,0,2\n2,0,3\n");
    let finished = dir.path().join("walk.map");
    let out = map_command(std::slice::from_ref(&walk), &finished, &[])
        .output()
        .unwrap();
    assert!(out.status.success());
    let end = dir.path().join("end.map");
    let checkpoint = mapfile::Checkpoint {
        inputs: vec![mapfile::CheckpointInput {
            file: walk.display().to_string(),
            frames: 3,
        }],
        input: 1,
        frame: 0,
    };
    mapfile::save_checkpoint(&mapfile::load(&finished).unwrap(), Some(&checkpoint), &end).unwrap();
    let resumed = dir.path().join("resumed.map");
    let out = map_command(
        std::slice::from_ref(&walk),
        &resumed,
        &["--resume", end.to_str().unwrap()],
    )
    .output()
    .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(std::fs::read(&resumed).unwrap() == std::fs::read(&finished).unwrap());
}

/// A command with nothing to save stops at the first Ctrl-C, within a second, with code 130 — even when its
/// shell started it with SIGINT ignored, as shells start background jobs — and leaves no output behind.
#[test]
fn ctrl_c_ends_a_command_without_a_save_point_at_once_even_when_started_ignoring_it() {
    let dir = common::tempdir();
    let world = dir.path().join("world");
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_topomap"));
    cmd.args(["demo", "--frames", "20000", "--world-only", "--write-world"])
        .arg(&world)
        .stderr(std::process::Stdio::piped());
    // SAFETY: signal(2) is async-signal-safe, and the closure allocates nothing.
    unsafe {
        cmd.pre_exec(|| {
            libc::signal(libc::SIGINT, libc::SIG_IGN);
            Ok(())
        });
    }
    let mut child = cmd.spawn().unwrap();
    std::thread::sleep(std::time::Duration::from_millis(1500));
    assert!(
        child.try_wait().unwrap().is_none(),
        "the demo ended before Ctrl-C"
    );
    let sent = std::time::Instant::now();
    // SAFETY: kill(2) on our own child's pid.
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGINT) }, 0);
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        assert!(
            sent.elapsed().as_secs_f64() < 5.0,
            "still running 5 s after Ctrl-C"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    };
    assert!(
        sent.elapsed().as_secs_f64() < 1.0,
        "took {:?}",
        sent.elapsed()
    );
    assert_eq!(status.code(), Some(130));
    assert!(
        !world.exists(),
        "a half-rendered world was left at the output"
    );
}
