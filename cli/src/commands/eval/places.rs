//! `topomap eval places`: the paper's Section IV-D (Table III) — place categories read off the map's nodes —
//! and what `eval rooms` and `eval places-over-time` share with it: areas of labelled sequences, the MLP's
//! settings, and the true class of a node.
//!
//! Per area, k-fold by sequence: for each of the area's k sequences, the MLP is trained on every frame of the
//! other k − 1, a map is built from the held-out sequence alone (its frames in capture order), and every node of
//! that map is classified from its consolidated features c_j (PM). The same MLP also classifies the held-out
//! frames themselves: the paper's IMAGES baseline.
//!
//! ```text
//! truth(j)   = argmax_k #{frames of class k that node j won}        ties: the class first in name order
//! accuracy   = #{nodes j : predicted(j) = truth(j)} / #nodes        pooled over the k folds of a run
//! category k = the same over the nodes with truth(j) = k            (frames: their own label as truth)
//! ```
//!
//! A node *wins* a frame when it is the frame's winner of Eq. (2), or was inserted for it (Eq. (3)), so every
//! node has at least one frame. A class the training folds never saw cannot be predicted and counts as wrong.
//! Results are mean and sample standard deviation over runs; the maps of a fold do not depend on the run, so
//! runs differ in the MLP's initial weights only, drawn from [`run_rng`]`(seed, run)`, one seed per fold.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use anyhow::Result;
use rand::RngCore;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use topomap_classifier::mlp::{PlaceModel, TrainConfig};
use topomap_mapper::{Map, Params};

use super::run_rng;
use crate::commands::map::{check_dims, ParamArgs};
use crate::commands::places::{classify_frames, classify_nodes, training_set, Classified};
use crate::inputs::{self, InputArgs};
use topomap_io::cold::SequenceName;
use topomap_io::error::bad;
use topomap_io::frames::Frames;
use topomap_io::{bad_input, progress, status};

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
    /// Folder of sequences named <lab>_seq<N>_<condition><k> (.csv feature tables or .safetensors feature
    /// files), grouped into areas by their names.
    #[arg(long, value_name = "DIR", required_unless_present = "sequences")]
    pub data: Option<PathBuf>,
    /// One area and its sequences, `AREA=FILE[,FILE…]` (any input `map` reads; relative to --data when given);
    /// repeat for several areas. Replaces the grouping by name.
    #[arg(long, value_name = "AREA=FILES")]
    pub sequences: Vec<String>,
    /// Runs, 1 to 1000, each with its own seeds.
    #[arg(long, default_value_t = 10)]
    pub runs: u64,
    /// Seed of the runs.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Print the report as one JSON object instead of markdown tables.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub mlp: MlpArgs,
    #[command(flatten)]
    pub params: ParamArgs,
    #[command(flatten)]
    pub sources: InputArgs,
}

/// The MLP's defaults in these experiments (see [`MlpArgs`]); `eval tune`'s places objective uses them too.
pub const DEFAULT_EPOCHS: usize = 100;
/// Hidden units of the place MLP by default.
pub const DEFAULT_HIDDEN: usize = 20;
/// Adam's learning rate by default.
pub const DEFAULT_LR: f64 = 0.03;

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

/// The labelled sequences of one area (the same type every experiment reads).
pub use super::report::Area;

/// How `--data` groups its sequences into areas.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Grouping {
    /// The paper's areas: paths 1–2 and paths 3–4 of each lab.
    Areas,
    /// Path 2 of each lab alone (Table IV), named `<lab>-path2`.
    PathTwo,
}

