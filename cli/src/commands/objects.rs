//! `topomap objects` and `topomap find`: the ImageNet objects seen around each node, read through the
//! network's own classification layer (GoogLeNet's or EfficientNet-Lite0's) from the node's consolidated
//! features (no retraining), and the reverse query.

use std::io::Write;
use std::path::PathBuf;

use anyhow::Result;
use serde::Serialize;
use topomap::classifier::imagenet::{imagenet_class_names, resolve_classes};
use topomap::classifier::objects::top_classes;
use topomap::io::error::bad;
use topomap::model::Backbone;
use topomap::semantics::nodes::{map_and_head, node_features, rank_by_class};

/// List the objects seen around every node of a map (softmax of the network's classification layer on c_j:
/// GoogLeNet's fc, or EfficientNet-Lite0's _fc for a map of its features).
///
/// With --classes, the softmax runs over those classes only (the paper's 13-class view is `--classes paper`).
///
/// Example: topomap objects --map cold.map --weights googlenet.safetensors --top 5
#[derive(Debug, clap::Args)]
pub struct ObjectsArgs {
    /// The map (built from a network's features: GoogLeNet's 1024-d or EfficientNet-Lite0's 1280-d).
    #[arg(long, value_name = "MAP")]
    pub map: PathBuf,
    /// The network's weights (its classification layer is used) [default: the file of --backbone in the data
    /// folder; see `topomap weights`].
    #[arg(long, value_name = "FILE")]
    pub weights: Option<PathBuf>,
    /// The network: googlenet or efficientnet-lite0 [default: the one --weights holds, else the one the map
    /// records, else googlenet].
    #[arg(long, value_name = "NAME")]
    pub backbone: Option<Backbone>,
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
    /// The map (built from a network's features: GoogLeNet's 1024-d or EfficientNet-Lite0's 1280-d).
    #[arg(long, value_name = "MAP")]
    pub map: PathBuf,
    /// The network's weights [default: the file of --backbone in the data folder; see `topomap weights`].
    #[arg(long, value_name = "FILE")]
    pub weights: Option<PathBuf>,
    /// The network: googlenet or efficientnet-lite0 [default: the one --weights holds, else the one the map
    /// records, else googlenet].
    #[arg(long, value_name = "NAME")]
    pub backbone: Option<Backbone>,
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

pub fn objects(args: ObjectsArgs) -> Result<()> {
    topomap::limits::check("--top", args.top, topomap::limits::TOP)?;
    let (map, head) = map_and_head(
        &args.map,
        args.weights.as_deref(),
        args.backbone,
        "`topomap objects`",
    )?;
    let c = node_features(&map, &head, &args.map)?;
    let names = imagenet_class_names();
    let rows: Vec<Vec<(usize, f32)>> = if args.classes.is_empty() {
        head.top_k(&c, args.top).map_err(bad)?
    } else {
        let classes = if args.classes == ["paper"] {
            topomap::classifier::imagenet::PAPER_OBJECT_INDICES.to_vec()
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
    let (map, head) = map_and_head(
        &args.map,
        args.weights.as_deref(),
        args.backbone,
        "`topomap find`",
    )?;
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
