//! `topomap eval places`: the paper's Section IV-D (Table III) (see [`topomap::eval::places`]), and the flags
//! `eval rooms` and `eval places-over-time` share with it.

use std::path::PathBuf;

use anyhow::Result;
use topomap::classifier::mlp::TrainConfig;
use topomap::eval::harness::{self, Area, Grouping};
use topomap::eval::places::{Config, Places, DEFAULT_EPOCHS, DEFAULT_HIDDEN, DEFAULT_LR};
use topomap::eval::Experiment;
use topomap::io::bad_input;
use topomap::mapper::Params;
use topomap::semantics::classify::single_threaded_candle;

use super::EvalArgs;
use crate::flags::ParamArgs;
use crate::inputs::{self, InputArgs};

/// Place categories of the map's nodes (PM) and of the images (IMAGES), k-fold by sequence per area.
///
/// Example: topomap eval places --data ../shared/data/cold --runs 10 --seed 1
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
    /// The label column to learn and score.
    #[arg(long, default_value = "place")]
    pub label: String,
}

/// The data, runs and settings every classification experiment takes.
#[derive(Debug, Clone, clap::Args)]
pub struct CommonArgs {
    #[command(flatten)]
    pub eval: EvalArgs,
    /// One area and its sequences, `AREA=FILE[,FILE…]` (any input `map` reads; relative to --data when given);
    /// repeat for several areas. Replaces the grouping by name.
    #[arg(long, value_name = "AREA=FILES")]
    pub sequences: Vec<String>,
    #[command(flatten)]
    pub mlp: MlpArgs,
    #[command(flatten)]
    pub params: ParamArgs,
    #[command(flatten)]
    pub sources: InputArgs,
}

/// The place MLP's training settings, fixed for every run. The defaults converge on the COLD data's 18-d object
/// scores: 100 epochs at 0.03 reach the training accuracy of 3,000 at 0.01 (within 0.005).
#[derive(Debug, Clone, clap::Args)]
pub struct MlpArgs {
    /// Training epochs per model (each one Adam step on the whole training set).
    #[arg(long, default_value_t = DEFAULT_EPOCHS)]
    pub epochs: usize,
    /// Hidden units.
    #[arg(long, default_value_t = DEFAULT_HIDDEN)]
    pub hidden: usize,
    /// Adam's learning rate.
    #[arg(long, default_value_t = DEFAULT_LR)]
    pub lr: f64,
    /// Feed the raw features to the MLP instead of standardizing each dimension.
    #[arg(long)]
    pub no_standardize: bool,
}

impl MlpArgs {
    /// The training configuration; its seed is replaced per model.
    pub fn config(&self) -> TrainConfig {
        TrainConfig {
            hidden: self.hidden,
            lr: self.lr,
            epochs: self.epochs,
            seed: 0,
            standardize: !self.no_standardize,
        }
    }
}

impl CommonArgs {
    /// The experiment's config for the label column `label`, after checking the flags' ranges.
    pub fn config(&self, label: &str) -> Result<Config> {
        let mlp = &self.mlp;
        let runs = self.eval.runs(super::RUNS)?;
        topomap::limits::check("--epochs", mlp.epochs, topomap::limits::EPOCHS)?;
        topomap::limits::check("--hidden", mlp.hidden, topomap::limits::HIDDEN)?;
        if !(mlp.lr.is_finite() && mlp.lr > 0.0) {
            return Err(bad_input!("--lr {}: must be a positive number", mlp.lr));
        }
        Ok(Config {
            data: self.eval.data_name(),
            label: label.to_string(),
            params: self.params.apply(Params::default())?,
            mlp: mlp.config(),
            runs,
            seed: self.eval.seed(),
        })
    }

    /// The areas the flags name: `--sequences` as given, else `--data` grouped by `grouping`; read with the
    /// input flags (image datasets through the network).
    pub fn areas(&self, grouping: Grouping) -> Result<Vec<Area>> {
        let groups = if self.sequences.is_empty() {
            let dir = self
                .eval
                .data
                .as_deref()
                .ok_or_else(|| bad_input!("give --data DIR or --sequences AREA=FILES"))?;
            harness::group(dir, grouping)?
        } else {
            harness::parse_sequences(&self.sequences, self.eval.data.as_deref())?
        };
        harness::load_areas(groups, |files: &[PathBuf]| {
            inputs::load_all(files, &self.sources)
        })
    }
}

pub fn run(args: Args) -> Result<()> {
    single_threaded_candle();
    let cfg = args.common.config(&args.label)?;
    let areas = harness::keep_labelled(args.common.areas(Grouping::Areas)?, &cfg.label);
    let report = Places::run(&areas, &cfg)?;
    harness::warn_if_degenerate(&areas);
    args.common.eval.print::<Places>(&report)
}