/// The areas the arguments name: `--sequences` as given, else `--data` grouped by `grouping`.
pub fn load_areas(args: &CommonArgs, grouping: Grouping) -> Result<Vec<Area>> {
    let groups = if args.sequences.is_empty() {
        let dir = args
            .data
            .as_deref()
            .ok_or_else(|| bad_input!("give --data DIR or --sequences AREA=FILES"))?;
        group(dir, grouping)?
    } else {
        parse_sequences(&args.sequences, args.data.as_deref())?
    };
    let areas = groups
        .into_iter()
        .map(|(name, files)| {
            Ok(Area {
                name,
                sequences: inputs::load_all(&files, &args.sources)?,
            })
        })
        .collect::<Result<Vec<Area>>>()?;
    let first = &areas[0].sequences[0];
    for frames in areas.iter().flat_map(|a| &a.sequences) {
        if (frames.feature_dims, frames.position_dims) != (first.feature_dims, first.position_dims)
        {
            return Err(bad_input!(
                "{}: {}-d features and {}-d positions, but {} has {}-d and {}-d",
                frames.source.display(),
                frames.feature_dims,
                frames.position_dims,
                first.source.display(),
                first.feature_dims,
                first.position_dims
            ));
        }
    }
    Ok(areas)
}

/// The COLD-named sequence files of `dir` (`.csv` or `.safetensors`), grouped into areas, in name order.
fn group(dir: &Path, grouping: Grouping) -> Result<BTreeMap<String, Vec<PathBuf>>> {
    let cannot = |e: std::io::Error| bad_input!("{}: cannot list: {e}", dir.display());
    let mut groups: BTreeMap<String, Vec<PathBuf>> = BTreeMap::new();
    let mut stems = BTreeSet::new();
    for entry in std::fs::read_dir(dir).map_err(cannot)? {
        let path = entry.map_err(cannot)?.path();
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        if !matches!(ext.as_deref(), Some("csv" | "safetensors")) {
            continue;
        }
        let stem = path
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or_default()
            .to_string();
        let Some(name) = SequenceName::parse(&stem) else {
            continue;
        };
        let area = match grouping {
            Grouping::Areas => name.area(),
            Grouping::PathTwo if name.path == 2 => format!("{}-path2", name.lab),
            Grouping::PathTwo => continue,
        };
        if !stems.insert(stem.clone()) {
            return Err(bad_input!(
                "{}: two files hold sequence {stem} (a .csv and a .safetensors): keep one",
                dir.display()
            ));
        }
        groups.entry(area).or_default().push(path);
    }
    if groups.is_empty() {
        let which = match grouping {
            Grouping::Areas => "",
            Grouping::PathTwo => " of path 2",
        };
        return Err(bad_input!(
            "{}: no sequences{which} named <lab>_seq<N>_<condition><k> (.csv or .safetensors) in this folder",
            dir.display()
        ));
    }
    for files in groups.values_mut() {
        files.sort();
    }
    Ok(groups)
}

/// `--sequences AREA=FILE[,FILE…]` values; relative files are taken from `data` when given.
fn parse_sequences(
    specs: &[String],
    data: Option<&Path>,
) -> Result<BTreeMap<String, Vec<PathBuf>>> {
    let mut groups = BTreeMap::new();
    for spec in specs {
        let malformed = || bad_input!("--sequences {spec:?}: expected AREA=FILE[,FILE…]");
        let (name, files) = spec.split_once('=').ok_or_else(malformed)?;
        let files: Vec<PathBuf> = files
            .split(',')
            .map(str::trim)
            .map(|f| match data {
                Some(dir) if Path::new(f).is_relative() => dir.join(f),
                _ => PathBuf::from(f),
            })
            .collect();
        if name.trim().is_empty() || files.iter().any(|f| f.as_os_str().is_empty()) {
            return Err(malformed());
        }
        if groups.insert(name.trim().to_string(), files).is_some() {
            return Err(bad_input!(
                "--sequences: area `{}` is given twice",
                name.trim()
            ));
        }
    }
    Ok(groups)
}

impl Area {
    /// The distinct values of the label column `label` over the area's sequences, sorted.
    pub fn classes(&self, label: &str) -> Result<Vec<String>> {
        let mut classes = BTreeSet::new();
        for frames in &self.sequences {
            classes.extend(frames.label_column(label)?.iter().cloned());
        }
        Ok(classes.into_iter().collect())
    }

