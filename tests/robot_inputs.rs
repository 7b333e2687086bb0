//! Robot data on the command line: bags, TUM and KITTI folders, image folders and manifests placed on a
//! trajectory, read by the real binary, against the readers' fixtures (robot/tests/fixtures, written by
//! rosbags; expected.json holds the frames each must give). Random GoogLeNet weights keep it quick.

mod common;

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use approx::assert_abs_diff_eq;
use common::{map_content, tempdir, topomap, topomap_with, write};
use serde_json::Value;
use topomap_robot::{self as robot, FrameImage};

/// Positions agree with numpy's to this (a few f64 operations apart).
const EPS: f64 = 1e-9;

fn fixtures() -> PathBuf {
    common::workspace().join("robot/tests/fixtures")
}

fn expected() -> Value {
    let text = std::fs::read_to_string(fixtures().join("expected.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn s(p: &Path) -> String {
    p.display().to_string()
}

/// Random GoogLeNet weights, written once per run of this test binary (`topomap weights random`).
fn weights() -> String {
    static WEIGHTS: OnceLock<PathBuf> = OnceLock::new();
    let path = WEIGHTS.get_or_init(|| {
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("robot_inputs");
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("random-googlenet.safetensors");
        topomap(["weights", "random", "--seed", "1", "-o", &s(&path)]).ok();
        path
    });
    s(path)
}

/// `topomap extract` of `input` with `flags`, read back.
fn extract(dir: &Path, input: &Path, flags: &[&str]) -> topomap_io::Frames {
    extract_with(dir, input, flags, &[])
}

/// [`extract`] with the environment variables `env` set.
fn extract_with(
    dir: &Path,
    input: &Path,
    flags: &[&str],
    env: &[(&str, &str)],
) -> topomap_io::Frames {
    let out = dir.join("f.safetensors");
    let mut args = vec![
        "extract".to_string(),
        "-i".into(),
        s(input),
        "--weights".into(),
        weights(),
        "-o".into(),
        s(&out),
    ];
    args.extend(flags.iter().map(|f| f.to_string()));
    topomap_with(env, &args).ok();
    topomap_io::features::load(&out).unwrap()
}

/// The kernels a lesser CPU would run (`TOPOMAP_MAX_ISA`: AVX2, then the portable loops) give the
/// features the best ones give, to float rounding: on an AVX-512 CPU this runs the whole network on
/// the AVX2 kernels too. The portable loops round each product before adding it, where the SIMD
/// kernels fuse the two, so their features differ in the last bits: the cap was obeyed. A value
/// that names no level stops the command with a one-line error.
#[test]
fn every_level_of_kernels_gives_the_same_features() {
    let dir = tempdir();
    let kitti = fixtures().join("kitti");
    let best = extract(dir.path(), &kitti, &[]);
    for level in ["avx2", "baseline"] {
        let capped = extract_with(dir.path(), &kitti, &[], &[("TOPOMAP_MAX_ISA", level)]);
        assert_eq!(capped.images, best.images);
        for k in 0..best.len() {
            let (want, got) = (best.feature(k), capped.feature(k));
            let scale = want.iter().fold(0f32, |m, x| m.max(x.abs()));
            let worst = want
                .iter()
                .zip(got)
                .fold(0f32, |m, (a, b)| m.max((a - b).abs()));
            assert!(
                worst <= 1e-4 * scale,
                "{level}, frame {k}: {worst} off, features up to {scale}"
            );
        }
        if level == "baseline" {
            assert_ne!(capped.features, best.features, "the portable loops ran");
        }
    }
    let out = dir.path().join("bad.safetensors");
    topomap_with(
        &[("TOPOMAP_MAX_ISA", "sse9")],
        [
            "extract",
            "-i",
            &s(&kitti),
            "--weights",
            &weights(),
            "-o",
            &s(&out),
        ],
    )
    .bad_input(&["TOPOMAP_MAX_ISA=\"sse9\"", "baseline, avx2, avx512"]);
    assert!(!out.exists());
}

/// The frames against expected.json's: names, positions (the first `dims`), stamps.
fn check(frames: &topomap_io::Frames, want: &Value, dims: usize) {
    let want = want["frames"].as_array().unwrap();
    let names: Vec<&str> = want.iter().map(|f| f["name"].as_str().unwrap()).collect();
    assert_eq!(frames.images, names, "{}", frames.source.display());
    assert_eq!(frames.position_dims, dims);
    assert_eq!(frames.feature_dims, 1024);
    for (k, w) in want.iter().enumerate() {
        for (i, p) in frames.position(k).iter().enumerate() {
            assert_abs_diff_eq!(*p, w["position"][i].as_f64().unwrap(), epsilon = EPS);
        }
        // Stamps of 1.4e9 s are f64s an ulp (2.4e-7 s) apart, and serde_json reads a float to within one.
        let t: f64 = frames.labels["t"][k].parse().unwrap();
        assert_abs_diff_eq!(t, w["stamp"].as_f64().unwrap(), epsilon = 5e-7);
        let yaw: f64 = frames.labels["yaw"][k].parse().unwrap();
        let dyaw = robot::trajectory::wrap_angle(yaw - w["yaw"].as_f64().unwrap());
        assert_abs_diff_eq!(dyaw, 0.0, epsilon = 1e-6);
    }
}

const TOPICS: [&str; 4] = ["--image-topic", "/camera/rgb", "--pose-topic", "/odom"];

#[test]
fn extract_reads_bags_tum_kitti_and_image_folders() {
    let dir = tempdir();
    let exp = expected();
    for bag in [
        "ros1.bag",
        "ros2_mcap",
        "ros2_db3",
        "ros2_mcap/ros2_mcap.mcap",
    ] {
        let frames = extract(dir.path(), &fixtures().join(bag), &TOPICS);
        check(&frames, &exp["bags"]["/camera/rgb /odom"], 2);
    }
    // One image topic and one pose topic: chosen without flags.
    let frames = extract(dir.path(), &fixtures().join("lz4.mcap"), &[]);
    check(&frames, &exp["bags"]["/camera/rgb /odom"], 2);
    let frames = extract(dir.path(), &fixtures().join("tum"), &[]);
    check(&frames, &exp["tum"], 2);
    let frames = extract(dir.path(), &fixtures().join("kitti"), &["--dims", "3"]);
    check(&frames, &exp["kitti"], 3);
    let trajectory = s(&fixtures().join("stamped_trajectory.txt"));
    let frames = extract(
        dir.path(),
        &fixtures().join("stamped"),
        &["--trajectory", &trajectory],
    );
    check(&frames, &exp["stamped"], 2);
}

/// `topomap map` of `input` (with `flags`), as bytes without the record that names the input.
fn map_bytes(dir: &Path, input: &Path, flags: &[&str]) -> Vec<u8> {
    let out = dir.join("m.map");
    let mut args = vec![
        "map".to_string(),
        "-i".into(),
        s(input),
        "--weights".into(),
        weights(),
        "-o".into(),
        s(&out),
    ];
    args.extend(flags.iter().map(|f| f.to_string()));
    topomap(&args).ok();
    map_content(&out)
}

/// A manifest in `dir` of the images of `bag`'s `/camera/rgb` placed on `/odom`, written as PNGs (lossless) at
/// the positions the reader interpolated.
fn manifest_of_bag(dir: &Path, bag: &Path) -> PathBuf {
    let opts = robot::Options {
        image_topic: Some("/camera/rgb".into()),
        pose_topic: Some("/odom".into()),
        ..robot::Options::default()
    };
    let mut manifest = String::from("image,x,y\n");
    for (k, frame) in robot::open(bag, &opts).unwrap().enumerate() {
        let frame = frame.unwrap();
        let FrameImage::Decoded(image) = &frame.image else {
            panic!("a bag's images are decoded");
        };
        let name = format!("frame{k}.png");
        image.save(dir.join(&name)).unwrap();
        let [x, y, _] = frame.position;
        // `{}` prints the shortest text that parses back to the same f64.
        manifest.push_str(&format!("{name},{x},{y}\n"));
    }
    write(dir, "frames.csv", &manifest)
}

/// The central property: a bag maps exactly as a manifest of its images (written as PNGs, lossless) at the
/// positions the reader interpolated does — the same features bit for bit, so the same map byte for byte.
#[test]
fn a_bag_maps_byte_identically_to_a_manifest_of_its_images() {
    let dir = tempdir();
    let d = dir.path();
    let bag = fixtures().join("ros2_mcap");
    let manifest = manifest_of_bag(d, &bag);
    for batch in ["8", "3"] {
        let from_bag = map_bytes(d, &bag, &[&TOPICS[..], &["--batch", batch]].concat());
        let from_manifest = map_bytes(d, &manifest, &["--batch", batch]);
        assert!(
            from_bag == from_manifest,
            "--batch {batch}: the maps differ"
        );
    }
}

/// `topomap view` shows a bag's frames as it shows image files: the page of a map with the bag as its input
/// holds, node by node, the thumbnails the page with a manifest of the bag's images (PNGs) holds.
#[test]
fn a_bags_page_shows_the_thumbnails_of_its_images() {
    let dir = tempdir();
    let d = dir.path();
    let bag = fixtures().join("ros2_mcap");
    let manifest = manifest_of_bag(d, &bag);
    let map = d.join("m.map");
    let (manifest_s, weights, map_s) = (s(&manifest), weights(), s(&map));
    topomap([
        "map",
        "-q",
        "-i",
        &manifest_s,
        "--weights",
        &weights,
        "--lambda",
        "0.3",
        "-o",
        &map_s,
    ])
    .ok();
    let thumbs = |input: &Path, flags: &[&str], page: &str| {
        let page = d.join(page);
        let mut args = vec![
            "view".to_string(),
            "-q".into(),
            "--map".into(),
            s(&map),
            "-i".into(),
            s(input),
        ];
        args.extend(flags.iter().map(|f| f.to_string()));
        args.extend(["-o".into(), s(&page)]);
        topomap(&args).ok();
        let html = std::fs::read_to_string(&page).unwrap();
        let start = html.find("application/json\">").unwrap() + "application/json\">".len();
        let end = start + html[start..].find("</script>").unwrap();
        let data: serde_json::Value = serde_json::from_str(&html[start..end]).unwrap();
        data["thumbs"].clone()
    };
    let from_bag = thumbs(&bag, &TOPICS, "bag.html");
    let from_files = thumbs(&manifest, &[], "files.html");
    let shown: usize = from_bag
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t.as_array().unwrap().len())
        .sum();
    assert!(shown >= 2, "thumbnails on the bag's page: {from_bag}");
    assert_eq!(
        from_bag, from_files,
        "the bag's thumbnails are those of its images"
    );
}

/// A manifest `image,t` placed on a TUM trajectory maps as the TUM folder itself does.
#[test]
fn a_manifest_with_stamps_takes_its_positions_from_a_trajectory() {
    let dir = tempdir();
    let d = dir.path();
    let tum = fixtures().join("tum");
    let mut manifest = String::from("image,t\n");
    for line in std::fs::read_to_string(tum.join("rgb.txt"))
        .unwrap()
        .lines()
    {
        if let [t, file] = line.split_whitespace().collect::<Vec<_>>()[..] {
            if !t.starts_with('#') {
                manifest.push_str(&format!("{},{t}\n", s(&tum.join(file))));
            }
        }
    }
    let manifest = write(d, "stamps.csv", &manifest);
    let trajectory = s(&tum.join("groundtruth.txt"));
    let from_manifest = map_bytes(d, &manifest, &["--trajectory", &trajectory]);
    assert!(from_manifest == map_bytes(d, &tum, &[]));
    let frames = extract(d, &manifest, &["--trajectory", &trajectory]);
    let exp = expected();
    let want = exp["tum"]["frames"].as_array().unwrap();
    assert_eq!(frames.len(), want.len());
    for (k, w) in want.iter().enumerate() {
        assert_abs_diff_eq!(
            frames.position(k)[0],
            w["position"][0].as_f64().unwrap(),
            epsilon = EPS
        );
    }
}

#[test]
fn info_lists_a_bags_topics_and_the_ones_it_would_use() {
    let out = topomap(["info", &s(&fixtures().join("ros2_split"))]).ok();
    for part in [
        "ROS 2 bag",
        "split_0.mcap",
        "split_1.mcap",
        "/camera/rgb",
        "sensor_msgs/msg/Image",
        "<- images",
        "/odom",
        "<- poses",
        "Frames:         12",
    ] {
        assert!(out.contains(part), "no {part:?} in\n{out}");
    }
    let json = topomap([
        "info",
        &s(&fixtures().join("ros1.bag")),
        "--image-topic",
        "/camera/bgr",
        "--pose-topic",
        "/tf",
        "--json",
    ])
    .ok();
    let info: Value = serde_json::from_str(&json).unwrap();
    assert_eq!(info["kind"], "ROS 1 bag");
    assert_eq!(info["image_topic"], "/camera/bgr");
    assert_eq!(info["pose_source"], "/tf odom -> base_link");
    assert_eq!(info["frames"], 12);
    assert_eq!(info["topics"].as_array().unwrap().len(), 12);
    // Without topic flags the full bag's several image topics are a problem to show, not an error.
    let json = topomap(["info", &s(&fixtures().join("ros1.bag")), "--json"]).ok();
    let info: Value = serde_json::from_str(&json).unwrap();
    assert!(info["image_topic"].is_null());
    assert!(info["problems"][0]
        .as_str()
        .unwrap()
        .contains("several image topics"));
    // Non-robot inputs: kind, frames, extent, feature dims and labels.
    let dir = tempdir();
    let table = write(
        dir.path(),
        "walk.csv",
        "x,y,place,f0,f1\n0,0,office,1,0\n2,1,kitchen,0,1\n",
    );
    let info: Value = serde_json::from_str(&topomap(["info", &s(&table), "--json"]).ok()).unwrap();
    assert_eq!(info["kind"], "feature table");
    assert_eq!(info["frames"], 2);
    assert_eq!(info["feature_dims"], 2);
    assert_eq!(info["position_extent"]["x"], serde_json::json!([0.0, 2.0]));
    assert_eq!(info["labels"]["place"]["office"], 1);
}

#[test]
fn ambiguous_topics_exit_2_listing_the_candidates() {
    let dir = tempdir();
    let run = topomap([
        "extract",
        "-i",
        &s(&fixtures().join("ros1.bag")),
        "--pose-topic",
        "/odom",
        "--weights",
        &weights(),
        "-o",
        &s(&dir.path().join("f.safetensors")),
    ]);
    run.bad_input(&[
        "ros1.bag",
        "several image topics",
        "/camera/bgr",
        "/camera/rgb",
        "/camera/jpeg",
    ]);
    assert!(!dir.path().join("f.safetensors").exists());
}

#[test]
fn a_csv_with_an_image_column_and_a_yaw_is_a_manifest() {
    let dir = tempdir();
    let d = dir.path();
    image::RgbImage::from_fn(32, 24, |x, y| image::Rgb([x as u8 * 8, y as u8 * 10, 7]))
        .save(d.join("a.png"))
        .unwrap();
    // Once read as a feature table with `yaw` as its one feature; now a manifest of one image.
    let manifest = write(
        d,
        "posed.csv",
        "image,x,y,yaw\na.png,1,2,0.5\na.png,3,2,0.7\n",
    );
    let info: Value =
        serde_json::from_str(&topomap(["info", &s(&manifest), "--json"]).ok()).unwrap();
    assert_eq!(info["kind"], "image manifest");
    let frames = extract(d, &manifest, &[]);
    assert_eq!(frames.feature_dims, 1024);
    assert_eq!(frames.labels["yaw"], ["0.5", "0.7"]);
    let stray = write(d, "stray.csv", "image,x,y,yaw,heading\na.png,1,2,0.5,9\n");
    topomap([
        "map",
        "-i",
        &s(&stray),
        "--weights",
        &weights(),
        "-o",
        &s(&d.join("a.map")),
    ])
    .bad_input(&["stray.csv", "unknown column `heading`"]);
}

/// `plot`, `export` and `view` read a bag's and a KITTI sequence's trajectories with no network and no image
/// decoded: the frames a node wins are the bag's frames with a pose, as `map` counts them.
#[test]
fn plot_export_and_view_read_robot_trajectories() {
    let dir = tempdir();
    let d = dir.path();
    let bag = s(&fixtures().join("ros1.bag"));
    let topics = ["--image-topic", "/camera/rgb", "--pose-topic", "/odom"];
    let map = s(&d.join("bag.map"));
    let w = weights();
    let mut args = vec!["map", "-i", &bag, "--weights", &w, "-o", &map];
    args.extend(topics);
    let run = topomap(args);
    assert!(run.stderr.contains("8 frames -> "), "{}", run.stderr);

    let png = s(&d.join("bag.png"));
    let mut args = vec!["plot", "--map", &map, "--input", &bag, "-o", &png];
    args.extend(topics);
    topomap(args).ok();
    assert!(std::fs::metadata(&png).unwrap().len() > 1000);

    let mut args = vec!["export", "--map", &map, "--format", "csv", "--input", &bag];
    args.extend(topics);
    let csv = topomap(args).ok();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let col = header
        .iter()
        .position(|&c| c == "frames")
        .expect("a frames column");
    let won: usize = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(col).unwrap().parse::<usize>().unwrap())
        .sum();
    assert!(won > 0 && won <= 8, "{won} frames won");
    assert!(!csv.contains("hall"), "{csv}");
    // With --labels, the nodes' majority labels come from the bag's frames.
    let labels = write(d, "hall.csv", "start,end,place\n-100,100000,hall\n");
    let mut args = vec!["export", "--map", &map, "--format", "csv", "--input", &bag];
    args.extend(topics);
    args.extend(["--labels", labels.to_str().unwrap()]);
    let csv = topomap(args).ok();
    assert!(csv.lines().skip(1).any(|l| l.contains(",hall")), "{csv}");

    let html = s(&d.join("bag.html"));
    let mut args = vec!["view", "--map", &map, "--input", &bag, "-o", &html];
    args.extend(topics);
    topomap(args).ok();
    assert!(
        std::fs::read_to_string(&html)
            .unwrap()
            .contains("data:image/jpeg"),
        "thumbnails of the bag's messages"
    );

    let kitti = s(&fixtures().join("kitti"));
    topomap(["plot", "--map", &map, "--input", &kitti, "-o", &png]).ok();
}

