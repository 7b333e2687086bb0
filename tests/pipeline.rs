//! End to end on images: random GoogLeNet weights, a small COLD-style sequence folder written here, then
//! `extract`, `map` straight from the folder, `train-places`, `classify`, `objects` and `find`.

mod common;

use std::io::Write;
use std::path::{Path, PathBuf};

use common::{map_content, tempdir, topomap};

/// Writes a COLD sequence folder: `n` frames along x, the first half in a red corridor (CR-A), the rest in a
/// blue kitchen (KT-A), each frame with its own noise.
fn cold_sequence(dir: &Path, n: usize) -> PathBuf {
    let seq = dir.join("seq1_cloudy1");
    std::fs::create_dir_all(seq.join("std_cam")).unwrap();
    std::fs::create_dir_all(seq.join("localization")).unwrap();
    let mut places = String::new();
    for k in 0..n {
        let name = format!(
            "t{:.6}_x{:.6}_y0.000000_a0.000000.jpeg",
            1000.0 + 0.2 * k as f64,
            0.25 * k as f64
        );
        let kitchen = k >= n / 2;
        let img = image::RgbImage::from_fn(160, 120, |x, y| {
            let noise = ((x * 7 + y * 13 + k as u32 * 31) % 40) as u8;
            if kitchen {
                image::Rgb([noise, 40 + noise, 200])
            } else {
                image::Rgb([200, 40 + noise, noise])
            }
        });
        img.save(seq.join("std_cam").join(&name)).unwrap();
        places.push_str(&format!(
            "{name} {}\n",
            if kitchen { "KT-A" } else { "CR-A" }
        ));
    }
    std::fs::write(seq.join("localization/places.lst"), places).unwrap();
    seq
}

fn s(p: &Path) -> String {
    p.to_str().unwrap().to_string()
}

#[test]
fn images_to_map_to_places_and_objects() {
    let dir = tempdir();
    let d = dir.path();
    let weights = d.join("random.safetensors");
    topomap(["weights", "random", "--seed", "3", "-o", &s(&weights)]).ok();
    let seq = cold_sequence(d, 12);

    let features = d.join("features.safetensors");
    topomap([
        "extract",
        "-i",
        &s(&seq),
        "--weights",
        &s(&weights),
        "-o",
        &s(&features),
        "--batch",
        "5",
    ])
    .ok();
    let from_file = d.join("a.map");
    let from_images = d.join("b.map");
    topomap([
        "map",
        "-i",
        &s(&features),
        "-o",
        &s(&from_file),
        "--tau",
        "0",
    ])
    .ok();
    topomap([
        "map",
        "-i",
        &s(&seq),
        "--weights",
        &s(&weights),
        "-o",
        &s(&from_images),
        "--tau",
        "0",
    ])
    .ok();
    assert_eq!(map_content(&from_file), map_content(&from_images));
    let json: serde_json::Value =
        serde_json::from_str(&topomap(["export", "--map", &s(&from_file)]).ok()).unwrap();
    assert_eq!(
        json["nodes"].as_array().unwrap().len(),
        3,
        "12 frames over 2.75 m: nodes at 0, 1, 2"
    );
    assert_eq!(json["nodes"][0]["c"].as_array().unwrap().len(), 1024);

    let model = d.join("places.model");
    topomap([
        "train-places",
        "-i",
        &s(&features),
        "--label",
        "place",
        "--epochs",
        "200",
        "--lr",
        "0.01",
        "-o",
        &s(&model),
    ])
    .ok();
    let images = topomap(["classify", "-i", &s(&features), "--model", &s(&model)]).ok();
    assert!(
        images
            .trim_end()
            .ends_with("accuracy 1.0000 against `place` (12 frames)"),
        "{images}"
    );
    let nodes: serde_json::Value = serde_json::from_str(
        &topomap([
            "classify",
            "--map",
            &s(&from_file),
            "--model",
            &s(&model),
            "--json",
        ])
        .ok(),
    )
    .unwrap();
    assert_eq!(nodes["nodes"][0]["class"], "corridor");
    assert_eq!(nodes["nodes"][2]["class"], "kitchen");

    let objects: serde_json::Value = serde_json::from_str(
        &topomap([
            "objects",
            "--map",
            &s(&from_file),
            "--weights",
            &s(&weights),
            "--classes",
            "paper",
            "--top",
            "13",
            "--json",
        ])
        .ok(),
    )
    .unwrap();
    let probs: f64 = objects[0]["objects"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| o["probability"].as_f64().unwrap())
        .sum();
    assert!(
        (probs - 1.0).abs() < 1e-4,
        "the 13-class view is a softmax over 13 classes: {probs}"
    );
    let found = topomap([
        "find",
        "--map",
        &s(&from_file),
        "--weights",
        &s(&weights),
        "--class",
        "photocopier",
    ])
    .ok();
    assert_eq!(
        found.lines().count(),
        4,
        "a header and the 3 nodes:\n{found}"
    );
    topomap([
        "find",
        "--map",
        &s(&from_file),
        "--weights",
        &s(&weights),
        "--class",
        "fotocopier",
    ])
    .bad_input(&["fotocopier"]);
}

