//! What can be read off each node of a finished map: the frames of some inputs it wins, their majority label,
//! the place the MLP predicts from c_j, the ImageNet objects the network's classification layer names, and the
//! nodes one object class ranks first. `topomap view`, `export`, `plot --color-by`, `objects` and `find` read nodes
//! through these.
//!
//! ```text
//! won(j)   = the frames f with w(s_f) = j, w = Eq. (2) on the finished map, d_w ≤ λ
//! label(j) = node_class(counts of each label among won(j))         none when j won no frame
//! ```
//!
//! The winner on the finished map is the node a frame would consolidate into if fed now; for the frames that
//! built the map every one has such a node (each input position lies within λ of a node once processed, and
//! nodes never move), so they are all counted.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use anyhow::Result;
use candle_core::{Device, Tensor};
use topomap_classifier::objects::top_classes;
use topomap_classifier::{ObjectHead, PlaceModel};
use topomap_io::error::bad;
use topomap_io::frames::Frames;
use topomap_io::graph::NodeFacts;
use topomap_io::{bad_input, mapfile, paths, provenance};
use topomap_mapper::Map;
use topomap_model::Backbone;

use crate::classify::{classify_nodes, Classified};

/// The frames each node wins, by input, and their labels.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Wins {
    /// For every node, the `(input, frame)` pairs it wins, in input then capture order.
    pub frames: Vec<Vec<(usize, usize)>>,
    /// The label column counted, when every input has it.
    pub label: Option<String>,
    /// The classes of that column over all inputs, sorted.
    pub classes: Vec<String>,
    /// For every node, the frames of each class it wins (empty without labels).
    pub counts: Vec<Vec<u32>>,
}

impl Wins {
    /// Assigns every frame of `inputs` to its winner on `map` (Eq. (2), within λ) and counts the `label`
    /// column where every input has it.
    pub fn of(map: &Map, inputs: &[Frames], label: &str) -> Wins {
        let labelled: Option<Vec<&[String]>> = inputs
            .iter()
            .map(|f| f.labels.get(label).map(Vec::as_slice))
            .collect();
        let labelled = labelled.filter(|_| !inputs.is_empty());
        let classes: Vec<String> = labelled
            .iter()
            .flatten()
            .flat_map(|column| column.iter().filter(|l| !l.is_empty()).cloned())
            .collect::<BTreeSet<_>>()
            .into_iter()
            .collect();
        let mut wins = Wins {
            frames: vec![Vec::new(); map.len()],
            label: labelled.as_ref().map(|_| label.to_string()),
            counts: vec![vec![0; classes.len()]; if labelled.is_some() { map.len() } else { 0 }],
            classes,
        };
        for (i, frames) in inputs.iter().enumerate() {
            if frames.position_dims != map.position_dims() {
                continue;
            }
            for k in 0..frames.len() {
                // The nearest node within λ, as `Map::nearest` picks it (ties: lower index), without its scan
                // of every node when none is within λ.
                let near = map.nodes_within_lambda(frames.position(k));
                let Some(&(j, _)) = near.iter().reduce(|a, b| if b.1 < a.1 { b } else { a }) else {
                    continue;
                };
                wins.frames[j].push((i, k));
                // An unlabelled frame (robot data outside its labels' intervals) counts for no class.
                if let Some(columns) = labelled.as_ref().filter(|c| !c[i][k].is_empty()) {
                    let class = wins
                        .classes
                        .binary_search(&columns[i][k])
                        .expect("classes hold every label");
                    wins.counts[j][class] += 1;
                }
            }
        }
        wins
    }

    /// Every node's majority label ([`node_class`]), `None` for a node that wins no frame or without labels.
    pub fn truth(&self) -> Vec<Option<&str>> {
        (0..self.frames.len())
            .map(|j| {
                let counts = self.counts.get(j)?;
                (counts.iter().any(|&n| n > 0)).then(|| self.classes[node_class(counts)].as_str())
            })
            .collect()
    }
}

/// The classes nodes are coloured by, in one sorted list (so that a class has one colour everywhere): those
/// of the frames' labels and those of the place model.
pub fn class_list(wins: Option<&Wins>, model: Option<&PlaceModel>) -> Vec<String> {
    let mut classes: Vec<String> = wins
        .iter()
        .flat_map(|w| w.classes.iter().cloned())
        .collect();
    classes.extend(model.iter().flat_map(|m| m.classes().iter().cloned()));
    classes.sort();
    classes.dedup();
    classes
}

/// The facts of every node that exports write: frames won and majority label (with `wins`), predicted place
/// (with `places`, from [`classify_nodes`]).
pub fn facts(map: &Map, wins: Option<&Wins>, places: Option<&[Classified]>) -> Vec<NodeFacts> {
    let truth = wins.map(Wins::truth);
    (0..map.len())
        .map(|j| NodeFacts {
            frames: wins.map(|w| w.frames[j].len()),
            label: truth.as_ref().and_then(|t| t[j]).map(str::to_string),
            place: places.map(|p| p[j].class.clone()),
            place_probability: places
                .map(|p| p[j].probabilities.iter().copied().fold(0.0, f32::max)),
        })
        .collect()
}

/// Every node's place from `model`, or `None` without one.
pub fn places(map: &Map, model: Option<&PlaceModel>) -> Result<Option<Vec<Classified>>> {
    model.map(|m| classify_nodes(map, m)).transpose()
}

/// The classification layer (GoogLeNet's `fc`, EfficientNet-Lite0's `_fc`) of the weights that
/// [`paths::resolve_weights`] picks from `weights` and `backbone`, with that file's path; `what` names the
/// command that needs it in the message when no file exists.
pub fn load_head(
    weights: Option<&Path>,
    backbone: Option<Backbone>,
    what: &str,
) -> Result<(ObjectHead, PathBuf)> {
    let (path, _) = paths::resolve_weights(weights, backbone, what)?;
    let head = ObjectHead::load_fc(&path).map_err(bad)?;
    Ok((head, path))
}

