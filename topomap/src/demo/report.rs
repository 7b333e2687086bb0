//! `demo-report/`: `index.html` (opens from disk, every path relative) showing `map.html` (the map in `topomap
//! view`'s page), `map.png` (the paper's Fig. 3: the map
//! over the trajectories, nodes coloured by predicted place, rooms shaded by their true category), example
//! frames in `frames/`, and the numbers in `summary.json`.
//!
//! The folder is built beside its destination and renamed into place once complete, so a failed run never
//! leaves half a report (a previous report is replaced only by a finished one). A report carries the marker
//! file [`MARKER`], written last, which lists every file the demo wrote with its SHA-256. An existing folder is
//! replaced only when it is empty, or an earlier report holding nothing but the files its marker lists,
//! unchanged, or when the user says `--force`: a file the demo did not write is never deleted without it.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use plotters::prelude::*;
use serde::Serialize;
use topomap_eval::figure::{self, map_chart, register_font};
use topomap_mapper::Map;
use topomap_sim::world::{Place, Run, World};

/// The file that marks a folder as a demo report, which a later demo may replace.
pub const MARKER: &str = ".topomap-demo-report";

/// The marker's first line; the lines after it are `SHA256  PATH` for every file of the report, as
/// `sha256sum` prints them.
const MARKER_HEADER: &str =
    "written by topomap demo; a later demo may replace this folder if it holds only these files";

/// Checks `--output` before any work and returns the folder to write: refuses a file, and a folder that may
/// not be replaced (see the module docs) unless `force`. An existing folder is returned as its canonical path,
/// so that `.` or `..` name a folder that can be renamed.
pub fn check_output(out: &Path, force: bool) -> Result<PathBuf> {
    let Ok(meta) = std::fs::metadata(out) else {
        return Ok(out.to_path_buf());
    };
    if !meta.is_dir() {
        return Err(topomap_io::bad_input!(
            "--output {}: is a file, expected a folder for the report",
            out.display()
        ));
    }
    let canonical = std::fs::canonicalize(out)
        .with_context(|| format!("--output {}: resolving the folder", out.display()))?;
    if canonical.parent().is_none() {
        return Err(topomap_io::bad_input!(
            "--output {}: the root folder cannot be replaced by a report",
            out.display()
        ));
    }
    if !force {
        check_replaceable(out)?;
    }
    Ok(canonical)
}

/// Refuses a folder that holds anything the demo did not write: a folder without the marker that is not
/// empty, and a file the marker does not list or whose content has changed since.
fn check_replaceable(out: &Path) -> Result<()> {
    let refuse = |why: String| {
        topomap_io::bad_input!(
            "--output {}: {why}; give a new folder, or --force to replace it with everything in it",
            out.display()
        )
    };
    if !out.exists() {
        return Ok(()); // a new folder
    }
    let files = files_under(out)?;
    if files.is_empty() {
        return Ok(());
    }
    let Ok(marker) = std::fs::read_to_string(out.join(MARKER)) else {
        return Err(refuse(format!(
            "an existing folder that is not a demo report (it holds {:?})",
            files[0]
        )));
    };
    let listed = parse_marker(&marker).ok_or_else(|| {
        refuse(format!(
            "{MARKER} does not list the report's files (an older topomap wrote it), so its files cannot be told from others"
        ))
    })?;
    for file in files.iter().filter(|f| f.as_os_str() != MARKER) {
        let written = file.to_str().and_then(|f| listed.get(f));
        let same = match written {
            Some(digest) => &sha256_of(&out.join(file))? == digest,
            None => false,
        };
        if !same {
            let what = if written.is_some() {
                "was changed since the demo wrote it"
            } else {
                "was not written by the demo"
            };
            return Err(refuse(format!(
                "the report folder holds {}, which {what}",
                file.display()
            )));
        }
    }
    Ok(())
}

