use std::fmt;
use std::path::PathBuf;

/// Everything that can go wrong in this crate; each variant says what and where.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A weights file could not be read or is not a valid safetensors file.
    #[error("reading weights {path:?}: {source}")]
    ReadWeights {
        /// The file.
        path: PathBuf,
        /// Why reading failed.
        source: candle_core::Error,
    },
    /// A weights file could not be written.
    #[error("writing weights {path:?}: {source}")]
    WriteWeights {
        /// The file.
        path: PathBuf,
        /// Why writing failed.
        source: candle_core::Error,
    },
    /// The weights do not fit the network: `problems` holds every missing key and every wrong shape (the
    /// message shows the first 8 missing keys and the count).
    #[error("{origin} does not hold {network} weights: {problems}")]
    BadWeights {
        /// Where the weights came from (a file path, or "the VarBuilder").
        origin: String,
        /// The network they were read for ("torchvision's GoogLeNet", "EfficientNet-Lite0").
        network: &'static str,
        /// All the problems found, not just the first.
        problems: WeightProblems,
    },
    /// A thread pool could not be started.
    #[error("starting {threads} threads for the network: {message}")]
    Threads {
        /// The threads asked for.
        threads: usize,
        /// Why they could not be started.
        message: String,
    },
    /// An input batch is not N×3×H×W float32.
    #[error("input batch has shape {shape:?} and dtype {dtype:?}, expected N x 3 x H x W f32 (H = W = 224)")]
    InputShape {
        /// The shape received.
        shape: Vec<usize>,
        /// The dtype received.
        dtype: candle_core::DType,
    },
    /// Feature vectors given to the classifier are not N×`dim` float32.
    #[error("feature batch has shape {shape:?} and dtype {dtype:?}, expected N x {dim} f32")]
    FeatureShape {
        /// The classifier's feature dimension.
        dim: usize,
        /// The shape received.
        shape: Vec<usize>,
        /// The dtype received.
        dtype: candle_core::DType,
    },
    /// A batch's buffer could not be allocated: the batch is too large for the memory there is.
    #[error("cannot allocate {bytes} bytes for a batch of {images} images; try a smaller batch")]
    BatchMemory {
        /// The images of the batch.
        images: usize,
        /// The bytes asked for.
        bytes: usize,
    },
    /// A tensor operation failed.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    /// An image could not be read or decoded.
    #[error(transparent)]
    Image(#[from] crate::preprocess::Error),
    /// A weights file holds the tensors of no network this crate knows.
    #[error("weights {} hold neither GoogLeNet's nor EfficientNet-Lite0's tensors (no conv1.conv.weight or _conv_stem.weight)", path.display())]
    UnknownBackbone {
        /// The file.
        path: PathBuf,
    },
    /// A weights file holds another backbone's tensors than the one asked for.
    #[error("weights {} hold {found} weights, not {expected}'s", path.display())]
    WrongBackbone {
        /// The file.
        path: PathBuf,
        /// The backbone asked for.
        expected: crate::Backbone,
        /// The backbone the file holds.
        found: crate::Backbone,
    },
    /// `TOPOMAP_MAX_ISA` names no level of kernels.
    #[error(transparent)]
    MaxIsa(#[from] crate::cpu::BadMaxIsa),
}

impl Error {
    /// `Ok` if `features` is N×`dim` float32, what a network's fc layer takes; else
    /// [`Error::FeatureShape`].
    pub(crate) fn check_features(features: &candle_core::Tensor, dim: usize) -> Result<(), Error> {
        if features.dtype() != candle_core::DType::F32 || features.dims().get(1..) != Some(&[dim]) {
            return Err(Error::FeatureShape {
                dim,
                shape: features.dims().to_vec(),
                dtype: features.dtype(),
            });
        }
        Ok(())
    }
}

/// The keys a weights source lacks and the keys whose shape is wrong.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct WeightProblems {
    /// Keys the network needs that are absent, in the order the network reads them.
    pub missing: Vec<String>,
    /// Keys present with a shape other than the network's.
    pub wrong_shape: Vec<ShapeMismatch>,
}

/// A key whose stored shape differs from the one the network needs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ShapeMismatch {
    /// The `state_dict` key.
    pub key: String,
    /// The shape the network needs.
    pub expected: Vec<usize>,
    /// The shape found in the weights.
    pub found: Vec<usize>,
}

impl WeightProblems {
    /// True when nothing is missing and every shape fits.
    pub fn is_empty(&self) -> bool {
        self.missing.is_empty() && self.wrong_shape.is_empty()
    }
}

impl fmt::Display for WeightProblems {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut parts = Vec::new();
        if !self.missing.is_empty() {
            // Weights of another network miss hundreds of keys: the first few say enough on one line.
            const SHOWN: usize = 8;
            let mut list = self.missing[..self.missing.len().min(SHOWN)].join(", ");
            if self.missing.len() > SHOWN {
                list.push_str(&format!(", … ({} more)", self.missing.len() - SHOWN));
            }
            parts.push(format!("{} missing key(s): {list}", self.missing.len()));
        }
        for m in &self.wrong_shape {
            parts.push(format!(
                "key {} has shape {:?}, expected {:?}",
                m.key, m.found, m.expected
            ));
        }
        f.write_str(&parts.join("; "))
    }
}
