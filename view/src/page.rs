//! The viewer's page: [`View`] says what to show, [`html`] gathers it into the page's data and wraps it in
//! the HTML, the style and the script (`viewer.css`, `viewer.js`, inlined).
//!
//! What the page holds, beside the map's nodes (positions) and edges:
//!
//! - the runs' trajectories, points closer than [`TRAJECTORY_STEP`](crate::page::TRAJECTORY_STEP) to the previous one left out;
//! - the frames each node wins and their majority `label` ([`topomap_semantics::nodes::Wins`]);
//! - with a place model, every node's predicted place and probabilities ([`topomap_semantics::nodes::places`]);
//! - with the network's classification layer (GoogLeNet's fc, EfficientNet-Lite0's _fc), every node's top
//!   [`TOP_OBJECTS`](crate::page::TOP_OBJECTS) ImageNet classes and, for each of the 1000 classes, the [`FIND_TOP`](crate::page::FIND_TOP) nodes `topomap find`
//!   ranks first;
//! - with thumbnails, up to six of the frames each node wins, from runs that have images (files, or a
//!   recording's messages);
//! - with query frames, each one's [`LOCALIZE_TOP`](crate::page::LOCALIZE_TOP) nodes by activation (Eqs. 7–10) and the nodes within λ.
//!
//! Positions are rounded to the millimetre and probabilities to four decimals: the page stays small, and it is
//! the same bytes for the same inputs.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::Result;
use serde::Serialize;
use topomap_classifier::imagenet::imagenet_class_names;
use topomap_classifier::objects::top_classes;
use topomap_classifier::{ObjectHead, PlaceModel};
use topomap_eval::figure::{class_colour, colour, RGBColor};
use topomap_io::error::bad;
use topomap_io::frames::Frames;
use topomap_io::robot;
use topomap_mapper::{Map, DEFAULT_SLOPE};
use topomap_semantics::localize::localize;
use topomap_semantics::nodes::{self, Wins};

use crate::thumbs;

/// Objects listed per node.
pub const TOP_OBJECTS: usize = 5;
/// Nodes a class search highlights: `topomap find`'s default `--top`.
pub const FIND_TOP: usize = 10;
/// Nodes listed per localized frame.
pub const LOCALIZE_TOP: usize = 5;
/// Trajectory points closer than this to the last one drawn (metres) are left out: invisible at any zoom
/// that shows a node, and they would make a long run's page large.
pub const TRAJECTORY_STEP: f64 = 0.02;

/// One input run: its frames (positions, labels, image names), and where its images are.
#[derive(Debug, Clone, Copy)]
pub struct Run<'a> {
    /// The frames.
    pub frames: &'a Frames,
    /// Where the frames' images are, for thumbnails; `None` when the run has none (feature tables, feature
    /// files).
    pub images: Option<Images<'a>>,
}

/// Where a run's images are.
#[derive(Debug, Clone, Copy)]
pub enum Images<'a> {
    /// Files, named by the frames relative to this folder (an empty path when they are full paths).
    Files(&'a Path),
    /// Messages of the recording at this path, read with these options (those the frames were read with):
    /// the frames are named `<topic>#<item>`, and only the images shown are decoded.
    Recording(&'a Path, &'a robot::Options),
}

/// What one page shows.
#[derive(Debug, Clone, Copy)]
pub struct View<'a> {
    /// The page's title (the map's file name).
    pub title: &'a str,
    /// The map, and its file for messages.
    pub map: &'a Map,
    /// The map's file, named in messages.
    pub source: &'a Path,
    /// Runs drawn as trajectories, whose frames the nodes win.
    pub runs: &'a [Run<'a>],
    /// The label column whose majority is a node's true class (`place`).
    pub label: &'a str,
    /// The place model that predicts each node's place.
    pub model: Option<&'a PlaceModel>,
    /// The network's classification layer, which names each node's objects.
    pub head: Option<&'a ObjectHead>,
    /// Frames to localize on the map (with features of the map's dimension).
    pub queries: Option<&'a Frames>,
    /// Whether to embed thumbnails of the frames each node wins.
    pub thumbs: bool,
}

