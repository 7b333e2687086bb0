//! The one trait every experiment implements: a name, what it runs with, a typed report that serializes to the
//! JSON `topomap eval … --json` prints and reads back from it (`eval render`), and the report's markdown.
//!
//! A new experiment is one module with one `impl Experiment` and one line in [`crate::report::RENDERERS`].

use anyhow::Result;
use serde::de::DeserializeOwned;
use serde::Serialize;

/// One of the paper's experiments (Section IV).
pub trait Experiment {
    /// The subcommand's name (`topomap eval NAME`), and the `"experiment"` of its report.
    const NAME: &'static str;
    /// What it runs on: areas of sequences ([`crate::Area`]), or sequences one by one.
    type Input: ?Sized;
    /// What it runs with besides the data.
    type Config;
    /// What it reports.
    type Report: Serialize + DeserializeOwned;

    /// Runs the experiment.
    fn run(input: &Self::Input, cfg: &Self::Config) -> Result<Self::Report>;

    /// The report as a markdown section of the results page, in the paper's table layout.
    fn markdown(report: &Self::Report) -> String;

    /// The report as the command prints it without `--json`: its markdown section, unless the experiment has a
    /// terminal table of its own.
    fn text(report: &Self::Report) -> String {
        Self::markdown(report)
    }
}