/// A recording cut off: `info` describes what is intact with one warning line naming the file and where the
/// damage starts; `extract` refuses it with one line pointing at `--skip-bad`, and with it reads the frames
/// before the cut, the same as those of the whole bag.
#[test]
fn a_cut_off_bag_is_read_for_what_it_holds_under_skip_bad() {
    let dir = tempdir();
    let bytes = std::fs::read(fixtures().join("ros1.bag")).unwrap();
    let cut = dir.path().join("cut.bag");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let run = topomap(["info", &s(&cut), "--json"]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    let warnings: Vec<&str> = run.stderr.lines().collect();
    assert_eq!(warnings.len(), 1, "{}", run.stderr);
    assert!(
        warnings[0].contains("cut.bag") && warnings[0].contains("damaged from byte"),
        "{}",
        warnings[0]
    );
    let info: Value = serde_json::from_str(&run.stdout).unwrap();
    assert_eq!(info["damage"].as_array().unwrap().len(), 1);
    let rgb = info["topics"]
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["name"] == "/camera/rgb")
        .unwrap()["count"]
        .as_u64()
        .unwrap();
    assert!(0 < rgb && rgb < 12, "{rgb}");
    let flags = ["--image-topic", "/camera/rgb", "--pose-topic", "/odom"];
    let out = dir.path().join("f.safetensors");
    let mut args = vec!["extract", "-i", cut.to_str().unwrap(), "--weights"];
    let w = weights();
    args.extend([w.as_str(), "-o", out.to_str().unwrap()]);
    args.extend(flags);
    topomap(&args).bad_input(&[
        "cut.bag",
        "damaged from byte",
        "--skip-bad reads the intact part",
    ]);
    assert!(!out.exists());
    let part = extract(dir.path(), &cut, &[&flags[..], &["--skip-bad"]].concat());
    let whole = extract(dir.path(), &fixtures().join("ros1.bag"), &flags);
    assert!(
        !part.is_empty() && part.len() < whole.len(),
        "{}",
        part.len()
    );
    assert_eq!(part.positions[..], whole.positions[..part.positions.len()]);
    assert_eq!(part.features[..], whole.features[..part.features.len()]);
}

