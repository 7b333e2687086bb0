//! `topomap eval topology`: the paper's Section IV-B — how well the nodes cover the trajectories (see
//! [`topomap::eval::topology`]).

use anyhow::Result;
use topomap::eval::topology::{Config, Topology};
use topomap::eval::Experiment;
use topomap::mapper::Params;

use super::EvalArgs;
use crate::flags::ParamArgs;

/// How well a map's nodes cover its input positions (the paper's Section IV-B), per area.
///
/// Example: topomap eval topology --data ../shared/data/cold --runs 10 --seed 1
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub eval: EvalArgs,
    #[command(flatten)]
    pub params: ParamArgs,
}

pub fn run(args: Args) -> Result<()> {
    let cfg = Config {
        runs: args.eval.runs(super::RUNS)?,
        data: args.eval.data_name(),
        params: args.params.apply(Params::default())?,
        seed: args.eval.seed(),
    };
    let areas = args.eval.folder_areas()?;
    args.eval.print::<Topology>(&Topology::run(&areas, &cfg)?)
}
