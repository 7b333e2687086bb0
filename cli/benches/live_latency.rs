//! The online path's latency and memory: `topomap live --play` on ROS 2 recordings of 640×480 JPEGs at 10 Hz
//! with poses at 100 Hz (written here with the tests' bag writer).
//!
//! 1. The single-frame cost, measured first in this process: a JPEG decoded and its features extracted on
//!    `--threads` threads (the median of 100 frames, and their 95th percentile for the extractor's own tail).
//! 2. Latency: the recording replayed at a rate whose frame interval is twice that cost (input below capacity);
//!    the arrival-to-map-update latency p50/p95 from the run's last status line, against the single-frame cost
//!    (the mean of its medians before and after the replay: a shared machine's speed drifts within a minute).
//!    It includes the wait for the pose after each image's stamp (10 ms of log time, over the rate).
//! 3. Memory: peak resident set size of replays of 1,000 and 10,000 frames (320×240) at 50× real time, above
//!    what the network takes, and the ratio of the two. The robot drives laps of a circle 31 m round, so that
//!    both runs end with a map of the same size: what grows with the frames is the pipeline's, not the map's.
//!
//!     cargo bench -p topomap-cli --bench live_latency -- [--threads 2] [--latency-frames 100] [--frames 1000,10000]

use std::fs;
use std::time::{Duration, Instant};

mod common;
#[allow(dead_code)]
#[path = "../../tests/common/ros2_bag.rs"]
mod ros2_bag;

use common::{random_weights, run_measured, write_image, DISTINCT_IMAGES, NOISE};

/// Poses per frame of the recordings: odometry at 100 Hz.
const POSES_PER_FRAME: usize = 10;

/// The radius of the memory runs' laps, metres (a lap is 314 frames).
const LAP_RADIUS: f64 = 5.0;

struct Options {
    threads: usize,
    latency_frames: usize,
    frames: Vec<usize>,
}

fn parse_options() -> Options {
    let mut opts = Options {
        threads: 2,
        latency_frames: 100,
        frames: vec![1000, 10_000],
    };
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        let mut value = || args.next().unwrap_or_else(|| panic!("{arg} needs a value"));
        match arg.as_str() {
            "--threads" => opts.threads = value().parse().expect("--threads takes a number"),
            "--latency-frames" => {
                opts.latency_frames = value().parse().expect("--latency-frames takes a number")
            }
            "--frames" => {
                opts.frames = value()
                    .split(',')
                    .map(|n| n.parse().expect("--frames takes counts"))
                    .collect()
            }
            "--bench" => {}
            other => panic!("unknown argument {other}"),
        }
    }
    opts
}

fn jpegs(dir: &std::path::Path, size: (u32, u32)) -> Vec<Vec<u8>> {
    (0..DISTINCT_IMAGES)
        .map(|k| {
            let path = dir.join(format!("img{k}-{}.jpeg", size.0));
            write_image(&path, k as u32, size, NOISE);
            fs::read(&path).expect("read the JPEG back")
        })
        .collect()
}

/// The number before `unit` after `label` in `line` ("p95 81.3 ms").
fn ms_after(line: &str, label: &str) -> f64 {
    let rest = &line[line
        .find(label)
        .unwrap_or_else(|| panic!("no {label} in {line}"))
        + label.len()..];
    rest.split_whitespace()
        .next()
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no number after {label} in {line}"))
}

