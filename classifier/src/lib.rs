//! Reading a topological map: the ImageNet objects seen around a node, and the place category of a node or an
//! image (Sousa & Bassani, "Topological Semantic Mapping by Consolidation of Deep Visual Features").
#![deny(missing_docs)]

/// The 1000 ImageNet class names (torchvision's list), lookup by name, and the paper's 13 object classes.
pub mod imagenet;
/// Place categories: the shallow MLP, its training, and its safetensors file.
pub mod mlp;
/// GoogLeNet's `fc` layer as an object head: top-k ImageNet labels and the subset softmax o_j.
pub mod objects;

mod error;
mod tensor_file;

pub use error::Error;
pub use mlp::{PlaceModel, Prediction, TrainConfig};
pub use objects::ObjectHead;
