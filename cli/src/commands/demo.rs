//! `topomap demo`: the whole pipeline on the built-in building, with nothing to download.
//!
//! Renders the world's runs as COLD sequences, extracts GoogLeNet features, builds a map from two runs, trains
//! the place MLP on one of them, classifies the nodes, localizes the held-out run, lists each node's objects,
//! prints a summary and writes `demo-report/` with the map in the viewer (`topomap view`'s page): all of it
//! [`topomap::demo::run`]; this command parses its flags and prints the summary.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Result;
use topomap::demo::{self, Summary, DEFAULT_FRAMES, EXTRACT_STAGE};
use topomap::io::features::Precision;
use topomap::model::Backbone;

/// Run the whole pipeline on a built-in, procedurally generated office building and write a report.
///
/// Renders three runs through six kinds of room (two mapped, one held out) as COLD sequences, extracts
/// GoogLeNet features (the pretrained weights from `topomap weights download` if present, else random ones;
/// EfficientNet-Lite0's with --backbone efficientnet-lite0 or its weights),
/// builds the map, trains the place MLP, classifies the nodes, localizes the held-out run, lists each node's
/// objects, prints a summary and writes DIR/index.html (open it in a browser).
///
/// Example: topomap demo --frames 600 --output demo-report
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Frames over all runs, 90 to 20,000 (≈ 0.1 m apart at the default; fewer frames are spread farther apart).
    #[arg(long, default_value_t = DEFAULT_FRAMES)]
    pub frames: usize,
    /// Seed of the world: furniture, colours, routes, sensor noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The report folder: a new folder, or an earlier report, which is replaced atomically.
    #[arg(long, short, default_value = "demo-report", value_name = "DIR")]
    pub output: PathBuf,
    /// Replace the --output folder even when it is not an earlier report, with everything in it.
    #[arg(long)]
    pub force: bool,
    /// Keep the rendered world: its runs as COLD sequence folders in DIR (a new folder).
    #[arg(long, value_name = "DIR")]
    pub write_world: Option<PathBuf>,
    /// Only write the world (with --write-world), run nothing.
    #[arg(long, requires = "write_world")]
    pub world_only: bool,
    /// The network's weights [default: the file of --backbone in the data folder (`topomap weights download`
    /// writes GoogLeNet's), else random weights].
    #[arg(long, value_name = "FILE")]
    pub weights: Option<PathBuf>,
    /// The network: googlenet or efficientnet-lite0 [default: the one --weights holds, else googlenet].
    #[arg(long, value_name = "NAME")]
    pub backbone: Option<Backbone>,
    /// Threads for rendering and the network, 1 to 256 [default: all cores].
    #[arg(long)]
    pub threads: Option<usize>,
    /// How the network's convolution weights are stored: fp32, or bf16 (half the memory; features within a
    /// cosine of 0.999 of fp32's).
    #[arg(long, value_name = "fp32|bf16", default_value = "fp32")]
    pub precision: Precision,
}

pub fn run(args: Args) -> Result<()> {
    let opts = demo::Options {
        frames: args.frames,
        seed: args.seed,
        output: args.output,
        force: args.force,
        write_world: args.write_world,
        world_only: args.world_only,
        weights: args.weights,
        backbone: args.backbone,
        threads: args.threads,
        precision: args.precision,
    };
    match demo::run(&opts)? {
        Some(written) => print_summary(&written.summary, &written.report),
        None => Ok(()),
    }
}

fn print_summary(s: &Summary, output: &Path) -> Result<()> {
    let mut out = crate::stdout::buffered()?;
    let runs: Vec<String> = s.runs.iter().map(|(n, k)| format!("{n} {k}")).collect();
    writeln!(out, "frames          {} ({})", s.frames, runs.join(", "))?;
    writeln!(
        out,
        "map             {} nodes, {} edges (from {})",
        s.nodes,
        s.edges,
        s.mapped.join(" + ")
    )?;
    writeln!(
        out,
        "place accuracy  nodes {:.3}, images {:.3} ({} categories, majority guess {:.3})",
        s.node_accuracy, s.image_accuracy, s.categories, s.majority_baseline
    )?;
    writeln!(
        out,
        "localization    TOP-1 {:.3}, TOP-{} {:.3} ({} frames of {}; guessing: {:.3}, {:.3})",
        s.top1, s.k, s.topk, s.localized, s.held_out, s.top1_chance, s.topk_chance
    )?;
    let stages: Vec<String> = s
        .stages
        .iter()
        .map(|(n, t)| format!("{n} {t:.1} s"))
        .collect();
    if let Some((_, t)) = s.stages.iter().find(|(n, _)| n == EXTRACT_STAGE) {
        let rate = s.frames as f64 / t;
        writeln!(
            out,
            "{:<15} {rate:.1} images/s ({} weights)",
            s.backbone, s.precision
        )?;
    }
    writeln!(out, "time            {}", stages.join(", "))?;
    writeln!(
        out,
        "report          {}",
        output.join("index.html").display()
    )?;
    out.flush()?;
    Ok(())
}
