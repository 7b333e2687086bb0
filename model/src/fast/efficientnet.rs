//! EfficientNet-Lite0 for CPU inference: the function of [`EfficientNetLite0`], computed on NHWC
//! activations (a pixels × channels matrix) with every BatchNorm folded into its convolution at
//! load time.
//!
//! - The 1×1 convolutions (expansion, projection, head: nearly all of the network's
//!   multiply-adds) are one gemm each on the activation itself, through the packed weights and
//!   runtime-dispatched micro-kernels GoogLeNet's fast path uses; bias and ReLU leave the
//!   registers with each block of the output, and the upper clamp of ReLU6 follows in the pass
//!   that next reads the output. The projection has no activation: its bias and the residual
//!   are added in one pass.
//! - The stem (3×3, stride 2, 3 channels) gathers its 27-float patches, TensorFlow's "same"
//!   padding included, with the edge models' input scaling applied on the way, then is one gemm.
//! - The depthwise 3×3 and 5×5 convolutions are memory-bound (k² multiply-adds per value read):
//!   a loop over output pixels whose inner loop runs along the channels, which sit contiguous in
//!   NHWC, so it vectorizes and reads each input pixel's channels as one run.
//! - Each output value is computed in an order that depends on neither the batch nor the thread
//!   count (the gemm's sums run over k in one order, the depthwise taps in one order), so an
//!   image's features are the same bits whatever batch or team ran it.

use candle_core::{DType, Device, Tensor};
use candle_nn::{Linear, Module, VarBuilder};
use std::path::Path;

use super::conv::Conv;
use super::gemm::Format;
use super::par_rows;
use crate::efficientnet_lite0::{same_padding, ConvBn, EfficientNetLite0, FEATURE_DIM};
use crate::googlenet::{BatchNormMode, IMAGENET_MEAN, IMAGENET_STD};
use crate::Error;

/// ReLU6's upper bound.
const SIX: f32 = 6.0;

/// A depthwise k×k convolution with its BatchNorm folded in: `taps[(ky·k + kx)·c + ch]`.
#[derive(Debug, Clone)]
struct Depthwise {
    taps: Vec<f32>,
    bias: Vec<f32>,
    c: usize,
    kernel: usize,
    stride: usize,
}

impl Depthwise {
    fn new(layer: &ConvBn) -> candle_core::Result<Self> {
        let weight = layer.conv.weight();
        let (c, _, kernel, _) = weight.dims4()?;
        // (c, 1, ky, kx) → (ky, kx, 1, c)
        let taps = weight.permute((2, 3, 1, 0))?.flatten_all()?.to_vec1()?;
        Ok(Self {
            taps,
            bias: folded_bias(layer)?,
            c,
            kernel,
            stride: layer.stride,
        })
    }

    /// Output height and width, and the top and left "same" padding, for an `h` × `w` input.
    fn geometry(&self, h: usize, w: usize) -> ((usize, usize), (usize, usize)) {
        let (top, _) = same_padding(h, self.kernel, self.stride);
        let (left, _) = same_padding(w, self.kernel, self.stride);
        (
            (h.div_ceil(self.stride), w.div_ceil(self.stride)),
            (top, left),
        )
    }

    /// `dst = relu6(depthwise(min(src, 6)) + b)`: `src` is `n` dense images of `h` × `w`
    /// pixels of `c` channels, whose ReLU6 is finished here (the gemm that wrote it applied
    /// the lower clamp); `dst` the dense output.
    fn forward(
        &self,
        src: &[f32],
        (n, h, w): (usize, usize, usize),
        dst: &mut [f32],
        threads: usize,
    ) {
        let ((oh, ow), (top, left)) = self.geometry(h, w);
        let (c, k, s) = (self.c, self.kernel, self.stride);
        par_rows(
            threads,
            n * oh,
            ow * c,
            &mut dst[..n * oh * ow * c],
            |first, chunk| {
                for (i, row) in chunk.chunks_exact_mut(ow * c).enumerate() {
                    let (b, oy) = ((first + i) / oh, (first + i) % oh);
                    for (ox, out) in row.chunks_exact_mut(c).enumerate() {
                        out.copy_from_slice(&self.bias);
                        for ky in 0..k {
                            let iy = (oy * s + ky).wrapping_sub(top);
                            if iy >= h {
                                continue;
                            }
                            for kx in 0..k {
                                let ix = (ox * s + kx).wrapping_sub(left);
                                if ix >= w {
                                    continue;
                                }
                                let x = &src[((b * h + iy) * w + ix) * c..][..c];
                                let t = &self.taps[(ky * k + kx) * c..][..c];
                                for ((o, &x), &t) in out.iter_mut().zip(x).zip(t) {
                                    *o += x.min(SIX) * t;
                                }
                            }
                        }
                        for o in out.iter_mut() {
                            *o = o.clamp(0.0, SIX);
                        }
                    }
                }
            },
        );
    }
}

