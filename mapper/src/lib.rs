//! topomap-mapper: the topological map of Sousa & Bassani, "Topological Semantic Mapping by
//! Consolidation of Deep Visual Features" — node insertion and consolidation of visual features
//! (Eqs. (1)–(6)) and image localization (Eqs. (7)–(10)). Pure maths: no I/O, no randomness.
#![deny(missing_docs)]

/// The crate's error type.
pub mod error;
mod grid;
/// Image localization, Eqs. (7)–(10).
pub mod localize;
/// The map and one mapping step, Eqs. (1)–(6).
pub mod map;
mod matmul;
/// The parameters λ, α, τ, γ, β and the ablation switches.
pub mod params;

pub use error::Error;
pub use localize::{Localizer, DEFAULT_EPS, DEFAULT_SLOPE};
pub use map::{Map, MapParts, NodeRef, Step};
pub use params::{is_supported_coordinate, Params, MAX_COORDINATE, MAX_LAMBDA, MIN_LAMBDA};