/// A folder of split MCAP files without metadata.yaml is a ROS 2 bag: `info` reads its files in order.
#[test]
fn info_reads_a_split_mcap_folder_without_metadata() {
    let dir = tempdir();
    let bag = dir.path().join("bag");
    std::fs::create_dir(&bag).unwrap();
    for (i, f) in ["split_0.mcap", "split_1.mcap"].iter().enumerate() {
        std::fs::copy(
            fixtures().join("ros2_split").join(f),
            bag.join(format!("rec_{i}.mcap")),
        )
        .unwrap();
    }
    let info: Value = serde_json::from_str(&topomap(["info", &s(&bag), "--json"]).ok()).unwrap();
    assert_eq!(info["kind"], "ROS 2 bag");
    let files: Vec<&str> = info["files"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f.as_str().unwrap())
        .collect();
    assert!(
        files[0].ends_with("rec_0.mcap") && files[1].ends_with("rec_1.mcap"),
        "{files:?}"
    );
    assert_eq!(info["frames"], 12);
}

/// An EuRoC / ASL sequence as it ships (`mav0/cam0/data.csv`, `<ns>.png` images, the ground truth CSV with w
/// first), and a folder of nanosecond-named images placed on that CSV as a `--trajectory`: the positions and
/// yaws scipy and numpy computed.
#[test]
fn extract_reads_an_euroc_sequence_and_nanosecond_image_names() {
    let dir = tempdir();
    let exp = expected();
    let euroc = fixtures().join("euroc");
    let frames = extract(dir.path(), &euroc, &["--dims", "3"]);
    check(&frames, &exp["euroc"], 3);
    let info: Value = serde_json::from_str(&topomap(["info", &s(&euroc), "--json"]).ok()).unwrap();
    assert_eq!(info["kind"], "EuRoC / ASL sequence");
    assert_eq!(info["frames"], 12);
    let gt = euroc.join("mav0/state_groundtruth_estimate0/data.csv");
    let frames = extract(
        dir.path(),
        &fixtures().join("stamped_ns"),
        &["--dims", "3", "--trajectory", &s(&gt)],
    );
    check(&frames, &exp["euroc"], 3);
}

