//! `topomap view` in a real browser: headless Chromium over the DevTools protocol (tests/common/browser.rs),
//! the network off. The page of a small demo-world map shows every node and edge, answers a click with the
//! node's facts and thumbnails, highlights the nodes `topomap find` ranks for a class, shows a localized
//! frame's top nodes as `topomap localize` lists them, and logs no error; a COLD map's page stays small.

mod common;

use std::path::{Path, PathBuf};

use common::browser::Browser;
use common::{cold_data, tempdir, topomap};
use serde_json::Value;

fn s(p: &Path) -> String {
    p.to_str().unwrap().to_string()
}

fn json(out: &str) -> Value {
    serde_json::from_str(out).unwrap_or_else(|e| panic!("{e}: {out}"))
}

/// The runs of the demo world, in the order `topomap demo` maps them: two mapped, one held out.
const RUNS: [&str; 3] = ["demo_seq2_cloudy1", "demo_seq2_night1", "demo_seq1_cloudy2"];

/// A small demo world with features, a map of its first two runs and a place model trained on the first.
struct World {
    _dir: tempfile::TempDir,
    dir: PathBuf,
    weights: PathBuf,
    map: PathBuf,
    model: PathBuf,
}

impl World {
    fn new() -> World {
        let tmp = tempdir();
        let dir = tmp.path().to_path_buf();
        let world = dir.join("world");
        topomap([
            "demo",
            "-q",
            "--write-world",
            &s(&world),
            "--world-only",
            "--frames",
            "150",
            "--seed",
            "5",
        ])
        .ok();
        let weights = dir.join("w.safetensors");
        topomap(["weights", "random", "--seed", "1", "-o", &s(&weights)]).ok();
        for run in RUNS {
            let (input, output) = (world.join(run), dir.join(format!("{run}.safetensors")));
            topomap([
                "extract",
                "-q",
                "-i",
                &s(&input),
                "--weights",
                &s(&weights),
                "-o",
                &s(&output),
            ])
            .ok();
        }
        let feats = |i: usize| s(&dir.join(format!("{}.safetensors", RUNS[i])));
        let map = dir.join("demo.map");
        topomap([
            "map",
            "-q",
            "-i",
            &feats(0),
            "-i",
            &feats(1),
            "-o",
            &s(&map),
        ])
        .ok();
        let model = dir.join("places.model");
        topomap([
            "train-places",
            "-q",
            "-i",
            &feats(0),
            "--epochs",
            "300",
            "-o",
            &s(&model),
        ])
        .ok();
        World {
            _dir: tmp,
            dir,
            weights,
            map,
            model,
        }
    }

    fn run(&self, i: usize) -> String {
        s(&self.dir.join("world").join(RUNS[i]))
    }

    fn features(&self, i: usize) -> String {
        s(&self.dir.join(format!("{}.safetensors", RUNS[i])))
    }

    /// `topomap view` of the map with both mapped runs (images, for thumbnails), the model, the weights and
    /// the held-out run to localize.
    fn view(&self, page: &Path) {
        topomap([
            "view",
            "-q",
            "--map",
            &s(&self.map),
            "-i",
            &self.run(0),
            "-i",
            &self.run(1),
            "--model",
            &s(&self.model),
            "--weights",
            &s(&self.weights),
            "--localize",
            &self.features(2),
            "-o",
            &s(page),
        ])
        .ok();
    }
}

/// Where to keep a screenshot: `TOPOMAP_SCREENSHOTS` if set (to look at it), else beside the page.
fn keep_screenshot(png: &[u8], name: &str, fallback: &Path) -> PathBuf {
    let dir = std::env::var_os("TOPOMAP_SCREENSHOTS")
        .map_or_else(|| fallback.to_path_buf(), PathBuf::from);
    let path = dir.join(name);
    std::fs::write(&path, png).unwrap();
    path
}