/// Every entry below `dir` that is not a folder, relative to it, in name order; a link counts as a file (it
/// is never followed).
fn files_under(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut found = Vec::new();
    let mut pending = vec![PathBuf::new()];
    while let Some(rel) = pending.pop() {
        let listing = || {
            format!(
                "--output {}: listing {}",
                dir.display(),
                dir.join(&rel).display()
            )
        };
        let mut entries = std::fs::read_dir(dir.join(&rel))
            .with_context(listing)?
            .map(|e| e.map(|e| e.file_name()))
            .collect::<std::io::Result<Vec<_>>>()
            .with_context(listing)?;
        entries.sort();
        for name in entries {
            let path = rel.join(name);
            let meta = std::fs::symlink_metadata(dir.join(&path)).with_context(listing)?;
            if meta.is_dir() {
                pending.push(path);
            } else {
                found.push(path);
            }
        }
    }
    found.sort();
    Ok(found)
}

/// The files a marker lists, with their SHA-256 in hex; `None` for a marker of another form.
fn parse_marker(text: &str) -> Option<std::collections::BTreeMap<String, String>> {
    let mut lines = text.lines();
    if lines.next()? != MARKER_HEADER {
        return None;
    }
    lines
        .map(|line| {
            let (digest, path) = line.split_once("  ")?;
            Some((path.to_string(), digest.to_string()))
        })
        .collect()
}

/// The SHA-256 of a file's content, in hex (a report's files are small: read whole).
fn sha256_of(path: &Path) -> Result<String> {
    use sha2::Digest;
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let digest = sha2::Sha256::digest(&bytes);
    Ok(digest.iter().map(|b| format!("{b:02x}")).collect())
}

/// The marker of the report folder `dir`: every file in it, with its SHA-256.
fn marker_of(dir: &Path) -> Result<String> {
    let mut text = format!("{MARKER_HEADER}\n");
    for file in files_under(dir)? {
        let name = file
            .to_str()
            .context("a report file name that is not UTF-8")?;
        writeln!(text, "{}  {name}", sha256_of(&dir.join(&file))?)?;
    }
    Ok(text)
}

/// Width of the map figure in pixels.
const MAP_WIDTH: u32 = 1100;

/// The numbers of one demo run.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    /// The world's seed.
    pub seed: u64,
    /// The network that extracted the features: `GoogLeNet` or `EfficientNet-Lite0`.
    pub backbone: String,
    /// `pretrained` or `random (seed N)`.
    pub weights: String,
    /// How the network's convolution weights were stored: `fp32` or `bf16`.
    pub precision: String,
    /// Frames per run, in order.
    pub runs: Vec<(String, usize)>,
    /// Frames over all runs.
    pub frames: usize,
    /// The runs the map was built from.
    pub mapped: Vec<String>,
    /// The run the place MLP was trained on.
    pub trained_on: String,
    /// The run localized on the map.
    pub held_out: String,
    /// Nodes of the map.
    pub nodes: usize,
    /// Edges of the map.
    pub edges: usize,
    /// Place categories in the world.
    pub categories: usize,
    /// The accuracy of always guessing the commonest category.
    pub majority_baseline: f64,
    /// Nodes whose predicted place is the majority place of the frames they win (the one rule of `eval places`).
    pub node_accuracy: f64,
    /// Held-out frames whose predicted place (from their own features) is their room's category.
    pub image_accuracy: f64,
    /// Localization of the held-out run: TOP-1 over the frames with a node within λ.
    pub top1: f64,
    /// TOP-k over the same frames.
    pub topk: f64,
    /// k of TOP-k.
    pub k: usize,
    /// Frames with a node within λ.
    pub localized: usize,
    /// TOP-1 of guessing nodes at random, for comparison.
    pub top1_chance: f64,
    /// TOP-k of guessing nodes at random.
    pub topk_chance: f64,
    /// Seconds per stage, in order.
    pub stages: Vec<(String, f64)>,
}

/// One node's row of the report.
#[derive(Debug, Clone)]
pub(crate) struct NodeRow {
    pub predicted: String,
    /// The majority place of the frames the node wins.
    pub truth: String,
    pub objects: Vec<(String, f32)>,
}

