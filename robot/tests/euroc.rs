//! EuRoC / ASL sequences, the ASL CSV as a trajectory, and nanosecond stamps in file names, against the fixtures
//! of robot/tests/fixtures/make_fixtures.py (poses from scipy's rotations and numpy's interpolation).

use std::path::{Path, PathBuf};

use approx::assert_abs_diff_eq;
use serde_json::Value;
use topomap_robot::{
    describe, open, read_asl_trajectory, read_trajectory, stamp_of_file_name,
    trajectory::wrap_angle, Frame, FrameImage, Options, RobotError, SourceKind,
};

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures")
}

fn expected() -> Value {
    let text = std::fs::read_to_string(fixtures().join("expected.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn check(frames: &[Frame], want: &Value) {
    let want = want["frames"].as_array().unwrap();
    assert_eq!(frames.len(), want.len());
    for (f, w) in frames.iter().zip(want) {
        assert_eq!(f.name, w["name"].as_str().unwrap());
        // Stamps of 1.4e9 s are f64s an ulp (2.4e-7 s) apart, and serde_json reads a float to within one.
        assert_abs_diff_eq!(f.stamp, w["stamp"].as_f64().unwrap(), epsilon = 5e-7);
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

#[test]
fn an_euroc_sequence_reads_as_it_ships() {
    let exp = expected()["euroc"].clone();
    for path in [fixtures().join("euroc"), fixtures().join("euroc/mav0")] {
        let mut stream = open(&path, &Options::default()).unwrap();
        let frames: Vec<Frame> = stream.by_ref().collect::<Result<_, _>>().unwrap();
        check(&frames, &exp);
        let skipped = stream.skipped();
        assert_eq!(
            (skipped.before_first, skipped.after_last),
            (
                exp["skipped"]["before_first"].as_u64().unwrap(),
                exp["skipped"]["after_last"].as_u64().unwrap()
            )
        );
        let FrameImage::File(file) = &frames[0].image else {
            panic!("an image file")
        };
        assert!(file.ends_with(format!("mav0/cam0/data/{}", frames[0].name)));
        assert!(file.is_file());
        let info = describe(&path, &Options::default()).unwrap();
        assert_eq!(info.kind, SourceKind::Euroc);
        assert!(info
            .pose_source
            .unwrap()
            .ends_with("state_groundtruth_estimate0/data.csv"));
    }
}

#[test]
fn nanosecond_image_names_on_the_asl_csv_as_a_trajectory() {
    let exp = expected()["euroc"].clone();
    let gt = fixtures().join("euroc/mav0/state_groundtruth_estimate0/data.csv");
    let opts = Options {
        trajectory: Some(gt.clone()),
        ..Options::default()
    };
    let frames: Vec<Frame> = open(&fixtures().join("stamped_ns"), &opts)
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    check(&frames, &exp);
    // The same file read as an ASL CSV by name, and told from its commas.
    assert_eq!(
        read_asl_trajectory(&gt).unwrap(),
        read_trajectory(&gt).unwrap()
    );
}

#[test]
fn file_name_stamps_in_seconds_and_nanoseconds() {
    // 19 digits are nanoseconds: 1403715273 s and 262142976 ns.
    let ns = stamp_of_file_name(Path::new("1403715273262142976.png")).unwrap();
    assert_eq!(ns, 1403715273.0 + 0.262142976);
    assert_eq!(
        stamp_of_file_name(Path::new("1305031102.175304.png")),
        Some(1305031102.175304)
    );
    // 18 digits are not nanoseconds: read as seconds, as any other number.
    assert_eq!(
        stamp_of_file_name(Path::new("140371527326214297.png")),
        Some(140371527326214297.0)
    );
    assert_eq!(
        stamp_of_file_name(Path::new("1403715273262142976.txt")),
        None
    );
}

#[test]
fn an_asl_csv_sample_is_placed_with_w_first() {
    // One sample turned 90 degrees about z: q = (w, x, y, z) = (cos 45°, 0, 0, sin 45°), at t = 2.5 s.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("gt.csv");
    let h = std::f64::consts::FRAC_PI_4;
    let text = format!(
        "#timestamp, p_x, p_y, p_z, q_w, q_x, q_y, q_z\n2500000000, 1, 2, 3, {}, 0, 0, {}, 9, 9\n",
        h.cos(),
        h.sin()
    );
    std::fs::write(&path, text).unwrap();
    let t = read_trajectory(&path).unwrap();
    let s = t.samples()[0];
    assert_eq!((s.stamp, s.position), (2.5, [1.0, 2.0, 3.0]));
    assert_abs_diff_eq!(s.yaw, 2.0 * h, epsilon = 1e-12);
    // Too few columns, and a stamp that is not nanoseconds, name the line.
    for (bad, what) in [
        ("#t\n1,2,3\n", "at least 8"),
        ("#t\n1.5,1,2,3,1,0,0,0\n", "not a timestamp in nanoseconds"),
    ] {
        std::fs::write(&path, bad).unwrap();
        match read_trajectory(&path).unwrap_err() {
            RobotError::BadLine { line, what: w, .. } => {
                assert_eq!(line, 2);
                assert!(w.contains(what), "{w}");
            }
            other => panic!("{other}"),
        }
    }
}

/// `Options::subsample`: every N-th image and a window of recording time keep the frames the whole stream
/// gives whose item and stamp pass, and a stream continued from an item keeps the same ones.
#[test]
fn subsampling_keeps_the_frames_whose_item_and_stamp_pass() {
    use topomap_robot::Subsample;
    for input in [fixtures().join("ros1.bag"), fixtures().join("tum")] {
        let base = Options {
            image_topic: Some("/camera/rgb".into()),
            pose_topic: Some("/odom".into()),
            ..Options::default()
        };
        let all: Vec<Frame> = open(&input, &base)
            .unwrap()
            .collect::<Result<_, _>>()
            .unwrap();
        // The recording starts at the bag's earliest log time (T0 - 0.1 s + 0.05 s of log delay), at the TUM
        // folder's first image (T0 - 0.1 s).
        let t0 = if input.extension().is_some() {
            1_700_000_000.0 - 0.05
        } else {
            1_305_031_101.9
        };
        let sub = Subsample {
            every: 2,
            start: Some(0.3),
            end: Some(2.0),
            ..Subsample::default()
        };
        let opts = Options {
            subsample: sub,
            ..base.clone()
        };
        let mut stream = open(&input, &opts).unwrap();
        let kept: Vec<Frame> = stream.by_ref().collect::<Result<_, _>>().unwrap();
        let want: Vec<&Frame> = all
            .iter()
            .filter(|f| f.item % 2 == 0 && (0.3..=2.0).contains(&(f.stamp - t0)))
            .collect();
        assert_eq!(kept.iter().collect::<Vec<_>>(), want, "{}", input.display());
        assert!(!kept.is_empty() && kept.len() < all.len());
        // Items 0..12: 6 are odd; of 0, 2, 4, 6, 8, 10 (stamped T0 - 0.1, + 0.05, + 0.61, + 1.2, + 1.78, + 2.0 s,
        // 0.05 s or 0.1 s later in recording time) 0 and 2 are before 0.3 s and 10 after 2.0 s.
        assert_eq!(stream.skipped().subsampled, 9, "{}", input.display());
        // Continued from the second kept frame's item: the same frames from there.
        let mut resumed = open(&input, &opts).unwrap();
        resumed.skip_to(kept[1].item).unwrap();
        let rest: Vec<Frame> = resumed.collect::<Result<_, _>>().unwrap();
        assert_eq!(rest, kept[1..]);
    }
    // Hand-computed: item 4 of every 2 at 1.5 s is kept in [1, 2], not in [1.6, 2] nor at every 3.
    let s = Subsample {
        every: 2,
        start: Some(1.0),
        end: Some(2.0),
        ..Subsample::default()
    };
    assert!(s.keeps(4, 1.5) && !s.keeps(3, 1.5) && !s.keeps(4, 2.5));
    assert!(!Subsample {
        start: Some(1.6),
        ..s
    }
    .keeps(4, 1.5));
    assert!(!Subsample { every: 3, ..s }.keeps(4, 1.5));
}

/// `Subsample::min_distance`: the frames kept are those the whole stream gives, each at least that far from the
/// last one kept before it, and a stream continued from an item keeps the same ones.
#[test]
fn a_minimum_distance_keeps_frames_that_far_apart_and_resumes_alike() {
    use topomap_robot::Subsample;
    for input in [fixtures().join("ros1.bag"), fixtures().join("tum")] {
        let base = Options {
            image_topic: Some("/camera/rgb".into()),
            pose_topic: Some("/odom".into()),
            ..Options::default()
        };
        let all: Vec<Frame> = open(&input, &base)
            .unwrap()
            .collect::<Result<_, _>>()
            .unwrap();
        let m = 0.7;
        let mut want: Vec<&Frame> = Vec::new();
        for f in &all {
            let far = want.last().is_none_or(|l| {
                let d: f64 = (0..3)
                    .map(|k| (f.position[k] - l.position[k]).powi(2))
                    .sum();
                d.sqrt() >= m
            });
            if far {
                want.push(f);
            }
        }
        assert!(want.len() > 2 && want.len() < all.len(), "{}", want.len());
        let opts = Options {
            subsample: Subsample {
                min_distance: m,
                ..Subsample::default()
            },
            ..base.clone()
        };
        let kept: Vec<Frame> = open(&input, &opts)
            .unwrap()
            .collect::<Result<_, _>>()
            .unwrap();
        assert_eq!(kept.iter().collect::<Vec<_>>(), want, "{}", input.display());
        // Continued just after a kept frame: the frames passed over still count as the last one kept.
        for k in 1..kept.len() {
            let from = kept[k - 1].item + 1;
            let mut resumed = open(&input, &opts).unwrap();
            resumed.skip_to(from).unwrap();
            let rest: Vec<Frame> = resumed.collect::<Result<_, _>>().unwrap();
            assert_eq!(rest, kept[k..], "{} from item {from}", input.display());
        }
    }
}
