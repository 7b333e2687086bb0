//! The range of every number a front end takes that sizes work or memory, checked before any work: a value
//! outside is bad input naming the flag (or argument), its value and the range, never a panic, an abort or
//! memory without bound. The command line and the Python module check the same ranges.

use std::fmt::Display;
use std::ops::RangeInclusive;

use anyhow::Result;
use topomap_io::bad_input;

/// `--threads`: more than the machines this runs on have, but no 100,000 stacks.
pub const THREADS: RangeInclusive<usize> = 1..=256;
/// `--batch`: images per batch (each holds 600 KB of pixels while it runs).
pub const BATCH: RangeInclusive<usize> = 1..=1024;
/// `--hidden`: hidden units of the place MLP (10,000 × 1024 weights is 40 MB).
pub const HIDDEN: RangeInclusive<usize> = 1..=10_000;
/// `--epochs` of the place MLP.
pub const EPOCHS: RangeInclusive<usize> = 1..=1_000_000;
/// `--top`: nodes or classes listed per query.
pub const TOP: RangeInclusive<usize> = 1..=1000;
/// `--runs` of an experiment.
pub const RUNS: RangeInclusive<u64> = 1..=1000;
/// `--samples` of `eval tune`.
pub const SAMPLES: RangeInclusive<usize> = 1..=10_000;
/// Components of a feature vector: GoogLeNet gives 1,024; a map or model of more than this is a mistake, not a
/// network (a node of 100,000 components is 400 KB, twice over).
pub const FEATURES: RangeInclusive<usize> = 1..=100_000;
/// `demo --frames`: at least 30 per run of three; at most what renders in minutes (≈ 30 KB of JPEG each).
pub const DEMO_FRAMES: RangeInclusive<usize> = 90..=20_000;

/// Refuses `value` of `flag` outside `range`: "--flag VALUE: must be at least LO and at most HI".
pub fn check<T: PartialOrd + Display>(
    flag: &str,
    value: T,
    range: RangeInclusive<T>,
) -> Result<()> {
    if range.contains(&value) {
        return Ok(());
    }
    Err(bad_input!(
        "{flag} {value}: must be at least {} and at most {}",
        range.start(),
        range.end()
    ))
}
