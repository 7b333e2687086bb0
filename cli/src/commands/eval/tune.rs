//! `topomap eval tune`: Latin hypercube sampling of the method's parameters, scored by one of the experiments
//! (see [`topomap::eval::tune`]).

use anyhow::Result;
use topomap::eval::harness;
use topomap::eval::tune::{self, Config, Dim, Objective, Options, Tune};
use topomap::eval::Experiment;
use topomap::mapper::Params;
use topomap::semantics::classify::single_threaded_candle;

use super::EvalArgs;

/// Search the method's parameters by Latin hypercube sampling, scoring each sample by an experiment.
///
/// Ranges are `LO:HI`; α, τ and s are sampled on a log scale (LO > 0), γ and β linearly. The default τ range is
/// the paper's, for GoogLeNet features; other features need their own (squared feature distances of the 18-d
/// COLD object scores are mostly below 1: try --tau 0.001:1).
///
/// Example: topomap eval tune --data ../shared/data/cold --samples 32 --objective localization-top1 --tau 0.001:1
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub eval: EvalArgs,
    /// N, the number of samples (and of strata per parameter), 1 to 10,000.
    #[arg(long, default_value_t = 20)]
    pub samples: usize,
    /// What to maximize.
    #[arg(long, value_enum, default_value_t = ObjectiveArg::LocalizationTop1)]
    pub objective: ObjectiveArg,
    /// Range of α, log scale.
    #[arg(long, value_name = "LO:HI", value_parser = parse_range, default_value = "0.001:0.1")]
    pub alpha: (f64, f64),
    /// Range of τ, log scale.
    #[arg(long, value_name = "LO:HI", value_parser = parse_range, default_value = "1:100")]
    pub tau: (f64, f64),
    /// Range of γ, linear.
    #[arg(long, value_name = "LO:HI", value_parser = parse_range, default_value = "0.001:0.999")]
    pub gamma: (f64, f64),
    /// Range of β, linear.
    #[arg(long, value_name = "LO:HI", value_parser = parse_range, default_value = "0.001:0.999")]
    pub beta: (f64, f64),
    /// Range of the slope s of Eq. (8), log scale.
    #[arg(long, value_name = "LO:HI", value_parser = parse_range, default_value = "0.001:0.1")]
    pub slope: (f64, f64),
    /// λ, not sampled.
    #[arg(long)]
    pub lambda: Option<f64>,
    /// Image replication of the localization objectives (see `eval localization`).
    #[arg(long, default_value_t = 0)]
    pub ir: usize,
    /// Share of replicated frames of the localization objectives.
    #[arg(long, default_value_t = 0.1)]
    pub replicated: f64,
    /// Tune PM−VP (persistence off).
    #[arg(long)]
    pub no_persistence: bool,
    /// Tune PM−VH (habituation off; τ then has no effect).
    #[arg(long)]
    pub no_habituation: bool,
}

/// What a sample is scored by; higher is better. Each value is one [`Objective`] of the eval crate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ObjectiveArg {
    /// TOP-1 accuracy of `eval localization` (PM), averaged over the areas.
    LocalizationTop1,
    /// TOP-5 accuracy of `eval localization` (PM), averaged over the areas.
    LocalizationTop5,
    /// Overall node accuracy of `eval places` (PM, the MLP at `eval places`' defaults), averaged over the
    /// areas. The slope s does not enter it.
    Places,
}

impl From<ObjectiveArg> for Objective {
    fn from(arg: ObjectiveArg) -> Objective {
        match arg {
            ObjectiveArg::LocalizationTop1 => Objective::LocalizationTop1,
            ObjectiveArg::LocalizationTop5 => Objective::LocalizationTop5,
            ObjectiveArg::Places => Objective::Places,
        }
    }
}

/// Parses `LO:HI`.
pub fn parse_range(text: &str) -> Result<(f64, f64), String> {
    let (lo, hi) = text
        .split_once(':')
        .ok_or_else(|| format!("`{text}`: expected LO:HI, e.g. 0.001:0.1"))?;
    let num = |s: &str| {
        s.trim()
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("`{text}`: `{s}` is not a finite number"))
    };
    let (lo, hi) = (num(lo)?, num(hi)?);
    if lo > hi {
        return Err(format!("`{text}`: LO is above HI"));
    }
    Ok((lo, hi))
}

pub fn run(args: Args) -> Result<()> {
    topomap::limits::check("--samples", args.samples, topomap::limits::SAMPLES)?;
    // The experiment's runs, the same for every sample.
    let runs = args.eval.runs(1)?;
    let objective = Objective::from(args.objective);
    if objective == Objective::Places {
        single_threaded_candle();
    }
    let defaults = Params::default();
    let base = Params {
        lambda: args.lambda.unwrap_or(defaults.lambda),
        persistence: !args.no_persistence,
        habituation: !args.no_habituation,
        ..defaults
    };
    let dims = [
        ("alpha", args.alpha, true),
        ("tau", args.tau, true),
        ("gamma", args.gamma, false),
        ("beta", args.beta, false),
        ("slope", args.slope, true),
    ]
    .map(|(name, (lo, hi), log)| Dim { name, lo, hi, log });
    let cfg = Config {
        data: args.eval.data_name(),
        dims,
        samples: args.samples,
        objective,
        options: Options {
            base,
            runs,
            seed: args.eval.seed(),
            ir: args.ir,
            replicated: args.replicated,
        },
    };
    // Ranges are checked before the data is read, so a typo fails at once.
    base.validate().map_err(topomap::io::error::bad)?;
    tune::check_ranges(&cfg.dims, base)?;
    let areas = args.eval.folder_areas()?;
    let report = Tune::run(&areas, &cfg)?;
    harness::warn_if_degenerate(&areas);
    args.eval.print::<Tune>(&report)
}

#[cfg(test)]
mod tests {
    use clap::ValueEnum;

    use super::*;

    #[test]
    fn ranges_parse_and_bad_ones_say_why() {
        assert_eq!(parse_range("0.01:1"), Ok((0.01, 1.0)));
        assert!(parse_range("1:0.1").unwrap_err().contains("LO is above HI"));
        assert!(parse_range("0.1").unwrap_err().contains("expected LO:HI"));
        assert!(parse_range("a:1")
            .unwrap_err()
            .contains("`a` is not a finite number"));
    }

    /// The names users type are the names the eval crate prints and reports.
    #[test]
    fn objective_flags_are_the_objectives_names() {
        for arg in ObjectiveArg::value_variants() {
            let typed = arg.to_possible_value().unwrap();
            assert_eq!(typed.get_name(), Objective::from(*arg).name());
        }
    }
}
