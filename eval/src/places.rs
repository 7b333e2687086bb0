//! The paper's Section IV-D (Table III) — place categories read off the map's nodes — and what `rooms` and
//! `places-over-time` share with it: the MLP's settings and the report's settings.
//!
//! Per area, k-fold by sequence: for each of the area's k sequences, the MLP is trained on every frame of the
//! other k − 1, a map is built from the held-out sequence alone (its frames in capture order), and every node of
//! that map is classified from its consolidated features c_j (PM). The same MLP also classifies the held-out
//! frames themselves: the paper's IMAGES baseline.
//!
//! ```text
//! truth(j)   = harness::node_class: the most frequent class among the frames node j won
//! accuracy   = #{nodes j : predicted(j) = truth(j)} / #nodes        pooled over the k folds of a run
//! category k = the same over the nodes with truth(j) = k            (frames: their own label as truth)
//! ```
//!
//! A class the training folds never saw cannot be predicted and counts as wrong. Results are mean and sample
//! standard deviation over runs; the maps of a fold do not depend on the run, so runs differ in the MLP's
//! initial weights only, drawn from [`run_rng`](crate::harness::run_rng)`(seed, run)`, one seed per fold.

use std::collections::{BTreeMap, BTreeSet};

use anyhow::Result;
use rand::RngCore;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use topomap_classifier::mlp::{PlaceModel, TrainConfig};
use topomap_io::error::bad;
use topomap_io::frames::Frames;
use topomap_io::{bad_input, progress, status};
use topomap_mapper::{Map, Params};

use crate::experiment::Experiment;
use crate::harness::{k_fold, need_two_sequences, run_rng, Area, MeanStd, NodeWins};
use crate::paper::{paper, PlacesCell};
use crate::report::Settings;
use topomap_semantics::classify::{classify_frames, classify_nodes, predicted, training_set};

/// Training epochs of the place MLP by default in these experiments (each one Adam step on the whole training
/// set). The defaults converge on the COLD data's 18-d object scores: 100 epochs at 0.03 reach the training
/// accuracy of 3,000 at 0.01 (within 0.005).
pub const DEFAULT_EPOCHS: usize = 100;
/// Hidden units of the place MLP by default.
pub const DEFAULT_HIDDEN: usize = 20;
/// Adam's learning rate by default.
pub const DEFAULT_LR: f64 = 0.03;

/// The place MLP at these experiments' defaults, standardized inputs; its seed is replaced per model.
pub fn default_mlp() -> TrainConfig {
    TrainConfig {
        hidden: DEFAULT_HIDDEN,
        lr: DEFAULT_LR,
        epochs: DEFAULT_EPOCHS,
        seed: 0,
        standardize: true,
    }
}

/// What a classification experiment (`places`, `rooms`, `places-over-time`) runs with.
#[derive(Debug, Clone)]
pub struct Config {
    /// The data folder as given, for the report; `None` when the sequences were given one by one.
    pub data: Option<String>,
    /// The label column to learn and score.
    pub label: String,
    /// The mapper's parameters.
    pub params: Params,
    /// The MLP's training settings; the seed is replaced per model.
    pub mlp: TrainConfig,
    /// Runs.
    pub runs: u64,
    /// Seed of the runs.
    pub seed: u64,
}

/// Right and total counts per class.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Tally {
    /// Right, per true class.
    pub correct: Vec<u64>,
    /// All, per true class.
    pub total: Vec<u64>,
}

impl Tally {
    /// No counts, `n_classes` classes.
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

    /// Adds another tally's counts.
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
    /// The area's sequences.
    pub sequences: Vec<String>,
    /// The classes of the label column, sorted.
    pub classes: Vec<String>,
    /// Over all classes.
    pub overall: Accuracy,
    /// By class.
    pub categories: BTreeMap<String, Accuracy>,
}

/// What a classification experiment ran with.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PlacesSettings {
    /// Data, sequences, runs, seed, parameters, feature dimension.
    #[serde(flatten)]
    pub common: Settings,
    /// The label column learned and scored.
    pub label: String,
    /// The MLP's epochs.
    pub epochs: usize,
    /// Its hidden units.
    pub hidden: usize,
    /// Its learning rate.
    pub lr: f64,
    /// Whether its inputs were standardized.
    pub standardize: bool,
}

impl PlacesSettings {
    /// The settings of `cfg` on `areas`.
    pub fn new(cfg: &Config, areas: &[Area]) -> Result<PlacesSettings> {
        Ok(PlacesSettings {
            common: Settings::new(
                cfg.data.as_deref(),
                areas,
                Some(cfg.runs),
                Some(cfg.seed),
                cfg.params,
            )?,
            label: cfg.label.clone(),
            epochs: cfg.mlp.epochs,
            hidden: cfg.mlp.hidden,
            lr: cfg.mlp.lr,
            standardize: cfg.mlp.standardize,
        })
    }

