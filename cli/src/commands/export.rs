//! `topomap export`: a saved map as JSON, CSV, GraphML or networkx's node-link JSON on stdout
//! ([`topomap_io::graph`]).

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Result;
use topomap_classifier::PlaceModel;
use topomap_eval::nodes::{self, Wins};
use topomap_io::error::bad;
use topomap_io::{bad_input, dataset, graph, mapfile};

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
    /// Frames whose winners give every node its frames won and majority label (feature tables, feature files,
    /// image datasets; only positions and labels are read); repeat for several.
    #[arg(long = "input", short, value_name = "FILE")]
    pub inputs: Vec<PathBuf>,
    /// The label column counted over the frames a node wins [default: place, when the inputs have it].
    #[arg(long, value_name = "COLUMN")]
    pub label: Option<String>,
    /// A place model from `train-places`: every node's predicted place.
    #[arg(long, value_name = "MODEL")]
    pub model: Option<PathBuf>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    /// `{"params", "nodes": [{"node", "position", "c", "delta", …}], "edges": [[a, b], …]}`.
    Json,
    /// One row per node: node, x, y[, z], facts, c_0…c_{m-1}, delta_0…delta_{m-1}.
    Csv,
    /// GraphML: node attributes x, y[, z] and the facts, edge attribute length.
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
        let mut sources: Vec<&Path> = args.inputs.iter().map(PathBuf::as_path).collect();
        sources.extend(
            [Some(args.map.as_path()), args.model.as_deref()]
                .into_iter()
                .flatten(),
        );
        topomap_io::atomic::check_not_an_input(edges, "--edges", &sources)?;
        topomap_io::atomic::check_writable(edges)?;
    }
    let map = mapfile::load(&args.map)?;
    let frames = args
        .inputs
        .iter()
        .map(|p| dataset::trajectory(p))
        .collect::<Result<Vec<_>>>()?;
    if let Some(label) = &args.label {
        for f in &frames {
            f.label_column(label)?;
        }
    }
    let wins = (!frames.is_empty())
        .then(|| Wins::of(&map, &frames, args.label.as_deref().unwrap_or("place")));
    let model = args
        .model
        .as_deref()
        .map(|m| PlaceModel::load(m).map_err(bad))
        .transpose()?;
    let places = nodes::places(&map, model.as_ref())?;
    let facts = nodes::facts(&map, wins.as_ref(), places.as_deref());

    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    match args.format {
        Format::Json => graph::write_json(&map, &facts, &mut out)?,
        Format::Csv => graph::write_csv(&map, &facts, &mut out)?,
        Format::Graphml => graph::write_graphml(&map, &facts, &mut out)?,
        Format::NodeLink => graph::write_node_link(&map, &facts, &mut out)?,
    }
    out.flush()?;
    if let Some(edges) = &args.edges {
        topomap_io::atomic::write_atomic(edges, |w| graph::write_edges_csv(&map, w))?;
    }
    Ok(())
}