/// The bias of a layer built with [`BatchNormMode::Folded`].
fn folded_bias(layer: &ConvBn) -> candle_core::Result<Vec<f32>> {
    match layer.conv.bias() {
        Some(b) => b.to_vec1(),
        None => candle_core::bail!("a folded convolution without a bias"),
    }
}

/// A pointwise convolution packed for the gemm.
fn pointwise(layer: &ConvBn) -> candle_core::Result<Conv> {
    Conv::new(&[&layer.conv], Format::F32)
}

/// An MBConv block: expansion (absent at expand ratio 1), depthwise, projection, residual.
#[derive(Debug, Clone)]
struct Block {
    expand: Option<Conv>,
    depthwise: Depthwise,
    project: Conv,
    skip: bool,
}

/// EfficientNet-Lite0 for CPU inference: the function of [`EfficientNetLite0`], computed by the
/// path the module docs describe. Tests hold it to the reference on seeded random weights and
/// to PyTorch on the real ones.
#[derive(Debug)]
pub struct FastEfficientNetLite0 {
    /// Run on gathered 3×3×3 patches.
    stem: Conv,
    stem_stride: usize,
    blocks: Vec<Block>,
    head: Conv,
    fc: Linear,
    /// The edge models' input scaling as a per-channel `x·scale + shift` of the normalized input.
    transform: ([f32; 3], [f32; 3]),
}

impl FastEfficientNetLite0 {
    /// Loads a safetensors file of the checkpoint's `state_dict`; a bad file fails as
    /// [`EfficientNetLite0::load`] does.
    pub fn load(path: &Path) -> Result<Self, Error> {
        let net = EfficientNetLite0::load_with(path, &Device::Cpu, BatchNormMode::Folded)?;
        Self::from_reference(&net)
    }

    /// Builds the network from a `VarBuilder` rooted at the `state_dict`'s top level.
    pub fn new(vb: VarBuilder) -> Result<Self, Error> {
        Self::from_reference(&EfficientNetLite0::new_with(vb, BatchNormMode::Folded)?)
    }

    /// Packs the folded layers of a reference network built with [`BatchNormMode::Folded`].
    fn from_reference(net: &EfficientNetLite0) -> Result<Self, Error> {
        crate::cpu::max_level()?;
        let blocks = net
            .blocks
            .iter()
            .map(|b| {
                Ok(Block {
                    expand: b.expand.as_ref().map(pointwise).transpose()?,
                    depthwise: Depthwise::new(&b.depthwise)?,
                    project: pointwise(&b.project)?,
                    skip: b.skip,
                })
            })
            .collect::<candle_core::Result<Vec<_>>>()?;
        Ok(Self {
            stem: Conv::new(&[&net.stem.conv], Format::F32)?,
            stem_stride: net.stem.stride,
            blocks,
            head: pointwise(&net.head)?,
            fc: net.fc().clone(),
            transform: (
                IMAGENET_STD.map(|s| (255.0 * s / 128.0) as f32),
                IMAGENET_MEAN.map(|m| ((255.0 * m - 127.0) / 128.0) as f32),
            ),
        })
    }

    /// The 1280-d features of a batch, as [`EfficientNetLite0::features`]: `x` is N×3×H×W f32,
    /// normalized as torchvision's eval transform leaves it; the result is N×1280.
    pub fn features(&self, x: &Tensor) -> Result<Tensor, Error> {
        if x.dtype() != DType::F32 || x.rank() != 4 || x.dim(1)? != 3 {
            return Err(Error::InputShape {
                shape: x.dims().to_vec(),
                dtype: x.dtype(),
            });
        }
        let (n, _, h, w) = x.dims4()?;
        let pixels = x.flatten_all()?.to_vec1::<f32>()?;
        let out = self.features_nchw_on(&pixels, (n, h, w), rayon::current_num_threads())?;
        Ok(Tensor::from_vec(out, (n, FEATURE_DIM), &Device::Cpu)?)
    }

