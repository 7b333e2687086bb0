//! The robot-data readers against fixtures written by an independent tool (rosbags, mcap, numpy):
//! robot/tests/fixtures/make_fixtures.py, whose expected.json holds the frames each must give.

use std::path::{Path, PathBuf};

use approx::assert_abs_diff_eq;
use image::RgbImage;
use serde_json::Value;
use topomap_robot::{
    describe, open, trajectory::wrap_angle, Frame, FrameImage, Options, RobotError, Skipped,
    SourceKind,
};

/// Positions, stamps and yaws agree with numpy's to this (both are a few f64 operations).
const EPS: f64 = 1e-9;

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures")
}

fn expected() -> Value {
    let text = std::fs::read_to_string(fixtures().join("expected.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

/// The fixture's picture of message `i` (the formula of make_fixtures.py).
fn pixels(i: u64) -> RgbImage {
    let i = i as u32;
    RgbImage::from_fn(32, 24, |x, y| {
        image::Rgb([
            ((8 * x + 10 * i) % 256) as u8,
            ((10 * y + 5 * i) % 256) as u8,
            ((4 * (x + y) + 20 * i) % 256) as u8,
        ])
    })
}

fn read_all(path: &Path, opts: &Options) -> Result<(Vec<Frame>, Skipped), RobotError> {
    let mut frames = open(path, opts)?;
    let list = frames.by_ref().collect::<Result<Vec<_>, _>>()?;
    Ok((list, frames.skipped()))
}

fn opts(image: &str, pose: &str) -> Options {
    Options {
        image_topic: Some(image.into()),
        pose_topic: Some(pose.into()),
        ..Options::default()
    }
}

fn check_skipped(got: Skipped, want: &Value) {
    assert_eq!(
        got.before_first,
        want["before_first"].as_u64().unwrap(),
        "{got:?}"
    );
    assert_eq!(
        got.after_last,
        want["after_last"].as_u64().unwrap(),
        "{got:?}"
    );
    assert_eq!(got.gap, want["gap"].as_u64().unwrap(), "{got:?}");
}

/// Frames against expected.json's (name, stamp, position, yaw), in order.
fn check_frames(got: &[Frame], want: &Value) {
    let want = want["frames"].as_array().unwrap();
    let names: Vec<_> = got.iter().map(|f| f.name.as_str()).collect();
    let want_names: Vec<_> = want.iter().map(|f| f["name"].as_str().unwrap()).collect();
    assert_eq!(names, want_names);
    for (f, w) in got.iter().zip(want) {
        assert_abs_diff_eq!(f.stamp, w["stamp"].as_f64().unwrap(), epsilon = EPS);
        for k in 0..3 {
            assert_abs_diff_eq!(
                f.position[k],
                w["position"][k].as_f64().unwrap(),
                epsilon = EPS
            );
        }
        let dyaw = wrap_angle(f.yaw - w["yaw"].as_f64().unwrap());
        assert_abs_diff_eq!(dyaw, 0.0, epsilon = EPS);
    }
}

fn decoded(f: &Frame) -> &RgbImage {
    match &f.image {
        FrameImage::Decoded(img) => img,
        other => panic!("{}: not decoded: {other:?}", f.name),
    }
}

fn index_of(f: &Frame) -> u64 {
    f.name.rsplit_once('#').unwrap().1.parse().unwrap()
}

const IMAGE_TOPICS: [&str; 7] = [
    "/camera/rgb",
    "/camera/bgr",
    "/camera/rgba",
    "/camera/bgra",
    "/camera/mono",
    "/camera/png",
    "/camera/jpeg",
];

#[test]
fn every_image_topic_and_pose_source_of_the_full_bags() {
    let exp = expected();
    for bag in ["ros1.bag", "ros2_db3", "ros2_mcap"] {
        for topic in IMAGE_TOPICS {
            for pose in ["/odom", "/pose", "/pose_cov", "/tf"] {
                let key = format!("{topic} {}", if pose == "/tf" { "tf" } else { pose });
                let (frames, skipped) = read_all(&fixtures().join(bag), &opts(topic, pose))
                    .unwrap_or_else(|e| panic!("{bag} {key}: {e}"));
                check_frames(&frames, &exp["bags"][&key]);
                check_skipped(skipped, &exp["bags"][&key]["skipped"]);
                assert_eq!(skipped.bad, 0);
            }
        }
    }
}

#[test]
fn each_encoding_decodes_to_the_source_pixels() {
    for bag in ["ros1.bag", "ros2_db3", "ros2_mcap"] {
        for topic in IMAGE_TOPICS {
            let (frames, _) = read_all(&fixtures().join(bag), &opts(topic, "/odom")).unwrap();
            assert_eq!(frames.len(), 8);
            for f in &frames {
                let got = decoded(f);
                let mut want = pixels(index_of(f));
                match topic {
                    // mono8 carries the red channel only: gray RGB of it.
                    "/camera/mono" => want.pixels_mut().for_each(|p| *p = image::Rgb([p[0]; 3])),
                    "/camera/jpeg" => {
                        // Lossy: close, not equal.
                        let diff: f64 = got
                            .as_raw()
                            .iter()
                            .zip(want.as_raw())
                            .map(|(a, b)| (f64::from(*a) - f64::from(*b)).abs())
                            .sum::<f64>()
                            / got.as_raw().len() as f64;
                        assert!(diff < 16.0, "{bag} {}: mean difference {diff}", f.name);
                        continue;
                    }
                    _ => {}
                }
                assert!(*got == want, "{bag} {}: pixels differ", f.name);
            }
        }
    }
}

#[test]
fn big_endian_cdr_decodes() {
    let (frames, _) = read_all(
        &fixtures().join("ros2_bad"),
        &opts("/camera/big_endian", "/pose"),
    )
    .unwrap();
    assert_eq!(frames.len(), 3);
    for f in &frames {
        assert!(*decoded(f) == pixels(index_of(f)), "{}", f.name);
    }
    let exp = expected();
    let mut want = exp["bad_short"].clone();
    for f in want["frames"].as_array_mut().unwrap() {
        let name = f["name"]
            .as_str()
            .unwrap()
            .replace("/camera/short", "/camera/big_endian");
        f["name"] = name.into();
    }
    check_frames(&frames, &want);
}

#[test]
fn compressed_and_split_bags_choose_their_only_topics() {
    let exp = expected();
    let want = &exp["bags"]["/camera/rgb /odom"];
    for bag in [
        "ros1_bz2.bag",
        "ros1_lz4.bag",
        "ros2_mcap_zstd",
        "lz4.mcap",
        "ros2_split",
    ] {
        let (frames, skipped) = read_all(&fixtures().join(bag), &Options::default())
            .unwrap_or_else(|e| panic!("{bag}: {e}"));
        check_frames(&frames, want);
        check_skipped(skipped, &want["skipped"]);
        for f in &frames {
            assert!(*decoded(f) == pixels(index_of(f)), "{bag} {}", f.name);
        }
        let info = describe(&fixtures().join(bag), &Options::default()).unwrap();
        assert_eq!(info.image_topic.as_deref(), Some("/camera/rgb"), "{bag}");
        assert_eq!(info.pose_source.as_deref(), Some("/odom"), "{bag}");
        assert!(info.problems.is_empty());
    }
}

#[test]
fn several_image_topics_are_an_error_listing_them() {
    let err = read_all(&fixtures().join("ros2_mcap"), &Options::default()).unwrap_err();
    assert!(
        matches!(err, RobotError::AmbiguousTopic { kind: "image", .. }),
        "{err}"
    );
    let msg = err.to_string();
    for t in IMAGE_TOPICS {
        assert!(msg.contains(t), "{msg}");
    }
    assert!(
        msg.contains("/camera/png (sensor_msgs/msg/CompressedImage, 12 messages)"),
        "{msg}"
    );
    // With the image named, the three pose topics are ambiguous in turn (and /tf is not counted).
    let o = Options {
        image_topic: Some("/camera/rgb".into()),
        ..Options::default()
    };
    let err = read_all(&fixtures().join("ros1.bag"), &o).unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains("/odom (nav_msgs/Odometry, 15 messages)"),
        "{msg}"
    );
    assert!(msg.contains("/pose_cov") && !msg.contains("/tf"), "{msg}");
}

#[test]
fn a_topic_of_the_wrong_type_is_refused_with_the_bag_s_topics() {
    let err = read_all(&fixtures().join("ros2_db3"), &opts("/odom", "/pose")).unwrap_err();
    assert!(
        matches!(err, RobotError::UnusableTopic { kind: "image", .. }),
        "{err}"
    );
    assert!(err.is_bad_input());
    assert!(
        err.to_string()
            .contains("/tf_static (tf2_msgs/msg/TFMessage, 1 messages)"),
        "{err}"
    );
    let o = Options {
        image_topic: Some("/nope".into()),
        ..Options::default()
    };
    let err = read_all(&fixtures().join("ros2_db3"), &o).unwrap_err();
    assert!(err.to_string().contains("/nope"), "{err}");
}

#[test]
fn a_pose_topic_the_bag_lacks_is_refused() {
    let err = read_all(&fixtures().join("ros2_bad"), &opts("/camera/short", "/tf")).unwrap_err();
    assert!(
        matches!(err, RobotError::UnusableTopic { kind: "pose", .. }),
        "{err}"
    );
    assert!(
        err.to_string()
            .contains("/pose (geometry_msgs/msg/PoseStamped, 15 messages)"),
        "{err}"
    );
}

#[test]
fn a_bag_without_poses_says_so_and_lists_its_topics() {
    let err = read_all(&fixtures().join("images_only.mcap"), &Options::default()).unwrap_err();
    assert!(
        matches!(err, RobotError::NoTopic { kind: "pose", .. }),
        "{err}"
    );
    assert!(
        err.to_string()
            .contains("no pose topic; the bag has /camera/rgb (sensor_msgs/msg/Image, 3 messages)"),
        "{err}"
    );
    let info = describe(&fixtures().join("images_only.mcap"), &Options::default()).unwrap();
    assert_eq!(info.kind, SourceKind::Ros2Mcap);
    assert_eq!(info.image_topic.as_deref(), Some("/camera/rgb"));
    assert!(info.pose_source.is_none() && info.problems[0].contains("no pose topic"));
}

#[test]
fn the_tf_chain_needs_every_link() {
    let o = Options {
        tf_frames: ("odom".into(), "camera".into()),
        ..opts("/camera/rgb", "/tf")
    };
    // odom -> base_footprint (dynamic) -> base_link (static) -> camera (static, z + 0.5).
    let (frames, _) = read_all(&fixtures().join("ros2_mcap"), &o).unwrap();
    let exp = expected();
    let want = &exp["bags"]["/camera/rgb tf"]["frames"][0];
    assert_abs_diff_eq!(
        frames[0].position[2],
        want["position"][2].as_f64().unwrap() + 0.5,
        epsilon = EPS
    );
    let o = Options {
        tf_frames: ("map".into(), "base_link".into()),
        ..opts("/camera/rgb", "/tf")
    };
    let err = read_all(&fixtures().join("ros2_mcap"), &o).unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains("\"odom\" has no parent") && msg.contains("base_footprint"),
        "{msg}"
    );
}

#[test]
fn a_smaller_max_pose_gap_skips_more() {
    let o = Options {
        max_pose_gap: 0.05,
        ..opts("/camera/rgb", "/odom")
    };
    let (frames, skipped) = read_all(&fixtures().join("ros2_mcap"), &o).unwrap();
    // Poses are 0.1 s apart: only images on a pose sample's stamp keep theirs (T0 and T0 + 2).
    assert!(frames.len() < 8, "{}", frames.len());
    assert_eq!(frames.len() as u64 + skipped.total(), 12);
}

#[test]
fn describe_shows_kind_topics_counts_and_time_range() {
    let info = describe(&fixtures().join("ros2_db3"), &Options::default()).unwrap();
    assert_eq!(info.kind, SourceKind::Ros2Sqlite);
    let odom = info.topics.iter().find(|t| t.name == "/odom").unwrap();
    assert_eq!(
        (odom.type_name.as_str(), odom.count),
        ("nav_msgs/msg/Odometry", 15)
    );
    assert_eq!(info.topics.len(), 12);
    let (t0, t1) = info.time_range.unwrap();
    // Log times are the stamps + 0.05 s: images from T0 - 0.1 to T0 + 2.2.
    assert_abs_diff_eq!(t0, 1_700_000_000.0 - 0.05, epsilon = 1e-6);
    assert_abs_diff_eq!(t1, 1_700_000_000.0 + 2.25, epsilon = 1e-6);
    assert!(info.image_topic.is_none() && info.problems.len() == 2);
    let info = describe(&fixtures().join("ros1.bag"), &opts("/camera/bgr", "/tf")).unwrap();
    assert_eq!(info.kind, SourceKind::Ros1Bag);
    assert_eq!(info.image_topic.as_deref(), Some("/camera/bgr"));
    assert_eq!(info.pose_source.as_deref(), Some("/tf odom -> base_link"));
    // The same topics and counts from the SQL tables and passes over the messages (rosbags writes
    // no MCAP Statistics record; the `mcap` package's files, lz4.mcap and images_only.mcap, are
    // counted from their summary).
    let counts = |bag: &str| -> Vec<(String, u64)> {
        let info = describe(&fixtures().join(bag), &Options::default()).unwrap();
        info.topics.into_iter().map(|t| (t.name, t.count)).collect()
    };
    assert_eq!(counts("ros2_mcap"), counts("ros2_db3"));
    assert_eq!(counts("ros1.bag"), counts("ros2_db3"));
    assert_eq!(counts("lz4.mcap"), counts("ros2_split"));
    let info = describe(&fixtures().join("ros2_split"), &Options::default()).unwrap();
    assert_eq!(info.files.len(), 2);
    assert_eq!(info.topics.iter().map(|t| t.count).sum::<u64>(), 27);
    let info = describe(&fixtures().join("tum"), &Options::default()).unwrap();
    assert_eq!(info.kind, SourceKind::Tum);
    assert_eq!(info.topics[0].count, 12);
    assert!(info.pose_source.unwrap().ends_with("groundtruth.txt"));
}

#[test]
fn tum_kitti_and_stamped_folders() {
    let exp = expected();
    let (frames, skipped) = read_all(&fixtures().join("tum"), &Options::default()).unwrap();
    check_frames(&frames, &exp["tum"]);
    check_skipped(skipped, &exp["tum"]["skipped"]);
    for (f, w) in frames.iter().zip(exp["tum"]["frames"].as_array().unwrap()) {
        let file = fixtures().join("tum").join(w["file"].as_str().unwrap());
        assert_eq!(f.image, FrameImage::File(file));
    }
    let (frames, skipped) = read_all(&fixtures().join("kitti"), &Options::default()).unwrap();
    check_frames(&frames, &exp["kitti"]);
    check_skipped(skipped, &exp["kitti"]["skipped"]);
    assert_eq!(
        frames[2].image,
        FrameImage::File(fixtures().join("kitti/image_2/000002.png"))
    );
    let o = Options {
        trajectory: Some(fixtures().join("stamped_trajectory.txt")),
        ..Options::default()
    };
    let (frames, skipped) = read_all(&fixtures().join("stamped"), &o).unwrap();
    check_frames(&frames, &exp["stamped"]);
    check_skipped(skipped, &exp["stamped"]["skipped"]);
    // Without a trajectory a folder of images is no known layout.
    let err = read_all(&fixtures().join("stamped"), &Options::default()).unwrap_err();
    assert!(
        matches!(err, RobotError::UnknownLayout { .. }) && err.is_bad_input(),
        "{err}"
    );
}

fn bad_message(err: &RobotError) -> (&Path, &str, u64, Option<f64>, &str) {
    match err {
        RobotError::BadMessage { path, at, what } => {
            (path, at.topic.as_str(), at.index, at.stamp, what.as_str())
        }
        other => panic!("not a bad message: {other}"),
    }
}

#[test]
fn an_unsupported_encoding_is_named() {
    let bad = fixtures().join("ros2_bad");
    let err = read_all(&bad, &opts("/camera/depth", "/pose")).unwrap_err();
    assert!(err.is_bad_input());
    let (path, topic, index, stamp, what) = bad_message(&err);
    assert_eq!(path, bad.join("ros2_bad.mcap"));
    assert_eq!((topic, index), ("/camera/depth", 0));
    assert_abs_diff_eq!(stamp.unwrap(), 1_700_000_000.2, epsilon = 1e-6);
    assert!(what.contains("\"16UC1\""), "{what}");
    let shown = err.to_string();
    assert!(
        shown.contains("ros2_bad.mcap") && shown.contains("bad input"),
        "{shown}"
    );
}

#[test]
fn an_image_smaller_than_its_encoding_needs_is_refused_or_skipped() {
    let bad = fixtures().join("ros2_bad");
    let err = read_all(&bad, &opts("/camera/short", "/pose")).unwrap_err();
    let (_, topic, index, _, what) = bad_message(&err);
    assert_eq!((topic, index), ("/camera/short", 1));
    assert!(
        what.contains("needs 2304 bytes") && what.contains("has 2294"),
        "{what}"
    );
    let o = Options {
        skip_bad: true,
        ..opts("/camera/short", "/pose")
    };
    let (frames, skipped) = read_all(&bad, &o).unwrap();
    let exp = expected();
    let mut want = exp["bad_short"].clone();
    want["frames"].as_array_mut().unwrap().remove(1);
    check_frames(&frames, &want);
    assert_eq!(skipped.bad, 1);
}

#[test]
fn frames_stream_before_a_bad_message_is_reached() {
    // The stream decodes one message at a time: frame #0 comes out before #1 fails.
    let bad = fixtures().join("ros2_bad");
    let mut frames = open(&bad, &opts("/camera/short", "/pose")).unwrap();
    assert_eq!(frames.next().unwrap().unwrap().name, "/camera/short#0");
    assert!(frames.next().unwrap().is_err());
    assert!(frames.next().is_none());
}

#[test]
fn a_truncated_db3_is_bad_input() {
    let bytes = std::fs::read(fixtures().join("ros2_db3/ros2_db3.db3")).unwrap();
    for cut in [100, bytes.len() / 2] {
        let (_dir, path) = temp_copy("cut.db3", &bytes[..cut]);
        let err = read_all(&path, &opts("/camera/rgb", "/odom")).unwrap_err();
        assert!(err.is_bad_input(), "cut at {cut}: {err}");
        assert_eq!(file_error(&err).0, path);
    }
}

#[test]
fn a_message_that_does_not_decode_is_refused_or_skipped() {
    let bad = fixtures().join("ros2_bad");
    let err = read_all(&bad, &opts("/camera/garbage", "/pose")).unwrap_err();
    let (_, topic, index, stamp, what) = bad_message(&err);
    assert_eq!((topic, index, stamp), ("/camera/garbage", 1, None));
    assert!(what.contains("truncated"), "{what}");
    let o = Options {
        skip_bad: true,
        ..opts("/camera/garbage", "/pose")
    };
    let (frames, skipped) = read_all(&bad, &o).unwrap();
    assert_eq!(frames.len(), 2);
    assert_eq!(skipped.bad, 1);
}

fn temp_copy(name: &str, bytes: &[u8]) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(name);
    std::fs::write(&path, bytes).unwrap();
    (dir, path)
}

