//! Latin hypercube sampling of the method's parameters, scored by one of the experiments.
//!
//! The paper tuned α, τ, γ, β and the slope s per experiment by Latin hypercube sampling (LHS), over the ranges
//! of its Table I. With N samples every parameter's range is cut into N strata of equal width — on a log scale
//! for α, τ and s, whose ranges span two orders of magnitude and whose effect is multiplicative, linearly for γ
//! and β, which are shares in ]0, 1[ — and each stratum of each parameter holds exactly one sample: sample i
//! takes stratum π_d(i) of parameter d, with an independent random permutation π_d per parameter and a uniform
//! position inside the stratum. All draws come from the seed.
//!
//! Every sample is scored by the objective (higher is better) on the same data, runs and seed, in parallel
//! over the cores; the best sample (ties: the lower index) is reported with the whole sample table.
//!
//! The topology experiment is not an objective: where nodes go depends on the positions and λ only, none of
//! the sampled parameters, so every sample would score the same.

use std::collections::BTreeMap;

use anyhow::Result;
use rand::seq::SliceRandom;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Deserializer, Serialize};
use topomap_io::error::bad;
use topomap_io::{bad_input, progress, status};
use topomap_mapper::{Params, DEFAULT_SLOPE};

use crate::experiment::Experiment;
use crate::harness::{run_rng, Area};
use crate::localization::{self, Variant};
use crate::paper::paper;
use crate::places;
use crate::report::Settings;

/// What a sample is scored by; higher is better. Adding an experiment is one variant and one arm of
/// [`Objective::score`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Objective {
    /// TOP-1 accuracy of `eval localization` (PM), averaged over the areas.
    LocalizationTop1,
    /// TOP-5 accuracy of `eval localization` (PM), averaged over the areas.
    LocalizationTop5,
    /// Overall node accuracy of `eval places` (PM, the MLP at `eval places`' defaults), averaged over the
    /// areas. The slope s does not enter it.
    Places,
}

impl Objective {
    /// Every objective.
    pub const ALL: [Objective; 3] = [
        Objective::LocalizationTop1,
        Objective::LocalizationTop5,
        Objective::Places,
    ];

    /// The name users type and reports hold: `localization-top1`, `localization-top5`, `places`.
    pub fn name(self) -> &'static str {
        match self {
            Objective::LocalizationTop1 => "localization-top1",
            Objective::LocalizationTop5 => "localization-top5",
            Objective::Places => "places",
        }
    }

    /// The score of `sample` on `areas`.
    pub fn score(self, areas: &[Area], sample: &Sample, opts: &Options) -> Result<f64> {
        let params = sample.params(opts.base)?;
        match self {
            Objective::LocalizationTop1 | Objective::LocalizationTop5 => {
                let cfg = localization::Config {
                    data: None,
                    params,
                    slope: sample.slope as f32,
                    top: 5,
                    replicated: opts.replicated,
                    irs: vec![opts.ir],
                    // habituation comes from `params`; Pm keeps it as it is there.
                    variants: vec![Variant::Pm],
                    runs: opts.runs,
                    seed: opts.seed,
                };
                let rows = localization::evaluate(areas, &cfg)?;
                let pick = |r: &localization::Row| {
                    if self == Objective::LocalizationTop1 {
                        r.top1
                    } else {
                        r.topk
                    }
                };
                Ok(rows.iter().map(pick).sum::<f64>() / rows.len() as f64)
            }
            Objective::Places => places::score(
                areas,
                "place",
                &params,
                &places::default_mlp(),
                opts.runs,
                opts.seed,
            ),
        }
    }
}

/// The settings every sample is scored with.
#[derive(Debug, Clone)]
pub struct Options {
    /// λ and the switches; α, τ, γ, β come from the sample.
    pub base: Params,
    /// Runs of the experiment per sample.
    pub runs: u64,
    /// Seed of the samples and of the experiment's random choices.
    pub seed: u64,
    /// Image replication of the localization objectives.
    pub ir: usize,
    /// Share of replicated frames of the localization objectives.
    pub replicated: f64,
}

/// The names of the sampled parameters, as their flags spell them.
pub const PARAMETERS: [&str; 5] = ["alpha", "tau", "gamma", "beta", "slope"];

/// One sampled parameter: its range and scale.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Dim {
    /// The parameter's name, as its flag spells it (`alpha`, …, `slope`: one of [`PARAMETERS`]).
    pub name: &'static str,
    /// The low end.
    pub lo: f64,
    /// The high end.
    pub hi: f64,
    /// Sampled on a log scale (else linearly).
    pub log: bool,
}

