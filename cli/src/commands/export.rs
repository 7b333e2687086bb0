//! `topomap export`: a saved map as JSON, CSV, GraphML or networkx's node-link JSON on stdout
//! ([`topomap::io::graph`]).

use std::io::Write;
use std::path::PathBuf;

use anyhow::Result;
use topomap::io::{bad_input, graph, mapfile};
use topomap::semantics::nodes::{self, Wins};

use crate::flags::{NodeArgs, NodeSources};

/// Print a saved map as JSON, CSV, GraphML or node-link JSON (networkx, Gephi and d3 read the last two).
///
/// With --input, every node also carries the frames it wins and their majority label; with --model, its
/// predicted place. The schemas are in docs/formats.md.
///
/// Example: topomap export --map fr.map --format graphml --input fr1.csv --model places.model > fr.graphml
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The map file.
    #[arg(long, value_name = "MAP")]
    pub map: PathBuf,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Json)]
    pub format: Format,
    /// With --format csv: also write the edges, one row each (`source,target,length`), to this file.
    #[arg(long, value_name = "FILE")]
    pub edges: Option<PathBuf>,
    #[command(flatten)]
    pub nodes: NodeArgs,
    #[command(flatten)]
    pub robot: crate::inputs::RobotArgs,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    /// `{"params", "nodes": [{"node", "position", "c", "delta", …}], "edges": [[a, b], …]}`.
    Json,
    /// One row per node: node, x, y[, z], facts, then c_…, delta_… named after the feature table's columns
    /// when the map records them (c_f0, delta_f0, …), by index otherwise (c_0…c_{m-1}, delta_0…delta_{m-1}).
    /// A text cell starting with =, +, -, @, a tab or a carriage return gets a leading ' (a spreadsheet then
    /// shows it as text instead of running it as a formula); numbers are written as they are.
    Csv,
    /// GraphML: node attributes x, y[, z] and the facts, edge attribute length. Characters XML 1.0 forbids
    /// are written as U+FFFD.
    Graphml,
    /// networkx's node_link_data JSON: nodes with id and the GraphML attributes, edges with source and target.
    NodeLink,
}

pub fn run(args: Args) -> Result<()> {
    if args.edges.is_some() && args.format != Format::Csv {
        return Err(bad_input!(
            "--edges: an edges file goes with --format csv (the other formats hold the edges)"
        ));
    }
    if let Some(edges) = &args.edges {
        let mut sources = args.nodes.files();
        sources.push(&args.map);
        topomap::io::atomic::check_not_an_input(edges, "--edges", &sources)?;
        topomap::io::atomic::check_writable(edges)?;
    }
    let (map, extras) = mapfile::load_with(&args.map)?;
    let feature_names = extras.provenance.map(|p| p.columns).unwrap_or_default();
    let NodeSources { runs, model } = args.nodes.read(&args.robot)?;
    let wins = (!runs.is_empty()).then(|| Wins::of(&map, &runs, args.nodes.label()));
    let places = nodes::places(&map, model.as_ref())?;
    let facts = nodes::facts(&map, wins.as_ref(), places.as_deref());

    let mut out = crate::stdout::buffered()?;
    match args.format {
        Format::Json => graph::write_json(&map, &facts, &mut out)?,
        Format::Csv => graph::write_csv(&map, &facts, &feature_names, &mut out)?,
        Format::Graphml => graph::write_graphml(&map, &facts, &mut out)?,
        Format::NodeLink => graph::write_node_link(&map, &facts, &mut out)?,
    }
    out.flush()?;
    if let Some(edges) = &args.edges {
        topomap::io::atomic::write_atomic(edges, |w| graph::write_edges_csv(&map, w))?;
    }
    Ok(())
}
