//! torchvision `.pth` checkpoints → safetensors, in Rust, without executing the pickle.
//!
//! [`read_pth()`] reads both `torch.save` formats (zip and legacy) with a restricted unpickler that accepts only
//! what a `state_dict` needs; [`convert()`] writes the tensors, keys unchanged, to a safetensors file atomically;
//! [`inspect()`] lists the tensors of either kind of file; [`download::download()`] fetches and converts torchvision's
//! GoogLeNet. This is the library behind `topomap weights convert|inspect|download`.
#![deny(missing_docs)]

/// Converting and inspecting files, and the drop-prefix rule.
pub mod convert;
/// Fetching a checkpoint over HTTP(S), verifying its SHA-256 and converting it.
pub mod download;
/// The crate's error type.
pub mod error;
/// The restricted pickle machine.
mod pickle;
/// Reading `.pth` files in the zip and legacy formats.
pub mod pth;
/// Reading safetensors headers; the one deterministic safetensors writer; writing weights files atomically.
pub mod safetensors_io;
/// Element types and in-memory tensors.
pub mod tensor;

pub use convert::{convert, inspect, ConvertSummary};
pub use error::Error;
pub use pth::{read_pth, read_pth_bytes, read_pth_with_format, PthFormat};
pub use safetensors_io::{read_safetensors_info, serialize, write_safetensors, Entry};
pub use tensor::{Dtype, TensorData, TensorInfo};

/// torchvision's ImageNet-pretrained GoogLeNet checkpoint.
pub const GOOGLENET_URL: &str = "https://download.pytorch.org/models/googlenet-1378be20.pth";
/// The start of that file's SHA-256, as torchvision names its checkpoints.
pub const GOOGLENET_SHA256_PREFIX: &str = "1378be20";