/// A range read back from a report: its name is one of [`PARAMETERS`], which a `Dim` holds as a `&'static str`.
impl<'de> Deserialize<'de> for Dim {
    fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Dim, D::Error> {
        #[derive(Deserialize)]
        struct Read {
            name: String,
            lo: f64,
            hi: f64,
            log: bool,
        }
        let Read { name, lo, hi, log } = Read::deserialize(d)?;
        let name = PARAMETERS
            .into_iter()
            .find(|p| *p == name)
            .ok_or_else(|| serde::de::Error::unknown_variant(&name, &PARAMETERS))?;
        Ok(Dim { name, lo, hi, log })
    }
}

impl Dim {
    /// The value at `u` ∈ [0, 1] along the range, linearly or on a log scale.
    pub fn value(&self, u: f64) -> f64 {
        if self.log {
            (self.lo.ln() + u * (self.hi.ln() - self.lo.ln())).exp()
        } else {
            self.lo + u * (self.hi - self.lo)
        }
        .clamp(self.lo, self.hi)
    }
}

/// One sample: a value per parameter.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    /// α.
    pub alpha: f64,
    /// τ.
    pub tau: f64,
    /// γ.
    pub gamma: f64,
    /// β.
    pub beta: f64,
    /// s of Eq. (8).
    pub slope: f64,
}

impl Sample {
    fn from_values(v: &[f64]) -> Sample {
        Sample {
            alpha: v[0],
            tau: v[1],
            gamma: v[2],
            beta: v[3],
            slope: v[4],
        }
    }

    /// `base` with this sample's α, τ, γ, β, validated.
    pub fn params(&self, base: Params) -> Result<Params> {
        let p = Params {
            alpha: self.alpha as f32,
            tau: self.tau as f32,
            gamma: self.gamma as f32,
            beta: self.beta as f32,
            ..base
        };
        p.validate().map_err(bad)?;
        Ok(p)
    }
}

/// `n` points of a Latin hypercube in [0, 1]^`dims`: row i, column d lies in stratum π_d(i) of [0, 1] cut
/// into `n` equal strata, with π_d a random permutation per column.
pub fn latin_hypercube(n: usize, dims: usize, rng: &mut ChaCha8Rng) -> Vec<Vec<f64>> {
    let mut points = vec![vec![0.0; dims]; n];
    for d in 0..dims {
        let mut strata: Vec<usize> = (0..n).collect();
        strata.shuffle(rng);
        for (point, &s) in points.iter_mut().zip(&strata) {
            let u: f64 = rng.random();
            point[d] = (s as f64 + u) / n as f64;
        }
    }
    points
}

/// `n` samples of `dims` by Latin hypercube sampling seeded with `seed`.
pub fn samples(dims: &[Dim; 5], n: usize, seed: u64) -> Vec<Sample> {
    // Stream u64::MAX: the experiment's runs use streams 0, 1, …
    let mut rng = run_rng(seed, u64::MAX);
    latin_hypercube(n, dims.len(), &mut rng)
        .iter()
        .map(|u| {
            let v: Vec<f64> = dims.iter().zip(u).map(|(d, &u)| d.value(u)).collect();
            Sample::from_values(&v)
        })
        .collect()
}

/// One scored sample.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Scored {
    /// The sample's index.
    pub index: usize,
    /// Its values.
    #[serde(flatten)]
    pub sample: Sample,
    /// Its score.
    pub score: f64,
}

/// What a search runs with.
#[derive(Debug, Clone)]
pub struct Config {
    /// The data folder as given, for the report.
    pub data: Option<String>,
    /// The sampled parameters' ranges: α, τ, γ, β, s.
    pub dims: [Dim; 5],
    /// N, the number of samples.
    pub samples: usize,
    /// What to maximize.
    pub objective: Objective,
    /// What every sample is scored with.
    pub options: Options,
}

/// The report of `eval tune`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Report {
    /// `tune`.
    pub experiment: String,
    /// What it ran with.
    pub settings: TuneSettings,
    /// Every sample, in sample order.
    pub samples: Vec<Scored>,
    /// The best sample.
    pub best: Scored,
    /// The paper's search ranges (Table I), by parameter.
    pub paper: BTreeMap<String, [f64; 2]>,
}

/// The settings of `eval tune`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TuneSettings {
    /// Data, sequences, runs, seed, λ and the switches.
    #[serde(flatten)]
    pub common: Settings,
    /// What was maximized.
    pub objective: Objective,
    /// N.
    pub samples: usize,
    /// The sampled ranges.
    pub ranges: [Dim; 5],
    /// Image replication of the localization objectives.
    pub ir: usize,
    /// Share of replicated frames of the localization objectives.
    pub replicated: f64,
}

/// Latin hypercube search of the method's parameters, scored by an experiment.
pub struct Tune;

