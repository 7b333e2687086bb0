//! What a map's nodes mean: the frames each node wins and their majority label, the place a place model
//! predicts for a node or a frame, the objects the network's classification layer names around a node, and
//! localizing frames on a map (Eqs. (7)–(10)) with their TOP-1 and TOP-k accuracy. The viewer, the command line
//! and the experiments all read nodes through it, so a node means the same thing in each.
#![deny(missing_docs)]

/// Applying a place model to a map's nodes or to frames, and the training set of labelled frames.
pub mod classify;
/// Localizing frames on a map (Eqs. (7)–(10)) and scoring the answers against positions: TOP-1 and TOP-k.
pub mod localize;
/// What can be read off each node: frames won and their majority label (the one rule for a node's true class),
/// predicted place, objects, the nodes one object class ranks first.
pub mod nodes;
