//! The values Sousa & Bassani, "Topological Semantic Mapping by Consolidation of Deep Visual Features",
//! Section IV, publish for each experiment, as data: `data/paper-tables.json` (a copy of the project's
//! `shared/paper/tables.json`), read once. Area keys follow this project's names (`freiburg-paths1-2`).
//!
//! The paper's values come from GoogLeNet features of the COLD images; on other features only the topology
//! figures are directly comparable.

use std::collections::BTreeMap;
use std::sync::OnceLock;

use serde::{Deserialize, Serialize};

use crate::harness::MeanStd;

/// The file, built into the crate.
const TABLES: &str = include_str!("../data/paper-tables.json");

/// Every table of the paper's Section IV.
#[derive(Debug, Clone, Deserialize)]
pub struct Paper {
    /// The citation.
    pub source: String,
    /// λ of every experiment.
    pub lambda: f64,
    /// Table I: the ranges the paper's Latin hypercube search drew each parameter from, `[lo, hi]`.
    pub hyperparameter_ranges: BTreeMap<String, [f64; 2]>,
    /// Section IV-B, by area.
    pub topology: BTreeMap<String, Topology>,
    /// Table II.
    pub objects: Objects,
    /// Table III.
    pub places: Places,
    /// Table IV, by area (`freiburg-path2`).
    pub rooms: BTreeMap<String, Rooms>,
    /// Fig. 4: a plot only.
    pub places_over_time: Note,
    /// Table V.
    pub localization: Localization,
}

/// Section IV-B for one area: distance from every input position to its nearest node, mean(std) over runs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Topology {
    /// Mean distance, metres.
    pub mean: f64,
    /// Its std over runs.
    pub mean_std: f64,
    /// Maximum distance, metres.
    pub max: f64,
    /// Its std over runs.
    pub max_std: f64,
}

/// Table II: objects of the nodes against those of their images.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Objects {
    /// The paper's 13 object classes.
    pub classes: Vec<String>,
    /// Per lab (`freiburg`, `saarbrucken`).
    #[serde(flatten)]
    pub labs: BTreeMap<String, ObjectsLab>,
}

/// Table II for one lab.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ObjectsLab {
    /// PM: share of images whose TOP-1 class is among the TOP-5 of a node that took them.
    pub pm_top5_accuracy: f64,
    /// PM: err_mean.
    pub pm_err_mean: f64,
    /// Its std.
    pub pm_err_mean_std: f64,
    /// PM−VP (persistence off): err_mean.
    pub pm_vp_err_mean: f64,
    /// Its std.
    pub pm_vp_err_mean_std: f64,
}

/// Table III as the file holds it: per category, one `[PM, PM std, IMAGES, IMAGES std]` per area (`null` where
/// the area has no such category), areas in the order of `areas`.
#[derive(Debug, Clone, Deserialize)]
pub struct Places {
    /// The areas of the columns.
    pub areas: Vec<String>,
    /// What the values are.
    pub note: String,
    /// By category; `overall` for all of them.
    #[serde(flatten)]
    pub categories: BTreeMap<String, Vec<Option<[f64; 4]>>>,
}

/// One cell of Table III: nodes (PM) and images (IMAGES), mean(std) over runs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlacesCell {
    /// Node accuracy (PM).
    pub nodes: MeanStd,
    /// Image accuracy (IMAGES).
    pub images: MeanStd,
}

impl Places {
    /// The cells of one area, by category (`overall` for all of them); empty for an area the paper does not have.
    pub fn area(&self, area: &str) -> BTreeMap<String, PlacesCell> {
        let Some(i) = self.areas.iter().position(|a| a == area) else {
            return BTreeMap::new();
        };
        self.categories
            .iter()
            .filter_map(|(category, cells)| {
                let [pm, pm_std, im, im_std] = (*cells.get(i)?)?;
                Some((
                    category.clone(),
                    PlacesCell {
                        nodes: MeanStd {
                            mean: pm,
                            std: pm_std,
                        },
                        images: MeanStd {
                            mean: im,
                            std: im_std,
                        },
                    },
                ))
            })
            .collect()
    }
}

/// Table IV for one area.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Rooms {
    /// Rooms on the path.
    pub rooms: usize,
    /// The paper's method (PM).
    pub pm: f64,
    /// Its std over runs.
    pub pm_std: f64,
    /// HOG + Bayesian network (Rubio et al. 2016).
    pub hog_bn_rubio2016: f64,
    /// NBNN-CNN (Mancini et al. 2017).
    pub nbnn_cnn_mancini2017: f64,
}

/// A table the paper gives no values for.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Note {
    /// What the paper shows instead.
    pub note: String,
}

/// Table V: per area, per IR (`"0"`, `"20"`, `"40"`), PM and PM−VH.
#[derive(Debug, Clone, Deserialize)]
pub struct Localization {
    /// What the values are.
    pub note: String,
    /// By area, then by IR.
    #[serde(flatten)]
    pub areas: BTreeMap<String, BTreeMap<String, LocalizationIr>>,
}

/// Table V at one area and IR: `[TOP-1, TOP-1 std, TOP-5, TOP-5 std]` per method.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub struct LocalizationIr {
    /// The method.
    pub pm: [f64; 4],
    /// Habituation off.
    pub pm_vh: [f64; 4],
}

/// One cell of Table V.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LocalizationCell {
    /// TOP-1 accuracy, mean(std) over runs.
    pub top1: MeanStd,
    /// TOP-5 accuracy, mean(std) over runs.
    pub top5: MeanStd,
}

impl Localization {
    /// The paper's cell for `area` at image replication `ir`, for PM (`vh` false) or PM−VH (`vh` true).
    pub fn cell(&self, area: &str, ir: usize, vh: bool) -> Option<LocalizationCell> {
        let at = self.areas.get(area)?.get(&ir.to_string())?;
        let [t1, t1s, t5, t5s] = if vh { at.pm_vh } else { at.pm };
        Some(LocalizationCell {
            top1: MeanStd { mean: t1, std: t1s },
            top5: MeanStd { mean: t5, std: t5s },
        })
    }
}

/// The paper's tables, parsed on first use.
pub fn paper() -> &'static Paper {
    static PAPER: OnceLock<Paper> = OnceLock::new();
    PAPER.get_or_init(|| serde_json::from_str(TABLES).expect("data/paper-tables.json parses"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_tables_parse_and_hold_the_published_values() {
        let p = paper();
        assert_eq!(p.lambda, 0.9);
        assert_eq!(p.topology["freiburg-paths1-2"].mean, 0.304);
        assert_eq!(p.rooms["saarbrucken-path2"].pm, 0.973);
        assert_eq!(p.objects.classes.len(), 13);
        assert_eq!(p.objects.labs["freiburg"].pm_top5_accuracy, 0.8185);
        let fr = p.places.area("freiburg-paths1-2");
        assert_eq!(
            fr["overall"].nodes,
            MeanStd {
                mean: 0.979,
                std: 0.021
            }
        );
        assert!(!fr.contains_key("robotics_lab"), "absent from Freiburg");
        assert!(p.places.area("elsewhere").is_empty());
        let cell = p
            .localization
            .cell("saarbrucken-paths3-4", 40, true)
            .unwrap();
        assert_eq!(
            cell.top1,
            MeanStd {
                mean: 0.753,
                std: 0.061
            }
        );
        assert_eq!(p.localization.cell("freiburg-paths1-2", 5, false), None);
    }
}
