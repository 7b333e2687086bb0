//! The instruction-set extensions the kernels may use: those the CPU has, up to the level that
//! the environment variable [`MAX_ISA_VAR`](crate::cpu::MAX_ISA_VAR) names — on x86-64 `avx512`, `avx2` or `baseline`, on
//! aarch64 `neon` or `baseline`. With it a CPU runs, and can be measured on, the kernels of a
//! lesser one (or the portable loops); unset, every kernel the CPU has may run.
//!
//! The variable is read once, the first time a kernel is chosen. [`max_level`](crate::cpu::max_level) reads it too and
//! says what is wrong with a value the kernels would not understand; the constructors of the fast
//! path check it, so a bad value stops a program before its first image.

use std::ffi::OsString;
use std::sync::OnceLock;

/// The environment variable that caps the kernels' instruction set.
pub const MAX_ISA_VAR: &str = "TOPOMAP_MAX_ISA";

/// A level of kernels of the architecture compiled for; each includes the ones below it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Level {
    /// The portable loops, as compiled for the architecture's baseline (x86-64's SSE2,
    /// aarch64's NEON, which the compiler may use on its own).
    Baseline,
    /// AVX2 and FMA.
    #[cfg(target_arch = "x86_64")]
    Avx2,
    /// AVX-512 (F and BW) and, where the CPU has it, AVX512_BF16.
    #[cfg(target_arch = "x86_64")]
    Avx512,
    /// The NEON kernels (Advanced SIMD, which every aarch64 CPU has) and, where the CPU has it,
    /// BF16 (FEAT_BF16: `bfdot`).
    #[cfg(target_arch = "aarch64")]
    Neon,
}

impl Level {
    /// Every level of this architecture, lowest first.
    #[cfg(target_arch = "x86_64")]
    pub const ALL: &'static [Self] = &[Self::Baseline, Self::Avx2, Self::Avx512];
    /// Every level of this architecture, lowest first.
    #[cfg(target_arch = "aarch64")]
    pub const ALL: &'static [Self] = &[Self::Baseline, Self::Neon];
    /// Every level of this architecture, lowest first.
    #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
    pub const ALL: &'static [Self] = &[Self::Baseline];

    /// The names [`MAX_ISA_VAR`] takes, in the order of [`Level::ALL`].
    #[cfg(target_arch = "x86_64")]
    pub const NAMES: &'static [&'static str] = &["baseline", "avx2", "avx512"];
    /// The names [`MAX_ISA_VAR`] takes, in the order of [`Level::ALL`].
    #[cfg(target_arch = "aarch64")]
    pub const NAMES: &'static [&'static str] = &["baseline", "neon"];
    /// The names [`MAX_ISA_VAR`] takes, in the order of [`Level::ALL`].
    #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
    pub const NAMES: &'static [&'static str] = &["baseline"];

    /// The highest level: what an unset [`MAX_ISA_VAR`] caps the kernels at.
    pub const BEST: Self = Self::ALL[Self::ALL.len() - 1];

    /// The level's name in [`MAX_ISA_VAR`].
    pub fn name(self) -> &'static str {
        Self::NAMES[self as usize]
    }

    /// The level a name of [`Level::NAMES`] stands for.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.iter().copied().find(|level| level.name() == name)
    }
}

/// A value of [`MAX_ISA_VAR`] that names no [`Level`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{MAX_ISA_VAR}={value:?} is not one of {}", Level::NAMES.join(", "))]
pub struct BadMaxIsa {
    /// The value found (lossily decoded, if it is not UTF-8).
    pub value: String,
}

/// The cap [`MAX_ISA_VAR`] sets now: [`Level::BEST`] (none) when it is unset or empty.
pub fn max_level() -> Result<Level, BadMaxIsa> {
    parse(std::env::var_os(MAX_ISA_VAR))
}

