//! The online placer: images placed on a pose stream as it arrives, held to the recording readers' rule
//! (`Trajectory::interpolate` over every pose), the /tf chain composed by hand, malformed messages counted by
//! kind and skipped.

use approx::assert_relative_eq;
use proptest::prelude::*;
use topomap_robot::live::{Dropped, Malformed, Message, PlaceOptions, Placer, PoseSource, Sources};
use topomap_robot::{Pose, PoseSample, Trajectory};

/// A CDR message body (little-endian, after the encapsulation header).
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
    fn u32(&mut self, v: u32) -> &mut Self {
        self.align(4);
        self.0.extend(v.to_le_bytes());
        self
    }
    fn u8(&mut self, v: u8) -> &mut Self {
        self.0.push(v);
        self
    }
    fn f64(&mut self, v: f64) -> &mut Self {
        self.align(8);
        self.0.extend(v.to_le_bytes());
        self
    }
    fn string(&mut self, s: &str) -> &mut Self {
        self.u32(s.len() as u32 + 1);
        self.0.extend(s.as_bytes());
        self.0.push(0);
        self
    }
    fn bytes(&mut self, b: &[u8]) -> &mut Self {
        self.u32(b.len() as u32);
        self.0.extend(b);
        self
    }
    fn header(&mut self, ns: u64, frame: &str) -> &mut Self {
        self.u32((ns / 1_000_000_000) as u32);
        self.u32((ns % 1_000_000_000) as u32);
        self.string(frame)
    }
    fn pose(&mut self, p: [f64; 3], q: [f64; 4]) -> &mut Self {
        for v in p.into_iter().chain(q) {
            self.f64(v);
        }
        self
    }
}

/// The stamp a header of `ns` nanoseconds decodes to.
fn secs(ns: u64) -> f64 {
    (ns / 1_000_000_000) as f64 + (ns % 1_000_000_000) as f64 * 1e-9
}

fn yaw_quat(yaw: f64) -> [f64; 4] {
    [0.0, 0.0, (yaw / 2.0).sin(), (yaw / 2.0).cos()]
}

fn pose_msg(ns: u64, p: [f64; 3], q: [f64; 4], received: u64) -> Message {
    let mut m = Cdr::new();
    m.header(ns, "odom").pose(p, q);
    Message::cdr("/pose", "geometry_msgs/msg/PoseStamped", m.0, received)
}

/// A 2×1 rgb8 image, or one with the fields given.
fn raw_image(
    ns: u64,
    encoding: &str,
    width: u32,
    step: u32,
    data: &[u8],
    received: u64,
) -> Message {
    let mut m = Cdr::new();
    m.header(ns, "cam")
        .u32(1)
        .u32(width)
        .string(encoding)
        .u8(0)
        .u32(step)
        .bytes(data);
    Message::cdr("/cam", "sensor_msgs/msg/Image", m.0, received)
}

fn image_msg(ns: u64, received: u64) -> Message {
    raw_image(ns, "rgb8", 2, 6, &[1, 2, 3, 4, 5, 6], received)
}

fn placer(wait_ns: Option<u64>) -> Placer {
    Placer::new(
        Sources {
            image_topic: "/cam".into(),
            pose: PoseSource::Topic("/pose".into()),
        },
        PlaceOptions {
            max_pose_gap: 0.5,
            max_pose_wait_ns: wait_ns,
            pose_history: 60.0,
        },
    )
}

#[test]
fn an_image_is_placed_once_a_pose_after_its_stamp_arrives() {
    let mut p = placer(None);
    assert!(p
        .push(pose_msg(1_000_000_000, [0.0; 3], yaw_quat(0.0), 0))
        .is_empty());
    // Stamped 1.25 s: the pose at 1.0 s alone cannot place it.
    assert!(p.push(image_msg(1_250_000_000, 1)).is_empty());
    assert_eq!(p.waiting(), 1);
    let placed = p.push(pose_msg(1_500_000_000, [2.0, 4.0, 0.0], yaw_quat(0.5), 2));
    // a = (1.25 - 1.0) / (1.5 - 1.0) = 0.5: (1, 2, 0), yaw 0.25.
    assert_eq!(placed.len(), 1);
    assert_relative_eq!(placed[0].position[0], 1.0, epsilon = 1e-12);
    assert_relative_eq!(placed[0].position[1], 2.0, epsilon = 1e-12);
    assert_relative_eq!(placed[0].yaw, 0.25, epsilon = 1e-12);
    assert_eq!(placed[0].item, 0);
    assert_eq!(placed[0].decode().unwrap().as_raw(), &[1, 2, 3, 4, 5, 6]);
}

