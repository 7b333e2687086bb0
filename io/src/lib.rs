//! topomap's files and datasets: everything that reads or writes what the project stores, so that a robot's own
//! code can save and load maps and feature files without the command line.
//!
//! Errors are `anyhow` errors; those the user can fix by changing an input carry [`error::BadInput`] (see
//! [`error::is_bad_input`]), which the command line turns into exit code 2.
#![deny(missing_docs)]

/// Atomic file writes: a temporary file beside the target, fsync, rename; links, devices and `-` respected.
pub mod atomic;
/// COLD sequence names and the areas the paper groups them into.
pub mod cold;
/// What an input is ([`dataset::detect`]), COLD image folders and CSV manifests: which image files make up a dataset.
pub mod dataset;
/// Bad input (exit code 2) versus other failures (exit code 1).
pub mod error;
/// Feature files (`topomap-features`) and the extraction pipeline that writes them.
pub mod features;
/// Frames: positions, features and labels read from feature tables or feature files.
pub mod frames;
/// A map as a graph for other tools: JSON, CSV (nodes and edges), GraphML and networkx's node-link JSON.
pub mod graph;
/// Reading inputs within bounds: regular files only, lines of limited length.
pub mod input;
/// Labels of robot data by recording time: a CSV of intervals, each naming a place (and room).
pub mod labels;
/// Map files (`topomap-map`): one safetensors file with a JSON header.
pub mod mapfile;
/// Where topomap keeps its data (weights) on this machine.
pub mod paths;
/// Place-model files (the place MLP of `train-places`), written atomically.
pub mod placemodel;
/// Progress bars and status lines on stderr, only on a terminal.
pub mod progress;
/// What made a file's features (weights, preprocessing, table columns), so that unlike features are not combined.
pub mod provenance;
/// Ctrl-C as a request to stop and save; file-size limits as write errors.
pub mod signals;
/// Inputs as streams of frames a chunk at a time, counted in items so that runs can stop and continue.
pub mod source;

/// Robot data as streams of posed camera frames (ROS 1 and ROS 2 bags, TUM RGB-D, KITTI, trajectories): the
/// readers' own crate, which links no network.
pub use topomap_robot as robot;

pub use error::{is_bad_input, BadInput};
pub use frames::Frames;
