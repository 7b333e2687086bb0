//! Where on the map was each frame taken: its TOP-k nodes by activation (Eqs. (7)–(10), the adaptive distance
//! that weighs each feature by its relevance at the node), scored against its capture position.
//!
//! ```text
//! truth(frame) = the nodes within λ of the frame's capture position
//! TOP-n right  ⇔ truth ∩ the frame's n most active nodes ≠ ∅       frames with no truth are not counted
//! ```
//!
//! `topomap localize` prints these for one input; `eval localization` pools them over folds and runs.

use anyhow::Result;
use serde::Serialize;
use topomap_io::error::bad;
use topomap_io::frames::{check_dims, Frames};
use topomap_mapper::{Localizer, Map};

/// One frame's answer.
#[derive(Debug, Clone, Serialize)]
pub struct Query {
    /// The frame's index.
    pub frame: usize,
    /// Its image file, where known.
    pub image: String,
    /// Its capture position.
    pub position: Vec<f64>,
    /// Top nodes as (node, activation), best first; in JSON `{"node", "activation"}` objects.
    #[serde(serialize_with = "node_activations")]
    pub top: Vec<(usize, f32)>,
    /// The nodes within λ of the frame's position: the right answers.
    pub truth: Vec<usize>,
}

/// `(node, activation)` pairs as `{"node", "activation"}` objects, the JSON shape of every node list.
fn node_activations<S: serde::Serializer>(top: &[(usize, f32)], s: S) -> Result<S::Ok, S::Error> {
    #[derive(Serialize)]
    struct NodeActivation {
        node: usize,
        activation: f32,
    }
    s.collect_seq(
        top.iter()
            .map(|&(node, activation)| NodeActivation { node, activation }),
    )
}

impl Query {
    /// Whether a right answer is among the `n` best nodes.
    pub fn hit(&self, n: usize) -> bool {
        self.top.iter().take(n).any(|(j, _)| self.truth.contains(j))
    }
}

/// TOP-1 and TOP-k accuracy over the frames that have a node within λ.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Accuracy {
    /// TOP-1 accuracy.
    pub top1: f64,
    /// TOP-k accuracy.
    pub topk: f64,
    /// k.
    pub k: usize,
    /// Frames with a node within λ (the others cannot be localized correctly and are not counted).
    pub evaluated: usize,
    /// All frames.
    pub frames: usize,
}

/// Localizes every frame on `map`: its `k` most active nodes with slope `slope` of Eq. (8).
pub fn localize(map: &Map, frames: &Frames, k: usize, slope: f32) -> Result<Vec<Query>> {
    check_dims(map, frames)?;
    let localizer = Localizer::new(map, slope).map_err(bad)?;
    let tops = localizer.top_k(&frames.features, k).map_err(bad)?;
    Ok(tops
        .into_iter()
        .enumerate()
        .map(|(frame, top)| Query {
            frame,
            image: frames.images[frame].clone(),
            position: frames.position(frame).to_vec(),
            top,
            truth: map
                .nodes_within_lambda(frames.position(frame))
                .into_iter()
                .map(|(j, _)| j)
                .collect(),
        })
        .collect())
}

/// TOP-1 and TOP-k accuracy of `queries` (0 when no frame has a node within λ).
pub fn accuracy(queries: &[Query], k: usize) -> Accuracy {
    let evaluated: Vec<&Query> = queries.iter().filter(|q| !q.truth.is_empty()).collect();
    let rate = |n: usize| {
        if evaluated.is_empty() {
            0.0
        } else {
            evaluated.iter().filter(|q| q.hit(n)).count() as f64 / evaluated.len() as f64
        }
    };
    Accuracy {
        top1: rate(1),
        topk: rate(k),
        k,
        evaluated: evaluated.len(),
        frames: queries.len(),
    }
}