    /// Each frame's class, as an index into `classes` (from [`Area::classes`]), per sequence.
    pub fn class_indices(&self, label: &str, classes: &[String]) -> Result<Vec<Vec<usize>>> {
        self.sequences
            .iter()
            .map(|frames| Ok(indices(frames.label_column(label)?, classes)))
            .collect()
    }

    /// The sequence names.
    pub fn names(&self) -> Vec<String> {
        self.sequences.iter().map(Frames::name).collect()
    }

    /// An error unless the area has at least `n` sequences.
    pub fn need_sequences(&self, n: usize, why: &str) -> Result<()> {
        if self.sequences.len() < n {
            return Err(bad_input!(
                "area `{}` has {} sequence(s) ({}), but {why} needs at least {n}",
                self.name,
                self.sequences.len(),
                self.names().join(", ")
            ));
        }
        Ok(())
    }
}

/// Indices of `names` into the sorted `classes`; every name must be a class.
fn indices(names: &[String], classes: &[String]) -> Vec<usize> {
    names
        .iter()
        .map(|n| {
            classes
                .binary_search(n)
                .expect("classes hold every label of the area")
        })
        .collect()
}

/// Feeds `frames` to `map` in capture order and counts, for every node j and class k, the frames of class k
/// that node j won (`wins[j][k]`; see the module docs). `classes[f]` is frame f's class.
pub fn feed_counting(
    map: &mut Map,
    frames: &Frames,
    classes: &[usize],
    n_classes: usize,
    wins: &mut Vec<Vec<u32>>,
) -> Result<()> {
    check_dims(map, frames)?;
    for (k, &class) in classes.iter().enumerate() {
        let step = map
            .step(frames.position(k), frames.feature(k))
            .map_err(bad)?;
        if wins.len() <= step.winner {
            wins.resize(step.winner + 1, vec![0; n_classes]);
        }
        wins[step.winner][class] += 1;
    }
    Ok(())
}

/// The most frequent class of a node's won frames; ties go to the lower index (the class first in name order).
pub fn majority(counts: &[u32]) -> usize {
    counts
        .iter()
        .enumerate()
        .fold(
            (0, 0),
            |best, (k, &n)| if n > best.1 { (k, n) } else { best },
        )
        .0
}

/// Predicted classes as indices into `classes`: the model's classes are labels of the area.
pub fn predicted(results: &[Classified], classes: &[String]) -> Vec<usize> {
    results
        .iter()
        .map(|r| {
            classes
                .binary_search(&r.class)
                .expect("the model learned labels of the area")
        })
        .collect()
}

/// Right and total counts per class.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Tally {
    pub correct: Vec<u64>,
    pub total: Vec<u64>,
}

impl Tally {
    pub fn new(n_classes: usize) -> Tally {
        Tally {
            correct: vec![0; n_classes],
            total: vec![0; n_classes],
        }
    }

    /// Counts one prediction per item against its true class.
    pub fn add(&mut self, truth: &[usize], predicted: &[usize]) {
        for (&t, &p) in truth.iter().zip(predicted) {
            self.total[t] += 1;
            self.correct[t] += u64::from(t == p);
        }
    }

    pub fn merge(&mut self, other: &Tally) {
        for k in 0..self.total.len() {
            self.correct[k] += other.correct[k];
            self.total[k] += other.total[k];
        }
    }

    /// The share right over all items.
    pub fn overall(&self) -> f64 {
        self.correct.iter().sum::<u64>() as f64 / self.total.iter().sum::<u64>() as f64
    }

    /// The share right among the items of class k; `None` when there are none.
    pub fn of(&self, k: usize) -> Option<f64> {
        (self.total[k] > 0).then(|| self.correct[k] as f64 / self.total[k] as f64)
    }
}

