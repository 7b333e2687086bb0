//! The number format the fast path stores its weights in.

use std::fmt;
use std::str::FromStr;

/// How the fast path ([`crate::FastGoogLeNet`]) stores the weights of its convolutions; the
/// activations and every sum stay f32 either way.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Precision {
    /// f32, as trained: the features agree with torchvision's within float rounding.
    #[default]
    F32,
    /// bfloat16 (f32's 8 exponent bits and 7 of its 23 mantissa bits), each weight rounded to
    /// nearest once at load: half the memory, and half the bytes each pass streams. On x86-64
    /// with AVX-512 or AVX2 the kernel widens each weight back to f32 as it loads it (exact), so
    /// the products and sums are those of f32 arithmetic on the rounded weights; with
    /// AVX512_BF16 the activations are rounded to bf16 too, and each product of two bf16
    /// (`vdpbf16ps`) is exact in f32. On aarch64 the NEON kernel widens the weights the same
    /// way, and on a CPU with BF16 (FEAT_BF16) `bfdot` multiplies bf16 weights by bf16
    /// activations as AVX512_BF16 does, its sums rounded to odd rather than to nearest.
    Bf16,
}

impl Precision {
    /// Every precision, the default first.
    pub const ALL: [Precision; 2] = [Precision::F32, Precision::Bf16];

    /// The name the command line and the reports use: `fp32` or `bf16`.
    pub fn name(self) -> &'static str {
        match self {
            Precision::F32 => "fp32",
            Precision::Bf16 => "bf16",
        }
    }
}

impl fmt::Display for Precision {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A name that is no precision.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown precision {0:?}: expected fp32 or bf16")]
pub struct UnknownPrecision(pub String);

impl FromStr for Precision {
    type Err = UnknownPrecision;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Precision::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| UnknownPrecision(s.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_unknown_names_are_refused() {
        for p in Precision::ALL {
            assert_eq!(p.name().parse::<Precision>(), Ok(p));
        }
        assert_eq!(Precision::default(), Precision::F32);
        let err = "fp16".parse::<Precision>().unwrap_err();
        assert_eq!(
            err.to_string(),
            "unknown precision \"fp16\": expected fp32 or bf16"
        );
    }
}
