//! End to end: `topomap map`, `export`, `plot` and `eval topology` through the real binary.

mod common;

use common::{cold_data, map_content, tempdir, topomap, write};
use std::path::Path;

/// A short walk along x with 2-d features: three nodes 1 m apart, each consolidating a few frames.
const WALK: &str = "frame,x,y,place,f0,f1\n\
0,0.0,0,corridor,1,0\n1,0.1,0,corridor,1,0.5\n2,1.0,0,corridor,0,1\n3,1.2,0,office,0.2,1\n\
4,2.0,0,office,0,0\n5,2.1,0,office,0.5,0.5\n";
/// The walk continued, back to the start.
const BACK: &str =
    "frame,x,y,place,f0,f1\n0,1.1,0,office,1,1\n1,0.2,0,corridor,0,0\n2,3.5,0,office,2,2\n";

fn export(map: &Path) -> serde_json::Value {
    serde_json::from_str(&topomap(["export", "--map", map.to_str().unwrap()]).ok())
        .expect("export is JSON")
}

#[test]
fn map_then_export_has_exactly_the_documented_keys() {
    let dir = tempdir();
    let walk = write(dir.path(), "walk.csv", WALK);
    let out = dir.path().join("walk.map");
    topomap([
        "map",
        "--input",
        walk.to_str().unwrap(),
        "--output",
        out.to_str().unwrap(),
    ])
    .ok();
    let json = export(&out);
    let keys: Vec<&str> = json
        .as_object()
        .unwrap()
        .keys()
        .map(String::as_str)
        .collect();
    assert_eq!(keys, ["edges", "nodes", "params"]);
    let nodes = json["nodes"].as_array().unwrap();
    assert_eq!(nodes.len(), 3, "nodes at x = 0, 1 and 2");
    let node_keys: Vec<&str> = nodes[0]
        .as_object()
        .unwrap()
        .keys()
        .map(String::as_str)
        .collect();
    assert_eq!(node_keys, ["c", "delta", "node", "position"]);
    assert_eq!(json["edges"], serde_json::json!([[0, 1], [1, 2]]));
    assert_eq!(nodes[2]["position"], serde_json::json!([2.0, 0.0]));
    let csv = topomap(["export", "--map", out.to_str().unwrap(), "--format", "csv"]).ok();
    let mut lines = csv.lines();
    // The map records the table's feature columns, and the CSV names its columns after them.
    assert_eq!(lines.next(), Some("node,x,y,c_f0,c_f1,delta_f0,delta_f1"));
    assert_eq!(lines.count(), 3);
}

#[test]
fn resuming_a_saved_map_equals_one_uninterrupted_run() {
    let dir = tempdir();
    let walk = write(dir.path(), "walk.csv", WALK);
    let back = write(dir.path(), "back.csv", BACK);
    let (a, ab, whole) = (
        dir.path().join("a.map"),
        dir.path().join("ab.map"),
        dir.path().join("whole.map"),
    );
    let s = |p: &Path| p.to_str().unwrap().to_string();
    topomap(["map", "-i", &s(&walk), "-o", &s(&a), "--tau", "0.1"]).ok();
    topomap(["map", "-i", &s(&back), "--resume", &s(&a), "-o", &s(&ab)]).ok();
    topomap([
        "map",
        "-i",
        &s(&walk),
        "-i",
        &s(&back),
        "-o",
        &s(&whole),
        "--tau",
        "0.1",
    ])
    .ok();
    assert_eq!(export(&ab), export(&whole));
    assert_eq!(map_content(&ab), map_content(&whole), "identical maps");
}