/// The file and what is wrong with it, of an error about a whole file (a damaged one included).
fn file_error(err: &RobotError) -> (&Path, &str) {
    match err {
        RobotError::BadFile { path, what } | RobotError::Damaged { path, what, .. } => {
            (path, what.as_str())
        }
        other => panic!("not a bad file: {other}"),
    }
}

#[test]
fn truncated_bags_are_bad_input() {
    for name in [
        "ros1.bag",
        "ros1_bz2.bag",
        "ros2_mcap/ros2_mcap.mcap",
        "lz4.mcap",
    ] {
        let bytes = std::fs::read(fixtures().join(name)).unwrap();
        let file = Path::new(name).file_name().unwrap().to_str().unwrap();
        for cut in [bytes.len() / 3, bytes.len() * 2 / 3, bytes.len() - 1] {
            let (_dir, path) = temp_copy(file, &bytes[..cut]);
            let err = read_all(&path, &opts("/camera/rgb", "/odom")).unwrap_err();
            assert!(err.is_bad_input(), "{name} cut at {cut}: {err}");
            let (p, _) = file_error(&err);
            assert_eq!(p, path);
        }
    }
    let bytes = std::fs::read(fixtures().join("ros1.bag")).unwrap();
    let (_dir, path) = temp_copy("cut.bag", &bytes[..bytes.len() / 2]);
    let err = read_all(&path, &opts("/camera/rgb", "/odom")).unwrap_err();
    assert!(err.to_string().contains("truncated"), "{err}");
}