/// A mean and sample standard deviation over runs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MeanStd {
    pub mean: f64,
    pub std: f64,
}

impl MeanStd {
    pub fn of(values: &[f64]) -> MeanStd {
        let (mean, std) = super::mean_std(values);
        MeanStd { mean, std }
    }

    /// `0.950(0.012)`, the paper's layout.
    pub fn show(&self) -> String {
        format!("{:.3}({:.3})", self.mean, self.std)
    }
}

/// Node (PM) and image (IMAGES) accuracy of a category or of all of them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Accuracy {
    /// Over the nodes of this true class; `null` when no node has it.
    pub nodes: Option<MeanStd>,
    /// Over the frames of this class; `null` when no frame has it.
    pub images: Option<MeanStd>,
    /// Nodes of this true class, over all folds (the same in every run).
    pub node_count: u64,
    /// Frames of this class, over all folds.
    pub image_count: u64,
}

impl Accuracy {
    fn of(runs: &[(Tally, Tally)], class: Option<usize>) -> Accuracy {
        let stat = |tally: fn(&(Tally, Tally)) -> &Tally| {
            let values: Option<Vec<f64>> = runs
                .iter()
                .map(|r| match class {
                    Some(k) => tally(r).of(k),
                    None => Some(tally(r).overall()),
                })
                .collect();
            values.map(|v| MeanStd::of(&v))
        };
        let count = |t: &Tally| match class {
            Some(k) => t.total[k],
            None => t.total.iter().sum(),
        };
        Accuracy {
            nodes: stat(|r| &r.0),
            images: stat(|r| &r.1),
            node_count: count(&runs[0].0),
            image_count: count(&runs[0].1),
        }
    }
}

/// One area's k-fold result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AreaReport {
    pub sequences: Vec<String>,
    pub classes: Vec<String>,
    pub overall: Accuracy,
    pub categories: BTreeMap<String, Accuracy>,
}

/// What an experiment was run with.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Settings {
    /// The `--data` folder, if one was given.
    pub data: Option<String>,
    /// The sequences of each area.
    pub sequences: BTreeMap<String, Vec<String>>,
    /// The label column learned and scored.
    pub label: String,
    pub runs: u64,
    pub seed: u64,
    pub params: Params,
    pub epochs: usize,
    pub hidden: usize,
    pub lr: f64,
    pub standardize: bool,
    pub feature_dims: usize,
}

impl Settings {
    pub fn new(args: &CommonArgs, label: &str, params: &Params, areas: &[Area]) -> Settings {
        Settings {
            data: args.data.as_ref().map(|d| d.display().to_string()),
            sequences: areas.iter().map(|a| (a.name.clone(), a.names())).collect(),
            label: label.to_string(),
            runs: args.runs,
            seed: args.seed,
            params: *params,
            epochs: args.mlp.epochs,
            hidden: args.mlp.hidden,
            lr: args.mlp.lr,
            standardize: !args.mlp.no_standardize,
            feature_dims: areas[0].sequences[0].feature_dims,
        }
    }

    /// One sentence of the settings for a report's header.
    pub fn describe(&self) -> String {
        let p = &self.params;
        format!(
            "{} run(s) from seed {}; label `{}`; {}-d features; MLP {} hidden units, {} epochs, lr {}{}; \
             λ = {}, α = {}, τ = {}, γ = {}, β = {}{}{}",
            self.runs,
            self.seed,
            self.label,
            self.feature_dims,
            self.hidden,
            self.epochs,
            self.lr,
            if self.standardize { ", standardized inputs" } else { "" },
            p.lambda,
            p.alpha,
            p.tau,
            p.gamma,
            p.beta,
            if p.persistence { "" } else { ", persistence off" },
            if p.habituation { "" } else { ", habituation off" },
        )
    }
}

/// The JSON report of `eval places`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Report {
    /// `places`.
    pub experiment: String,
    pub settings: Settings,
    pub areas: BTreeMap<String, AreaReport>,
}

