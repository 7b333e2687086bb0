//! `topomap objects` and `topomap find`: the ImageNet objects seen around each node, read through GoogLeNet's
//! own classification layer from the node's consolidated features (no retraining), and the reverse query.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Result;
use serde::Serialize;
use topomap_classifier::imagenet::{imagenet_class_names, resolve_classes};
use topomap_classifier::objects::top_classes;
use topomap_eval::nodes::{load_head, node_features, rank_by_class};

use topomap_io::error::bad;
use topomap_io::{mapfile, provenance};
use topomap_mapper::Map;

/// List the objects seen around every node of a map (softmax of GoogLeNet's fc layer on c_j).
///
/// With --classes, the softmax runs over those classes only (the paper's 13-class view is `--classes paper`).
///
/// Example: topomap objects --map cold.map --weights googlenet.safetensors --top 5
#[derive(Debug, clap::Args)]
pub struct ObjectsArgs {
    /// The map (built from 1024-d GoogLeNet features).
    #[arg(long, value_name = "MAP")]
    pub map: PathBuf,
    /// GoogLeNet weights (its `fc` layer is used) [default: the file `topomap weights download` writes].
    #[arg(long, value_name = "FILE")]
    pub weights: Option<PathBuf>,
    /// How many classes to list per node, 1 to 1000.
    #[arg(long, default_value_t = 5)]
    pub top: usize,
    /// Restrict to these ImageNet classes (comma-separated names; `paper` = the paper's 13 objects).
    #[arg(long, value_delimiter = ',')]
    pub classes: Vec<String>,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// Rank the nodes of a map by the probability of one ImageNet class: where was a photocopier seen?
///
/// Example: topomap find --map cold.map --weights googlenet.safetensors --class photocopier --top 10
#[derive(Debug, clap::Args)]
pub struct FindArgs {
    /// The map (built from 1024-d GoogLeNet features).
    #[arg(long, value_name = "MAP")]
    pub map: PathBuf,
    /// GoogLeNet weights [default: the file `topomap weights download` writes].
    #[arg(long, value_name = "FILE")]
    pub weights: Option<PathBuf>,
    /// The ImageNet class name.
    #[arg(long)]
    pub class: String,
    /// How many nodes to list, 1 to 1000.
    #[arg(long, default_value_t = 10)]
    pub top: usize,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Serialize)]
struct NodeObjects {
    node: usize,
    position: Vec<f64>,
    objects: Vec<Object>,
}

#[derive(Debug, Serialize)]
struct Object {
    class: String,
    probability: f32,
}

/// The map at `map_path` and GoogLeNet's fc layer of `weights`, refused when the map records features made
/// with other weights (or by no network at all) of the same dimension.
fn map_and_head(
    map_path: &Path,
    weights: Option<&Path>,
    what: &str,
) -> Result<(Map, topomap_classifier::objects::ObjectHead)> {
    let (map, extras) = mapfile::load_with(map_path)?;
    let head = load_head(weights, what)?;
    if extras.provenance.is_some() {
        let path = weights.map_or_else(topomap_io::paths::default_weights, Path::to_path_buf);
        provenance::check_same(
            &format!("--map {}", map_path.display()),
            extras.provenance.as_ref(),
            &format!("--weights {}", path.display()),
            Some(&provenance::of_weights_file(&path)?),
        )?;
    }
    Ok((map, head))
}

pub fn objects(args: ObjectsArgs) -> Result<()> {
    topomap::limits::check("--top", args.top, topomap::limits::TOP)?;
    let (map, head) = map_and_head(&args.map, args.weights.as_deref(), "`topomap objects`")?;
    let c = node_features(&map, &head, &args.map)?;
    let names = imagenet_class_names();
    let rows: Vec<Vec<(usize, f32)>> = if args.classes.is_empty() {
        head.top_k(&c, args.top).map_err(bad)?
    } else {
        let classes = if args.classes == ["paper"] {
            topomap_classifier::imagenet::PAPER_OBJECT_INDICES.to_vec()
        } else {
            resolve_classes(&args.classes).map_err(bad)?
        };
        head.subset_softmax(&c, &classes)
            .map_err(bad)?
            .into_iter()
            .map(|p| {
                top_classes(&p, args.top)
                    .into_iter()
                    .map(|(i, p)| (classes[i], p))
                    .collect()
            })
            .collect()
    };
    let nodes: Vec<NodeObjects> = rows
        .into_iter()
        .enumerate()
        .map(|(node, top)| NodeObjects {
            node,
            position: map.node(node).position.to_vec(),
            objects: top
                .into_iter()
                .map(|(k, probability)| Object {
                    class: names[k].to_string(),
                    probability,
                })
                .collect(),
        })
        .collect();
    let mut out = crate::stdout::buffered()?;
    if args.json {
        serde_json::to_writer(&mut out, &nodes)?;
        writeln!(out)?;
    } else {
        for n in &nodes {
            let objs: Vec<String> = n
                .objects
                .iter()
                .map(|o| format!("{} {:.3}", o.class, o.probability))
                .collect();
            let pos: Vec<String> = n.position.iter().map(|v| format!("{v:.2}")).collect();
            writeln!(out, "{}\t{}\t{}", n.node, pos.join(","), objs.join("; "))?;
        }
    }
    out.flush()?;
    Ok(())
}

pub fn find(args: FindArgs) -> Result<()> {
    topomap::limits::check("--top", args.top, topomap::limits::TOP)?;
    let (map, head) = map_and_head(&args.map, args.weights.as_deref(), "`topomap find`")?;
    let class = resolve_classes(std::slice::from_ref(&args.class)).map_err(bad)?[0];
    let c = node_features(&map, &head, &args.map)?;
    let probs = head.probabilities(&c).map_err(bad)?;
    let ranked = rank_by_class(&probs, class, args.top);
    let mut out = crate::stdout::buffered()?;
    if args.json {
        let rows: Vec<_> = ranked
            .iter()
            .map(|&(j, p)| {
                serde_json::json!({
                    "node": j,
                    "position": map.node(j).position,
                    "class": imagenet_class_names()[class],
                    "probability": p,
                })
            })
            .collect();
        serde_json::to_writer(&mut out, &rows)?;
        writeln!(out)?;
    } else {
        writeln!(out, "node\tposition\tP({})", imagenet_class_names()[class])?;
        for (j, p) in ranked {
            let pos: Vec<String> = map
                .node(j)
                .position
                .iter()
                .map(|v| format!("{v:.2}"))
                .collect();
            writeln!(out, "{j}\t{}\t{p:.4}", pos.join(","))?;
        }
    }
    out.flush()?;
    Ok(())
}
