//! `topomap localize`: where on the map was each image taken? Eqs. (7)–(10), the adaptive distance that
//! weighs each feature by its relevance at the node.

use std::io::Write;
use std::path::PathBuf;

use anyhow::Result;
use serde::Serialize;
use topomap::semantics::localize::{accuracy, localize, Accuracy, Query};

use crate::inputs;
use crate::inputs::InputArgs;
use topomap::io::mapfile;

pub use topomap::mapper::DEFAULT_SLOPE;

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

#[derive(Serialize)]
struct Report<'a> {
    queries: &'a [Query],
    accuracy: Accuracy,
}

pub fn run(args: Args) -> Result<()> {
    topomap::limits::check("--top", args.top, topomap::limits::TOP)?;
    let (map, extras) = mapfile::load_with(&args.map)?;
    let frames = inputs::load_all(std::slice::from_ref(&args.input), &args.sources)?.remove(0);
    topomap::io::provenance::check_same(
        &format!("--map {}", args.map.display()),
        extras.provenance.as_ref(),
        &format!("--input {}", args.input.display()),
        frames.provenance.as_ref(),
    )?;
    frames.warn_if_degenerate();
    let queries = localize(&map, &frames, args.top, args.slope)?;
    let acc = accuracy(&queries, args.top);
    let mut out = crate::stdout::buffered()?;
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
            let image = topomap::io::error::terminal_text(&q.image);
            writeln!(out, "{}\t{image}\t{}", q.frame, top.join(" "))?;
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
