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