#[derive(Serialize)]
struct Data<'a> {
    title: &'a str,
    lambda: f64,
    nodes: Vec<[f64; 2]>,
    edges: Vec<[usize; 2]>,
    runs: Vec<RunData>,
    classes: Vec<String>,
    colours: Vec<String>,
    frames: Option<Vec<usize>>,
    label: Option<String>,
    truth: Option<Vec<Option<usize>>>,
    counts: Option<Vec<Vec<[u32; 2]>>>,
    places: Option<Places>,
    objects: Option<Objects>,
    thumbs: Option<Vec<Vec<String>>>,
    queries: Option<Vec<QueryData>>,
}

#[derive(Serialize)]
struct RunData {
    name: String,
    colour: String,
    /// x0, y0, x1, y1, …
    points: Vec<f64>,
}

#[derive(Serialize)]
struct Places {
    /// The model's classes as indices into the page's classes.
    classes: Vec<usize>,
    /// Every node's predicted class, an index into the page's classes.
    predicted: Vec<usize>,
    /// Every node's probabilities, in the model's class order.
    probabilities: Vec<Vec<f32>>,
}

#[derive(Serialize)]
struct Objects {
    names: &'static [&'static str],
    /// Every node's top classes as (class, probability).
    top: Vec<Vec<(usize, f32)>>,
    /// For every class, the nodes `find` ranks first, as (node, probability).
    find: Vec<Vec<(usize, f32)>>,
}

#[derive(Serialize)]
struct QueryData {
    name: String,
    position: [f64; 2],
    top: Vec<(usize, f32)>,
    truth: Vec<usize>,
}

fn mm(v: f64) -> f64 {
    (v * 1000.0).round() / 1000.0
}

fn four_decimals(p: f32) -> f32 {
    (p * 1e4).round() / 1e4
}

/// `v` to four significant digits (activations span orders of magnitude).
fn four_digits(v: f32) -> f32 {
    if v == 0.0 || !v.is_finite() {
        return v;
    }
    let scale = 10f32.powi(3 - v.abs().log10().floor() as i32);
    (v * scale).round() / scale
}

/// A figure colour as CSS writes it.
fn hex(c: RGBColor) -> String {
    format!("#{:02x}{:02x}{:02x}", c.0, c.1, c.2)
}

/// The x, y of a run's frames, leaving out those within [`TRAJECTORY_STEP`] of the last one kept.
fn trajectory(frames: &Frames) -> Vec<f64> {
    let mut points = Vec::new();
    let mut last: Option<[f64; 2]> = None;
    for k in 0..frames.len() {
        let p = frames.position(k);
        let here = [p[0], p[1]];
        if last.is_some_and(|l| (l[0] - here[0]).hypot(l[1] - here[1]) < TRAJECTORY_STEP)
            && k + 1 < frames.len()
        {
            continue;
        }
        points.extend([mm(here[0]), mm(here[1])]);
        last = Some(here);
    }
    points
}

/// The page for `view`: one HTML file with everything inline.
pub fn html(view: &View) -> Result<String> {
    let data = gather(view)?;
    let json = script_json(&serde_json::to_string(&data)?);
    Ok(format!(
        r#"<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta http-equiv="Content-Security-Policy" content="default-src 'none'; img-src data:; style-src 'unsafe-inline'; script-src 'unsafe-inline'">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{title} · topomap view</title>
<style>
{css}</style></head>
<body>
<header><h1>{title}</h1><span id="stats"></span>
<label>colour by <select id="colour-by"></select></label>
<input id="search" type="search" list="classes" placeholder="find an object class…" autocomplete="off" spellcheck="false">
<datalist id="classes"></datalist>
<button id="reset" type="button" title="fit the map to the window">reset view</button></header>
<main><div id="map"><svg id="svg" xmlns="http://www.w3.org/2000/svg"><g id="world"></g></svg>
<div id="scale"><div id="scale-bar"></div><span id="scale-text"></span></div><div id="cursor"></div><div id="tip" hidden></div></div>
<aside id="side"><section id="legend"></section><section id="panel"></section><section id="found" hidden></section><section id="queries" hidden></section></aside></main>
<script id="topomap-data" type="application/json">{json}</script>
<script>
{js}</script>
</body></html>
"#,
        title = escape(view.title),
        css = include_str!("viewer.css"),
        js = include_str!("viewer.js"),
    ))
}

