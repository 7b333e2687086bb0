//! The extraction pipeline: image files → decode → torchvision's eval preprocessing → a backbone's pooled
//! features (GoogLeNet's 1024-d, or EfficientNet-Lite0's 1280-d), as `topomap extract` runs it, behind one
//! type, [`Extractor`].
//!
//! For GoogLeNet an [`Extractor`] runs the fast path ([`FastGoogLeNet`]) unless built as the plain candle
//! reference ([`GoogLeNet`], the readable network the fast path is tested against); both give the same
//! features within float rounding. EfficientNet-Lite0 likewise runs its fast path ([`FastEfficientNetLite0`])
//! unless built as its candle reference ([`EfficientNetLite0`]). [`Extractor::extract_files`] decodes and
//! preprocesses the images of a batch side by side on every thread, then runs the network on the whole batch
//! with all of them, so that decoding is never a serial step a core waits on and the batch's images share
//! each layer's pass over the weights.

use std::borrow::Borrow;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use image::RgbImage;

use crate::preprocess::TENSOR_LEN;
use crate::INPUT_SIZE;
use crate::{
    preprocess, Backbone, EfficientNetLite0, Error, FastEfficientNetLite0, FastGoogLeNet,
    GoogLeNet, Precision,
};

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
    /// [`crate::random_weights`] for this seed.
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

/// A backbone as a feature extractor: GoogLeNet's or EfficientNet-Lite0's fast path, or its plain candle
/// reference.
///
/// It runs on as many threads as the caller's rayon pool has (by default rayon's global one, of all cores),
/// or as [`Extractor::with_threads`] gives it: decoding, preprocessing and the fast paths on a team of
/// threads of the fast path's own, the candle reference networks on the rayon pool. The features are the
/// same bits whatever the threads.
///
/// A clone shares the network's weights and the thread pool (neither changes once built): the same features
/// for a fraction of the memory, as a second owner needs them (a pipeline, say).
#[derive(Debug, Clone)]
pub struct Extractor {
    net: Arc<Network>,
    source: WeightsSource,
    pool: Option<Arc<rayon::ThreadPool>>,
}

#[derive(Debug)]
enum Network {
    Fast(Box<FastGoogLeNet>),
    Reference(Box<GoogLeNet>),
    EfficientNetLite0(Box<EfficientNetLite0>),
    FastEfficientNetLite0(Box<FastEfficientNetLite0>),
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
    /// `rows.len()` × [`Extractor::dim`] features, row-major, in input order.
    pub features: Vec<f32>,
    /// The input index of each row.
    pub rows: Vec<usize>,
    /// Why each skipped image could not be read (with `skip_bad`), in input order.
    pub skipped: Vec<String>,
}

impl Extractor {
    /// The network whose `state_dict` a safetensors file holds (told by [`Backbone::of_weights_file`]):
    /// GoogLeNet's fast path with torchvision's layout, EfficientNet-Lite0 with its checkpoint's.
    pub fn load(weights: impl AsRef<Path>) -> Result<Self, Error> {
        Self::load_in(weights, Precision::F32)
    }

    /// [`Extractor::load`] with the convolutions' weights stored in `precision` (see [`Precision`]; for
    /// EfficientNet-Lite0, its pointwise convolutions').
    pub fn load_in(weights: impl AsRef<Path>, precision: Precision) -> Result<Self, Error> {
        let path = weights.as_ref();
        let backbone = Backbone::of_weights_file(path)?;
        let net = match backbone {
            Backbone::GoogLeNet => {
                Network::Fast(Box::new(FastGoogLeNet::load_in(path, precision)?))
            }
            Backbone::EfficientNetLite0 => Network::FastEfficientNetLite0(Box::new(
                FastEfficientNetLite0::load_in(path, precision)?,
            )),
        };
        Ok(Self {
            net: Arc::new(net),
            source: WeightsSource::of_file(path)?,
            pool: None,
        })
    }

