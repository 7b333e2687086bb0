//! `topomap info`: what an input holds, as `ros2 bag info` shows a bag.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::Result;
use serde_json::{json, Value};

use crate::inputs::{self, InputArgs};
use crate::outln;
use topomap::io::dataset::{self, InputKind};
use topomap::io::features::robot_error;
use topomap::io::frames::LABEL_COLUMNS;
use topomap::io::robot;

/// Describe an input: its kind, frames, time range, position extent and labels; for robot data the frames that
/// will get a pose (and why the others will not), for a bag its topics with their types and message counts, and
/// the image topic and pose source topomap would use; for a map file (`.map`) its nodes, edges, steps,
/// parameters, provenance and checkpoint.
///
/// Reads no images and needs no weights. Exits with code 2 if the input cannot be read; a bag whose topics
/// cannot be chosen is described, with the reason; a damaged recording is described for what is intact, with a
/// warning line for each kind of damage.
///
/// Example: topomap info run.bag --json
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Any input `topomap map --input` accepts.
    #[arg(value_name = "INPUT")]
    pub input: PathBuf,
    /// One JSON object on stdout instead of text.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub inputs: InputArgs,
}

pub fn run(args: Args) -> Result<()> {
    let is_map = args
        .input
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("map"));
    let info = if is_map {
        describe_map(&args)?
    } else {
        describe_input(&args)?
    };
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&info)?);
    } else {
        print_text(&info)?;
    }
    Ok(())
}

/// A map file: what `topomap map` wrote.
fn describe_map(args: &Args) -> Result<Value> {
    let (map, extras) = topomap::io::mapfile::load_with(&args.input)?;
    let dims = map.position_dims();
    Ok(json!({
        "input": args.input.display().to_string(),
        "kind": "map file",
        "nodes": map.len(),
        "edges": map.edges().count(),
        "steps": map.steps(),
        "feature_dims": map.feature_dims(),
        "position_extent": extent(map.positions().chunks(dims.max(1)).map(<[f64]>::to_vec), dims),
        "params": serde_json::to_value(map.params())?,
        "provenance": extras.provenance.as_ref().map(serde_json::to_value).transpose()?,
        "checkpoint": extras.checkpoint.as_ref().map(serde_json::to_value).transpose()?,
    }))
}

fn describe_input(args: &Args) -> Result<Value> {
    let kind = args.inputs.kind(&args.input)?;
    let info = if kind.is_robot() {
        describe_robot(args, kind)?
    } else {
        describe_frames(args, kind)?
    };
    Ok(info)
}

/// Robot data: the reader's description, and the extent of the poses it would place the images on.
fn describe_robot(args: &Args, kind: InputKind) -> Result<Value> {
    let opts = args.inputs.robot_options()?;
    let info = robot::describe(&args.input, &opts).map_err(robot_error)?;
    // A damaged recording is described for what is intact, with a warning line for each kind of damage.
    topomap::io::source::warn_damage(&info.damage);
    for note in &info.notes {
        topomap::io::status!("{}: {note}", args.input.display());
    }
    let intact = robot::Options {
        skip_bad: true,
        ..opts.clone()
    };
    // The poses are one small pass, and which frames get one a pass over the image stamps (no image is
    // decoded); a bag whose topics cannot be chosen has none to show.
    let (extent, posed, skipped) = match robot::open(&args.input, &intact) {
        Ok(frames) => {
            let extent = extent(
                frames
                    .trajectory()
                    .samples()
                    .iter()
                    .map(|s| s.position.to_vec()),
                3,
            );
            let mut frames = frames.without_images();
            let posed = frames.by_ref().filter(Result::is_ok).count();
            let s = frames.skipped();
            let skipped = json!({
                "before_first": s.before_first,
                "after_last": s.after_last,
                "gap": s.gap,
                "bad": s.bad,
                "summary": s.summary(opts.max_pose_gap),
            });
            (extent, json!(posed), skipped)
        }
        Err(_) => (Value::Null, Value::Null, Value::Null),
    };
    let frames = match &info.image_topic {
        Some(topic) => info
            .topics
            .iter()
            .find(|t| &t.name == topic)
            .map(|t| t.count),
        None if !matches!(info.kind, robot::SourceKind::Ros1Bag)
            && info.topics.first().is_some_and(|t| t.name == "images") =>
        {
            Some(info.topics[0].count)
        }
        None => None,
    };
    Ok(json!({
        "input": args.input.display().to_string(),
        "kind": kind.name(),
        "files": info.files.iter().map(|f| f.display().to_string()).collect::<Vec<_>>(),
        "frames": frames,
        "posed_frames": posed,
        "skipped": skipped,
        "time_range": info.time_range.map(|(a, b)| [a, b]),
        "position_extent": extent,
        "topics": info.topics.iter().map(|t| json!({
            "name": t.name,
            "type": t.type_name,
            "count": t.count,
        })).collect::<Vec<_>>(),
        "image_topic": info.image_topic,
        "pose_source": info.pose_source,
        "problems": info.problems,
        "damage": info.damage.iter().map(|d| json!({
            "file": d.path.display().to_string(),
            "offset": d.offset,
            "what": d.what,
            "ends_file": d.ends_file,
            "count": d.count,
        })).collect::<Vec<_>>(),
        "labels": {},
    }))
}

