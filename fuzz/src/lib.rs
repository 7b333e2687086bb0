//! Fuzz targets for topomap's file readers (see the README's "Fuzzing" section and `scripts/fuzz.sh`).

/// The readers, their invariants and the heap each may use; shared with the stable replay test.
pub mod readers;
