//! `topomap.read_features`: what `topomap map`, `localize` or `train-places` read from a feature file or a
//! feature table, as numpy arrays.

use std::path::PathBuf;

use pyo3::prelude::*;
use pyo3::types::PyDict;
use topomap::io::dataset::{detect, InputKind};
use topomap::io::{features, frames};

use crate::arrays::owned;
use crate::errors::{from_anyhow, readable, value_error};

/// The frames of a feature file (`topomap extract`'s `.safetensors`) or a feature table (CSV with `x`, `y`
/// [, `z`] and feature columns), as a dict: `features` (N, m) float32, `positions` (N, dims) float64,
/// `images` (list of N names, empty strings where unknown), `labels` ({column: list of N str}: `room`,
/// `place`, `label` where the input has them; also `t` and `yaw` for robot data) and `feature_names`
/// (a table's feature columns; empty for GoogLeNet features), and `provenance` (what made the features, as
/// JSON text, or None where the file does not say; give it to `Map` and `PlaceModel.train` so that their
/// files record it as the command line's do), and `path` (the path as given, which `Map.feed` records).
/// Image datasets need `Extractor.features` first.
#[pyfunction]
pub fn read_features(py: Python<'_>, path: PathBuf) -> PyResult<Bound<'_, PyDict>> {
    readable(&path)?;
    let read = py.detach(|| -> anyhow::Result<_> {
        let kind = detect(&path, false)?;
        let frames = match kind {
            InputKind::FeatureFile => Some(features::load(&path)?),
            InputKind::FeatureTable => Some(frames::read_table(&path)?),
            _ => None,
        };
        Ok((kind, frames))
    });
    let (kind, f) = read.map_err(from_anyhow)?;
    let Some(f) = f else {
        return Err(value_error(format!(
            "{}: is a {}; its images need GoogLeNet features: Extractor.features",
            path.display(),
            kind.name()
        )));
    };
    let d = PyDict::new(py);
    let n = f.len();
    d.set_item("features", owned(py, f.features, n, f.feature_dims))?;
    d.set_item("positions", owned(py, f.positions, n, f.position_dims))?;
    d.set_item("images", f.images)?;
    d.set_item("labels", f.labels)?;
    d.set_item("feature_names", f.feature_names)?;
    d.set_item("provenance", f.provenance.map(|p| p.to_json()))?;
    d.set_item("path", path.display().to_string())?;
    Ok(d)
}