/// `info` says what `map` will do: the frames that get a pose and why the others do not, and the time range in
/// the digits its stamps hold; and it describes map files and feature files.
#[test]
fn info_says_which_frames_get_a_pose_and_describes_maps_and_feature_files() {
    let exp = expected();
    let bag = s(&fixtures().join("ros1.bag"));
    let json = topomap([
        "info",
        &bag,
        "--json",
        "--image-topic",
        "/camera/rgb",
        "--pose-topic",
        "/odom",
    ])
    .ok();
    let info: Value = serde_json::from_str(&json).unwrap();
    let want = &exp["bags"]["/camera/rgb /odom"];
    assert_eq!(
        info["posed_frames"],
        want["frames"].as_array().unwrap().len()
    );
    for reason in ["before_first", "after_last", "gap"] {
        assert_eq!(info["skipped"][reason], want["skipped"][reason], "{reason}");
    }
    let text = topomap([
        "info",
        &bag,
        "--image-topic",
        "/camera/rgb",
        "--pose-topic",
        "/odom",
    ])
    .ok();
    assert!(
        text.contains("With a pose:    8 (skipped 4 frames"),
        "{text}"
    );
    assert!(
        text.contains("Time:           1699999999.950 .. 1700000002.250 (2.300 s)"),
        "{text}"
    );

    let dir = tempdir();
    let features = dir.path().join("f.safetensors");
    let map = dir.path().join("f.map");
    let frames = extract(dir.path(), &fixtures().join("kitti"), &[]);
    topomap([
        "map",
        "-i",
        &s(&dir.path().join("f.safetensors")),
        "-o",
        &s(&map),
    ])
    .ok();
    let info: Value = serde_json::from_str(&topomap(["info", &s(&map), "--json"]).ok()).unwrap();
    assert_eq!(info["kind"], "map file");
    let loaded = topomap_io::mapfile::load(&map).unwrap();
    assert_eq!(info["nodes"], loaded.len());
    assert_eq!(info["steps"], frames.len());
    assert_eq!(info["feature_dims"], 1024);
    assert_eq!(info["params"]["lambda"], 0.9);
    assert_eq!(info["provenance"]["backbone"], "googlenet");
    assert_eq!(info["checkpoint"]["inputs"][0]["frames"], frames.len());
    let info: Value =
        serde_json::from_str(&topomap(["info", &s(&features), "--json"]).ok()).unwrap();
    assert_eq!(info["kind"], "feature file");
    assert_eq!(info["provenance"]["backbone"], "googlenet");
}