#[test]
fn an_image_whose_pose_does_not_come_in_time_is_dropped() {
    let mut p = placer(Some(100));
    p.push(pose_msg(1_000_000_000, [0.0; 3], yaw_quat(0.0), 0));
    assert!(p.push(image_msg(1_100_000_000, 1_000)).is_empty());
    p.tick(1_100);
    assert_eq!(p.waiting(), 1, "100 ns after it arrived, it still waits");
    p.tick(1_101);
    assert_eq!(p.waiting(), 0);
    assert_eq!(p.counts().dropped(Dropped::PoseWait), 1);
    // The pose that would have placed it places nothing now.
    assert!(p
        .push(pose_msg(1_200_000_000, [1.0; 3], yaw_quat(0.0), 1_200))
        .is_empty());
}

#[test]
fn images_outside_the_poses_or_in_a_gap_are_dropped_by_reason() {
    let mut p = placer(None);
    p.push(pose_msg(1_000_000_000, [0.0; 3], yaw_quat(0.0), 0));
    p.push(image_msg(900_000_000, 1)); // before the first pose: known at once
    assert_eq!(p.counts().dropped(Dropped::BeforeFirst), 1);
    p.push(image_msg(1_300_000_000, 2)); // the next pose is 1 s later: a gap
    p.push(pose_msg(2_000_000_000, [1.0; 3], yaw_quat(0.0), 3));
    assert_eq!(p.counts().dropped(Dropped::Gap), 1);
    p.push(image_msg(2_000_000_000, 4)); // at the last pose: placed only at the end, on it
    p.push(image_msg(2_100_000_000, 5)); // after the last pose
    assert!(p
        .push(pose_msg(1_900_000_000, [9.0; 3], yaw_quat(0.0), 6))
        .is_empty());
    assert_eq!(p.counts().malformed(Malformed::StampBackwards), 1);
    let placed = p.finish();
    assert_eq!(placed.len(), 1);
    assert_eq!(placed[0].position, [1.0; 3]);
    assert_eq!(p.counts().dropped(Dropped::AfterLast), 1);
    assert_eq!(p.counts().images, 4);
    assert_eq!(p.counts().poses, 3);
}

