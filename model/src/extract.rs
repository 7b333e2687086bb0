//! The extraction pipeline: image files → decode → torchvision's eval preprocessing → GoogLeNet's 1024-d
//! pooled features, as `topomap extract` runs it, behind one type, [`Extractor`].
//!
//! An [`Extractor`] runs the fast path ([`FastGoogLeNet`]) unless built as the plain candle reference
//! ([`GoogLeNet`], the readable network the fast path is tested against); both give the same features within
//! float rounding. [`Extractor::extract_files`] gives each thread a share of a batch (`batch / threads`
//! images, rounded up) to decode, preprocess and run on its own, so decoding is never a serial step a core
//! waits on and the threads meet only at the end.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use image::RgbImage;
use rayon::prelude::*;

use crate::googlenet::{FEATURE_DIM, INPUT_SIZE};
use crate::preprocess::TENSOR_LEN;
use crate::{preprocess, random_weights, Error, FastGoogLeNet, GoogLeNet, Precision};

/// Where an extractor's weights came from: what made its features.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum WeightsSource {
    /// A safetensors file, with the SHA-256 of its bytes (lower-case hex) as it was read.
    File {
        /// The file.
        path: PathBuf,
        /// Its SHA-256.
        sha256: String,
    },
    /// [`random_weights`] for this seed.
    Random(u64),
}

impl WeightsSource {
    /// The weights file at `path`, hashed.
    pub fn of_file(path: &Path) -> Result<Self, Error> {
        use sha2::Digest;
        use std::io::Read;
        let failed = |e: std::io::Error| Error::ReadWeights {
            path: path.to_owned(),
            source: e.into(),
        };
        let mut file = std::fs::File::open(path).map_err(failed)?;
        let mut hasher = sha2::Sha256::new();
        let mut buf = vec![0u8; 1 << 20];
        loop {
            let n = file.read(&mut buf).map_err(failed)?;
            if n == 0 {
                break;
            }
            hasher.update(&buf[..n]);
        }
        let sha256 = hasher
            .finalize()
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
        Ok(Self::File {
            path: path.to_owned(),
            sha256,
        })
    }
}

impl std::fmt::Display for WeightsSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::File { path, .. } => write!(f, "{}", path.display()),
            Self::Random(seed) => write!(f, "random seed {seed}"),
        }
    }
}

/// GoogLeNet as a feature extractor: the fast path, or the plain candle reference.
#[derive(Debug)]
pub struct Extractor {
    net: Network,
    source: WeightsSource,
}

#[derive(Debug)]
enum Network {
    Fast(Box<FastGoogLeNet>),
    Reference(Box<GoogLeNet>),
}

/// How [`Extractor::extract_files`] runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ExtractOptions {
    /// Images per batch: each thread decodes and runs `batch / threads` of them (rounded up) at a time.
    pub batch: usize,
    /// Skip images that cannot be read or decoded (reported in [`Extracted::skipped`]) instead of stopping.
    pub skip_bad: bool,
}

impl Default for ExtractOptions {
    fn default() -> Self {
        Self {
            batch: 8,
            skip_bad: false,
        }
    }
}

/// The features of the images that could be read.
#[derive(Debug, Clone, PartialEq)]
pub struct Extracted {
    /// `rows.len()` × [`FEATURE_DIM`] features, row-major, in input order.
    pub features: Vec<f32>,
    /// The input index of each row.
    pub rows: Vec<usize>,
    /// Why each skipped image could not be read (with `skip_bad`), in input order.
    pub skipped: Vec<String>,
}

impl Extractor {
    /// The fast path with the weights of a safetensors file in torchvision's `state_dict` layout.
    pub fn load(weights: impl AsRef<Path>) -> Result<Self, Error> {
        Self::load_in(weights, Precision::F32)
    }

    /// [`Extractor::load`] with the convolutions' weights stored in `precision` (see [`Precision`]).
    pub fn load_in(weights: impl AsRef<Path>, precision: Precision) -> Result<Self, Error> {
        let path = weights.as_ref();
        Ok(Self {
            net: Network::Fast(Box::new(FastGoogLeNet::load_in(path, precision)?)),
            source: WeightsSource::of_file(path)?,
        })
    }