fn assert_offline_and_clean(page: &common::browser::Page) {
    let errors = page.errors();
    assert!(errors.is_empty(), "console errors: {errors:#?}");
    for url in page.requests() {
        assert!(
            url.starts_with("file://") || url.starts_with("data:"),
            "a request outside: {url}"
        );
    }
}

#[test]
fn the_viewer_shows_nodes_facts_search_and_localization_in_a_real_browser() {
    let w = World::new();
    let page_path = w.dir.join("map.html");
    w.view(&page_path);
    let again = w.dir.join("again.html");
    w.view(&again);
    assert!(
        std::fs::read(&page_path).unwrap() == std::fs::read(&again).unwrap(),
        "the same inputs give the same page"
    );
    let html = std::fs::read_to_string(&page_path).unwrap();
    assert!(!html.contains(&s(&w.dir)), "the page names a machine path");

    let export = json(
        &topomap([
            "export",
            "--map",
            &s(&w.map),
            "-i",
            &w.run(0),
            "-i",
            &w.run(1),
        ])
        .ok(),
    );
    let nodes = export["nodes"].as_array().unwrap();
    let edges = export["edges"].as_array().unwrap();
    assert!(nodes.len() >= 10, "{} nodes", nodes.len());
    let classified = json(
        &topomap([
            "classify",
            "--map",
            &s(&w.map),
            "--model",
            &s(&w.model),
            "--json",
        ])
        .ok(),
    );
    let found = json(
        &topomap([
            "find",
            "--map",
            &s(&w.map),
            "--weights",
            &s(&w.weights),
            "--class",
            "photocopier",
            "--top",
            "10",
            "--json",
        ])
        .ok(),
    );
    let localized = json(
        &topomap([
            "localize",
            "--map",
            &s(&w.map),
            "-i",
            &w.features(2),
            "--top",
            "5",
            "--json",
        ])
        .ok(),
    );

    let Some(mut browser) = Browser::launch() else {
        return;
    };
    let mut page = browser.page(1400, 900);
    page.open(&page_path);
    let ready = page.wait_for("document.body.getAttribute('data-ready')");
    eprintln!(
        "demo-world page ({} nodes, {} KB): interactive {ready} ms after navigation",
        nodes.len(),
        html.len() / 1000
    );
    assert_eq!(
        page.eval("document.querySelectorAll('[data-node]').length"),
        nodes.len()
    );
    assert_eq!(
        page.eval("document.querySelectorAll('[data-edge]').length"),
        edges.len()
    );
    let first_edge = format!("{}-{}", edges[0][0], edges[0][1]);
    assert_eq!(
        page.eval(&format!(
            "!!document.querySelector('[data-edge=\"{first_edge}\"]')"
        )),
        true
    );

    // A click on a node opens its panel: id, frames won and places as the other commands give them, and
    // its thumbnails, loaded.
    let j = nodes.len() / 2;
    page.click(&format!("[data-node=\"{j}\"]"));
    assert_eq!(
        page.eval("document.querySelector('#panel [data-field=id]').textContent"),
        format!("Node {j}")
    );
    assert_eq!(
        page.eval("document.querySelector('#panel [data-field=frames]').textContent"),
        nodes[j]["frames"].to_string()
    );
    let predicted =
        page.eval("document.querySelector('#panel [data-field=predicted]').textContent");
    let class = classified["nodes"][j]["class"].as_str().unwrap();
    assert!(
        predicted.as_str().unwrap().starts_with(class),
        "{predicted} for {class}"
    );
    let truth = page.eval("document.querySelector('#panel [data-field=truth]').textContent");
    let label = nodes[j]["label"].as_str().unwrap();
    assert!(
        truth.as_str().unwrap().starts_with(label),
        "{truth} for {label}"
    );
    assert_eq!(
        page.eval("document.querySelectorAll('#panel [data-field=objects] .bar').length"),
        5
    );
    let thumbs = page.wait_for(
        "(() => { const t = [...document.querySelectorAll('#panel [data-field=thumbs] img')]; \
         return t.length && t.every(i => i.complete && i.naturalWidth === 96) ? t.length : 0; })()",
    );
    let won = nodes[j]["frames"].as_u64().unwrap().min(6);
    assert_eq!(thumbs, won, "thumbnails of the frames it won");

    // The search box ranks nodes by a class as `topomap find` does.
    page.type_into("#search", "photocopier");
    let ranked = page.eval(
        "[...document.querySelectorAll('#found-list li')].map(li => Number(li.dataset.nodeRank))",
    );
    let expected: Vec<Value> = found
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["node"].clone())
        .collect();
    assert_eq!(ranked, Value::Array(expected));
    assert_eq!(
        page.eval("document.querySelectorAll('.node.found').length"),
        found.as_array().unwrap().len()
    );

    // A localized frame: its position and its top 5 nodes, as `topomap localize` lists them.
    let q = 7;
    page.click(&format!("#query-list li[data-query=\"{q}\"]"));
    let top = page.eval(
        "[...document.querySelectorAll('#query-detail li')].map(li => Number(li.dataset.top))",
    );
    let expected: Vec<Value> = localized["queries"][q]["top"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["node"].clone())
        .collect();
    assert_eq!(top, Value::Array(expected));
    assert_eq!(
        page.eval("document.querySelectorAll('.node.top').length"),
        5
    );
    assert_eq!(
        page.eval("document.querySelectorAll('#map .query').length"),
        1
    );

    // Zoom in with the wheel and pan by dragging: the nodes move on screen, reset brings them back.
    let at = "(() => { const r = document.querySelector('[data-node=\"0\"]').getBoundingClientRect(); return [Math.round(r.left), Math.round(r.top)]; })()";
    let before = page.eval(at);
    page.call(
        "Input.dispatchMouseEvent",
        serde_json::json!({"type": "mouseWheel", "x": 500, "y": 400, "deltaX": 0, "deltaY": -300}),
    );
    for (kind, x) in [
        ("mousePressed", 500),
        ("mouseMoved", 560),
        ("mouseReleased", 560),
    ] {
        page.call("Input.dispatchMouseEvent", serde_json::json!({"type": kind, "x": x, "y": 400, "button": "left", "buttons": 1, "clickCount": 1}));
    }
    assert_ne!(page.eval(at), before, "zooming and dragging move the map");
    page.click("#reset");
    assert_eq!(page.eval(at), before, "reset fits the map again");

    let shot = keep_screenshot(&page.screenshot(), "viewer-demo-world.png", &w.dir);
    let img = image::open(&shot).unwrap().to_rgb8();
    assert_eq!((img.width(), img.height()), (1400, 900));
    assert_offline_and_clean(&page);

    // Bad input: a label column the inputs lack.
    topomap([
        "view",
        "--map",
        &s(&w.map),
        "-i",
        &w.run(0),
        "--label",
        "floor",
        "-o",
        &s(&w.dir.join("x.html")),
    ])
    .bad_input(&["no `floor` labels"]);
}