#[test]
fn malformed_messages_are_counted_by_kind_with_one_warning_each() {
    let mut p = placer(None);
    let q = yaw_quat(0.0);
    p.push(pose_msg(1_000_000_000, [0.0; 3], q, 0));
    // Pose faults: a NaN quaternion, a non-unit one, a NaN position, truncated, the wrong type.
    p.push(pose_msg(
        1_100_000_000,
        [0.0; 3],
        [f64::NAN, 0.0, 0.0, 1.0],
        1,
    ));
    p.push(pose_msg(1_100_000_000, [0.0; 3], [0.0, 0.0, 0.0, 2.0], 1));
    p.push(pose_msg(1_100_000_000, [0.0; 3], [0.0, 0.0, 0.0, 0.5], 1));
    p.push(pose_msg(1_100_000_000, [f64::NAN, 0.0, 0.0], q, 1));
    let mut short = pose_msg(1_100_000_000, [0.0; 3], q, 1);
    short.data.truncate(30);
    p.push(short);
    let mut wrong = pose_msg(1_100_000_000, [0.0; 3], q, 1);
    wrong.ros_type = "sensor_msgs/msg/Imu".into();
    p.push(wrong);
    // Image faults found when placed: a short header; found when decoded: an unknown encoding, a step smaller
    // than the row, a truncated JPEG.
    let mut header = image_msg(1_200_000_000, 2);
    header.data.truncate(9);
    p.push(header);
    p.push(raw_image(1_200_000_000, "yuv9", 2, 6, &[0; 6], 2));
    p.push(raw_image(1_200_000_000, "rgb8", 2, 5, &[0; 5], 2));
    let jpeg = {
        let img =
            image::RgbImage::from_fn(16, 16, |x, y| image::Rgb([x as u8 * 9, y as u8 * 9, 7]));
        let mut out = Vec::new();
        img.write_to(
            &mut std::io::Cursor::new(&mut out),
            image::ImageFormat::Jpeg,
        )
        .unwrap();
        out.truncate(out.len() / 2);
        out
    };
    let mut m = Cdr::new();
    m.header(1_200_000_000, "cam").string("jpeg").bytes(&jpeg);
    p.push(Message::cdr(
        "/cam",
        "sensor_msgs/msg/CompressedImage",
        m.0,
        2,
    ));
    let placed = p.push(pose_msg(1_300_000_000, [1.0; 3], q, 3));
    assert_eq!(
        placed.len(),
        3,
        "every image with a readable stamp is placed"
    );
    let kinds: Vec<Malformed> = placed.iter().map(|i| i.decode().unwrap_err().0).collect();
    assert_eq!(
        kinds,
        [Malformed::Encoding, Malformed::Layout, Malformed::ImageData]
    );
    for (kind, what) in kinds.into_iter().zip(["yuv9", "step 5", "jpeg"]) {
        let msg = placed
            .iter()
            .find_map(|i| i.decode().err().filter(|e| e.0 == kind))
            .unwrap()
            .1;
        assert!(msg.contains(what), "{msg}");
        p.count_malformed(kind, msg);
    }
    let c = p.counts();
    assert_eq!(c.malformed(Malformed::Quaternion), 3);
    assert_eq!(c.malformed(Malformed::Position), 1);
    assert_eq!(c.malformed(Malformed::Unparsable), 2);
    assert_eq!(c.malformed(Malformed::WrongType), 1);
    assert_eq!(c.malformed(Malformed::Encoding), 1);
    let warnings = p.take_warnings();
    let kinds: Vec<Malformed> = warnings.iter().map(|w| w.kind).collect();
    assert_eq!(
        kinds,
        [
            Malformed::Quaternion,
            Malformed::Position,
            Malformed::Unparsable,
            Malformed::WrongType,
            Malformed::Encoding,
            Malformed::Layout,
            Malformed::ImageData
        ]
    );
    assert!(
        warnings[0].what.contains("topic /pose message #1"),
        "{}",
        warnings[0].what
    );
    assert!(p.take_warnings().is_empty(), "one warning per kind");
    // The stream goes on: a good image is placed.
    p.push(image_msg(1_400_000_000, 4));
    assert_eq!(p.push(pose_msg(1_500_000_000, [2.0; 3], q, 5)).len(), 1);
}

fn tf_msg(topic: &str, transforms: &[(u64, &str, &str, [f64; 3], f64)], received: u64) -> Message {
    let mut m = Cdr::new();
    m.u32(transforms.len() as u32);
    for &(ns, parent, child, p, yaw) in transforms {
        m.header(ns, parent).string(child).pose(p, yaw_quat(yaw));
    }
    Message::cdr(topic, "tf2_msgs/msg/TFMessage", m.0, received)
}