#[test]
fn bad_inputs_exit_2_with_one_line_naming_the_file_and_leave_the_output_untouched() {
    let dir = tempdir();
    let d = dir.path();
    let out = d.join("out.map");
    std::fs::write(&out, b"previous").unwrap();
    let walk = write(d, "walk.csv", WALK);
    let three = write(d, "three.csv", "x,y,f0,f1,f2\n0,0,1,2,3\n");
    let prev = d.join("prev.map");
    topomap([
        "map",
        "-i",
        walk.to_str().unwrap(),
        "-o",
        prev.to_str().unwrap(),
    ])
    .ok();
    let cases: Vec<(Vec<String>, Vec<&str>)> = vec![
        (
            vec![write(d, "nox.csv", "a,y,f\n1,2,3\n").display().to_string()],
            vec!["nox.csv:1", "no `x` column"],
        ),
        (
            vec![write(d, "nan.csv", "x,y,f\n1,2,3\n1,NaN,3\n")
                .display()
                .to_string()],
            vec!["nan.csv:3", "`y`"],
        ),
        (
            vec![write(d, "txt.csv", "x,y,f\n1,2,abc\n")
                .display()
                .to_string()],
            vec!["txt.csv:2", "`abc` is not a number"],
        ),
        (
            vec![write(d, "ragged.csv", "x,y,f\n1,2,3\n1,2\n")
                .display()
                .to_string()],
            vec!["ragged.csv:3", "2 fields"],
        ),
        (
            vec![write(d, "empty.csv", "").display().to_string()],
            vec!["empty.csv", "empty"],
        ),
        (
            vec![d.join("missing.csv").display().to_string()],
            vec!["missing.csv", "cannot open"],
        ),
        (
            vec![walk.display().to_string(), three.display().to_string()],
            vec!["three.csv", "3-d features", "2-d"],
        ),
    ];
    for (inputs, expected) in cases {
        let mut args = vec!["map".to_string()];
        for i in &inputs {
            args.extend(["--input".to_string(), i.clone()]);
        }
        args.extend(["--output".to_string(), out.display().to_string()]);
        topomap(&args).bad_input(&expected);
        assert_eq!(
            std::fs::read(&out).unwrap(),
            b"previous",
            "output untouched for {inputs:?}"
        );
    }
    let resumed = [
        "map",
        "-i",
        three.to_str().unwrap(),
        "--resume",
        prev.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ];
    topomap(resumed).bad_input(&["three.csv", "3-d features, but the map holds 2-d"]);
    topomap([
        "map",
        "-i",
        walk.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--alpha",
        "1.5",
    ])
    .bad_input(&["alpha", "1.5"]);
    let not_a_map = write(d, "not.map", "hello");
    topomap(["export", "--map", not_a_map.to_str().unwrap()]).bad_input(&["not.map"]);
    assert_eq!(std::fs::read(&out).unwrap(), b"previous");
    let leftovers: Vec<_> = std::fs::read_dir(d)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().ends_with(".tmp"))
        .collect();
    assert!(
        leftovers.is_empty(),
        "temporary files left behind: {leftovers:?}"
    );
}

#[test]
fn plot_writes_svg_and_png_figures() {
    let dir = tempdir();
    let walk = write(dir.path(), "walk.csv", WALK);
    let map = dir.path().join("walk.map");
    topomap([
        "map",
        "-i",
        walk.to_str().unwrap(),
        "-o",
        map.to_str().unwrap(),
    ])
    .ok();
    for name in ["fig.svg", "fig.png"] {
        let fig = dir.path().join(name);
        topomap([
            "plot",
            "--map",
            map.to_str().unwrap(),
            "-i",
            walk.to_str().unwrap(),
            "-o",
            fig.to_str().unwrap(),
        ])
        .ok();
        let bytes = std::fs::read(&fig).unwrap();
        if name.ends_with("svg") {
            let svg = String::from_utf8(bytes).unwrap();
            assert!(
                svg.starts_with("<svg") && svg.contains("<circle"),
                "nodes drawn as circles"
            );
            assert_eq!(svg.matches("<circle").count(), 3, "one circle per node");
        } else {
            assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        }
    }

    // Nodes coloured by the majority label of the frames they win, in the viewer's colours (the sorted
    // classes corridor, office take the first two), the legend beside the plot with the run and the classes.
    let fig = dir.path().join("label.svg");
    let s = |p: &Path| p.to_str().unwrap().to_string();
    topomap([
        "plot",
        "--map",
        &s(&map),
        "-i",
        &s(&walk),
        "--color-by",
        "label",
        "-o",
        &s(&fig),
    ])
    .ok();
    let svg = std::fs::read_to_string(&fig).unwrap();
    for text in ["\nwalk\n", "\ncorridor\n", "\noffice\n"] {
        assert!(svg.contains(text), "no {text} in the legend");
    }
    let fills = |colour: &str| svg.matches(&format!("fill=\"{colour}\"")).count();
    assert_eq!(
        fills("#4E79A7") + fills("#F28E2B"),
        3 + 2,
        "three nodes and two legend dots"
    );
    topomap([
        "plot",
        "--map",
        &s(&map),
        "--color-by",
        "place",
        "-o",
        &s(&fig),
    ])
    .bad_input(&["--color-by place", "--model"]);
    topomap([
        "plot",
        "--map",
        &s(&map),
        "--color-by",
        "label",
        "-o",
        &s(&fig),
    ])
    .bad_input(&["--color-by label", "--input"]);
}

/// The paper's Section IV-B on the real COLD positions: each area's mean distance from an input position to
/// its nearest node within ±0.02 of the paper's, and every maximum below λ.
#[test]
fn topology_on_cold_reproduces_the_paper() {
    let Some(data) = cold_data() else { return };
    let json = topomap([
        "eval",
        "topology",
        "--data",
        data.to_str().unwrap(),
        "--runs",
        "10",
        "--json",
    ])
    .ok();
    let json: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(json["experiment"], "topology");
    assert_eq!(json["settings"]["runs"], 10);
    assert_eq!(json["settings"]["feature_dims"], 18);
    let paper = [
        ("freiburg-paths1-2", 0.304),
        ("saarbrucken-paths1-2", 0.314),
        ("saarbrucken-paths3-4", 0.313),
    ];
    for (area, mean) in paper {
        assert_eq!(
            json["paper"][area]["mean"], mean,
            "{area}: the paper's value beside ours"
        );
        let r = &json["areas"][area];
        let (m, max) = (r["mean"].as_f64().unwrap(), r["max"].as_f64().unwrap());
        assert!((m - mean).abs() <= 0.02, "{area}: mean {m} vs paper {mean}");
        assert!(max < 0.9, "{area}: max {max} ≥ λ");
        for key in ["mean_std", "max_std", "nodes", "edges"] {
            assert!(r[key].is_number(), "{area}: key {key}");
        }
    }
}

