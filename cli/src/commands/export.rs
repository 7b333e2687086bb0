//! `topomap export`: a saved map as JSON or CSV on stdout.

use std::io::Write;
use std::path::PathBuf;

use anyhow::Result;
use serde::Serialize;
use topomap_mapper::Map;

use topomap_io::mapfile;
use topomap_mapper::Params;

/// Print a saved map as JSON (params, nodes, edges) or CSV (one row per node).
///
/// Example: topomap export --map fr.map --format json > fr.json
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The map file.
    #[arg(long, value_name = "MAP")]
    pub map: PathBuf,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Json)]
    pub format: Format,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum Format {
    /// `{"params": {...}, "nodes": [{"id", "position", "c", "delta"}], "edges": [[i, j], ...]}`.
    Json,
    /// One row per node: id, position (x, y[, z]), c_…, delta_… named after the feature table's columns when
    /// the map records them (c_f0, delta_f0, …), by index otherwise (c_0…c_{m-1}, delta_0…delta_{m-1}).
    Csv,
}

#[derive(Serialize)]
struct ExportJson<'a> {
    params: Params,
    nodes: Vec<NodeJson<'a>>,
    edges: Vec<[usize; 2]>,
}

#[derive(Serialize)]
struct NodeJson<'a> {
    id: usize,
    position: &'a [f64],
    c: &'a [f32],
    delta: &'a [f32],
}

pub fn run(args: Args) -> Result<()> {
    let (map, extras) = mapfile::load_with(&args.map)?;
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    let columns = extras.provenance.map(|p| p.columns).unwrap_or_default();
    match args.format {
        Format::Json => write_json(&map, &mut out)?,
        Format::Csv => write_csv(&map, &columns, &mut out)?,
    }
    out.flush()?;
    Ok(())
}

/// The JSON export of a map.
pub fn write_json(map: &Map, out: &mut dyn Write) -> Result<()> {
    let nodes = (0..map.len())
        .map(|id| {
            let node = map.node(id);
            NodeJson {
                id,
                position: node.position,
                c: node.c,
                delta: node.delta,
            }
        })
        .collect();
    let export = ExportJson {
        params: *map.params(),
        nodes,
        edges: map.edges().map(|(a, b)| [a, b]).collect(),
    };
    serde_json::to_writer(&mut *out, &export)?;
    writeln!(out)?;
    Ok(())
}

/// The CSV export of a map: one row per node; the features' columns are named after `columns` (a feature
/// table's column names, as the map records them) when there is one per feature, by index otherwise.
pub fn write_csv(map: &Map, columns: &[String], out: &mut dyn Write) -> Result<()> {
    let mut csv = csv::Writer::from_writer(out);
    let mut header = vec!["id".to_string()];
    header.extend(
        ["x", "y", "z"]
            .iter()
            .take(map.position_dims())
            .map(|s| s.to_string()),
    );
    let names: Vec<String> = if columns.len() == map.feature_dims() {
        columns.to_vec()
    } else {
        (0..map.feature_dims()).map(|i| i.to_string()).collect()
    };
    header.extend(names.iter().map(|n| format!("c_{n}")));
    header.extend(names.iter().map(|n| format!("delta_{n}")));
    csv.write_record(&header)?;
    for id in 0..map.len() {
        let node = map.node(id);
        let mut row = vec![id.to_string()];
        row.extend(node.position.iter().map(f64::to_string));
        row.extend(node.c.iter().chain(node.delta).map(f32::to_string));
        csv.write_record(&row)?;
    }
    csv.flush()?;
    Ok(())
}
