//! The `topomap` command line as a library, so that its end-to-end tests and benchmarks reach its commands.
//!
//! The binary (`main.rs`) only parses arguments and dispatches to [`commands`]; what the commands do is the
//! facade's (`topomap`): files and datasets are `topomap::io`'s.
// The arguments' doc comments are their `--help` text, where `<lab>_seq<N>.csv` is meant literally.
#![allow(rustdoc::invalid_html_tags)]

/// One module per subcommand: its clap arguments and its `run`.
pub mod commands;
/// Flags several commands share: the mapper's parameters, the thread count, the runs and model of nodes.
pub mod flags;
/// The `--input` arguments shared by commands that read frames.
pub mod inputs;
/// Results on standard output: a failed write is an error, a closed pipe a quiet end.
pub mod stdout;