#[test]
fn the_tf_chain_is_composed_once_each_moving_edge_has_passed_the_stamp() {
    let mut p = Placer::new(
        Sources {
            image_topic: "/cam".into(),
            pose: PoseSource::Tf {
                parent: "map".into(),
                child: "base_link".into(),
            },
        },
        PlaceOptions {
            max_pose_wait_ns: None,
            ..PlaceOptions::default()
        },
    );
    let h = std::f64::consts::FRAC_PI_2;
    // map -> odom: static, at (1, 0) turned 90°; odom -> base_link moving along x.
    p.push(tf_msg(
        "/tf_static",
        &[(0, "map", "odom", [1.0, 0.0, 0.0], h)],
        0,
    ));
    p.push(tf_msg(
        "/tf",
        &[(1_000_000_000, "odom", "base_link", [0.0; 3], 0.0)],
        1,
    ));
    p.push(image_msg(1_250_000_000, 2));
    let placed = p.push(tf_msg(
        "/tf",
        &[(1_500_000_000, "odom", "base_link", [1.0, 0.0, 0.0], 0.0)],
        3,
    ));
    assert!(
        placed.is_empty(),
        "the sample at 1.5 s is not final until a later one"
    );
    let placed = p.push(tf_msg(
        "/tf",
        &[(1_600_000_000, "odom", "base_link", [2.0, 0.0, 0.0], 0.0)],
        4,
    ));
    // At 1.25 s base_link is at (0.5, 0) in odom; turned 90° that is (0, 0.5), plus (1, 0): (1, 0.5), yaw 90°.
    assert_eq!(placed.len(), 1);
    assert_relative_eq!(placed[0].position[0], 1.0, epsilon = 1e-12);
    assert_relative_eq!(placed[0].position[1], 0.5, epsilon = 1e-12);
    assert_relative_eq!(placed[0].yaw, h, epsilon = 1e-12);
}

/// One step of a stream: a pose sample or an image, by stamp index.
#[derive(Debug, Clone)]
enum Item {
    Pose(u64, f64, f64),
    Image(u64),
}

/// Pose and image stamps (nanoseconds, each stream ascending, equal stamps allowed) and the order they
/// arrive in: each image may arrive before or after the poses around it.
fn streams() -> impl Strategy<Value = Vec<Item>> {
    (
        prop::collection::vec((0u64..400_000_000, -5.0..5.0f64, -3.0..3.0f64), 0..25),
        prop::collection::vec((0u64..400_000_000, 0u64..300_000_000), 0..25),
    )
        .prop_map(|(poses, images)| {
            let mut t = 1_000_000_000u64;
            let poses: Vec<(u64, f64, f64)> = poses
                .into_iter()
                .map(|(dt, x, yaw)| {
                    t += dt;
                    (t, x, yaw)
                })
                .collect();
            let (mut s, mut arrived) = (900_000_000u64, 0);
            let mut arrivals: Vec<(u64, Item)> = poses
                .iter()
                .map(|&(t, x, yaw)| (t, Item::Pose(t, x, yaw)))
                .collect();
            for (dt, late) in images {
                s += dt;
                // Images arrive in the order of their stamps.
                arrived = (s + late).max(arrived);
                arrivals.push((arrived, Item::Image(s)));
            }
            // Stable: an image arriving with a pose of the same time comes after it.
            arrivals.sort_by_key(|a| a.0);
            arrivals.into_iter().map(|a| a.1).collect()
        })
}

proptest! {
    #[test]
    fn online_placement_equals_the_readers_placement(items in streams()) {
        let mut p = placer(None);
        let mut placed = Vec::new();
        let mut samples = Vec::new();
        let mut images = Vec::new();
        for (k, item) in items.iter().enumerate() {
            match *item {
                Item::Pose(ns, x, yaw) => {
                    let pose = Pose { translation: [x, -x, 0.5], rotation: yaw_quat(yaw) };
                    samples.push(PoseSample { stamp: secs(ns), position: pose.translation, yaw: pose.yaw() });
                    placed.extend(p.push(pose_msg(ns, pose.translation, pose.rotation, k as u64)));
                }
                Item::Image(ns) => {
                    images.push(secs(ns));
                    placed.extend(p.push(image_msg(ns, k as u64)));
                }
            }
        }
        placed.extend(p.finish());
        let batch = Trajectory::new(samples);
        let want: Vec<(u64, [f64; 3], f64)> = images
            .iter()
            .enumerate()
            .filter_map(|(i, &s)| batch.interpolate(s, 0.5).ok().map(|(pos, yaw)| (i as u64, pos, yaw)))
            .collect();
        let got: Vec<(u64, [f64; 3], f64)> = placed.iter().map(|i| (i.item, i.position, i.yaw)).collect();
        prop_assert_eq!(got, want);
        let c = p.counts();
        prop_assert_eq!(c.dropped.iter().sum::<u64>() + placed.len() as u64, images.len() as u64);
    }
}
