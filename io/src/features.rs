//! Extracted feature files, and the extraction of a dataset into frames: a backbone's pooled features of every
//! image (GoogLeNet's 1024-d, EfficientNet-Lite0's 1280-d), by `topomap_model`'s [`Extractor`](topomap_model::Extractor).
//!
//! A feature file is one safetensors file: `features` (f32, n × m) and `positions` (f64, n × d), with metadata
//! `format` = `topomap-features`, `version`, `images` (JSON list of image names), `labels` (JSON object of label
//! columns; frames of robot data and manifests with stamps also carry `t` and `yaw` there, as text),
//! `feature_names` (JSON list, empty for GoogLeNet features) and `provenance` (what made the features, see
//! [`crate::provenance`]; absent in files written before it was recorded).

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result};
use image::RgbImage;
use safetensors::{Dtype, SafeTensors};
pub use topomap_model::{ExtractOptions, Extractor, Precision};

use crate::atomic::write_bytes_atomic;
use crate::dataset::Dataset;
use crate::error::bad;
use crate::frames::Frames;
use crate::provenance::Provenance;
use crate::robot;
use crate::source::Source;
use crate::{bad_input, progress};
use topomap_weights::safetensors_io::{self, Entry};

const FORMAT: &str = "topomap-features";
/// The newest version this build reads (and writes, for unfinished extractions).
const VERSION: u32 = 2;
/// The version of a finished feature file, which has no `partial` key.
const VERSION_FINISHED: u32 = 1;

/// Where an unfinished extraction (`extract` stopped by Ctrl-C) stopped: the frames of the dataset's items
/// `0..reached` are in the file. Such a file has the metadata key `partial` and version 2, so that a version-1
/// reader refuses it, and only `extract --resume` reads it.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Partial {
    /// The dataset's path as given on the command line.
    pub input: String,
    /// Its number of items (images).
    pub items: usize,
    /// The items extracted (or passed over) so far.
    pub reached: usize,
}

/// Writes `frames` as a feature file, atomically.
pub fn save(frames: &Frames, path: &Path) -> Result<()> {
    save_partial(frames, None, path)
}

/// Writes `frames` as a feature file, atomically; as an unfinished extraction when `partial` is given.
pub fn save_partial(frames: &Frames, partial: Option<&Partial>, path: &Path) -> Result<()> {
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
    let version = if partial.is_some() {
        VERSION
    } else {
        VERSION_FINISHED
    };
    let mut metadata = BTreeMap::from([
        ("format".to_string(), FORMAT.to_string()),
        ("version".to_string(), version.to_string()),
        ("images".to_string(), serde_json::to_string(&frames.images)?),
        ("labels".to_string(), serde_json::to_string(&frames.labels)?),
        (
            "feature_names".to_string(),
            serde_json::to_string(&frames.feature_names)?,
        ),
    ]);
    if let Some(partial) = partial {
        metadata.insert("partial".into(), serde_json::to_string(partial)?);
    }
    if let Some(p) = &frames.provenance {
        metadata.insert("provenance".into(), p.to_json());
    }
    write_bytes_atomic(path, &safetensors_io::serialize(&tensors, &metadata))
}

/// Reads a feature file; every problem is bad input naming the file. An unfinished extraction is refused,
/// with the command that finishes it.
pub fn load(path: &Path) -> Result<Frames> {
    use crate::error::shell_quote;
    match load_partial(path)? {
        (frames, None) => Ok(frames),
        (_, Some(p)) => Err(bad_input!(
            "{}: an unfinished extraction ({} of {} images of {}); finish it with: topomap extract --input {} --resume {} --output {}",
            path.display(),
            p.reached,
            p.items,
            crate::error::quote(&p.input),
            shell_quote(&p.input),
            shell_quote(&path.display().to_string()),
            shell_quote(&path.display().to_string())
        )),
    }
}

/// Reads a feature file, finished or not, and where its extraction stopped if it did not finish.
pub fn load_partial(path: &Path) -> Result<(Frames, Option<Partial>)> {
    let bytes = crate::input::read_regular_file(path, "feature file")?;
    from_bytes_partial(path, &bytes).map_err(|e| bad_input!("{}: {e:#}", path.display()))
}

/// Parses the bytes of a finished feature file; `path` only becomes the frames' source.
pub fn from_bytes(path: &Path, bytes: &[u8]) -> Result<Frames> {
    match from_bytes_partial(path, bytes)? {
        (frames, None) => Ok(frames),
        (_, Some(_)) => anyhow::bail!("an unfinished extraction (metadata key `partial`)"),
    }
}

