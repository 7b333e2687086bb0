//! Invariants of the robot-data readers, by proptest: interpolation stays between the samples that
//! bracket an image, every image is either placed or counted, and arbitrary bytes never panic.

use std::f64::consts::PI;

use proptest::prelude::*;
use topomap_robot::{open, trajectory::wrap_angle, Options, PoseSample, SkipReason, Trajectory};

fn samples() -> impl Strategy<Value = Vec<PoseSample>> {
    prop::collection::vec((0.0f64..10.0, -5.0f64..5.0, -5.0f64..5.0, -PI..PI), 1..20).prop_map(
        |v| {
            v.into_iter()
                .map(|(t, x, y, yaw)| PoseSample {
                    stamp: t,
                    position: [x, y, 0.0],
                    yaw,
                })
                .collect()
        },
    )
}

proptest! {
    #[test]
    fn interpolation_lies_between_the_bracketing_samples(s in samples(), stamp in -1.0f64..11.0, gap in 0.01f64..5.0) {
        let traj = Trajectory::new(s);
        let ss = traj.samples();
        match traj.interpolate(stamp, gap) {
            Ok((p, yaw)) => {
                let j = ss.partition_point(|s| s.stamp <= stamp);
                let a = &ss[j - 1];
                let b = ss.get(j).unwrap_or(a);
                for ((pk, ak), bk) in p.iter().zip(a.position).zip(b.position) {
                    prop_assert!(ak.min(bk) - 1e-9 <= *pk && *pk <= ak.max(bk) + 1e-9);
                }
                // On the shortest arc from a's yaw to b's: no further from a than b is.
                let arc = wrap_angle(b.yaw - a.yaw).abs();
                prop_assert!(wrap_angle(yaw - a.yaw).abs() <= arc + 1e-9);
                prop_assert!((-PI..PI).contains(&yaw));
            }
            Err(SkipReason::BeforeFirst) => prop_assert!(stamp < ss[0].stamp),
            Err(SkipReason::AfterLast) => prop_assert!(stamp > ss[ss.len() - 1].stamp),
            Err(SkipReason::Gap) => {
                let j = ss.partition_point(|s| s.stamp <= stamp);
                prop_assert!(ss[j].stamp - ss[j - 1].stamp > gap);
            }
        }
    }

    #[test]
    fn every_image_of_a_dataset_is_placed_or_counted(
        s in samples(),
        stamps in prop::collection::vec(-1.0f64..11.0, 0..30),
    ) {
        let dir = tempfile::tempdir().unwrap();
        let traj: String = s.iter().map(|p| {
            let h = p.yaw / 2.0;
            format!("{} {} {} 0 0 0 {} {}\n", p.stamp, p.position[0], p.position[1], h.sin(), h.cos())
        }).collect();
        std::fs::write(dir.path().join("groundtruth.txt"), traj).unwrap();
        let rgb: String = stamps.iter().enumerate().map(|(i, t)| format!("{t} rgb/{i}.png\n")).collect();
        std::fs::write(dir.path().join("rgb.txt"), rgb).unwrap();
        let mut frames = open(dir.path(), &Options::default()).unwrap();
        let n = frames.by_ref().filter(|f| f.is_ok()).count() as u64;
        prop_assert_eq!(n + frames.skipped().total(), stamps.len() as u64);
    }

    #[test]
    fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..600), ext in 0usize..3) {
        let dir = tempfile::tempdir().unwrap();
        let mut data = match ext {
            0 => b"#ROSBAG V2.0\n".to_vec(),
            1 => b"\x89MCAP0\r\n".to_vec(),
            _ => Vec::new(),
        };
        data.extend(bytes);
        let path = dir.path().join(["a.bag", "a.mcap", "a.db3"][ext]);
        std::fs::write(&path, data).unwrap();
        if let Ok(frames) = open(&path, &Options::default()) {
            frames.take(16).for_each(drop);
        }
    }
}
