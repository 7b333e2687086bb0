//! The paper's Table IV — the room a node lies in, read off its consolidated features.
//!
//! The protocol of [`crate::places`] with the `room` labels, on the path-2 sequences of each lab only (COLD
//! Freiburg path 2 has 9 rooms, Saarbrücken path 2 has 8; areas from [`crate::Grouping::PathTwo`]): k-fold by
//! sequence, a node's true room the most frequent room among the frames it won, PM (nodes) beside IMAGES
//! (frames), beside the paper's PM and its two baselines.

use std::collections::BTreeMap;

use anyhow::Result;
use serde::{Deserialize, Serialize};

use crate::experiment::Experiment;
use crate::harness::{Area, MeanStd};
use crate::paper::{self, paper};
use crate::places::{self, AreaReport, Config, PlacesSettings};

/// The report of `eval rooms`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Report {
    /// `rooms`.
    pub experiment: String,
    /// What it ran with.
    pub settings: PlacesSettings,
    /// By area (`freiburg-path2`).
    pub areas: BTreeMap<String, AreaReport>,
    /// Table IV, by area name.
    pub paper: BTreeMap<String, paper::Rooms>,
}

/// Table IV: rooms read off the nodes of each lab's path 2.
pub struct Rooms;

impl Experiment for Rooms {
    const NAME: &'static str = "rooms";
    type Input = [Area];
    type Config = Config;
    type Report = Report;

    /// Runs the experiment on every area (each lab's path 2) and makes its report.
    fn run(areas: &[Area], cfg: &Config) -> Result<Report> {
        Ok(Report {
            experiment: Rooms::NAME.to_string(),
            settings: PlacesSettings::new(cfg, areas)?,
            areas: places::evaluate_areas(areas, cfg)?,
            paper: paper().rooms.clone(),
        })
    }

    fn markdown(report: &Report) -> String {
        markdown(report)
    }
}

/// The markdown section of an `eval rooms` report: Table IV's layout, ours beside the paper's, then the rooms.
fn markdown(report: &Report) -> String {
    let mut out = String::from("## Rooms (Table IV)\n\n");
    out += &format!(
        "Accuracy of the room read off each map node (PM) and of the same MLP on the images (IMAGES), k-fold by \
         sequence on each lab's path 2, mean(std) over runs: {}. Paper columns: the paper's method, HOG + \
         Bayesian network (Rubio 2016), NBNN-CNN (Mancini 2017).\n\n",
        report.settings.describe()
    );
    out += "| area | rooms | PM (nodes) | IMAGES (frames) | paper PM | paper HOG+BN | paper NBNN-CNN |\n";
    out += "|---|---|---|---|---|---|---|\n";
    for (name, area) in &report.areas {
        let show = |v: Option<MeanStd>| v.map_or("—".to_string(), |v| v.show());
        let paper = report.paper.get(name);
        let value = |f: fn(&paper::Rooms) -> f64| {
            paper.map_or("—".to_string(), |p| format!("{:.3}", f(p)))
        };
        out += &format!(
            "| {name} | {} | {} | {} | {} | {} | {} |\n",
            area.classes.len(),
            show(area.overall.nodes),
            show(area.overall.images),
            value(|p| p.pm),
            value(|p| p.hog_bn_rubio2016),
            value(|p| p.nbnn_cnn_mancini2017),
        );
    }
    out += "\nPer room (the paper gives no per-room values):\n\n";
    out += &places::category_table(&report.areas, &BTreeMap::new())
        .replace("| category |", "| room |");
    out
}
