//! End to end: `topomap eval places`, `eval places-over-time` and `eval rooms` through the real binary, on
//! small synthetic datasets written here whose answers are known, and on the COLD data when it is there.

mod common;

use std::path::Path;

use common::{cold_data, tempdir, topomap, write};
use serde_json::Value;

/// Quick MLP settings: two or three well separated classes need few Adam steps.
const MLP: [&str; 4] = ["--epochs", "60", "--lr", "0.05"];

/// A walk along x from `from` to `to` metres in 0.1 m steps; `place` and `room` by the x coordinate; the
/// features are the place's one-hot code, so places are perfectly separable.
fn walk(from: i32, to: i32) -> String {
    let mut text = String::from("frame,x,y,place,room,f0,f1,f2\n");
    for (k, i) in (from..=to).enumerate() {
        let x = f64::from(i) / 10.0;
        let (place, room, f) = match x {
            x if x < 3.0 => ("corridor", "CR", "1,0,0"),
            x if x < 6.0 => ("office", "1PO", "0,1,0"),
            _ => ("kitchen", "KT", "0,0,1"),
        };
        text += &format!("{k},{x},0,{place},{room},{f}\n");
    }
    text
}

/// A COLD-named folder: one area (`lab-paths1-2`) of three sequences. Path 1 walks 0–5.9 m (no kitchen), the
/// two path-2 sequences walk 0–8.9 m (every place). With γ = 0 a new node starts from its first frame's
/// features, and with λ = 0.95 nodes sit at 0, 1, 2, … m, each winning the frames up to the next, so node
/// boundaries fall on place boundaries (3 m, 6 m) and every node is pure. (At λ = 0.9 the inexact 0.1 m steps
/// would insert some nodes a step early: 6.9 − 6.0 = 0.9000000000000004 > 0.9.)
fn separable(dir: &Path, lab: &str) {
    write(dir, &format!("{lab}_seq1_cloudy1.csv"), &walk(0, 59));
    write(dir, &format!("{lab}_seq2_cloudy1.csv"), &walk(0, 89));
    write(dir, &format!("{lab}_seq2_cloudy2.csv"), &walk(0, 89));
}

