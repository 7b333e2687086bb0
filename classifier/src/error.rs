//! The crate's one error type.

use std::path::PathBuf;

/// Everything that can go wrong in this crate; each variant says what was wrong and where.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The tensors given to [`crate::objects::ObjectHead::from_tensors`] do not form a linear layer.
    #[error(
        "object head: weight of shape {weight:?} and bias of shape {bias:?} do not make a linear layer \
         (expected weight [classes, features] and bias [classes])"
    )]
    HeadShape {
        /// Shape of the weight tensor given.
        weight: Vec<usize>,
        /// Shape of the bias tensor given.
        bias: Vec<usize>,
    },

    /// Features given to the object head are not an `N × D` matrix with the head's `D`.
    #[error("features of shape {got:?} do not fit the object head: expected [N, {expected}]")]
    FeatureShape {
        /// The head's feature dimension.
        expected: usize,
        /// Shape of the features given.
        got: Vec<usize>,
    },

    /// A class index outside the object head.
    #[error("class index {index} out of range: the object head has {classes} classes")]
    ClassIndex {
        /// The index given.
        index: usize,
        /// How many classes the head has.
        classes: usize,
    },

    /// A class list for [`crate::objects::ObjectHead::subset_softmax`] names a class twice.
    #[error("class index {index} is listed twice in the class subset")]
    DuplicateClass {
        /// The repeated index.
        index: usize,
    },

    /// An empty class list where at least one class is needed.
    #[error("the class subset is empty: a softmax needs at least one class")]
    EmptyClassList,

    /// A name that is not one of the 1000 ImageNet class names.
    #[error("unknown ImageNet class {name:?}{}", near_matches(near))]
    UnknownImageNetClass {
        /// The name asked for.
        name: String,
        /// Class names that look like it (possibly none).
        near: Vec<String>,
    },

    /// A place class the model was not trained on.
    #[error("unknown place class {name:?}: the model was trained on {known:?}")]
    UnknownPlaceClass {
        /// The name asked for.
        name: String,
        /// The model's classes.
        known: Vec<String>,
    },

    /// The features' dimension does not match the place model's.
    #[error(
        "feature dimension mismatch: the place model takes {expected}-d features, got {got}-d"
    )]
    FeatureDim {
        /// The model's input dimension.
        expected: usize,
        /// The dimension given.
        got: usize,
    },

    /// A flat feature buffer whose length is not `rows × dim`.
    #[error("feature buffer of {len} values is not {rows} rows of {dim} values")]
    FeatureLen {
        /// Length of the buffer.
        len: usize,
        /// Rows expected.
        rows: usize,
        /// Values per row expected.
        dim: usize,
    },

    /// A NaN or infinite feature value.
    #[error("non-finite feature value {value} at row {row}, column {column}")]
    NonFinite {
        /// Row of the value (0-based).
        row: usize,
        /// Column of the value (0-based).
        column: usize,
        /// The value.
        value: f32,
    },

    /// No training vectors.
    #[error("the training set is empty")]
    EmptyTrainingSet,

    /// Not one label per training vector.
    #[error("{labels} labels for {rows} training vectors: every vector needs exactly one label")]
    LabelCount {
        /// Labels given.
        labels: usize,
        /// Training vectors given.
        rows: usize,
    },

    /// A training label that is the empty string, i.e. missing.
    #[error("training vector {row} has an empty (missing) label")]
    EmptyLabel {
        /// Row of the vector (0-based).
        row: usize,
    },

    /// All training labels are the same class.
    #[error("all training labels are {class:?}: a classifier needs at least two classes")]
    OneClass {
        /// The only class present.
        class: String,
    },

    /// A training parameter out of its range.
    #[error("invalid training configuration: {0}")]
    Config(String),

    /// The caller stopped the training (its `on_epoch` said so); nothing was kept.
    #[error("training stopped after epoch {epoch}")]
    Stopped {
        /// The last epoch run (from 0).
        epoch: usize,
    },
    /// Training produced a non-finite loss: the learning rate is too high for the data (or the features'
    /// scale); nothing was kept.
    #[error("training diverged at epoch {epoch} (loss {loss}); try a lower --lr than {lr}")]
    Diverged {
        /// The epoch (from 0) whose starting parameters give the non-finite loss; the number of epochs when
        /// it is the parameters after the last epoch.
        epoch: usize,
        /// The loss, NaN or infinite.
        loss: f32,
        /// The learning rate used.
        lr: f64,
    },

    /// A file could not be read or written.
    #[error("{action} {path:?}: {source}")]
    Io {
        /// "reading" or "writing".
        action: &'static str,
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },

    /// A file that is not valid safetensors.
    #[error("{path:?} is not a valid safetensors file: {source}")]
    SafeTensors {
        /// The file.
        path: PathBuf,
        /// What the safetensors parser said.
        source: safetensors::SafeTensorError,
    },

    /// A tensor in a file holds a NaN or an infinity, as a model whose training diverged would.
    #[error("{path:?}: tensor {key:?} holds the non-finite value {value} at index {index}")]
    NonFiniteTensor {
        /// The file.
        path: PathBuf,
        /// The tensor name.
        key: String,
        /// Index of the first non-finite value in the flattened tensor.
        index: usize,
        /// The value.
        value: f32,
    },

    /// A safetensors file without a tensor that must be there.
    #[error("{path:?} has no tensor {key:?}")]
    MissingTensor {
        /// The file.
        path: PathBuf,
        /// The tensor name.
        key: String,
    },

    /// A tensor in a file with the wrong shape or type.
    #[error("{path:?}: tensor {key:?} is {got}, expected {expected}")]
    TensorMismatch {
        /// The file.
        path: PathBuf,
        /// The tensor name.
        key: String,
        /// What it should be, e.g. `f32 [1000, 1024]`.
        expected: String,
        /// What it is.
        got: String,
    },

    /// A safetensors file that is not a place model written by [`crate::mlp::PlaceModel::to_bytes`].
    #[error(
        "{path:?} is not a topomap place model (its metadata has no \"format\": \"{format}\")"
    )]
    NotAPlaceModel {
        /// The file.
        path: PathBuf,
        /// The format tag looked for.
        format: &'static str,
    },

    /// A place model written by an incompatible version.
    #[error(
        "{path:?}: place model format version {found:?}, this build reads version {supported}"
    )]
    UnsupportedVersion {
        /// The file.
        path: PathBuf,
        /// The version found in the file.
        found: String,
        /// The version this build reads.
        supported: u32,
    },

    /// A place model whose metadata or tensors are inconsistent.
    #[error("{path:?}: corrupt place model: {reason}")]
    CorruptModel {
        /// The file.
        path: PathBuf,
        /// What is inconsistent.
        reason: String,
    },

    /// A tensor operation failed.
    #[error("{during}: {source}")]
    Candle {
        /// What was being computed.
        during: &'static str,
        /// The candle error.
        source: candle_core::Error,
    },
}

fn near_matches(near: &[String]) -> String {
    if near.is_empty() {
        String::new()
    } else {
        format!(" (did you mean {}?)", near.join(", "))
    }
}

/// Attaches to candle's errors what was being computed.
pub(crate) trait During<T> {
    fn during(self, what: &'static str) -> Result<T, Error>;
}

impl<T> During<T> for candle_core::Result<T> {
    fn during(self, what: &'static str) -> Result<T, Error> {
        self.map_err(|source| Error::Candle {
            during: what,
            source,
        })
    }
}
