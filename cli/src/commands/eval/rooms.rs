//! `topomap eval rooms`: the paper's Table IV — the room a node lies in, read off its consolidated features.
//!
//! The protocol of [`super::places`] with the `room` labels, on the path-2 sequences of each lab only (COLD
//! Freiburg path 2 has 9 rooms, Saarbrücken path 2 has 8): k-fold by sequence, a node's true room the most
//! frequent room among the frames it won, PM (nodes) beside IMAGES (frames).

use std::collections::BTreeMap;

use anyhow::Result;
use serde::{Deserialize, Serialize};

use super::places::{self, AreaReport, CommonArgs, Grouping, Settings};

/// The paper's Table IV: (area, PM, HOG + Bayesian network (Rubio 2016), NBNN-CNN (Mancini 2017)).
pub const PAPER: [(&str, f64, f64, f64); 2] = [
    ("freiburg-path2", 0.957, 0.823, 0.952),
    ("saarbrucken-path2", 0.973, 0.844, 0.973),
];

/// Rooms of the map's nodes (PM) and of the images (IMAGES), k-fold by sequence on each lab's path 2.
///
/// Example: topomap eval rooms --data ../shared/data/cold --runs 10 --seed 1
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
    /// The label column to learn and score.
    #[arg(long, default_value = "room")]
    pub label: String,
}

/// The paper's accuracies for one area.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Paper {
    /// The paper's method (PM).
    pub pm: f64,
    /// HOG + Bayesian network (Rubio et al. 2016).
    pub hog_bn: f64,
    /// NBNN-CNN (Mancini et al. 2017).
    pub nbnn_cnn: f64,
}

/// The JSON report of `eval rooms`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Report {
    /// `rooms`.
    pub experiment: String,
    pub settings: Settings,
    pub areas: BTreeMap<String, AreaReport>,
    /// Table IV, by area name.
    pub paper: BTreeMap<String, Paper>,
}

pub fn run(args: Args) -> Result<()> {
    places::single_threaded_candle();
    let params = places::check(&args.common)?;
    let areas = places::load_areas(&args.common, Grouping::PathTwo)?;
    let report = Report {
        experiment: "rooms".to_string(),
        settings: Settings::new(&args.common, &args.label, &params, &areas),
        areas: places::evaluate_areas(&areas, &args.label, &params, &args.common)?,
        paper: PAPER
            .iter()
            .map(|&(area, pm, hog_bn, nbnn_cnn)| {
                (
                    area.to_string(),
                    Paper {
                        pm,
                        hog_bn,
                        nbnn_cnn,
                    },
                )
            })
            .collect(),
    };
    places::print(&serde_json::to_value(&report)?, args.common.json, markdown)
}

/// The markdown section of an `eval rooms` report: Table IV's layout, ours beside the paper's, then the rooms.
pub fn markdown(report: &serde_json::Value) -> Result<String> {
    let report: Report = serde_json::from_value(report.clone())
        .map_err(|e| anyhow::anyhow!("not an `eval rooms` report: {e}"))?;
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
        let show = |v: Option<places::MeanStd>| v.map_or("—".to_string(), |v| v.show());
        let paper = report.paper.get(name);
        let value =
            |f: fn(&Paper) -> f64| paper.map_or("—".to_string(), |p| format!("{:.3}", f(p)));
        out += &format!(
            "| {name} | {} | {} | {} | {} | {} | {} |\n",
            area.classes.len(),
            show(area.overall.nodes),
            show(area.overall.images),
            value(|p| p.pm),
            value(|p| p.hog_bn),
            value(|p| p.nbnn_cnn),
        );
    }
    out += "\nPer room:\n\n";
    out += &places::category_table(&report.areas).replace("| category |", "| room |");
    Ok(out)
}
