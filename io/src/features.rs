//! Extracted feature files, and the extraction of a dataset into frames: GoogLeNet's 1024-d pooled features of
//! every image, by `topomap_model`'s [`Extractor`].
//!
//! A feature file is one safetensors file: `features` (f32, n × m) and `positions` (f64, n × d), with metadata
//! `format` = `topomap-features`, `version`, `images` (JSON list of image names), `labels` (JSON object of label
//! columns; frames of robot data and manifests with stamps also carry `t` and `yaw` there, as text) and `feature_names` (JSON list, empty for GoogLeNet features).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use image::RgbImage;
use safetensors::{Dtype, SafeTensors};
pub use topomap_model::{ExtractOptions, Extractor};

use crate::atomic::write_bytes_atomic;
use crate::dataset::Dataset;
use crate::error::bad;
use crate::frames::Frames;
use crate::robot::{self, FrameImage};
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
    if !(2..=3).contains(&dims) {
        return Err(bad_input!("--dims must be 2 or 3, not {dims}"));
    }
    let mut stream = robot::open(path, robot_opts).map_err(robot_error)?;
    // Chunks of whole shares, as [`Extractor::extract_files`] cuts them, so that each image runs in the
    // same company, and so gives the same features, as it would from a manifest of the same images.
    let threads = rayon::current_num_threads().max(1);
    let share = opts.batch.max(1).div_ceil(threads);
    let chunk_len = share * threads;
    let mut frames = Frames {
        source: path.to_path_buf(),
        position_dims: dims,
        positions: Vec::new(),
        feature_dims: net.dim(),
        features: Vec::new(),
        feature_names: Vec::new(),
        labels: BTreeMap::from([
            ("t".to_string(), Vec::new()),
            ("yaw".to_string(), Vec::new()),
        ]),
        images: Vec::new(),
    };
    let bar = progress::bar(0, "extracting");
    let mut undecodable = 0u64;
    let mut chunk: Vec<robot::Frame> = Vec::with_capacity(chunk_len);
    loop {
        chunk.clear();
        for frame in stream.by_ref().take(chunk_len) {
            chunk.push(frame.map_err(robot_error)?);
        }
        if chunk.is_empty() {
            break;
        }
        bar.inc_length(chunk.len() as u64);
        let same_kind = |a: &robot::Frame, b: &robot::Frame| {
            matches!(
                (&a.image, &b.image),
                (FrameImage::Decoded(_), FrameImage::Decoded(_))
                    | (FrameImage::File(_), FrameImage::File(_))
            )
        };
        for run in chunk.chunk_by(same_kind) {
            let (features, kept): (Vec<f32>, Vec<usize>) = match &run[0].image {
                FrameImage::Decoded(_) => {
                    let images: Vec<&RgbImage> = run
                        .iter()
                        .map(|f| match &f.image {
                            FrameImage::Decoded(img) => img,
                            FrameImage::File(_) => unreachable!("runs are of one kind"),
                        })
                        .collect();
                    let features = features_of_decoded(net, &images, share).map_err(bad)?;
                    bar.inc(run.len() as u64);
                    (features, (0..run.len()).collect())
                }
                FrameImage::File(_) => {
                    let files: Vec<PathBuf> = run
                        .iter()
                        .map(|f| match &f.image {
                            FrameImage::File(file) => file.clone(),
                            FrameImage::Decoded(_) => unreachable!("runs are of one kind"),
                        })
                        .collect();
                    let done = net
                        .extract_files(&files, opts, &|n| bar.inc(n as u64))
                        .map_err(bad)?;
                    undecodable += done.skipped.len() as u64;
                    (done.features, done.rows)
                }
            };
            frames.features.extend_from_slice(&features);
            for k in kept {
                let f = &run[k];
                frames.positions.extend_from_slice(&f.position[..dims]);
                frames.images.push(f.name.clone());
                let labels = &mut frames.labels;
                labels
                    .get_mut("t")
                    .expect("registered")
                    .push(f.stamp.to_string());
                labels
                    .get_mut("yaw")
                    .expect("registered")
                    .push(f.yaw.to_string());
            }
        }
    }
    bar.finish_and_clear();
    let mut skipped = stream.skipped();
    skipped.bad += undecodable;
    if skipped.total() > 0 {
        status!(
            "{}: {}",
            path.display(),
            skipped.summary(robot_opts.max_pose_gap)
        );
    }
    if frames.is_empty() {
        return Err(bad_input!(
            "{}: no frame has a pose ({})",
            path.display(),
            skipped.summary(robot_opts.max_pose_gap)
        ));
    }
    Ok(frames)
}

/// The features of decoded images, one share of `share` images per thread at a time, each share run on its
/// thread alone: the same computation [`Extractor::extract_files`] makes of image files.
pub fn features_of_decoded(
    net: &Extractor,
    images: &[&RgbImage],
    share: usize,
) -> Result<Vec<f32>, topomap_model::Error> {
    use rayon::prelude::*;
    let len = 3 * topomap_model::INPUT_SIZE * topomap_model::INPUT_SIZE;
    let shares: Vec<Result<Vec<f32>, topomap_model::Error>> = images
        .par_chunks(share.max(1))
        .map_init(Vec::new, |pixels: &mut Vec<f32>, images| {
            pixels.resize(images.len() * len, 0.0);
            for (img, out) in images.iter().zip(pixels.chunks_mut(len)) {
                topomap_model::preprocess::preprocess_into(img, out);
            }
            net.features_nchw(pixels, images.len(), 1)
        })
        .collect();
    let mut features = Vec::with_capacity(images.len() * net.dim());
    for share in shares {
        features.extend(share?);
    }
    Ok(features)
}

/// A robot reader's error as the command line reports it: bad input (exit code 2) unless the system failed.
pub fn robot_error(err: robot::RobotError) -> anyhow::Error {
    if err.is_bad_input() {
        bad(err)
    } else {
        anyhow::Error::new(err)
    }
}

/// Loads GoogLeNet from `weights` (the plain candle reference if `reference`); a bad file is bad input.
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
