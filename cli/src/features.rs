//! Extracted feature files and the extraction itself: GoogLeNet's 1024-d pooled features of every image of a
//! dataset, streamed in batches.
//!
//! A feature file is one safetensors file: `features` (f32, n × m) and `positions` (f64, n × d), with metadata
//! `format` = `topomap-features`, `version`, `images` (JSON list of image names), `labels` (JSON object of label
//! columns) and `feature_names` (JSON list, empty for GoogLeNet features).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use candle_core::{Device, Tensor};
use safetensors::{Dtype, SafeTensors};
use topomap_model::preprocess::{self, TENSOR_LEN};
use topomap_model::{FastGoogLeNet, GoogLeNet, FEATURE_DIM};

use crate::atomic::write_bytes_atomic;
use crate::dataset::Dataset;
use crate::error::bad;
use crate::frames::Frames;
use crate::safetensors_file::{self, Entry};
use crate::{bad_input, progress, status};

const FORMAT: &str = "topomap-features";
const VERSION: u32 = 1;

/// Writes `frames` as a feature file, atomically.
pub fn save(frames: &Frames, path: &Path) -> Result<()> {
    let features: Vec<u8> = frames
        .features
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    let positions: Vec<u8> = frames
        .positions
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    let tensors = [
        Entry {
            name: "features",
            dtype: Dtype::F32,
            shape: vec![frames.len(), frames.feature_dims],
            data: &features,
        },
        Entry {
            name: "positions",
            dtype: Dtype::F64,
            shape: vec![frames.len(), frames.position_dims],
            data: &positions,
        },
    ];
    let metadata = BTreeMap::from([
        ("format".to_string(), FORMAT.to_string()),
        ("version".to_string(), VERSION.to_string()),
        ("images".to_string(), serde_json::to_string(&frames.images)?),
        ("labels".to_string(), serde_json::to_string(&frames.labels)?),
        (
            "feature_names".to_string(),
            serde_json::to_string(&frames.feature_names)?,
        ),
    ]);
    write_bytes_atomic(path, &safetensors_file::serialize(&tensors, &metadata))
}

/// Reads a feature file; every problem is bad input naming the file.
pub fn load(path: &Path) -> Result<Frames> {
    let bytes =
        std::fs::read(path).map_err(|e| bad_input!("{}: cannot read: {e}", path.display()))?;
    from_bytes(path, &bytes).map_err(|e| bad_input!("{}: {e:#}", path.display()))
}

/// Parses the bytes of a feature file; `path` only becomes the frames' source.
pub fn from_bytes(path: &Path, bytes: &[u8]) -> Result<Frames> {
    let (_, header) = SafeTensors::read_metadata(bytes)
        .map_err(|e| anyhow::anyhow!("not a feature file (safetensors header: {e})"))?;
    let meta = header.metadata().clone().unwrap_or_default();
    match meta.get("format").map(String::as_str) {
        Some(FORMAT) => {}
        Some("topomap-map") => anyhow::bail!("this is a map file, not a feature file"),
        _ => anyhow::bail!("not a topomap feature file (no `format: {FORMAT}` in its metadata)"),
    }
    let get = |key: &str| {
        meta.get(key)
            .with_context(|| format!("metadata key `{key}` is missing"))
    };
    let version: u32 = get("version")?
        .parse()
        .context("metadata key `version` is not a number")?;
    if version > VERSION {
        anyhow::bail!(
            "feature file version {version} is newer than this topomap reads ({VERSION})"
        );
    }
    let images: Vec<String> =
        serde_json::from_str(get("images")?).context("metadata key `images`")?;
    let labels: BTreeMap<String, Vec<String>> =
        serde_json::from_str(get("labels")?).context("metadata key `labels`")?;
    let feature_names: Vec<String> =
        serde_json::from_str(get("feature_names")?).context("metadata key `feature_names`")?;
    let tensors = SafeTensors::deserialize(bytes)
        .map_err(|e| anyhow::anyhow!("corrupt feature file: {e}"))?;
    let features = tensors
        .tensor("features")
        .context("tensor `features` is missing")?;
    let positions = tensors
        .tensor("positions")
        .context("tensor `positions` is missing")?;
    let (n, m) = match (features.dtype(), features.shape()) {
        (Dtype::F32, &[n, m]) => (n, m),
        (dtype, shape) => {
            anyhow::bail!("tensor `features` is {dtype:?} {shape:?}, expected F32 of rank 2")
        }
    };
    let d = match (positions.dtype(), positions.shape()) {
        (Dtype::F64, &[pn, d]) if pn == n && (2..=3).contains(&d) => d,
        (dtype, shape) => {
            anyhow::bail!("tensor `positions` is {dtype:?} {shape:?}, expected F64 [{n}, 2 or 3]")
        }
    };
    if images.len() != n || labels.values().any(|l| l.len() != n) {
        anyhow::bail!("metadata lists do not have one entry per row ({n} rows)");
    }
    let features: Vec<f32> = features
        .data()
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
        .collect();
    let positions: Vec<f64> = positions
        .data()
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
        .collect();
    if let Some(i) = features.iter().position(|v| !v.is_finite()) {
        anyhow::bail!(
            "row {}: feature {} is not finite",
            i / m.max(1),
            i % m.max(1)
        );
    }
    if let Some(i) = positions.iter().position(|v| !v.is_finite()) {
        anyhow::bail!("row {}: position is not finite", i / d);
    }
    Ok(Frames {
        source: path.to_path_buf(),
        position_dims: d,
        positions,
        feature_dims: m,
        features,
        feature_names,
        labels,
        images,
    })
}

