//! Peak memory of `topomap extract` and `topomap map` on a robot recording as it grows: a ROS 2 bag (one MCAP
//! file) of N camera frames, and one of 10 N. Frames flow from the bag through decoding and the network to
//! the mapper a chunk at a time, so the peaks should differ by little more than the features `extract`
//! keeps (4 KiB a frame); the target is within 1.2× of each other.
//!
//! The bags are written here with the `mcap` crate: `sensor_msgs/msg/CompressedImage` JPEGs (a handful of
//! distinct 640×480 frames, repeated) at 10 Hz on `/camera/image/compressed` and `geometry_msgs/msg/PoseStamped`
//! at 20 Hz on `/pose`, CDR-encoded, stamped in their headers. The weights are deterministic random ones; each
//! child's peak resident set size comes from `wait4`.
//!
//!     cargo bench -p topomap-cli --bench stream_memory -- [--frames 300,3000] [--batch 8] [--threads 2]

use std::collections::BTreeMap;
use std::fs;
use std::time::Instant;

mod common;
// The tests' bag writer; the bench uses only part of it.
#[allow(dead_code)]
#[path = "../../tests/common/ros2_bag.rs"]
mod ros2_bag;

use common::{random_weights, run_topomap_measured, write_image, DISTINCT_IMAGES, NOISE};

/// The peaks of the longest and the shortest bag may differ by this factor.
const TARGET_RATIO: f64 = 1.2;

struct Options {
    frames: Vec<usize>,
    batch: usize,
    threads: usize,
}

fn parse_options() -> Options {
    let mut opts = Options {
        frames: vec![300, 3000],
        batch: 8,
        threads: 2,
    };
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        let mut value = || args.next().unwrap_or_else(|| panic!("{arg} needs a value"));
        match arg.as_str() {
            "--frames" => {
                opts.frames = value()
                    .split(',')
                    .map(|n| {
                        n.parse()
                            .expect("--frames takes a comma-separated list of counts")
                    })
                    .collect()
            }
            "--batch" => opts.batch = value().parse().expect("--batch takes a number"),
            "--threads" => opts.threads = value().parse().expect("--threads takes a number"),
            // `cargo bench` passes --bench; anything else is a mistake worth stopping on.
            "--bench" => {}
            other => panic!("unknown argument {other}"),
        }
    }
    opts
}

fn main() {
    let opts = parse_options();
    let exe = env!("CARGO_BIN_EXE_topomap");
    let dir = tempfile::tempdir().expect("temporary directory");
    let jpegs: Vec<Vec<u8>> = (0..DISTINCT_IMAGES)
        .map(|k| {
            let path = dir.path().join(format!("img{k}.jpeg"));
            write_image(&path, k as u32, (640, 480), NOISE);
            fs::read(&path).expect("read the JPEG back")
        })
        .collect();
    let weights = random_weights(exe, dir.path());

    let mut peaks: BTreeMap<&str, Vec<(usize, f64)>> = BTreeMap::new();
    for &frames in &opts.frames {
        let bag = dir.path().join(format!("run-{frames}.mcap"));
        ros2_bag::write_bag(&bag, frames, &jpegs);
        let bag_mib = fs::metadata(&bag).expect("the bag").len() as f64 / (1024.0 * 1024.0);
        for command in ["extract", "map"] {
            let output = dir.path().join(format!("out-{command}"));
            let start = Instant::now();
            let (status, peak_mib) = run_topomap_measured(
                exe,
                command,
                [&bag, &weights, &output],
                opts.batch,
                opts.threads,
            );
            let seconds = start.elapsed().as_secs_f64();
            assert!(
                status.success(),
                "topomap {command} failed on {frames} frames"
            );
            println!(
                "stream memory: command={command} frames={frames} bag_mib={bag_mib:.1} batch={} threads={} \
                 peak_rss_mib={peak_mib:.1} seconds={seconds:.1} frames_per_s={:.1}",
                opts.batch,
                opts.threads,
                frames as f64 / seconds,
            );
            peaks.entry(command).or_default().push((frames, peak_mib));
        }
    }
    for (command, runs) in &peaks {
        if let (Some(&(n0, m0)), Some(&(n1, m1))) = (runs.first(), runs.last()) {
            if n1 > n0 {
                let ratio = m1 / m0;
                println!(
                    "stream memory: command={command} ratio={ratio:.3} peak of {n1} frames / peak of {n0} \
                     within_{TARGET_RATIO}={}",
                    ratio <= TARGET_RATIO
                );
            }
        }
    }
}