fn main() {
    let opts = parse_options();
    let exe = env!("CARGO_BIN_EXE_topomap");
    let dir = tempfile::tempdir().expect("temporary directory");
    let weights = random_weights(exe, dir.path());
    let vga = jpegs(dir.path(), (640, 480));

    // 1. One frame: decode and extract, as the worker does.
    let net = topomap_io::features::load_extractor(&weights, false, topomap::Precision::F32)
        .expect("weights")
        .with_threads(opts.threads)
        .expect("threads");
    // The median and 95th percentile of 100 frames; measured again after the replay, since a shared machine's
    // speed drifts.
    let single_frame = || {
        let mut costs: Vec<Duration> = (0..100)
            .map(|k| {
                let start = Instant::now();
                let img = image::load_from_memory(&vga[k % vga.len()])
                    .expect("JPEG")
                    .to_rgb8();
                net.features_of_image(&img).expect("features");
                start.elapsed()
            })
            .collect();
        costs.sort();
        let at = |p: f64| costs[((costs.len() - 1) as f64 * p).round() as usize].as_secs_f64();
        (at(0.5), at(0.95))
    };
    let (frame, frame_p95) = single_frame();
    println!(
        "live latency: single frame decode+extract median={:.1} ms p95={:.1} ms threads={}",
        frame * 1e3,
        frame_p95 * 1e3,
        opts.threads
    );

    // 2. Latency below capacity: a frame every 2 × the single-frame cost.
    let bag = dir.path().join("latency.mcap");
    ros2_bag::write_bag_with(&bag, opts.latency_frames, &vga, POSES_PER_FRAME);
    let rate = 0.1 / (2.0 * frame);
    let out = std::process::Command::new(exe)
        .args(["live", "--play"])
        .arg(&bag)
        .args([
            "--rate",
            &format!("{rate:.4}"),
            "--status-every",
            "1000",
            "--threads",
        ])
        .arg(opts.threads.to_string())
        .arg("--weights")
        .arg(&weights)
        .arg("-o")
        .arg(dir.path().join("latency.map"))
        .output()
        .expect("run topomap live");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let line = stderr
        .lines()
        .rev()
        .find(|l| l.contains("latency p50"))
        .expect("a status line");
    let (p50, p95) = (ms_after(line, "latency p50"), ms_after(line, "p95"));
    let (after, after_p95) = single_frame();
    println!(
        "live latency: single frame after the replay median={:.1} ms p95={:.1} ms (before {:.1} ms); the ratios are \
         to the medians' mean",
        after * 1e3,
        after_p95 * 1e3,
        frame * 1e3
    );
    let frame = (frame + after) / 2.0;
    println!(
        "live latency: frames={} rate={rate:.3} (a frame every {:.1} ms) pose_wait={:.1} ms p50={p50:.1} ms p95={p95:.1} ms \
         p50/frame={:.2} p95/frame={:.2}",
        opts.latency_frames,
        100.0 / rate,
        10.0 / rate,
        p50 / (frame * 1e3),
        p95 / (frame * 1e3)
    );
    println!("live latency: {line}");

    // 3. Memory above capacity.
    let qvga = jpegs(dir.path(), (320, 240));
    let mut peaks = Vec::new();
    for &frames in &opts.frames {
        let bag = dir.path().join(format!("memory-{frames}.mcap"));
        ros2_bag::write_bag_along(&bag, frames, &qvga, POSES_PER_FRAME, |d| {
            [
                LAP_RADIUS * (d / LAP_RADIUS).cos(),
                LAP_RADIUS * (d / LAP_RADIUS).sin(),
            ]
        });
        let start = Instant::now();
        let (status, peak) = run_measured(
            std::process::Command::new(exe)
                .args(["--quiet", "live", "--play"])
                .arg(&bag)
                .args(["--rate", "50", "--threads"])
                .arg(opts.threads.to_string())
                .arg("--weights")
                .arg(&weights)
                .arg("-o")
                .arg(dir.path().join("memory.map")),
        );
        assert!(status.success(), "topomap live failed on {frames} frames");
        let map = topomap_io::mapfile::load(&dir.path().join("memory.map")).expect("the map");
        println!(
            "live memory: frames={frames} rate=50 mapped={} nodes={} peak_rss_mib={peak:.1} seconds={:.1}",
            map.steps(),
            map.len(),
            start.elapsed().as_secs_f64()
        );
        fs::remove_file(&bag).expect("remove the bag");
        peaks.push((frames, peak));
    }
    if let (Some(&(n0, m0)), Some(&(n1, m1))) = (peaks.first(), peaks.last()) {
        if n1 > n0 {
            println!(
                "live memory: ratio={:.3} peak of {n1} frames / peak of {n0}",
                m1 / m0
            );
        }
    }
}
