//! What can go wrong in a [`crate::Pipeline`] call.

/// The error of every [`crate::Pipeline`] call; [`Error::is_bad_input`] tells the caller's mistakes (a file, a
/// vector, a node that is not what it should be) from failures.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The network: weights that do not fit, an image that does not decode.
    #[error(transparent)]
    Model(#[from] topomap_model::Error),
    /// The map: a position or feature vector of the wrong length, a non-finite value, a bad parameter.
    #[error(transparent)]
    Map(#[from] topomap_mapper::Error),
    /// A map file that cannot be read or written.
    #[error("{0:#}")]
    File(anyhow::Error),
    /// A node index beyond the map.
    #[error("node {node} is not on the map ({nodes} nodes)")]
    NoSuchNode {
        /// The index asked for.
        node: usize,
        /// The map's node count.
        nodes: usize,
    },
    /// A map whose features the extractor cannot have made.
    #[error(
        "{path}: the map holds {map}-d features, but the extractor gives {extractor}-d features"
    )]
    Extractor {
        /// The map file.
        path: String,
        /// The map's feature dimension.
        map: usize,
        /// The extractor's.
        extractor: usize,
    },
}

impl Error {
    /// Whether the caller can fix this by changing an input (a file, a vector, an index), rather than a failure
    /// of the machine (a full disk, a bug).
    pub fn is_bad_input(&self) -> bool {
        match self {
            Self::Model(topomap_model::Error::Candle(_) | topomap_model::Error::Threads { .. }) => {
                false
            }
            Self::Model(_) | Self::Map(_) | Self::NoSuchNode { .. } | Self::Extractor { .. } => {
                true
            }
            Self::File(err) => topomap_io::is_bad_input(err),
        }
    }
}