/// How to run the extraction.
#[derive(Debug, Clone)]
pub struct ExtractOptions {
    /// GoogLeNet weights (safetensors with torchvision's keys).
    pub weights: PathBuf,
    /// Images per forward pass.
    pub batch: usize,
    /// Skip images that cannot be read or decoded (counted in the summary) instead of stopping.
    pub skip_bad: bool,
}

/// GoogLeNet as extraction runs it: the fast path, or the plain candle reference it is tested against.
#[derive(Debug)]
pub enum Network {
    /// `topomap_model::fast`: NHWC, merged and packed gemms; the default.
    Fast(Box<FastGoogLeNet>),
    /// `topomap_model::googlenet`, BatchNorm evaluated as PyTorch does (`--reference-cnn`).
    Reference(Box<GoogLeNet>),
}

impl Network {
    /// The `n` × 1024 features of `n` normalized 3 × 224 × 224 images laid out one after another.
    pub fn features_nchw(&self, pixels: &[f32], n: usize) -> Result<Vec<f32>> {
        Ok(match self {
            Self::Fast(net) => net.features_nchw(pixels, (n, 224, 224))?,
            Self::Reference(net) => {
                let x = Tensor::from_slice(pixels, (n, 3, 224, 224), &Device::Cpu)?;
                net.features(&x)?.flatten_all()?.to_vec1::<f32>()?
            }
        })
    }

    /// The N×1024 features of an N×3×224×224 normalized batch.
    pub fn features(&self, x: &Tensor) -> Result<Tensor, topomap_model::Error> {
        match self {
            Self::Fast(net) => net.features(x),
            Self::Reference(net) => net.features(x),
        }
    }
}

/// Loads GoogLeNet's fast path from `weights`; a bad file is bad input.
pub fn load_network(weights: &Path) -> Result<Network> {
    load_network_with(weights, false)
}

/// Loads GoogLeNet from `weights`, the plain candle reference if `reference`; a bad file is bad input.
pub fn load_network_with(weights: &Path, reference: bool) -> Result<Network> {
    Ok(if reference {
        Network::Reference(Box::new(
            GoogLeNet::load(weights, &Device::Cpu).map_err(bad)?,
        ))
    } else {
        Network::Fast(Box::new(FastGoogLeNet::load(weights).map_err(bad)?))
    })
}

