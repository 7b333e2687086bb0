//! `topomap objects` and `topomap find`: the ImageNet objects seen around each node, read through GoogLeNet's
//! own classification layer from the node's consolidated features (no retraining), and the reverse query.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Result;
use candle_core::{Device, Tensor};
use serde::Serialize;
use topomap_classifier::imagenet::{imagenet_class_names, resolve_classes};
use topomap_classifier::objects::ObjectHead;
use topomap_mapper::Map;

use topomap_io::error::bad;
use topomap_io::{bad_input, mapfile, paths, provenance};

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
    id: usize,
    position: Vec<f64>,
    objects: Vec<(String, f32)>,
}

/// The map at `map_path` and GoogLeNet's fc layer of `weights`, refused when the map records features made
/// with other weights (or no network at all).
fn map_and_head(map_path: &Path, weights: &Option<PathBuf>) -> Result<(Map, ObjectHead)> {
    let (map, extras) = mapfile::load_with(map_path)?;
    let path = weights.clone().unwrap_or_else(paths::default_weights);
    if weights.is_none() && !path.is_file() {
        return Err(bad_input!(
            "objects need GoogLeNet weights: give --weights FILE, or run `topomap weights download` (it writes {})",
            path.display()
        ));
    }
    let head = ObjectHead::load_fc(&path).map_err(bad)?;
    if extras.provenance.is_some() {
        provenance::check_same(
            &format!("--map {}", map_path.display()),
            extras.provenance.as_ref(),
            &format!("--weights {}", path.display()),
            Some(&provenance::of_weights_file(&path)?),
        )?;
    }
    Ok((map, head))
}

/// The consolidated features of every node as an n × m tensor.
fn node_features(map: &Map, head: &ObjectHead, source: &std::path::Path) -> Result<Tensor> {
    if map.feature_dims() != head.feature_dim() {
        return Err(bad_input!(
            "{}: the map holds {}-d features, but GoogLeNet's fc layer takes {}-d",
            source.display(),
            map.feature_dims(),
            head.feature_dim()
        ));
    }
    let c: Vec<f32> = (0..map.len())
        .flat_map(|j| map.node(j).c.iter().copied())
        .collect();
    Ok(Tensor::from_vec(
        c,
        (map.len(), map.feature_dims()),
        &Device::Cpu,
    )?)
}

pub fn objects(args: ObjectsArgs) -> Result<()> {
    crate::limits::check("--top", args.top, crate::limits::TOP)?;
    let (map, head) = map_and_head(&args.map, &args.weights)?;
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
            .map(|p| top_of(classes.iter().copied().zip(p), args.top))
            .collect()
    };
    let nodes: Vec<NodeObjects> = rows
        .into_iter()
        .enumerate()
        .map(|(id, top)| NodeObjects {
            id,
            position: map.node(id).position.to_vec(),
            objects: top
                .into_iter()
                .map(|(k, p)| (names[k].to_string(), p))
                .collect(),
        })
        .collect();
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    if args.json {
        serde_json::to_writer(&mut out, &nodes)?;
        writeln!(out)?;
    } else {
        for n in &nodes {
            let objs: Vec<String> = n
                .objects
                .iter()
                .map(|(name, p)| format!("{name} {p:.3}"))
                .collect();
            let pos: Vec<String> = n.position.iter().map(|v| format!("{v:.2}")).collect();
            writeln!(out, "{}\t{}\t{}", n.id, pos.join(","), objs.join("; "))?;
        }
    }
    out.flush()?;
    Ok(())
}

/// The `k` most probable (class, probability) pairs, ties to the lower class index.
fn top_of(pairs: impl Iterator<Item = (usize, f32)>, k: usize) -> Vec<(usize, f32)> {
    let mut all: Vec<(usize, f32)> = pairs.collect();
    all.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    all.truncate(k);
    all
}

pub fn find(args: FindArgs) -> Result<()> {
    crate::limits::check("--top", args.top, crate::limits::TOP)?;
    let (map, head) = map_and_head(&args.map, &args.weights)?;
    let class = resolve_classes(std::slice::from_ref(&args.class)).map_err(bad)?[0];
    let c = node_features(&map, &head, &args.map)?;
    let probs = head.probabilities(&c).map_err(bad)?;
    let ranked = top_of(
        probs.iter().enumerate().map(|(j, p)| (j, p[class])),
        args.top,
    );
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    if args.json {
        let rows: Vec<_> = ranked
            .iter()
            .map(|&(j, p)| serde_json::json!({"id": j, "position": map.node(j).position, "probability": p}))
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
