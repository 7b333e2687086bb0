//! `topomap`: topological semantic maps from a robot's camera images (Sousa & Bassani).
//!
//! Results go to stdout, progress and diagnostics to stderr. Errors are printed once as `topomap: …`; bad input
//! exits with code 2, any other failure with code 1.

use std::process::ExitCode;

use clap::{Parser, Subcommand};
use topomap::io::{error, progress, signals};
use topomap_cli::{commands, stdout};

/// Topological semantic maps from a robot's camera images, after Sousa & Bassani, "Topological Semantic Mapping
/// by Consolidation of Deep Visual Features".
#[derive(Debug, Parser)]
#[command(
    name = "topomap",
    version,
    about,
    propagate_version = true,
    after_help = "Environment: TOPOMAP_MAX_ISA=avx2 or =baseline runs the network on the kernels of a lesser \
                  CPU (AVX2 and FMA, or the portable loops), to measure them or to rule them out; unset or \
                  avx512, it uses every kernel this CPU has."
)]
struct Cli {
    /// No progress bars or status lines on stderr (errors are still printed).
    #[arg(long, short, global = true)]
    quiet: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    Demo(commands::demo::Args),
    Extract(commands::extract::Args),
    Info(commands::info::Args),
    Map(commands::map::Args),
    Live(commands::live::Args),
    Export(commands::export::Args),
    Plot(commands::plot::Args),
    View(commands::view::Args),
    Localize(commands::localize::Args),
    TrainPlaces(commands::places::TrainArgs),
    Classify(commands::places::ClassifyArgs),
    Objects(commands::objects::ObjectsArgs),
    Find(commands::objects::FindArgs),
    #[command(subcommand)]
    Eval(commands::eval::Eval),
    #[command(subcommand)]
    Weights(commands::weights::Weights),
}

/// Notes a standard output closed at start (`topomap export … >&-`), which Rust's runtime would hide: it runs
/// from `.init_array`, before the runtime reopens a closed descriptor on `/dev/null`.
#[cfg(target_os = "linux")]
#[used]
#[link_section = ".init_array"]
static NOTE_CLOSED_STDOUT: extern "C" fn() = {
    extern "C" fn note() {
        // SAFETY: F_GETFD only reads the descriptor table.
        if unsafe { libc::fcntl(libc::STDOUT_FILENO, libc::F_GETFD) } == -1 {
            topomap::io::atomic::note_stdout_closed();
        }
    }
    note
};

fn main() -> ExitCode {
    signals::ignore_file_size_limit_signal();
    if let Err(err) = signals::handle_ctrl_c() {
        eprintln!("topomap: {err:#}");
        return ExitCode::from(1);
    }
    let cli = Cli::parse();
    progress::set_quiet(cli.quiet);
    let result = match cli.command {
        Command::Demo(args) => commands::demo::run(args),
        Command::Extract(args) => commands::extract::run(args),
        Command::Info(args) => commands::info::run(args),
        Command::Map(args) => commands::map::run(args),
        Command::Live(args) => commands::live::run(args),
        Command::Export(args) => commands::export::run(args),
        Command::Plot(args) => commands::plot::run(args),
        Command::View(args) => commands::view::run(args),
        Command::Localize(args) => commands::localize::run(args),
        Command::TrainPlaces(args) => commands::places::train(args),
        Command::Classify(args) => commands::places::classify(args),
        Command::Objects(args) => commands::objects::objects(args),
        Command::Find(args) => commands::objects::find(args),
        Command::Eval(eval) => commands::eval::run(eval),
        Command::Weights(cmd) => commands::weights::run(cmd),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) if stdout::is_broken_pipe(&err) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("topomap: {}", error::terminal_text(&error::message(&err)));
            if signals::is_interrupted(&err) {
                ExitCode::from(signals::EXIT_INTERRUPTED)
            } else if error::is_bad_input(&err) {
                ExitCode::from(2)
            } else {
                ExitCode::from(1)
            }
        }
    }
}
