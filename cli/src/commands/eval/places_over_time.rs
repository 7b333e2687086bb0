//! `topomap eval places-over-time`: the paper's Section IV-E (Fig. 4) — node accuracy as the map grows.
//!
//! Per area, every sequence that holds all of the area's categories trains the MLP (on COLD these are the
//! long-path sequences: path 1 is a part of path 2 and misses some rooms). Each run then feeds the area's other
//! sequences, in a random order, to one map, and after each sequence classifies every node of the map so far:
//! the accuracy at instant i is the share of nodes whose predicted class is their true class (the most frequent
//! label among the frames the node won over all sequences fed so far; see [`super::places`]). Mean and sample
//! std per instant over runs; run r draws its MLP seed and then its order from [`run_rng`]`(seed, r)`, the same
//! for every training sequence.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use anyhow::Result;
use plotters::coord::Shift;
use plotters::prelude::*;
use rand::seq::SliceRandom;
use rand::RngCore;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use topomap_classifier::mlp::{PlaceModel, TrainConfig};
use topomap_mapper::{Map, Params};

use super::places::{
    self, feed_counting, majority, predicted, Area, CommonArgs, Grouping, MeanStd, Settings,
};
use super::run_rng;
use crate::commands::places::{classify_nodes, training_set};
use crate::commands::plot::register_font;
use topomap_io::atomic::write_bytes_atomic;
use topomap_io::error::bad;
use topomap_io::{bad_input, status};

/// Node accuracy after each sequence fed to one map, for each training sequence (the paper's Fig. 4).
///
/// Example: topomap eval places-over-time --data ../shared/data/cold --runs 10 --plot fig4.svg
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
    /// The label column to learn and score.
    #[arg(long, default_value = "place")]
    pub label: String,
    /// Also draw the figure: `.svg` or `.png`.
    #[arg(long, value_name = "FILE")]
    pub plot: Option<PathBuf>,
}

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
    pub sequences: Vec<String>,
    pub classes: Vec<String>,
    pub curves: Vec<Curve>,
}

/// The JSON report of `eval places-over-time`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Report {
    /// `places-over-time`.
    pub experiment: String,
    pub settings: Settings,
    pub areas: BTreeMap<String, AreaReport>,
    /// The figure's file as given to `--plot`, if one was drawn.
    pub plot: Option<String>,
}

pub fn run(args: Args) -> Result<()> {
    places::single_threaded_candle();
    let params = places::check(&args.common)?;
    if let Some(plot) = &args.plot {
        figure_format(plot)?;
    }
    let areas = places::load_areas(&args.common, Grouping::Areas)?;
    // Every area is checked before the first one runs, so bad input fails at once, on one line.
    for area in &areas {
        trainers(area, &args.label)?;
    }
    let results = areas
        .iter()
        .map(|area| {
            let report = evaluate(
                area,
                &args.label,
                &params,
                &args.common.mlp.config(),
                args.common.runs,
                args.common.seed,
            )?;
            Ok((area.name.clone(), report))
        })
        .collect::<Result<BTreeMap<_, _>>>()?;
    let report = Report {
        experiment: "places-over-time".to_string(),
        settings: Settings::new(&args.common, &args.label, &params, &areas),
        areas: results,
        plot: args.plot.as_ref().map(|p| p.display().to_string()),
    };
    if let Some(plot) = &args.plot {
        write_plot(&report, plot)?;
        status!("wrote {}", plot.display());
    }
    places::print(&serde_json::to_value(&report)?, args.common.json, markdown)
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
            let mut wins = Vec::new();
            let mut curve = Vec::with_capacity(order.len());
            for &s in &order {
                feed_counting(
                    &mut map,
                    &area.sequences[s],
                    &truth[s],
                    classes.len(),
                    &mut wins,
                )?;
                let guess = predicted(&classify_nodes(&map, &model)?, &classes);
                let right = (wins.iter().zip(&guess))
                    .filter(|&(w, &g)| majority(w) == g)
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
fn trainers(area: &Area, label: &str) -> Result<Vec<usize>> {
    area.need_sequences(2, "places-over-time (one to train, the others to map)")?;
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
pub fn markdown(report: &serde_json::Value) -> Result<String> {
    let report: Report = serde_json::from_value(report.clone())
        .map_err(|e| anyhow::anyhow!("not an `eval places-over-time` report: {e}"))?;
    let mut out = String::from("## Place categories over time (Fig. 4)\n\n");
    out += &format!(
        "Node accuracy after each further sequence is fed to one map, in a random order per run, with the MLP \
         trained on one sequence holding all the area's categories; mean(std) over runs: {}. The paper gives \
         Fig. 4 as a plot only; its values are not restated.\n\n",
        report.settings.describe()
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
    Ok(out)
}

enum Format {
    Svg,
    Png,
}

fn figure_format(path: &Path) -> Result<Format> {
    match path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .as_deref()
    {
        Some("svg") => Ok(Format::Svg),
        Some("png") => Ok(Format::Png),
        _ => Err(bad_input!(
            "--plot {}: the figure must be .svg or .png",
            path.display()
        )),
    }
}

/// Fig. 4: one panel per area side by side, accuracy against sequences fed, one line per training sequence
/// with ± one standard deviation as bars; written atomically.
pub fn write_plot(report: &Report, path: &Path) -> Result<()> {
    let panels = report.areas.len().max(1) as u32;
    let size = (420 * panels, 380);
    register_font()?;
    let bytes = match figure_format(path)? {
        Format::Svg => {
            let mut svg = String::new();
            draw(
                SVGBackend::with_string(&mut svg, size).into_drawing_area(),
                report,
            )?;
            svg.into_bytes()
        }
        Format::Png => {
            let mut rgb = vec![0u8; size.0 as usize * size.1 as usize * 3];
            draw(
                BitMapBackend::with_buffer(&mut rgb, size).into_drawing_area(),
                report,
            )?;
            let img = image::RgbImage::from_raw(size.0, size.1, rgb).expect("buffer matches size");
            let mut png = Vec::new();
            img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)?;
            png
        }
    };
    write_bytes_atomic(path, &bytes)
}

fn colour(i: usize) -> RGBColor {
    let (r, g, b) = Palette99::pick(i).rgb();
    RGBColor(r, g, b)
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
