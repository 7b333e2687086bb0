//! `topomap export` in the formats graph tools read: networkx (Python, the `.ci/venv` that `.ci/run` makes)
//! reads the GraphML and node-link files and finds the map's nodes, edges and facts; CSV with its edges file.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::{tempdir, topomap, workspace, write};
use serde_json::{json, Value};

fn s(p: &Path) -> String {
    p.to_str().unwrap().to_string()
}

/// A walk along x and back with a loop: four nodes, labelled by where they stand.
const WALK: &str = "frame,x,y,place,f0,f1\n\
0,0.0,0,corridor,1,0\n1,0.1,0,corridor,1,0.5\n2,1.0,0,corridor,0,1\n3,1.2,0,office,0.2,1\n\
4,2.0,0,office,0,0\n5,2.1,0.9,office,0.5,0.5\n6,1.0,0.8,corridor,1,1\n7,0.1,0.1,corridor,1,0\n";

/// A Python with networkx: `TOPOMAP_PYTHON`, else `.ci/venv/bin/python`, else `python3`; `None` (with a notice)
/// when none of them imports networkx.
fn python_with_networkx() -> Option<PathBuf> {
    let candidates = [
        std::env::var_os("TOPOMAP_PYTHON").map(PathBuf::from),
        Some(workspace().join(".ci/venv/bin/python")),
        Some(PathBuf::from("python3")),
    ];
    let found = candidates.into_iter().flatten().find(|py| {
        Command::new(py)
            .args(["-c", "import networkx"])
            .output()
            .is_ok_and(|o| o.status.success())
    });
    if found.is_none() {
        eprintln!("skipped the networkx checks: no Python with networkx (.ci/run makes .ci/venv)");
    }
    found
}

struct Walk {
    _dir: tempfile::TempDir,
    dir: PathBuf,
    map: PathBuf,
    walk: PathBuf,
    model: PathBuf,
}

fn walk() -> Walk {
    let tmp = tempdir();
    let dir = tmp.path().to_path_buf();
    let walk = write(&dir, "walk.csv", WALK);
    let map = dir.join("walk.map");
    topomap(["map", "-q", "-i", &s(&walk), "-o", &s(&map)]).ok();
    let model = dir.join("places.model");
    topomap([
        "train-places",
        "-q",
        "-i",
        &s(&walk),
        "--epochs",
        "50",
        "-o",
        &s(&model),
    ])
    .ok();
    Walk {
        _dir: tmp,
        dir,
        map,
        walk,
        model,
    }
}

fn export(w: &Walk, format: &str) -> String {
    topomap([
        "export",
        "--map",
        &s(&w.map),
        "--format",
        format,
        "-i",
        &s(&w.walk),
        "--model",
        &s(&w.model),
    ])
    .ok()
}

#[test]
fn networkx_reads_the_same_graph_from_graphml_and_node_link() {
    let w = walk();
    let reference: Value = serde_json::from_str(&export(&w, "json")).unwrap();
    let nodes = reference["nodes"].as_array().unwrap();
    assert_eq!(nodes.len(), 4, "{reference}");
    // Every frame is won by one node; its label is the majority of its frames'.
    assert_eq!(
        nodes
            .iter()
            .map(|n| n["frames"].as_u64().unwrap())
            .sum::<u64>(),
        8
    );
    assert_eq!(nodes[0]["label"], "corridor");
    assert!(nodes
        .iter()
        .all(|n| n["place"].is_string() && n["place_probability"].is_number()));

    let graphml = write(&w.dir, "walk.graphml", &export(&w, "graphml"));
    let node_link = write(&w.dir, "walk.json", &export(&w, "node-link"));
    let Some(python) = python_with_networkx() else {
        return;
    };
    let out = Command::new(python)
        .arg(workspace().join("tests/graph_tools.py"))
        .args([&graphml, &node_link])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let read: Value = serde_json::from_slice(&out.stdout).unwrap();
    let edges: Vec<Value> = reference["edges"].as_array().unwrap().clone();
    for format in ["graphml", "node_link"] {
        let g = &read[format];
        assert_eq!(g["directed"], false, "{format}");
        assert_eq!(
            g["nodes"],
            json!((0..nodes.len()).collect::<Vec<_>>()),
            "{format}"
        );
        assert_eq!(g["edges"], Value::Array(edges.clone()), "{format}");
        for (j, n) in nodes.iter().enumerate() {
            let a = &g["attributes"][j.to_string()];
            assert_eq!(a["x"], n["position"][0], "{format} node {j}");
            assert_eq!(a["y"], n["position"][1], "{format} node {j}");
            for key in ["frames", "label", "place"] {
                assert_eq!(a[key], n[key], "{format} node {j} {key}");
            }
            let p = a["place_probability"].as_f64().unwrap();
            assert!(
                (p - n["place_probability"].as_f64().unwrap()).abs() < 1e-6,
                "{format} node {j}"
            );
        }
        let (a, b) = (&nodes[0]["position"], &nodes[1]["position"]);
        let length = (a[0].as_f64().unwrap() - b[0].as_f64().unwrap())
            .hypot(a[1].as_f64().unwrap() - b[1].as_f64().unwrap());
        assert!(
            (g["lengths"]["0-1"].as_f64().unwrap() - length).abs() < 1e-12,
            "{format}: {}",
            g["lengths"]
        );
    }
}