/// JSON as it can sit inside a `<script>` element: `<`, `>` and `&` written as `\u003c`, `\u003e`, `\u0026`, so
/// that no text from a file (`</script>`, `<!--<script>`, which sends the HTML tokenizer into its
/// double-escaped state and swallows the viewer's script) can end or change the element, and U+2028/U+2029 as
/// `\u2028`/`\u2029`, which older JavaScript reads as line ends. serde_json writes those characters only inside
/// strings, where the escapes mean the same.
fn script_json(json: &str) -> String {
    let mut out = String::with_capacity(json.len());
    for c in json.chars() {
        match c {
            '<' | '>' | '&' | '\u{2028}' | '\u{2029}' => {
                out.push_str(&format!("\\u{:04x}", u32::from(c)));
            }
            c => out.push(c),
        }
    }
    out
}

/// Text with HTML's special characters escaped.
fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn gather<'a>(view: &View<'a>) -> Result<Data<'a>> {
    let map = view.map;
    let frames: Vec<Frames> = view.runs.iter().map(|r| r.frames.clone()).collect();
    let wins = (!view.runs.is_empty()).then(|| Wins::of(map, &frames, view.label));
    let places = nodes::places(map, view.model)?;

    let classes = nodes::class_list(wins.as_ref(), view.model);
    let index = |name: &str| {
        classes
            .binary_search_by(|c| c.as_str().cmp(name))
            .expect("listed")
    };

    let labelled = wins.as_ref().filter(|w| w.label.is_some());
    let truth = labelled.map(|w| w.truth().into_iter().map(|t| t.map(index)).collect());
    let counts = labelled.map(|w| {
        w.counts
            .iter()
            .map(|c| {
                c.iter()
                    .enumerate()
                    .filter(|(_, &n)| n > 0)
                    .map(|(k, &n)| [index(&w.classes[k]) as u32, n])
                    .collect()
            })
            .collect()
    });
    let places = match (view.model, places) {
        (Some(model), Some(p)) => Some(Places {
            classes: model.classes().iter().map(|c| index(c)).collect(),
            predicted: p.iter().map(|c| index(&c.class)).collect(),
            probabilities: p
                .iter()
                .map(|c| c.probabilities.iter().map(|&v| four_decimals(v)).collect())
                .collect(),
        }),
        _ => None,
    };
    let objects = view
        .head
        .map(|head| objects(map, head, view.source))
        .transpose()?;
    let thumbs = match &wins {
        Some(w) if view.thumbs && view.runs.iter().any(|r| r.images.is_some()) => {
            Some(thumbnails(view.runs, w)?)
        }
        _ => None,
    };
    let queries = view.queries.map(|q| queries(map, q)).transpose()?;
    Ok(Data {
        title: view.title,
        lambda: map.params().lambda,
        nodes: (0..map.len())
            .map(|j| {
                let p = map.node(j).position;
                [mm(p[0]), mm(p[1])]
            })
            .collect(),
        edges: map.edges().map(|(a, b)| [a, b]).collect(),
        runs: view
            .runs
            .iter()
            .enumerate()
            .map(|(i, r)| RunData {
                name: r.frames.name(),
                colour: hex(colour(i)),
                points: trajectory(r.frames),
            })
            .collect(),
        colours: (0..classes.len()).map(|i| hex(class_colour(i))).collect(),
        classes,
        frames: wins
            .as_ref()
            .map(|w| w.frames.iter().map(Vec::len).collect()),
        label: labelled.and_then(|w| w.label.clone()),
        truth,
        counts,
        places,
        objects,
        thumbs,
        queries,
    })
}

/// Every node's top objects and every class's top nodes, through `head`.
fn objects(map: &Map, head: &ObjectHead, source: &Path) -> Result<Objects> {
    let c = nodes::node_features(map, head, source)?;
    let probs = head.probabilities(&c).map_err(bad)?;
    let round = |ranked: Vec<(usize, f32)>| -> Vec<(usize, f32)> {
        ranked
            .into_iter()
            .map(|(k, p)| (k, four_digits(p)))
            .collect()
    };
    Ok(Objects {
        names: imagenet_class_names(),
        top: probs
            .iter()
            .map(|p| round(top_classes(p, TOP_OBJECTS)))
            .collect(),
        find: (0..head.num_classes())
            .map(|class| round(nodes::rank_by_class(&probs, class, FIND_TOP)))
            .collect(),
    })
}