fn find(hay: &[u8], needle: &[u8]) -> usize {
    hay.windows(needle.len()).position(|w| w == needle).unwrap()
}

#[test]
fn a_corrupt_chunk_is_bad_input() {
    // bz2: scramble the compressed stream just after its "BZh9" magic.
    let mut bytes = std::fs::read(fixtures().join("ros1_bz2.bag")).unwrap();
    let at = find(&bytes, b"BZh");
    bytes[at + 20..at + 60].iter_mut().for_each(|b| *b ^= 0x5a);
    let (_dir, path) = temp_copy("corrupt.bag", &bytes);
    let err = read_all(&path, &Options::default()).unwrap_err();
    let (p, what) = file_error(&err);
    assert_eq!(p, path);
    assert!(what.contains("chunk that does not decompress"), "{what}");
    // lz4 ROS 1 chunk: the frame magic 04 22 4d 18, then garbage.
    let mut bytes = std::fs::read(fixtures().join("ros1_lz4.bag")).unwrap();
    let at = find(&bytes, &[0x04, 0x22, 0x4d, 0x18]);
    bytes[at + 12..at + 40].iter_mut().for_each(|b| *b = !*b);
    let (_dir, path) = temp_copy("corrupt_lz4.bag", &bytes);
    assert!(
        file_error(&read_all(&path, &Options::default()).unwrap_err())
            .1
            .contains("chunk")
    );
    // zstd MCAP chunk: after the zstd frame magic 28 b5 2f fd.
    let mut bytes = std::fs::read(fixtures().join("ros2_mcap_zstd/ros2_mcap_zstd.mcap")).unwrap();
    let at = find(&bytes, &[0x28, 0xb5, 0x2f, 0xfd]);
    bytes[at + 8..at + 64].iter_mut().for_each(|b| *b ^= 0xa5);
    let (_dir, path) = temp_copy("corrupt.mcap", &bytes);
    let err = read_all(&path, &Options::default()).unwrap_err();
    assert_eq!(file_error(&err).0, path);
}