/// `--every`, `--start` and `--end` on the command line: the kept frames and the flags' checks.
#[test]
fn every_start_and_end_subsample_robot_data() {
    let dir = tempdir();
    let tum = fixtures().join("tum");
    let all = extract(dir.path(), &tum, &[]);
    let part = extract(dir.path(), &tum, &["--every", "2", "--start", "0.3"]);
    // TUM's images are 0, 0.1, 0.15, 0.43, 0.71, 0.99, 1.3, 1.55, 1.88, 2.09, 2.1, 2.3 s into the recording:
    // of the even items, 4 (0.71 s), 6 (1.3 s, in the gap of the poses), 8 and 10 are at 0.3 s or later.
    let names: Vec<&str> = part.images.iter().map(String::as_str).collect();
    let want: Vec<&str> = [4usize, 8, 10]
        .iter()
        .map(|&i| {
            let name = format!(
                "rgb/{:.6}.png",
                1305031102.0
                    + [-0.1, 0.0, 0.05, 0.33, 0.61, 0.89, 1.2, 1.45, 1.78, 1.99, 2.0, 2.2][i]
            );
            all.images.iter().find(|n| **n == name).unwrap().as_str()
        })
        .collect();
    assert_eq!(names, want);
    let w = weights();
    for (flags, expect) in [
        (
            vec!["--start", "2", "--end", "1"],
            "--start 2 is after --end 1",
        ),
        (vec!["--every", "0"], "--every"),
    ] {
        let out = s(&dir.path().join("x.safetensors"));
        let mut args = vec![
            "extract",
            "-i",
            tum.to_str().unwrap(),
            "--weights",
            &w,
            "-o",
            &out,
        ];
        args.extend(flags);
        let run = topomap(&args);
        assert_eq!(run.code, 2, "{}", run.stderr);
        assert!(run.stderr.contains(expect), "{}", run.stderr);
    }
}