/// A map of every COLD sequence (30,000 frames, 18-d object scores) viewed without thumbnails: at most 5 MB,
/// and interactive at once (the time is printed, not asserted: these machines are shared).
#[test]
fn a_cold_map_makes_a_page_under_five_megabytes_that_opens() {
    let Some(data) = cold_data() else { return };
    let dir = tempdir();
    let mut tables: Vec<PathBuf> = std::fs::read_dir(&data)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "csv"))
        .collect();
    tables.sort();
    let frames: usize = tables
        .iter()
        .map(|t| std::fs::read_to_string(t).unwrap().lines().count() - 1)
        .sum();
    let (map, model, page_path) = (
        s(&dir.path().join("cold.map")),
        s(&dir.path().join("places.model")),
        dir.path().join("cold.html"),
    );
    let with_inputs = |args: &[&str]| {
        let mut all: Vec<String> = args.iter().map(|a| a.to_string()).collect();
        all.extend(tables.iter().flat_map(|t| ["-i".to_string(), s(t)]));
        all
    };
    // λ = 0.55 m makes about 300 nodes of the 30,000 frames (0.9 m makes 158).
    topomap(with_inputs(&["map", "-q", "--lambda", "0.55", "-o", &map])).ok();
    let first = s(&tables[0]);
    topomap([
        "train-places",
        "-q",
        "-i",
        &first,
        "--epochs",
        "100",
        "-o",
        &model,
    ])
    .ok();
    let (localize, page) = (s(&tables[1]), s(&page_path));
    topomap(with_inputs(&[
        "view",
        "-q",
        "--map",
        &map,
        "--model",
        &model,
        "--localize",
        &localize,
        "--no-thumbs",
        "-o",
        &page,
    ]))
    .ok();
    let size = std::fs::metadata(&page_path).unwrap().len();
    let nodes = json(&topomap(["export", "--map", &map]).ok())["nodes"]
        .as_array()
        .unwrap()
        .len();
    eprintln!(
        "COLD page: {nodes} nodes, {frames} frames, {:.2} MB",
        size as f64 / 1e6
    );
    assert!(
        nodes > 250 && frames > 30_000,
        "{nodes} nodes of {frames} frames"
    );
    assert!(size <= 5_000_000, "{size} bytes");

    let Some(mut browser) = Browser::launch() else {
        return;
    };
    let mut page = browser.page(1400, 900);
    page.open(&page_path);
    let ready = page.wait_for("document.body.getAttribute('data-ready')");
    eprintln!("COLD page interactive {ready} ms after navigation");
    assert_eq!(
        page.eval("document.querySelectorAll('[data-node]').length"),
        nodes
    );
    page.click("[data-node=\"0\"]");
    assert_eq!(
        page.eval("document.querySelector('#panel [data-field=id]').textContent"),
        "Node 0"
    );
    keep_screenshot(&page.screenshot(), "viewer-cold.png", dir.path());
    assert_offline_and_clean(&page);
}

