//! Figures drawn with plotters: the font it measures and draws text with, and a figure written as SVG or PNG
//! (by the file's extension), atomically; and the map figure's chart and graph. `topomap plot` (Fig. 2), the
//! demo's map (Fig. 3) and `eval places-over-time` (Fig. 4) use them.

use std::path::Path;

use anyhow::Result;
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
/// The colour type of figures, for crates that colour things the same way without drawing with plotters.
pub use plotters::style::RGBColor;
use topomap_io::atomic::write_bytes_atomic;
use topomap_io::bad_input;
use topomap_mapper::Map;

/// Where plotters finds its font: it measures and draws text with it, in SVG and PNG alike.
const FONT_PATHS: [&str; 2] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
];

/// Registers the DejaVu Sans font with plotters, or says how to install it.
pub fn register_font() -> Result<()> {
    let bytes = FONT_PATHS.iter().find_map(|p| std::fs::read(p).ok()).ok_or_else(|| {
        anyhow::anyhow!("figures need the DejaVu Sans font: install it (Debian: apt-get install fonts-dejavu-core)")
    })?;
    let font: &'static [u8] = Box::leak(bytes.into_boxed_slice());
    plotters::style::register_font("sans-serif", FontStyle::Normal, font)
        .map_err(|_| anyhow::anyhow!("cannot load the DejaVu Sans font"))?;
    Ok(())
}

/// A figure's file format.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// `.svg`.
    Svg,
    /// `.png`.
    Png,
}

impl Format {
    /// The format of `path` by its extension; `None` unless `.svg` or `.png`.
    pub fn of(path: &Path) -> Option<Format> {
        match path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase)
            .as_deref()
        {
            Some("svg") => Some(Format::Svg),
            Some("png") => Some(Format::Png),
            _ => None,
        }
    }
}

/// Something that draws itself on any plotters backend.
pub trait Draw {
    /// Draws on `root`.
    fn draw<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<()>;
}

/// Draws `figure` at `size` pixels and writes it to `path` (SVG or PNG by extension), atomically.
pub fn write(figure: &impl Draw, size: (u32, u32), path: &Path) -> Result<()> {
    let format = Format::of(path)
        .ok_or_else(|| bad_input!("{}: the figure must be .svg or .png", path.display()))?;
    register_font()?;
    let bytes = match format {
        Format::Svg => {
            let mut svg = String::new();
            figure.draw(SVGBackend::with_string(&mut svg, size).into_drawing_area())?;
            svg.into_bytes()
        }
        Format::Png => {
            let mut rgb = vec![0u8; size.0 as usize * size.1 as usize * 3];
            figure.draw(BitMapBackend::with_buffer(&mut rgb, size).into_drawing_area())?;
            let img = image::RgbImage::from_raw(size.0, size.1, rgb).expect("buffer matches size");
            let mut png = Vec::new();
            img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)?;
            png
        }
    };
    write_bytes_atomic(path, &bytes)
}

/// One colour per series, from plotters' palette.
pub fn colour(i: usize) -> RGBColor {
    let (r, g, b) = Palette99::pick(i).rgb();
    RGBColor(r, g, b)
}

/// The colours of classes (places, labels) wherever nodes are coloured by class — `plot --color-by` and
/// `topomap view` — so that a class looks the same in both: Tableau's ten, then olive and cyan, cycled.
pub const CLASS_COLOURS: [(u8, u8, u8); 12] = [
    (78, 121, 167),
    (242, 142, 43),
    (225, 87, 89),
    (118, 183, 178),
    (89, 161, 79),
    (237, 201, 72),
    (176, 122, 161),
    (255, 157, 167),
    (156, 117, 95),
    (186, 176, 172),
    (188, 189, 34),
    (23, 190, 207),
];

/// The colour of class `i` of a sorted class list.
pub fn class_colour(i: usize) -> RGBColor {
    let (r, g, b) = CLASS_COLOURS[i % CLASS_COLOURS.len()];
    RGBColor(r, g, b)
}

/// The chart a map figure is drawn in: x and y in metres over `x` and `y`, with axis descriptions and no grid.
/// `topomap plot` (Fig. 2) and the demo's map (Fig. 3) draw their trajectories, rooms and legends in it, and
/// the map with [`draw_map`].
pub fn map_chart<'a, DB: DrawingBackend>(
    area: &'a DrawingArea<DB, Shift>,
    x: (f64, f64),
    y: (f64, f64),
    label_areas: (u32, u32),
) -> Result<MapChart<'a, DB>> {
    let mut chart = ChartBuilder::on(area)
        .margin(10)
        .x_label_area_size(label_areas.0)
        .y_label_area_size(label_areas.1)
        .build_cartesian_2d(x.0..x.1, y.0..y.1)
        .map_err(drawing)?;
    chart
        .configure_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .disable_mesh()
        .draw()
        .map_err(drawing)?;
    Ok(chart)
}

/// A chart in metres, as [`map_chart`] makes it.
pub type MapChart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// The map's edges in black, then its nodes: each filled with its colour of `fills` and ringed in black (so
/// that pale classes stand out from the white), or, without colours, as small black dots.
pub fn draw_map<DB: DrawingBackend>(
    chart: &mut MapChart<'_, DB>,
    map: &Map,
    fills: Option<&[RGBColor]>,
) -> Result<()> {
    let at = |j: usize| (map.node(j).position[0], map.node(j).position[1]);
    chart
        .draw_series(
            map.edges()
                .map(|(a, b)| PathElement::new(vec![at(a), at(b)], BLACK.stroke_width(1))),
        )
        .map_err(drawing)?;
    match fills {
        None => chart
            .draw_series((0..map.len()).map(|j| Circle::new(at(j), 3, BLACK.filled())))
            .map_err(drawing)?,
        Some(fills) => chart
            .draw_series((0..map.len()).flat_map(|j| {
                [
                    Circle::new(at(j), 4, fills[j].filled()),
                    Circle::new(at(j), 4, BLACK.stroke_width(1)),
                ]
            }))
            .map_err(drawing)?,
    };
    Ok(())
}

/// A plotters error as the figure's.
pub fn drawing(e: impl std::fmt::Debug) -> anyhow::Error {
    anyhow::anyhow!("drawing the figure: {e:?}")
}
