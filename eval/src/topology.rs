//! The paper's Section IV-B — how well the nodes cover the trajectories.
//!
//! For each area, every run feeds the area's sequences in a random order (seeded per run) to one map, then
//! measures the distance from every input position to its nearest node (mean and maximum), the node and edge
//! counts, and the longest edge; reported as mean ± sample standard deviation over the runs, beside the
//! paper's mean and maximum distance.

use std::collections::BTreeMap;

use anyhow::Result;
use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};
use topomap_io::error::bad;
use topomap_io::frames::{feed, Frames};
use topomap_mapper::{Map, Params};

use crate::experiment::Experiment;
use crate::harness::{mean_std, run_rng, Area};
use crate::paper::{self, paper};
use crate::report::{self, Settings};

/// What the experiment runs with.
#[derive(Debug, Clone)]
pub struct Config {
    /// The data folder as given, for the report.
    pub data: Option<String>,
    /// The mapper's parameters.
    pub params: Params,
    /// Runs per area, each with its own random order of the sequences.
    pub runs: u64,
    /// Seed of the random orders.
    pub seed: u64,
}

/// One area's result over all runs.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct AreaResult {
    /// The area's sequences.
    pub sequences: Vec<String>,
    /// Runs.
    pub runs: u64,
    /// Mean distance from an input position to its nearest node, mean over runs.
    pub mean: f64,
    /// Its std over runs.
    pub mean_std: f64,
    /// Maximum distance, mean over runs.
    pub max: f64,
    /// Its std over runs.
    pub max_std: f64,
    /// Nodes, mean over runs.
    pub nodes: f64,
    /// Its std over runs.
    pub nodes_std: f64,
    /// Edges, mean over runs.
    pub edges: f64,
    /// Its std over runs.
    pub edges_std: f64,
    /// The longest edge, mean over runs.
    pub longest_edge: f64,
    /// Its std over runs.
    pub longest_edge_std: f64,
}

/// The coverage of one map.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Coverage {
    /// Mean distance from an input position to its nearest node.
    pub mean: f64,
    /// Maximum distance.
    pub max: f64,
    /// Nodes.
    pub nodes: usize,
    /// Edges.
    pub edges: usize,
    /// The longest edge.
    pub longest_edge: f64,
}

/// The report of `eval topology`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Report {
    /// `topology`.
    pub experiment: String,
    /// What it ran with.
    pub settings: Settings,
    /// By area.
    pub areas: BTreeMap<String, AreaResult>,
    /// The paper's Section IV-B values, by area.
    pub paper: BTreeMap<String, paper::Topology>,
}

/// Section IV-B: how well the nodes cover the trajectories.
pub struct Topology;

impl Experiment for Topology {
    const NAME: &'static str = "topology";
    type Input = [Area];
    type Config = Config;
    type Report = Report;

    /// Runs the experiment on every area.
    fn run(areas: &[Area], cfg: &Config) -> Result<Report> {
        let mut results = BTreeMap::new();
        for area in areas {
            results.insert(
                area.name.clone(),
                evaluate(&area.sequences, &cfg.params, cfg.runs, cfg.seed)?,
            );
        }
        Ok(Report {
            experiment: Topology::NAME.to_string(),
            settings: Settings::new(
                cfg.data.as_deref(),
                areas,
                Some(cfg.runs),
                Some(cfg.seed),
                cfg.params,
            )?,
            areas: results,
            paper: paper().topology.clone(),
        })
    }

    fn markdown(report: &Report) -> String {
        markdown(report)
    }

    fn text(report: &Report) -> String {
        report.table()
    }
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

impl Report {
    /// The text table: a row per area, the paper's values in brackets.
    pub fn table(&self) -> String {
        let mut out = format!(
            "Topology (λ = {}), mean(std) over runs; paper in brackets\n",
            self.settings.params.lambda
        );
        out += &format!(
            "{:<22} {:>4} {:>26} {:>26} {:>14} {:>14} {:>13}\n",
            "area", "runs", "mean distance", "max distance", "nodes", "edges", "longest edge"
        );
        for (area, r) in &self.areas {
            let paper = self.paper.get(area);
            let with_paper = |v: f64, s: f64, p: Option<(f64, f64)>| match p {
                Some((pv, ps)) => format!("{v:.3}({s:.3}) [{pv:.3}({ps:.3})]"),
                None => format!("{v:.3}({s:.3}) [—]"),
            };
            out += &format!(
                "{:<22} {:>4} {:>26} {:>26} {:>14} {:>14} {:>13}\n",
                area,
                r.runs,
                with_paper(r.mean, r.mean_std, paper.map(|p| (p.mean, p.mean_std))),
                with_paper(r.max, r.max_std, paper.map(|p| (p.max, p.max_std))),
                format!("{:.1}({:.1})", r.nodes, r.nodes_std),
                format!("{:.1}({:.1})", r.edges, r.edges_std),
                format!("{:.3}({:.3})", r.longest_edge, r.longest_edge_std),
            );
        }
        out
    }
}

/// The report as a markdown section in Table I's layout: ours beside the paper's.
fn markdown(report: &Report) -> String {
    let mut md = format!(
        "## Topology (Section IV-B, Table I)\n\n{}\nDistance from every input position to its nearest node \
         (λ = {}), mean(std) over runs; the paper's values (λ = {}) beside ours, — where the paper has \
         no such area.\n\n\
         | area | mean distance | paper | max distance | paper | nodes | edges | longest edge |\n\
         |---|---|---|---|---|---|---|---|\n",
        report::settings_markdown(&report.settings),
        report.settings.params.lambda,
        paper().lambda,
    );
    for (area, r) in &report.areas {
        let paper = |f: fn(&paper::Topology) -> (f64, f64)| {
            report.paper.get(area).map_or("—".to_string(), |p| {
                let (mean, std) = f(p);
                report::mean_std(mean, std, 3)
            })
        };
        md.push_str(&format!(
            "| {area} | {} | {} | {} | {} | {} | {} | {} |\n",
            report::mean_std(r.mean, r.mean_std, 3),
            paper(|p| (p.mean, p.mean_std)),
            report::mean_std(r.max, r.max_std, 3),
            paper(|p| (p.max, p.max_std)),
            report::mean_std(r.nodes, r.nodes_std, 1),
            report::mean_std(r.edges, r.edges_std, 1),
            report::mean_std(r.longest_edge, r.longest_edge_std, 3),
        ));
    }
    md.push('\n');
    md
}
