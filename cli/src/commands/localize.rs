//! `topomap localize`: where on the map was each image taken? Eqs. (7)–(10), the adaptive distance that
//! weighs each feature by its relevance at the node.

use std::io::Write;
use std::path::PathBuf;

use anyhow::Result;
use serde::Serialize;
use topomap_mapper::{Localizer, Map};

use crate::commands::map::check_dims;
use crate::inputs;
use crate::inputs::InputArgs;
use topomap_io::error::bad;
use topomap_io::frames::Frames;
use topomap_io::mapfile;

pub use topomap_mapper::DEFAULT_SLOPE;

/// Localize every frame of an input on a map: its top-k nodes by activation (Eqs. 7–10).
///
/// With positions in the input, also prints TOP-1 and TOP-k accuracy: a frame is localized correctly when a
/// node within λ of its capture position is among its top nodes.
///
/// Example: topomap localize --map freiburg.map --input ../shared/data/cold/freiburg_seq2_cloudy2.csv --top 5
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The map file.
    #[arg(long, value_name = "MAP")]
    pub map: PathBuf,
    /// The frames to localize: a feature table, a feature file, or an image dataset (with --weights).
    #[arg(long, short, value_name = "FILE")]
    pub input: PathBuf,
    /// How many nodes to list per frame, 1 to 1000.
    #[arg(long, default_value_t = 5)]
    pub top: usize,
    /// The slope s of the relevance weights, Eq. (8); > 0.
    #[arg(long, default_value_t = DEFAULT_SLOPE)]
    pub slope: f32,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub sources: InputArgs,
}

/// One frame's answer.
#[derive(Debug, Serialize)]
pub struct Query {
    pub frame: usize,
    pub image: String,
    pub position: Vec<f64>,
    /// Top nodes as (node, activation), best first.
    pub top: Vec<(usize, f32)>,
    /// The nodes within λ of the frame's position: the right answers.
    pub truth: Vec<usize>,
}

/// TOP-1 and TOP-k accuracy over the frames that have a node within λ.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Accuracy {
    pub top1: f64,
    pub topk: f64,
    pub k: usize,
    /// Frames with a node within λ (the others cannot be localized correctly and are not counted).
    pub evaluated: usize,
    pub frames: usize,
}

#[derive(Serialize)]
struct Report<'a> {
    queries: &'a [Query],
    accuracy: Accuracy,
}

pub fn run(args: Args) -> Result<()> {
    crate::limits::check("--top", args.top, crate::limits::TOP)?;
    let map = mapfile::load(&args.map)?;
    let frames = inputs::load_all(std::slice::from_ref(&args.input), &args.sources)?.remove(0);
    frames.warn_if_degenerate();
    let queries = localize(&map, &frames, args.top, args.slope)?;
    let acc = accuracy(&queries, args.top);
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    if args.json {
        serde_json::to_writer(
            &mut out,
            &Report {
                queries: &queries,
                accuracy: acc,
            },
        )?;
        writeln!(out)?;
    } else {
        writeln!(out, "frame\timage\ttop nodes (node:activation)")?;
        for q in &queries {
            let top: Vec<String> = q.top.iter().map(|(j, a)| format!("{j}:{a:.4}")).collect();
            writeln!(out, "{}\t{}\t{}", q.frame, q.image, top.join(" "))?;
        }
        writeln!(
            out,
            "TOP-1 {:.4}  TOP-{} {:.4}  ({} of {} frames have a node within λ)",
            acc.top1, acc.k, acc.topk, acc.evaluated, acc.frames
        )?;
    }
    out.flush()?;
    Ok(())
}

/// Localizes every frame on `map`.
pub fn localize(map: &Map, frames: &Frames, k: usize, slope: f32) -> Result<Vec<Query>> {
    check_dims(map, frames)?;
    let localizer = Localizer::new(map, slope).map_err(bad)?;
    let tops = localizer.top_k(&frames.features, k).map_err(bad)?;
    Ok(tops
        .into_iter()
        .enumerate()
        .map(|(frame, top)| Query {
            frame,
            image: frames.images[frame].clone(),
            position: frames.position(frame).to_vec(),
            top,
            truth: map
                .nodes_within_lambda(frames.position(frame))
                .into_iter()
                .map(|(j, _)| j)
                .collect(),
        })
        .collect())
}

/// TOP-1 and TOP-k accuracy of `queries`.
pub fn accuracy(queries: &[Query], k: usize) -> Accuracy {
    let evaluated: Vec<&Query> = queries.iter().filter(|q| !q.truth.is_empty()).collect();
    let hit = |q: &&Query, n: usize| q.top.iter().take(n).any(|(j, _)| q.truth.contains(j));
    let rate = |n: usize| {
        if evaluated.is_empty() {
            0.0
        } else {
            evaluated.iter().filter(|q| hit(q, n)).count() as f64 / evaluated.len() as f64
        }
    };
    Accuracy {
        top1: rate(1),
        topk: rate(k),
        k,
        evaluated: evaluated.len(),
        frames: queries.len(),
    }
}
