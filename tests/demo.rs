//! `topomap demo` end to end: the world is deterministic by seed and reads as COLD sequences, the pipeline at a
//! reduced size gives sensible numbers, and a headless browser shows the report's map and its viewer.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use common::browser::Browser;
use common::{tempdir, topomap};
use sha2::{Digest, Sha256};

fn s(p: &Path) -> String {
    p.to_str().unwrap().to_string()
}

/// SHA-256 of every file under `dir`, by relative path.
fn hashes(dir: &Path) -> BTreeMap<String, String> {
    fn walk(base: &Path, dir: &Path, out: &mut BTreeMap<String, String>) {
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                walk(base, &path, out);
            } else {
                let digest = Sha256::digest(std::fs::read(&path).unwrap());
                let rel = path.strip_prefix(base).unwrap().display().to_string();
                out.insert(rel, digest.iter().map(|b| format!("{b:02x}")).collect());
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(dir, dir, &mut out);
    out
}

fn world(dir: &Path, name: &str, seed: &str) -> PathBuf {
    let out = dir.join(name);
    topomap([
        "demo",
        "--write-world",
        &s(&out),
        "--world-only",
        "--frames",
        "120",
        "--seed",
        seed,
    ])
    .ok();
    out
}

#[test]
fn the_world_is_deterministic_by_seed_and_reads_as_cold_sequences() {
    let dir = tempdir();
    let a = hashes(&world(dir.path(), "a", "1"));
    let b = hashes(&world(dir.path(), "b", "1"));
    let c = hashes(&world(dir.path(), "c", "2"));
    // 120 frames in 3 runs, plus one places.lst per run.
    assert_eq!(a.len(), 123, "{:?}", a.keys().take(5).collect::<Vec<_>>());
    assert_eq!(a, b, "same seed, same files");
    let same = a.iter().filter(|(k, v)| c.get(*k) == Some(v)).count();
    assert!(
        same < a.len() / 10,
        "another seed shares {same} of {} files",
        a.len()
    );

    // Every other command reads a run as a dataset: room and place labels from places.lst.
    let seq = dir.path().join("a/demo_seq2_cloudy1");
    let lst = std::fs::read_to_string(seq.join("localization/places.lst")).unwrap();
    for code in ["CR-A", "1PO-", "2PO-A", "KT-A", "TL-A", "PA-A"] {
        assert!(lst.contains(code), "no {code} in places.lst");
    }
    let weights = dir.path().join("w.safetensors");
    topomap(["weights", "random", "--seed", "1", "-o", &s(&weights)]).ok();
    let map = dir.path().join("m.map");
    let run = topomap([
        "map",
        "-i",
        &s(&seq),
        "--weights",
        &s(&weights),
        "-o",
        &s(&map),
    ]);
    assert!(run.stderr.contains("nodes"), "{}", run.stderr);
    run.ok();

    // A taken folder is refused before any work.
    topomap([
        "demo",
        "--write-world",
        &s(&dir.path().join("a")),
        "--world-only",
    ])
    .bad_input(&["--write-world", "already exists"]);
    topomap([
        "demo",
        "--frames",
        "20",
        "--write-world",
        &s(&dir.path().join("z")),
        "--world-only",
    ])
    .bad_input(&["--frames 20", "at least 90"]);
    let file = common::write(dir.path(), "taken", "x");
    topomap(["demo", "--output", &s(&file)]).bad_input(&["--output", "is a file"]);
    topomap(["demo", "--output", &s(&dir.path().join("no/such/report"))])
        .bad_input(&["--output", "does not exist"]);
}

#[test]
fn the_demo_runs_at_a_reduced_size_with_sensible_numbers_and_a_report_that_opens() {
    let dir = tempdir();
    let report = dir.path().join("report");
    let stdout = topomap([
        "demo",
        "--frames",
        "180",
        "--seed",
        "3",
        "--output",
        &s(&report),
    ])
    .ok();
    for line in [
        "frames",
        "map",
        "place accuracy",
        "localization",
        "time",
        "report",
    ] {
        assert!(stdout.contains(line), "no `{line}` line in:\n{stdout}");
    }
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(report.join("summary.json")).unwrap())
            .unwrap();
    let num = |k: &str| {
        summary[k]
            .as_f64()
            .unwrap_or_else(|| panic!("{k} in {summary}"))
    };
    assert_eq!(num("frames"), 180.0);
    assert_eq!(num("categories"), 6.0);
    assert!(
        num("nodes") >= 20.0 && num("edges") >= num("nodes") - 1.0,
        "{summary}"
    );
    // Chance is 1/6 with six categories; the commonest (the corridor) is well under a half of the nodes.
    let baseline = num("majority_baseline");
    assert!(baseline < 0.5, "{summary}");
    assert!(num("node_accuracy") > baseline + 0.2, "{summary}");
    assert!(num("image_accuracy") > baseline + 0.2, "{summary}");
    // Localization: well above guessing, and the top five find more than the first alone.
    let (top1, topk) = (num("top1"), num("topk"));
    assert!(top1 > 2.0 * num("top1_chance") && top1 < 1.0, "{summary}");
    assert!(topk > 1.5 * num("topk_chance"), "{summary}");
    assert!(topk > top1, "{summary}");
    assert!(num("localized") > 45.0, "{summary}");
    for f in ["index.html", "map.html", "map.png", "frames/00.jpeg"] {
        assert!(report.join(f).is_file(), "no {f}");
    }
    assert!(report.join(".topomap-demo-report").is_file(), "no marker");

    // An earlier report is replaced, by a run from the folder itself (`--output .`) too, and nothing is left
    // beside it; a folder that is no report is refused (the bad-input catalogue).
    let again = std::process::Command::new(env!("CARGO_BIN_EXE_topomap"))
        .args([
            "demo", "-q", "--frames", "90", "--seed", "3", "--output", ".",
        ])
        .current_dir(&report)
        .output()
        .unwrap();
    assert!(
        again.status.success(),
        "{}",
        String::from_utf8_lossy(&again.stderr)
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(report.join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(summary["frames"], 90);
    let beside: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(beside, ["report"], "left beside the report");
    // An earlier report is replaced only while it holds just what the demo wrote: a file added to it, or one
    // changed since, is the user's, and the demo refuses to delete it.
    let rerun = || {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_topomap"))
            .args(["demo", "-q", "--frames", "90", "--seed", "3", "--output"])
            .arg(&report)
            .output()
            .unwrap();
        (out.status.code(), String::from_utf8_lossy(&out.stderr).into_owned())
    };
    let photo = report.join("frames/family_photo.jpg");
    std::fs::write(&photo, "a photo").unwrap();
    let (code, stderr) = rerun();
    assert_eq!(code, Some(2), "{stderr}");
    assert!(
        stderr.contains("frames/family_photo.jpg, which was not written by the demo"),
        "{stderr}"
    );
    std::fs::remove_file(&photo).unwrap();
    let index = std::fs::read(report.join("index.html")).unwrap();
    std::fs::write(report.join("index.html"), "<h1>edited</h1>").unwrap();
    let (code, stderr) = rerun();
    assert_eq!(code, Some(2), "{stderr}");
    assert!(stderr.contains("index.html, which was changed since"), "{stderr}");
    assert_eq!(
        std::fs::read_to_string(report.join("index.html")).unwrap(),
        "<h1>edited</h1>"
    );
    std::fs::write(report.join("index.html"), index).unwrap();
    let map = image::open(report.join("map.png")).unwrap();

    // In a real browser, offline: the report shows the static figure and the viewer, whose page holds every
    // node of the map.
    let Some(mut browser) = Browser::launch() else {
        return;
    };
    let mut page = browser.page(1200, 1600);
    page.open(&report.join("index.html"));
    assert_eq!(
        page.wait_for("document.getElementById('map').getAttribute('data-loaded')"),
        map.width().to_string(),
        "the map image did not load"
    );
    page.wait_for("document.getElementById('viewer').getAttribute('data-loaded')");
    let shot = image::load_from_memory(&page.screenshot())
        .unwrap()
        .to_rgb8();
    let colours: std::collections::BTreeSet<[u8; 3]> = shot.pixels().map(|p| p.0).collect();
    assert!(
        colours.len() > 50,
        "the screenshot is nearly blank: {} colours",
        colours.len()
    );
    let errors = page.errors();
    assert!(errors.is_empty(), "console errors: {errors:#?}");
    let mut viewer = browser.page(1200, 800);
    viewer.open(&report.join("map.html"));
    viewer.wait_for("document.body.getAttribute('data-ready')");
    assert_eq!(
        viewer.eval("document.querySelectorAll('[data-node]').length"),
        summary["nodes"]
    );
    assert_eq!(
        viewer.eval("document.querySelectorAll('[data-edge]').length"),
        summary["edges"]
    );
    let errors = viewer.errors();
    assert!(errors.is_empty(), "console errors: {errors:#?}");
}

/// With GoogLeNet's weights in bf16 the demo keeps its results: the same world (1,000 frames, seed 0) gives
/// localization TOP-1 and TOP-5 within 0.01 of fp32's, and place accuracies within 0.03 (the place MLP is
/// retrained on features that differ in the fifth digit, and may classify a node or a few borderline images
/// differently; measured: the same node accuracy, images 0.851 against 0.861).
#[test]
fn bf16_weights_keep_the_demo_s_place_accuracy_and_localization() {
    let dir = tempdir();
    let summary = |precision: &str| -> serde_json::Value {
        let report = dir.path().join(precision);
        let args = [
            "demo",
            "-q",
            "--frames",
            "1000",
            "--seed",
            "0",
            "--precision",
            precision,
        ];
        topomap(args.into_iter().chain(["--output", &s(&report)])).ok();
        let text = std::fs::read_to_string(report.join("summary.json")).unwrap();
        serde_json::from_str(&text).unwrap()
    };
    let (f32, bf16) = (summary("fp32"), summary("bf16"));
    assert_eq!(
        (&f32["precision"], &bf16["precision"]),
        (&"fp32".into(), &"bf16".into())
    );
    for (key, bound) in [
        ("top1", 0.01),
        ("topk", 0.01),
        ("node_accuracy", 0.03),
        ("image_accuracy", 0.03),
    ] {
        let (a, b) = (f32[key].as_f64().unwrap(), bf16[key].as_f64().unwrap());
        eprintln!("{key}: fp32 {a:.4}, bf16 {b:.4}");
        assert!((a - b).abs() <= bound, "{key}: fp32 {a}, bf16 {b}");
    }
    assert_eq!(f32["localized"], bf16["localized"]);
    assert_eq!(f32["nodes"], bf16["nodes"]);
}