    /// The plain candle reference network with the weights of `weights` (several times slower).
    pub fn load_reference(weights: impl AsRef<Path>) -> Result<Self, Error> {
        let path = weights.as_ref();
        Ok(Self {
            net: Network::Reference(Box::new(GoogLeNet::load(path, &Device::Cpu)?)),
            source: WeightsSource::of_file(path)?,
        })
    }

    /// The fast path with deterministic random weights for `seed` ([`random_weights`]): the features still
    /// separate what images show, the object names are meaningless.
    pub fn random(seed: u64) -> Result<Self, Error> {
        Self::random_in(seed, Precision::F32)
    }

    /// [`Extractor::random`] with the weights stored in `precision`.
    pub fn random_in(seed: u64, precision: Precision) -> Result<Self, Error> {
        let tensors = random_weights::googlenet_weights(seed)?
            .into_iter()
            .collect();
        let vb = VarBuilder::from_tensors(tensors, DType::F32, &Device::Cpu);
        Ok(Self {
            net: Network::Fast(Box::new(FastGoogLeNet::new_in(vb, precision)?)),
            source: WeightsSource::Random(seed),
        })
    }

    /// Where the weights came from.
    pub fn weights(&self) -> &WeightsSource {
        &self.source
    }

    /// Whether this is the plain candle reference network.
    pub fn is_reference(&self) -> bool {
        matches!(self.net, Network::Reference(_))
    }

    /// The format the network's convolution weights are stored in (the reference network's: f32).
    pub fn precision(&self) -> Precision {
        match &self.net {
            Network::Fast(net) => net.precision(),
            Network::Reference(_) => Precision::F32,
        }
    }

    /// The feature dimension: 1024.
    pub fn dim(&self) -> usize {
        FEATURE_DIM
    }

    /// The features of images of any size, one row of [`FEATURE_DIM`] per image.
    pub fn features_of_images(&self, images: &[RgbImage]) -> Result<Vec<f32>, Error> {
        let mut pixels = vec![0f32; images.len() * TENSOR_LEN];
        for (img, out) in images.iter().zip(pixels.chunks_mut(TENSOR_LEN)) {
            preprocess::preprocess_into(img, out);
        }
        self.features_nchw(&pixels, images.len(), rayon::current_num_threads())
    }

    /// The features of one image of any size.
    pub fn features_of_image(&self, image: &RgbImage) -> Result<Vec<f32>, Error> {
        self.features_of_images(std::slice::from_ref(image))
    }

    /// [`Extractor::features_of_image`] on the calling thread alone, as each thread of
    /// [`Extractor::extract_files`] runs its share. The fast path's features do not depend on the batch or the
    /// thread count: the same bits either way.
    pub fn features_of_image_alone(&self, image: &RgbImage) -> Result<Vec<f32>, Error> {
        let mut pixels = vec![0f32; TENSOR_LEN];
        preprocess::preprocess_into(image, &mut pixels);
        self.features_nchw(&pixels, 1, 1)
    }

    /// ImageNet logits (1000 per row) of feature rows, through GoogLeNet's fc layer.
    pub fn logits_of_features(&self, features: &[f32]) -> Result<Vec<f32>, Error> {
        let n = features.len() / FEATURE_DIM;
        let x = Tensor::from_slice(features, (n, FEATURE_DIM), &Device::Cpu)?;
        let logits = match &self.net {
            Network::Fast(net) => net.classify_features(&x)?,
            Network::Reference(net) => net.classify_features(&x)?,
        };
        Ok(logits.flatten_all()?.to_vec1::<f32>()?)
    }

    /// The N × 1024 features of an N × 3 × 224 × 224 normalized batch.
    pub fn features(&self, x: &Tensor) -> Result<Tensor, Error> {
        match &self.net {
            Network::Fast(net) => net.features(x),
            Network::Reference(net) => net.features(x),
        }
    }

