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
    /// Images per batch: each thread decodes and runs `batch / threads` of them (rounded up) at a time.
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
    /// The `n` × 1024 features of `n` normalized 3 × 224 × 224 images laid out one after another,
    /// computed on the calling thread alone by the fast path (the reference uses candle's threads).
    pub fn features_nchw_alone(&self, pixels: &[f32], n: usize) -> Result<Vec<f32>> {
        Ok(match self {
            Self::Fast(net) => net.features_nchw_on(pixels, (n, 224, 224), 1)?,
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
/// Each thread takes a share of a batch (`batch / threads` images, rounded up), decodes and
/// preprocesses it, and runs the network on it alone, then takes the next share: decoding is
/// never a serial step that a core waits on, and the cores only meet at the end. The first
/// unreadable image in dataset order is the one reported, whatever the threads' timing: shares
/// after a failed one are abandoned, those before it still run. Memory stays bounded by one
/// share of pixels per thread whatever the dataset's size (plus the features, 4 KiB per image).
pub fn extract(net: &Network, dataset: &Dataset, opts: &ExtractOptions) -> Result<Frames> {
    use rayon::prelude::*;
    use std::sync::atomic::{AtomicUsize, Ordering};
    let threads = rayon::current_num_threads().max(1);
    let share = opts.batch.max(1).div_ceil(threads);
    let bar = progress::bar(dataset.images.len() as u64, "extracting");
    let first_failure = AtomicUsize::new(usize::MAX);
    // Each share writes the features of the images it read to the start of its own slot.
    let mut features = vec![0f32; dataset.images.len() * FEATURE_DIM];
    let shares: Vec<Option<Result<Share>>> = dataset
        .images
        .par_chunks(share)
        .zip(features.par_chunks_mut(share * FEATURE_DIM))
        .enumerate()
        .map_init(Vec::new, |pixels, (s, (paths, out))| {
            if s > first_failure.load(Ordering::Relaxed) {
                return None;
            }
            let done = run_share(net, paths, s * share, opts.skip_bad, pixels, out);
            if done.is_err() {
                first_failure.fetch_min(s, Ordering::Relaxed);
            }
            bar.inc(paths.len() as u64);
            Some(done)
        })
        .collect();
    let mut kept = Vec::with_capacity(dataset.images.len());
    let mut skipped = Vec::new();
    // Every share up to the first failure ran, so the first `None` comes after an error.
    for (s, done) in shares.into_iter().map_while(|s| s).enumerate() {
        let done = done?;
        // Close the gaps that skipped images left.
        let (from, to) = (s * share * FEATURE_DIM, kept.len() * FEATURE_DIM);
        features.copy_within(from..from + done.rows.len() * FEATURE_DIM, to);
        kept.extend(done.rows);
        skipped.extend(done.skipped);
    }
    features.truncate(kept.len() * FEATURE_DIM);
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

/// What one thread made of its share of a batch.
struct Share {
    /// Dataset rows of the images that were read, in order; their features begin the share's
    /// slot of the output.
    rows: Vec<usize>,
    /// Why each skipped image could not be read.
    skipped: Vec<String>,
}

/// Decodes the images `paths` (dataset rows from `first` on) into `pixels` and runs the network
/// on them on this thread, writing their features to the start of `out`; an unreadable image is
/// skipped or fails the share.
fn run_share(
    net: &Network,
    paths: &[PathBuf],
    first: usize,
    skip_bad: bool,
    pixels: &mut Vec<f32>,
    out: &mut [f32],
) -> Result<Share> {
    pixels.resize(paths.len() * TENSOR_LEN, 0.0);
    let mut rows = Vec::with_capacity(paths.len());
    let mut skipped = Vec::new();
    for (i, path) in paths.iter().enumerate() {
        match preprocess::load_rgb(path) {
            Ok(img) => {
                let slot = rows.len() * TENSOR_LEN;
                preprocess::preprocess_into(&img, &mut pixels[slot..slot + TENSOR_LEN]);
                rows.push(first + i);
            }
            Err(e) if skip_bad => skipped.push(format!("{e:#}")),
            Err(e) => return Err(bad(e)),
        }
    }
    if !rows.is_empty() {
        let features = net.features_nchw_alone(&pixels[..rows.len() * TENSOR_LEN], rows.len())?;
        out[..features.len()].copy_from_slice(&features);
    }
    Ok(Share { rows, skipped })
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

    /// On two threads with shares of one or a few images, the failure reported is the first
    /// unreadable image in dataset order, every time; skipping keeps dataset order, and each
    /// image's features do not depend on the share it ran in.
    #[test]
    fn parallel_shares_keep_dataset_order_and_report_the_first_failure() {
        let dir = tempfile::tempdir().unwrap();
        let weights = dir.path().join("w.safetensors");
        write_googlenet_weights(&weights, 3).unwrap();
        let net = load_network(&weights).unwrap();
        let names: Vec<String> = (0..10).map(|k| format!("img{k}.png")).collect();
        for (k, name) in names.iter().enumerate() {
            let path = dir.path().join(name);
            if k == 3 || k == 7 {
                std::fs::write(&path, "not an image").unwrap();
            } else {
                image::RgbImage::from_fn(48, 36, |x, y| {
                    image::Rgb([(x * k as u32) as u8, y as u8, 9])
                })
                .save(&path)
                .unwrap();
            }
        }
        let dataset = Dataset {
            source: dir.path().to_owned(),
            images: names.iter().map(|n| dir.path().join(n)).collect(),
            position_dims: 2,
            positions: (0..20).map(f64::from).collect(),
            labels: BTreeMap::from([("room".to_string(), names.clone())]),
        };
        let options = |batch, skip_bad| ExtractOptions {
            weights: weights.clone(),
            batch,
            skip_bad,
        };
        let pool = |threads| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
        };
        let (two, one) = (pool(2), pool(1));
        for batch in [1, 2, 8] {
            for _ in 0..3 {
                let err = two
                    .install(|| extract(&net, &dataset, &options(batch, false)))
                    .unwrap_err();
                assert!(
                    format!("{err:#}").contains("img3.png"),
                    "batch {batch}: {err:#}"
                );
            }
        }
        let kept = [0, 1, 2, 4, 5, 6, 8, 9];
        let parallel = two
            .install(|| extract(&net, &dataset, &options(1, true)))
            .unwrap();
        let serial = one
            .install(|| extract(&net, &dataset, &options(8, true)))
            .unwrap();
        for frames in [&parallel, &serial] {
            assert_eq!(frames.images, kept.map(|k| names[k].clone()));
            assert_eq!(frames.labels["room"], frames.images);
            let xs: Vec<f64> = frames.positions.chunks(2).map(|p| p[0]).collect();
            assert_eq!(xs, kept.map(|k| 2.0 * k as f64));
        }
        let scale = serial.features.iter().fold(0f32, |m, v| m.max(v.abs()));
        for (a, b) in parallel.features.iter().zip(&serial.features) {
            assert!((a - b).abs() <= 1e-5 * scale, "{a} vs {b}");
        }
    }
}