    /// [`Extractor::load_in`], refused unless the file holds `backbone`'s weights
    /// ([`Error::WrongBackbone`] names both).
    pub fn load_backbone(
        weights: impl AsRef<Path>,
        backbone: Backbone,
        precision: Precision,
    ) -> Result<Self, Error> {
        let path = weights.as_ref();
        let held = Backbone::of_weights_file(path)?;
        if held != backbone {
            return Err(Error::WrongBackbone {
                path: path.to_owned(),
                expected: backbone,
                found: held,
            });
        }
        Self::load_in(path, precision)
    }

    /// The plain candle reference network with the weights of `weights` (several times slower than the fast
    /// path).
    pub fn load_reference(weights: impl AsRef<Path>) -> Result<Self, Error> {
        let path = weights.as_ref();
        let net = match Backbone::of_weights_file(path)? {
            Backbone::GoogLeNet => {
                Network::Reference(Box::new(GoogLeNet::load(path, &Device::Cpu)?))
            }
            Backbone::EfficientNetLite0 => {
                Network::EfficientNetLite0(Box::new(EfficientNetLite0::load(path, &Device::Cpu)?))
            }
        };
        Ok(Self {
            net: Arc::new(net),
            source: WeightsSource::of_file(path)?,
            pool: None,
        })
    }

    /// The fast path with deterministic random weights for `seed` ([`random_weights`](crate::random_weights)): the features still
    /// separate what images show, the object names are meaningless.
    pub fn random(seed: u64) -> Result<Self, Error> {
        Self::random_in(seed, Precision::F32)
    }

    /// [`Extractor::random`] with the weights stored in `precision`.
    pub fn random_in(seed: u64, precision: Precision) -> Result<Self, Error> {
        Self::random_backbone(Backbone::GoogLeNet, seed, precision)
    }

    /// `backbone` with its deterministic random weights for `seed` ([`Backbone::random_weights`]), stored in
    /// `precision`.
    pub fn random_backbone(
        backbone: Backbone,
        seed: u64,
        precision: Precision,
    ) -> Result<Self, Error> {
        let tensors = backbone.random_weights(seed)?.into_iter().collect();
        let vb = VarBuilder::from_tensors(tensors, DType::F32, &Device::Cpu);
        let net = match backbone {
            Backbone::GoogLeNet => Network::Fast(Box::new(FastGoogLeNet::new_in(vb, precision)?)),
            Backbone::EfficientNetLite0 => Network::FastEfficientNetLite0(Box::new(
                FastEfficientNetLite0::new_in(vb, precision)?,
            )),
        };
        Ok(Self {
            net: Arc::new(net),
            source: WeightsSource::Random(seed),
            pool: None,
        })
    }

