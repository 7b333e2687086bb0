//! `topomap eval objects`: the paper's Section IV-C — do the nodes still name the objects their images show?
//! (see [`topomap::eval::objects`]).

use std::path::PathBuf;

use anyhow::Result;
use topomap::eval::objects::{self, Config, Objects};
use topomap::eval::Experiment;
use topomap::io::bad_input;
use topomap::mapper::Params;

use super::EvalArgs;
use crate::flags::ParamArgs;
use crate::inputs::{self, InputArgs};

/// Labels of the nodes against labels of their images (Sec. IV-C), for PM and PM−VP.
///
/// Needs GoogLeNet's 1024-d features (feature files from `topomap extract`, or image datasets with --weights)
/// and GoogLeNet's weights for its classification layer. Every feature table (.csv) and feature file
/// (.safetensors) in --data is one sequence, mapped once in capture order: no runs, no seed.
///
/// Example: topomap eval objects --data features/ --weights googlenet.safetensors --json
#[derive(Debug, clap::Args)]
#[command(mut_arg("runs", |a| a.hide(true)), mut_arg("seed", |a| a.hide(true)))]
pub struct Args {
    #[command(flatten)]
    pub eval: EvalArgs,
    /// More sequences (any input: feature file, feature table, image dataset); repeat.
    #[arg(long = "input", short, value_name = "FILE")]
    pub inputs: Vec<PathBuf>,
    #[command(flatten)]
    pub params: ParamArgs,
    #[command(flatten)]
    pub sources: InputArgs,
}

pub fn run(args: Args) -> Result<()> {
    args.eval.no_runs(Objects::NAME)?;
    let mut paths = match &args.eval.data {
        Some(dir) => objects::sequence_files(dir)?,
        None => Vec::new(),
    };
    paths.extend(args.inputs.iter().cloned());
    if paths.is_empty() {
        return Err(bad_input!("give --data DIR or --input FILE"));
    }
    let params = args.params.apply(Params::default())?;
    let sequences = inputs::load_all(&paths, &args.sources)?;
    // The features are checked before the weights are read: a wrong input fails without them.
    objects::check_features(&sequences)?;
    let (head, _) = topomap::semantics::nodes::load_head(
        args.sources.weights.as_deref(),
        args.sources.backbone,
        "eval objects",
    )?;
    let cfg = Config {
        data: args.eval.data_name(),
        params,
        head,
    };
    args.eval.print::<Objects>(&Objects::run(&sequences, &cfg)?)
}