    /// [`FastEfficientNetLite0::features`] on a plain NCHW buffer of `n` images of 3 × `h` × `w`
    /// floats, on at most `threads` threads: `n` rows of 1280.
    pub fn features_nchw_on(
        &self,
        pixels: &[f32],
        (n, h, w): (usize, usize, usize),
        threads: usize,
    ) -> Result<Vec<f32>, Error> {
        if pixels.len() != n * 3 * h * w || h == 0 || w == 0 {
            return Err(Error::InputShape {
                shape: vec![pixels.len()],
                dtype: DType::F32,
            });
        }
        let mut out = vec![0f32; n * FEATURE_DIM];
        if n == 0 {
            return Ok(out);
        }
        let threads = threads.clamp(1, rayon::current_num_threads().max(1));
        // The stem: gathered patches, one gemm; its ReLU6 is finished by the next reader.
        let (k, s) = (self.stem.kernel, self.stem_stride);
        let (oh, ow) = (h.div_ceil(s), w.div_ceil(s));
        let (top, _) = same_padding(h, k, s);
        let (left, _) = same_padding(w, k, s);
        let patch = self.stem.patch_len();
        let mut col = vec![0f32; n * oh * ow * patch];
        let (scale, shift) = self.transform;
        par_rows(threads, n * oh, ow * patch, &mut col, |first, chunk| {
            for (i, row) in chunk.chunks_exact_mut(ow * patch).enumerate() {
                let (b, oy) = ((first + i) / oh, (first + i) % oh);
                for (ox, p) in row.chunks_exact_mut(patch).enumerate() {
                    for ky in 0..k {
                        let iy = (oy * s + ky).wrapping_sub(top);
                        for kx in 0..k {
                            let ix = (ox * s + kx).wrapping_sub(left);
                            for ch in 0..3 {
                                p[(ky * k + kx) * 3 + ch] = match iy < h && ix < w {
                                    true => {
                                        let v = pixels[((b * 3 + ch) * h + iy) * w + ix];
                                        v * scale[ch] + shift[ch]
                                    }
                                    false => 0.0,
                                };
                            }
                        }
                    }
                }
            }
        });
        let (mut h, mut w) = (oh, ow);
        let mut x = vec![0f32; n * h * w * self.stem.c_out];
        self.stem
            .multiply_dense(n * h * w, &col, &mut x, true, threads);
        drop(col);
        let mut mid = Vec::new();
        let mut dw = Vec::new();
        for block in &self.blocks {
            let pixels = n * h * w;
            // `x` holds the block's input: finished values, except for the stem's and the
            // head-bound ReLU6 upper clamps, which the depthwise pass applies as it reads.
            let input: &[f32] = match &block.expand {
                Some(expand) => {
                    mid.resize(pixels * expand.c_out, 0.0);
                    expand.multiply_dense(pixels, &x, &mut mid, true, threads);
                    &mid
                }
                None => &x,
            };
            let dwc = &block.depthwise;
            let ((oh, ow), _) = dwc.geometry(h, w);
            dw.resize(n * oh * ow * dwc.c, 0.0);
            dwc.forward(input, (n, h, w), &mut dw, threads);
            let rows = n * oh * ow;
            let c_out = block.project.c_out;
            let mut y = vec![0f32; rows * c_out];
            block
                .project
                .multiply_dense(rows, &dw, &mut y, false, threads);
            let bias = block.project.bias();
            let skip = block.skip.then_some(&x[..]);
            par_rows(threads, rows, c_out, &mut y, |first, chunk| {
                for (i, row) in chunk.chunks_exact_mut(c_out).enumerate() {
                    for (o, &b) in row.iter_mut().zip(bias) {
                        *o += b;
                    }
                    if let Some(x) = skip {
                        for (o, &r) in row.iter_mut().zip(&x[(first + i) * c_out..][..c_out]) {
                            *o += r;
                        }
                    }
                }
            });
            x = y;
            (h, w) = (oh, ow);
        }
        // The head: 1×1 to 1280 with ReLU6, then the global average pool.
        let pixels_per_image = h * w;
        let mut y = vec![0f32; n * pixels_per_image * FEATURE_DIM];
        self.head
            .multiply_dense(n * pixels_per_image, &x, &mut y, true, threads);
        par_rows(threads, n, FEATURE_DIM, &mut out, |first, chunk| {
            for (i, pooled) in chunk.chunks_exact_mut(FEATURE_DIM).enumerate() {
                let image = &y[(first + i) * pixels_per_image * FEATURE_DIM..];
                for pixel in image[..pixels_per_image * FEATURE_DIM].chunks_exact(FEATURE_DIM) {
                    for (p, &v) in pooled.iter_mut().zip(pixel) {
                        *p += v.min(SIX);
                    }
                }
                for p in pooled.iter_mut() {
                    *p /= pixels_per_image as f32;
                }
            }
        });
        Ok(out)
    }

    /// The ImageNet logits (N×1000) of a batch laid out as for [`FastEfficientNetLite0::features`].
    pub fn logits(&self, x: &Tensor) -> Result<Tensor, Error> {
        self.classify_features(&self.features(x)?)
    }

    /// The `_fc` layer alone, as [`EfficientNetLite0::classify_features`].
    pub fn classify_features(&self, features: &Tensor) -> Result<Tensor, Error> {
        if features.dtype() != DType::F32 || features.dims().get(1..) != Some(&[FEATURE_DIM]) {
            return Err(Error::FeatureShape {
                dim: FEATURE_DIM,
                shape: features.dims().to_vec(),
                dtype: features.dtype(),
            });
        }
        Ok(self.fc.forward(features)?)
    }
}