    /// The features of `n` normalized 3 × 224 × 224 images laid out one after another, on at most `threads`
    /// threads (the reference network uses candle's).
    pub fn features_nchw(
        &self,
        pixels: &[f32],
        n: usize,
        threads: usize,
    ) -> Result<Vec<f32>, Error> {
        match &self.net {
            Network::Fast(net) => {
                net.features_nchw_on(pixels, (n, INPUT_SIZE, INPUT_SIZE), threads)
            }
            Network::Reference(net) => {
                let x = Tensor::from_slice(pixels, (n, 3, INPUT_SIZE, INPUT_SIZE), &Device::Cpu)?;
                Ok(net.features(&x)?.flatten_all()?.to_vec1::<f32>()?)
            }
        }
    }

    /// The features of every image file of `paths`, in order.
    ///
    /// Each thread takes a share of a batch, decodes and preprocesses it, and runs the network on it alone,
    /// then takes the next share. The first unreadable image in input order is the one reported, whatever
    /// the threads' timing: shares after a failed one are abandoned, those before it still run. Memory stays
    /// bounded by one share of pixels per thread whatever the number of images (plus the features, 4 KiB
    /// per image). `progress` is told how many images each finished share held.
    pub fn extract_files(
        &self,
        paths: &[PathBuf],
        opts: &ExtractOptions,
        progress: &(dyn Fn(usize) + Sync),
    ) -> Result<Extracted, Error> {
        let threads = rayon::current_num_threads().max(1);
        let share = opts.batch.max(1).div_ceil(threads);
        let first_failure = AtomicUsize::new(usize::MAX);
        // Each share writes the features of the images it read to the start of its own slot.
        let mut features = vec![0f32; paths.len() * FEATURE_DIM];
        let shares: Vec<Option<Result<Share, Error>>> = paths
            .par_chunks(share)
            .zip(features.par_chunks_mut(share * FEATURE_DIM))
            .enumerate()
            .map_init(Vec::new, |pixels, (s, (paths, out))| {
                if s > first_failure.load(Ordering::Relaxed) {
                    return None;
                }
                let done = self.run_share(paths, s * share, opts.skip_bad, pixels, out);
                if done.is_err() {
                    first_failure.fetch_min(s, Ordering::Relaxed);
                }
                progress(paths.len());
                Some(done)
            })
            .collect();
        let mut rows = Vec::with_capacity(paths.len());
        let mut skipped = Vec::new();
        // Every share up to the first failure ran, so the first `None` comes after an error.
        for (s, done) in shares.into_iter().map_while(|s| s).enumerate() {
            let done = done?;
            // Close the gaps that skipped images left.
            let (from, to) = (s * share * FEATURE_DIM, rows.len() * FEATURE_DIM);
            features.copy_within(from..from + done.rows.len() * FEATURE_DIM, to);
            rows.extend(done.rows);
            skipped.extend(done.skipped);
        }
        features.truncate(rows.len() * FEATURE_DIM);
        Ok(Extracted {
            features,
            rows,
            skipped,
        })
    }

    /// Decodes the images `paths` (inputs from `first` on) into `pixels` and runs the network on them on this
    /// thread, writing their features to the start of `out`; an unreadable image is skipped or fails the share.
    fn run_share(
        &self,
        paths: &[PathBuf],
        first: usize,
        skip_bad: bool,
        pixels: &mut Vec<f32>,
        out: &mut [f32],
    ) -> Result<Share, Error> {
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
                Err(e) if skip_bad => skipped.push(with_causes(&e)),
                Err(e) => return Err(e.into()),
            }
        }
        if !rows.is_empty() {
            let features = self.features_nchw(&pixels[..rows.len() * TENSOR_LEN], rows.len(), 1)?;
            out[..features.len()].copy_from_slice(&features);
        }
        Ok(Share { rows, skipped })
    }
}

/// `err` and its causes, as `cause: cause of cause: …`.
fn with_causes(err: &dyn std::error::Error) -> String {
    let mut text = err.to_string();
    let mut source = err.source();
    while let Some(e) = source {
        text.push_str(&format!(": {e}"));
        source = e.source();
    }
    text
}

/// What one thread made of its share of a batch.
struct Share {
    /// Input indices of the images that were read, in order; their features begin the share's slot.
    rows: Vec<usize>,
    /// Why each skipped image could not be read.
    skipped: Vec<String>,
}
