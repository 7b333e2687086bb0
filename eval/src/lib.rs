//! The experiment harness of topomap and the paper's experiments: Sousa & Bassani, "Topological Semantic
//! Mapping by Consolidation of Deep Visual Features", Section IV, on any sequences the project reads.
//!
//! Every experiment implements one trait, [`Experiment`]: from areas of sequences ([`harness::Area`]) and a
//! config struct to a report struct that serializes to the JSON `topomap eval … --json` prints, reads back from
//! it, and renders as the markdown of the results page. The paper's published values (`data/paper-tables.json`,
//! copied from its Section IV tables) sit beside ours in every report and table where the paper has them
//! ([`paper`]). No argument parsing here: the command line turns its flags into these configs.
#![deny(missing_docs)]

/// The one trait every experiment implements: name, config, typed report, run, markdown.
pub mod experiment;
/// Figures: the font plotters draws text with, and SVG or PNG output written atomically.
pub mod figure;
/// Areas of sequences, k-fold by sequence, runs and seeds, mean and std, and a node's true class.
pub mod harness;
/// The paper's published values, from `data/paper-tables.json`.
pub mod paper;
/// What every report shares: its settings, JSON output, and the markdown renderers of `topomap eval render`.
pub mod report;

/// Section IV-F (Table V): localization on maps of the area's other sequences.
pub mod localization;
/// Section IV-C (Table II): do the nodes still name the objects their images show?
pub mod objects;
/// Section IV-D (Table III): place categories read off the map's nodes.
pub mod places;
/// Section IV-E (Fig. 4): node accuracy as the map grows.
pub mod places_over_time;
/// Table IV: rooms read off the nodes of each lab's path 2.
pub mod rooms;
/// Section IV-B (Table I's distances): how well the nodes cover the trajectories.
pub mod topology;
/// Latin hypercube search of the method's parameters, scored by an experiment.
pub mod tune;

pub use experiment::Experiment;
pub use harness::{Area, Grouping, MeanStd};
pub use localization::Localization;
pub use objects::Objects;
pub use places::Places;
pub use places_over_time::PlacesOverTime;
pub use rooms::Rooms;
pub use topology::Topology;
pub use tune::Tune;