    /// This extractor on `threads` threads of its own instead of the caller's pool's: a team of that many for
    /// decoding, preprocessing and the fast paths' steps, and a rayon pool of that many where the candle
    /// reference networks run their matrix products (their element-wise steps run on candle's own process-wide
    /// pool, which candle sizes once from `CANDLE_NUM_THREADS` or `RAYON_NUM_THREADS`, else the cores).
    pub fn with_threads(self, threads: usize) -> Result<Self, Error> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .thread_name(|i| format!("topomap-extract-{i}"))
            .build()
            .map_err(|e| Error::Threads {
                threads,
                message: e.to_string(),
            })?;
        Ok(Self {
            pool: Some(Arc::new(pool)),
            ..self
        })
    }

    /// The threads the extractor runs on: its own pool's, else the caller's rayon pool's.
    pub fn threads(&self) -> usize {
        match &self.pool {
            Some(pool) => pool.current_num_threads(),
            None => rayon::current_num_threads(),
        }
        .max(1)
    }

    /// Runs `work` on the extractor's threads: its own pool, if it has one, else the caller's.
    pub fn install<R: Send>(&self, work: impl FnOnce() -> R + Send) -> R {
        match &self.pool {
            Some(pool) => pool.install(work),
            None => work(),
        }
    }

    /// Where the weights came from.
    pub fn weights(&self) -> &WeightsSource {
        &self.source
    }

    /// The network that extracts the features.
    pub fn backbone(&self) -> Backbone {
        match *self.net {
            Network::Fast(_) | Network::Reference(_) => Backbone::GoogLeNet,
            Network::EfficientNetLite0(_) | Network::FastEfficientNetLite0(_) => {
                Backbone::EfficientNetLite0
            }
        }
    }

    /// Whether this is a plain candle reference network.
    pub fn is_reference(&self) -> bool {
        matches!(
            *self.net,
            Network::Reference(_) | Network::EfficientNetLite0(_)
        )
    }

    /// The format the network's convolution weights are stored in (the candle networks': f32).
    pub fn precision(&self) -> Precision {
        match &*self.net {
            Network::Fast(net) => net.precision(),
            Network::FastEfficientNetLite0(net) => net.precision(),
            Network::Reference(_) | Network::EfficientNetLite0(_) => Precision::F32,
        }
    }

    /// The feature dimension: 1024 for GoogLeNet, 1280 for EfficientNet-Lite0.
    pub fn dim(&self) -> usize {
        self.backbone().feature_dim()
    }

    /// The features of images of any size, one row of [`Extractor::dim`] per image.
    pub fn features_of_images(&self, images: &[RgbImage]) -> Result<Vec<f32>, Error> {
        let mut pixels = preprocess::batch_buffer(images.len())?;
        self.preprocess(images, &mut pixels);
        self.features_nchw(&pixels, images.len(), self.threads())
    }

    /// Preprocesses `images` into `pixels` ([`TENSOR_LEN`] floats each, in order) on the extractor's threads,
    /// each taking the next image as it finishes one.
    pub fn preprocess<I: Borrow<RgbImage> + Sync>(&self, images: &[I], pixels: &mut [f32]) {
        self.each_slot(images, pixels, |img, out| {
            preprocess::preprocess_into(img.borrow(), out)
        });
    }

    /// `f(item, slot)` for each of `items` and its slot of [`TENSOR_LEN`] floats of `pixels`, on the
    /// extractor's threads (the fast paths' team: a rayon pool's idle workers would take the cores from the
    /// network's next step), each taking the next item as it finishes one; the results in the items' order.
    fn each_slot<T: Sync, R: Send>(
        &self,
        items: &[T],
        pixels: &mut [f32],
        f: impl Fn(&T, &mut [f32]) -> R + Sync,
    ) -> Vec<R> {
        let slots: Vec<Mutex<&mut [f32]>> = pixels.chunks_mut(TENSOR_LEN).map(Mutex::new).collect();
        let results: Vec<Mutex<Option<R>>> = items.iter().map(|_| Mutex::new(None)).collect();
        crate::fast::run_parts(self.threads(), items.len(), |i| {
            let mut slot = slots[i].lock().expect("no panics while held");
            let result = f(&items[i], &mut slot);
            *results[i].lock().expect("no panics while held") = Some(result);
        });
        results
            .into_iter()
            .map(|r| {
                r.into_inner()
                    .expect("no panics while held")
                    .expect("every part ran")
            })
            .collect()
    }

    /// The features of one image of any size.
    pub fn features_of_image(&self, image: &RgbImage) -> Result<Vec<f32>, Error> {
        self.features_of_images(std::slice::from_ref(image))
    }

    /// [`Extractor::features_of_image`] on the calling thread alone. The fast path's features do not depend
    /// on the batch or the thread count: the same bits as [`Extractor::extract_files`] makes of the image.
    pub fn features_of_image_alone(&self, image: &RgbImage) -> Result<Vec<f32>, Error> {
        let mut pixels = vec![0f32; TENSOR_LEN];
        preprocess::preprocess_into(image, &mut pixels);
        self.features_nchw(&pixels, 1, 1)
    }

    /// ImageNet logits (1000 per row) of feature rows, through the network's last, fully connected layer.
    pub fn logits_of_features(&self, features: &[f32]) -> Result<Vec<f32>, Error> {
        let dim = self.dim();
        let x = Tensor::from_slice(features, (features.len() / dim, dim), &Device::Cpu)?;
        let logits = match &*self.net {
            Network::Fast(net) => net.classify_features(&x)?,
            Network::Reference(net) => net.classify_features(&x)?,
            Network::EfficientNetLite0(net) => net.classify_features(&x)?,
            Network::FastEfficientNetLite0(net) => net.classify_features(&x)?,
        };
        Ok(logits.flatten_all()?.to_vec1::<f32>()?)
    }

    /// The N × [`Extractor::dim`] features of an N × 3 × 224 × 224 normalized batch.
    pub fn features(&self, x: &Tensor) -> Result<Tensor, Error> {
        self.install(|| match &*self.net {
            Network::Fast(net) => net.features(x),
            Network::Reference(net) => net.features(x),
            Network::EfficientNetLite0(net) => net.features(x),
            Network::FastEfficientNetLite0(net) => net.features(x),
        })
    }

    /// The features of `n` normalized 3 × 224 × 224 images laid out one after another, on at most `threads`
    /// of the extractor's threads (the candle networks use all of them).
    pub fn features_nchw(
        &self,
        pixels: &[f32],
        n: usize,
        threads: usize,
    ) -> Result<Vec<f32>, Error> {
        // The fast paths run on their own team of threads, started from this one: from inside a rayon pool,
        // the pool's idle workers would look for work on the cores the team runs on.
        match &*self.net {
            Network::Fast(net) => {
                net.features_nchw_on(pixels, (n, INPUT_SIZE, INPUT_SIZE), threads)
            }
            Network::FastEfficientNetLite0(net) => {
                net.features_nchw_on(pixels, (n, INPUT_SIZE, INPUT_SIZE), threads)
            }
            Network::Reference(_) | Network::EfficientNetLite0(_) => {
                let x = Tensor::from_slice(pixels, (n, 3, INPUT_SIZE, INPUT_SIZE), &Device::Cpu)?;
                Ok(self.features(&x)?.flatten_all()?.to_vec1::<f32>()?)
            }
        }
    }

    /// The features of every image file of `paths`, in order.
    ///
    /// A batch of `opts.batch` images at a time: the threads decode and preprocess its images side by side,
    /// then run the network on the whole batch together. The first unreadable image in input order is the one
    /// reported (the batches before it have run). Memory stays bounded by one batch of pixels whatever the
    /// number of images (plus the features, 4 KiB per image). `progress` is told how many images each
    /// finished batch held.
    pub fn extract_files(
        &self,
        paths: &[PathBuf],
        opts: &ExtractOptions,
        progress: &(dyn Fn(usize) + Sync),
    ) -> Result<Extracted, Error> {
        let threads = self.threads();
        let batch = opts.batch.max(1);
        let mut pixels = preprocess::batch_buffer(batch.min(paths.len()))?;
        let mut features = Vec::with_capacity(paths.len() * self.dim());
        let (mut rows, mut skipped) = (Vec::with_capacity(paths.len()), Vec::new());
        for (b, paths) in paths.chunks(batch).enumerate() {
            let read = self.each_slot(paths, &mut pixels, |path, out| {
                preprocess::load_rgb(path).map(|img| preprocess::preprocess_into(&img, out))
            });
            // The images read, moved up over the slots of those that could not be.
            let mut kept = 0;
            for (i, done) in read.into_iter().enumerate() {
                match done {
                    Ok(()) => {
                        if kept < i {
                            pixels.copy_within(
                                i * TENSOR_LEN..(i + 1) * TENSOR_LEN,
                                kept * TENSOR_LEN,
                            );
                        }
                        rows.push(b * batch + i);
                        kept += 1;
                    }
                    Err(e) if opts.skip_bad => skipped.push(with_causes(&e)),
                    Err(e) => return Err(e.into()),
                }
            }
            if kept > 0 {
                features.extend(self.features_nchw(&pixels[..kept * TENSOR_LEN], kept, threads)?);
            }
            progress(paths.len());
        }
        Ok(Extracted {
            features,
            rows,
            skipped,
        })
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
