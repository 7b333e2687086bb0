//! `topomap eval rooms`: the paper's Table IV — the room a node lies in, read off its consolidated features
//! (see [`topomap::eval::rooms`]).

use anyhow::Result;
use topomap::eval::harness;
use topomap::eval::{Experiment, Grouping, Rooms};
use topomap::semantics::classify::single_threaded_candle;

use super::places::CommonArgs;

/// Rooms of the map's nodes (PM) and of the images (IMAGES), k-fold by sequence on each lab's path 2.
///
/// Example: topomap eval rooms --data ../shared/data/cold --runs 10 --seed 1
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
    /// The label column to learn and score.
    #[arg(long, default_value = "room")]
    pub label: String,
}

pub fn run(args: Args) -> Result<()> {
    single_threaded_candle();
    let cfg = args.common.config(&args.label)?;
    let areas = harness::keep_labelled(args.common.areas(Grouping::PathTwo)?, &cfg.label);
    let report = Rooms::run(&areas, &cfg)?;
    harness::warn_if_degenerate(&areas);
    args.common.eval.print::<Rooms>(&report)
}