/// GoogLeNet features of every image of `dataset`, with its positions and labels.
///
/// The next batch is decoded and preprocessed while the network runs on this one: both are tasks
/// of the same thread pool, so whichever core is free takes the next piece of either, and no core
/// idles while the other still has images to decode or to run. Memory stays bounded by two
/// batches of images whatever the dataset's size (plus the features themselves, 4 KiB per image).
pub fn extract(net: &Network, dataset: &Dataset, opts: &ExtractOptions) -> Result<Frames> {
    use rayon::prelude::*;
    let batch = opts.batch.max(1);
    let bar = progress::bar(dataset.images.len() as u64, "extracting");
    let mut features = Vec::with_capacity(dataset.images.len() * FEATURE_DIM);
    let mut kept = Vec::with_capacity(dataset.images.len());
    let mut skipped = Vec::new();
    let chunks: Vec<&[PathBuf]> = dataset.images.chunks(batch).collect();
    // A batch's pixels, decoded straight into their slots of the network's input, and what
    // went wrong with each image.
    type Decoded = (Vec<f32>, Vec<Result<(), preprocess::Error>>);
    let decode = |c: usize| -> Decoded {
        let Some(chunk) = chunks.get(c) else {
            return (Vec::new(), Vec::new());
        };
        let mut pixels = vec![0f32; chunk.len() * TENSOR_LEN];
        let results = pixels
            .par_chunks_mut(TENSOR_LEN)
            .zip(chunk.par_iter())
            .map(|(out, path)| {
                preprocess::load_rgb(path).map(|img| preprocess::preprocess_into(&img, out))
            })
            .collect();
        (pixels, results)
    };
    let mut next = decode(0);
    for c in 0..chunks.len() {
        let (mut pixels, results) = std::mem::take(&mut next);
        let count = results.len() as u64;
        let mut rows = Vec::with_capacity(results.len());
        for (i, result) in results.into_iter().enumerate() {
            match result {
                Ok(()) => {
                    // Close the gaps left by skipped images.
                    let to = rows.len() * TENSOR_LEN;
                    if to != i * TENSOR_LEN {
                        pixels.copy_within(i * TENSOR_LEN..(i + 1) * TENSOR_LEN, to);
                    }
                    rows.push(c * batch + i);
                }
                Err(e) if opts.skip_bad => skipped.push(format!("{e:#}")),
                Err(e) => return Err(bad(e)),
            }
        }
        pixels.truncate(rows.len() * TENSOR_LEN);
        let run = || -> Result<Vec<f32>> {
            if rows.is_empty() {
                return Ok(Vec::new());
            }
            net.features_nchw(&pixels, rows.len())
        };
        let (f, decoded) = rayon::join(run, || decode(c + 1));
        features.extend_from_slice(&f?);
        kept.extend(rows);
        next = decoded;
        bar.inc(count);
    }
    bar.finish_and_clear();
    if !skipped.is_empty() {
        status!(
            "skipped {} unreadable images, the first: {}",
            skipped.len(),
            skipped[0]
        );
    }
    if kept.is_empty() {
        return Err(bad_input!(
            "{}: no image could be read",
            dataset.source.display()
        ));
    }
    let d = dataset.position_dims;
    Ok(Frames {
        source: dataset.source.clone(),
        position_dims: d,
        positions: kept
            .iter()
            .flat_map(|&k| dataset.positions[k * d..(k + 1) * d].iter().copied())
            .collect(),
        feature_dims: FEATURE_DIM,
        features,
        feature_names: Vec::new(),
        labels: dataset
            .labels
            .iter()
            .map(|(name, col)| (name.clone(), kept.iter().map(|&k| col[k].clone()).collect()))
            .collect(),
        images: kept
            .iter()
            .map(|&k| image_name(&dataset.images[k]))
            .collect(),
    })
}

/// The name an image is known by in outputs: its file name.
fn image_name(path: &Path) -> String {
    path.file_name().map_or_else(
        || path.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use topomap_model::random_weights::{input_batch, write_googlenet_weights};

    /// The default network is the fast path, `--reference-cnn` the reference, and both give the same features
    /// (per row, max |fast − reference| / max |reference| under 1e-4, the model crate's parity norm).
    #[test]
    fn the_fast_path_is_the_default_and_agrees_with_the_reference() {
        let dir = tempfile::tempdir().unwrap();
        let weights = dir.path().join("w.safetensors");
        write_googlenet_weights(&weights, 3).unwrap();
        let fast = load_network(&weights).unwrap();
        let reference = load_network_with(&weights, true).unwrap();
        assert!(matches!(fast, Network::Fast(_)));
        assert!(matches!(reference, Network::Reference(_)));
        let x = input_batch(3, 2, &Device::Cpu).unwrap();
        let (a, b) = (fast.features(&x).unwrap(), reference.features(&x).unwrap());
        let (a, b) = (a.to_vec2::<f32>().unwrap(), b.to_vec2::<f32>().unwrap());
        for (ra, rb) in a.iter().zip(&b) {
            let scale = rb.iter().fold(0f32, |m, v| m.max(v.abs()));
            let err = ra
                .iter()
                .zip(rb)
                .fold(0f32, |m, (x, y)| m.max((x - y).abs()))
                / scale;
            assert!(err < 1e-4, "{err}");
        }
    }
}