/// Parses the bytes of a feature file, finished or not.
pub fn from_bytes_partial(path: &Path, bytes: &[u8]) -> Result<(Frames, Option<Partial>)> {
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
    let provenance = meta
        .get("provenance")
        .map(|p| Provenance::from_json(p))
        .transpose()?;
    let partial: Option<Partial> = match meta.get("partial") {
        Some(p) => {
            let p: Partial = serde_json::from_str(p).context("metadata key `partial`")?;
            if p.reached > p.items {
                anyhow::bail!("metadata key `partial`: {} of {} items", p.reached, p.items);
            }
            Some(p)
        }
        None => None,
    };
    if n == 0 && partial.is_none() {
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
    if let Some(i) = positions
        .iter()
        .position(|&v| !topomap_mapper::is_supported_coordinate(v))
    {
        anyhow::bail!(
            "row {}: position {:e} is {}",
            i / d,
            positions[i],
            topomap_mapper::params::COORDINATE_RANGE
        );
    }
    let frames = Frames {
        source: path.to_path_buf(),
        position_dims: d,
        positions,
        feature_dims: m,
        features,
        feature_names,
        labels,
        images,
        provenance,
    };
    Ok((frames, partial))
}

/// GoogLeNet features of every image of `dataset`, with its positions and labels: a [`Source`] read whole,
/// with a progress bar; skipped images are counted in one status line. An unreadable image is bad input.
pub fn extract(net: &Extractor, dataset: &Dataset, opts: &ExtractOptions) -> Result<Frames> {
    collect_with_bar(Source::dataset(net, dataset.clone(), *opts))
}

/// GoogLeNet features of the frames of robot data at `path` (see [`crate::robot::open`]), with their
/// positions (the first `dims` of x, y, z), names, and stamps and yaws as the label-like columns `t` and
/// `yaw`. The frames are read and run through the network a chunk at a time, so that memory holds one chunk
/// of images besides the features. Frames left out are counted in one status line.
pub fn extract_robot(
    net: &Extractor,
    path: &Path,
    robot_opts: &robot::Options,
    opts: &ExtractOptions,
    dims: usize,
) -> Result<Frames> {
    collect_with_bar(Source::robot(net, path, robot_opts, *opts, dims)?)
}

fn collect_with_bar(source: Source<'_>) -> Result<Frames> {
    let bar = progress::bar(source.items() as u64, "extracting");
    let frames = source.collect(&|at| bar.set_position(at as u64))?;
    bar.finish_and_clear();
    Ok(frames)
}

/// The features of decoded images, a batch of `batch` at a time: the threads preprocess its images side by
/// side, then run the network on it together — the same computation [`Extractor::extract_files`] makes of
/// image files.
pub fn features_of_decoded(
    net: &Extractor,
    images: &[&RgbImage],
    batch: usize,
) -> Result<Vec<f32>, topomap_model::Error> {
    let len = topomap_model::preprocess::TENSOR_LEN;
    let (threads, batch) = (net.threads(), batch.max(1));
    let mut pixels = topomap_model::preprocess::batch_buffer(batch.min(images.len()))?;
    let mut features = Vec::with_capacity(images.len() * net.dim());
    for images in images.chunks(batch) {
        let pixels = &mut pixels[..images.len() * len];
        net.preprocess(images, pixels);
        features.extend(net.features_nchw(pixels, images.len(), threads)?);
    }
    Ok(features)
}

/// A robot reader's error as the command line reports it: bad input (exit code 2) unless the system failed.
pub fn robot_error(err: robot::RobotError) -> anyhow::Error {
    if matches!(err, robot::RobotError::Damaged { .. }) {
        return crate::bad_input!("{err}; --skip-bad reads the intact part");
    }
    if err.is_bad_input() {
        bad(err)
    } else {
        anyhow::Error::new(err)
    }
}

/// Bad input if `weights` is not a regular file (a FIFO, a device), or is a PyTorch checkpoint, with the command
/// that converts it.
pub fn refuse_checkpoint(weights: &Path) -> Result<()> {
    // A FIFO would block the open below, a device such as /dev/zero would be read until memory ran out.
    crate::input::check_regular_file(weights, "weights")?;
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
    Ok(())
}

/// Loads the network whose weights `weights` holds (GoogLeNet or EfficientNet-Lite0, told from the keys):
/// its plain candle reference if `reference` (f32 only), else its fast path with the convolution weights stored
/// in `precision`; a bad file is bad input.
pub fn load_extractor(weights: &Path, reference: bool, precision: Precision) -> Result<Extractor> {
    if reference && precision != Precision::F32 {
        return Err(bad_input!(
            "--precision {precision} runs on the fast path; the reference network (--reference-cnn) is f32 only"
        ));
    }
    refuse_checkpoint(weights)?;
    let net = if reference {
        Extractor::load_reference(weights)
    } else {
        Extractor::load_in(weights, precision)
    };
    net.map_err(bad)
}

/// The name an image is known by in outputs: its file name.
pub(crate) fn image_name(path: &Path) -> String {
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
        let fast = load_extractor(&weights, false, Precision::F32).unwrap();
        let reference = load_extractor(&weights, true, Precision::F32).unwrap();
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

    /// On two threads with batches of one or a few images, the failure reported is the first
    /// unreadable image in dataset order, every time; skipping keeps dataset order, and each
    /// image's features do not depend on the batch it ran in.
    #[test]
    fn batches_keep_dataset_order_and_report_the_first_failure() {
        let dir = tempfile::tempdir().unwrap();
        let weights = dir.path().join("w.safetensors");
        write_googlenet_weights(&weights, 3).unwrap();
        let net = load_extractor(&weights, false, Precision::F32).unwrap();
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
