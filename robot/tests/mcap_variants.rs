//! MCAP files as the `mcap` package's writer makes them in each of its modes (chunked or not; zstd, lz4 or no
//! compression; without chunk and message indexes, statistics, summary offsets, repeated channels and schemas,
//! or CRCs; with channels of non-ROS encodings beside the ROS ones): each reads the same topics, counts and
//! frames. The files, the `mcap` reader's topics and counts and numpy's frames are made by
//! robot/tests/fixtures/make_fixtures.py.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use approx::assert_abs_diff_eq;
use serde_json::Value;
use topomap_robot::{describe, open, trajectory::wrap_angle, Frame, Options, RobotError};

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures")
}

fn expected() -> Value {
    let text = std::fs::read_to_string(fixtures().join("expected.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn read_all(path: &Path, opts: &Options) -> Result<Vec<Frame>, RobotError> {
    open(path, opts)?.collect()
}

#[test]
fn every_mode_of_the_mcap_writer_reads_the_same_topics_counts_and_frames() {
    let exp = expected()["mcap_variants"].clone();
    let files = exp["files"].as_object().unwrap();
    assert!(files.len() >= 14);
    for (name, entry) in files {
        let path = fixtures().join(format!("mcap_variants/{name}.mcap"));
        let info = describe(&path, &Options::default()).unwrap_or_else(|e| panic!("{name}: {e}"));
        let got: BTreeMap<&str, (&str, u64)> = info
            .topics
            .iter()
            .map(|t| (t.name.as_str(), (t.type_name.as_str(), t.count)))
            .collect();
        let want: BTreeMap<&str, (&str, u64)> = entry["topics"]
            .as_object()
            .unwrap()
            .iter()
            .map(|(k, v)| {
                (
                    k.as_str(),
                    (v["type"].as_str().unwrap(), v["count"].as_u64().unwrap()),
                )
            })
            .collect();
        assert_eq!(got, want, "{name}");
        assert!(info.damage.is_empty(), "{name}: {:?}", info.damage);
        assert_eq!(
            info.image_topic.as_deref(),
            Some("/camera"),
            "{name}: {:?}",
            info.problems
        );
        assert_eq!(info.pose_source.as_deref(), Some("/pose"), "{name}");
        let foreign = name.starts_with("foreign");
        assert_eq!(
            info.notes.len(),
            usize::from(foreign),
            "{name}: {:?}",
            info.notes
        );
        if foreign {
            let note = &info.notes[0];
            assert!(
                note.contains("/diagnostics_json (json)") && note.contains("/proto (protobuf)"),
                "{note}"
            );
        }
        // The topics chosen by themselves, the frames numpy placed.
        let frames = read_all(&path, &Options::default()).unwrap_or_else(|e| panic!("{name}: {e}"));
        let want = exp["frames"].as_array().unwrap();
        assert_eq!(frames.len(), want.len(), "{name}");
        for (f, w) in frames.iter().zip(want) {
            assert_eq!(f.name, w["name"].as_str().unwrap(), "{name}");
            assert_abs_diff_eq!(f.stamp, w["stamp"].as_f64().unwrap(), epsilon = 1e-9);
            for k in 0..3 {
                let p = w["position"][k].as_f64().unwrap();
                assert_abs_diff_eq!(f.position[k], p, epsilon = 1e-9);
            }
            assert_abs_diff_eq!(
                wrap_angle(f.yaw - w["yaw"].as_f64().unwrap()),
                0.0,
                epsilon = 1e-9
            );
        }
    }
}

#[test]
fn a_topic_of_a_foreign_encoding_named_as_a_source_is_refused_naming_it() {
    for name in ["foreign", "foreign_no_statistics", "foreign_unchunked"] {
        let path = fixtures().join(format!("mcap_variants/{name}.mcap"));
        for (image, pose, topic, encoding) in [
            (
                Some("/diagnostics_json"),
                None,
                "/diagnostics_json",
                "\"json\"",
            ),
            (None, Some("/proto"), "/proto", "\"protobuf\""),
            (Some("/camera"), Some("/proto"), "/proto", "\"protobuf\""),
            (
                Some("/diagnostics_json"),
                Some("/pose"),
                "/diagnostics_json",
                "\"json\"",
            ),
        ] {
            let opts = Options {
                image_topic: image.map(str::to_string),
                pose_topic: pose.map(str::to_string),
                ..Options::default()
            };
            let Err(err) = open(&path, &opts) else {
                panic!("{name}: {image:?} {pose:?} opened")
            };
            let text = err.to_string();
            assert!(err.is_bad_input(), "{text}");
            assert!(
                text.contains(&format!("topic {topic} has message encoding {encoding}")),
                "{name}: {text}"
            );
        }
    }
}

/// A copy of rosbags' split bag (two .mcap files) in a new folder, without its metadata.yaml, the files named
/// `names`.
fn split_copy(names: [&str; 2]) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let to = dir.path().join("bag");
    std::fs::create_dir(&to).unwrap();
    for (from, name) in ["split_0.mcap", "split_1.mcap"].iter().zip(names) {
        std::fs::copy(fixtures().join("ros2_split").join(from), to.join(name)).unwrap();
    }
    (dir, to)
}

#[test]
fn a_split_mcap_folder_without_metadata_reads_as_one_bag_in_file_order() {
    let with_meta = fixtures().join("ros2_split");
    let want = describe(&with_meta, &Options::default()).unwrap();
    let want_frames = read_all(&with_meta, &Options::default()).unwrap();
    let (_dir, bag) = split_copy(["run_0.mcap", "run_1.mcap"]);
    let info = describe(&bag, &Options::default()).unwrap();
    let names: Vec<_> = info
        .files
        .iter()
        .map(|f| f.file_name().unwrap().to_owned())
        .collect();
    assert_eq!(names, ["run_0.mcap", "run_1.mcap"]);
    assert_eq!(info.topics, want.topics);
    assert_eq!(info.time_range, want.time_range);
    let frames = read_all(&bag, &Options::default()).unwrap();
    assert_eq!(frames, want_frames);
    // The files numbered the other way round give the frames in that order: the numbers decide.
    let (_other, swapped) = split_copy(["run_1.mcap", "run_0.mcap"]);
    assert_ne!(
        read_all(&swapped, &Options::default()).unwrap(),
        want_frames
    );
    // A file missing from the numbers is named.
    std::fs::remove_file(bag.join("run_0.mcap")).unwrap();
    let Err(err) = describe(&bag, &Options::default()) else {
        panic!("a gap in the numbers is refused")
    };
    assert!(
        err.is_bad_input() && err.to_string().contains("run_0.mcap is missing"),
        "{err}"
    );
}