fn parse(value: Option<OsString>) -> Result<Level, BadMaxIsa> {
    let Some(value) = value.filter(|v| !v.is_empty()) else {
        return Ok(Level::BEST);
    };
    let value = value.to_string_lossy();
    Level::from_name(&value).ok_or_else(|| BadMaxIsa {
        value: value.into_owned(),
    })
}

/// The cap the kernels run under, read once; a bad value (which [`max_level`] reports) caps
/// nothing.
fn cap() -> Level {
    static CAP: OnceLock<Level> = OnceLock::new();
    *CAP.get_or_init(|| max_level().unwrap_or(Level::BEST))
}

/// Whether the CPU has `$feature`, all x86-64 CPUs' answer being no elsewhere.
#[cfg(target_arch = "x86_64")]
macro_rules! detected {
    ($($feature:tt),+) => {
        true $(&& std::arch::is_x86_feature_detected!($feature))+
    };
}

/// AVX-512F may be used.
#[cfg(target_arch = "x86_64")]
pub(crate) fn avx512f() -> bool {
    cap() >= Level::Avx512 && detected!("avx512f")
}

/// AVX-512F and BW may be used.
#[cfg(target_arch = "x86_64")]
pub(crate) fn avx512bw() -> bool {
    cap() >= Level::Avx512 && detected!("avx512f", "avx512bw")
}

/// AVX-512F and AVX512_BF16 may be used.
#[cfg(target_arch = "x86_64")]
pub(crate) fn avx512bf16() -> bool {
    cap() >= Level::Avx512 && detected!("avx512f", "avx512bf16")
}

/// AVX2 and FMA may be used.
#[cfg(target_arch = "x86_64")]
pub(crate) fn avx2_fma() -> bool {
    cap() >= Level::Avx2 && detected!("avx2", "fma")
}

/// AVX2 may be used.
#[cfg(target_arch = "x86_64")]
pub(crate) fn avx2() -> bool {
    cap() >= Level::Avx2 && detected!("avx2")
}

/// The NEON kernels may be used: NEON is part of the aarch64 baseline, so only the cap decides.
#[cfg(target_arch = "aarch64")]
pub(crate) fn neon() -> bool {
    cap() >= Level::Neon
}

/// The NEON kernels and BF16 (FEAT_BF16) may be used.
#[cfg(target_arch = "aarch64")]
pub(crate) fn neon_bf16() -> bool {
    neon() && std::arch::is_aarch64_feature_detected!("bf16")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_names_parse_to_their_levels_and_anything_else_is_an_error() {
        assert_eq!(parse(None), Ok(Level::BEST));
        assert_eq!(parse(Some("".into())), Ok(Level::BEST));
        assert_eq!(Level::ALL.len(), Level::NAMES.len());
        for (&level, &name) in Level::ALL.iter().zip(Level::NAMES) {
            assert_eq!(parse(Some(name.into())), Ok(level), "{name}");
            assert_eq!(level.name(), name);
        }
        assert!(Level::ALL.windows(2).all(|pair| pair[0] < pair[1]));
        assert_eq!(Level::ALL[0], Level::Baseline);
        let err = parse(Some("AVX2".into())).unwrap_err();
        assert_eq!(err.value, "AVX2");
        #[cfg(target_arch = "x86_64")]
        assert_eq!(
            err.to_string(),
            "TOPOMAP_MAX_ISA=\"AVX2\" is not one of baseline, avx2, avx512"
        );
        #[cfg(target_arch = "aarch64")]
        assert_eq!(
            err.to_string(),
            "TOPOMAP_MAX_ISA=\"AVX2\" is not one of baseline, neon"
        );
    }

    /// The other architecture's names are not levels here.
    #[test]
    fn a_level_of_another_architecture_is_an_error() {
        #[cfg(target_arch = "x86_64")]
        assert_eq!(parse(Some("neon".into())).unwrap_err().value, "neon");
        #[cfg(target_arch = "aarch64")]
        for name in ["avx2", "avx512"] {
            assert_eq!(parse(Some(name.into())).unwrap_err().value, name);
        }
    }
}