/// Thumbnails of up to [`thumbs::PER_NODE`] frames each node wins, from the runs that have images.
fn thumbnails(runs: &[Run], wins: &Wins) -> Result<Vec<Vec<String>>> {
    let picked: Vec<Vec<(usize, usize)>> = wins
        .frames
        .iter()
        .map(|won| {
            let shown: Vec<(usize, usize)> = won
                .iter()
                .copied()
                .filter(|&(i, k)| runs[i].images.is_some() && !runs[i].frames.images[k].is_empty())
                .collect();
            thumbs::pick(&shown)
        })
        .collect();
    let mut uris: HashMap<(usize, usize), String> = HashMap::new();
    for (i, run) in runs.iter().enumerate() {
        let frames: Vec<usize> = picked
            .iter()
            .flatten()
            .filter(|f| f.0 == i)
            .map(|f| f.1)
            .collect();
        match run.images {
            None => {}
            Some(Images::Files(dir)) => {
                let paths: Vec<PathBuf> = frames
                    .iter()
                    .map(|&k| dir.join(&run.frames.images[k]))
                    .collect();
                let paths: Vec<&Path> = paths.iter().map(PathBuf::as_path).collect();
                uris.extend(
                    frames
                        .iter()
                        .map(|&k| (i, k))
                        .zip(thumbs::data_uris(&paths)?),
                );
            }
            Some(Images::Recording(path, options)) => {
                uris.extend(
                    recording_thumbnails(path, options, run.frames, &frames)?
                        .map(|(k, uri)| ((i, k), uri)),
                );
            }
        }
    }
    Ok(picked
        .iter()
        .map(|p| p.iter().filter_map(|f| uris.get(f).cloned()).collect())
        .collect())
}

/// The thumbnails of the frames `wanted` of a recording's `frames`, by frame: one pass over its messages,
/// decoding only their images. A frame whose image the recording no longer gives (a different `options`) has
/// none.
fn recording_thumbnails(
    path: &Path,
    options: &robot::Options,
    frames: &Frames,
    wanted: &[usize],
) -> Result<impl Iterator<Item = (usize, String)>> {
    // The frame of each item: frames are named `<topic>#<item>`.
    let by_item: HashMap<u64, usize> = wanted
        .iter()
        .filter_map(|&k| {
            let (_, item) = frames.images[k].rsplit_once('#')?;
            Some((item.parse().ok()?, k))
        })
        .collect();
    let mut uris = Vec::with_capacity(by_item.len());
    if !by_item.is_empty() {
        let stream = robot::open(path, options)
            .map_err(topomap_io::features::robot_error)?
            .with_images_of(by_item.keys().copied().collect());
        for frame in stream {
            let frame = frame.map_err(topomap_io::features::robot_error)?;
            if let (Some(&k), robot::FrameImage::Decoded(img)) =
                (by_item.get(&frame.item), &frame.image)
            {
                uris.push((k, thumbs::image_uri(img)?));
            }
        }
    }
    Ok(uris.into_iter())
}