/// The map at `map_path` and the classification layer of its network, from `weights` and `backbone` as
/// given, else the network the map records having made its features (else GoogLeNet); refused when the map
/// records features made with other weights or by another network (or by no network at all, for features
/// of the same dimension), naming both.
pub fn map_and_head(
    map_path: &Path,
    weights: Option<&Path>,
    backbone: Option<Backbone>,
    what: &str,
) -> Result<(Map, ObjectHead)> {
    let (map, extras) = mapfile::load_with(map_path)?;
    let made = extras.provenance.as_ref();
    let backbone = match (weights, backbone) {
        (None, None) => made.and_then(provenance::backbone_of),
        (_, asked) => asked,
    };
    let (head, path) = load_head(weights, backbone, what)?;
    if made.is_some() {
        provenance::check_same(
            &format!("--map {}", map_path.display()),
            made,
            &format!("--weights {}", path.display()),
            Some(&provenance::of_weights_file(&path)?),
        )?;
    }
    Ok((map, head))
}

/// The consolidated features of every node as an n × m tensor, checked against the head's input; `source`
/// names the map in the message.
pub fn node_features(map: &Map, head: &ObjectHead, source: &Path) -> Result<Tensor> {
    if map.feature_dims() != head.feature_dim() {
        return Err(bad_input!(
            "{}: the map holds {}-d features, but the network's classification layer takes {}-d",
            source.display(),
            map.feature_dims(),
            head.feature_dim()
        ));
    }
    Ok(Tensor::from_vec(
        map.c().to_vec(),
        (map.len(), map.feature_dims()),
        &Device::Cpu,
    )?)
}

/// The `k` nodes most probable for `class` as `(node, probability)`, most probable first, ties to the lower
/// node: `topomap find`'s ranking, from every node's softmax over the classes.
pub fn rank_by_class(probabilities: &[Vec<f32>], class: usize, k: usize) -> Vec<(usize, f32)> {
    let column: Vec<f32> = probabilities.iter().map(|p| p[class]).collect();
    top_classes(&column, k)
}

/// The true class of a node from the counts of the frames of each class it won: the most frequent one; ties
/// go to the lower index (the class first in name order). The one rule of every experiment here.
pub fn node_class(counts: &[u32]) -> usize {
    counts
        .iter()
        .enumerate()
        .fold(
            (0, 0),
            |best, (k, &n)| if n > best.1 { (k, n) } else { best },
        )
        .0
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeMap;
    use topomap_mapper::Params;

    #[test]
    fn node_class_breaks_ties_towards_the_first_class() {
        assert_eq!(node_class(&[1, 3, 2]), 1);
        // Classes 1 and 2 both won 3 frames: the lower index, the class first in name order, wins.
        assert_eq!(node_class(&[2, 3, 3]), 1);
        assert_eq!(node_class(&[0, 0, 1]), 2);
    }

    fn frames(positions: &[[f64; 2]], labels: &[&str]) -> Frames {
        Frames {
            source: "run.csv".into(),
            position_dims: 2,
            positions: positions.iter().flatten().copied().collect(),
            feature_dims: 1,
            features: vec![0.0; positions.len()],
            feature_names: Vec::new(),
            labels: BTreeMap::from([(
                "place".to_string(),
                labels.iter().map(|s| s.to_string()).collect(),
            )]),
            images: vec![String::new(); positions.len()],
            provenance: None,
        }
    }

    #[test]
    fn frames_go_to_their_nearest_node_within_lambda_and_vote_its_label() {
        // Nodes at x = 0 and x = 2 (λ = 0.9). Frames at 0.1 and 0.5 go to node 0, 1.7 to node 1, 5 to none.
        let mut map = Map::new(Params::default(), 2, 1).unwrap();
        map.step(&[0.0, 0.0], &[0.0]).unwrap();
        map.step(&[2.0, 0.0], &[0.0]).unwrap();
        let run = frames(
            &[[0.1, 0.0], [0.5, 0.0], [1.7, 0.0], [5.0, 0.0]],
            &["kitchen", "corridor", "corridor", "kitchen"],
        );
        let wins = Wins::of(&map, std::slice::from_ref(&run), "place");
        assert_eq!(wins.frames, [vec![(0, 0), (0, 1)], vec![(0, 2)]]);
        assert_eq!(wins.classes, ["corridor", "kitchen"]);
        assert_eq!(wins.counts, [vec![1, 1], vec![1, 0]]);
        // Node 0's tie goes to the class first in name order.
        assert_eq!(wins.truth(), [Some("corridor"), Some("corridor")]);
        let facts = facts(&map, Some(&wins), None);
        assert_eq!(facts[0].frames, Some(2));
        assert_eq!(facts[1].label.as_deref(), Some("corridor"));
        assert_eq!(facts[1].place, None);
        // Without the label column there is no truth, but frames still count.
        let wins = Wins::of(&map, &[run], "room");
        assert_eq!(wins.label, None);
        assert_eq!(wins.truth(), [None, None]);
    }

    #[test]
    fn rank_by_class_is_finds_order() {
        let probs = vec![vec![0.2, 0.8], vec![0.6, 0.4], vec![0.6, 0.4]];
        // Class 0: nodes 1 and 2 tie at 0.6 (the lower node first), then node 0.
        assert_eq!(rank_by_class(&probs, 0, 5), [(1, 0.6), (2, 0.6), (0, 0.2)]);
        assert_eq!(rank_by_class(&probs, 1, 1), [(0, 0.8)]);
    }
}
