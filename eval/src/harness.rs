//! What every experiment shares: the areas it runs on, k-fold by sequence, its runs and their seeds, mean and
//! standard deviation over runs, and the true class of a map node.
//!
//! ```text
//! area       = the sequences of one place the robot walked: paths 1–2 or 3–4 of a COLD lab (the paper's
//!              areas), path 2 alone (Table IV), or the files given as AREA=FILE,FILE
//! fold i     = sequence i held out, the area's other sequences to learn from (needs ≥ 2 sequences)
//! run r      = its own random stream: run_rng(seed, r), independent of how many runs come before
//! truth(j)   = argmax_k #{frames of class k that node j won}        ties: the class first in name order
//! ```
//!
//! A node *wins* a frame when it is the frame's winner of Eq. (2), or was inserted for it (Eq. (3)), so every
//! node has at least one frame.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use anyhow::Result;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use topomap_io::bad_input;
use topomap_io::cold::SequenceName;
use topomap_io::error::bad;
use topomap_io::frames::{check_dims, Frames};
use topomap_mapper::Map;

/// A node's true class: the rule lives with the map's semantics, which the viewer and commands share.
pub use topomap_semantics::nodes::node_class;

/// The random generator of run `run` of an experiment seeded with `seed`: independent streams per run, so a
/// run's numbers do not depend on how many runs come before it.
pub fn run_rng(seed: u64, run: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(run);
    rng
}

/// Mean and sample standard deviation (0 for fewer than two values).
pub fn mean_std(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    if values.len() < 2 {
        return (mean, 0.0);
    }
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, var.sqrt())
}

/// A mean and sample standard deviation over runs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MeanStd {
    /// The mean.
    pub mean: f64,
    /// The sample standard deviation (0 for one run).
    pub std: f64,
}

impl MeanStd {
    /// The mean and sample standard deviation of `values`.
    pub fn of(values: &[f64]) -> MeanStd {
        let (mean, std) = mean_std(values);
        MeanStd { mean, std }
    }

    /// `0.950(0.012)`, the paper's layout.
    pub fn show(&self) -> String {
        format!("{:.3}({:.3})", self.mean, self.std)
    }
}

/// The sequences of one area, loaded.
#[derive(Debug, Clone)]
pub struct Area {
    /// `freiburg-paths1-2`, `freiburg-path2`, or the name given with the files.
    pub name: String,
    /// The area's sequences in name order (or in the order given).
    pub sequences: Vec<Frames>,
}

/// How a folder's COLD-named sequences are grouped into areas.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Grouping {
    /// The paper's areas: paths 1–2 and paths 3–4 of each lab ([`SequenceName::area`]).
    Areas,
    /// Path 2 of each lab alone (Table IV), named `<lab>-path2`.
    PathTwo,
}

/// The COLD-named sequence files of `dir` (`.csv` or `.safetensors`), grouped into areas, in name order.
pub fn group(dir: &Path, grouping: Grouping) -> Result<BTreeMap<String, Vec<PathBuf>>> {
    let cannot = |e: std::io::Error| bad_input!("{}: cannot list: {e}", dir.display());
    let mut groups: BTreeMap<String, Vec<PathBuf>> = BTreeMap::new();
    let mut stems = BTreeSet::new();
    for entry in std::fs::read_dir(dir).map_err(cannot)? {
        let path = entry.map_err(cannot)?.path();
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        if !matches!(ext.as_deref(), Some("csv" | "safetensors")) {
            continue;
        }
        let stem = path
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or_default()
            .to_string();
        let Some(name) = SequenceName::parse(&stem) else {
            continue;
        };
        let area = match grouping {
            Grouping::Areas => name.area(),
            Grouping::PathTwo if name.path == 2 => format!("{}-path2", name.lab),
            Grouping::PathTwo => continue,
        };
        if !stems.insert(stem.clone()) {
            return Err(bad_input!(
                "{}: two files hold sequence {stem} (a .csv and a .safetensors): keep one",
                dir.display()
            ));
        }
        groups.entry(area).or_default().push(path);
    }
    if groups.is_empty() {
        let which = match grouping {
            Grouping::Areas => "",
            Grouping::PathTwo => " of path 2",
        };
        return Err(bad_input!(
            "{}: no sequences{which} named <lab>_seq<N>_<condition><k> (.csv or .safetensors) in this folder",
            dir.display()
        ));
    }
    for files in groups.values_mut() {
        files.sort();
    }
    Ok(groups)
}

