//! A ROS 2 recording written with the `mcap` crate, as `ros2 bag record` writes one: CDR-encoded
//! `sensor_msgs/msg/CompressedImage` JPEGs at 10 Hz on `/camera/image/compressed` and
//! `geometry_msgs/msg/PoseStamped` at 20 Hz on `/pose`, stamped in their headers. Shared by the end-to-end tests
//! and the stream_memory bench.

use std::collections::BTreeMap;
use std::fs;
use std::path::Path;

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
pub fn write_bag(path: &Path, frames: usize, jpegs: &[Vec<u8>]) {
    write_bag_with(path, frames, jpegs, 2);
}

/// [`write_bag`] with `poses_per_frame` poses a frame (at least 2): each image is stamped and logged with the
/// pose after the first of its frame's.
pub fn write_bag_with(path: &Path, frames: usize, jpegs: &[Vec<u8>], poses_per_frame: usize) {
    write_bag_along(path, frames, jpegs, poses_per_frame, |x| {
        [x, 0.3 * (x / 4.0).sin()]
    });
}

/// [`write_bag_with`] along the path `at(distance)` (x, y in metres, the distance walked at 0.1 m a frame).
pub fn write_bag_along(
    path: &Path,
    frames: usize,
    jpegs: &[Vec<u8>],
    poses_per_frame: usize,
    at: impl Fn(f64) -> [f64; 2],
) {
    let p = poses_per_frame.max(2);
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
    for k in 0..p * frames + 2 {
        let t = start + k as u64 * (100_000_000 / p as u64);
        let mut pose = Cdr::new();
        pose.header(t, "odom");
        let [x, y] = at(0.05 * k as f64 * 2.0 / p as f64);
        for v in [x, y, 0.0, 0.0, 0.0, 0.0, 1.0] {
            pose.f64(v);
        }
        write(poses, k as u32, t, &pose.0);
        if k % p == 1 && k / p < frames {
            let mut image = Cdr::new();
            image.header(t, "camera");
            image.string("jpeg");
            image.bytes(&jpegs[(k / p) % jpegs.len()]);
            write(images, (k / p) as u32, t, &image.0);
        }
    }
    bag.finish().expect("finish the bag");
}

/// Makes the MCAP file at `path` lie in its summary: its Statistics record declares `count` messages on every
/// channel (and `count` times the channels in all). The summary CRC is zeroed, which says "not computed".
pub fn misdeclare_counts(path: &Path, count: u64) {
    const STATISTICS: u8 = 0x0B;
    // The footer record (opcode, length, summary start, summary offset start, CRC) and the closing magic.
    const TAIL: usize = 1 + 8 + 20 + 8;
    let mut bytes = fs::read(path).expect("read the bag");
    let footer = bytes.len() - TAIL;
    let u64_at = |b: &[u8], at: usize| u64::from_le_bytes(b[at..at + 8].try_into().unwrap());
    let mut at = u64_at(&bytes, footer + 9) as usize;
    bytes[footer + 25..footer + 29].fill(0);
    let mut found = false;
    while at < footer {
        let (opcode, len) = (bytes[at], u64_at(&bytes, at + 1) as usize);
        let body = at + 9;
        if opcode == STATISTICS {
            // message_count u64, schema u16, channel/attachment/metadata/chunk counts u32, start/end u64.
            let map = body + 8 + 2 + 4 * 4 + 8 + 8;
            let map_len = u32::from_le_bytes(bytes[map..map + 4].try_into().unwrap()) as usize;
            let entries = map_len / 10;
            bytes[body..body + 8].copy_from_slice(&(count * entries as u64).to_le_bytes());
            for e in 0..entries {
                let value = map + 4 + 10 * e + 2;
                bytes[value..value + 8].copy_from_slice(&count.to_le_bytes());
            }
            found = true;
        }
        at = body + len;
    }
    assert!(found, "{}: no Statistics record", path.display());
    fs::write(path, bytes).expect("write the bag");
}