pub fn run(args: Args) -> Result<()> {
    single_threaded_candle();
    let params = check(&args.common)?;
    let areas = load_areas(&args.common, Grouping::Areas)?;
    let report = Report {
        experiment: "places".to_string(),
        settings: Settings::new(&args.common, &args.label, &params, &areas),
        areas: evaluate_areas(&areas, &args.label, &params, &args.common)?,
    };
    print(&serde_json::to_value(&report)?, args.common.json, markdown)
}

/// Keeps candle's element-wise thread pool to one thread, unless `CANDLE_NUM_THREADS` says otherwise; call it
/// before any candle op, while the process has one thread (the variable is read once, when candle starts its
/// pool). The experiments spread their independent models over the cores instead: training the place MLP on
/// 4,741 COLD frames for 300 epochs took 5.3 s of CPU with candle's pool at 2 threads and 1.1 s at 1 (gemm's own
/// rayon split costs nothing extra), as candle's workers spin on arrays this small.
pub fn single_threaded_candle() {
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        std::env::set_var("CANDLE_NUM_THREADS", "1");
    }
}

/// The validated mapper parameters, after checking the run count and the MLP's settings by their flags.
pub fn check(args: &CommonArgs) -> Result<Params> {
    let mlp = &args.mlp;
    crate::limits::check("--runs", args.runs, crate::limits::RUNS)?;
    crate::limits::check("--epochs", mlp.epochs, crate::limits::EPOCHS)?;
    crate::limits::check("--hidden", mlp.hidden, crate::limits::HIDDEN)?;
    if !(mlp.lr.is_finite() && mlp.lr > 0.0) {
        return Err(bad_input!("--lr {}: must be a positive number", mlp.lr));
    }
    args.params.apply(Params::default())
}

/// Every area's k-fold result.
pub fn evaluate_areas(
    areas: &[Area],
    label: &str,
    params: &Params,
    args: &CommonArgs,
) -> Result<BTreeMap<String, AreaReport>> {
    // Every area's labels are checked before the first one runs, so bad input fails at once, on one line.
    for area in areas {
        area.need_sequences(2, "k-fold by sequence")?;
        area.classes(label)?;
    }
    areas
        .iter()
        .map(|area| {
            status!(
                "{}: {} folds × {} runs",
                area.name,
                area.sequences.len(),
                args.runs
            );
            let report = evaluate(
                area,
                label,
                params,
                &args.mlp.config(),
                args.runs,
                args.seed,
            )?;
            Ok((area.name.clone(), report))
        })
        .collect()
}

/// Prints a report as JSON or as its markdown section.
pub fn print(
    report: &serde_json::Value,
    json: bool,
    markdown: fn(&serde_json::Value) -> Result<String>,
) -> Result<()> {
    if json {
        crate::outln!("{}", serde_json::to_string_pretty(report)?);
    } else {
        crate::out!("{}", markdown(report)?);
    }
    Ok(())
}

/// One fold: the held-out sequence's map, its nodes' true classes and its frames' classes, and the training set
/// of the other sequences.
struct Fold {
    map: Map,
    node_truth: Vec<usize>,
    frame_truth: Vec<usize>,
    held_out: usize,
    training: (Vec<f32>, Vec<String>, usize),
}

