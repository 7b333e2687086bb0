//! `topomap eval places-over-time`: the paper's Section IV-E (Fig. 4) — node accuracy as the map grows (see
//! [`topomap::eval::places_over_time`]).

use std::path::PathBuf;

use anyhow::Result;
use topomap::eval::figure::Format;
use topomap::eval::harness;
use topomap::eval::places_over_time::{self, Config, PlacesOverTime};
use topomap::eval::{Experiment, Grouping};
use topomap::io::{bad_input, status};
use topomap::semantics::classify::single_threaded_candle;

use super::places::CommonArgs;

/// Node accuracy after each sequence fed to one map, for each training sequence (the paper's Fig. 4).
///
/// Example: topomap eval places-over-time --data ../shared/data/cold --runs 10 --plot fig4.svg
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
    /// The label column to learn and score.
    #[arg(long, default_value = "place")]
    pub label: String,
    /// Also draw the figure: `.svg` or `.png`.
    #[arg(long, value_name = "FILE")]
    pub plot: Option<PathBuf>,
}

pub fn run(args: Args) -> Result<()> {
    single_threaded_candle();
    let places = args.common.config(&args.label)?;
    if let Some(plot) = &args.plot {
        if Format::of(plot).is_none() {
            return Err(bad_input!(
                "--plot {}: the figure must be .svg or .png",
                plot.display()
            ));
        }
    }
    let areas = harness::keep_labelled(args.common.areas(Grouping::Areas)?, &places.label);
    let cfg = Config {
        places,
        plot: args.plot.as_ref().map(|p| p.display().to_string()),
    };
    let report = PlacesOverTime::run(&areas, &cfg)?;
    harness::warn_if_degenerate(&areas);
    if let Some(plot) = &args.plot {
        places_over_time::write_plot(&report, plot)?;
        status!("wrote {}", plot.display());
    }
    args.common.eval.print::<PlacesOverTime>(&report)
}
