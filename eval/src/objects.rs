//! The paper's Section IV-C (Table II) — do the nodes still name the objects their images show?
//!
//! One map per sequence, fed in capture order (no random choice: the experiment has no runs and no seed), for
//! PM and PM−VP (persistence off). Objects are read through GoogLeNet's own classification layer, so the
//! features must be GoogLeNet's 1024-d ones.
//!
//! ```text
//! accuracy = #{(i, j): j took image i, top1(v_i) ∈ top5(c_j)} / #{(i, j): j took image i}
//! err_mean = 1 / (b k) Σ_j ‖o_j − m_j‖₁        b = 13 classes, k = the nodes of all maps
//!   o_j = softmax over the 13 classes of the logits of c_j
//!   m_j = mean over the images node j won (Eq. (2)) of their 13-class softmax
//! ```
//!
//! "Node j took image i" means j consolidated it (Eqs. (4), (6)) or was inserted by it (Eq. (3) builds c_η
//! from it); top-1 and top-5 are over the 1000 ImageNet classes, as the paper's TOP-1/TOP-5 labels are.
//! c_j is read from the finished map.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Result;
use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};
use topomap_classifier::imagenet::{PAPER_OBJECTS, PAPER_OBJECT_INDICES};
use topomap_classifier::objects::GOOGLENET_FEATURE_DIM;
use topomap_classifier::ObjectHead;
use topomap_io::error::bad;
use topomap_io::frames::{check_dims, Frames};
use topomap_io::{bad_input, cold};
use topomap_mapper::{Map, Params};

use crate::experiment::Experiment;
use crate::harness::same_dims;
use crate::paper::{self, paper};
use crate::report::{self, Settings};

/// What the experiment runs with.
#[derive(Debug, Clone)]
pub struct Config {
    /// The data folder as given, for the report; `None` for sequences given one by one.
    pub data: Option<String>,
    /// The mapper's parameters of PM (PM−VP turns persistence off).
    pub params: Params,
    /// GoogLeNet's classification layer, which reads the objects off the features.
    pub head: ObjectHead,
}

/// The report of `eval objects`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Report {
    /// `objects`.
    pub experiment: String,
    /// What it ran with (no runs, no seed).
    pub settings: Settings,
    /// The paper's 13 object classes.
    pub classes: [String; 13],
    /// PM and PM−VP.
    pub variants: Vec<VariantResult>,
    /// The paper's Table II, per lab.
    pub paper: paper::Objects,
}

/// One method's numbers.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct VariantResult {
    /// `PM` or `PM-VP`.
    pub variant: String,
    /// Share of (image, node that took it) pairs whose image's TOP-1 class is among the node's TOP-5.
    pub accuracy: f64,
    /// (image, node that took it) pairs counted by the accuracy.
    pub pairs: usize,
    /// err_mean over all maps.
    pub err_mean: f64,
    /// k: the nodes of all maps.
    pub nodes: usize,
    /// Per map.
    pub per_sequence: Vec<SequenceResult>,
}

/// One map's numbers.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SequenceResult {
    /// The sequence.
    pub sequence: String,
    /// Nodes of its map.
    pub nodes: usize,
    /// Its accuracy.
    pub accuracy: f64,
    /// Its err_mean.
    pub err_mean: f64,
}

/// Sums over one map.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Sums {
    /// Pairs whose image's top-1 class is among the node's top 5.
    pub hits: usize,
    /// (image, node that took it) pairs.
    pub pairs: usize,
    /// Σ_j ‖o_j − m_j‖₁.
    pub l1: f64,
    /// Nodes of the map.
    pub nodes: usize,
}

impl Sums {
    fn accuracy(&self) -> f64 {
        if self.pairs == 0 {
            0.0
        } else {
            self.hits as f64 / self.pairs as f64
        }
    }

    fn err_mean(&self, b: usize) -> f64 {
        err_mean(self.l1, b, self.nodes)
    }
}

/// err_mean from Σ_j ‖o_j − m_j‖₁ over `k` nodes and `b` classes.
pub fn err_mean(l1: f64, b: usize, k: usize) -> f64 {
    if k == 0 {
        0.0
    } else {
        l1 / (b * k) as f64
    }
}

/// ‖a − b‖₁.
pub fn l1_distance(a: &[f32], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(&x, &y)| (f64::from(x) - y).abs())
        .sum()
}