/// An example frame and what the pipeline made of it.
#[derive(Debug, Clone)]
pub(crate) struct Example {
    pub image: PathBuf,
    pub caption: String,
}

/// Everything the report shows.
pub(crate) struct Report<'a> {
    pub world: &'a World,
    pub runs: &'a [Run],
    pub map: &'a Map,
    pub nodes: Vec<NodeRow>,
    pub examples: Vec<Example>,
    pub summary: Summary,
    /// A line shown above everything (the random-weights notice), if any.
    pub notice: Option<String>,
    /// The map in the viewer: `topomap view`'s page, written as `map.html` and shown in `index.html`.
    pub viewer: String,
}

/// Writes the report folder `out` atomically; an existing `out` is replaced only as [`check_output`] allows
/// (always with `force`).
pub(crate) fn write(report: &Report, out: &Path, force: bool) -> Result<()> {
    let parent = match out.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let tmp = tempfile::Builder::new()
        .prefix(".topomap-report-")
        .permissions(std::os::unix::fs::PermissionsExt::from_mode(0o777))
        .tempdir_in(parent)
        .with_context(|| format!("creating a folder in {}", parent.display()))?;
    let dir = tmp.path();
    let (w, h) = draw_map(report, &dir.join("map.png"))
        .with_context(|| format!("writing {}", out.join("map.png").display()))?;
    std::fs::create_dir(dir.join("frames"))
        .with_context(|| format!("creating {}", out.join("frames").display()))?;
    let mut frames = Vec::new();
    for (i, ex) in report.examples.iter().enumerate() {
        let name = format!("frames/{i:02}.jpeg");
        std::fs::copy(&ex.image, dir.join(&name)).with_context(|| {
            format!(
                "copying {} to {}",
                ex.image.display(),
                out.join(&name).display()
            )
        })?;
        frames.push((name, ex.caption.as_str()));
    }
    // Every write names its file (a full disk says where it was full) as the report will hold it.
    let put = |name: &str, bytes: &[u8]| {
        std::fs::write(dir.join(name), bytes)
            .with_context(|| format!("writing {}", out.join(name).display()))
    };
    put("map.html", report.viewer.as_bytes())?;
    put("index.html", html(report, (w, h), &frames).as_bytes())?;
    put(
        "summary.json",
        (serde_json::to_string_pretty(&report.summary)? + "\n").as_bytes(),
    )?;
    // Last, so that a folder with a marker is a whole report.
    put(MARKER, marker_of(dir)?.as_bytes())?;
    // The folder was checked before the minutes of work: check again that nothing was added since.
    if !force {
        check_replaceable(out)?;
    }
    replace_dir(tmp, out)
}

/// Moves the finished folder `new` to `out`, replacing what was there only after `new` is in place. On failure
/// `new` is removed and `out` is left as it was.
fn replace_dir(new: tempfile::TempDir, out: &Path) -> Result<()> {
    let old = if out.exists() {
        let old = new.path().with_extension("old");
        std::fs::rename(out, &old)
            .with_context(|| format!("moving the old {} aside", out.display()))?;
        Some(old)
    } else {
        None
    };
    if let Err(err) = std::fs::rename(new.path(), out) {
        if let Some(old) = &old {
            std::fs::rename(old, out).ok();
        }
        return Err(err)
            .with_context(|| format!("renaming the finished report to {}", out.display()));
    }
    // The folder now lives at `out`: nothing is left for the guard to remove.
    let _ = new.keep();
    if let Some(old) = old {
        std::fs::remove_dir_all(&old).with_context(|| format!("removing {}", old.display()))?;
    }
    Ok(())
}

/// The fill colour of each place category, in [`Place::ALL`] order.
fn colour(place: Place) -> RGBColor {
    match place {
        Place::Corridor => RGBColor(120, 120, 130),
        Place::OnePersonOffice => RGBColor(230, 140, 20),
        Place::TwoPersonOffice => RGBColor(150, 70, 190),
        Place::Kitchen => RGBColor(40, 160, 60),
        Place::Bathroom => RGBColor(20, 150, 210),
        Place::PrinterArea => RGBColor(210, 40, 50),
    }
}

