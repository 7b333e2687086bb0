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
use std::path::Path;
use std::time::Instant;

mod common;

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

/// CDR (little endian) as ROS 2 writes it: a 4-byte encapsulation header, then fields aligned to their size
/// from the end of that header.
struct Cdr(Vec<u8>);

impl Cdr {
    fn new() -> Cdr {
        Cdr(vec![0, 1, 0, 0])
    }
    fn align(&mut self, n: usize) {
        while !(self.0.len() - 4).is_multiple_of(n) {
            self.0.push(0);
        }
    }
    fn u32(&mut self, v: u32) {
        self.align(4);
        self.0.extend(v.to_le_bytes());
    }
    fn f64(&mut self, v: f64) {
        self.align(8);
        self.0.extend(v.to_le_bytes());
    }
    fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.0.extend(s.as_bytes());
        self.0.push(0);
    }
    fn bytes(&mut self, b: &[u8]) {
        self.u32(b.len() as u32);
        self.0.extend(b);
    }
    /// `std_msgs/Header` at `t` nanoseconds.
    fn header(&mut self, t: u64, frame: &str) {
        self.u32((t / 1_000_000_000) as u32);
        self.u32((t % 1_000_000_000) as u32);
        self.string(frame);
    }
}

/// A bag of `frames` images at 10 Hz along a 0.1 m-per-frame walk, with poses at 20 Hz.
fn write_bag(path: &Path, frames: usize, jpegs: &[Vec<u8>]) {
    let file = std::io::BufWriter::new(fs::File::create(path).expect("create the bag"));
    let mut bag = mcap::Writer::with_options(
        file,
        mcap::WriteOptions::new().compression(None).profile("ros2"),
    )
    .expect("start the bag");
    let none = BTreeMap::new();
    let image_schema = bag
        .add_schema("sensor_msgs/msg/CompressedImage", "ros2msg", b"")
        .expect("schema");
    let pose_schema = bag
        .add_schema("geometry_msgs/msg/PoseStamped", "ros2msg", b"")
        .expect("schema");
    let images = bag
        .add_channel(image_schema, "/camera/image/compressed", "cdr", &none)
        .expect("channel");
    let poses = bag
        .add_channel(pose_schema, "/pose", "cdr", &none)
        .expect("channel");
    let start = 1_700_000_000_000_000_000u64;
    let mut write = |channel, sequence, t, data: &[u8]| {
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence,
            log_time: t,
            publish_time: t,
        };
        bag.write_to_known_channel(&header, data)
            .expect("write a message");
    };
    for k in 0..2 * frames + 2 {
        let t = start + k as u64 * 50_000_000;
        let mut pose = Cdr::new();
        pose.header(t, "odom");
        let x = 0.05 * k as f64;
        for v in [x, 0.3 * (x / 4.0).sin(), 0.0, 0.0, 0.0, 0.0, 1.0] {
            pose.f64(v);
        }
        write(poses, k as u32, t, &pose.0);
        if k % 2 == 1 && k / 2 < frames {
            let mut image = Cdr::new();
            image.header(t, "camera");
            image.string("jpeg");
            image.bytes(&jpegs[(k / 2) % jpegs.len()]);
            write(images, (k / 2) as u32, t, &image.0);
        }
    }
    bag.finish().expect("finish the bag");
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
        write_bag(&bag, frames, &jpegs);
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
