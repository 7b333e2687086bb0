//! The crate's one error type.

/// Everything that can go wrong in the mapper. Each variant says what was wrong and where.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Error {
    /// A parameter is out of its range.
    #[error("parameter {name} = {} is out of range: expected {expected}", number(.value))]
    InvalidParam {
        /// The parameter's name (`lambda`, `alpha`, `tau`, `gamma`, `beta`, `slope`).
        name: &'static str,
        /// The value given.
        value: f64,
        /// The accepted range, in words.
        expected: &'static str,
    },
    /// Positions must have 2 or 3 coordinates.
    #[error("position dimension {0} is not supported: expected 2 or 3")]
    PositionDims(usize),
    /// Feature vectors must have at least one component.
    #[error("feature dimension must be at least 1, got 0")]
    ZeroFeatureDims,
    /// An input vector has the wrong length.
    #[error("{what} has {got} components, the map expects {expected}")]
    DimensionMismatch {
        /// Which vector (`input position`, `input features`, `query features`).
        what: &'static str,
        /// The map's dimension.
        expected: usize,
        /// The length given.
        got: usize,
    },
    /// An input value is NaN or infinite.
    #[error("{what} component {index} is not finite ({value})")]
    NonFinite {
        /// Which vector (`input position`, `input features`, `query features`).
        what: &'static str,
        /// The component's index (for queries: row × m + column).
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// An input position lies outside the range the mapper supports (see
    /// [`MAX_COORDINATE`](crate::params::MAX_COORDINATE)).
    #[error("{what} component {index} is {}: {}", number(.value), crate::params::COORDINATE_RANGE)]
    OutOfRange {
        /// Which vector (`input position`).
        what: &'static str,
        /// The component's index.
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// A saved map's array has the wrong length.
    #[error("map parts: {field} has length {got}, expected {expected}")]
    PartsLength {
        /// The field (`positions`, `c`, `delta`, `last`, `last[j]`).
        field: String,
        /// The length implied by the node count and dimensions.
        expected: usize,
        /// The length found.
        got: usize,
    },
    /// A saved map holds a value that no sequence of steps can produce.
    #[error("map parts: {field} of node {node}, component {index}, is {}: {reason}", number(.value))]
    PartsValue {
        /// The field (`positions`, `c`, `delta`, `last`).
        field: &'static str,
        /// The node.
        node: usize,
        /// The component within the node's vector.
        index: usize,
        /// The offending value.
        value: f64,
        /// Why it is invalid.
        reason: &'static str,
    },
    /// A saved map's edge is invalid.
    #[error("map parts: edge ({0}, {1}) {2}")]
    PartsEdge(usize, usize, &'static str),
    /// A saved map's last visited node does not exist.
    #[error("map parts: last visited node {node} does not exist (the map has {nodes} nodes)")]
    PartsLastVisited {
        /// The index given.
        node: usize,
        /// The node count.
        nodes: usize,
    },
    /// A batch of queries is not a whole number of feature vectors.
    #[error("query features have {len} values, not a multiple of the map's feature dimension {m}")]
    QueryLength {
        /// The number of values given.
        len: usize,
        /// The map's feature dimension.
        m: usize,
    },
    /// The step counter is at its maximum (a map read with a counter near 2^64): no step can be counted.
    #[error("the map has counted {0} steps, the most its counter holds")]
    StepCount(u64),
}

/// A value as a message shows it: as Rust writes it (`0.9`, `-1`, `inf`), or in exponent notation (`9e307`,
/// `1e-300`) where that would run to dozens of digits.
fn number(v: &f64) -> String {
    let v = *v;
    if v == 0.0 || !v.is_finite() || (1e-6..1e16).contains(&v.abs()) {
        v.to_string()
    } else {
        format!("{v:e}")
    }
}