/// The k-fold experiment on one area (see the module docs).
pub fn evaluate(
    area: &Area,
    label: &str,
    params: &Params,
    mlp: &TrainConfig,
    runs: u64,
    seed: u64,
) -> Result<AreaReport> {
    area.need_sequences(2, "k-fold by sequence")?;
    let classes = area.classes(label)?;
    let truth = area.class_indices(label, &classes)?;
    let folds = (0..area.sequences.len())
        .map(|held_out| {
            let frames = &area.sequences[held_out];
            let mut map =
                Map::new(*params, frames.position_dims, frames.feature_dims).map_err(bad)?;
            let mut wins = Vec::new();
            feed_counting(&mut map, frames, &truth[held_out], classes.len(), &mut wins)?;
            let others: Vec<Frames> = (area.sequences.iter().enumerate())
                .filter(|&(i, _)| i != held_out)
                .map(|(_, f)| f.clone())
                .collect();
            Ok(Fold {
                map,
                node_truth: wins.iter().map(|w| majority(w)).collect(),
                frame_truth: truth[held_out].clone(),
                held_out,
                training: training_set(&others, label)?,
            })
        })
        .collect::<Result<Vec<Fold>>>()?;
    // One seed per fold and run, drawn before the jobs start, so the numbers do not depend on which core runs
    // which job.
    let jobs: Vec<(usize, &Fold, u64)> = (0..runs)
        .flat_map(|run| {
            let mut rng = run_rng(seed, run);
            folds
                .iter()
                .map(move |fold| (run as usize, fold, rng.next_u64()))
                .collect::<Vec<_>>()
        })
        .collect();
    // The runs × folds jobs are independent, so they are spread over the cores; candle's own matmul threads
    // would split matrices this small ([frames, m] × [m, hidden]) into slices too thin to pay for the
    // synchronisation.
    let bar = progress::bar(jobs.len() as u64, &format!("{}: models", area.name));
    let results = jobs
        .into_par_iter()
        .map(|(run, fold, seed)| {
            let (features, labels, m) = &fold.training;
            let config = TrainConfig {
                seed,
                ..mlp.clone()
            };
            let model = PlaceModel::train(features, labels, *m, &config).map_err(|e| {
                bad_input!(
                    "area `{}`, training without {}: {e}",
                    area.name,
                    area.sequences[fold.held_out].name()
                )
            })?;
            let mut nodes = Tally::new(classes.len());
            nodes.add(
                &fold.node_truth,
                &predicted(&classify_nodes(&fold.map, &model)?, &classes),
            );
            let mut images = Tally::new(classes.len());
            let frames = &area.sequences[fold.held_out];
            images.add(
                &fold.frame_truth,
                &predicted(&classify_frames(frames, &model)?, &classes),
            );
            bar.inc(1);
            Ok((run, nodes, images))
        })
        .collect::<Result<Vec<(usize, Tally, Tally)>>>()?;
    bar.finish_and_clear();
    let mut per_run = vec![(Tally::new(classes.len()), Tally::new(classes.len())); runs as usize];
    for (run, nodes, images) in &results {
        per_run[*run].0.merge(nodes);
        per_run[*run].1.merge(images);
    }
    Ok(AreaReport {
        sequences: area.names(),
        overall: Accuracy::of(&per_run, None),
        categories: (classes.iter().enumerate())
            .map(|(k, c)| (c.clone(), Accuracy::of(&per_run, Some(k))))
            .collect(),
        classes,
    })
}

/// The objective `eval tune` maximises: the overall node accuracy of the k-fold experiment, averaged over
/// `areas`, for the label column `label` (`place` as here, `room` as in `eval rooms`). `mlp.seed` is not used:
/// each model's seed comes from `seed` as in [`evaluate`].
pub fn score(
    areas: &[Area],
    label: &str,
    params: &Params,
    mlp: &TrainConfig,
    runs: u64,
    seed: u64,
) -> Result<f64> {
    let mut sum = 0.0;
    for area in areas {
        let report = evaluate(area, label, params, mlp, runs, seed)?;
        sum += report.overall.nodes.expect("every map has nodes").mean;
    }
    Ok(sum / areas.len() as f64)
}

