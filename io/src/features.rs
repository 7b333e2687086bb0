//! Extracted feature files, and the extraction of a dataset into frames: GoogLeNet's 1024-d pooled features of
//! every image, by `topomap_model`'s [`Extractor`].
//!
//! A feature file is one safetensors file: `features` (f32, n × m) and `positions` (f64, n × d), with metadata
//! `format` = `topomap-features`, `version`, `images` (JSON list of image names), `labels` (JSON object of label
//! columns) and `feature_names` (JSON list, empty for GoogLeNet features).

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result};
use safetensors::{Dtype, SafeTensors};
pub use topomap_model::{ExtractOptions, Extractor};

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
    let bytes = crate::input::read_regular_file(path, "feature file")?;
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
    if n == 0 {
        anyhow::bail!("no frames in it (0 rows)");
    }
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

/// GoogLeNet features of every image of `dataset`, with its positions and labels: [`Extractor::extract_files`]
/// with a progress bar; skipped images are counted in one status line. An unreadable image is bad input.
pub fn extract(net: &Extractor, dataset: &Dataset, opts: &ExtractOptions) -> Result<Frames> {
    let bar = progress::bar(dataset.images.len() as u64, "extracting");
    let done = net
        .extract_files(&dataset.images, opts, &|n| bar.inc(n as u64))
        .map_err(bad)?;
    bar.finish_and_clear();
    if !done.skipped.is_empty() {
        status!(
            "skipped {} unreadable images, the first: {}",
            done.skipped.len(),
            done.skipped[0]
        );
    }
    if done.rows.is_empty() {
        return Err(bad_input!(
            "{}: no image could be read",
            dataset.source.display()
        ));
    }
    let d = dataset.position_dims;
    let kept = &done.rows;
    Ok(Frames {
        source: dataset.source.clone(),
        position_dims: d,
        positions: kept
            .iter()
            .flat_map(|&k| dataset.positions[k * d..(k + 1) * d].iter().copied())
            .collect(),
        feature_dims: net.dim(),
        features: done.features,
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

/// Loads GoogLeNet from `weights` (the plain candle reference if `reference`); a bad file is bad input, and a
/// PyTorch checkpoint is named as one, with the command that converts it.
pub fn load_extractor(weights: &Path, reference: bool) -> Result<Extractor> {
    let mut head = [0u8; 4];
    if let Ok(mut file) = std::fs::File::open(weights) {
        use std::io::Read;
        let n = file.read(&mut head).unwrap_or(0);
        if topomap_weights::pth::looks_like_pth(&head[..n]) {
            return Err(bad_input!(
                "{}: a PyTorch checkpoint, not safetensors weights; convert it first: topomap weights convert {} -o {}",
                weights.display(),
                weights.display(),
                weights.with_extension("safetensors").display()
            ));
        }
    }
    let net = if reference {
        Extractor::load_reference(weights)
    } else {
        Extractor::load(weights)
    };
    net.map_err(bad)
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
    use candle_core::Device;
    use topomap_model::random_weights::{input_batch, write_googlenet_weights};

    /// The default network is the fast path, `--reference-cnn` the reference, and both give the same features
    /// (per row, max |fast − reference| / max |reference| under 1e-4, the model crate's parity norm).
    #[test]
    fn the_fast_path_is_the_default_and_agrees_with_the_reference() {
        let dir = tempfile::tempdir().unwrap();
        let weights = dir.path().join("w.safetensors");
        write_googlenet_weights(&weights, 3).unwrap();
        let fast = load_extractor(&weights, false).unwrap();
        let reference = load_extractor(&weights, true).unwrap();
        assert!(!fast.is_reference());
        assert!(reference.is_reference());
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
        let net = load_extractor(&weights, false).unwrap();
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
        let options = |batch, skip_bad| ExtractOptions { batch, skip_bad };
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