/// The feature dimension of `sequences`, or bad input unless they are GoogLeNet's 1024-d features.
pub fn check_features(sequences: &[Frames]) -> Result<usize> {
    let feature_dims = same_dims(sequences.iter())?;
    if feature_dims != GOOGLENET_FEATURE_DIM {
        return Err(bad_input!(
            "{}: {feature_dims}-d features, but `eval objects` reads objects through GoogLeNet's classification \
             layer, which takes {GOOGLENET_FEATURE_DIM}-d GoogLeNet features: give feature files from `topomap \
             extract` (or image datasets with --weights)",
            sequences[0].source.display()
        ));
    }
    Ok(feature_dims)
}

/// Section IV-C (Table II): do the nodes still name the objects their images show?
pub struct Objects;

impl Experiment for Objects {
    const NAME: &'static str = "objects";
    type Input = [Frames];
    type Config = Config;
    type Report = Report;

    /// Runs the experiment on `sequences` (GoogLeNet's 1024-d features) with the classification layer of
    /// `cfg`.
    fn run(sequences: &[Frames], cfg: &Config) -> Result<Report> {
        let feature_dims = check_features(sequences)?;
        let params = cfg.params;
        let variants = [
            ("PM", params),
            (
                "PM-VP",
                Params {
                    persistence: false,
                    ..params
                },
            ),
        ]
        .into_iter()
        .map(|(name, p)| evaluate(name, sequences, &cfg.head, p))
        .collect::<Result<Vec<_>>>()?;
        Ok(Report {
            experiment: Objects::NAME.to_string(),
            settings: Settings {
                data: Some(cfg.data.clone().unwrap_or_else(|| "(inputs)".to_string())),
                sequences: grouped(sequences),
                runs: None,
                seed: None,
                params,
                feature_dims,
            },
            classes: PAPER_OBJECTS.map(String::from),
            variants,
            paper: paper().objects.clone(),
        })
    }

    fn markdown(report: &Report) -> String {
        markdown(report)
    }

    fn text(report: &Report) -> String {
        report.table()
    }
}

impl Report {
    /// The text table: a row per method, then the paper's per lab.
    pub fn table(&self) -> String {
        let mut out = String::from(
            "Objects (Sec. IV-C): image top-1 among node top-5, and err_mean over the paper's 13 classes\n",
        );
        out += &format!(
            "{:<6} {:>9} {:>10} {:>7} {:>8}\n",
            "method", "accuracy", "err_mean", "nodes", "pairs"
        );
        for v in &self.variants {
            out += &format!(
                "{:<6} {:>9.4} {:>10.5} {:>7} {:>8}\n",
                v.variant, v.accuracy, v.err_mean, v.nodes, v.pairs
            );
        }
        for (lab, p) in &self.paper.labs {
            out += &format!(
                "paper {lab}: PM accuracy {:.4}, err_mean {:.4}({:.4}); PM-VP err_mean {:.4}({:.4})\n",
                p.pm_top5_accuracy,
                p.pm_err_mean,
                p.pm_err_mean_std,
                p.pm_vp_err_mean,
                p.pm_vp_err_mean_std
            );
        }
        out
    }
}

/// Every `.csv` and `.safetensors` file of `dir`, in name order.
pub fn sequence_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let entries =
        std::fs::read_dir(dir).map_err(|e| bad_input!("{}: cannot list: {e}", dir.display()))?;
    let mut files = Vec::new();
    for entry in entries {
        let path = entry
            .map_err(|e| bad_input!("{}: cannot list: {e}", dir.display()))?
            .path();
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        if matches!(ext.as_deref(), Some("csv" | "safetensors")) {
            files.push(path);
        }
    }
    if files.is_empty() {
        return Err(bad_input!(
            "{}: no feature tables (.csv) or feature files (.safetensors) in this folder",
            dir.display()
        ));
    }
    files.sort();
    Ok(files)
}

/// Sequence names by COLD area where the name is a COLD one, else under `other`.
fn grouped(sequences: &[Frames]) -> BTreeMap<String, Vec<String>> {
    let mut out: BTreeMap<String, Vec<String>> = BTreeMap::new();
    for f in sequences {
        let name = f.name();
        let area =
            cold::SequenceName::parse(&name).map_or_else(|| "other".to_string(), |n| n.area());
        out.entry(area).or_default().push(name);
    }
    out
}

