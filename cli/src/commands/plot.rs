//! `topomap plot`: the paper's Fig. 2 — input trajectories, one colour per sequence, with the map's nodes and
//! edges on top (nodes black, or coloured by place or label as in `topomap view`); axes in metres with equal
//! aspect, the legend beside the plot.

use std::path::{Path, PathBuf};

use anyhow::Result;
use plotters::coord::Shift;
use plotters::prelude::*;
use topomap::classifier::PlaceModel;
use topomap::eval::figure::{class_colour, colour, draw_map, drawing, map_chart, register_font};
use topomap::mapper::Map;
use topomap::semantics::nodes::{self, Wins};

use topomap::io::atomic::write_bytes_atomic;
use topomap::io::frames::Frames;
use topomap::io::{bad_input, mapfile, status};

use crate::flags::{NodeArgs, NodeSources};

/// Draw a map over the trajectories it was built from (SVG or PNG, by the output's extension).
///
/// Example: topomap plot --map fr.map --input freiburg_seq1_cloudy1.csv --output fr.svg
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The map file.
    #[arg(long, value_name = "MAP")]
    pub map: PathBuf,
    /// The figure: `.svg` or `.png`.
    #[arg(long, short, value_name = "FILE")]
    pub output: PathBuf,
    /// Width of the figure in pixels, legend included (the height follows from the map's aspect).
    #[arg(long, default_value_t = 1000)]
    pub width: u32,
    /// Colour the nodes by predicted place (needs --model), by the majority label of the frames they win
    /// among the inputs (--label), or not at all; the colours are `topomap view`'s.
    #[arg(long, value_enum, default_value_t = ColorBy::None)]
    pub color_by: ColorBy,
    /// The trajectories to draw (only positions and labels are used), the label and the model.
    #[command(flatten)]
    pub nodes: NodeArgs,
    #[command(flatten)]
    pub robot: crate::inputs::RobotArgs,
}

/// What colours the nodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ColorBy {
    /// The place the model predicts from the node's consolidated features.
    Place,
    /// The majority label of the frames the node wins.
    Label,
    /// Black.
    None,
}

/// Figure widths accepted: narrower leaves no room for the axes; the height can reach 4 × the width, so wider
/// would take gigabytes for a PNG.
const WIDTHS: std::ops::RangeInclusive<u32> = 200..=8000;

pub fn run(args: Args) -> Result<()> {
    if !WIDTHS.contains(&args.width) {
        return Err(bad_input!(
            "--width {}: expected {} to {} pixels",
            args.width,
            WIDTHS.start(),
            WIDTHS.end()
        ));
    }
    let mut sources = args.nodes.files();
    sources.push(&args.map);
    topomap::io::atomic::check_not_an_input(&args.output, "--output", &sources)?;
    topomap::io::atomic::check_writable(&args.output)?;
    let map = mapfile::load(&args.map)?;
    let NodeSources {
        runs: trajectories,
        model,
    } = args.nodes.read(&args.robot)?;
    let (node_colours, classes) = node_colours(&args, &map, &trajectories, model.as_ref())?;
    let figure = Figure {
        map: &map,
        trajectories: &trajectories,
        node_colours,
        classes,
    };
    write_figure(&figure, &args.output, args.width)?;
    status!("wrote {}", args.output.display());
    Ok(())
}

/// The classes node colours stand for and their colours, in legend order.
type Legend = Vec<(String, RGBColor)>;