/// Feature tables and files, COLD folders and manifests: read whole (no images decoded).
fn describe_frames(args: &Args, kind: InputKind) -> Result<Value> {
    let (frames, dims, feature_dims, positions, labels, provenance) = if kind.has_images() {
        let data = dataset::read_with(&args.input, &args.inputs.read_options()?)?;
        let n = data.images.len();
        (
            n,
            data.position_dims,
            None,
            data.positions,
            data.labels,
            None,
        )
    } else {
        let f = inputs::load(&args.input)?;
        let provenance = f
            .provenance
            .as_ref()
            .map(serde_json::to_value)
            .transpose()?;
        (
            f.len(),
            f.position_dims,
            Some(f.feature_dims),
            f.positions,
            f.labels,
            provenance,
        )
    };
    let time_range = labels.get("t").and_then(|t| {
        let t: Vec<f64> = t.iter().filter_map(|v| v.parse().ok()).collect();
        let lo = t.iter().copied().reduce(f64::min)?;
        let hi = t.iter().copied().reduce(f64::max)?;
        Some([lo, hi])
    });
    Ok(json!({
        "input": args.input.display().to_string(),
        "kind": kind.name(),
        "frames": frames,
        "time_range": time_range,
        "position_extent": extent(positions.chunks(dims).map(<[f64]>::to_vec), dims),
        "feature_dims": feature_dims,
        "provenance": provenance,
        "labels": label_summary(&labels),
        "columns": labels.keys().filter(|k| !LABEL_COLUMNS.contains(&k.as_str())).collect::<Vec<_>>(),
    }))
}

/// Per label column, its distinct values and how often each occurs.
fn label_summary(labels: &BTreeMap<String, Vec<String>>) -> Value {
    labels
        .iter()
        .filter(|(k, _)| LABEL_COLUMNS.contains(&k.as_str()))
        .map(|(k, v)| {
            let mut counts: BTreeMap<&str, usize> = BTreeMap::new();
            for value in v {
                *counts.entry(value).or_default() += 1;
            }
            (k.clone(), json!(counts))
        })
        .collect::<serde_json::Map<_, _>>()
        .into()
}

/// `{"x": [min, max], "y": …}` over the first `dims` coordinates, or null without positions.
fn extent(positions: impl Iterator<Item = Vec<f64>>, dims: usize) -> Value {
    let mut range: Vec<Option<(f64, f64)>> = vec![None; dims];
    for p in positions {
        for (r, &v) in range.iter_mut().zip(&p) {
            *r = Some(r.map_or((v, v), |(lo, hi)| (lo.min(v), hi.max(v))));
        }
    }
    if range.iter().any(Option::is_none) {
        return Value::Null;
    }
    ["x", "y", "z"]
        .iter()
        .zip(range.into_iter().flatten())
        .map(|(axis, (lo, hi))| (axis.to_string(), json!([lo, hi])))
        .collect::<serde_json::Map<_, _>>()
        .into()
}