impl Experiment for Tune {
    const NAME: &'static str = "tune";
    type Input = [Area];
    type Config = Config;
    type Report = Report;

    /// Checks the ranges, scores every sample on `areas`, and makes the report.
    fn run(areas: &[Area], cfg: &Config) -> Result<Report> {
        let opts = &cfg.options;
        opts.base.validate().map_err(bad)?;
        check_ranges(&cfg.dims, opts.base)?;
        let scored = tune(areas, &cfg.dims, cfg.samples, cfg.objective, opts)?;
        let best = best(&scored).clone();
        Ok(Report {
            experiment: Tune::NAME.to_string(),
            settings: TuneSettings {
                common: Settings::new(
                    cfg.data.as_deref(),
                    areas,
                    Some(opts.runs),
                    Some(opts.seed),
                    opts.base,
                )?,
                objective: cfg.objective,
                samples: cfg.samples,
                ranges: cfg.dims,
                ir: opts.ir,
                replicated: opts.replicated,
            },
            samples: scored,
            best,
            paper: paper().hyperparameter_ranges.clone(),
        })
    }

    fn markdown(report: &Report) -> String {
        markdown(report)
    }

    fn text(report: &Report) -> String {
        report.table()
    }
}

impl Report {
    /// The text table: every sample, then the best.
    pub fn table(&self) -> String {
        let mut out = format!(
            "{:>5} {:>10} {:>10} {:>8} {:>8} {:>10} {:>8}\n",
            "index", "alpha", "tau", "gamma", "beta", "slope", "score"
        );
        for s in &self.samples {
            out += &format!("{}\n", table_row(s));
        }
        out += &format!(
            "best ({}):\n{}\n",
            self.settings.objective.name(),
            table_row(&self.best)
        );
        out
    }
}

fn table_row(s: &Scored) -> String {
    let p = &s.sample;
    format!(
        "{:>5} {:>10.5} {:>10.4} {:>8.4} {:>8.4} {:>10.5} {:>8.4}",
        s.index, p.alpha, p.tau, p.gamma, p.beta, p.slope, s.score
    )
}

/// Refuses a range whose ends are not valid parameters, and log-scale ranges that do not start above 0.
pub fn check_ranges(dims: &[Dim; 5], base: Params) -> Result<()> {
    for d in dims {
        if d.log && d.lo <= 0.0 {
            return Err(bad_input!(
                "--{} {}:{}: sampled on a log scale, so LO must be > 0",
                d.name,
                d.lo,
                d.hi
            ));
        }
        for end in [d.lo, d.hi] {
            let mut v = [0.01, 1.0, 0.5, 0.1, DEFAULT_SLOPE as f64];
            v[dims.iter().position(|x| x.name == d.name).expect("own dim")] = end;
            let sample = Sample::from_values(&v);
            let valid = sample.params(base).is_ok() && (d.name != "slope" || end > 0.0);
            if !valid {
                return Err(bad_input!(
                    "--{} {}:{}: {end} is not a valid {}",
                    d.name,
                    d.lo,
                    d.hi,
                    d.name
                ));
            }
        }
    }
    Ok(())
}

/// Scores `n` Latin hypercube samples of `dims` in parallel, in sample order.
pub fn tune(
    areas: &[Area],
    dims: &[Dim; 5],
    n: usize,
    objective: Objective,
    opts: &Options,
) -> Result<Vec<Scored>> {
    let samples = samples(dims, n, opts.seed);
    status!("tune: {n} samples, objective {}", objective.name());
    let bar = progress::bar(n as u64, "tune samples");
    // The experiments scored below would draw bars and status lines of their own, one per sample at once:
    // this bar, made before, is the only one shown.
    progress::set_quiet(true);
    let scored = samples
        .into_par_iter()
        .enumerate()
        .map(|(index, sample)| {
            let score = objective.score(areas, &sample, opts)?;
            bar.inc(1);
            Ok(Scored {
                index,
                sample,
                score,
            })
        })
        .collect();
    bar.finish_and_clear();
    scored
}

/// The best sample: highest score, ties to the lower index.
pub fn best(scored: &[Scored]) -> &Scored {
    scored
        .iter()
        .reduce(|a, b| if b.score > a.score { b } else { a })
        .expect("at least one sample")
}