/// Every node's colour and the legend of classes, by `--color-by`, in `topomap view`'s colours.
fn node_colours(
    args: &Args,
    map: &Map,
    trajectories: &[Frames],
    model: Option<&PlaceModel>,
) -> Result<(Vec<RGBColor>, Legend)> {
    let label = args.nodes.label();
    let classes_of = |names: Vec<Option<String>>, all: Vec<String>| {
        let colour_of = |name: &str| {
            class_colour(
                all.binary_search_by(|c| c.as_str().cmp(name))
                    .expect("listed"),
            )
        };
        let used: std::collections::BTreeSet<&str> =
            names.iter().flatten().map(String::as_str).collect();
        let legend = used
            .iter()
            .map(|&c| (c.to_string(), colour_of(c)))
            .collect();
        let colours = names
            .iter()
            .map(|n| n.as_deref().map_or(WHITE, colour_of))
            .collect();
        (colours, legend)
    };
    match args.color_by {
        ColorBy::None => Ok((vec![BLACK; map.len()], Vec::new())),
        ColorBy::Place => {
            let Some(model) = model else {
                return Err(bad_input!(
                    "--color-by place needs --model (a place model from `train-places`)"
                ));
            };
            let wins = labelled_wins(map, trajectories, label);
            let places = nodes::places(map, Some(model))?.expect("a model");
            let all = nodes::class_list(wins.as_ref(), Some(model));
            Ok(classes_of(
                places.into_iter().map(|p| Some(p.class)).collect(),
                all,
            ))
        }
        ColorBy::Label => {
            if trajectories.is_empty() {
                return Err(bad_input!(
                    "--color-by label needs --input: the frames whose labels the nodes take"
                ));
            }
            for t in trajectories {
                t.label_column(label)?;
            }
            let wins = Wins::of(map, trajectories, label);
            let names = wins
                .truth()
                .into_iter()
                .map(|t| t.map(str::to_string))
                .collect();
            Ok(classes_of(names, nodes::class_list(Some(&wins), None)))
        }
    }
}

/// The winners of the frames, when every input has the label column (its classes join the colour list, so
/// that a class has the same colour with and without labels, as in `topomap view`).
fn labelled_wins(map: &Map, trajectories: &[Frames], label: &str) -> Option<Wins> {
    let all = !trajectories.is_empty() && trajectories.iter().all(|t| t.labels.contains_key(label));
    all.then(|| Wins::of(map, trajectories, label))
}

/// What one figure shows.
pub struct Figure<'a> {
    pub map: &'a Map,
    pub trajectories: &'a [Frames],
    /// Every node's fill.
    pub node_colours: Vec<RGBColor>,
    /// The classes the node colours stand for, in legend order.
    pub classes: Legend,
}

/// Legend text size, and the width one character takes at that size (DejaVu Sans averages under 0.6 em).
const LEGEND_FONT: u32 = 13;
const LEGEND_CHAR: u32 = 8;

/// The farthest from the origin, in metres, a figure draws: the mapper's range, which every reader holds
/// positions to (beyond, the axes' ticks would lose all precision, and at ±1e308 the plotting library never
/// finishes).
const MAX_EXTENT: f64 = topomap::mapper::MAX_COORDINATE;

/// Renders `figure` to `output` (SVG or PNG by extension), atomically.
pub fn write_figure(figure: &Figure, output: &Path, width: u32) -> Result<()> {
    let ext = output
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let far = figure.farthest();
    if far > MAX_EXTENT {
        return Err(bad_input!(
            "cannot draw {}: positions reach {far:.1e} m, a figure shows positions within {MAX_EXTENT:e} m of the origin",
            output.display()
        ));
    }
    let (xr, yr) = figure.bounds();
    let legend_w = figure.legend_width(width);
    let plot_w = width.saturating_sub(90 + legend_w).max(100) as f64;
    let height = ((plot_w * (yr.1 - yr.0) / (xr.1 - xr.0)) as u32 + 70).clamp(200, 4 * width);
    let size = (width.max(190), height);
    register_font()?;
    let bytes = match ext.as_deref() {
        Some("svg") => {
            let mut svg = String::new();
            draw(
                SVGBackend::with_string(&mut svg, size).into_drawing_area(),
                figure,
                xr,
                yr,
            )?;
            svg.into_bytes()
        }
        Some("png") => {
            let mut rgb = vec![0u8; size.0 as usize * size.1 as usize * 3];
            draw(
                BitMapBackend::with_buffer(&mut rgb, size).into_drawing_area(),
                figure,
                xr,
                yr,
            )?;
            let img = image::RgbImage::from_raw(size.0, size.1, rgb).expect("buffer matches size");
            let mut png = Vec::new();
            img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)?;
            png
        }
        _ => {
            return Err(bad_input!(
                "{}: the figure must be .svg or .png",
                output.display()
            ))
        }
    };
    write_bytes_atomic(output, &bytes)
}

