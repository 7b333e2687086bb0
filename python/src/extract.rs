//! `topomap.Extractor`: the extraction pipeline of `topomap extract` (decode, torchvision's eval transform,
//! GoogLeNet up to its 1024-d average pool, or EfficientNet-Lite0 up to its 1280-d one) on image files or on
//! pixel arrays.

use std::path::PathBuf;

use image::RgbImage;
use numpy::{PyArray2, PyArrayDescrMethods, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use topomap::io::features::{features_of_decoded, load_extractor};
use topomap::model::preprocess::load_rgb;
use topomap::model::{Backbone, Error as ModelError};
use topomap::{ExtractOptions, Extractor, Precision};

use crate::arrays::{owned, shape_text, Input};
use crate::errors::{from_anyhow, from_error, readable, value_error};

/// A network as a feature extractor: GoogLeNet (torchvision's, Inception v1; 1024-d features) or
/// EfficientNet-Lite0 (1280-d), images in, features out.
///
/// `Extractor("googlenet.safetensors")` loads weights in torchvision's layout (`topomap weights download` or
/// `topomap weights convert` write them), or EfficientNet-Lite0's converted checkpoint, told from its keys;
/// `backbone="efficientnet-lite0"` refuses a file of the other network's. `Extractor.random(seed=0)` builds
/// the deterministic random weights of `topomap weights random` (`backbone=` picks the network), whose
/// features still tell places apart (object names read from them are meaningless). `reference=True` runs the plain candle network instead of the fast path (same
/// features within float rounding, several times slower). `precision="bf16"` stores the fast path's
/// convolution weights in bf16 (half the memory; features within a cosine of 0.999 of "fp32"'s). `threads=N`
/// runs the extractor on N threads of its own (1 to 256; default: all cores); the features do not change.
#[pyclass(module = "topomap", name = "Extractor", frozen)]
pub struct PyExtractor {
    pub(crate) net: Extractor,
}

/// One image of a `features` call.
enum Image {
    File(PathBuf),
    Pixels(RgbImage),
}

impl PyExtractor {
    /// The network (a clone shares its weights).
    pub(crate) fn net(&self) -> &Extractor {
        &self.net
    }
}

#[pymethods]
impl PyExtractor {
    /// Loads a network's weights from a safetensors file; a PyTorch checkpoint, a file of other weights or
    /// of another network than `backbone` raises ValueError saying so.
    #[new]
    #[pyo3(signature = (weights, reference = false, precision = "fp32", backbone = None, threads = None))]
    fn new(
        py: Python<'_>,
        weights: PathBuf,
        reference: bool,
        precision: &str,
        backbone: Option<&str>,
        threads: Option<usize>,
    ) -> PyResult<Self> {
        check_threads(threads)?;
        let precision = parse_precision(precision)?;
        let backbone = backbone.map(parse_backbone).transpose()?;
        readable(&weights)?;
        let net = py
            .detach(|| load_extractor(&weights, reference, precision))
            .map_err(from_anyhow)?;
        match backbone {
            Some(asked) if asked != net.backbone() => Err(from_error(ModelError::WrongBackbone {
                path: weights,
                expected: asked,
                found: net.backbone(),
            })),
            _ => Ok(Self {
                net: on_threads(net, threads)?,
            }),
        }
    }

    /// The network with the deterministic random weights of `topomap weights random --seed SEED --backbone
    /// BACKBONE` (GoogLeNet on its fast path).
    #[staticmethod]
    #[pyo3(signature = (seed = 0, precision = "fp32", backbone = "googlenet", threads = None))]
    fn random(
        py: Python<'_>,
        seed: u64,
        precision: &str,
        backbone: &str,
        threads: Option<usize>,
    ) -> PyResult<Self> {
        check_threads(threads)?;
        let precision = parse_precision(precision)?;
        let backbone = parse_backbone(backbone)?;
        let net = py
            .detach(|| Extractor::random_backbone(backbone, seed, precision))
            .map_err(from_error)?;
        Ok(Self {
            net: on_threads(net, threads)?,
        })
    }

    /// The threads the extractor runs on.
    #[getter]
    fn threads(&self) -> usize {
        self.net.threads()
    }

    /// The features of `images`: a list of image paths (JPEG or PNG) and/or H×W×3 uint8 RGB arrays of any
    /// size, or one N×H×W×3 uint8 array. Returns (N, dim) float32 (dim 1024 for GoogLeNet, 1280 for
    /// EfficientNet-Lite0), in order: the numbers `topomap extract` writes for the same files, whatever the batch
    /// or thread count. An unreadable file raises OSError, an undecodable one ValueError. Releases the GIL;
    /// Ctrl-C raises KeyboardInterrupt after the batch of eight images running.
    fn features<'py>(
        &self,
        py: Python<'py>,
        images: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let mut images = image_list(images)?;
        let n = images.len();
        let net = &self.net;
        // A batch at a time, as `extract_files` cuts them (so each image runs in the same company), with the
        // GIL taken back between batches so that Ctrl-C raises KeyboardInterrupt.
        let batch = ExtractOptions::default().batch;
        let mut features = Vec::new();
        while !images.is_empty() {
            let rest = images.split_off(batch.min(images.len()));
            let part = std::mem::replace(&mut images, rest);
            features.extend(py.detach(|| features_of(net, part)).map_err(from_error)?);
            py.check_signals()?;
        }
        Ok(owned(py, features, n, net.dim()))
    }

    /// The feature dimension: 1024 for GoogLeNet, 1280 for EfficientNet-Lite0 weights.
    #[getter]
    fn dim(&self) -> usize {
        self.net.dim()
    }

    /// The network: "googlenet" or "efficientnet-lite0".
    #[getter]
    fn backbone(&self) -> &'static str {
        self.net.backbone().name()
    }

    /// Where the weights came from: the file, or "random seed N".
    #[getter]
    fn weights(&self) -> String {
        self.net.weights().to_string()
    }

    /// Whether this is the plain candle reference network.
    #[getter]
    fn reference(&self) -> bool {
        self.net.is_reference()
    }

    /// How the convolution weights are stored: "fp32" or "bf16".
    #[getter]
    fn precision(&self) -> &'static str {
        self.net.precision().name()
    }

    fn __repr__(&self) -> String {
        format!(
            "Extractor(weights={:?}, backbone={:?}, reference={}, precision={:?})",
            self.weights(),
            self.backbone(),
            if self.reference() { "True" } else { "False" },
            self.precision()
        )
    }
}

