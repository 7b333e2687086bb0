//! GoogLeNet (Inception v1) in candle, as torchvision builds it, with torchvision's weight names, and
//! torchvision's eval preprocessing; EfficientNet-Lite0 as a second backbone, with its checkpoint's names.
#![deny(missing_docs)]

/// Which network extracts the features: GoogLeNet or EfficientNet-Lite0.
pub mod backbone;
/// The instruction-set extensions the kernels may use, and `TOPOMAP_MAX_ISA`, which caps them.
pub mod cpu;
/// EfficientNet-Lite0: 1280-d pooled features and ImageNet logits, loaded from its `state_dict` keys.
pub mod efficientnet_lite0;
/// The crate's error type.
pub mod error;
/// The extraction pipeline behind one type: image files → decode → preprocess → features, a share per thread.
pub mod extract;
/// The fast CPU inference path: the same GoogLeNet on NHWC activations with merged, packed gemms.
pub mod fast;
/// GoogLeNet: 1024-d pooled features and ImageNet logits, loaded from torchvision's `state_dict` keys.
pub mod googlenet;
/// The number format the fast path stores its weights in: f32, or bf16.
pub mod precision;
/// torchvision's ImageNet eval preprocessing (decode, Resize(256), CenterCrop(224), Normalize).
pub mod preprocess;
/// Seeded, counter-based random weights in torchvision's key layout, reproducible from Python.
pub mod random_weights;

pub use backbone::Backbone;
pub use efficientnet_lite0::EfficientNetLite0;
pub use error::Error;
pub use extract::{ExtractOptions, Extracted, Extractor, WeightsSource};
pub use fast::{FastEfficientNetLite0, FastGoogLeNet};
pub use googlenet::{GoogLeNet, FEATURE_DIM};

/// Number of ImageNet classes the networks' classification layers score (GoogLeNet's `fc`, EfficientNet's `_fc`).
pub const NUM_CLASSES: usize = 1000;
/// Side of the square input images both networks and their weights were made for: preprocessing's crop.
pub const INPUT_SIZE: usize = preprocess::CROP as usize;
pub use precision::Precision;