fn json(args: &[&str]) -> Value {
    serde_json::from_str(&topomap(args).ok()).expect("--json prints JSON")
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn separable_places_are_all_right_for_nodes_and_images() {
    let dir = tempdir();
    separable(dir.path(), "lab");
    let mut args = vec![
        "eval",
        "places",
        "--data",
        s(dir.path()),
        "--runs",
        "2",
        "--gamma",
        "0",
        "--lambda",
        "0.95",
    ];
    args.extend(MLP);
    args.push("--json");
    let report = json(&args);
    assert_eq!(report["experiment"], "places");
    let settings = &report["settings"];
    assert_eq!(settings["runs"], 2);
    assert_eq!(settings["feature_dims"], 3);
    assert_eq!(settings["epochs"], 60);
    assert_eq!(settings["params"]["gamma"], 0.0);
    let area = &report["areas"]["lab-paths1-2"];
    assert_eq!(
        settings["sequences"]["lab-paths1-2"],
        serde_json::json!(["lab_seq1_cloudy1", "lab_seq2_cloudy1", "lab_seq2_cloudy2"])
    );
    assert_eq!(
        area["classes"],
        serde_json::json!(["corridor", "kitchen", "office"])
    );
    for acc in [
        &area["overall"],
        &area["categories"]["corridor"],
        &area["categories"]["kitchen"],
    ] {
        assert_eq!(
            acc["nodes"],
            serde_json::json!({"mean": 1.0, "std": 0.0}),
            "{acc}"
        );
        assert_eq!(
            acc["images"],
            serde_json::json!({"mean": 1.0, "std": 0.0}),
            "{acc}"
        );
    }
    // Nodes at 0, 1, …, 5 m on path 1 and at 0, …, 8 m on each path-2 walk: 6 + 9 + 9; frames 60 + 90 + 90.
    assert_eq!(area["overall"]["node_count"], 24);
    assert_eq!(area["overall"]["image_count"], 240);
    // The kitchen (x ≥ 6 m) is on the path-2 walks only: nodes at 6, 7, 8 m, twice.
    assert_eq!(area["categories"]["kitchen"]["node_count"], 6);

    // The table is the default output: every area and category, ours beside the paper's (— for an area the paper does not have).
    args.pop();
    let table = topomap(&args).ok();
    assert!(table.contains("## Place categories (Table III)"), "{table}");
    assert!(
        table.contains("| kitchen | 1.000(0.000) n=6 | 1.000(0.000) n=60 | — |"),
        "{table}"
    );
}

/// Frames at x (m) with their label; features are the label's one-hot code.
fn mixed() -> String {
    let frames = [
        (0.0, "a"),
        (0.1, "b"),
        (0.2, "b"),
        (1.0, "a"),
        (1.1, "a"),
        (1.2, "b"),
        (2.0, "a"),
        (2.1, "b"),
    ];
    let mut text = String::from("x,y,place,f0,f1\n");
    for (x, label) in frames {
        let f = if label == "a" { "1,0" } else { "0,1" };
        text += &format!("{x},0,{label},{f}\n");
    }
    text
}

#[test]
fn a_node_s_truth_is_the_majority_of_the_frames_it_won() {
    // λ = 0.9: nodes are inserted at x = 0, 1 and 2 and win the frames up to the next one.
    //   node 0 wins a, b, b → truth b;  c_0 = (1, 0) + 0.01 ((0, 1) − (1, 0)) = (0.99, 0.01) → predicted a: wrong;
    //   node 1 wins a, a, b → truth a;  c_1 ≈ (0.99, 0.01) → a: right;
    //   node 2 wins a, b    → a tie, to the class first in name order: a; c_2 ≈ (0.99, 0.01) → a: right.
    // (The second b at node 0 is habituated: ‖(0, 1) − (0, 1)‖² = 0 < τ = 1.) Three identical folds: nodes of
    // class a 6, all right; of class b 3, all wrong; overall 6/9. Every frame is classified right.
    let dir = tempdir();
    let files: Vec<String> = (1..=3)
        .map(|i| s(&write(dir.path(), &format!("m{i}.csv"), &mixed())).to_string())
        .collect();
    let spec = format!("hand={}", files.join(","));
    let mut args = vec![
        "eval",
        "places",
        "--sequences",
        &spec,
        "--runs",
        "1",
        "--gamma",
        "0",
        "--json",
    ];
    args.extend(MLP);
    let report = json(&args);
    let area = &report["areas"]["hand"];
    assert_eq!(area["categories"]["a"]["node_count"], 6);
    assert_eq!(area["categories"]["b"]["node_count"], 3);
    assert_eq!(area["categories"]["a"]["nodes"]["mean"], 1.0);
    assert_eq!(area["categories"]["b"]["nodes"]["mean"], 0.0);
    let overall = area["overall"]["nodes"]["mean"].as_f64().unwrap();
    assert!((overall - 6.0 / 9.0).abs() < 1e-12, "{overall}");
    assert_eq!(area["overall"]["images"]["mean"], 1.0);
    assert_eq!(report["settings"]["data"], Value::Null);
}

#[test]
fn same_seed_same_json() {
    let dir = tempdir();
    separable(dir.path(), "lab");
    // Default γ: new nodes mix in the previous node's view, so boundary nodes are hard and results vary by seed.
    let run = |seed: &str| {
        let mut args = vec![
            "eval",
            "places",
            "--data",
            s(dir.path()),
            "--runs",
            "3",
            "--seed",
            seed,
            "--json",
        ];
        args.extend(["--epochs", "20", "--lr", "0.01"]);
        topomap(&args).ok()
    };
    assert_eq!(run("7"), run("7"));
    let over_time = |seed: &str| {
        let args = [
            "eval",
            "places-over-time",
            "--data",
            s(dir.path()),
            "--runs",
            "3",
            "--seed",
            seed,
            "--json",
            "--epochs",
            "20",
            "--lr",
            "0.01",
        ];
        topomap(args).ok()
    };
    assert_eq!(over_time("7"), over_time("7"));
}

#[test]
fn places_over_time_on_separable_data_stays_right_and_draws_fig_4() {
    let dir = tempdir();
    separable(dir.path(), "lab");
    let plot = dir.path().join("fig4.svg");
    let mut args = vec![
        "eval",
        "places-over-time",
        "--data",
        s(dir.path()),
        "--runs",
        "3",
        "--gamma",
        "0",
        "--lambda",
        "0.95",
        "--plot",
        s(&plot),
    ];
    args.extend(MLP);
    args.push("--json");
    let report = json(&args);
    assert_eq!(report["experiment"], "places-over-time");
    assert_eq!(report["plot"], s(&plot));
    let area = &report["areas"]["lab-paths1-2"];
    // Path 1 misses the kitchen, so only the two path-2 walks train.
    let curves = area["curves"].as_array().unwrap();
    let trained: Vec<&str> = curves
        .iter()
        .map(|c| c["training"].as_str().unwrap())
        .collect();
    assert_eq!(trained, ["lab_seq2_cloudy1", "lab_seq2_cloudy2"]);
    for curve in curves {
        let accuracy = curve["accuracy"].as_array().unwrap();
        assert_eq!(accuracy.len(), 2, "two other sequences are fed");
        for a in accuracy {
            assert_eq!(a, &serde_json::json!({"mean": 1.0, "std": 0.0}));
        }
        // Whatever the order, the map ends with the 9 nodes at 0…8 m (path 1's 6 lie on the same spots).
        assert_eq!(curve["nodes"][1]["mean"], 9.0);
    }
    let svg = std::fs::read_to_string(&plot).unwrap();
    assert!(
        svg.starts_with("<svg") && svg.contains("lab_seq2_cloudy1"),
        "{}",
        &svg[..200.min(svg.len())]
    );

    let png = dir.path().join("fig4.png");
    args.pop();
    let at = args.iter().position(|a| *a == "--plot").unwrap() + 1;
    args[at] = s(&png);
    let table = topomap(&args).ok();
    assert!(table.contains(&format!("]({})", s(&png))), "{table}");
    assert!(
        table.contains("| lab_seq2_cloudy2 | 1.000(0.000) ("),
        "{table}"
    );
    assert_eq!(&std::fs::read(&png).unwrap()[1..4], b"PNG");
}

#[test]
fn rooms_uses_path_2_only_and_prints_the_paper_beside_ours() {
    let dir = tempdir();
    separable(dir.path(), "freiburg");
    let mut args = vec![
        "eval",
        "rooms",
        "--data",
        s(dir.path()),
        "--runs",
        "1",
        "--gamma",
        "0",
        "--lambda",
        "0.95",
    ];
    args.extend(MLP);
    args.push("--json");
    let report = json(&args);
    assert_eq!(report["experiment"], "rooms");
    assert_eq!(report["settings"]["label"], "room");
    assert_eq!(
        report["settings"]["sequences"],
        serde_json::json!({"freiburg-path2": ["freiburg_seq2_cloudy1", "freiburg_seq2_cloudy2"]})
    );
    let area = &report["areas"]["freiburg-path2"];
    assert_eq!(area["classes"], serde_json::json!(["1PO", "CR", "KT"]));
    assert_eq!(area["overall"]["nodes"]["mean"], 1.0);
    assert_eq!(report["paper"]["freiburg-path2"]["pm"], 0.957);
    args.pop();
    let table = topomap(&args).ok();
    assert!(
        table.contains(
            "| freiburg-path2 | 3 | 1.000(0.000) | 1.000(0.000) | 0.957 | 0.823 | 0.952 |"
        ),
        "{table}"
    );
}

#[test]
fn bad_input_exits_2_with_one_line() {
    let dir = tempdir();
    separable(dir.path(), "lab");
    let data = s(dir.path());
    let lone = write(dir.path(), "lone.csv", &walk(0, 9));
    let lone_spec = format!("solo={}", s(&lone));
    let absent = dir.path().join("absent");
    let cases: Vec<(Vec<&str>, Vec<&str>)> = vec![
        (
            vec!["eval", "places", "--data", data, "--runs", "0"],
            vec!["--runs"],
        ),
        (
            vec!["eval", "places", "--data", data, "--epochs", "0"],
            vec!["--epochs"],
        ),
        (
            vec!["eval", "places", "--data", data, "--label", "label"],
            vec!["lab_seq1_cloudy1.csv", "`label`"],
        ),
        (
            vec!["eval", "places", "--sequences", &lone_spec],
            vec!["area `solo`", "at least 2"],
        ),
        (
            vec!["eval", "places", "--sequences", "solo"],
            vec!["--sequences", "AREA=FILE"],
        ),
        (
            vec!["eval", "places", "--data", data, "--alpha", "2"],
            vec!["alpha"],
        ),
        (
            vec!["eval", "rooms", "--data", s(&absent)],
            vec!["absent", "cannot list"],
        ),
        (
            vec![
                "eval",
                "places-over-time",
                "--data",
                data,
                "--plot",
                "fig.gif",
            ],
            vec!["fig.gif", ".svg"],
        ),
    ];
    for (args, expected) in cases {
        topomap(&args).bad_input(&expected);
    }
    // No sequence with every class: places-over-time has nothing to train on.
    let partial = tempdir();
    write(partial.path(), "x_seq1_a1.csv", &walk(0, 29));
    write(partial.path(), "x_seq2_a1.csv", &walk(30, 59));
    topomap(["eval", "places-over-time", "--data", s(partial.path())]).bad_input(&[
        "area `x-paths1-2`",
        "no sequence holds all its 2 `place` classes",
    ]);
}

#[test]
fn cold_rooms_sanity() {
    let Some(cold) = cold_data() else { return };
    // COLD's room counts on path 2 (Freiburg 9, Saarbrücken 8), and a classifier that beats always
    // answering the most frequent room (the corridor: 0.44 and 0.37 of the nodes, 0.43 and 0.36 of the frames)
    // even with few epochs; a release build measured 0.55/0.48 (nodes) and 0.49/0.46 (frames) here.
    let report = json(&[
        "eval",
        "rooms",
        "--data",
        s(&cold),
        "--runs",
        "1",
        "--epochs",
        "40",
        "--lr",
        "0.03",
        "--json",
    ]);
    let areas = &report["areas"];
    let rooms = |area: &str| areas[area]["classes"].as_array().unwrap().len();
    assert_eq!(
        (rooms("freiburg-path2"), rooms("saarbrucken-path2")),
        (9, 8)
    );
    for area in ["freiburg-path2", "saarbrucken-path2"] {
        let a = &areas[area];
        let share = |count: &str| {
            let most = a["categories"]
                .as_object()
                .unwrap()
                .values()
                .map(|c| c[count].as_u64().unwrap())
                .max()
                .unwrap();
            most as f64 / a["overall"][count].as_u64().unwrap() as f64
        };
        let nodes = a["overall"]["nodes"]["mean"].as_f64().unwrap();
        let images = a["overall"]["images"]["mean"].as_f64().unwrap();
        assert!(nodes > share("node_count") + 0.03, "{area}: nodes {nodes}");
        assert!(
            images > share("image_count") + 0.03,
            "{area}: images {images}"
        );
    }
}
