//! `topomap eval topology`: the paper's Section IV-B — how well the nodes cover the trajectories.
//!
//! For each area, every run feeds the area's sequences in a random order (seeded per run) to one map, then
//! measures the distance from every input position to its nearest node (mean and maximum), the node and edge
//! counts, and the longest edge; reported as mean ± sample standard deviation over the runs.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::Result;
use rand::seq::SliceRandom;
use serde::Serialize;
use topomap_mapper::{Map, Params};

use super::report::{self, Settings};
use super::{mean_std, run_rng};
use crate::commands::map::{feed, ParamArgs};
use topomap_io::error::bad;
use topomap_io::frames::Frames;

/// The paper's Table I: (area, mean, mean std, max, max std) with λ = 0.9 over 10 runs.
pub const PAPER: [(&str, f64, f64, f64, f64); 3] = [
    ("freiburg-paths1-2", 0.304, 0.004, 0.873, 0.010),
    ("saarbrucken-paths1-2", 0.314, 0.009, 0.863, 0.020),
    ("saarbrucken-paths3-4", 0.313, 0.022, 0.842, 0.025),
];

/// How well a map's nodes cover its input positions (the paper's Section IV-B), per area.
///
/// Example: topomap eval topology --data ../shared/data/cold --runs 10 --seed 1
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Folder of sequences named <lab>_seq<N>_<condition><k>.csv (feature tables).
    #[arg(long, value_name = "DIR")]
    pub data: PathBuf,
    /// Runs per area, 1 to 1000, each with its own random order of the sequences.
    #[arg(long, default_value_t = 10)]
    pub runs: u64,
    /// Seed of the random orders.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Print JSON (the results page's report: settings, an object per area, the paper's values) instead of a
    /// table.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub params: ParamArgs,
}

/// A row of the paper's Table I.
#[derive(Debug, Clone, Copy, Serialize)]
struct PaperRow {
    mean: f64,
    mean_std: f64,
    max: f64,
    max_std: f64,
}

/// One area's result over all runs.
#[derive(Debug, Clone, Serialize)]
pub struct AreaResult {
    pub sequences: Vec<String>,
    pub runs: u64,
    pub mean: f64,
    pub mean_std: f64,
    pub max: f64,
    pub max_std: f64,
    pub nodes: f64,
    pub nodes_std: f64,
    pub edges: f64,
    pub edges_std: f64,
    pub longest_edge: f64,
    pub longest_edge_std: f64,
}

/// The coverage of one map.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Coverage {
    pub mean: f64,
    pub max: f64,
    pub nodes: usize,
    pub edges: usize,
    pub longest_edge: f64,
}

pub fn run(args: Args) -> Result<()> {
    crate::limits::check("--runs", args.runs, crate::limits::RUNS)?;
    let params = args.params.apply(Params::default())?;
    let areas = report::load_areas(&args.data)?;
    let mut results = BTreeMap::new();
    for area in &areas {
        results.insert(
            area.name.clone(),
            evaluate(&area.sequences, &params, args.runs, args.seed)?,
        );
    }
    if args.json {
        let paper: BTreeMap<&str, PaperRow> = PAPER
            .iter()
            .map(|&(area, mean, mean_std, max, max_std)| {
                (
                    area,
                    PaperRow {
                        mean,
                        mean_std,
                        max,
                        max_std,
                    },
                )
            })
            .collect();
        let report = serde_json::json!({
            "experiment": "topology",
            "settings": Settings {
                data: args.data.display().to_string(),
                sequences: report::sequence_names(&areas),
                runs: Some(args.runs),
                seed: Some(args.seed),
                params,
                feature_dims: report::feature_dims(areas.iter().flat_map(|a| &a.sequences))?,
            },
            "areas": results,
            "paper": paper,
        });
        crate::outln!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_table(&results, &params)?;
    }
    Ok(())
}

/// Runs the experiment on one area's sequences.
pub fn evaluate(sequences: &[Frames], params: &Params, runs: u64, seed: u64) -> Result<AreaResult> {
    let coverages = (0..runs)
        .map(|run| {
            let mut order: Vec<&Frames> = sequences.iter().collect();
            order.shuffle(&mut run_rng(seed, run));
            let first = order[0];
            let mut map =
                Map::new(*params, first.position_dims, first.feature_dims).map_err(bad)?;
            for frames in &order {
                feed(&mut map, frames)?;
            }
            Ok(coverage(&map, sequences))
        })
        .collect::<Result<Vec<Coverage>>>()?;
    let stat = |f: fn(&Coverage) -> f64| mean_std(&coverages.iter().map(f).collect::<Vec<_>>());
    let (mean, mean_std) = stat(|c| c.mean);
    let (max, max_std) = stat(|c| c.max);
    let (nodes, nodes_std) = stat(|c| c.nodes as f64);
    let (edges, edges_std) = stat(|c| c.edges as f64);
    let (longest_edge, longest_edge_std) = stat(|c| c.longest_edge);
    Ok(AreaResult {
        sequences: sequences.iter().map(Frames::name).collect(),
        runs,
        mean,
        mean_std,
        max,
        max_std,
        nodes,
        nodes_std,
        edges,
        edges_std,
        longest_edge,
        longest_edge_std,
    })
}