/// Areas given explicitly, `AREA=FILE[,FILE…]` each; relative files are taken from `data` when given.
pub fn parse_sequences(
    specs: &[String],
    data: Option<&Path>,
) -> Result<BTreeMap<String, Vec<PathBuf>>> {
    let mut groups = BTreeMap::new();
    for spec in specs {
        let malformed = || bad_input!("--sequences {spec:?}: expected AREA=FILE[,FILE…]");
        let (name, files) = spec.split_once('=').ok_or_else(malformed)?;
        let files: Vec<PathBuf> = files
            .split(',')
            .map(str::trim)
            .map(|f| match data {
                Some(dir) if Path::new(f).is_relative() => dir.join(f),
                _ => PathBuf::from(f),
            })
            .collect();
        if name.trim().is_empty() || files.iter().any(|f| f.as_os_str().is_empty()) {
            return Err(malformed());
        }
        if groups.insert(name.trim().to_string(), files).is_some() {
            return Err(bad_input!(
                "--sequences: area `{}` is given twice",
                name.trim()
            ));
        }
    }
    Ok(groups)
}

/// Reads the sequences of every area with `read` (the caller's reader: feature tables, feature files, image
/// datasets through the network), in order, and checks that all of them have the same feature and position
/// dimensions.
pub fn load_areas(
    groups: BTreeMap<String, Vec<PathBuf>>,
    mut read: impl FnMut(&[PathBuf]) -> Result<Vec<Frames>>,
) -> Result<Vec<Area>> {
    let areas = groups
        .into_iter()
        .map(|(name, files)| {
            Ok(Area {
                name,
                sequences: read(&files)?,
            })
        })
        .collect::<Result<Vec<Area>>>()?;
    same_dims(areas.iter().flat_map(|a| &a.sequences))?;
    Ok(areas)
}

/// The areas with their unlabelled frames (an empty `label`: robot data outside every interval of its labels
/// file) left out, counted in one status line: the experiments that learn and score labels map, train and score
/// the labelled frames only.
pub fn keep_labelled(areas: Vec<Area>, label: &str) -> Vec<Area> {
    let mut left_out = 0;
    let areas = areas
        .into_iter()
        .map(|area| Area {
            name: area.name,
            sequences: area
                .sequences
                .iter()
                .map(|f| {
                    let (kept, n) = f.labelled(label);
                    left_out += n;
                    kept
                })
                .collect(),
        })
        .collect();
    if left_out > 0 {
        topomap_io::status!("{left_out} unlabelled frames (no `{label}` label) left out");
    }
    areas
}

/// A warning line on stderr when most frames of the areas have identical features (as 78 % of the COLD tables'
/// object scores are all zero): localization and classification among identical vectors are chance, and the
/// user should know why results look so.
pub fn warn_if_degenerate(areas: &[Area]) {
    let sequences = || areas.iter().flat_map(|a| &a.sequences);
    let total: usize = sequences().map(Frames::len).sum();
    let same: usize = sequences().map(Frames::identical_features).sum();
    if total >= 10 && 2 * same > total {
        topomap_io::status!(
            "warning: {same} of {total} frames ({:.0} %) have features identical to others of their sequence; among them localization and classification are chance",
            100.0 * same as f64 / total as f64
        );
    }
}

/// The feature dimension shared by all sequences, or bad input naming the first whose feature or position
/// dimension differs from the first sequence's.
pub fn same_dims<'a>(mut frames: impl Iterator<Item = &'a Frames>) -> Result<usize> {
    let first = frames.next().ok_or_else(|| bad_input!("no sequences"))?;
    for f in frames {
        if (f.feature_dims, f.position_dims) != (first.feature_dims, first.position_dims) {
            return Err(bad_input!(
                "{}: {}-d features and {}-d positions, but {} has {}-d and {}-d",
                f.source.display(),
                f.feature_dims,
                f.position_dims,
                first.source.display(),
                first.feature_dims,
                first.position_dims
            ));
        }
    }
    Ok(first.feature_dims)
}

/// The feature dimension of the areas' sequences (which [`load_areas`] made equal).
pub fn feature_dims(areas: &[Area]) -> Result<usize> {
    same_dims(areas.iter().flat_map(|a| &a.sequences))
}

/// The sequence names per area, for a report's settings.
pub fn sequence_names(areas: &[Area]) -> BTreeMap<String, Vec<String>> {
    areas.iter().map(|a| (a.name.clone(), a.names())).collect()
}

/// Bad input unless every area has the two sequences or more that k-fold by sequence needs; `why` names the
/// experiment's use of them.
pub fn need_two_sequences(areas: &[Area], why: &str) -> Result<()> {
    for area in areas {
        if area.sequences.len() < 2 {
            return Err(bad_input!(
                "area `{}` has {} sequence(s) ({}), but {why} needs at least 2 (two sequences or more)",
                area.name,
                area.sequences.len(),
                area.names().join(", ")
            ));
        }
    }
    Ok(())
}

