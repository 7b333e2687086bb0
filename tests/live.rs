//! `topomap live --play`: recordings replayed through the online pipeline by the real binary. As fast as it
//! goes (`--rate 0`) it writes `topomap map`'s file byte for byte; faster than the network it drops frames and
//! counts them; it stops on SIGINT with its map written, and `--resume` continues the map. Random GoogLeNet
//! weights and small images keep it quick.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use common::{tempdir, topomap};

fn fixtures() -> PathBuf {
    common::workspace().join("robot/tests/fixtures")
}

fn s(p: &Path) -> String {
    p.display().to_string()
}

/// Random GoogLeNet weights, written once per run of this test binary.
fn weights() -> String {
    static WEIGHTS: OnceLock<PathBuf> = OnceLock::new();
    let path = WEIGHTS.get_or_init(|| {
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("live");
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("random-googlenet.safetensors");
        topomap(["weights", "random", "--seed", "3", "-o", &s(&path)]).ok();
        path
    });
    s(path)
}

/// A recording of `frames` JPEGs of 48 × 32 at 10 Hz with poses at 20 Hz (see common::ros2_bag).
fn walk_bag(dir: &Path, frames: usize) -> PathBuf {
    let jpegs: Vec<Vec<u8>> = (0..4u8)
        .map(|k| {
            let img = image::RgbImage::from_fn(48, 32, |x, y| {
                image::Rgb([(x * 5) as u8 ^ (k * 60), (y * 7) as u8, k * 70])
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
    let bag = dir.join(format!("walk{frames}.mcap"));
    common::ros2_bag::write_bag(&bag, frames, &jpegs);
    bag
}

fn run(args: &[&str]) -> common::Run {
    let mut all: Vec<String> = args.iter().map(|a| a.to_string()).collect();
    all.extend([
        "--weights".to_string(),
        weights(),
        "--threads".into(),
        "2".into(),
    ]);
    topomap(&all)
}

/// The last status line's count of `what` ("mapped", "superseded"...): the number before it.
fn count(stderr: &str, what: &str) -> u64 {
    let line = stderr
        .lines()
        .rev()
        .find(|l| l.contains("frames ") && l.contains(" received"))
        .unwrap_or_else(|| panic!("no status line in {stderr}"));
    let words: Vec<&str> = line
        .split([' ', ',', '(', ')', ';'])
        .filter(|w| !w.is_empty())
        .collect();
    words
        .windows(2)
        .find(|w| w[1] == what)
        .map_or(0, |w| w[0].parse().unwrap())
}

#[test]
fn as_fast_as_it_goes_it_writes_the_map_of_topomap_map_byte_for_byte() {
    let dir = tempdir();
    let d = dir.path();
    let long = walk_bag(d, 120);
    let cases: Vec<(PathBuf, Vec<&str>)> = vec![
        (
            fixtures().join("ros1.bag"),
            vec!["--image-topic", "/camera/rgb", "--pose-topic", "/odom"],
        ),
        (
            fixtures().join("ros2_mcap"),
            vec!["--image-topic", "/camera/bgra", "--pose-topic", "/pose"],
        ),
        (
            fixtures().join("ros2_db3"),
            vec!["--image-topic", "/camera/jpeg", "--pose-topic", "/tf"],
        ),
        (fixtures().join("lz4.mcap"), vec![]),
        (long.clone(), vec!["--lambda", "0.3"]),
        (long, vec!["--dims", "3", "--tau", "0"]),
    ];
    for (recording, flags) in cases {
        let (a, b) = (d.join("map.map"), d.join("live.map"));
        let mut map_args = vec!["map", "-i"];
        let rec = s(&recording);
        map_args.push(&rec);
        let a_s = s(&a);
        map_args.extend(["-o", &a_s]);
        map_args.extend(&flags);
        run(&map_args).ok();
        let b_s = s(&b);
        let mut live_args = vec!["live", "--play", &rec, "--rate", "0", "-o", &b_s];
        live_args.extend(&flags);
        let out = run(&live_args);
        let stderr = out.stderr.clone();
        out.ok();
        assert_eq!(count(&stderr, "superseded"), 0, "{stderr}");
        assert_eq!(
            std::fs::read(&a).unwrap(),
            std::fs::read(&b).unwrap(),
            "{} {flags:?}: live --rate 0 and map differ",
            recording.display()
        );
    }
}

#[test]
fn faster_than_the_network_it_drops_frames_counts_them_and_maps_the_newest() {
    let dir = tempdir();
    let d = dir.path();
    let bag = walk_bag(d, 200);
    let out = d.join("fast.map");
    // 200 frames at 10 Hz replayed 20 times as fast: 200 frames a second, above what the network takes.
    let r = run(&[
        "live",
        "--play",
        &s(&bag),
        "--rate",
        "20",
        "-o",
        &s(&out),
        "--lambda",
        "0.2",
    ]);
    let stderr = r.stderr.clone();
    r.ok();
    let (mapped, superseded) = (count(&stderr, "mapped"), count(&stderr, "superseded"));
    assert!(superseded > 0, "{stderr}");
    assert!(mapped > 1, "{stderr}");
    assert_eq!(count(&stderr, "received"), 200, "{stderr}");
    assert_eq!(mapped + superseded, 200, "{stderr}");
    let map = topomap_io::mapfile::load(&out).unwrap();
    assert!(map.len() > 1 && map.steps() == mapped, "{stderr}");
}

#[test]
fn an_image_whose_pose_comes_too_late_is_dropped() {
    let dir = tempdir();
    let d = dir.path();
    let bag = walk_bag(d, 20);
    let out = d.join("late.map");
    // Each image's pose comes 50 ms of log time after it, 12.5 ms at 4×: a wait of 1 ms drops the images (all
    // but those that a late start of the replay pushes right before their poses).
    let r = run(&[
        "live",
        "--play",
        &s(&bag),
        "--rate",
        "4",
        "-o",
        &s(&out),
        "--max-pose-wait",
        "0.001",
    ]);
    let (code, stderr) = (r.code, r.stderr);
    let dropped = count(&stderr, "pose-wait");
    assert!(dropped >= 15, "{stderr}");
    if dropped == 20 {
        assert_eq!(code, 2, "{stderr}");
        assert!(stderr.contains("no frame was mapped"), "{stderr}");
    } else {
        assert_eq!(code, 0, "{stderr}");
        assert_eq!(count(&stderr, "mapped"), 20 - dropped, "{stderr}");
    }
    let r = run(&[
        "live",
        "--play",
        &s(&bag),
        "--rate",
        "4",
        "-o",
        &s(&out),
        "--max-pose-wait",
        "0.5",
    ]);
    let stderr = r.stderr.clone();
    r.ok();
    assert_eq!(count(&stderr, "pose-wait"), 0, "{stderr}");
}

fn live_command(args: &[&str]) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_topomap"));
    cmd.arg("live")
        .args(args)
        .args(["--weights", &weights(), "--threads", "2"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    cmd
}

/// Runs `cmd`, sends `signal` once it has mapped a while, and returns its exit status, stderr and how long it
/// took to end after the signal.
fn stopped(
    mut cmd: Command,
    signal: i32,
    after: Duration,
) -> (std::process::ExitStatus, String, Duration) {
    let child = cmd.spawn().unwrap();
    std::thread::sleep(after);
    let sent = Instant::now();
    // SAFETY: kill sends a signal to our own child.
    assert_eq!(unsafe { libc::kill(child.id() as i32, signal) }, 0);
    let out = child.wait_with_output().unwrap();
    (
        out.status,
        String::from_utf8_lossy(&out.stderr).into_owned(),
        sent.elapsed(),
    )
}

#[test]
fn a_signal_writes_the_map_and_exits_0_and_resume_continues_it() {
    let dir = tempdir();
    let d = dir.path();
    let bag = walk_bag(d, 300);
    let (whole, cut, resumed) = (
        d.join("whole.map"),
        d.join("cut.map"),
        d.join("resumed.map"),
    );
    let started = Instant::now();
    run(&["map", "-i", &s(&bag), "-o", &s(&whole)]).ok();
    let uninterrupted = started.elapsed();
    for signal in [libc::SIGINT, libc::SIGTERM] {
        let cmd = live_command(&[
            "--play",
            &s(&bag),
            "--rate",
            "1",
            "-o",
            &s(&cut),
            "--checkpoint-every",
            "0.5",
        ]);
        let (status, stderr, took) = stopped(cmd, signal, Duration::from_millis(2500));
        assert_eq!(status.code(), Some(0), "{stderr}");
        assert!(took < Duration::from_secs(2), "{took:?} to stop");
        let (map, extras) = topomap_io::mapfile::load_with(&cut).unwrap();
        let c = extras.checkpoint.expect("a checkpoint");
        assert_eq!((c.input, c.inputs[0].frames), (0, 300));
        assert!(c.frame > 0 && map.steps() > 0, "{stderr}");
        // `map --resume` continues the checkpoint as `live --resume` does, to the same file.
        run(&[
            "map",
            "-i",
            &s(&bag),
            "--resume",
            &s(&cut),
            "-o",
            &s(&resumed),
        ])
        .ok();
        run(&[
            "live",
            "--play",
            &s(&bag),
            "--rate",
            "0",
            "--resume",
            &s(&cut),
            "-o",
            &s(&cut),
        ])
        .ok();
        assert_eq!(
            std::fs::read(&cut).unwrap(),
            std::fs::read(&resumed).unwrap()
        );
        // A finished run's recording is not fed twice.
        run(&[
            "live",
            "--play",
            &s(&bag),
            "--rate",
            "0",
            "--resume",
            &s(&cut),
            "-o",
            &s(&cut),
        ])
        .bad_input(&["already holds every frame"]);
    }
    // Nothing dropped before the signal (--rate 0): the resumed map is the uninterrupted one. The signal
    // comes half-way through a run as long as `map`'s.
    let cmd = live_command(&["--play", &s(&bag), "--rate", "0", "-o", &s(&cut)]);
    let (status, stderr, _) = stopped(cmd, libc::SIGINT, uninterrupted / 2);
    assert_eq!(status.code(), Some(0), "{stderr}");
    run(&[
        "live",
        "--play",
        &s(&bag),
        "--rate",
        "0",
        "--resume",
        &s(&cut),
        "-o",
        &s(&cut),
    ])
    .ok();
    assert_eq!(std::fs::read(&cut).unwrap(), std::fs::read(&whole).unwrap());
}

#[test]
fn localizing_prints_the_best_nodes_of_each_frame() {
    let dir = tempdir();
    let d = dir.path();
    let bag = walk_bag(d, 30);
    let map = d.join("walk.map");
    run(&["map", "-i", &s(&bag), "-o", &s(&map), "--lambda", "0.5"]).ok();
    let out = run(&[
        "live",
        "--play",
        &s(&bag),
        "--rate",
        "0",
        "--map",
        &s(&map),
        "--localize",
        "--top",
        "2",
    ])
    .ok();
    let lines: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 30);
    let nodes = topomap_io::mapfile::load(&map).unwrap();
    for l in &lines {
        let top = l["top"].as_array().unwrap();
        assert_eq!(top.len(), 2);
        let best = top[0][0].as_u64().unwrap() as usize;
        let want: Vec<f64> = nodes.node(best).position.to_vec();
        let got: Vec<f64> = serde_json::from_value(l["node_position"].clone()).unwrap();
        assert_eq!(got, want);
        assert!(top[0][1].as_f64().unwrap() >= top[1][1].as_f64().unwrap());
    }
}

#[test]
fn bad_flags_and_inputs_exit_2_with_one_line() {
    let dir = tempdir();
    let d = dir.path();
    let out = s(&d.join("x.map"));
    let bag = s(&fixtures().join("ros1.bag"));
    run(&["live", "--play", &bag, "--rate=-1", "-o", &out]).bad_input(&["--rate"]);
    run(&["live", "--play", &bag, "--max-pose-wait", "0", "-o", &out])
        .bad_input(&["--max-pose-wait"]);
    run(&["live", "--play", &s(&fixtures().join("tum")), "-o", &out])
        .bad_input(&["only recordings of messages"]);
    run(&["live", "--play", &bag, "-o", &out]).bad_input(&["several image topics"]);
}

#[test]
fn malformed_images_are_counted_and_skipped_with_one_warning() {
    let dir = tempdir();
    let d = dir.path();
    let good = image::RgbImage::from_fn(48, 32, |x, y| image::Rgb([x as u8 * 5, y as u8 * 7, 90]));
    let mut jpeg = Vec::new();
    good.write_to(
        &mut std::io::Cursor::new(&mut jpeg),
        image::ImageFormat::Jpeg,
    )
    .unwrap();
    let truncated = jpeg[..jpeg.len() / 2].to_vec();
    let bag = d.join("bad.mcap");
    // Every third image a truncated JPEG, every third one not a JPEG at all.
    common::ros2_bag::write_bag(&bag, 30, &[jpeg, truncated, b"not a jpeg".to_vec()]);
    let out = d.join("bad.map");
    let r = run(&["live", "--play", &s(&bag), "--rate", "0", "-o", &s(&out)]);
    let stderr = r.stderr.clone();
    r.ok();
    assert_eq!(count(&stderr, "image-data"), 20, "{stderr}");
    assert_eq!(count(&stderr, "mapped"), 10, "{stderr}");
    let warnings: Vec<&str> = stderr.lines().filter(|l| l.contains("warning:")).collect();
    assert_eq!(warnings.len(), 1, "{stderr}");
    assert!(
        warnings[0].contains("/camera/image/compressed message #1"),
        "{stderr}"
    );
    assert_eq!(topomap_io::mapfile::load(&out).unwrap().steps(), 10);
}

#[test]
fn a_recording_cut_short_ends_the_replay_without_a_stall() {
    let dir = tempdir();
    let d = dir.path();
    let bag = walk_bag(d, 60);
    let bytes = std::fs::read(&bag).unwrap();
    std::fs::write(&bag, &bytes[..bytes.len() * 3 / 5]).unwrap();
    let out = d.join("cut.map");
    let mut child = live_command(&["--play", &s(&bag), "--rate", "0", "-o", &s(&out)])
        .spawn()
        .unwrap();
    let start = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        assert!(start.elapsed() < Duration::from_secs(120), "still running");
        std::thread::sleep(Duration::from_millis(50));
    };
    let stderr = std::io::read_to_string(child.stderr.take().unwrap()).unwrap();
    // The readers either stop at the cut (bad input, the map so far written as a checkpoint) or recover what
    // precedes it; either way the replay ends.
    match status.code() {
        Some(2) => {
            let last = stderr.trim_end().lines().last().unwrap();
            assert!(last.starts_with("topomap: "), "{stderr}");
        }
        Some(0) => {}
        other => panic!("exit {other:?}: {stderr}"),
    }
}

#[test]
fn checkpoints_are_written_while_it_runs_so_kill_9_loses_little() {
    let dir = tempdir();
    let d = dir.path();
    let bag = walk_bag(d, 300);
    let out = d.join("k.map");
    let cmd = live_command(&[
        "--play",
        &s(&bag),
        "--rate",
        "1",
        "-o",
        &s(&out),
        "--checkpoint-every",
        "0.3",
    ]);
    let (status, stderr, _) = stopped(cmd, libc::SIGKILL, Duration::from_millis(3000));
    assert_eq!(status.code(), None, "{stderr}");
    let (map, extras) = topomap_io::mapfile::load_with(&out).expect("a checkpoint before the kill");
    let c = extras.checkpoint.expect("a checkpoint");
    assert!(c.input == 0 && c.frame > 0 && map.steps() > 0);
    // It continues.
    run(&[
        "live",
        "--play",
        &s(&bag),
        "--rate",
        "0",
        "--resume",
        &s(&out),
        "-o",
        &s(&out),
    ])
    .ok();
    let (_, extras) = topomap_io::mapfile::load_with(&out).unwrap();
    assert_eq!(extras.checkpoint.unwrap().input, 1);
}
