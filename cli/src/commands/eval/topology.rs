//! `topomap eval topology`: the paper's Section IV-B — how well the nodes cover the trajectories (see
//! [`topomap_eval::topology`]).

use std::path::PathBuf;

use anyhow::Result;
use topomap::mapper::Params;
use topomap_eval::topology::{self, Config};

use crate::flags::ParamArgs;

/// How well a map's nodes cover its input positions (the paper's Section IV-B), per area.
///
/// Example: topomap eval topology --data ../shared/data/cold --runs 10 --seed 1
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Folder of sequences named <lab>_seq<N>_<condition><k>.csv (feature tables).
    #[arg(long, value_name = "DIR")]
    pub data: PathBuf,
    /// Runs per area, 1 to 1000, each with its own random order of the sequences.
    #[arg(long, default_value_t = 10)]
    pub runs: u64,
    /// Seed of the random orders.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Print JSON (the results page's report: settings, an object per area, the paper's values) instead of a
    /// table.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub params: ParamArgs,
}

pub fn run(args: Args) -> Result<()> {
    topomap::limits::check("--runs", args.runs, topomap::limits::RUNS)?;
    let cfg = Config {
        data: Some(args.data.display().to_string()),
        params: args.params.apply(Params::default())?,
        runs: args.runs,
        seed: args.seed,
    };
    let areas = super::folder_areas(&args.data)?;
    let report = topology::run(&areas, &cfg)?;
    super::print(args.json, &report, || Ok(report.table()))
}
