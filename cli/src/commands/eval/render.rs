//! `topomap eval render`: experiment reports (`topomap eval … --json`) as markdown sections, in the paper's
//! table layouts — what `scripts/results.sh` assembles into `docs/results.md`.

use std::path::PathBuf;

use anyhow::Result;
use topomap::eval::report;
use topomap::io::atomic::write_atomic;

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
        .map(|path| report::section(path))
        .collect::<Result<Vec<String>>>()?;
    let text = report::join_sections(&sections);
    match &args.output {
        Some(path) => write_atomic(path, |out| Ok(out.write_all(text.as_bytes())?)),
        None => {
            crate::out!("{text}");
            Ok(())
        }
    }
}
