//! The paper's Section IV-E (Fig. 4) — node accuracy as the map grows.
//!
//! Per area, every sequence that holds all of the area's categories trains the MLP (on COLD these are the
//! long-path sequences: path 1 is a part of path 2 and misses some rooms). Each run then feeds the area's other
//! sequences, in a random order, to one map, and after each sequence classifies every node of the map so far:
//! the accuracy at instant i is the share of nodes whose predicted class is their true class
//! ([`topomap_semantics::nodes::node_class`] over the frames each node won over all sequences fed so far). Mean and sample
//! std per instant over runs; run r draws its MLP seed and then its order from [`run_rng`](crate::harness::run_rng)`(seed, r)`, the same
//! for every training sequence.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use anyhow::Result;
use plotters::coord::Shift;
use plotters::prelude::*;
use rand::seq::SliceRandom;
use rand::RngCore;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use topomap_classifier::mlp::{PlaceModel, TrainConfig};
use topomap_io::error::bad;
use topomap_io::{bad_input, status};
use topomap_mapper::{Map, Params};

use crate::experiment::Experiment;
use crate::figure::{self, colour, Draw};
use crate::harness::{need_two_sequences, run_rng, Area, MeanStd, NodeWins};
use crate::paper::paper;
use crate::places::{self, PlacesSettings};
use topomap_semantics::classify::{classify_nodes, predicted, training_set};

/// The accuracy curve of one training sequence.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Curve {
    /// The sequence the MLP was trained on.
    pub training: String,
    /// Node accuracy after 1, 2, … of the other sequences were fed.
    pub accuracy: Vec<MeanStd>,
    /// Nodes of the map at the same instants.
    pub nodes: Vec<MeanStd>,
}

/// One area's curves.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AreaReport {
    /// The area's sequences.
    pub sequences: Vec<String>,
    /// The classes of the label column, sorted.
    pub classes: Vec<String>,
    /// One per training sequence.
    pub curves: Vec<Curve>,
}

/// The report of `eval places-over-time`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Report {
    /// `places-over-time`.
    pub experiment: String,
    /// What it ran with.
    pub settings: PlacesSettings,
    /// By area.
    pub areas: BTreeMap<String, AreaReport>,
    /// The figure's file as given, if one was drawn.
    pub plot: Option<String>,
    /// What the paper shows: Fig. 4 is a plot without published values.
    #[serde(default)]
    pub paper: String,
}

fn paper_note(note: &str) -> String {
    note.strip_prefix("given as a plot only (Fig. 4): ")
        .unwrap_or(note)
        .to_string()
}

/// What the experiment runs with: the classification experiments' settings and the figure's file.
#[derive(Debug, Clone)]
pub struct Config {
    /// The label, the mapper's parameters, the MLP, runs and seed.
    pub places: places::Config,
    /// The figure's file name for the report, drawn by [`write_plot`]; `None` without a figure.
    pub plot: Option<String>,
}

/// Section IV-E (Fig. 4): node accuracy as the map grows.
pub struct PlacesOverTime;

impl Experiment for PlacesOverTime {
    const NAME: &'static str = "places-over-time";
    type Input = [Area];
    type Config = Config;
    type Report = Report;

    /// Runs the experiment on every area (each checked first: two sequences or more, one holding every class)
    /// and makes its report.
    fn run(areas: &[Area], cfg: &Config) -> Result<Report> {
        let Config { places: cfg, plot } = cfg;
        // Every area is checked before the first one runs, so bad input fails at once, on one line.
        for area in areas {
            trainers(area, &cfg.label)?;
        }
        let results = areas
            .iter()
            .map(|area| {
                let report = evaluate(area, &cfg.label, &cfg.params, &cfg.mlp, cfg.runs, cfg.seed)?;
                Ok((area.name.clone(), report))
            })
            .collect::<Result<BTreeMap<_, _>>>()?;
        Ok(Report {
            experiment: PlacesOverTime::NAME.to_string(),
            settings: PlacesSettings::new(cfg, areas)?,
            areas: results,
            plot: plot.clone(),
            paper: paper().places_over_time.note.clone(),
        })
    }

    fn markdown(report: &Report) -> String {
        markdown(report)
    }
}

/// The experiment on one area (see the module docs).
pub fn evaluate(
    area: &Area,
    label: &str,
    params: &Params,
    mlp: &TrainConfig,
    runs: u64,
    seed: u64,
) -> Result<AreaReport> {
    let trainers = trainers(area, label)?;
    let classes = area.classes(label)?;
    let truth = area.class_indices(label, &classes)?;
    status!(
        "{}: {} training sequence(s) × {runs} runs",
        area.name,
        trainers.len()
    );
    let jobs: Vec<(usize, u64)> = trainers
        .iter()
        .flat_map(|&t| (0..runs).map(move |r| (t, r)))
        .collect();
    // Jobs spread over the cores, as in `eval places` (candle's matmul threads do not pay at these sizes).
    let curves = jobs
        .into_par_iter()
        .map(|(t, run)| {
            let mut rng = run_rng(seed, run);
            let config = TrainConfig {
                seed: rng.next_u64(),
                ..mlp.clone()
            };
            let (features, labels, m) =
                training_set(std::slice::from_ref(&area.sequences[t]), label)?;
            let model = PlaceModel::train(&features, &labels, m, &config).map_err(bad)?;
            let mut order: Vec<usize> = (0..area.sequences.len()).filter(|&i| i != t).collect();
            order.shuffle(&mut rng);
            let first = &area.sequences[order[0]];
            let mut map =
                Map::new(*params, first.position_dims, first.feature_dims).map_err(bad)?;
            let mut wins = NodeWins::new(classes.len());
            let mut curve = Vec::with_capacity(order.len());
            for &s in &order {
                wins.feed(&mut map, &area.sequences[s], &truth[s])?;
                let guess = predicted(&classify_nodes(&map, &model)?, &classes);
                let right = (wins.truth().iter().zip(&guess))
                    .filter(|&(t, g)| t == g)
                    .count();
                curve.push((right as f64 / map.len() as f64, map.len() as f64));
            }
            Ok(curve)
        })
        .collect::<Result<Vec<Vec<(f64, f64)>>>>()?;
    let runs = runs as usize;
    Ok(AreaReport {
        sequences: area.names(),
        curves: (trainers.iter().enumerate())
            .map(|(i, &t)| {
                let of_run = &curves[i * runs..(i + 1) * runs];
                let at = |instant: usize, f: fn(&(f64, f64)) -> f64| {
                    MeanStd::of(&of_run.iter().map(|c| f(&c[instant])).collect::<Vec<_>>())
                };
                let instants = of_run[0].len();
                Curve {
                    training: area.sequences[t].name(),
                    accuracy: (0..instants).map(|i| at(i, |c| c.0)).collect(),
                    nodes: (0..instants).map(|i| at(i, |c| c.1)).collect(),
                }
            })
            .collect(),
        classes,
    })
}