/// The markdown section of an `eval places` report: Table III's layout, categories by area, PM beside IMAGES.
pub fn markdown(report: &serde_json::Value) -> Result<String> {
    let report: Report = serde_json::from_value(report.clone())
        .map_err(|e| anyhow::anyhow!("not an `eval places` report: {e}"))?;
    let mut out = String::from("## Place categories (Table III)\n\n");
    out += &format!(
        "Accuracy of the place category read off each map node (PM) and of the same MLP on the images \
         (IMAGES), k-fold by sequence per area, mean(std) over runs: {}. A node's true class is the most \
         frequent label among the frames it won. The paper's Table III values are not restated in issue 5, \
         so its column reads \"not restated\".\n\n",
        report.settings.describe()
    );
    out += &category_table(&report.areas);
    Ok(out)
}

/// Rows: categories, then all of them; per area, PM and IMAGES with their counts, and the paper's column.
pub fn category_table(areas: &BTreeMap<String, AreaReport>) -> String {
    let categories: BTreeSet<&String> = areas.values().flat_map(|a| &a.classes).collect();
    let mut out = String::from("| category |");
    let mut rule = String::from("|---|");
    for name in areas.keys() {
        out += &format!(" {name} PM (nodes) | IMAGES (frames) | paper |");
        rule += "---|---|---|";
    }
    out += &format!("\n{rule}\n");
    let cell = |v: &Option<MeanStd>, n: u64| match v {
        Some(v) => format!("{} n={n}", v.show()),
        None => "—".to_string(),
    };
    let row = |name: &str, of: &dyn Fn(&AreaReport) -> Option<&Accuracy>| {
        let mut line = format!("| {name} |");
        for area in areas.values() {
            match of(area) {
                Some(a) => {
                    line += &format!(
                        " {} | {} | not restated |",
                        cell(&a.nodes, a.node_count),
                        cell(&a.images, a.image_count)
                    )
                }
                None => line += " — | — | — |",
            }
        }
        line + "\n"
    };
    for category in categories {
        out += &row(category, &|a| a.categories.get(category));
    }
    out += &row("**all**", &|a| Some(&a.overall));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn majority_breaks_ties_towards_the_first_class() {
        assert_eq!(majority(&[1, 3, 2]), 1);
        // Classes 1 and 2 both won 3 frames: the lower index, the class first in name order, wins.
        assert_eq!(majority(&[2, 3, 3]), 1);
        assert_eq!(majority(&[0, 0, 1]), 2);
    }

    #[test]
    fn tally_by_hand() {
        // Truth (0, 0, 1, 1, 1) against (0, 1, 1, 1, 0): class 0 is 1/2 right, class 1 2/3, all 3/5.
        let mut t = Tally::new(3);
        t.add(&[0, 0, 1, 1, 1], &[0, 1, 1, 1, 0]);
        assert_eq!(t.of(0), Some(0.5));
        assert_eq!(t.of(1), Some(2.0 / 3.0));
        assert_eq!(t.of(2), None);
        assert_eq!(t.overall(), 0.6);
        let mut u = Tally::new(3);
        u.add(&[2], &[2]);
        t.merge(&u);
        // 4/6 once the one right class-2 item joins.
        assert_eq!(t.overall(), 4.0 / 6.0);
    }

    #[test]
    fn parses_sequences_relative_to_data() {
        let groups = parse_sequences(
            &["a=x.csv, /abs/y.csv".to_string(), "b=z.csv".to_string()],
            Some(Path::new("/data")),
        )
        .unwrap();
        assert_eq!(
            groups["a"],
            [PathBuf::from("/data/x.csv"), PathBuf::from("/abs/y.csv")]
        );
        assert_eq!(groups["b"], [PathBuf::from("/data/z.csv")]);
        for bad in ["a", "=x.csv", "a=", "a=x.csv,"] {
            let err = parse_sequences(&[bad.to_string()], None).unwrap_err();
            assert!(topomap_io::error::is_bad_input(&err), "{bad}");
        }
        let twice = ["a=x.csv".to_string(), "a=y.csv".to_string()];
        assert!(format!("{:#}", parse_sequences(&twice, None).unwrap_err()).contains("twice"));
    }
}