#[test]
fn csv_writes_nodes_to_stdout_and_edges_to_a_file() {
    let w = walk();
    let edges = w.dir.join("edges.csv");
    let csv = topomap([
        "export",
        "--map",
        &s(&w.map),
        "--format",
        "csv",
        "-i",
        &s(&w.walk),
        "--edges",
        &s(&edges),
    ])
    .ok();
    assert!(
        csv.starts_with("node,x,y,frames,label,c_f0,c_f1,delta_f0,delta_f1\n0,0,0,"),
        "{csv}"
    );
    assert_eq!(csv.lines().count(), 5);
    let edge_rows = std::fs::read_to_string(&edges).unwrap();
    let reference: Value =
        serde_json::from_str(&topomap(["export", "--map", &s(&w.map)]).ok()).unwrap();
    let pairs: Vec<String> = reference["edges"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| format!("{},{},", e[0], e[1]))
        .collect();
    let mut lines = edge_rows.lines();
    assert_eq!(lines.next(), Some("source,target,length"));
    for (line, pair) in lines.zip(&pairs) {
        assert!(line.starts_with(pair.as_str()), "{line} for {pair}");
    }
    assert_eq!(edge_rows.lines().count(), pairs.len() + 1);

    // Bad input: an edges file with another format, an edges file that is an input, a missing label column.
    topomap([
        "export",
        "--map",
        &s(&w.map),
        "--format",
        "json",
        "--edges",
        &s(&edges),
    ])
    .bad_input(&["--edges", "--format csv"]);
    topomap([
        "export",
        "--map",
        &s(&w.map),
        "--format",
        "csv",
        "--edges",
        &s(&w.map),
    ])
    .bad_input(&["--edges"]);
    topomap([
        "export",
        "--map",
        &s(&w.map),
        "-i",
        &s(&w.walk),
        "--label",
        "room",
    ])
    .bad_input(&["walk.csv", "no `room` labels"]);
}

/// Labels from files that other programs would run or choke on: CSV cells a spreadsheet reads as formulas get
/// a leading `'` (numbers, negative ones too, stay numbers), and a character XML 1.0 forbids (U+0001) leaves the
/// GraphML and the SVG of `topomap plot` well-formed, as a real XML parser (Python's xml.etree) reads them.
#[test]
fn hostile_labels_stay_text_in_csv_and_well_formed_in_graphml_and_svg() {
    let dir = tempdir();
    let d = dir.path();
    let labels = [
        "=cmd|' /C calc'!A0",
        "+SUM(1+1)",
        "-2+3+cmd",
        "@SUM(1+1)",
        "bad\u{1}label",
    ];
    let mut table = String::from("x,y,place,f0\n");
    for (k, label) in labels.iter().enumerate() {
        table.push_str(&format!("{}.0,-{k}.5,\"{label}\",-1\n", 2 * k));
    }
    let walk = write(d, "hostile.csv", &table);
    let map = d.join("hostile.map");
    topomap(["map", "-q", "-i", &s(&walk), "-o", &s(&map)]).ok();
    let export = |format: &str| {
        topomap([
            "export",
            "--map",
            &s(&map),
            "--format",
            format,
            "-i",
            &s(&walk),
        ])
        .ok()
    };

    let csv = export("csv");
    let mut reader = csv::Reader::from_reader(csv.as_bytes());
    assert_eq!(
        reader.headers().unwrap().iter().collect::<Vec<_>>(),
        ["node", "x", "y", "frames", "label", "c_f0", "delta_f0"]
    );
    let rows: Vec<csv::StringRecord> = reader.records().map(Result::unwrap).collect();
    let cells = |column: usize| {
        rows.iter()
            .map(|r| r[column].to_string())
            .collect::<Vec<_>>()
    };
    assert_eq!(
        cells(4),
        [
            "'=cmd|' /C calc'!A0",
            "'+SUM(1+1)",
            "'-2+3+cmd",
            "'@SUM(1+1)",
            "bad\u{1}label"
        ]
    );
    assert_eq!(cells(2), ["-0.5", "-1.5", "-2.5", "-3.5", "-4.5"]);
    assert_eq!(cells(5), ["-1"; 5]);

    let graphml = write(d, "hostile.graphml", &export("graphml"));
    let svg = d.join("hostile.svg");
    topomap([
        "plot",
        "--map",
        &s(&map),
        "-i",
        &s(&walk),
        "--color-by",
        "label",
        "-o",
        &s(&svg),
    ])
    .ok();
    let script = r#"
import sys, xml.etree.ElementTree as ET
ns = {"g": "http://graphml.graphdrawing.org/xmlns"}
labels = [e.text for e in ET.parse(sys.argv[1]).getroot().iterfind(".//g:data[@key='label']", ns)]
texts = ["".join(e.itertext()) for e in ET.parse(sys.argv[2]).getroot().iter() if e.tag.endswith("text")]
print(labels[4])
print("\ufffd" in "".join(texts) and "bad" in "".join(texts))
"#;
    let out = Command::new("python3")
        .args(["-c", script, &s(&graphml), &s(&svg)])
        .output();
    let Ok(out) = out else {
        eprintln!("skipped the XML parser checks: no python3");
        return;
    };
    assert!(
        out.status.success(),
        "not well-formed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        String::from_utf8(out.stdout).unwrap(),
        "bad\u{fffd}label\nTrue\n"
    );
}