fn place_named(name: &str) -> Option<Place> {
    Place::ALL.into_iter().find(|p| p.name() == name)
}

/// Draws the map figure to `path` (PNG) and returns its size.
fn draw_map(report: &Report, path: &Path) -> Result<(u32, u32)> {
    register_font()?;
    // Room for the legend east of the building.
    let (xr, yr) = ((-0.5, 21.5), (-0.5, 10.9));
    let plot_w = (MAP_WIDTH - 70) as f64;
    let height = (plot_w * (yr.1 - yr.0) / (xr.1 - xr.0)) as u32 + 60;
    let size = (MAP_WIDTH, height);
    let mut rgb = vec![0u8; size.0 as usize * size.1 as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, size).into_drawing_area();
        root.fill(&WHITE).map_err(figure::drawing)?;
        let mut chart = map_chart(&root, xr, yr, (35, 35))?;
        for room in &report.world.rooms {
            let (a, b) = ((room.min[0], room.min[1]), (room.max[0], room.max[1]));
            chart
                .draw_series([
                    Rectangle::new([a, b], colour(room.place).mix(0.18).filled()),
                    Rectangle::new([a, b], RGBColor(90, 90, 90).stroke_width(2)),
                ])
                .map_err(figure::drawing)?;
            let label = (room.min[0] + 0.15, room.max[1] - 0.15);
            chart
                .draw_series([Text::new(
                    room.id.clone(),
                    label,
                    ("sans-serif", 13).into_font(),
                )])
                .map_err(figure::drawing)?;
        }
        for (i, run) in report.runs.iter().enumerate() {
            let grey = [150u8, 185, 110][i % 3];
            let style = RGBColor(grey, grey, grey + 40).stroke_width(1);
            chart
                .draw_series(LineSeries::new(run.poses.iter().map(|p| (p.x, p.y)), style))
                .map_err(figure::drawing)?
                .label(format!("{} ({} frames)", run.name, run.poses.len()))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], style));
        }
        let fills: Vec<RGBColor> = (report.nodes.iter())
            .map(|node| place_named(&node.predicted).map_or(BLACK, colour))
            .collect();
        figure::draw_map(&mut chart, report.map, Some(&fills))?;
        for place in Place::ALL {
            chart
                .draw_series(std::iter::empty::<Circle<(f64, f64), i32>>())
                .map_err(figure::drawing)?
                .label(format!("node predicted: {}", place.name()))
                .legend(move |(x, y)| Circle::new((x + 8, y), 5, colour(place).filled()));
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.9))
            .border_style(BLACK)
            .label_font(("sans-serif", 13))
            .draw()
            .map_err(figure::drawing)?;
        root.present().map_err(figure::drawing)?;
    }
    let img = image::RgbImage::from_raw(size.0, size.1, rgb).expect("buffer matches size");
    img.save(path)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(size)
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn pct(v: f64) -> String {
    format!("{:.1} %", 100.0 * v)
}