#[test]
fn broken_images_stop_extraction_unless_skipped() {
    let dir = tempdir();
    let d = dir.path();
    let weights = d.join("random.safetensors");
    topomap(["weights", "random", "-o", &s(&weights)]).ok();
    let seq = cold_sequence(d, 4);
    let broken = seq.join("std_cam/t2000.000000_x9.000000_y0.000000_a0.000000.jpeg");
    std::fs::write(&broken, "this is text, not a JPEG").unwrap();
    std::fs::OpenOptions::new()
        .append(true)
        .open(seq.join("localization/places.lst"))
        .unwrap()
        .write_all(b"t2000.000000_x9.000000_y0.000000_a0.000000.jpeg CR-A\n")
        .unwrap();
    let out = d.join("f.safetensors");
    topomap([
        "extract",
        "-i",
        &s(&seq),
        "--weights",
        &s(&weights),
        "-o",
        &s(&out),
    ])
    .bad_input(&["t2000.000000_x9.000000_y0.000000_a0.000000.jpeg"]);
    assert!(!out.exists(), "nothing written on failure");
    let run = topomap([
        "extract",
        "-i",
        &s(&seq),
        "--weights",
        &s(&weights),
        "-o",
        &s(&out),
        "--skip-bad",
    ]);
    assert!(run.stderr.contains("skipped 1"), "{}", run.stderr);
    run.ok();

    std::fs::write(seq.join("std_cam/holiday.jpeg"), "x").unwrap();
    topomap([
        "extract",
        "-i",
        &s(&seq),
        "--weights",
        &s(&weights),
        "-o",
        &s(&out),
    ])
    .bad_input(&["holiday.jpeg", "not a COLD image name"]);
    std::fs::remove_file(seq.join("std_cam/holiday.jpeg")).unwrap();
    topomap([
        "map",
        "-i",
        &s(&seq),
        "-o",
        &s(&d.join("m.map")),
        "--weights",
        &s(&d.join("none.safetensors")),
    ])
    .bad_input(&["none.safetensors"]);
}

