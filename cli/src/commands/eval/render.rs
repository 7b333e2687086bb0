//! `topomap eval render`: experiment reports (`topomap eval … --json`) as markdown sections, in the paper's
//! table layouts — what `scripts/results.sh` assembles into `docs/results.md`.

use std::path::{Path, PathBuf};

use anyhow::Result;
use serde_json::Value;

use super::{localization, objects, places, places_over_time, rooms, topology, tune};
use topomap_io::atomic::write_atomic;
use topomap_io::bad_input;
use topomap_io::error::bad;

/// Renders one experiment's report as a markdown section.
type Renderer = fn(&Value) -> Result<String>;

/// The experiments this build renders, by the `"experiment"` of their report.
const RENDERERS: [(&str, Renderer); 7] = [
    ("topology", topology::markdown),
    ("objects", objects::markdown),
    ("places", places::markdown),
    ("places-over-time", places_over_time::markdown),
    ("rooms", rooms::markdown),
    ("localization", localization::markdown),
    ("tune", tune::markdown),
];

/// Render experiment reports (the JSON of `topomap eval … --json`) as markdown, one section per file.
///
/// Example: topomap eval render docs/results/topology.json docs/results/localization.json -o sections.md
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Report files, rendered in the order given.
    #[arg(required = true, value_name = "FILE.json")]
    pub reports: Vec<PathBuf>,
    /// Write the markdown here (atomically) instead of to stdout.
    #[arg(long, short, value_name = "FILE.md")]
    pub output: Option<PathBuf>,
}

pub fn run(args: Args) -> Result<()> {
    let sections = args
        .reports
        .iter()
        .map(|path| section(path))
        .collect::<Result<Vec<String>>>()?;
    // Sections end with a table or a paragraph: a blank line between them keeps each heading a heading.
    let text = sections
        .iter()
        .map(|section| format!("{}\n", section.trim_end()))
        .collect::<Vec<_>>()
        .join("\n");
    match &args.output {
        Some(path) => write_atomic(path, |out| Ok(out.write_all(text.as_bytes())?)),
        None => {
            crate::out!("{text}");
            Ok(())
        }
    }
}

/// One report file as markdown; every problem is bad input naming the file (and the key).
pub fn section(path: &Path) -> Result<String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| bad_input!("{}: cannot read: {e}", path.display()))?;
    let report: Value = serde_json::from_str(&text)
        .map_err(|e| bad_input!("{}:{}: not JSON: {e}", path.display(), e.line()))?;
    let experiment = report
        .get("experiment")
        .and_then(Value::as_str)
        .ok_or_else(|| {
            bad_input!(
                "{}: no string `experiment` at the top level: not a report of `topomap eval … --json`",
                path.display()
            )
        })?;
    let Some((_, render)) = RENDERERS.iter().find(|(name, _)| *name == experiment) else {
        let known: Vec<&str> = RENDERERS.iter().map(|(name, _)| *name).collect();
        return Err(bad_input!(
            "{}: no renderer for experiment `{experiment}` in this build (it renders: {})",
            path.display(),
            known.join(", ")
        ));
    };
    render(&report).map_err(|e| bad(e.context(path.display().to_string())))
}
