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
        provenance: None,
    };
    features::save(&frames, path).expect("write the fixture");
}

struct Fixture {
    _dir: tempfile::TempDir,
    dir: PathBuf,
    inputs: Vec<PathBuf>,
    /// The map of one uninterrupted run over the inputs.
    whole: Vec<u8>,
    /// The map of one uninterrupted run with `--checkpoint-every`: the same file.
    checkpointed: Vec<u8>,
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
    let checkpointed = d.join("checkpointed.map");
    let every = EVERY.to_string();
    let out = map_command(&inputs, &checkpointed, &["--checkpoint-every", &every])
        .output()
        .unwrap();
    assert!(out.status.success());
    // Every finished run records what it fed: with checkpoints or without, the same file.
    assert!(std::fs::read(&checkpointed).unwrap() == std::fs::read(&whole).unwrap());
    let (_, extras) = mapfile::load_with(&whole).unwrap();
    assert_eq!(
        extras.checkpoint.map(|c| (c.input, c.frame)),
        Some((2, 0)),
        "a finished run's record"
    );
    Fixture {
        whole: std::fs::read(&whole).unwrap(),
        checkpointed: std::fs::read(&checkpointed).unwrap(),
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

/// The `checkpoint` of a run that fed all the fixture's inputs.
fn finished_record() -> String {
    let inputs: Vec<String> = FRAMES
        .iter()
        .enumerate()
        .map(|(i, n)| format!("{{\"file\":\"PATH/part{i}.safetensors\",\"frames\":{n}}}"))
        .collect();
    format!(
        "{{\"inputs\":[{}],\"input\":2,\"frame\":0}}",
        inputs.join(",")
    )
}

/// Whether the map at `path` is the finished map of a run over the fixture's inputs in `dir`.
fn is_finished(path: &Path, dir: &Path, total: u64) -> bool {
    let record = finished_record().replace("PATH", &dir.display().to_string());
    header(path) == Some((total, Some(record)))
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
    // already, and resuming it is refused rather than feeding its inputs again.
    if is_finished(&map, &f.dir, total) {
        assert!(std::fs::read(&map).unwrap() == f.checkpointed);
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
        std::fs::read(&map).unwrap() == f.checkpointed,
        "the resumed map differs from the uninterrupted one"
    );
    assert!(is_finished(&map, &f.dir, total), "a finished map");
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
    assert!(std::fs::read(&map).unwrap() == f.checkpointed);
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
    assert!(std::fs::read(&map).unwrap() == f.checkpointed);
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

/// The recovery command of a run that had finished (`--resume` with the inputs it fed) is refused, so that
/// its inputs are not mapped twice, whether the run wrote checkpoints or not; the finished map goes on with new
/// inputs as any map does.
#[test]
fn a_finished_run_refuses_its_inputs_again_and_takes_new_ones() {
    let dir = tempdir();
    let walk = common::write(dir.path(), "walk.csv", "x,y,f0\n0,0,1\n0.5,0,2\n2,0,3\n");
    let more = common::write(dir.path(), "more.csv", "x,y,f0\n2.5,0,4\n4,0,5\n");
    let map = dir.path().join("walk.map");
    let run =
        |inputs: &[PathBuf], extra: &[&str]| map_command(inputs, &map, extra).output().unwrap();
    for first_run in [&[][..], &["--checkpoint-every", "2"][..]] {
        assert!(run(std::slice::from_ref(&walk), first_run).status.success());
        let finished = std::fs::read(&map).unwrap();
        let resume = ["--resume", map.to_str().unwrap()];

        let out = run(std::slice::from_ref(&walk), &resume);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{first_run:?}: {stderr}");
        assert_eq!(stderr.lines().count(), 1, "{stderr}");
        assert!(
            stderr.contains("the map already holds every frame of ")
                && stderr.contains("walk.csv (3 items): its run finished"),
            "{stderr}"
        );
        assert!(std::fs::read(&map).unwrap() == finished, "map untouched");

        assert!(run(std::slice::from_ref(&more), &resume).status.success());
        let plain = dir.path().join("plain.map");
        let out = map_command(&[walk.clone(), more.clone()], &plain, &[])
            .output()
            .unwrap();
        assert!(out.status.success());
        // The same map as a plain run of both, besides the records of what each run fed.
        let without_record = |path: &Path, inputs: usize| {
            let (map, mut extras) = mapfile::load_with(path).unwrap();
            assert_eq!(
                extras.checkpoint.take().map(|c| c.inputs.len()),
                Some(inputs)
            );
            mapfile::to_bytes_with(&map, &extras).unwrap()
        };
        assert!(without_record(&map, 1) == without_record(&plain, 2));
    }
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

/// A manifest of `n` distinct 64 × 48 images 0.3 m apart, and random weights for them.
fn image_walk(dir: &Path, n: usize) -> (PathBuf, PathBuf) {
    let mut rows = String::from("image,x,y\n");
    for k in 0..n {
        let name = format!("img{k:03}.png");
        image::RgbImage::from_fn(64, 48, |x, y| {
            image::Rgb([(x * 4) as u8 ^ (k * 7) as u8, (y * 5) as u8, (k * 13) as u8])
        })
        .save(dir.join(&name))
        .unwrap();
        rows.push_str(&format!("{name},{:.1},0\n", 0.3 * k as f64));
    }
    let manifest = common::write(dir, "images.csv", &rows);
    let weights = dir.join("w.safetensors");
    common::topomap([
        "weights",
        "random",
        "--seed",
        "0",
        "-o",
        weights.to_str().unwrap(),
    ])
    .ok();
    (manifest, weights)
}

/// Overwrites the images before `item` with bytes that are no image: a run that reads them again fails.
fn spoil_images_before(dir: &Path, item: usize) {
    for k in 0..item {
        std::fs::write(dir.join(format!("img{k:03}.png")), "not an image any more").unwrap();
    }
}

/// The `frame` a checkpoint reached in its input (one input here).
fn reached(map: &Path) -> usize {
    let (_, checkpoint) = mapfile::load_checkpoint(map).unwrap();
    let c = checkpoint.expect("a checkpoint");
    assert_eq!(c.input, 0);
    c.frame
}

/// `map` over images, killed after a checkpoint and resumed, neither extracts the frames already mapped
/// again (they are spoilt before the resumed run) nor maps anything differently.
#[test]
fn map_on_images_killed_then_resumed_skips_the_mapped_images_and_equals_an_uninterrupted_run() {
    let dir = tempdir();
    let (manifest, weights) = image_walk(dir.path(), 60);
    let inputs = [manifest];
    let flags = [
        "--weights",
        weights.to_str().unwrap(),
        "--checkpoint-every",
        "4",
    ];
    let whole = dir.path().join("whole.map");
    assert!(map_command(&inputs, &whole, &flags)
        .output()
        .unwrap()
        .status
        .success());

    let map = dir.path().join("run.map");
    let mut child = map_command(&inputs, &map, &flags).spawn().unwrap();
    assert!(
        wait_for_checkpoint(&mut child, &map, 8),
        "the run ended before a checkpoint"
    );
    child.kill().unwrap();
    child.wait().unwrap();
    let at = reached(&map);
    assert!((8..60).contains(&at), "{at}");
    spoil_images_before(dir.path(), at);
    let mut resume = flags.to_vec();
    resume.extend(["--resume", map.to_str().unwrap()]);
    let out = map_command(&inputs, &map, &resume).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(
        stderr.contains(&format!("resuming after frame {at} of ")),
        "{stderr}"
    );
    assert!(std::fs::read(&map).unwrap() == std::fs::read(&whole).unwrap());
}

/// `extract` stopped by Ctrl-C writes the features so far, which no other command takes for finished ones;
/// `--resume` continues without reading those images again and ends in the uninterrupted file.
#[test]
fn extract_stopped_by_ctrl_c_keeps_its_features_and_resume_finishes_them() {
    let dir = tempdir();
    let (manifest, weights) = image_walk(dir.path(), 120);
    let extract = |out: &Path, extra: &[&str]| {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_topomap"));
        cmd.arg("extract")
            .arg("--input")
            .arg(&manifest)
            .arg("--weights")
            .arg(&weights);
        cmd.arg("--batch")
            .arg("2")
            .arg("--output")
            .arg(out)
            .args(extra);
        cmd.stdout(Stdio::null()).stderr(Stdio::piped());
        cmd
    };
    let whole = dir.path().join("whole.safetensors");
    let started = Instant::now();
    assert!(extract(&whole, &[]).output().unwrap().status.success());
    let uninterrupted = started.elapsed();

    let part = dir.path().join("part.safetensors");
    // Ctrl-C part-way through a run as long as the uninterrupted one (the weights load first); the
    // fractions cover a machine whose load changes between the runs.
    let mut stopped = None;
    for fraction in [0.6, 0.4, 0.8, 0.25, 0.9] {
        let child = extract(&part, &[]).spawn().unwrap();
        std::thread::sleep(uninterrupted.mul_f64(fraction));
        // SAFETY: kill(2) on our own child's pid.
        assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGINT) }, 0);
        let (status, stderr) = stderr_of(child);
        if status.code() == Some(130) && part.exists() {
            stopped = Some(stderr);
            break;
        }
        assert!(status.success() || status.code() == Some(130), "{stderr}");
        let _ = std::fs::remove_file(&part);
    }
    let stderr = stopped.expect("no Ctrl-C landed while extracting");
    assert_eq!(stderr.trim_end().lines().count(), 1, "{stderr}");
    assert!(
        stderr.contains("interrupted after ") && stderr.contains("--resume"),
        "{stderr}"
    );
    let (frames, partial) = features::load_partial(&part).unwrap();
    let partial = partial.expect("an unfinished extraction");
    assert_eq!(partial.items, 120);
    assert!(partial.reached < 120 && frames.len() == partial.reached);

    // Taken for finished features nowhere else.
    let out = map_command(std::slice::from_ref(&part), &dir.path().join("m.map"), &[])
        .output()
        .unwrap();
    let refused = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{refused}");
    assert!(
        refused.contains("an unfinished extraction") && refused.contains("--resume"),
        "{refused}"
    );

    spoil_images_before(dir.path(), partial.reached);
    let out = extract(&part, &["--resume", part.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(std::fs::read(&part).unwrap() == std::fs::read(&whole).unwrap());
    let out = extract(&part, &["--resume", part.to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(2),
        "a finished file has nothing to continue"
    );
}

/// A bag whose summary declares 2 images while it holds 300: the run counts what the bag holds, says so, and
/// its checkpoints record that; killed after a checkpoint, `--resume` continues it and ends in the map of an
/// uninterrupted run.
#[test]
fn a_bag_that_misdeclares_its_images_checkpoints_what_it_holds_and_resumes() {
    let dir = tempdir();
    let d = dir.path();
    let (_, weights) = image_walk(d, 0);
    let jpegs: Vec<Vec<u8>> = (0..3u8)
        .map(|k| {
            let img = image::RgbImage::from_fn(48, 32, |x, y| {
                image::Rgb([(x * 5) as u8 ^ (k * 60), (y * 7) as u8, k * 80])
            });
            let mut jpeg = Vec::new();
            img.write_to(
                &mut std::io::Cursor::new(&mut jpeg),
                image::ImageFormat::Jpeg,
            )
            .unwrap();
            jpeg
        })
        .collect();
    let bag = d.join("misdeclared.mcap");
    common::ros2_bag::write_bag(&bag, 300, &jpegs);
    common::ros2_bag::misdeclare_counts(&bag, 2);
    let flags = ["--weights", weights.to_str().unwrap()];
    let run = |map: &Path, extra: &[&str]| {
        let extra: Vec<&str> = flags.iter().chain(extra).copied().collect();
        map_command(std::slice::from_ref(&bag), map, &extra)
    };

    let whole = d.join("whole.map");
    let (status, stderr) = stderr_of(run(&whole, &[]).spawn().unwrap());
    assert!(status.success(), "{stderr}");
    assert!(
        stderr.contains("holds 300 image messages where its summary declares 2"),
        "{stderr}"
    );

    let map = d.join("killed.map");
    let mut child = run(&map, &["--checkpoint-every", "10"]).spawn().unwrap();
    assert!(
        wait_for_checkpoint(&mut child, &map, 10),
        "the run ended before its first checkpoint"
    );
    child.kill().unwrap();
    let (status, _) = stderr_of(child);
    assert_eq!(status.signal(), Some(9), "killed");
    let (_, extras) = mapfile::load_with(&map).expect("the checkpoint reads back");
    let checkpoint = extras.checkpoint.unwrap();
    assert_eq!(checkpoint.inputs[0].frames, 300);
    assert!(checkpoint.frame >= 10, "{checkpoint:?}");

    let map_arg = map.to_str().unwrap().to_string();
    let (status, stderr) = stderr_of(run(&map, &["--resume", &map_arg]).spawn().unwrap());
    assert!(status.success(), "{stderr}");
    assert!(std::fs::read(&map).unwrap() == std::fs::read(&whole).unwrap());
}