/// EfficientNet-Lite0 weights are told from their keys: `extract` writes 1280-d features recorded as that
/// backbone's, and `map` refuses to combine them with GoogLeNet's, naming both.
#[test]
fn features_of_two_backbones_never_mix() {
    let dir = tempdir();
    let d = dir.path();
    let seq = cold_sequence(d, 3);
    let mut features = Vec::new();
    for backbone in ["googlenet", "efficientnet-lite0"] {
        let weights = d.join(format!("{backbone}.safetensors"));
        let out = d.join(format!("{backbone}-features.safetensors"));
        topomap([
            "weights",
            "random",
            "--backbone",
            backbone,
            "-o",
            &s(&weights),
        ])
        .ok();
        topomap([
            "extract",
            "-i",
            &s(&seq),
            "--weights",
            &s(&weights),
            "-o",
            &s(&out),
        ])
        .ok();
        features.push(out);
    }
    let bytes = std::fs::read(&features[1]).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let tensors = meta.tensors();
    assert_eq!(tensors["features"].shape, [3, 1280]);
    let provenance = &meta.metadata().as_ref().unwrap()["provenance"];
    assert!(
        provenance.contains(r#""backbone":"efficientnet-lite0""#),
        "{provenance}"
    );
    topomap([
        "map",
        "-i",
        &s(&features[0]),
        "-i",
        &s(&features[1]),
        "-o",
        &s(&d.join("mixed.map")),
    ])
    .bad_input(&[
        "1024-d googlenet features",
        "1280-d efficientnet-lite0 features",
        "cannot be combined",
    ]);
}

/// `--backbone` picks the network's default weights in the data folder, is checked against --weights and
/// against the features a command combines (exit 2 naming both), and `objects`, `find` and `view` take the
/// network from the map's record when neither flag is given.
#[test]
fn the_backbone_flag_picks_checks_and_is_inferred() {
    let dir = tempdir();
    let d = dir.path();
    let seq = cold_sequence(d, 6);
    let home = d.join("home");
    std::fs::create_dir(&home).unwrap();
    let empty = d.join("empty");
    std::fs::create_dir(&empty).unwrap();
    let lite0_weights = home.join("efficientnet-lite0.safetensors");
    let googlenet_weights = home.join("googlenet.safetensors");
    for (backbone, path) in [
        ("efficientnet-lite0", &lite0_weights),
        ("googlenet", &googlenet_weights),
    ] {
        topomap([
            "weights",
            "random",
            "--backbone",
            backbone,
            "--seed",
            "5",
            "-o",
            &s(path),
        ])
        .ok();
    }
    let in_home = [("TOPOMAP_HOME", home.to_str().unwrap())];
    let with_home = |args: &[&str]| common::topomap_with(&in_home, args);

    // The default weights of the backbone asked for, and none when they are not installed.
    let features = d.join("lite0.safetensors");
    with_home(&[
        "extract",
        "-q",
        "-i",
        &s(&seq),
        "--backbone",
        "efficientnet-lite0",
        "-o",
        &s(&features),
    ])
    .ok();
    let bytes = std::fs::read(&features).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    assert_eq!(meta.tensors()["features"].shape, [6, 1280]);
    common::topomap_with(
        &[("TOPOMAP_HOME", empty.to_str().unwrap())],
        [
            "extract",
            "-i",
            &s(&seq),
            "--backbone",
            "efficientnet-lite0",
            "-o",
            &s(&d.join("none.safetensors")),
        ],
    )
    .bad_input(&[
        "needs efficientnet-lite0 weights",
        "topomap weights convert",
        "efficientnet-lite0.safetensors",
    ]);

    // --backbone and --weights disagree; features of the other network are refused.
    with_home(&[
        "extract",
        "-i",
        &s(&seq),
        "--backbone",
        "googlenet",
        "--weights",
        &s(&lite0_weights),
        "-o",
        &s(&d.join("x.safetensors")),
    ])
    .bad_input(&["--backbone googlenet", "holds efficientnet-lite0 weights"]);
    let map = d.join("lite0.map");
    with_home(&[
        "map",
        "-i",
        &s(&features),
        "--backbone",
        "googlenet",
        "-o",
        &s(&map),
    ])
    .bad_input(&[
        "1280-d efficientnet-lite0 features",
        "--backbone is googlenet",
    ]);
    with_home(&["map", "-q", "-i", &s(&features), "-o", &s(&map)]).ok();

    // objects and find read the map's network from its record: EfficientNet-Lite0's _fc, 1280 -> 1000.
    let objects = with_home(&["objects", "--map", &s(&map), "--top", "1", "--json"]).ok();
    let nodes: serde_json::Value = serde_json::from_str(&objects).unwrap();
    let nodes = nodes.as_array().unwrap();
    assert!(!nodes.is_empty(), "{objects}");
    let class = nodes[0]["objects"][0]["class"]
        .as_str()
        .unwrap()
        .to_string();
    let found = with_home(&["find", "--map", &s(&map), "--class", &class, "--json"]).ok();
    assert!(found.contains("\"node\""), "{found}");
    for command in ["objects", "find"] {
        let mut args = vec![command, "--map", map.to_str().unwrap()];
        if command == "find" {
            args.extend(["--class", &class]);
        }
        args.extend(["--backbone", "googlenet"]);
        with_home(&args).bad_input(&[
            "1280-d efficientnet-lite0 features",
            "1024-d googlenet features",
            "cannot be combined",
        ]);
    }
    with_home(&[
        "view",
        "-q",
        "--map",
        &s(&map),
        "--backbone",
        "efficientnet-lite0",
        "-o",
        &s(&d.join("lite0.html")),
    ])
    .ok();
    with_home(&[
        "view",
        "--map",
        &s(&map),
        "--weights",
        &s(&googlenet_weights),
        "-o",
        &s(&d.join("mixed.html")),
    ])
    .bad_input(&["1280-d efficientnet-lite0 features", "1024-d googlenet"]);
}