/// Bad input of the new layouts and formats exits 2 with one line naming the file (and line or topic).
#[test]
fn bad_euroc_asl_split_foreign_and_depth_inputs_exit_2_in_one_line() {
    let dir = tempdir();
    let d = dir.path();
    // An EuRoC sequence whose image list has a stamp that is not nanoseconds.
    let euroc = d.join("seq");
    std::fs::create_dir_all(euroc.join("mav0/cam0/data")).unwrap();
    std::fs::write(
        euroc.join("mav0/cam0/data.csv"),
        "#timestamp [ns],filename\n1.5,a.png\n",
    )
    .unwrap();
    let gt = fixtures().join("euroc/mav0/state_groundtruth_estimate0/data.csv");
    // An ASL trajectory of too few columns, for the nanosecond-named images.
    let short = d.join("short.csv");
    std::fs::write(&short, "#timestamp, p_x, p_y\n1403715273262142976,1,2\n").unwrap();
    // A split folder with a file missing from its numbers.
    let split = d.join("split");
    std::fs::create_dir(&split).unwrap();
    std::fs::copy(
        fixtures().join("ros2_split/split_1.mcap"),
        split.join("run_1.mcap"),
    )
    .unwrap();
    let foreign = s(&fixtures().join("mcap_variants/foreign.mcap"));
    let encodings = s(&fixtures().join("ros2_encodings"));
    let w = weights();
    let out = s(&d.join("f.safetensors"));
    let cases: Vec<(Vec<String>, Vec<&str>)> = vec![
        (
            vec![s(&euroc), "--trajectory".into(), s(&gt)],
            vec!["data.csv", "line 2", "not a timestamp in nanoseconds"],
        ),
        (
            vec![
                s(&fixtures().join("stamped_ns")),
                "--trajectory".into(),
                s(&short),
            ],
            vec!["short.csv", "line 2", "at least 8"],
        ),
        (vec![s(&split)], vec!["split", "run_0.mcap is missing"]),
        (
            vec![
                foreign,
                "--image-topic".into(),
                "/diagnostics_json".into(),
                "--pose-topic".into(),
                "/pose".into(),
            ],
            vec!["foreign.mcap", "/diagnostics_json", "\"json\""],
        ),
        (
            vec![encodings, "--image-topic".into(), "/camera/depth".into()],
            vec!["ros2_encodings", "/camera/depth", "16UC1"],
        ),
    ];
    for (input, expect) in cases {
        let mut args: Vec<String> = vec!["extract".into(), "-i".into()];
        args.extend(input);
        args.extend(["--weights".into(), w.clone(), "-o".into(), out.clone()]);
        topomap(&args).bad_input(&expect);
    }
}