/// Every query frame's top nodes (Eqs. 7–10) and the nodes within λ of where it was taken.
fn queries(map: &Map, frames: &Frames) -> Result<Vec<QueryData>> {
    Ok(localize(map, frames, LOCALIZE_TOP, DEFAULT_SLOPE)?
        .into_iter()
        .map(|q| QueryData {
            name: if q.image.is_empty() {
                format!("frame {}", q.frame)
            } else {
                Path::new(&q.image)
                    .file_name()
                    .map_or(q.image.clone(), |n| n.to_string_lossy().into_owned())
            },
            position: [mm(q.position[0]), mm(q.position[1])],
            top: q
                .top
                .into_iter()
                .map(|(j, a)| (j, four_digits(a)))
                .collect(),
            truth: q.truth,
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeMap;
    use topomap_mapper::Params;

    fn frames(positions: &[[f64; 2]]) -> Frames {
        Frames {
            source: "walk.csv".into(),
            position_dims: 2,
            positions: positions.iter().flatten().copied().collect(),
            feature_dims: 2,
            features: positions.iter().flat_map(|p| [p[0] as f32, 1.0]).collect(),
            feature_names: Vec::new(),
            labels: BTreeMap::from([(
                "place".to_string(),
                positions
                    .iter()
                    .map(|p| if p[0] < 1.5 { "corridor" } else { "kitchen" }.to_string())
                    .collect(),
            )]),
            images: vec![String::new(); positions.len()],
            provenance: None,
        }
    }

    fn page(queries: Option<&Frames>) -> String {
        let run = frames(&[[0.0, 0.0], [0.005, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.5]]);
        let mut map = Map::new(Params::default(), 2, 2).unwrap();
        for k in 0..run.len() {
            map.step(run.position(k), run.feature(k)).unwrap();
        }
        let runs = [Run {
            frames: &run,
            images: None,
        }];
        html(&View {
            title: "walk <1>.map",
            map: &map,
            source: Path::new("walk.map"),
            runs: &runs,
            label: "place",
            model: None,
            head: None,
            queries,
            thumbs: true,
        })
        .unwrap()
    }

    fn data(page: &str) -> serde_json::Value {
        let start = page.find("application/json\">").unwrap() + "application/json\">".len();
        let end = start + page[start..].find("</script>").unwrap();
        serde_json::from_str(&page[start..end]).unwrap()
    }

    #[test]
    fn the_page_holds_nodes_edges_runs_and_truth_and_nothing_from_outside() {
        let html = page(None);
        assert!(html.contains("<title>walk &lt;1&gt;.map · topomap view</title>"));
        let own = html
            .replace("http://www.w3.org/2000/svg", "")
            .replace("http-equiv", "");
        for outside in ["http", "src=\"", "href=", "url(", "@import", "//cdn"] {
            assert!(
                !own.contains(outside),
                "the page reaches outside: {outside}"
            );
        }
        let d = data(&html);
        assert_eq!(d["nodes"].as_array().unwrap().len(), 4);
        assert_eq!(d["edges"], serde_json::json!([[0, 1], [1, 2], [2, 3]]));
        // The second frame is 5 mm from the first: left out of the trajectory.
        assert_eq!(
            d["runs"][0]["points"],
            serde_json::json!([0.0, 0.0, 1.0, 0.0, 2.0, 0.0, 3.0, 0.5])
        );
        assert_eq!(d["runs"][0]["name"], "walk");
        assert_eq!(d["classes"], serde_json::json!(["corridor", "kitchen"]));
        assert_eq!(d["frames"], serde_json::json!([2, 1, 1, 1]));
        assert_eq!(d["truth"], serde_json::json!([0, 0, 1, 1]));
        assert_eq!(d["counts"][0], serde_json::json!([[0, 2]]));
        assert!(d["places"].is_null() && d["objects"].is_null() && d["thumbs"].is_null());
        assert_eq!(html, page(None), "the same inputs give the same bytes");
    }

    #[test]
    fn queries_list_their_top_nodes_and_the_nodes_within_lambda() {
        let q = frames(&[[2.1, 0.0]]);
        let d = data(&page(Some(&q)));
        let query = &d["queries"][0];
        assert_eq!(query["name"], "frame 0");
        assert_eq!(query["truth"], serde_json::json!([2]));
        assert_eq!(
            query["top"].as_array().unwrap().len(),
            4,
            "every node, at most 5"
        );
    }

    #[test]
    fn embedded_json_holds_no_character_that_html_or_javascript_reads_specially() {
        let text = "<!--<script> </script> a & b > c \u{2028}\u{2029}";
        let json = serde_json::to_string(&serde_json::json!({ "label": text })).unwrap();
        let embedded = script_json(&json);
        for special in ['<', '>', '&', '\u{2028}', '\u{2029}'] {
            assert!(!embedded.contains(special), "{special:?} in {embedded}");
        }
        assert!(
            embedded.contains(r"\u003c!--\u003cscript\u003e"),
            "{embedded}"
        );
        let back: serde_json::Value = serde_json::from_str(&embedded).unwrap();
        assert_eq!(back["label"], text);
    }

    #[test]
    fn activations_keep_four_significant_digits() {
        assert_eq!(four_digits(0.000123456), 0.0001235);
        assert_eq!(four_digits(0.98765), 0.9877);
        assert_eq!(four_decimals(0.123456), 0.1235);
    }
}
