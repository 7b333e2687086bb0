//! Raw images in the camera encodings beyond rgb8 (Bayer, 4:2:2 YUV, 16-bit), written with rosbags; the RGB each
//! must decode to is computed with numpy by robot/tests/fixtures/make_fixtures.py from the bytes it wrote.

use std::path::{Path, PathBuf};

use serde_json::Value;
use topomap_robot::{describe, open, Frame, FrameImage, Options, RobotError};

fn bag() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/ros2_encodings")
}

fn expected() -> Value {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/expected.json");
    serde_json::from_str::<Value>(&std::fs::read_to_string(path).unwrap()).unwrap()["encodings"]
        .clone()
}

fn opts(image: Option<&str>, pose: &str) -> Options {
    Options {
        image_topic: image.map(str::to_string),
        pose_topic: Some(pose.into()),
        ..Options::default()
    }
}

#[test]
fn every_camera_encoding_decodes_to_numpys_rgb() {
    let exp = expected();
    let topics = exp["rgb"].as_object().unwrap();
    assert_eq!(topics.len(), 14);
    for (topic, images) in topics {
        let frames: Vec<Frame> = open(&bag(), &opts(Some(topic), "/pose"))
            .unwrap()
            .collect::<Result<_, _>>()
            .unwrap_or_else(|e| panic!("{topic}: {e}"));
        let images = images.as_array().unwrap();
        assert_eq!(frames.len(), images.len(), "{topic}");
        for (f, want) in frames.iter().zip(images) {
            let FrameImage::Decoded(img) = &f.image else {
                panic!("{topic}: not decoded")
            };
            assert_eq!((img.width(), img.height()), (8, 6), "{topic}");
            let want: Vec<u8> = want
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_u64().unwrap() as u8)
                .collect();
            assert_eq!(img.as_raw(), &want, "{}", f.name);
        }
    }
}

#[test]
fn depth_topics_are_never_offered_as_image_topics() {
    let info = describe(&bag(), &opts(None, "/pose")).unwrap();
    let problem = info.problems.join("; ");
    assert!(problem.contains("several image topics"), "{problem}");
    assert!(problem.contains("/camera/bayer_rggb8"), "{problem}");
    assert!(!problem.contains("/camera/depth"), "{problem}");
    // Named, a depth topic is refused naming its encoding.
    for (topic, encoding) in [("/camera/depth", "16UC1"), ("/camera/depth32", "32FC1")] {
        let o = Options {
            image_topic: Some(topic.into()),
            ..Options::default()
        };
        let Err(err) = open(&bag(), &o) else {
            panic!("{topic} opened")
        };
        let text = err.to_string();
        assert!(
            matches!(err, RobotError::BadFile { .. })
                && text.contains(topic)
                && text.contains(&format!("{encoding:?}")),
            "{text}"
        );
    }
}
