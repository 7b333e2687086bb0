//! Helpers shared by the model crate's integration tests.
#![allow(dead_code)] // each test crate uses some of them

use std::path::{Path, PathBuf};

use candle_core::Tensor;

/// The committed fixtures: `model/fixtures/`.
pub fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures")
}

/// The cosine of the angle between `a` and `b`, summed in f64.
pub fn cosine(a: &[f32], b: &[f32]) -> f64 {
    let dot: f64 = a
        .iter()
        .zip(b)
        .map(|(&x, &y)| f64::from(x) * f64::from(y))
        .sum();
    let norm = |v: &[f32]| v.iter().map(|&x| f64::from(x).powi(2)).sum::<f64>().sqrt();
    dot / (norm(a) * norm(b))
}

/// The parity norm of one row: max_j |ours_j − theirs_j| / max_j |theirs_j|.
pub fn row_rel_err(ours: &[f32], theirs: &[f32]) -> f32 {
    assert_eq!(ours.len(), theirs.len());
    let diff = ours.iter().zip(theirs).map(|(x, y)| (x - y).abs());
    let scale = theirs.iter().fold(0f32, |m, y| m.max(y.abs()));
    diff.fold(0f32, f32::max) / scale
}

/// Worst per-row max|a − b| / max|b| of two matrices ([`row_rel_err`] of each row).
pub fn rel_err(a: &Tensor, b: &Tensor) -> f32 {
    assert_eq!(a.dims(), b.dims());
    let (a, b) = (a.to_vec2::<f32>().unwrap(), b.to_vec2::<f32>().unwrap());
    a.iter()
        .zip(&b)
        .map(|(ra, rb)| row_rel_err(ra, rb))
        .fold(0f32, f32::max)
}
