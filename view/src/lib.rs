//! topomap's interactive map viewer: a map, the trajectories it was built from and what can be read off its
//! nodes, as one self-contained HTML page that opens from disk with no network access (`topomap view`, and
//! the demo report's map).
//!
//! The page is data plus a fixed script: [`page::View`] gathers what is known (nodes, edges, runs, places,
//! objects, thumbnails, localized frames) into one JSON object embedded in the page, and `viewer.js` draws it
//! as SVG, with one element per node (`data-node="<id>"`) and per edge (`data-edge="<a>-<b>"`). The same
//! inputs give the same bytes.
#![deny(missing_docs)]

/// The page: what it shows, gathered from the map and its inputs, and the HTML around it.
pub mod page;
/// Small JPEG thumbnails of the frames a node wins, as data URIs.
pub mod thumbs;

pub use page::{html, Images, Run, View};