/// Three places 2 m apart, each seen with its own constant view: every frame localizes to its own node.
#[test]
fn localize_finds_the_node_of_each_frame() {
    let dir = tempdir();
    let mut text = String::from("x,y,f0,f1,f2\n");
    for k in 0..30 {
        let place = k / 10;
        let view = ["1,0,0", "0,1,0", "0,0,1"][place];
        text.push_str(&format!(
            "{},{},{view}\n",
            2.0 * place as f64 + 0.01 * (k % 10) as f64,
            0.0
        ));
    }
    let frames = write(dir.path(), "three.csv", &text);
    let map = dir.path().join("three.map");
    let s = |p: &Path| p.to_str().unwrap().to_string();
    topomap(["map", "-i", &s(&frames), "-o", &s(&map), "--no-persistence"]).ok();
    let out = topomap([
        "localize",
        "--map",
        &s(&map),
        "-i",
        &s(&frames),
        "--top",
        "2",
        "--json",
    ])
    .ok();
    let json: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(json["accuracy"]["top1"], 1.0);
    assert_eq!(json["accuracy"]["evaluated"], 30);
    assert_eq!(
        json["queries"][25]["top"][0]["node"], 2,
        "frame 25 was taken at the third node"
    );
    let text = topomap(["localize", "--map", &s(&map), "-i", &s(&frames)]).ok();
    assert!(
        text.lines()
            .last()
            .unwrap()
            .starts_with("TOP-1 1.0000  TOP-5 1.0000"),
        "{text}"
    );
}

/// Most frames with one identical feature vector (as the COLD tables' all-zero object scores) get one warning
/// line; varied features get none.
#[test]
fn identical_features_are_warned_about_once() {
    let dir = common::tempdir();
    let mut same = String::from("x,y,f0,f1\n");
    let mut varied = String::from("x,y,f0,f1\n");
    for k in 0..12 {
        let f = if k < 9 {
            "0,0".to_string()
        } else {
            format!("{k},1")
        };
        same.push_str(&format!("{},0,{f}\n", k as f64 * 0.3));
        varied.push_str(&format!("{},0,{k},{}\n", k as f64 * 0.3, k % 3));
    }
    let same = common::write(dir.path(), "same.csv", &same);
    let varied = common::write(dir.path(), "varied.csv", &varied);
    let out = dir.path().join("a.map");
    let run = common::topomap([
        "map",
        "-i",
        same.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ]);
    let warnings: Vec<&str> = run
        .stderr
        .lines()
        .filter(|l| l.contains("warning"))
        .collect();
    assert_eq!(warnings.len(), 1, "{}", run.stderr);
    assert!(
        warnings[0].contains("9 of 12 frames") && warnings[0].contains("same.csv"),
        "{}",
        warnings[0]
    );
    let run = common::topomap([
        "map",
        "-i",
        varied.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ]);
    assert!(!run.stderr.contains("warning"), "{}", run.stderr);
}

/// Frames of a class the model never saw are classified anyway, counted in one line, and left out of the
/// accuracy (which is over the classes the model knows).
#[test]
fn classify_scores_the_known_classes_and_counts_the_unknown_ones() {
    let dir = tempdir();
    let d = dir.path();
    let train = write(
        d,
        "train.csv",
        "x,y,place,f0,f1\n0,0,corridor,1,0\n1,0,corridor,0.9,0.1\n2,0,office,0,1\n3,0,office,0.1,0.9\n",
    );
    let test = write(
        d,
        "test.csv",
        "x,y,place,f0,f1\n0,0,corridor,1,0\n2,0,office,0,1\n4,0,kitchen,0.5,0.5\n5,0,kitchen,0.4,0.6\n",
    );
    let model = d.join("p.model");
    let s = |p: &Path| p.to_str().unwrap().to_string();
    topomap([
        "train-places",
        "-i",
        &s(&train),
        "--epochs",
        "300",
        "--lr",
        "0.05",
        "-o",
        &s(&model),
    ])
    .ok();
    let run = topomap(["classify", "-i", &s(&test), "--model", &s(&model)]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    assert_eq!(run.stdout.lines().count(), 1 + 4 + 1, "{}", run.stdout);
    assert!(
        run.stdout
            .trim_end()
            .ends_with("against `place` (2 frames)"),
        "{}",
        run.stdout
    );
    assert!(
        run.stderr.contains("2 of 4 frames") && run.stderr.contains("kitchen (2)"),
        "{}",
        run.stderr
    );
}
