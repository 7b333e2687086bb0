//! Place-model files: the place MLP of `train-places` (classes, layers, standardization) as one safetensors
//! file, written atomically with deterministic bytes.

use std::path::Path;

use anyhow::{Context, Result};
use topomap_classifier::mlp::PlaceModel;

use crate::atomic::write_bytes_atomic;

/// Writes `model` to `path` atomically.
pub fn save(model: &PlaceModel, path: &Path) -> Result<()> {
    let bytes = model
        .to_bytes()
        .with_context(|| format!("writing {}", path.display()))?;
    write_bytes_atomic(path, &bytes)
}
