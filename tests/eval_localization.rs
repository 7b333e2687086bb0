//! End to end: `topomap eval localization`, `eval tune`, `eval objects` and `eval render` through the real binary,
//! on small datasets written by the tests where the answer is known.

mod common;

use std::path::{Path, PathBuf};

use common::{cold_data, tempdir, topomap, write};
use serde_json::Value;

fn s(p: &Path) -> String {
    p.to_str().unwrap().to_string()
}

/// Three sequences of one area (`lab_seq1_*`, `lab_seq2_*`): three places 3 m apart, each with its own view
/// in every sequence, so that every frame localizes to its own place.
fn separable_area(dir: &Path) -> PathBuf {
    let data = dir.join("data");
    std::fs::create_dir(&data).unwrap();
    for (name, jitter) in [
        ("lab_seq1_a1", 0.0),
        ("lab_seq2_a1", 0.05),
        ("lab_seq2_b1", 0.1),
    ] {
        let mut text = String::from("x,y,f0,f1,f2\n");
        for k in 0..30 {
            let place = k / 10;
            let view = ["1,0,0", "0,1,0", "0,0,1"][place];
            let x = 3.0 * place as f64 + 0.02 * (k % 10) as f64 + jitter;
            text.push_str(&format!("{x},0,{view}\n"));
        }
        write(&data, &format!("{name}.csv"), &text);
    }
    data
}

/// Two areas of three sequences each, with features that only loosely follow the place: accuracies between
/// 0 and 1 that depend on the random orders and replicated frames.
fn noisy_areas(dir: &Path) -> PathBuf {
    let data = dir.join("noisy");
    std::fs::create_dir(&data).unwrap();
    let mut state = 12345u64;
    let mut next = move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 40) as f64 / (1u64 << 24) as f64
    };
    for lab in ["one", "two"] {
        for seq in ["seq1_c1", "seq2_c1", "seq2_c2"] {
            let mut text = String::from("x,y,f0,f1,f2,f3\n");
            for k in 0..60 {
                let x = 0.15 * k as f64 + 0.1 * next();
                let place = (x / 1.5) as usize;
                let f: Vec<String> = (0..4)
                    .map(|i| {
                        let base = if i == place % 4 { 1.0 } else { 0.0 };
                        format!("{:.4}", base + 0.6 * next())
                    })
                    .collect();
                text.push_str(&format!("{x:.4},{:.4},{}\n", 0.1 * next(), f.join(",")));
            }
            write(&data, &format!("{lab}_{seq}.csv"), &text);
        }
    }
    data
}

fn json(out: &str) -> Value {
    serde_json::from_str(out).unwrap_or_else(|e| panic!("{e}: {out}"))
}