/// The report as a markdown section: the ranges, the best sample and the ten best.
fn markdown(report: &Report) -> String {
    let settings = &report.settings;
    let common = &settings.common;
    let mut md = format!(
        "## Parameter search (Latin hypercube sampling)\n\n\
         Data `{}`, {}-d features, {} samples scored by `{}` ({} runs, seed {}, IR = {}), λ = {}.\n\n\
         | parameter | range | scale | paper's range (Table I) |\n|---|---|---|---|\n",
        common.data.as_deref().unwrap_or_default(),
        common.feature_dims,
        settings.samples,
        settings.objective.name(),
        common.runs.unwrap_or_default(),
        common.seed.unwrap_or_default(),
        settings.ir,
        common.params.lambda,
    );
    for d in &settings.ranges {
        let paper = report
            .paper
            .get(d.name)
            .map_or("—".to_string(), |[lo, hi]| format!("[{lo}, {hi}]"));
        md.push_str(&format!(
            "| {} | [{}, {}] | {} | {paper} |\n",
            d.name,
            d.lo,
            d.hi,
            if d.log { "log" } else { "linear" }
        ));
    }
    let mut samples: Vec<&Scored> = report.samples.iter().collect();
    samples.sort_by(|a, b| b.score.total_cmp(&a.score));
    md.push_str("\nThe best samples, best first:\n\n| sample | α | τ | γ | β | s | score |\n|---|---|---|---|---|---|---|\n");
    for s in samples.iter().take(10) {
        let p = &s.sample;
        md.push_str(&format!(
            "| {} | {:.5} | {:.4} | {:.3} | {:.3} | {:.5} | {:.4} |\n",
            s.index, p.alpha, p.tau, p.gamma, p.beta, p.slope, s.score
        ));
    }
    md.push('\n');
    md
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;

    fn default_dims() -> [Dim; 5] {
        [
            ("alpha", (0.001, 0.1), true),
            ("tau", (1.0, 100.0), true),
            ("gamma", (0.001, 0.999), false),
            ("beta", (0.001, 0.999), false),
            ("slope", (0.001, 0.1), true),
        ]
        .map(|(name, (lo, hi), log)| Dim { name, lo, hi, log })
    }

    fn column(samples: &[Sample], d: usize) -> Vec<f64> {
        samples
            .iter()
            .map(|s| [s.alpha, s.tau, s.gamma, s.beta, s.slope][d])
            .collect()
    }

    #[test]
    fn log_and_linear_scales_by_hand() {
        let log = Dim {
            name: "tau",
            lo: 1.0,
            hi: 100.0,
            log: true,
        };
        // exp(ln 1 + 0.5 (ln 100 − ln 1)) = √100 = 10.
        approx::assert_relative_eq!(log.value(0.5), 10.0, epsilon = 1e-12);
        assert_eq!((log.value(0.0), log.value(1.0)), (1.0, 100.0));
        let lin = Dim {
            name: "gamma",
            lo: 0.001,
            hi: 0.999,
            log: false,
        };
        // 0.001 + 0.25 × 0.998 = 0.2505.
        approx::assert_relative_eq!(lin.value(0.25), 0.2505, epsilon = 1e-12);
    }

    proptest! {
        /// Each parameter's range, cut into n strata of equal width on its scale, holds exactly one sample per
        /// stratum: the i-th smallest value lies in stratum i. Every value lies within its range.
        #[test]
        fn every_stratum_of_every_parameter_holds_exactly_one_sample(n in 1usize..60, seed in any::<u64>()) {
            let dims = default_dims();
            let samples = samples(&dims, n, seed);
            prop_assert_eq!(samples.len(), n);
            for (d, dim) in dims.iter().enumerate() {
                let mut values = column(&samples, d);
                values.sort_by(f64::total_cmp);
                for (i, &v) in values.iter().enumerate() {
                    let (lo, hi) = (dim.value(i as f64 / n as f64), dim.value((i + 1) as f64 / n as f64));
                    let tol = 1e-12 * dim.hi;
                    prop_assert!(v >= lo - tol && v <= hi + tol, "{}: value {} of rank {} outside [{}, {}]", dim.name, v, i, lo, hi);
                    prop_assert!(v >= dim.lo && v <= dim.hi);
                }
            }
        }

        #[test]
        fn the_same_seed_gives_the_same_samples(n in 1usize..30, seed in any::<u64>()) {
            let dims = default_dims();
            prop_assert_eq!(samples(&dims, n, seed), samples(&dims, n, seed));
        }
    }

    #[test]
    fn another_seed_gives_other_samples() {
        let dims = default_dims();
        assert_ne!(samples(&dims, 8, 1), samples(&dims, 8, 2));
    }

    #[test]
    fn the_best_sample_is_the_highest_score_ties_to_the_lower_index() {
        let s = Sample {
            alpha: 0.01,
            tau: 1.0,
            gamma: 0.5,
            beta: 0.1,
            slope: 0.01,
        };
        let scored: Vec<Scored> = [0.5, 0.9, 0.9, 0.1]
            .iter()
            .enumerate()
            .map(|(index, &score)| Scored {
                index,
                sample: s,
                score,
            })
            .collect();
        assert_eq!(best(&scored).index, 1);
    }
}