#[test]
fn an_unknown_chunk_compression_is_named() {
    let mut bytes = std::fs::read(fixtures().join("ros1_bz2.bag")).unwrap();
    let at = find(&bytes, b"compression=bz2");
    bytes[at + 12..at + 15].copy_from_slice(b"xz2");
    let (_dir, path) = temp_copy("xz.bag", &bytes);
    let err = read_all(&path, &Options::default()).unwrap_err();
    let (_, what) = file_error(&err);
    assert!(what.contains("unknown compression \"xz2\""), "{what}");
    let mut bytes = std::fs::read(fixtures().join("lz4.mcap")).unwrap();
    let at = find(&bytes, b"lz4");
    bytes[at..at + 3].copy_from_slice(b"lzx");
    let (_dir, path) = temp_copy("lzx.mcap", &bytes);
    let err = read_all(&path, &Options::default()).unwrap_err();
    assert!(err.to_string().contains("lzx"), "{err}");
}

#[test]
fn a_corrupt_lz4_mcap_chunk_found_by_the_loop_below_ends() {
    // Round 883 of a longer run of the loop below: the mcap crate's own chunk decompression spun
    // forever on it, the reason chunks are decompressed here.
    let path = fixtures().join("regressions/lz4_chunk_loop.mcap");
    let err = read_all(&path, &Options::default()).unwrap_err();
    assert!(err.is_bad_input(), "{err}");
}