/// The label of `t` under the half-open intervals `(start, end, label)`, "" outside them.
fn label_at(intervals: &[(f64, f64, &str)], t: f64) -> String {
    intervals
        .iter()
        .find(|(a, b, _)| *a <= t && t < *b)
        .map_or(String::new(), |i| i.2.to_string())
}

/// `--labels`: a bag's frames get the place and room of the interval their stamp falls in (the labels file in
/// nanosecond stamps), a TUM sequence's by seconds into the recording; unlabelled frames have empty labels,
/// which `train-places` and `classify` leave out.
#[test]
fn labels_by_recording_time_reach_feature_files_and_train_places() {
    let dir = tempdir();
    let d = dir.path();
    let exp = expected();
    // The scene's T0 is 1700000000 s; its images are at T0 + 0, 0.05, 0.33, 0.61, 0.89, 1.78, 1.99, 2.0 (those
    // with a pose).
    let ns = |t: f64| ((1_700_000_000.0 + t) * 1e9).round() as u64;
    let places = [
        (-0.2, 0.4, "corridor"),
        (0.4, 1.0, "office"),
        (1.9, 3.0, "kitchen"),
    ];
    let rooms = ["C1", "O1", "K1"];
    let mut text = "start_ns,end_ns,place,room\n".to_string();
    for ((a, b, place), room) in places.iter().zip(rooms) {
        text += &format!("{},{},{place},{room}\n", ns(*a), ns(*b));
    }
    let labels = write(d, "labels.csv", &text);
    let bag = fixtures().join("ros2_mcap");
    let mut flags = TOPICS.to_vec();
    flags.extend(["--labels", labels.to_str().unwrap()]);
    let frames = extract(d, &bag, &flags);
    let want = &exp["bags"]["/camera/rgb /odom"];
    check(&frames, want, 2);
    let stamps: Vec<f64> = want["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["stamp"].as_f64().unwrap() - 1_700_000_000.0)
        .collect();
    let place: Vec<String> = stamps.iter().map(|&t| label_at(&places, t)).collect();
    assert_eq!(frames.labels["place"], place);
    assert_eq!(
        place.iter().filter(|p| p.is_empty()).count(),
        1,
        "{place:?}"
    );
    let room: Vec<String> = place
        .iter()
        .map(|p| match p.as_str() {
            "" => String::new(),
            p => rooms[places.iter().position(|i| i.2 == p).unwrap()].to_string(),
        })
        .collect();
    assert_eq!(frames.labels["room"], room);

    // train-places learns the labelled frames of the feature file, and of the bag itself with --labels.
    let features = d.join("labelled.safetensors");
    std::fs::copy(d.join("f.safetensors"), &features).unwrap();
    let model = s(&d.join("places.model"));
    let run = topomap([
        "train-places",
        "-i",
        &s(&features),
        "--epochs",
        "50",
        "-o",
        &model,
    ]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    assert!(
        run.stderr
            .contains("1 unlabelled frames (no `place` label) left out"),
        "{}",
        run.stderr
    );
    assert!(run.stderr.contains("7 frames, 3 classes"), "{}", run.stderr);
    let w = weights();
    let mut args = vec!["train-places", "-i", bag.to_str().unwrap(), "--weights", &w];
    args.extend(&flags);
    args.extend(["--label", "room", "--epochs", "50", "-o", &model]);
    let run = topomap(&args);
    assert_eq!(run.code, 0, "{}", run.stderr);
    assert!(run.stderr.contains("7 frames, 3 classes"), "{}", run.stderr);
    let run = topomap([
        "classify",
        "-i",
        &s(&features),
        "--label",
        "room",
        "--model",
        &model,
    ])
    .ok();
    assert!(run.contains("against `room` (7 frames)"), "{run}");

    // The experiments run on a bag's labelled features as on COLD tables, leaving the unlabelled frames out.
    let other = d.join("other.safetensors");
    std::fs::copy(&features, &other).unwrap();
    let spec = format!("bag={},{}", s(&features), s(&other));
    let run = topomap([
        "eval",
        "places",
        "--sequences",
        &spec,
        "--runs",
        "1",
        "--epochs",
        "20",
        "--json",
    ]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    assert!(
        run.stderr
            .contains("2 unlabelled frames (no `place` label) left out"),
        "{}",
        run.stderr
    );
    let report: Value = serde_json::from_str(&run.stdout).unwrap();
    assert_eq!(report["experiment"], "places", "{report}");

    // An unfinished extraction without labels is not continued with them: its frames would lack the columns.
    let mut unlabelled = topomap_io::features::load(&features).unwrap();
    unlabelled.labels.retain(|k, _| k == "t" || k == "yaw");
    let partial = topomap_io::features::Partial {
        input: s(&bag),
        items: 12,
        reached: 3,
    };
    let unfinished = d.join("unfinished.safetensors");
    topomap_io::features::save_partial(&unlabelled.rows(0..2), Some(&partial), &unfinished)
        .unwrap();
    let mut args = vec!["extract", "-i", bag.to_str().unwrap(), "--weights", &w];
    args.extend(&flags);
    let out = s(&d.join("resumed.safetensors"));
    args.extend(["--resume", unfinished.to_str().unwrap(), "-o", &out]);
    topomap(&args).bad_input(&[
        "unfinished.safetensors",
        "label columns t, yaw, but this run gives place, room, t, yaw",
    ]);

    // Seconds into the recording: a TUM sequence's starts at its first image, 0.1 s before T0 (1305031102).
    let tum_places = [(0.0, 0.5, "a"), (0.5, 1.0, "b")];
    let tum_labels = write(d, "tum.csv", "start,end,place\n0.5,1.0,b\n0,0.5,a\n");
    let frames = extract(
        d,
        &fixtures().join("tum"),
        &["--labels", tum_labels.to_str().unwrap()],
    );
    let want: Vec<String> = exp["tum"]["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| label_at(&tum_places, f["stamp"].as_f64().unwrap() - 1305031101.9))
        .collect();
    assert_eq!(frames.labels["place"], want);
    assert_eq!(want.iter().filter(|p| p.is_empty()).count(), 3, "{want:?}");
}

/// A labels file that cannot be read exits 2 with one line naming the file and line, as does --labels for
/// inputs that are not robot data, or a count that matches neither one nor every robot input.
#[test]
fn bad_labels_exit_2_in_one_line_naming_the_file_and_line() {
    let dir = tempdir();
    let d = dir.path();
    let bag = s(&fixtures().join("ros2_mcap"));
    let w = weights();
    let out = s(&d.join("f.safetensors"));
    let cases = [
        (
            "start,end,place\n5,3,a\n",
            vec![":2:", "starts at 5 and ends at 3"],
        ),
        (
            "start,end,place\n0,10,a\n5,12,b\n",
            vec![":3:", "overlaps the one of line 2"],
        ),
        (
            "start,end,place\n0,ten,a\n",
            vec![":2:", "`end` is not a number of seconds"],
        ),
        (
            "start,end,place\n0,1\n",
            vec![":2:", "2 fields, but the header has 3"],
        ),
        (
            "start,end,place\n0,1,\n",
            vec![":2:", "empty `place` label"],
        ),
        (
            "start_ns,end_ns,place\n-1,5,a\n",
            vec![":2:", "not a stamp in integer nanoseconds"],
        ),
        (
            "start,end,floor\n0,1,2\n",
            vec![":1:", "unknown column `floor`"],
        ),
        (
            "begin,end,place\n0,1,a\n",
            vec![":1:", "expected the header"],
        ),
        ("start,end,place\n", vec![":1:", "no intervals"]),
    ];
    for (k, (text, expect)) in cases.iter().enumerate() {
        let labels = write(d, &format!("bad{k}.csv"), text);
        let mut expect = expect.clone();
        let name = format!("bad{k}.csv");
        expect.push(&name);
        let args = [
            "extract",
            "-i",
            &bag,
            "--weights",
            &w,
            "-o",
            &out,
            "--labels",
            &s(&labels),
        ];
        let mut all: Vec<&str> = args.to_vec();
        all.extend(TOPICS);
        topomap(&all).bad_input(&expect);
    }
    let good = write(d, "good.csv", "start,end,place\n0,1,a\n");
    let table = write(d, "t.csv", "x,y,f0\n0,0,1\n1,0,2\n");
    topomap([
        "train-places",
        "-i",
        &s(&table),
        "--labels",
        &s(&good),
        "-o",
        &s(&d.join("p.model")),
    ])
    .bad_input(&["--labels", "good.csv", "for robot data"]);
    let mut args = vec!["extract", "-i", &bag, "--weights", &w, "-o", &out];
    args.extend(TOPICS);
    args.extend([
        "--labels",
        good.to_str().unwrap(),
        "--labels",
        good.to_str().unwrap(),
    ]);
    topomap(&args).bad_input(&["2 --labels files for 1 inputs of robot data"]);
    // A map holds no labels: `map` refuses them rather than read and drop them.
    let mut args = vec!["map", "-i", &bag, "--weights", &w, "-o", &out];
    args.extend(TOPICS);
    args.extend(["--labels", good.to_str().unwrap()]);
    topomap(&args).bad_input(&["--labels", "good.csv", "`topomap map` does not use labels"]);
}