impl Figure<'_> {
    /// The legend's entries: one line per run, one dot per class.
    fn legend_entries(&self) -> Vec<String> {
        let runs = self.trajectories.iter().map(Frames::name);
        runs.chain(self.classes.iter().map(|(c, _)| c.clone()))
            .collect()
    }

    /// The width of the legend beside the plot: its longest entry, at most a third of the figure; none
    /// without entries.
    fn legend_width(&self, width: u32) -> u32 {
        let longest = self
            .legend_entries()
            .iter()
            .map(|e| e.chars().count())
            .max();
        longest.map_or(0, |n| (n as u32 * LEGEND_CHAR + 50).min(width / 3))
    }

    /// The largest |x| or |y| of the nodes and trajectories (0 when there is none).
    fn farthest(&self) -> f64 {
        let nodes = (0..self.map.len()).map(|j| self.map.node(j).position);
        let frames = self
            .trajectories
            .iter()
            .flat_map(|t| (0..t.len()).map(move |k| t.position(k)));
        nodes
            .chain(frames)
            .flat_map(|p| [p[0].abs(), p[1].abs()])
            .fold(0.0, f64::max)
    }

    /// The x and y ranges to draw: every node and trajectory point with a margin, or a 2 m square around the
    /// origin when there is none.
    fn bounds(&self) -> ((f64, f64), (f64, f64)) {
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        let mut take = |p: &[f64]| {
            for i in 0..2 {
                lo[i] = lo[i].min(p[i]);
                hi[i] = hi[i].max(p[i]);
            }
        };
        (0..self.map.len()).for_each(|j| take(self.map.node(j).position));
        for t in self.trajectories {
            (0..t.len()).for_each(|k| take(t.position(k)));
        }
        if lo[0] > hi[0] {
            return ((-1.0, 1.0), (-1.0, 1.0));
        }
        let margin = 0.05 * (hi[0] - lo[0]).max(hi[1] - lo[1]).max(1.0);
        (
            (lo[0] - margin, hi[0] + margin),
            (lo[1] - margin, hi[1] + margin),
        )
    }
}

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    figure: &Figure,
    xr: (f64, f64),
    yr: (f64, f64),
) -> Result<()> {
    root.fill(&WHITE).map_err(drawing)?;
    let width = root.dim_in_pixel().0;
    let (plot, legend) = root.split_horizontally(width - figure.legend_width(width));
    let mut chart = map_chart(&plot, xr, yr, (40, 50))?;
    for (i, t) in figure.trajectories.iter().enumerate() {
        let points = (0..t.len()).map(|k| (t.position(k)[0], t.position(k)[1]));
        chart
            .draw_series(LineSeries::new(points, colour(i).stroke_width(1)))
            .map_err(drawing)?;
    }
    let fills = (!figure.classes.is_empty()).then_some(figure.node_colours.as_slice());
    draw_map(&mut chart, figure.map, fills)?;
    draw_legend(&legend, figure).map_err(drawing)?;
    root.present().map_err(drawing)?;
    Ok(())
}

/// The legend in its own area beside the plot: the runs by sequence name, then the node classes.
fn draw_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    figure: &Figure,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let font = ("sans-serif", LEGEND_FONT).into_font();
    let line = LEGEND_FONT as i32 + 7;
    // A name from a file may hold characters XML 1.0 forbids; the SVG stays well-formed without them.
    let text = |name: &str, y: i32| {
        Text::new(
            topomap::io::graph::xml_chars(name).into_owned(),
            (30, y - LEGEND_FONT as i32 / 2 - 1),
            font.clone(),
        )
    };
    let mut y = 20;
    for (i, t) in figure.trajectories.iter().enumerate() {
        area.draw(&PathElement::new(
            vec![(4, y), (24, y)],
            colour(i).stroke_width(2),
        ))?;
        area.draw(&text(&t.name(), y))?;
        y += line;
    }
    y += line / 2;
    for (name, c) in &figure.classes {
        area.draw(&Circle::new((14, y), 5, c.filled()))?;
        area.draw(&Circle::new((14, y), 5, BLACK.stroke_width(1)))?;
        area.draw(&text(name, y))?;
        y += line;
    }
    Ok(())
}