/// The sequences that train the MLP: those holding every class of the area; an error when there are none.
pub fn trainers(area: &Area, label: &str) -> Result<Vec<usize>> {
    need_two_sequences(
        std::slice::from_ref(area),
        "places-over-time (one to train, the others to map)",
    )?;
    let classes = area.classes(label)?;
    let truth = area.class_indices(label, &classes)?;
    let trainers: Vec<usize> = (0..area.sequences.len())
        .filter(|&i| truth[i].iter().collect::<BTreeSet<_>>().len() == classes.len())
        .collect();
    if trainers.is_empty() {
        return Err(bad_input!(
            "area `{}`: no sequence holds all its {} `{label}` classes ({}), so none can train the MLP",
            area.name,
            classes.len(),
            classes.join(", ")
        ));
    }
    Ok(trainers)
}

/// The markdown section of an `eval places-over-time` report: one table per area (rows: training sequences,
/// columns: sequences fed), and the figure when one was drawn.
fn markdown(report: &Report) -> String {
    let mut out = String::from("## Place categories over time (Fig. 4)\n\n");
    out += &format!(
        "Node accuracy after each further sequence is fed to one map, in a random order per run, with the MLP \
         trained on one sequence holding all the area's categories; mean(std) over runs: {}. The paper gives \
         Fig. 4 as a plot, without values: {}.\n\n",
        report.settings.describe(),
        paper_note(&report.paper)
    );
    if let Some(plot) = &report.plot {
        out += &format!("![Node accuracy over time, per area and training sequence]({plot})\n\n");
    }
    for (name, area) in &report.areas {
        let instants = area
            .curves
            .iter()
            .map(|c| c.accuracy.len())
            .max()
            .unwrap_or(0);
        out += &format!("**{name}**\n\n| trained on |");
        for i in 1..=instants {
            out += &format!(" {i} seq. |");
        }
        out += &format!("\n|---|{}\n", "---|".repeat(instants));
        for curve in &area.curves {
            out += &format!("| {} |", curve.training);
            for (a, n) in curve.accuracy.iter().zip(&curve.nodes) {
                out += &format!(" {} ({:.0} nodes) |", a.show(), n.mean);
            }
            out += "\n";
        }
        out += "\n";
    }
    out
}

/// Fig. 4 to `path` (SVG or PNG by extension), atomically.
pub fn write_plot(report: &Report, path: &Path) -> Result<()> {
    let panels = report.areas.len().max(1) as u32;
    figure::write(report, (420 * panels, 380), path)
}

impl Draw for Report {
    /// Fig. 4: one panel per area side by side, accuracy against sequences fed, one line per training sequence
    /// with ± one standard deviation as bars.
    fn draw<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<()> {
        draw(root, self)
    }
}

fn draw<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, report: &Report) -> Result<()> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow::anyhow!("drawing the figure: {e:?}");
    root.fill(&WHITE).map_err(err)?;
    let panels = root.split_evenly((1, report.areas.len().max(1)));
    for ((name, area), panel) in report.areas.iter().zip(&panels) {
        let instants = area
            .curves
            .iter()
            .map(|c| c.accuracy.len())
            .max()
            .unwrap_or(1);
        let mut chart = ChartBuilder::on(panel)
            .caption(name, ("sans-serif", 16))
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(45)
            .build_cartesian_2d(0.5..instants as f64 + 0.5, 0.0..1.0)
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("sequences fed")
            .y_desc("node accuracy")
            .x_labels(instants.min(10))
            .x_label_formatter(&|x| format!("{x:.0}"))
            .disable_mesh()
            .draw()
            .map_err(err)?;
        for (i, curve) in area.curves.iter().enumerate() {
            let points: Vec<(f64, f64)> = (curve.accuracy.iter().enumerate())
                .map(|(k, a)| ((k + 1) as f64, a.mean))
                .collect();
            chart
                .draw_series(LineSeries::new(points.clone(), colour(i).stroke_width(2)))
                .map_err(err)?
                .label(curve.training.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], colour(i)));
            chart
                .draw_series(
                    points
                        .iter()
                        .map(|&p| Circle::new(p, 3, colour(i).filled())),
                )
                .map_err(err)?;
            chart
                .draw_series(curve.accuracy.iter().enumerate().map(|(k, a)| {
                    let x = (k + 1) as f64;
                    PathElement::new(vec![(x, a.mean - a.std), (x, a.mean + a.std)], colour(i))
                }))
                .map_err(err)?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(err)?;
    }
    root.present().map_err(err)?;
    Ok(())
}
