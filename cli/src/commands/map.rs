//! `topomap map`: build (or continue) a topological map from inputs fed in the order given.

use std::path::{Path, PathBuf};

use anyhow::Result;

use crate::flags::ParamArgs;
use crate::inputs;
use crate::inputs::InputArgs;
use topomap::io::status;

/// Build a topological map from inputs fed in the order given.
///
/// Ctrl-C stops after the current step and writes the map so far (exit code 130); `--resume` continues it.
///
/// Example: topomap map --input freiburg_seq1_cloudy1.csv --input freiburg_seq2_cloudy1.csv --output fr.map
///
/// Example: topomap map -i seq1.csv -i seq2.csv -o fr.map --checkpoint-every 1000    (after a crash, add: --resume fr.map)
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Input frames: a feature table (CSV with x, y[, z] and feature columns), a feature file from `extract`,
    /// or an image dataset (with --weights). Repeat to feed several in order.
    #[arg(long = "input", short, required = true, value_name = "FILE")]
    pub inputs: Vec<PathBuf>,
    /// Continue this saved map instead of starting an empty one (its parameters are kept). A checkpoint
    /// (--checkpoint-every, Ctrl-C) continues where its run stopped, given the same inputs; it may be --output.
    #[arg(long, value_name = "MAP")]
    pub resume: Option<PathBuf>,
    /// Where to write the map (written atomically).
    #[arg(long, short, value_name = "MAP")]
    pub output: PathBuf,
    /// Also write the map to --output every N mapping steps, with the input position reached, so that a crashed
    /// run can be continued with --resume.
    #[arg(long, value_name = "N")]
    pub checkpoint_every: Option<u64>,
    #[command(flatten)]
    pub params: ParamArgs,
    #[command(flatten)]
    pub sources: InputArgs,
}

pub fn run(args: Args) -> Result<()> {
    args.sources.refuse_labels("topomap map")?;
    let opts = topomap::MapOptions {
        output: args.output.clone(),
        resume: args.resume,
        params: args.params.overrides(),
        checkpoint_every: args.checkpoint_every,
    };
    let weights: Vec<&Path> = args.sources.weights.as_deref().into_iter().collect();
    let run = topomap::MapRun::new(args.inputs.clone(), &weights, opts)?;
    // Open every input before mapping, so that a bad file fails before any work; images are extracted as
    // they are mapped, a chunk at a time.
    let net = inputs::Network::default();
    let sources = inputs::open_all(&args.inputs, &args.sources, &net)?;
    let mapped = run.run(sources, &mut topomap::run::Terminal::new("mapping")?)?;
    status!(
        "{} frames -> {} nodes, {} edges: {}",
        mapped.fed,
        mapped.nodes,
        mapped.edges,
        args.output.display()
    );
    Ok(())
}