#[test]
fn localization_is_perfect_when_every_place_has_its_own_view() {
    let dir = tempdir();
    let data = separable_area(dir.path());
    let out = topomap([
        "eval",
        "localization",
        "--data",
        &s(&data),
        "--runs",
        "2",
        "--ir",
        "0,5",
        "--json",
    ])
    .ok();
    let r = json(&out);
    assert_eq!(r["experiment"], "localization");
    assert_eq!(r["settings"]["runs"], 2);
    assert_eq!(r["settings"]["feature_dims"], 3);
    assert_eq!(
        r["settings"]["sequences"]["lab-paths1-2"]
            .as_array()
            .unwrap()
            .len(),
        3
    );
    let rows = r["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 4, "PM and PM−VH at IR 0 and 5");
    for row in rows {
        assert_eq!(row["top1"], 1.0, "{row}");
        assert_eq!(row["topk"], 1.0, "{row}");
        assert_eq!(row["frames"], 90, "every frame of the three folds");
    }
    let table = topomap(["eval", "localization", "--data", &s(&data), "--runs", "2"]).ok();
    assert!(
        table.contains("IR = 0") && table.contains("PM-VH"),
        "{table}"
    );
}

#[test]
fn localization_and_tune_give_the_same_json_for_the_same_seed() {
    let dir = tempdir();
    let data = noisy_areas(dir.path());
    let loc = |seed: &str| {
        topomap([
            "eval",
            "localization",
            "--data",
            &s(&data),
            "--runs",
            "3",
            "--ir",
            "0,20",
            "--seed",
            seed,
            "--json",
        ])
        .ok()
    };
    let a = loc("4");
    assert_eq!(a, loc("4"));
    let r = json(&a);
    let rows = r["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 2 * 2 * 2, "2 areas × 2 methods × 2 IR");
    let top1: Vec<f64> = rows.iter().map(|r| r["top1"].as_f64().unwrap()).collect();
    assert!(top1.iter().all(|&t| (0.0..=1.0).contains(&t)), "{top1:?}");
    assert!(
        top1.iter().any(|&t| t < 1.0),
        "the noisy data is not perfectly localized: {top1:?}"
    );

    let tune = |seed: &str| {
        topomap([
            "eval",
            "tune",
            "--data",
            &s(&data),
            "--samples",
            "4",
            "--tau",
            "0.01:1",
            "--seed",
            seed,
            "--json",
        ])
        .ok()
    };
    let t = tune("1");
    assert_eq!(t, tune("1"));
    let r = json(&t);
    assert_eq!(r["experiment"], "tune");
    let samples = r["samples"].as_array().unwrap();
    assert_eq!(samples.len(), 4);
    let best = samples
        .iter()
        .map(|s| s["score"].as_f64().unwrap())
        .fold(f64::MIN, f64::max);
    assert_eq!(r["best"]["score"].as_f64().unwrap(), best);
    for s in samples {
        let tau = s["tau"].as_f64().unwrap();
        assert!((0.01..=1.0).contains(&tau), "τ {tau} within --tau 0.01:1");
    }
    assert_ne!(t, tune("2"), "another seed samples other parameters");
}

#[test]
fn render_turns_reports_into_markdown_and_names_what_is_wrong() {
    let dir = tempdir();
    let data = separable_area(dir.path());
    let loc = dir.path().join("localization.json");
    let topo = dir.path().join("topology.json");
    let out = topomap([
        "eval",
        "localization",
        "--data",
        &s(&data),
        "--runs",
        "1",
        "--json",
    ])
    .ok();
    std::fs::write(&loc, out).unwrap();
    let out = topomap([
        "eval",
        "topology",
        "--data",
        &s(&data),
        "--runs",
        "2",
        "--json",
    ])
    .ok();
    assert_eq!(json(&out)["experiment"], "topology");
    std::fs::write(&topo, out).unwrap();
    let md_file = dir.path().join("out.md");
    topomap(["eval", "render", &s(&topo), &s(&loc), "-o", &s(&md_file)]).ok();
    let md = std::fs::read_to_string(&md_file).unwrap();
    let topo_at = md.find("## Topology").expect("topology section");
    let loc_at = md.find("## Localization").expect("localization section");
    assert!(topo_at < loc_at, "sections in the order given");
    assert!(
        md.contains("| lab-paths1-2 | PM | 1.000(0.000) / 1.000(0.000) |"),
        "{md}"
    );
    assert_eq!(md, topomap(["eval", "render", &s(&topo), &s(&loc)]).ok());

    let other = write(
        dir.path(),
        "other.json",
        r#"{"experiment": "dreams", "settings": {}}"#,
    );
    topomap(["eval", "render", &s(&other)]).bad_input(&["other.json", "dreams", "localization"]);
    let broken = write(dir.path(), "broken.json", "{\n  \"experiment\": \n");
    topomap(["eval", "render", &s(&broken)]).bad_input(&["broken.json:", "not JSON"]);
    let partial = write(
        dir.path(),
        "partial.json",
        r#"{"experiment": "localization", "settings": {"top": 5}}"#,
    );
    topomap(["eval", "render", &s(&partial)]).bad_input(&["partial.json", "`rows`"]);
}

#[test]
fn bad_input_exits_2_with_one_line_naming_the_problem() {
    let dir = tempdir();
    let data = separable_area(dir.path());
    let d = s(&data);
    topomap(["eval", "localization", "--data", &d, "--no-habituation"])
        .bad_input(&["--no-habituation"]);
    topomap(["eval", "localization", "--data", &d, "--runs", "0"]).bad_input(&["--runs"]);
    topomap(["eval", "localization", "--data", &d, "--replicated", "1.5"])
        .bad_input(&["--replicated"]);
    topomap([
        "eval",
        "localization",
        "--data",
        &s(&dir.path().join("absent")),
    ])
    .bad_input(&["absent"]);
    topomap(["eval", "tune", "--data", &d, "--tau", "0:1"]).bad_input(&["--tau", "log scale"]);
    topomap(["eval", "tune", "--data", &d, "--gamma", "0.5:1.5"]).bad_input(&["--gamma", "1.5"]);
    topomap(["eval", "tune", "--data", &d, "--samples", "0"]).bad_input(&["--samples"]);

    let lonely = dir.path().join("lonely");
    std::fs::create_dir(&lonely).unwrap();
    write(&lonely, "lab_seq1_a1.csv", "x,y,f\n0,0,1\n");
    topomap(["eval", "localization", "--data", &s(&lonely)])
        .bad_input(&["lab-paths1-2", "two sequences"]);
    write(&lonely, "lab_seq2_a1.csv", "x,y,f\n0,0,1\n1,zz,1\n");
    topomap(["eval", "localization", "--data", &s(&lonely)])
        .bad_input(&["lab_seq2_a1.csv:3", "`zz`"]);
}

/// Three places, each seen as a view that GoogLeNet's classification layer (random weights) reads as one of
/// the paper's classes by a wide margin: every image's TOP-1 class is among the TOP-5 of the node that took
/// it, and without persistence the nodes' 13-class vectors equal their images'.
#[test]
fn objects_are_read_back_from_the_nodes() {
    let dir = tempdir();
    let weights = dir.path().join("random.safetensors");
    topomap(["weights", "random", "--seed", "3", "-o", &s(&weights)]).ok();
    let bytes = std::fs::read(&weights).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let floats = |name: &str| -> Vec<f32> {
        let t = st.tensor(name).unwrap();
        assert_eq!(t.dtype(), safetensors::Dtype::F32, "{name}");
        t.data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
            .collect()
    };
    let (w, b) = (floats("fc.weight"), floats("fc.bias"));
    let (classes, dims) = (1000, 1024);
    assert_eq!((w.len(), b.len()), (classes * dims, classes));
    // washbasin, soap dispenser, toilet seat: three of the paper's 13 classes.
    let places = [896usize, 804, 861];
    let views: Vec<Vec<f32>> = places
        .iter()
        .map(|&k| {
            let row = &w[k * dims..(k + 1) * dims];
            let norm2: f32 = row.iter().map(|x| x * x).sum();
            row.iter().map(|x| 50.0 * x / norm2).collect()
        })
        .collect();
    // The premise, checked: each view's logit of its class beats every other by at least 10.
    for (view, &k) in views.iter().zip(&places) {
        let z: Vec<f32> = (0..classes)
            .map(|c| {
                w[c * dims..(c + 1) * dims]
                    .iter()
                    .zip(view)
                    .map(|(a, x)| a * x)
                    .sum::<f32>()
                    + b[c]
            })
            .collect();
        let runner_up = (0..classes)
            .filter(|&c| c != k)
            .map(|c| z[c])
            .fold(f32::MIN, f32::max);
        assert!(
            z[k] > runner_up + 10.0,
            "class {k}: {} vs {runner_up}",
            z[k]
        );
    }
    let data = dir.path().join("features");
    std::fs::create_dir(&data).unwrap();
    let header: Vec<String> = (0..dims).map(|i| format!("f{i}")).collect();
    let mut text = format!("x,y,{}\n", header.join(","));
    for k in 0..15 {
        let place = k / 5;
        let cells: Vec<String> = views[place].iter().map(|v| v.to_string()).collect();
        text.push_str(&format!(
            "{},0,{}\n",
            3.0 * place as f64 + 0.01 * k as f64,
            cells.join(",")
        ));
    }
    write(&data, "walk_seq1_a1.csv", &text);

    let run = || {
        topomap([
            "eval",
            "objects",
            "--data",
            &s(&data),
            "--weights",
            &s(&weights),
            "--json",
        ])
        .ok()
    };
    let out = run();
    assert_eq!(out, run(), "no random choice: the same numbers every time");
    let r = json(&out);
    assert_eq!(r["experiment"], "objects");
    let variants = r["variants"].as_array().unwrap();
    assert_eq!(variants.len(), 2);
    for v in variants {
        assert_eq!(v["accuracy"], 1.0, "{v}");
        assert_eq!(v["nodes"], 3, "{v}");
    }
    let (pm, vp) = (&variants[0], &variants[1]);
    assert_eq!(
        (pm["variant"].as_str(), vp["variant"].as_str()),
        (Some("PM"), Some("PM-VP"))
    );
    assert!(vp["err_mean"].as_f64().unwrap() < 1e-6, "{vp}");
    assert!(
        pm["err_mean"].as_f64().unwrap() > 1e-3,
        "persistence mixes the views: {pm}"
    );

    let report = write(dir.path(), "objects.json", &out);
    let md = topomap(["eval", "render", &s(&report)]).ok();
    assert!(
        md.contains("## Objects") && md.contains("| PM−VP | 1.0000 |"),
        "{md}"
    );

    let no_weights = topomap([
        "eval",
        "objects",
        "--data",
        &s(&data),
        "--weights",
        &s(&dir.path().join("nope")),
    ]);
    no_weights.bad_input(&["nope"]);
}

/// The COLD tables here carry 18-d object scores, not GoogLeNet features: `eval objects` says so.
#[test]
fn objects_refuse_features_that_are_not_googlenets() {
    let Some(cold) = cold_data() else { return };
    topomap([
        "eval",
        "objects",
        "--data",
        &s(&cold),
        "--weights",
        "/nonexistent",
    ])
    .bad_input(&["freiburg_seq1_cloudy1.csv", "18-d features", "1024-d"]);
}