/// One method over every sequence.
pub fn evaluate(
    variant: &str,
    sequences: &[Frames],
    head: &ObjectHead,
    params: Params,
) -> Result<VariantResult> {
    let mut total = Sums::default();
    let mut per_sequence = Vec::new();
    for frames in sequences {
        let s = sequence_sums(frames, head, params)?;
        per_sequence.push(SequenceResult {
            sequence: frames.name(),
            nodes: s.nodes,
            accuracy: s.accuracy(),
            err_mean: s.err_mean(PAPER_OBJECT_INDICES.len()),
        });
        total.hits += s.hits;
        total.pairs += s.pairs;
        total.l1 += s.l1;
        total.nodes += s.nodes;
    }
    Ok(VariantResult {
        variant: variant.to_string(),
        accuracy: total.accuracy(),
        pairs: total.pairs,
        err_mean: total.err_mean(PAPER_OBJECT_INDICES.len()),
        nodes: total.nodes,
        per_sequence,
    })
}

/// Builds the map of one sequence and sums its accuracy pairs and L1 errors.
pub fn sequence_sums(frames: &Frames, head: &ObjectHead, params: Params) -> Result<Sums> {
    let mut map = Map::new(params, frames.position_dims, frames.feature_dims).map_err(bad)?;
    check_dims(&map, frames)?;
    // Per frame: the node that won it, and the nodes that took it.
    let mut winners = Vec::with_capacity(frames.len());
    let mut took = Vec::with_capacity(frames.len());
    for k in 0..frames.len() {
        let step = map
            .step(frames.position(k), frames.feature(k))
            .map_err(bad)?;
        winners.push(step.winner);
        took.push(if step.inserted {
            vec![step.winner]
        } else {
            step.consolidated
        });
    }
    let images = tensor(&frames.features, frames.len(), frames.feature_dims)?;
    let c: Vec<f32> = (0..map.len())
        .flat_map(|j| map.node(j).c.to_vec())
        .collect();
    let nodes = tensor(&c, map.len(), map.feature_dims())?;

    let image_top1: Vec<usize> = head
        .top_k(&images, 1)
        .map_err(bad)?
        .iter()
        .map(|t| t[0].0)
        .collect();
    let node_top5: Vec<Vec<usize>> = head
        .top_k(&nodes, 5)
        .map_err(bad)?
        .into_iter()
        .map(|t| t.into_iter().map(|(class, _)| class).collect())
        .collect();
    let mut sums = Sums {
        nodes: map.len(),
        ..Sums::default()
    };
    for (k, took) in took.iter().enumerate() {
        for &j in took {
            sums.pairs += 1;
            sums.hits += usize::from(node_top5[j].contains(&image_top1[k]));
        }
    }

    let o = head
        .subset_softmax(&nodes, &PAPER_OBJECT_INDICES)
        .map_err(bad)?;
    let image_o = head
        .subset_softmax(&images, &PAPER_OBJECT_INDICES)
        .map_err(bad)?;
    let b = PAPER_OBJECT_INDICES.len();
    let mut m = vec![vec![0.0f64; b]; map.len()];
    let mut won = vec![0usize; map.len()];
    for (k, &w) in winners.iter().enumerate() {
        won[w] += 1;
        for (acc, &p) in m[w].iter_mut().zip(&image_o[k]) {
            *acc += f64::from(p);
        }
    }
    for (j, (m_j, &n)) in m.iter_mut().zip(&won).enumerate() {
        // Every node won at least the image that inserted it.
        debug_assert!(n > 0, "node {j} won no image");
        m_j.iter_mut().for_each(|x| *x /= n as f64);
        sums.l1 += l1_distance(&o[j], m_j);
    }
    Ok(sums)
}

fn tensor(values: &[f32], rows: usize, cols: usize) -> Result<Tensor> {
    Ok(Tensor::from_vec(
        values.to_vec(),
        (rows, cols),
        &Device::Cpu,
    )?)
}

