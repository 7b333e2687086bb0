//! `topomap eval …`: the paper's experiments (Section IV) on any dataset the project reads. Each subcommand
//! turns its flags into the config of one [`Experiment`], runs it and prints its report; the flags every
//! experiment shares are [`EvalArgs`].

use std::path::{Path, PathBuf};

use anyhow::Result;
use topomap::eval::harness::{self, Area, Grouping};
use topomap::eval::Experiment;
use topomap::io::bad_input;

use crate::inputs;

pub mod localization;
pub mod objects;
pub mod places;
pub mod places_over_time;
pub mod render;
pub mod rooms;
pub mod topology;
pub mod tune;

/// Run one of the paper's experiments.
///
/// Example: topomap eval topology --data ../shared/data/cold --runs 10 --seed 0
#[derive(Debug, clap::Subcommand)]
pub enum Eval {
    Topology(topology::Args),
    Places(places::Args),
    PlacesOverTime(places_over_time::Args),
    Rooms(rooms::Args),
    Objects(objects::Args),
    Localization(localization::Args),
    Tune(tune::Args),
    Render(render::Args),
}

pub fn run(eval: Eval) -> Result<()> {
    match eval {
        Eval::Topology(args) => topology::run(args),
        Eval::Places(args) => places::run(args),
        Eval::PlacesOverTime(args) => places_over_time::run(args),
        Eval::Rooms(args) => rooms::run(args),
        Eval::Objects(args) => objects::run(args),
        Eval::Localization(args) => localization::run(args),
        Eval::Tune(args) => tune::run(args),
        Eval::Render(args) => render::run(args),
    }
}

/// Runs per area when `--runs` is not given (`eval tune` scores each sample with one run).
pub const RUNS: u64 = 10;

/// The flags every experiment takes: the data, its runs and seed, and how the report is printed.
#[derive(Debug, Clone, clap::Args)]
pub struct EvalArgs {
    /// Folder of sequences named <lab>_seq<N>_<condition><k> (.csv feature tables or .safetensors feature
    /// files), grouped into areas by their names.
    #[arg(long, value_name = "DIR")]
    pub data: Option<PathBuf>,
    /// Runs, 1 to 1000, each with its own random choices (orders of the sequences, replicated frames, the
    /// MLP's initial weights) [default: 10; `eval tune`: 1 per sample].
    #[arg(long)]
    pub runs: Option<u64>,
    /// Seed of the runs' random choices (and of `eval tune`'s samples) [default: 0].
    #[arg(long)]
    pub seed: Option<u64>,
    /// Print the report as one JSON object (experiment, settings, results, the paper's values: what `eval
    /// render` and the results page read) instead of a table.
    #[arg(long)]
    pub json: bool,
}

impl EvalArgs {
    /// `--data`, for an experiment that reads nothing else.
    pub fn data(&self) -> Result<&Path> {
        self.data
            .as_deref()
            .ok_or_else(|| bad_input!("give --data DIR"))
    }

    /// `--data` as the report names it.
    pub fn data_name(&self) -> Option<String> {
        self.data.as_ref().map(|d| d.display().to_string())
    }

    /// `--runs`, or `default`, within its range.
    pub fn runs(&self, default: u64) -> Result<u64> {
        let runs = self.runs.unwrap_or(default);
        topomap::limits::check("--runs", runs, topomap::limits::RUNS)?;
        Ok(runs)
    }

    /// `--seed`.
    pub fn seed(&self) -> u64 {
        self.seed.unwrap_or(0)
    }

    /// Refuses `--runs` and `--seed` for an experiment without random choices.
    pub fn no_runs(&self, experiment: &str) -> Result<()> {
        for (flag, given) in [
            ("--runs", self.runs.is_some()),
            ("--seed", self.seed.is_some()),
        ] {
            if given {
                return Err(bad_input!(
                    "{flag}: `eval {experiment}` has no random choices (one map per sequence, in capture order)"
                ));
            }
        }
        Ok(())
    }

    /// The paper's areas of the COLD-named feature tables and feature files in `--data`.
    pub fn folder_areas(&self) -> Result<Vec<Area>> {
        harness::load_areas(
            harness::group(self.data()?, Grouping::Areas)?,
            |files: &[PathBuf]| files.iter().map(|p| inputs::load(p)).collect(),
        )
    }

    /// Prints a report of `E`: its JSON with `--json`, else its text.
    pub fn print<E: Experiment>(&self, report: &E::Report) -> Result<()> {
        if self.json {
            crate::outln!("{}", topomap::eval::report::json(report)?);
        } else {
            crate::out!("{}", E::text(report));
        }
        Ok(())
    }
}
