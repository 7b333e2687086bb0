//! Topological semantic maps from a robot's camera images, after Sousa & Bassani, "Topological Semantic Mapping
//! by Consolidation of Deep Visual Features": the crate a robot's own code depends on.
//!
//! A [`Pipeline`] takes images (or features) with their capture positions, one at a time as a robot streams
//! them, grows the map (Eqs. 1–6), localizes new images on it (Eqs. 7–10) and names the objects around its
//! nodes through GoogLeNet's fc layer:
//!
//! ```
//! use topomap::{Extractor, Params, Pipeline};
//! # fn main() -> Result<(), topomap::Error> {
//! # let dir = tempfile::tempdir().unwrap();
//! # let path = dir.path().join("office.map");
//! # let img = image::RgbImage::from_fn(64, 48, |x, y| image::Rgb([x as u8 * 4, y as u8 * 5, 90]));
//! # let (x, y) = (0.0, 0.0);
//! let extractor = Extractor::random(0)?;                  // or Extractor::load("googlenet.safetensors")?
//! let mut p = Pipeline::new(extractor, Params::default())?; // 2-D positions; Pipeline::with_dims(.., 3) for 3-D
//! let step: topomap::Step = p.push_image(&img, &[x, y])?; // any size of image: features, then Eqs. 1–6
//! let v = p.extractor().features_of_image(&img)?;
//! let step = p.push_features(&v, &[x + 1.0, y])?;         // v: the extractor's 1024 features
//! let top: Vec<(usize, f32)> = p.localize_image(&img, 5)?; // (node, activation), best first: Eqs. 7–10
//! let top = p.localize_features(&v, 5)?;
//! let objects: Vec<(String, f32)> = p.node_objects(0, 5)?; // top ImageNet labels of node 0 through the fc
//! p.save(&path)?;                                          // exactly the file `topomap map` writes
//! let p = Pipeline::load(&path, Extractor::random(0)?)?;
//! let map: &topomap::Map = p.map();
//! # assert_eq!(map.len(), 2);
//! # Ok(())
//! # }
//! ```
//!
//! The parts are public too: [`io`] reads and writes every file the command line does (frames, feature files,
//! map files, COLD folders, manifests), [`mapper`] is the map's maths, [`model`] the network, [`classifier`] the
//! place MLP and the object head, [`weights`] the checkpoint converter and downloader. Behind cargo features,
//! for the command line's other commands: `eval` (the paper's experiments), `sim` (the demo world), `view`
//! (the map's page), `demo` (all three, and [`demo::run`]) and `ros2` (the ROS 2 participant `topomap live`
//! joins a network with).
#![deny(missing_docs)]

/// The whole pipeline on a built-in world, one call writing its report (`topomap demo`).
#[cfg(feature = "demo")]
pub mod demo;
/// The error of every [`Pipeline`] call.
pub mod error;
/// [`ExtractRun`]: the features of one input written to a feature file, stopped and continued.
pub mod extract;
/// Every input a front end accepts (feature tables and files, image datasets, robot data), opened as a stream by
/// what its path is, with the options resolved once.
pub mod inputs;
/// The range of every number that sizes work or memory (a thread count, a batch, hidden units), one list for
/// every front end.
pub mod limits;
/// A map built from raw messages as they arrive, with bounded latency and memory.
pub mod live;
/// [`Pipeline`]: images and positions in, a map that localizes and names objects out.
pub mod pipeline;
/// [`MapRun`]: a map built from recorded inputs in one run, with checkpoints and resumption.
pub mod run;

pub use error::Error;
pub use extract::{ExtractRun, Extracted};
pub use pipeline::Pipeline;
pub use run::{MapOptions, MapRun, Mapped, ParamOverrides};
pub use topomap_classifier as classifier;
#[cfg(feature = "eval")]
pub use topomap_eval as eval;
pub use topomap_io as io;
pub use topomap_mapper as mapper;
pub use topomap_mapper::{Localizer, Map, Params, Step, DEFAULT_SLOPE};
pub use topomap_model as model;
pub use topomap_model::{Backbone, ExtractOptions, Extractor, Precision};
#[cfg(feature = "ros2")]
pub use topomap_ros2 as ros2;
pub use topomap_semantics as semantics;
#[cfg(feature = "sim")]
pub use topomap_sim as sim;
#[cfg(feature = "view")]
pub use topomap_view as view;
pub use topomap_weights as weights;