/// "fp32" or "bf16", else ValueError.
fn parse_precision(name: &str) -> PyResult<Precision> {
    name.parse()
        .map_err(|e: topomap::model::precision::UnknownPrecision| value_error(e.to_string()))
}

fn parse_backbone(name: &str) -> PyResult<Backbone> {
    name.parse().map_err(value_error)
}

/// The features of `images` in order: files alone go through `Extractor::extract_files` as `topomap extract`
/// runs them; with pixel arrays, every image is decoded first and the batches run by `features_of_decoded`
/// (the same computation, so the same bits).
fn features_of(net: &Extractor, images: Vec<Image>) -> Result<Vec<f32>, ModelError> {
    let opts = ExtractOptions::default();
    if images.iter().all(|i| matches!(i, Image::File(_))) {
        let paths: Vec<PathBuf> = images
            .into_iter()
            .filter_map(|i| match i {
                Image::File(p) => Some(p),
                Image::Pixels(_) => None,
            })
            .collect();
        return Ok(net.extract_files(&paths, &opts, &|_| {})?.features);
    }
    let decoded: Vec<RgbImage> = images
        .into_iter()
        .map(|i| match i {
            Image::File(p) => load_rgb(&p).map_err(ModelError::from),
            Image::Pixels(img) => Ok(img),
        })
        .collect::<Result<_, _>>()?;
    let refs: Vec<&RgbImage> = decoded.iter().collect();
    features_of_decoded(net, &refs, opts.batch)
}

/// The images of a `features` argument, pixels copied out of their arrays.
fn image_list(images: &Bound<'_, PyAny>) -> PyResult<Vec<Image>> {
    if is_path(images)? {
        return Err(PyTypeError::new_err(
            "images must be a list of images; for one image pass [image]",
        ));
    }
    if let Ok(array) = images.cast::<PyUntypedArray>() {
        if array.ndim() != 4 {
            return Err(value_error(format!(
                "images must be a list of images or an N×H×W×3 uint8 array, got an array of shape {}; for one image pass [image]",
                shape_text(array.shape())
            )));
        }
    }
    images
        .try_iter()?
        .enumerate()
        .map(|(k, item)| {
            let item = item?;
            if is_path(&item)? {
                return Ok(Image::File(item.extract()?));
            }
            if item.cast::<PyUntypedArray>().is_err() {
                return Err(PyTypeError::new_err(format!(
                    "image {k}: expected a path or an H×W×3 uint8 array, got {}",
                    item.get_type().name()?
                )));
            }
            pixels(&item, k).map(Image::Pixels)
        })
        .collect()
}

/// Whether `obj` names a file: a str or an os.PathLike.
fn is_path(obj: &Bound<'_, PyAny>) -> PyResult<bool> {
    Ok(obj.is_instance_of::<pyo3::types::PyString>() || obj.hasattr("__fspath__")?)
}

/// An H×W×3 uint8 array as an RGB image (`k` its place in a list, for messages).
pub(crate) fn pixels(item: &Bound<'_, PyAny>, k: usize) -> PyResult<RgbImage> {
    let array = item.cast::<PyUntypedArray>()?;
    let dtype_ok = array.dtype().is_equiv_to(&numpy::dtype::<u8>(item.py()));
    let shape = array.shape().to_vec();
    let fits = matches!(shape[..], [h, w, 3] if h > 0 && w > 0);
    if !(dtype_ok && fits) {
        return Err(value_error(format!(
            "image {k}: expected an H×W×3 uint8 array, got shape {} and dtype {}",
            shape_text(&shape),
            array.dtype()
        )));
    }
    let input = Input::<u8>::new(item)?;
    let (h, w) = (shape[0], shape[1]);
    let too_big = || {
        value_error(format!(
            "image {k}: {w}×{h} pixels is more than an image may have"
        ))
    };
    let (w, h) = (
        u32::try_from(w).map_err(|_| too_big())?,
        u32::try_from(h).map_err(|_| too_big())?,
    );
    Ok(RgbImage::from_raw(w, h, input.values().to_vec()).expect("h × w × 3 values"))
}

/// ValueError unless `threads` is within the command line's range for `--threads`.
fn check_threads(threads: Option<usize>) -> PyResult<()> {
    match threads {
        Some(t) => crate::errors::limit("threads", t, topomap::limits::THREADS),
        None => Ok(()),
    }
}

/// `net` on a pool of `threads` threads of its own, if given.
fn on_threads(net: Extractor, threads: Option<usize>) -> PyResult<Extractor> {
    match threads {
        Some(t) => net.with_threads(t).map_err(from_error),
        None => Ok(net),
    }
}
