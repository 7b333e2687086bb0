//! `topomap plot`: the paper's Fig. 2 — input trajectories, one colour per sequence, with the map's nodes and
//! edges in black on top; axes in metres with equal aspect.

use std::path::{Path, PathBuf};

use anyhow::Result;
use plotters::coord::Shift;
use plotters::prelude::*;
use topomap_eval::figure::register_font;
use topomap_mapper::Map;

use crate::inputs;
use topomap_io::atomic::write_bytes_atomic;
use topomap_io::frames::Frames;
use topomap_io::{bad_input, dataset, mapfile, status};

/// Draw a map over the trajectories it was built from (SVG or PNG, by the output's extension).
///
/// Example: topomap plot --map fr.map --input freiburg_seq1_cloudy1.csv --output fr.svg
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The map file.
    #[arg(long, value_name = "MAP")]
    pub map: PathBuf,
    /// Trajectories to draw under the map (any input `map` reads; only positions are used); repeat for several.
    #[arg(long = "input", short, value_name = "FILE")]
    pub inputs: Vec<PathBuf>,
    /// The figure: `.svg` or `.png`.
    #[arg(long, short, value_name = "FILE")]
    pub output: PathBuf,
    /// Width of the figure in pixels (the height follows from the map's aspect).
    #[arg(long, default_value_t = 1000)]
    pub width: u32,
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
    let mut sources: Vec<&std::path::Path> = args.inputs.iter().map(|p| p.as_path()).collect();
    sources.push(&args.map);
    topomap_io::atomic::check_not_an_input(&args.output, "--output", &sources)?;
    topomap_io::atomic::check_writable(&args.output)?;
    let map = mapfile::load(&args.map)?;
    let trajectories = args
        .inputs
        .iter()
        .map(|p| trajectory(p))
        .collect::<Result<Vec<_>>>()?;
    let figure = Figure {
        map: &map,
        trajectories: &trajectories,
    };
    write_figure(&figure, &args.output, args.width)?;
    status!("wrote {}", args.output.display());
    Ok(())
}

/// The positions of an input; image datasets need no network for that.
fn trajectory(path: &Path) -> Result<Frames> {
    if !dataset::is_dataset(path) {
        return inputs::load(path);
    }
    let data = dataset::read(path)?;
    Ok(Frames {
        source: data.source,
        position_dims: data.position_dims,
        positions: data.positions,
        feature_dims: 0,
        features: Vec::new(),
        feature_names: Vec::new(),
        provenance: None,
        labels: data.labels,
        images: data
            .images
            .iter()
            .map(|p| p.display().to_string())
            .collect(),
    })
}

/// What one figure shows.
pub struct Figure<'a> {
    pub map: &'a Map,
    pub trajectories: &'a [Frames],
}

/// The farthest from the origin, in metres, a figure draws: beyond, the axes' ticks lose all precision (and at
/// ±1e308 the plotting library never finishes).
const MAX_EXTENT: f64 = 1e9;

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
    let plot_w = width.saturating_sub(90).max(100) as f64;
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
    /// The x and y ranges of everything drawn, with a margin, as an equal-aspect box.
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

/// One colour per sequence, from plotters' palette.
fn colour(i: usize) -> RGBColor {
    let (r, g, b) = Palette99::pick(i).rgb();
    RGBColor(r, g, b)
}

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    figure: &Figure,
    xr: (f64, f64),
    yr: (f64, f64),
) -> Result<()> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow::anyhow!("drawing the figure: {e:?}");
    root.fill(&WHITE).map_err(err)?;
    let mut chart = ChartBuilder::on(&root)
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .disable_mesh()
        .draw()
        .map_err(err)?;
    for (i, t) in figure.trajectories.iter().enumerate() {
        let points = (0..t.len()).map(|k| (t.position(k)[0], t.position(k)[1]));
        chart
            .draw_series(LineSeries::new(points, colour(i).stroke_width(1)))
            .map_err(err)?
            .label(t.name())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], colour(i)));
    }
    let map = figure.map;
    let at = |j: usize| (map.node(j).position[0], map.node(j).position[1]);
    chart
        .draw_series(
            map.edges()
                .map(|(a, b)| PathElement::new(vec![at(a), at(b)], BLACK.stroke_width(1))),
        )
        .map_err(err)?;
    chart
        .draw_series((0..map.len()).map(|j| Circle::new(at(j), 3, BLACK.filled())))
        .map_err(err)?;
    if !figure.trajectories.is_empty() {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(err)?;
    }
    root.present().map_err(err)?;
    Ok(())
}
