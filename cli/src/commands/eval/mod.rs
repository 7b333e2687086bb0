//! `topomap eval …`: the paper's experiments (Section IV) on any dataset the project reads. Each subcommand
//! turns its flags into a `topomap_eval` config, runs the experiment and prints or writes its report.

use std::path::{Path, PathBuf};

use anyhow::Result;
use topomap_eval::harness::{self, Area, Grouping};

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

/// The paper's areas of the COLD-named feature tables and feature files in `data`.
pub fn folder_areas(data: &Path) -> Result<Vec<Area>> {
    harness::load_areas(
        harness::group(data, Grouping::Areas)?,
        |files: &[PathBuf]| files.iter().map(|p| inputs::load(p)).collect(),
    )
}

/// Prints a report: its JSON, or its human-readable form.
pub fn print(
    json: bool,
    report: &impl serde::Serialize,
    text: impl FnOnce() -> Result<String>,
) -> Result<()> {
    if json {
        crate::outln!("{}", topomap_eval::report::json(report)?);
    } else {
        crate::out!("{}", text()?);
    }
    Ok(())
}
