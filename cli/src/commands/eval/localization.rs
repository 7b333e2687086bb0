//! `topomap eval localization`: the paper's Section IV-F (Table V) (see [`topomap::eval::localization`]).

use anyhow::Result;
use topomap::eval::harness;
use topomap::eval::localization::{Config, Localization, Variant};
use topomap::eval::Experiment;
use topomap::io::bad_input;
use topomap::mapper::{Params, DEFAULT_SLOPE};

use super::EvalArgs;
use crate::flags::ParamArgs;

/// Localize every frame of each held-out sequence on a map of the area's other sequences (Table V).
///
/// Runs PM (the method) and PM−VH (habituation off) at every image replication IR, and prints TOP-1 and TOP-k
/// accuracy as mean(std) over the runs.
///
/// Example: topomap eval localization --data ../shared/data/cold --runs 10 --ir 0,20,40
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub eval: EvalArgs,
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
    #[command(flatten)]
    pub params: ParamArgs,
}

pub fn run(args: Args) -> Result<()> {
    if args.params.no_habituation {
        return Err(bad_input!(
            "--no-habituation: eval localization runs both PM and PM-VH (habituation off) already; drop the flag"
        ));
    }
    let runs = args.eval.runs(super::RUNS)?;
    topomap::limits::check("--top", args.top, topomap::limits::TOP)?;
    let cfg = Config {
        data: args.eval.data_name(),
        params: args.params.apply(Params::default())?,
        slope: args.slope,
        top: args.top,
        replicated: args.replicated,
        irs: args.ir.clone(),
        variants: vec![Variant::Pm, Variant::PmVh],
        runs,
        seed: args.eval.seed(),
    };
    cfg.check()?;
    let areas = args.eval.folder_areas()?;
    let report = Localization::run(&areas, &cfg)?;
    harness::warn_if_degenerate(&areas);
    args.eval.print::<Localization>(&report)
}
