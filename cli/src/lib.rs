//! The `topomap` command line as a library, so that fuzz targets and benchmarks reach its file readers.
//!
//! The binary (`main.rs`) only parses arguments and dispatches to [`commands`].

/// Atomic file writes: a temporary file beside the target, fsync, rename.
pub mod atomic;
/// COLD sequence names and the areas the paper groups them into.
pub mod cold;
/// One module per subcommand: its clap arguments and its `run`.
pub mod commands;
/// COLD image folders and CSV manifests: which image files make up a dataset.
pub mod dataset;
/// `topomap demo`'s procedural building, its rendered runs, and the report.
pub mod demo;
/// Bad input (exit code 2) versus other failures (exit code 1).
pub mod error;
/// Feature files (`topomap-features`) and the extraction pipeline that writes them.
pub mod features;
/// Frames: positions, features and labels read from feature tables or feature files.
pub mod frames;
/// The `--input` arguments shared by commands that read frames.
pub mod inputs;
/// Map files (`topomap-map`): one safetensors file with a JSON header.
pub mod mapfile;
/// Where topomap keeps its data (weights) on this machine.
pub mod paths;
/// Progress bars and status lines on stderr, only on a terminal.
pub mod progress;
/// A deterministic safetensors writer (sorted header, byte-identical for equal inputs).
pub mod safetensors_file;
/// Ctrl-C as a request to stop and save; file-size limits as write errors.
pub mod signals;
/// Results on standard output: a failed write is an error, a closed pipe a quiet end.
pub mod stdout;