/// Text from files that the HTML tokenizer reads specially inside a script (`<!--<script>` sends it into its
/// double-escaped state, where `</script>` no longer ends the data) leaves the page whole: the data element
/// holds no `<` at all, and in a browser the viewer's script runs and draws every node.
#[test]
fn a_label_or_title_with_script_markup_leaves_the_page_drawing_the_map() {
    let dir = tempdir();
    let d = dir.path();
    let hostile = "<!--<script>";
    let walk = d.join("walk.csv");
    std::fs::write(
        &walk,
        format!(
            "x,y,place,f0\n0,0,{hostile},1\n1,0,{hostile},1\n2,0,b</script><!--,1\n3,0,c & d > e,1\n"
        ),
    )
    .unwrap();
    let map = d.join("<!--<script>.map");
    let page_path = d.join("page.html");
    topomap(["map", "-q", "-i", &s(&walk), "-o", &s(&map)]).ok();
    topomap([
        "view",
        "-q",
        "--map",
        &s(&map),
        "-i",
        &s(&walk),
        "-o",
        &s(&page_path),
    ])
    .ok();
    let html = std::fs::read_to_string(&page_path).unwrap();
    let start = html.find("application/json\">").unwrap() + "application/json\">".len();
    let end = start + html[start..].find("</script>").unwrap();
    let data = &html[start..end];
    assert!(
        !data.contains(['<', '>', '&']),
        "the embedded JSON holds markup: {data}"
    );
    assert_eq!(json(data)["classes"][0], "<!--<script>");

    let Some(mut browser) = Browser::launch() else {
        return;
    };
    let mut page = browser.page(800, 600);
    page.open(&page_path);
    page.wait_for("document.body.getAttribute('data-ready')");
    assert_eq!(
        page.eval("document.querySelectorAll('[data-node]').length"),
        4
    );
    assert_offline_and_clean(&page);
}