/// The description as `ros2 bag info` lays it out, written to stdout in one go.
fn print_text(info: &Value) -> Result<()> {
    use std::fmt::Write;
    let mut text = String::new();
    let out = &mut text;
    let field = |name: &str| &info[name];
    writeln!(
        out,
        "Input:          {}",
        field("input").as_str().unwrap_or_default()
    )?;
    writeln!(
        out,
        "Kind:           {}",
        field("kind").as_str().unwrap_or_default()
    )?;
    if let Some(files) = field("files").as_array() {
        for (i, f) in files.iter().enumerate() {
            let label = if i == 0 { "Files:" } else { "" };
            writeln!(out, "{label:<15} {}", f.as_str().unwrap_or_default())?;
        }
    }
    if let Some(n) = field("nodes").as_u64() {
        writeln!(out, "Nodes:          {n}")?;
        writeln!(
            out,
            "Edges:          {}",
            field("edges").as_u64().unwrap_or(0)
        )?;
        writeln!(
            out,
            "Steps:          {}",
            field("steps").as_u64().unwrap_or(0)
        )?;
        writeln!(out, "Parameters:     {}", field("params"))?;
        if let Some(c) = field("checkpoint").as_object() {
            let inputs = c["inputs"].as_array().map_or(0, Vec::len);
            let (input, frame) = (
                c["input"].as_u64().unwrap_or(0),
                c["frame"].as_u64().unwrap_or(0),
            );
            let at = if input as usize >= inputs {
                format!("every one of its {inputs} inputs fed")
            } else {
                format!("input {} of {inputs}, item {frame}", input + 1)
            };
            writeln!(out, "Run record:     {at}")?;
        }
    } else {
        match field("frames").as_u64() {
            Some(n) => writeln!(out, "Frames:         {n}")?,
            None => writeln!(out, "Frames:         unknown (no image topic chosen)")?,
        }
    }
    if let Some(posed) = field("posed_frames").as_u64() {
        let why = field("skipped")["summary"].as_str().unwrap_or_default();
        writeln!(out, "With a pose:    {posed} ({why})")?;
    }
    if let Some([a, b]) = field("time_range").as_array().map(Vec::as_slice) {
        let (a, b) = (a.as_f64().unwrap_or(0.0), b.as_f64().unwrap_or(0.0));
        writeln!(
            out,
            "Time:           {} .. {} ({} s)",
            seconds(a, b),
            seconds(b, b),
            seconds(b - a, b)
        )?;
    }
    if let Some(extent) = field("position_extent").as_object() {
        let text: Vec<String> = extent
            .iter()
            .map(|(axis, r)| {
                let lo = r[0].as_f64().unwrap_or(0.0);
                let hi = r[1].as_f64().unwrap_or(0.0);
                format!("{axis} {lo:.3} .. {hi:.3}")
            })
            .collect();
        writeln!(out, "Positions (m):  {}", text.join(", "))?;
    }
    if let Some(d) = field("feature_dims").as_u64() {
        writeln!(out, "Feature dims:   {d}")?;
    }
    if let Some(p) = field("provenance").as_object() {
        writeln!(out, "Provenance:     {}", Value::Object(p.clone()))?;
    }
    if let Some(labels) = field("labels").as_object() {
        for (name, counts) in labels {
            let n = counts.as_object().map_or(0, |c| c.len());
            writeln!(out, "Labels:         {name} ({n} values)")?;
        }
    }
    if let Some(columns) = field("columns").as_array().filter(|c| !c.is_empty()) {
        let names: Vec<&str> = columns.iter().filter_map(Value::as_str).collect();
        writeln!(out, "Columns:        {}", names.join(", "))?;
    }
    if let Some(topics) = field("topics").as_array() {
        let image = field("image_topic").as_str();
        let pose = field("pose_source").as_str();
        let width = topics
            .iter()
            .filter_map(|t| t["name"].as_str())
            .map(str::len)
            .max()
            .unwrap_or(0);
        for (i, t) in topics.iter().enumerate() {
            let name = t["name"].as_str().unwrap_or_default();
            let used = if Some(name) == image {
                "  <- images"
            } else if pose.is_some_and(|p| p == name || p.split(' ').next() == Some(name)) {
                "  <- poses"
            } else {
                ""
            };
            let label = if i == 0 { "Topics:" } else { "" };
            writeln!(
                out,
                "{label:<15} {name:<width$}  {:>6} msgs  {}{used}",
                t["count"].as_u64().unwrap_or(0),
                t["type"].as_str().unwrap_or_default()
            )?;
        }
        if kind_is_bag(info) {
            writeln!(out, "Image topic:    {}", image.unwrap_or("none chosen"))?;
        }
        writeln!(out, "Pose source:    {}", pose.unwrap_or("none chosen"))?;
    }
    if let Some(problems) = field("problems").as_array() {
        for p in problems {
            writeln!(out, "Problem:        {}", p.as_str().unwrap_or_default())?;
        }
    }
    crate::out!("{text}");
    Ok(())
}

/// Seconds `t` with the digits stamps of the size of `of` hold: nanoseconds where f64 keeps them (stamps of 1.7e9
/// s keep about 6 decimals), at least milliseconds, trailing zeros dropped beyond them: `0.0004`,
/// `1700000000.050`.
fn seconds(t: f64, of: f64) -> String {
    let whole = t.abs().max(of.abs()).max(1.0).log10().floor() as usize + 1;
    let decimals = 15usize.saturating_sub(whole).clamp(3, 9);
    let text = format!("{t:.decimals$}");
    let (int, frac) = text.split_once('.').unwrap_or((&text, ""));
    let kept = frac.trim_end_matches('0');
    let kept = &frac[..kept.len().max(3).min(frac.len())];
    format!("{int}.{kept}")
}

fn kind_is_bag(info: &Value) -> bool {
    info["kind"]
        .as_str()
        .is_some_and(|k| k == InputKind::Ros1Bag.name() || k == InputKind::Ros2Bag.name())
}

#[cfg(test)]
mod tests {
    use super::seconds;

    #[test]
    fn seconds_keep_the_digits_their_stamps_hold() {
        // Sub-millisecond stamps near 0 keep their digits; stamps of 1.7e9 s five decimals, trailing zeros cut
        // to milliseconds (f64 holds about 15.9 significant digits: 10 before the point leave 5).
        assert_eq!(seconds(0.0004, 0.0004), "0.0004");
        assert_eq!(seconds(0.000_000_123, 0.5), "0.000000123");
        assert_eq!(seconds(1_700_000_000.05, 1_700_000_002.0), "1700000000.050");
        assert_eq!(seconds(2.299_999_714, 1_700_000_002.25), "2.300");
        assert_eq!(seconds(12.5, 12.5), "12.500");
    }
}