    /// One sentence of the settings for a report's header.
    pub fn describe(&self) -> String {
        let p = &self.common.params;
        format!(
            "{} run(s) from seed {}; label `{}`; {}-d features; MLP {} hidden units, {} epochs, lr {}{}; \
             λ = {}, α = {}, τ = {}, γ = {}, β = {}{}{}",
            self.common.runs.unwrap_or(1),
            self.common.seed.unwrap_or(0),
            self.label,
            self.common.feature_dims,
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

/// The report of `eval places`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Report {
    /// `places`.
    pub experiment: String,
    /// What it ran with.
    pub settings: PlacesSettings,
    /// By area.
    pub areas: BTreeMap<String, AreaReport>,
    /// The paper's Table III for the areas it has, by area and category (`overall` for all of them).
    #[serde(default)]
    pub paper: BTreeMap<String, BTreeMap<String, PlacesCell>>,
}

/// Section IV-D (Table III): place categories read off the map's nodes.
pub struct Places;

impl Experiment for Places {
    const NAME: &'static str = "places";
    type Input = [Area];
    type Config = Config;
    type Report = Report;

    /// Runs the experiment on every area (each needs two sequences or more) and makes its report.
    fn run(areas: &[Area], cfg: &Config) -> Result<Report> {
        Ok(Report {
            experiment: Places::NAME.to_string(),
            settings: PlacesSettings::new(cfg, areas)?,
            areas: evaluate_areas(areas, cfg)?,
            paper: areas
                .iter()
                .map(|a| (a.name.clone(), paper().places.area(&a.name)))
                .filter(|(_, cells)| !cells.is_empty())
                .collect(),
        })
    }

    fn markdown(report: &Report) -> String {
        markdown(report)
    }
}

/// Every area's k-fold result.
pub fn evaluate_areas(areas: &[Area], cfg: &Config) -> Result<BTreeMap<String, AreaReport>> {
    // Every area's labels are checked before the first one runs, so bad input fails at once, on one line.
    need_two_sequences(areas, "k-fold by sequence")?;
    for area in areas {
        area.classes(&cfg.label)?;
    }
    areas
        .iter()
        .map(|area| {
            status!(
                "{}: {} folds × {} runs",
                area.name,
                area.sequences.len(),
                cfg.runs
            );
            let report = evaluate(area, &cfg.label, &cfg.params, &cfg.mlp, cfg.runs, cfg.seed)?;
            Ok((area.name.clone(), report))
        })
        .collect()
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
    need_two_sequences(std::slice::from_ref(area), "k-fold by sequence")?;
    let classes = area.classes(label)?;
    let truth = area.class_indices(label, &classes)?;
    let order: Vec<usize> = (0..area.sequences.len()).collect();
    let folds = k_fold(&order)
        .into_iter()
        .map(|fold| {
            let frames = &area.sequences[fold.held_out];
            let mut map =
                Map::new(*params, frames.position_dims, frames.feature_dims).map_err(bad)?;
            let mut wins = NodeWins::new(classes.len());
            wins.feed(&mut map, frames, &truth[fold.held_out])?;
            let others: Vec<Frames> = fold
                .rest
                .iter()
                .map(|&s| area.sequences[s].clone())
                .collect();
            Ok(Fold {
                map,
                node_truth: wins.truth(),
                frame_truth: truth[fold.held_out].clone(),
                held_out: fold.held_out,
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
/// `areas`, for the label column `label`. `mlp.seed` is not used: each model's seed comes from `seed` as in
/// [`evaluate`].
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

/// The markdown section of an `eval places` report: Table III's layout, categories by area, PM beside IMAGES
/// beside the paper's PM / IMAGES.
fn markdown(report: &Report) -> String {
    let mut out = String::from("## Place categories (Table III)\n\n");
    out += &format!(
        "Accuracy of the place category read off each map node (PM) and of the same MLP on the images \
         (IMAGES), k-fold by sequence per area, mean(std) over runs: {}. A node's true class is the most \
         frequent label among the frames it won. The paper column holds Table III's PM / IMAGES (— where the \
         paper has no such area or category).\n\n",
        report.settings.describe()
    );
    out += &category_table(&report.areas, &report.paper);
    out
}

/// Rows: categories, then all of them (`overall` in `paper`); per area, PM and IMAGES with their counts, and
/// the paper's PM / IMAGES from `paper` (by area, then category).
pub fn category_table(
    areas: &BTreeMap<String, AreaReport>,
    paper: &BTreeMap<String, BTreeMap<String, PlacesCell>>,
) -> String {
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
    let row = |name: &str, key: &str, of: &dyn Fn(&AreaReport) -> Option<&Accuracy>| {
        let mut line = format!("| {name} |");
        for (area_name, area) in areas {
            let published = paper
                .get(area_name)
                .and_then(|p| p.get(key))
                .map_or("—".to_string(), |p| {
                    format!("{} / {}", p.nodes.show(), p.images.show())
                });
            match of(area) {
                Some(a) => {
                    line += &format!(
                        " {} | {} | {published} |",
                        cell(&a.nodes, a.node_count),
                        cell(&a.images, a.image_count)
                    )
                }
                None => line += &format!(" — | — | {published} |"),
            }
        }
        line + "\n"
    };
    for category in categories {
        out += &row(category, category, &|a| a.categories.get(category));
    }
    out += &row("**all**", "overall", &|a| Some(&a.overall));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