/// One fold of k-fold by sequence.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Fold {
    /// The sequence held out.
    pub held_out: usize,
    /// The other sequences, in the order given to [`k_fold`].
    pub rest: Vec<usize>,
}

/// The folds of k-fold by sequence over the sequences in `order` (a permutation of 0..k): fold i holds out
/// sequence i, and its other sequences keep their place in `order`.
pub fn k_fold(order: &[usize]) -> Vec<Fold> {
    (0..order.len())
        .map(|held_out| Fold {
            held_out,
            rest: order.iter().copied().filter(|&s| s != held_out).collect(),
        })
        .collect()
}

impl Area {
    /// The distinct values of the label column `label` over the area's sequences, sorted.
    pub fn classes(&self, label: &str) -> Result<Vec<String>> {
        let mut classes = BTreeSet::new();
        for frames in &self.sequences {
            classes.extend(frames.label_column(label)?.iter().cloned());
        }
        Ok(classes.into_iter().collect())
    }

    /// Each frame's class, as an index into `classes` (from [`Area::classes`]), per sequence.
    pub fn class_indices(&self, label: &str, classes: &[String]) -> Result<Vec<Vec<usize>>> {
        self.sequences
            .iter()
            .map(|frames| Ok(class_indices(frames.label_column(label)?, classes)))
            .collect()
    }

    /// The sequence names.
    pub fn names(&self) -> Vec<String> {
        self.sequences.iter().map(Frames::name).collect()
    }
}

/// Indices of `names` into the sorted `classes`; every name must be a class.
pub fn class_indices(names: &[String], classes: &[String]) -> Vec<usize> {
    names
        .iter()
        .map(|n| {
            classes
                .binary_search(n)
                .expect("classes hold every label of the area")
        })
        .collect()
}

/// For every node j of a map and class k, the frames of class k that node j won, as frames are fed.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct NodeWins {
    n_classes: usize,
    wins: Vec<Vec<u32>>,
}

impl NodeWins {
    /// No node yet, `n_classes` classes.
    pub fn new(n_classes: usize) -> NodeWins {
        NodeWins {
            n_classes,
            wins: Vec::new(),
        }
    }

    /// Feeds `frames` to `map` in capture order, counting the winner of each; `classes[f]` is frame f's class.
    pub fn feed(&mut self, map: &mut Map, frames: &Frames, classes: &[usize]) -> Result<()> {
        check_dims(map, frames)?;
        for (k, &class) in classes.iter().enumerate() {
            let step = map
                .step(frames.position(k), frames.feature(k))
                .map_err(bad)?;
            if self.wins.len() <= step.winner {
                self.wins.resize(step.winner + 1, vec![0; self.n_classes]);
            }
            self.wins[step.winner][class] += 1;
        }
        Ok(())
    }

    /// Every node's true class ([`node_class`]).
    pub fn truth(&self) -> Vec<usize> {
        self.wins.iter().map(|w| node_class(w)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_std_is_the_sample_standard_deviation() {
        // mean = 2; squared deviations 1, 0, 1 → var = 2 / (3 − 1) = 1.
        assert_eq!(mean_std(&[1.0, 2.0, 3.0]), (2.0, 1.0));
        assert_eq!(mean_std(&[5.0]), (5.0, 0.0));
    }

    #[test]
    fn k_fold_holds_out_each_sequence_and_keeps_the_order() {
        let folds = k_fold(&[2, 0, 1]);
        assert_eq!(folds.len(), 3);
        assert_eq!(
            folds[0],
            Fold {
                held_out: 0,
                rest: vec![2, 1]
            }
        );
        assert_eq!(
            folds[2],
            Fold {
                held_out: 2,
                rest: vec![0, 1]
            }
        );
    }

    #[test]
    fn parses_sequences_relative_to_data() {
        let groups = parse_sequences(
            &["a=x.csv, /abs/y.csv".to_string(), "b=z.csv".to_string()],
            Some(Path::new("/data")),
        )
        .unwrap();
        assert_eq!(
            groups["a"],
            [PathBuf::from("/data/x.csv"), PathBuf::from("/abs/y.csv")]
        );
        assert_eq!(groups["b"], [PathBuf::from("/data/z.csv")]);
        for bad in ["a", "=x.csv", "a=", "a=x.csv,"] {
            let err = parse_sequences(&[bad.to_string()], None).unwrap_err();
            assert!(topomap_io::error::is_bad_input(&err), "{bad}");
        }
        let twice = ["a=x.csv".to_string(), "a=y.csv".to_string()];
        assert!(format!("{:#}", parse_sequences(&twice, None).unwrap_err()).contains("twice"));
    }
}