fn html(report: &Report, map_size: (u32, u32), frames: &[(String, &str)]) -> String {
    let s = &report.summary;
    let mut h = String::new();
    let _ = write!(
        h,
        r#"<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>topomap demo</title>
<style>
body {{ font-family: sans-serif; margin: 2em; max-width: 1150px; color: #222; }}
table {{ border-collapse: collapse; margin: 1em 0; }}
td, th {{ border: 1px solid #bbb; padding: 0.25em 0.6em; text-align: left; }}
.frames {{ display: flex; flex-wrap: wrap; gap: 1em; }}
figure {{ margin: 0; width: 320px; }} figcaption {{ font-size: 0.85em; }}
.notice {{ background: #fff3cd; padding: 0.5em 1em; border: 1px solid #e0c060; }}
#viewer {{ width: 100%; height: 720px; border: 1px solid #bbb; }}
#map {{ max-width: 100%; height: auto; }}
@media print {{ #viewer {{ display: none; }} }}
</style></head><body>
<h1>topomap demo</h1>
<p>A topological semantic map (Sousa &amp; Bassani) built by <code>topomap demo</code> from a procedural office
building (seed {seed}): {frames} camera frames in {runs} runs, {backbone} features ({weights} weights, stored in {precision}).</p>
"#,
        seed = s.seed,
        frames = s.frames,
        runs = s.runs.len(),
        backbone = esc(&s.backbone),
        weights = esc(&s.weights),
        precision = esc(&s.precision),
    );
    if let Some(notice) = &report.notice {
        let _ = writeln!(h, "<p class=\"notice\">{}</p>", esc(notice));
    }
    let _ = write!(
        h,
        r#"<h2>Results</h2>
<table>
<tr><th>map</th><td>{nodes} nodes, {edges} edges, from {mapped}</td></tr>
<tr><th>place of nodes</th><td>{node_acc} (place MLP trained on {trained}; {cats} categories, majority guess {base})</td></tr>
<tr><th>place of images</th><td>{img_acc} (the same MLP on the frames of {held})</td></tr>
<tr><th>localization of {held}</th><td>TOP-1 {top1}, TOP-{k} {topk} ({localized} frames with a node within λ; guessing gives {c1}, {ck})</td></tr>
</table>
<h2>The map</h2>
<p>Nodes coloured by the place the MLP reads off their consolidated features, edges in black, the two mapped
runs as faint lines. Click a node for what it holds (its place, objects and frames), search an object class, or
pick a frame of {held} to see where it was localized (<a href="map.html">open the map on its own</a>).</p>
<iframe id="viewer" src="map.html" title="the interactive map" onload="this.setAttribute('data-loaded', '1')"></iframe>
<p>The same map as a static figure (<code>map.png</code>), rooms shaded by their true category:</p>
<img id="map" src="map.png" width="{mw}" height="{mh}" alt="the topological map over the trajectories"
 onload="this.setAttribute('data-loaded', this.naturalWidth)">
<h2>Example frames ({held})</h2>
<div class="frames">
"#,
        nodes = s.nodes,
        edges = s.edges,
        mapped = esc(&s.mapped.join(" + ")),
        node_acc = pct(s.node_accuracy),
        trained = esc(&s.trained_on),
        cats = s.categories,
        base = pct(s.majority_baseline),
        img_acc = pct(s.image_accuracy),
        held = esc(&s.held_out),
        top1 = pct(s.top1),
        k = s.k,
        topk = pct(s.topk),
        localized = s.localized,
        c1 = pct(s.top1_chance),
        ck = pct(s.topk_chance),
        mw = map_size.0,
        mh = map_size.1,
    );
    for (src, caption) in frames {
        let _ = writeln!(
            h,
            "<figure><img src=\"{}\" width=\"320\" height=\"240\" alt=\"\"><figcaption>{}</figcaption></figure>",
            esc(src),
            esc(caption)
        );
    }
    h.push_str("</div>\n<h2>Time per stage</h2>\n<table>\n");
    for (stage, secs) in &s.stages {
        let _ = writeln!(h, "<tr><th>{}</th><td>{secs:.1} s</td></tr>", esc(stage));
    }
    h.push_str(
        "</table>\n<h2>Nodes</h2>\n<table>\n<tr><th>node</th><th>position (m)</th><th>true place (most frames won)</th>\
         <th>predicted place</th><th>top objects (the network's classification layer on c<sub>j</sub>)</th></tr>\n",
    );
    for (j, node) in report.nodes.iter().enumerate() {
        let p = report.map.node(j).position;
        let objects: Vec<String> = node
            .objects
            .iter()
            .map(|(name, prob)| format!("{} {prob:.2}", esc(name)))
            .collect();
        let _ = writeln!(
            h,
            "<tr><td>{j}</td><td>{:.1}, {:.1}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            p[0],
            p[1],
            esc(&node.truth),
            esc(&node.predicted),
            objects.join("; ")
        );
    }
    h.push_str("</table>\n</body></html>\n");
    h
}