/// The report as a markdown section.
fn markdown(report: &Report) -> String {
    let mut md = format!(
        "## Objects (Section IV-C)\n\n{}\nAccuracy: how often an image's TOP-1 ImageNet label is among the TOP-5 \
         labels of a node that took it; err_mean: mean L1 distance per class between a node's 13-class object \
         vector and the average one of the images it won. Below ours, the paper's Table II per lab (GoogLeNet features; — \
         where it gives no value).\n\n| method | accuracy | err_mean | nodes | image–node pairs |\n|---|---|---|---|---|\n",
        report::settings_markdown(&report.settings)
    );
    for v in &report.variants {
        md.push_str(&format!(
            "| {} | {:.4} | {:.5} | {} | {} |\n",
            v.variant.replace('-', "−"),
            v.accuracy,
            v.err_mean,
            v.nodes,
            v.pairs
        ));
    }
    for (lab, p) in &report.paper.labs {
        md.push_str(&format!(
            "| paper PM, {lab} | {:.4} | {} | — | — |\n| paper PM−VP, {lab} | — | {} | — | — |\n",
            p.pm_top5_accuracy,
            report::mean_std(p.pm_err_mean, p.pm_err_mean_std, 4),
            report::mean_std(p.pm_vp_err_mean, p.pm_vp_err_mean_std, 4),
        ));
    }
    md.push('\n');
    md
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn err_mean_by_hand() {
        // Two nodes, b = 2: o_1 = (0.75, 0.25) against m_1 = (0.5, 0.5) → ‖·‖₁ = 0.25 + 0.25 = 0.5;
        // o_2 = (1, 0) against m_2 = (1, 0) → 0. err_mean = (0.5 + 0) / (2 · 2) = 0.125.
        let l1 = l1_distance(&[0.75, 0.25], &[0.5, 0.5]) + l1_distance(&[1.0, 0.0], &[1.0, 0.0]);
        assert_eq!(l1, 0.5);
        assert_eq!(err_mean(l1, 2, 2), 0.125);
    }

    /// A 13-class-aware head on 2-d features: the logit of ImageNet class PAPER_OBJECT_INDICES[0] is 10·x₀,
    /// of PAPER_OBJECT_INDICES[1] is 10·x₁, every other logit 0.
    fn head() -> ObjectHead {
        let mut w = vec![0f32; 1000 * 2];
        w[PAPER_OBJECT_INDICES[0] * 2] = 10.0;
        w[PAPER_OBJECT_INDICES[1] * 2 + 1] = 10.0;
        let w = Tensor::from_vec(w, (1000, 2), &Device::Cpu).unwrap();
        ObjectHead::from_tensors(
            w,
            Tensor::zeros(1000, candle_core::DType::F32, &Device::Cpu).unwrap(),
        )
        .unwrap()
    }

    /// Two places 3 m apart, five frames each, views (1, 0) then (0, 1).
    fn two_places() -> Frames {
        let rows: Vec<(f64, [f32; 2])> = (0..10)
            .map(|k| {
                (
                    3.0 * (k / 5) as f64 + 0.01 * k as f64,
                    if k < 5 { [1.0, 0.0] } else { [0.0, 1.0] },
                )
            })
            .collect();
        Frames {
            source: PathBuf::from("walk.csv"),
            position_dims: 2,
            positions: rows.iter().flat_map(|r| [r.0, 0.0]).collect(),
            feature_dims: 2,
            features: rows.iter().flat_map(|r| r.1).collect(),
            feature_names: vec![],
            labels: Default::default(),
            images: vec![String::new(); rows.len()],
            provenance: None,
        }
    }

    #[test]
    fn without_persistence_nodes_hold_their_images_objects_exactly() {
        let p = Params {
            persistence: false,
            ..Params::default()
        };
        let s = sequence_sums(&two_places(), &head(), p).unwrap();
        // Per place: the first frame inserts the node, the second consolidates into it, the other three are
        // held back by habituation (D = 0 < τ): 4 pairs. Each node's c_j stays its place's view.
        assert_eq!((s.nodes, s.pairs, s.hits), (2, 4, 4));
        assert!(s.l1 < 1e-6, "{}", s.l1);
    }

    #[test]
    fn persistence_carries_the_last_places_objects_into_a_new_node() {
        // γ = 0.5: node 1 starts at c = 0.5 (1, 0) + 0.5 (0, 1) = (0.5, 0.5); frame 6 consolidates with α = 0.01:
        // c = (0.5, 0.5) + 0.01 ((0, 1) − (0.5, 0.5)) = (0.495, 0.505); habituation holds back frames 7–9.
        // Logits 4.95 and 5.05 for the two classes, 0 for the 11 others; node 1 won frames 5–9, whose
        // 13-class vectors are (1, e^10, 1, …) / (e^10 + 12). Node 0 keeps c = (1, 0) exactly: no error.
        let p = Params {
            gamma: 0.5,
            ..Params::default()
        };
        let s = sequence_sums(&two_places(), &head(), p).unwrap();
        assert_eq!((s.nodes, s.pairs), (2, 4));
        let (a, b, e10) = (4.95f64.exp(), 5.05f64.exp(), 10f64.exp());
        let z = a + b + 11.0;
        let expected = (a / z - 1.0 / (e10 + 12.0)).abs()
            + (b / z - e10 / (e10 + 12.0)).abs()
            + 11.0 * (1.0 / z - 1.0 / (e10 + 12.0)).abs();
        approx::assert_relative_eq!(s.l1, expected, epsilon = 1e-5);
        // Both classes are in node 1's top 5, so every pair still hits.
        assert_eq!(s.hits, 4);
    }
}
