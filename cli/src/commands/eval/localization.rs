//! `topomap eval localization`: the paper's Section IV-F (Table V) (see [`topomap_eval::localization`]).

use std::path::PathBuf;

use anyhow::Result;
use topomap::io::bad_input;
use topomap::mapper::{Params, DEFAULT_SLOPE};
use topomap_eval::harness;
use topomap_eval::localization::{self, Config, Variant};

use crate::flags::ParamArgs;

/// Localize every frame of each held-out sequence on a map of the area's other sequences (Table V).
///
/// Runs PM (the method) and PM−VH (habituation off) at every image replication IR, and prints TOP-1 and TOP-k
/// accuracy as mean(std) over the runs.
///
/// Example: topomap eval localization --data ../shared/data/cold --runs 10 --ir 0,20,40
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Folder of sequences named <lab>_seq<N>_<condition><k>.csv (feature tables).
    #[arg(long, value_name = "DIR")]
    pub data: PathBuf,
    /// Runs per area, 1 to 1000, each with its own random order of the sequences and its own replicated frames.
    #[arg(long, default_value_t = 10)]
    pub runs: u64,
    /// Seed of the random orders and replicated frames.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Image replication: how many extra copies of each replicated frame (one experiment per value).
    #[arg(long, value_delimiter = ',', default_value = "0,20,40")]
    pub ir: Vec<usize>,
    /// The share of each map-building sequence's frames that is replicated, in [0, 1].
    #[arg(long, default_value_t = 0.1)]
    pub replicated: f64,
    /// k of TOP-k, 1 to 1000 (TOP-1 is always reported).
    #[arg(long, default_value_t = 5)]
    pub top: usize,
    /// The slope s of the relevance weights, Eq. (8); > 0.
    #[arg(long, default_value_t = DEFAULT_SLOPE)]
    pub slope: f32,
    /// Print JSON (the results page's report) instead of a table.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub params: ParamArgs,
}

pub fn run(args: Args) -> Result<()> {
    if args.params.no_habituation {
        return Err(bad_input!(
            "--no-habituation: eval localization runs both PM and PM-VH (habituation off) already; drop the flag"
        ));
    }
    topomap::limits::check("--runs", args.runs, topomap::limits::RUNS)?;
    topomap::limits::check("--top", args.top, topomap::limits::TOP)?;
    let cfg = Config {
        data: Some(args.data.display().to_string()),
        params: args.params.apply(Params::default())?,
        slope: args.slope,
        top: args.top,
        replicated: args.replicated,
        irs: args.ir.clone(),
        variants: vec![Variant::Pm, Variant::PmVh],
        runs: args.runs,
        seed: args.seed,
    };
    cfg.check()?;
    let areas = super::folder_areas(&args.data)?;
    let report = localization::run(&areas, &cfg)?;
    harness::warn_if_degenerate(&areas);
    super::print(args.json, &report, || Ok(report.table()))
}
