//! The mapper's parameters (Sousa & Bassani, Section III) and their validation.

use crate::Error;

/// The largest |coordinate| of a position the mapper supports, in metres: 1e9 m, a million kilometres, beyond
/// any robot's map (UTM and Earth-centred coordinates stay below 1e7 m). Within it a coordinate resolves to
/// better than 1.2e-7 m, a fraction of [`MIN_LAMBDA`].
pub const MAX_COORDINATE: f64 = 1e9;
/// The smallest λ the mapper supports, in metres.
pub const MIN_LAMBDA: f64 = 1e-6;
/// The largest λ the mapper supports, in metres (any two supported positions are within 3.5e9 m).
pub const MAX_LAMBDA: f64 = 1e9;
/// The supported range of a coordinate, in words, for error messages.
pub const COORDINATE_RANGE: &str = "outside -1e9..=1e9 m, the positions the mapper supports";

/// Whether `x` is a coordinate the mapper supports: within ±[`MAX_COORDINATE`] (so not NaN or infinite).
pub fn is_supported_coordinate(x: f64) -> bool {
    x.abs() <= MAX_COORDINATE
}

/// Parameters of the topological mapper.
///
/// Only λ has a value stated in the paper (0.9 m, the topology experiment). The paper tuned α, τ, γ and β
/// per experiment by Latin hypercube sampling and does not fix them; the defaults below are a reasonable
/// starting point chosen for this implementation (not taken from the paper) and every one can be overridden.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(deny_unknown_fields))]
pub struct Params {
    /// λ: spatial threshold in position units (metres), from [`MIN_LAMBDA`] to [`MAX_LAMBDA`]. A node
    /// consolidates an input whose position lies within λ of it; an input farther than λ from every node
    /// inserts a new node. Default 0.9 (the paper).
    pub lambda: f64,
    /// α ∈ ]0, 1[: consolidation rate of Eqs. (4) and (6). Default 0.01: a node's c_j is then an
    /// exponential average over roughly the last 1/α = 100 images it consolidated, about the number of
    /// frames a robot at COLD's frame rate captures within λ of a node on one pass or two.
    pub alpha: f32,
    /// τ ≥ 0: habituation threshold of Eq. (5), in squared feature-distance units. A node consolidates
    /// again only once the input differs from the last vector it consolidated by at least τ, so a robot
    /// standing still does not drown a node in copies of one view. Default 1.0 (features of unit scale:
    /// GoogLeNet's pooled features are non-negative and mostly below a few units).
    pub tau: f32,
    /// γ ∈ [0, 1]: persistence of Eq. (3), the share of the last visited node's c_l a new node inherits.
    /// Default 0.5.
    pub gamma: f32,
    /// β ∈ ]0, 1[: relative rate of the feature-distance average δ_j in Eq. (6) (its rate is αβ).
    /// Default 0.1.
    pub beta: f32,
    /// Persistence switch. Off is the paper's PM−VP ablation: a new node starts with c_η = v.
    pub persistence: bool,
    /// Habituation switch. Off is the paper's PM−VH ablation: τ is ignored and every node within λ
    /// consolidates every input.
    pub habituation: bool,
}

impl Default for Params {
    fn default() -> Self {
        Params {
            lambda: 0.9,
            alpha: 0.01,
            tau: 1.0,
            gamma: 0.5,
            beta: 0.1,
            persistence: true,
            habituation: true,
        }
    }
}

impl Params {
    /// Checks every parameter's range: `λ` in [[`MIN_LAMBDA`], [`MAX_LAMBDA`]] (1e-6 to 1e9 m), `α ∈ ]0, 1[`, `τ ≥ 0` finite, `γ ∈ [0, 1]`,
    /// `β ∈ ]0, 1[`.
    /// The error names the first parameter out of range and its value.
    pub fn validate(&self) -> Result<(), Error> {
        let bad = |name: &'static str, value: f64, expected: &'static str| {
            Err(Error::InvalidParam {
                name,
                value,
                expected,
            })
        };
        if !(MIN_LAMBDA..=MAX_LAMBDA).contains(&self.lambda) {
            return bad("lambda", self.lambda, "a number from 1e-6 to 1e9 (metres)");
        }
        if !(self.alpha > 0.0 && self.alpha < 1.0) {
            return bad("alpha", self.alpha.into(), "a number in ]0, 1[");
        }
        if !(self.tau.is_finite() && self.tau >= 0.0) {
            return bad("tau", self.tau.into(), "a finite number >= 0");
        }
        if !(0.0..=1.0).contains(&self.gamma) {
            return bad("gamma", self.gamma.into(), "a number in [0, 1]");
        }
        if !(self.beta > 0.0 && self.beta < 1.0) {
            return bad("beta", self.beta.into(), "a number in ]0, 1[");
        }
        Ok(())
    }
}