/// Distances from every input position to its nearest node, and the map's size.
pub fn coverage(map: &Map, sequences: &[Frames]) -> Coverage {
    let (mut sum, mut max, mut count) = (0.0, 0.0f64, 0usize);
    for frames in sequences {
        for k in 0..frames.len() {
            let (_, d) = map
                .nearest(frames.position(k))
                .expect("a fed map has nodes");
            sum += d;
            max = max.max(d);
            count += 1;
        }
    }
    let longest_edge = map
        .edges()
        .map(|(a, b)| distance(map.node(a).position, map.node(b).position))
        .fold(0.0, f64::max);
    Coverage {
        mean: sum / count as f64,
        max,
        nodes: map.len(),
        edges: map.edge_count(),
        longest_edge,
    }
}

fn distance(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt()
}

fn print_table(results: &BTreeMap<String, AreaResult>, params: &Params) -> Result<()> {
    crate::outln!(
        "Topology (λ = {}), mean(std) over runs; paper in brackets",
        params.lambda
    );
    crate::outln!(
        "{:<22} {:>4} {:>26} {:>26} {:>14} {:>14} {:>13}",
        "area",
        "runs",
        "mean distance",
        "max distance",
        "nodes",
        "edges",
        "longest edge"
    );
    for (area, r) in results {
        let paper = PAPER.iter().find(|p| p.0 == area);
        let with_paper = |v: f64, s: f64, p: Option<(f64, f64)>| match p {
            Some((pv, ps)) => format!("{v:.3}({s:.3}) [{pv:.3}({ps:.3})]"),
            None => format!("{v:.3}({s:.3})"),
        };
        crate::outln!(
            "{:<22} {:>4} {:>26} {:>26} {:>14} {:>14} {:>13}",
            area,
            r.runs,
            with_paper(r.mean, r.mean_std, paper.map(|p| (p.1, p.2))),
            with_paper(r.max, r.max_std, paper.map(|p| (p.3, p.4))),
            format!("{:.1}({:.1})", r.nodes, r.nodes_std),
            format!("{:.1}({:.1})", r.edges, r.edges_std),
            format!("{:.3}({:.3})", r.longest_edge, r.longest_edge_std),
        );
    }
    Ok(())
}

/// The report as a markdown section in Table I's layout: ours beside the paper's.
pub fn markdown(report: &serde_json::Value) -> Result<String> {
    let lambda = report::number(report, &["settings", "params", "lambda"])?;
    let mut md = format!(
        "## Topology (Section IV-B, Table I)\n\n{}\nDistance from every input position to its nearest node \
         (λ = {lambda}), mean(std) over runs.\n\n\
         | area | mean distance | paper | max distance | paper | nodes | edges | longest edge |\n\
         |---|---|---|---|---|---|---|---|\n",
        report::settings_markdown(report)?
    );
    for (area, r) in report::object(report, &["areas"])? {
        let n = |k: &str| report::number(r, &[k]).map_err(|e| e.context(format!("areas.{area}")));
        let paper = |k: &str, s: &str| match report.get("paper").and_then(|p| p.get(area)) {
            Some(p) => Ok::<_, anyhow::Error>(report::mean_std(
                report::number(p, &[k])?,
                report::number(p, &[s])?,
                3,
            )),
            None => Ok("—".to_string()),
        };
        md.push_str(&format!(
            "| {area} | {} | {} | {} | {} | {} | {} | {} |\n",
            report::mean_std(n("mean")?, n("mean_std")?, 3),
            paper("mean", "mean_std")?,
            report::mean_std(n("max")?, n("max_std")?, 3),
            paper("max", "max_std")?,
            report::mean_std(n("nodes")?, n("nodes_std")?, 1),
            report::mean_std(n("edges")?, n("edges_std")?, 1),
            report::mean_std(n("longest_edge")?, n("longest_edge_std")?, 3),
        ));
    }
    md.push('\n');
    Ok(md)
}
