//! Damaged recordings read for what they hold: every prefix of small MCAP files from the `mcap` writer (chunked
//! and not, compressed and not), ROS 1 bags cut in a chunk, SQLite bags cut off or with a torn write-ahead log.
//! The fixtures and the shortest prefix from which the `mcap` package's stream reader yields each message are
//! made by robot/tests/fixtures/make_fixtures.py.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use approx::assert_abs_diff_eq;
use serde_json::Value;
use topomap_robot::{describe, open, Damage, Frame, Options, RobotError};

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures")
}

fn expected() -> Value {
    let text = std::fs::read_to_string(fixtures().join("expected.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn opts(image: &str, pose: &str, skip_bad: bool) -> Options {
    Options {
        image_topic: Some(image.into()),
        pose_topic: Some(pose.into()),
        skip_bad,
        ..Options::default()
    }
}

fn read_all(path: &Path, opts: &Options) -> Result<(Vec<Frame>, Vec<Damage>), RobotError> {
    let mut frames = open(path, opts)?;
    let list = frames.by_ref().collect::<Result<Vec<_>, _>>()?;
    Ok((list, frames.damage()))
}

fn counts(info: &topomap_robot::Info) -> BTreeMap<String, u64> {
    info.topics
        .iter()
        .map(|t| (t.name.clone(), t.count))
        .collect()
}

#[test]
fn every_prefix_of_a_small_mcap_reads_every_message_before_the_cut() {
    let exp = expected()["mcap_variants"].clone();
    let want_frames: BTreeMap<&str, &Value> = exp["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| (f["name"].as_str().unwrap(), f))
        .collect();
    let dir = tempfile::tempdir().unwrap();
    for name in ["zstd", "lz4", "none", "unchunked"] {
        let entry = &exp["files"][name];
        let bytes = std::fs::read(fixtures().join(format!("mcap_variants/{name}.mcap"))).unwrap();
        assert_eq!(bytes.len() as u64, entry["size"].as_u64().unwrap());
        let first_cut: Vec<u64> = entry["first_cut"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_u64().unwrap())
            .collect();
        let order: Vec<&str> = entry["order"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_str().unwrap())
            .collect();
        let path = dir.path().join(format!("{name}.mcap"));
        for cut in 0..=bytes.len() {
            std::fs::write(&path, &bytes[..cut]).unwrap();
            // The messages the mcap stream reader yields from this prefix, by topic: at least these are read.
            let n = first_cut.iter().filter(|&&c| c <= cut as u64).count();
            let mut least: BTreeMap<String, u64> = BTreeMap::new();
            for topic in &order[..n] {
                *least.entry(topic.to_string()).or_default() += 1;
            }
            let info = describe(&path, &Options::default())
                .unwrap_or_else(|e| panic!("{name} cut at {cut}: {e}"));
            let got = counts(&info);
            for (topic, &k) in &least {
                let have = got.get(topic).copied().unwrap_or(0);
                assert!(have >= k, "{name} cut at {cut}: {topic}: {have} < {k}");
            }
            let whole = cut == bytes.len();
            assert_eq!(
                info.damage.is_empty(),
                whole,
                "{name} cut at {cut}: {:?}",
                info.damage
            );
            if !whole {
                assert_eq!(
                    info.damage.len(),
                    1,
                    "{name} cut at {cut}: {:?}",
                    info.damage
                );
                assert!(info.damage[0].ends_file && info.damage[0].path == path);
                assert!(info.damage[0].offset.unwrap() <= cut as u64);
            }
            // The frames of every 16th prefix (a pass over the file is most of what a cut costs).
            let no_frames = got.get("/camera").is_none_or(|&c| c == 0)
                || got.get("/pose").is_none_or(|&c| c == 0);
            if no_frames || (cut % 16 != 0 && !whole) {
                continue;
            }
            // Frames read from the prefix are frames of the whole file, the same stamps and poses.
            match read_all(&path, &opts("/camera", "/pose", true)) {
                Ok((frames, damage)) => {
                    assert_eq!(damage.len(), usize::from(!whole), "{name} cut at {cut}");
                    for f in &frames {
                        let w = want_frames[f.name.as_str()];
                        assert_abs_diff_eq!(f.stamp, w["stamp"].as_f64().unwrap(), epsilon = 1e-9);
                        for k in 0..3 {
                            let p = w["position"][k].as_f64().unwrap();
                            assert_abs_diff_eq!(f.position[k], p, epsilon = 1e-9);
                        }
                    }
                    if whole {
                        assert_eq!(frames.len(), want_frames.len());
                    }
                }
                Err(e) => panic!("{name} cut at {cut}: {e}"),
            }
            if !whole {
                let err = read_all(&path, &opts("/camera", "/pose", false)).unwrap_err();
                assert!(
                    matches!(&err, RobotError::Damaged { path: p, .. } if *p == path),
                    "{name} cut at {cut}: {err}"
                );
            }
        }
    }
}

/// A copy of the fixture folder `name` in a new temporary folder (SQLite may write beside a bag it reads).
fn temp_folder(name: &str) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let to = dir.path().join(name);
    std::fs::create_dir(&to).unwrap();
    for e in std::fs::read_dir(fixtures().join(name)).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
    }
    (dir, to)
}

#[test]
fn a_torn_sqlite_write_ahead_log_is_read_to_its_last_whole_transaction() {
    let exp = expected()["ros2_wal"].clone();
    let (_dir, folder) = temp_folder("ros2_wal");
    let db = folder.join("ros2_wal.db3");
    let wal = folder.join("ros2_wal.db3-wal");
    let info = describe(&db, &Options::default()).unwrap();
    let want: BTreeMap<String, u64> = exp["counts"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(k, v)| (k.clone(), v.as_u64().unwrap()))
        .collect();
    assert_eq!(counts(&info), want);
    assert_eq!(info.damage.len(), 1, "{:?}", info.damage);
    let d = &info.damage[0];
    assert_eq!(
        (d.path.as_path(), d.offset),
        (wal.as_path(), exp["torn_at"].as_u64())
    );
    let (frames, damage) = read_all(&db, &opts("/camera/rgb", "/odom", true)).unwrap();
    assert_eq!(damage, info.damage);
    // The images of rosbags' scene: 12 written, the one of the torn transaction lost, 3 without a pose.
    assert_eq!(frames.len(), 8);
    let err = read_all(&db, &opts("/camera/rgb", "/odom", false)).unwrap_err();
    assert!(
        matches!(&err, RobotError::Damaged { path, .. } if *path == wal),
        "{err}"
    );
}

#[test]
fn a_sqlite_bag_cut_off_is_read_for_the_pages_it_has() {
    let bytes = std::fs::read(fixtures().join("ros2_db3/ros2_db3.db3")).unwrap();
    let (whole, _) = read_all(
        &fixtures().join("ros2_db3"),
        &opts("/camera/rgb", "/odom", false),
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("cut.db3");
    let page = 4096;
    for cut in [
        bytes.len() / 2,
        bytes.len() * 3 / 4,
        bytes.len() - page,
        bytes.len() - 100,
    ] {
        std::fs::write(&path, &bytes[..cut]).unwrap();
        let info =
            describe(&path, &Options::default()).unwrap_or_else(|e| panic!("cut at {cut}: {e}"));
        assert_eq!(info.damage.len(), 1, "cut at {cut}: {:?}", info.damage);
        assert_eq!(info.damage[0].offset, Some((cut - cut % page) as u64));
        assert!(info.damage[0]
            .what
            .contains(&format!("the file ends at byte {cut}")));
        // What is read is what the whole file holds, fewer frames or as many.
        let o = opts("/camera/rgb", "/odom", true);
        if let Ok((frames, _)) = read_all(&path, &o) {
            assert!(frames.len() <= whole.len());
            for f in &frames {
                assert!(whole.contains(f), "cut at {cut}: {}", f.name);
            }
        }
        let err = read_all(&path, &opts("/camera/rgb", "/odom", false)).unwrap_err();
        assert!(
            matches!(&err, RobotError::Damaged { .. }),
            "cut at {cut}: {err}"
        );
    }
}

#[test]
fn a_ros1_bag_cut_in_a_chunk_reads_the_records_before_the_cut() {
    for name in ["ros1.bag", "ros1_bz2.bag", "ros1_lz4.bag"] {
        let full = fixtures().join(name);
        let (whole, _) = read_all(&full, &opts("/camera/rgb", "/odom", false)).unwrap();
        let whole_counts = counts(&describe(&full, &Options::default()).unwrap());
        let bytes = std::fs::read(&full).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(name);
        let mut last: Option<BTreeMap<String, u64>> = None;
        for i in 1..40 {
            let cut = bytes.len() * i / 40;
            std::fs::write(&path, &bytes[..cut]).unwrap();
            let info = describe(&path, &Options::default())
                .unwrap_or_else(|e| panic!("{name} cut at {cut}: {e}"));
            assert_eq!(
                info.damage.len(),
                1,
                "{name} cut at {cut}: {:?}",
                info.damage
            );
            assert!(info.damage[0].ends_file && info.damage[0].offset.unwrap() <= cut as u64);
            let got = counts(&info);
            // A longer prefix holds every message a shorter one did, and none the whole bag lacks.
            for (topic, &n) in &got {
                assert!(n <= whole_counts[topic], "{name} cut at {cut}: {topic}");
                let before = last
                    .as_ref()
                    .and_then(|l| l.get(topic))
                    .copied()
                    .unwrap_or(0);
                assert!(n >= before, "{name} cut at {cut}: {topic} {n} < {before}");
            }
            last = Some(got);
            if let Ok((frames, damage)) = read_all(&path, &opts("/camera/rgb", "/odom", true)) {
                assert_eq!(damage, info.damage);
                for f in &frames {
                    assert!(whole.contains(f), "{name} cut at {cut}: {}", f.name);
                }
            }
        }
    }
}