/// xorshift64*: the fuzz-like loops' seeded randomness.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }

    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}

#[test]
fn truncations_and_byte_flips_never_panic() {
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    let files = [
        ("ros1.bag", "a.bag"),
        ("ros1_bz2.bag", "a.bag"),
        ("ros1_lz4.bag", "a.bag"),
        ("ros2_mcap/ros2_mcap.mcap", "a.mcap"),
        ("ros2_mcap_zstd/ros2_mcap_zstd.mcap", "a.mcap"),
        ("lz4.mcap", "a.mcap"),
        ("ros2_db3/ros2_db3.db3", "a.db3"),
    ];
    // TOPOMAP_FUZZ_ROUNDS=2000 for a longer run.
    let rounds: usize = std::env::var("TOPOMAP_FUZZ_ROUNDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(48);
    let dir = tempfile::tempdir().unwrap();
    for (src, name) in files {
        let good = std::fs::read(fixtures().join(src)).unwrap();
        for round in 0..rounds {
            let mut bytes = good.clone();
            if round % 3 == 0 {
                bytes.truncate(rng.below(bytes.len()));
            }
            for _ in 0..1 + rng.below(8) {
                if bytes.is_empty() {
                    break;
                }
                // Half the flips land in the first or last 4 KiB, where the headers, the first
                // chunk's and the index records are, rather than in image pixels.
                let n = bytes.len();
                let at = match rng.below(4) {
                    0 => rng.below(n.min(4096)),
                    1 => n - 1 - rng.below(n.min(4096)),
                    _ => rng.below(n),
                };
                bytes[at] ^= 1 << rng.below(8);
            }
            let path = dir.path().join(format!("{round}-{name}"));
            std::fs::write(&path, &bytes).unwrap();
            for o in [
                Options::default(),
                opts("/camera/rgb", "/odom"),
                opts("/camera/mono", "/tf"),
            ] {
                for skip_bad in [false, true] {
                    let o = Options {
                        skip_bad,
                        ..o.clone()
                    };
                    if let Ok(frames) = open(&path, &o) {
                        frames.take(64).for_each(drop);
                    }
                    let _ = describe(&path, &o);
                }
            }
            std::fs::remove_file(&path).unwrap();
        }
    }
}
