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

use std::sync::Mutex;

use super::conv::{self, Conv};
use super::depthwise;
use super::gemm::Format;
use super::profile::{Clock, StageTime};
use super::{par_rows, Floats, View};
use crate::efficientnet_lite0::{same_padding, ConvBn, EfficientNetLite0, FEATURE_DIM};
use crate::googlenet::{BatchNormMode, IMAGENET_MEAN, IMAGENET_STD};
use crate::Error;

/// The blocks' names in the checkpoint, for the profile.
const BLOCK_NAMES: [&str; 16] = [
    "_blocks.0",
    "_blocks.1",
    "_blocks.2",
    "_blocks.3",
    "_blocks.4",
    "_blocks.5",
    "_blocks.6",
    "_blocks.7",
    "_blocks.8",
    "_blocks.9",
    "_blocks.10",
    "_blocks.11",
    "_blocks.12",
    "_blocks.13",
    "_blocks.14",
    "_blocks.15",
];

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
        if !matches!(kernel, 3 | 5) {
            candle_core::bail!(
                "a depthwise {kernel}x{kernel} filter (EfficientNet-Lite0 has 3x3 and 5x5)"
            );
        }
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

    /// The kernel's geometry on an `h` × `w` input, TensorFlow's "same" padding included.
    fn geometry(&self, h: usize, w: usize) -> depthwise::Geometry {
        let (top, _) = same_padding(h, self.kernel, self.stride);
        let (left, _) = same_padding(w, self.kernel, self.stride);
        depthwise::Geometry {
            h,
            w,
            c: self.c,
            kernel: self.kernel,
            stride: self.stride,
            top,
            left,
        }
    }

    /// `dst = relu6(depthwise(min(src, 6)) + b)`: `src` is `n` dense images of `h` × `w`
    /// pixels of `c` channels, whose ReLU6 is finished here (the gemm that wrote it applied
    /// the lower clamp); `dst` the dense output, its rows shared out among the threads.
    fn forward(
        &self,
        src: &[f32],
        (n, h, w): (usize, usize, usize),
        dst: &mut [f32],
        threads: usize,
    ) {
        let g = self.geometry(h, w);
        let (oh, ow) = g.out_size();
        let weights = (&self.taps[..], &self.bias[..]);
        par_rows(
            threads,
            n * oh,
            ow * self.c,
            &mut dst[..n * oh * ow * self.c],
            |first, chunk| depthwise::rows(src, g, weights, first, chunk),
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

/// `rows += bias` (each row of `rows` is one pixel's channels), plus the block's input where it
/// has a residual (`skip`, from the same pixel on): the projection's epilogue.
fn add_bias_and_residual(rows: &mut [f32], bias: &[f32], skip: Option<&[f32]>) {
    let c = bias.len();
    for (i, row) in rows.chunks_exact_mut(c).enumerate() {
        for (o, &b) in row.iter_mut().zip(bias) {
            *o += b;
        }
        if let Some(x) = skip {
            for (o, &r) in row.iter_mut().zip(&x[i * c..][..c]) {
                *o += r;
            }
        }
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
    /// Buffers of earlier passes, for the next ones (one per pass that runs at once).
    workspaces: Mutex<Vec<Workspace>>,
}

/// The buffers one pass runs in, grown to the largest batch seen and kept across passes, so
/// that no layer allocates (a fresh buffer costs a page fault per 4 KiB the layer writes).
#[derive(Debug, Default)]
struct Workspace {
    /// The input in NHWC with the stem's "same" padding.
    input: Floats,
    /// A block's input, and its output (they trade places after each block).
    x: Floats,
    y: Floats,
    /// The expansion's output.
    mid: Floats,
    /// The depthwise convolution's output.
    dw: Floats,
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
            workspaces: Mutex::new(Vec::new()),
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
        Ok(self.run(pixels, (n, h, w), threads, Clock::off())?.0)
    }

    /// [`FastEfficientNetLite0::features_nchw_on`], timing each stage of the pass: the
    /// features, and the wall time of each stage, summed over the images of the batch, in the
    /// order the stages first ran.
    pub fn profile(
        &self,
        pixels: &[f32],
        size: (usize, usize, usize),
        threads: usize,
    ) -> Result<(Vec<f32>, Vec<StageTime>), Error> {
        let (out, clock) = self.run(pixels, size, threads, Clock::on())?;
        Ok((out, clock.stages()))
    }

    fn run(
        &self,
        pixels: &[f32],
        (n, h, w): (usize, usize, usize),
        threads: usize,
        mut clock: Clock,
    ) -> Result<(Vec<f32>, Clock), Error> {
        if pixels.len() != n * 3 * h * w || h == 0 || w == 0 {
            return Err(Error::InputShape {
                shape: vec![pixels.len()],
                dtype: DType::F32,
            });
        }
        let mut out = vec![0f32; n * FEATURE_DIM];
        if n == 0 {
            return Ok((out, clock));
        }
        let threads = threads.clamp(1, rayon::current_num_threads().max(1));
        let taken = self.workspaces.lock().expect("no panics while held").pop();
        let mut ws = taken.unwrap_or_default();
        clock.restart();
        self.forward(pixels, (n, h, w), &mut ws, &mut out, threads, &mut clock);
        self.workspaces
            .lock()
            .expect("no panics while held")
            .push(ws);
        Ok((out, clock))
    }

    /// The pass over a batch of `n` images of `h` × `w` (NCHW `pixels`) in the buffers of `ws`,
    /// its features into `out`.
    fn forward(
        &self,
        pixels: &[f32],
        (n, h, w): (usize, usize, usize),
        ws: &mut Workspace,
        out: &mut [f32],
        threads: usize,
        clock: &mut Clock,
    ) {
        // The stem: the input laid out NHWC inside its "same" padding, then each output row one
        // gemm that reads its 3×3×3 patches in place. Its ReLU6 is finished by the next reader.
        let (k, s) = (self.stem.kernel, self.stem_stride);
        let (oh, ow) = (h.div_ceil(s), w.div_ceil(s));
        let (top, bottom) = same_padding(h, k, s);
        let (left, right) = same_padding(w, k, s);
        let padded = View::dense(n, h + top + bottom, w + left + right, 3);
        let (scale, shift) = &self.transform;
        let input = ws.input.grow(padded.len());
        conv::nchw_to_nhwc_at(
            pixels,
            (scale, shift),
            padded,
            (top, left),
            (h, w),
            input,
            threads,
        );
        clock.lap("input", "layout");
        let stem_out = View::dense(n, oh, ow, self.stem.c_out);
        let x = ws.x.grow(stem_out.len());
        self.stem
            .forward_in_place(input, padded, x, stem_out, threads);
        clock.lap("_conv_stem", "conv");
        let (mut h, mut w) = (oh, ow);
        for (block, name) in self.blocks.iter().zip(BLOCK_NAMES) {
            let pixels = n * h * w;
            // `ws.x` holds the block's input: finished values, except for the stem's ReLU6
            // upper clamp, which the depthwise pass applies as it reads.
            let input: &[f32] = match &block.expand {
                Some(expand) => {
                    let mid = ws.mid.grow(pixels * expand.c_out);
                    expand.multiply_dense(pixels, &ws.x, mid, true, threads);
                    clock.lap(name, "expand");
                    mid
                }
                None => &ws.x,
            };
            let dwc = &block.depthwise;
            let (oh, ow) = dwc.geometry(h, w).out_size();
            let rows = n * oh * ow;
            let dw = ws.dw.grow(rows * dwc.c);
            dwc.forward(input, (n, h, w), dw, threads);
            clock.lap(name, "depthwise");
            let c_out = block.project.c_out;
            let y = ws.y.grow(rows * c_out);
            block.project.multiply_dense(rows, dw, y, false, threads);
            let bias = block.project.bias();
            let skip = block.skip.then_some(&ws.x[..]);
            par_rows(threads, rows, c_out, y, |first, chunk| {
                add_bias_and_residual(chunk, bias, skip.map(|x| &x[first * c_out..]));
            });
            clock.lap(name, "project");
            std::mem::swap(&mut ws.x, &mut ws.y);
            (h, w) = (oh, ow);
        }
        // The head: 1×1 to 1280 with ReLU6, then the global average pool.
        let pixels_per_image = h * w;
        let y = ws.y.grow(n * pixels_per_image * FEATURE_DIM);
        self.head
            .multiply_dense(n * pixels_per_image, &ws.x, y, true, threads);
        clock.lap("_conv_head", "conv");
        let y = &*y;
        par_rows(threads, n, FEATURE_DIM, out, |first, chunk| {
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
        clock.lap("_avg_pooling", "pool");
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
