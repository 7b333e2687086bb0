//! EfficientNet-Lite0 for CPU inference: the function of [`EfficientNetLite0`], computed on NHWC
//! activations (a pixels × channels matrix) with every BatchNorm folded into its convolution at
//! load time.
//!
//! - The 1×1 convolutions (expansion, projection, head: nearly all of the network's
//!   multiply-adds) are one gemm each on the activation itself, through the packed weights and
//!   runtime-dispatched micro-kernels GoogLeNet's fast path uses; bias and ReLU6 leave the
//!   registers with each block of the output. The projection has no activation: its bias and the
//!   residual are added in one pass.
//! - The stem (3×3, stride 2, 3 channels) reads its patches in place from the input laid out in
//!   NHWC inside TensorFlow's "same" padding, with the edge models' input scaling applied on the
//!   way ([`Conv::forward_in_place`]).
//! - The depthwise 3×3 and 5×5 convolutions are memory-bound (k² multiply-adds per value read):
//!   channels in vector lanes, taps in registers, bias and ReLU6 fused ([`depthwise`]).
//! - The stem and the blocks at 112 down to 28 pixels a side run one image at a time, on several
//!   threads each member its own images while the batch has one for each; from 14 × 14 on the
//!   batch runs together ([`BATCHED_FROM`]). Buffers are kept across passes.
//! - Each of those early blocks runs fused, in bands of output rows ([`Block::forward_rows`]):
//!   a band's expansion rows, its depthwise rows, then its projection straight into the block's
//!   output, so that the expanded activations (4.8 MB an image after block 1's expansion) stay in
//!   L2 instead of going out to memory and back twice. A block is one step across the team, each
//!   part a run of bands. The batched blocks run layer by layer, each layer a step.
//! - Each output value is computed in an order that depends on neither the batch nor the thread
//!   count (the gemm's sums run over k in one order, the depthwise taps in one order), so an
//!   image's features are the same bits whatever batch or team ran it.

use candle_core::{DType, Device, Tensor};
use candle_nn::{Linear, Module, VarBuilder};
use std::ops::Range;
use std::path::Path;
use std::sync::Mutex;

use super::conv::{self, Conv};
use super::depthwise;
use super::gemm::Format;
use super::profile::{Clock, StageTime};
use super::{par_rows, team, Floats, View};
use crate::efficientnet_lite0::{same_padding, ConvBn, EfficientNetLite0, FEATURE_DIM};
use crate::googlenet::{BatchNormMode, IMAGENET_MEAN, IMAGENET_STD};
use crate::{Error, Precision};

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

    /// `dst = relu6(depthwise(src) + b)`: `src` is `n` dense images of `h` × `w` pixels of `c`
    /// channels; `dst` the dense output, its rows shared out among the threads.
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

/// A pointwise convolution packed for the gemm in `format`, with ReLU6 where it has an activation.
fn pointwise(layer: &ConvBn, format: Format) -> candle_core::Result<Conv> {
    Ok(Conv::new(&[&layer.conv], format)?.with_relu6())
}

/// An MBConv block: expansion (absent at expand ratio 1), depthwise, projection, residual.
#[derive(Debug, Clone)]
struct Block {
    expand: Option<Conv>,
    depthwise: Depthwise,
    project: Conv,
    skip: bool,
}

/// Floats of expansion output one band of a fused block holds (256 KiB): with the band's
/// depthwise output and the weights, well inside a core's L2 (1 MiB or more on the machines
/// this runs on), so that each expanded row is written and read back there. A quarter of this
/// (more bands, smaller gemms) and four times it (out of L2 with the rest) both measured slower.
const BAND_FLOATS: usize = 64 * 1024;

impl Block {
    /// Output rows per band of the fused block on an input `w` pixels wide: as many as keep the
    /// input rows their windows read within [`BAND_FLOATS`], and at least one.
    fn band_rows(&self, w: usize) -> usize {
        let d = &self.depthwise;
        let rows = BAND_FLOATS / (w * d.c);
        (rows.saturating_sub(d.kernel - d.stride) / d.stride).max(1)
    }

    /// The whole block on output rows `rows` of one image (`x`, dense, `h` × `w`), into `y`
    /// (those rows of the dense output), a band of [`Block::band_rows`] rows at a time: the
    /// expansion of the input rows the band's depthwise windows reach, the depthwise rows, and
    /// the projection with its bias and residual. Each output value is summed as the
    /// layer-by-layer path sums it ([`FastEfficientNetLite0::run_blocks`]): a gemm row's sums do
    /// not depend on the rows beside it, and the depthwise taps cut to the band are those cut to
    /// the image.
    fn forward_rows(
        &self,
        x: &[f32],
        (h, w): (usize, usize),
        rows: Range<usize>,
        band: &mut Band,
        y: &mut [f32],
    ) {
        let Band { mid, dw } = band;
        let d = &self.depthwise;
        let g = d.geometry(h, w);
        let (_, ow) = g.out_size();
        let (s, c, c_out) = (d.stride, d.c, self.project.c_out);
        // The input rows whose expansion `mid` holds, from its start: consecutive bands' windows
        // overlap by k − s rows, which move to the front of `mid` rather than being expanded again.
        let mut held = 0..0;
        let step = self.band_rows(w);
        for oy0 in rows.clone().step_by(step) {
            let oy1 = (oy0 + step).min(rows.end);
            // The input rows the band's windows reach inside the image.
            let need = (oy0 * s).saturating_sub(g.top)..((oy1 - 1) * s + d.kernel - g.top).min(h);
            let input = match &self.expand {
                None => &x[need.start * w * c..need.end * w * c],
                Some(expand) => {
                    let row = w * c;
                    // The rows of the band before that this one reads too (none in the first).
                    let kept = need.start.clamp(held.start, held.end)..held.end;
                    let from = kept.start - held.start;
                    mid.copy_within(from * row..(from + kept.len()) * row, 0);
                    let mid = mid.grow(need.len() * row);
                    let fresh = kept.end.max(need.start)..need.end;
                    let a = &x[fresh.start * w * expand.c_in..];
                    let out = &mut mid[(fresh.start - need.start) * row..];
                    expand.multiply_dense(fresh.len() * w, a, out, true, 1);
                    held = need.clone();
                    &*mid
                }
            };
            // The band as an image of its own: its first input row is `need.start`, so the
            // padding above it shrinks by as much (to none below the image's first rows).
            let band = depthwise::Geometry {
                h: need.len(),
                top: g.top + need.start - oy0 * s,
                ..g
            };
            let pixels = (oy1 - oy0) * ow;
            let dw = dw.grow(pixels * c);
            depthwise::rows(input, band, (&d.taps, &d.bias), 0, dw);
            let out = &mut y[(oy0 - rows.start) * ow * c_out..][..pixels * c_out];
            self.project.multiply_dense(pixels, dw, out, false, 1);
            let skip = self.skip.then(|| &x[oy0 * ow * c_out..]);
            add_bias_and_residual(out, self.project.bias(), skip);
        }
    }
}

/// What one thread runs the bands of a fused block in.
#[derive(Debug, Default)]
struct Band {
    /// The expansion's output on the input rows the band reads.
    mid: Floats,
    /// The depthwise convolution's output on the band's rows.
    dw: Floats,
}

/// EfficientNet-Lite0 for CPU inference: the function of [`EfficientNetLite0`], computed by the
/// path the module docs describe. Tests hold it to the reference on seeded random weights and
/// to PyTorch on the real ones; with its pointwise weights in bf16 ([`FastEfficientNetLite0::load_in`]), to
/// cosine 0.999 of the f32 features.
#[derive(Debug)]
pub struct FastEfficientNetLite0 {
    precision: Precision,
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

/// The blocks before this one (the stem and blocks 0–5, at 112 down to 28 pixels a side) run one
/// image at a time: a batch's activations there (4.8 MB an image after block 1's expansion) would
/// spill from the caches between layers, and their gemms have rows to spare. From block 6 on
/// (14 × 14 and 7 × 7, where the weights are larger than the activations) the images run
/// together, so that each layer's weights are read once a batch.
const BATCHED_FROM: usize = 6;

/// Floats below which an element-wise pass runs on one thread: about 10 µs of work, less than a
/// step across the team costs when the other thread is not already spinning (and far less than
/// when it waits for a core on a busy machine).
const SMALL_PASS: usize = 1 << 16;

/// The buffers one pass runs in, grown to the largest batch seen and kept across passes, so
/// that no layer allocates (a fresh buffer costs a page fault per 4 KiB the layer writes).
#[derive(Debug, Default)]
struct Workspace {
    /// What the steps split across the team run in.
    shared: Buffers,
    /// One set for each member of the team, where it runs the first blocks of images of its own.
    members: Vec<Buffers>,
    /// The batch's activations where the batched blocks start.
    batch: Floats,
}

/// The buffers of a run of layers.
#[derive(Debug, Default)]
struct Buffers {
    /// The input in NHWC with the stem's "same" padding.
    input: Floats,
    /// A block's input, and its output (they trade places after each block).
    x: Floats,
    y: Floats,
    /// The expansion's output, in the blocks that run layer by layer.
    mid: Floats,
    /// The depthwise convolution's output, in the blocks that run layer by layer.
    dw: Floats,
    /// One for each member of the team, in the fused blocks.
    bands: Vec<Band>,
}

impl FastEfficientNetLite0 {
    /// Loads a safetensors file of the checkpoint's `state_dict`; a bad file fails as
    /// [`EfficientNetLite0::load`] does.
    pub fn load(path: &Path) -> Result<Self, Error> {
        Self::load_in(path, Precision::F32)
    }

    /// [`FastEfficientNetLite0::load`], the weights of the pointwise convolutions (expansions,
    /// projections and head: 88 % of the multiply-adds) stored in `precision`, each BatchNorm folded in
    /// first, in f32. The stem, the depthwise convolutions and the fc layer stay f32: they are small, and
    /// the depthwise layers are bound by the activations they read, not by their weights.
    pub fn load_in(path: &Path, precision: Precision) -> Result<Self, Error> {
        let net = EfficientNetLite0::load_with(path, &Device::Cpu, BatchNormMode::Folded)?;
        Self::from_reference(&net, precision)
    }

    /// Builds the network from a `VarBuilder` rooted at the `state_dict`'s top level.
    pub fn new(vb: VarBuilder) -> Result<Self, Error> {
        Self::new_in(vb, Precision::F32)
    }

    /// [`FastEfficientNetLite0::new`], the weights stored in `precision` as for
    /// [`FastEfficientNetLite0::load_in`].
    pub fn new_in(vb: VarBuilder, precision: Precision) -> Result<Self, Error> {
        let net = EfficientNetLite0::new_with(vb, BatchNormMode::Folded)?;
        Self::from_reference(&net, precision)
    }

    /// The format the pointwise convolutions' weights are stored in.
    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// Packs the folded layers of a reference network built with [`BatchNormMode::Folded`].
    fn from_reference(net: &EfficientNetLite0, precision: Precision) -> Result<Self, Error> {
        crate::cpu::max_level()?;
        Ok(Self::from_reference_as(
            net,
            precision,
            Format::for_cpu(precision),
        )?)
    }

    /// [`FastEfficientNetLite0::from_reference`] with the pointwise weights packed in `format`.
    fn from_reference_as(
        net: &EfficientNetLite0,
        precision: Precision,
        format: Format,
    ) -> candle_core::Result<Self> {
        let blocks = net
            .blocks
            .iter()
            .map(|b| {
                Ok(Block {
                    expand: b
                        .expand
                        .as_ref()
                        .map(|e| pointwise(e, format))
                        .transpose()?,
                    depthwise: Depthwise::new(&b.depthwise)?,
                    project: pointwise(&b.project, format)?,
                    skip: b.skip,
                })
            })
            .collect::<candle_core::Result<Vec<_>>>()?;
        Ok(Self {
            precision,
            // f32 in every precision, as GoogLeNet's first convolution: f32 panels let it read its
            // patches in place.
            stem: Conv::new(&[&net.stem.conv], Format::F32)?.with_relu6(),
            stem_stride: net.stem.stride,
            blocks,
            head: pointwise(&net.head, format)?,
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
        let threads = threads.max(1);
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
    /// its features into `out`. On several threads, while the batch has an image left for each,
    /// every member of the team runs the first blocks of images of its own, in buffers of its
    /// own, with no step to wait at; the rest run one at a time, each step split across the
    /// threads.
    fn forward(
        &self,
        pixels: &[f32],
        (n, h, w): (usize, usize, usize),
        ws: &mut Workspace,
        out: &mut [f32],
        threads: usize,
        clock: &mut Clock,
    ) {
        let Workspace {
            shared,
            members,
            batch,
        } = ws;
        let (bh, bw, bc) = self.first_blocks_size(h, w);
        let slot = bh * bw * bc;
        let image = 3 * h * w;
        let gathered = batch.grow(n * slot);
        let own = if threads > 1 { n - n % threads } else { 0 };
        if own > 0 {
            members.resize_with(members.len().max(threads), Buffers::default);
            let members: Vec<_> = members
                .iter_mut()
                .map(|buffers| Mutex::new((buffers, clock.another())))
                .collect();
            let slots: Vec<_> = gathered.chunks_exact_mut(slot).map(Mutex::new).collect();
            team::run_parts(threads, own, |member, i| {
                let mut member = members[member].lock().expect("no panics while held");
                let (buffers, clock) = &mut *member;
                clock.restart();
                self.first_blocks(&pixels[i * image..][..image], (h, w), buffers, 1, clock);
                let mut slot = slots[i].lock().expect("no panics while held");
                let len = slot.len();
                slot.copy_from_slice(&buffers.x[..len]);
                clock.lap("_blocks.5", "gather");
            });
            for member in members {
                let (_, theirs) = member.into_inner().expect("no panics while held");
                clock.absorb(theirs, threads);
            }
            clock.restart();
        }
        for i in own..n {
            let one = &pixels[i * image..][..image];
            self.first_blocks(one, (h, w), shared, threads, clock);
            gathered[i * slot..][..slot].copy_from_slice(&shared.x[..slot]);
            clock.lap("_blocks.5", "gather");
        }
        // The batched blocks start from the gathered activations.
        std::mem::swap(&mut shared.x, batch);
        let (h, w) = self.run_blocks(
            BATCHED_FROM..self.blocks.len(),
            n,
            (bh, bw),
            shared,
            threads,
            clock,
        );
        self.head_and_pool(n, (h, w), shared, out, threads, clock);
    }

    /// The head (1×1 to 1280 with ReLU6) and the global average pool on the `n` dense images of
    /// `h` × `w` at the start of `bufs.x`, into `out`.
    fn head_and_pool(
        &self,
        n: usize,
        (h, w): (usize, usize),
        bufs: &mut Buffers,
        out: &mut [f32],
        threads: usize,
        clock: &mut Clock,
    ) {
        let pixels_per_image = h * w;
        let y = bufs.y.grow(n * pixels_per_image * FEATURE_DIM);
        self.head
            .multiply_dense(n * pixels_per_image, &bufs.x, y, true, threads);
        clock.lap("_conv_head", "conv");
        let y = &*y;
        par_rows(threads, n, FEATURE_DIM, out, |first, chunk| {
            for (i, pooled) in chunk.chunks_exact_mut(FEATURE_DIM).enumerate() {
                let image = &y[(first + i) * pixels_per_image * FEATURE_DIM..];
                for pixel in image[..pixels_per_image * FEATURE_DIM].chunks_exact(FEATURE_DIM) {
                    for (p, &v) in pooled.iter_mut().zip(pixel) {
                        *p += v;
                    }
                }
                for p in pooled.iter_mut() {
                    *p /= pixels_per_image as f32;
                }
            }
        });
        clock.lap("_avg_pooling", "pool");
    }

    /// Height, width and channels of the output of the blocks before [`BATCHED_FROM`] for an
    /// `h` × `w` input.
    fn first_blocks_size(&self, h: usize, w: usize) -> (usize, usize, usize) {
        let s = self.stem_stride;
        let (mut h, mut w) = (h.div_ceil(s), w.div_ceil(s));
        for block in &self.blocks[..BATCHED_FROM] {
            (h, w) = block.depthwise.geometry(h, w).out_size();
        }
        (h, w, self.blocks[BATCHED_FROM - 1].project.c_out)
    }

    /// The stem and the blocks before [`BATCHED_FROM`] on one image of `h` × `w` (NCHW
    /// `pixels`): the dense output, of [`FastEfficientNetLite0::first_blocks_size`], ends at the
    /// start of `bufs.x`.
    fn first_blocks(
        &self,
        pixels: &[f32],
        (h, w): (usize, usize),
        bufs: &mut Buffers,
        threads: usize,
        clock: &mut Clock,
    ) {
        let size = self.stem(pixels, (h, w), bufs, threads, clock);
        self.fused_blocks(0..BATCHED_FROM, size, bufs, threads, clock);
    }

    /// The stem on one image of `h` × `w` (NCHW `pixels`): its dense output ends at the start of
    /// `bufs.x`; returns its height and width.
    fn stem(
        &self,
        pixels: &[f32],
        (h, w): (usize, usize),
        bufs: &mut Buffers,
        threads: usize,
        clock: &mut Clock,
    ) -> (usize, usize) {
        // The stem: the input laid out NHWC inside its "same" padding, then each output row one
        // gemm that reads its 3×3×3 patches in place, bias and ReLU6 applied on the way out.
        let (k, s) = (self.stem.kernel, self.stem_stride);
        let (oh, ow) = (h.div_ceil(s), w.div_ceil(s));
        let (top, bottom) = same_padding(h, k, s);
        let (left, right) = same_padding(w, k, s);
        let padded = View::dense(1, h + top + bottom, w + left + right, 3);
        let (scale, shift) = &self.transform;
        let input = bufs.input.grow(padded.len());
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
        let stem_out = View::dense(1, oh, ow, self.stem.c_out);
        let x = bufs.x.grow(stem_out.len());
        self.stem
            .forward_in_place(input, padded, x, stem_out, threads);
        clock.lap("_conv_stem", "conv");
        (oh, ow)
    }

    /// The blocks `range`, fused ([`Block::forward_rows`]), on one dense image of `h` × `w` at
    /// the start of `bufs.x`, where their output ends; returns its height and width. Each block
    /// is one step, its parts the threads' runs of output rows: one run each, since the rows
    /// where two runs meet are expanded by both.
    fn fused_blocks(
        &self,
        range: Range<usize>,
        (mut h, mut w): (usize, usize),
        bufs: &mut Buffers,
        threads: usize,
        clock: &mut Clock,
    ) -> (usize, usize) {
        let bands = &mut bufs.bands;
        bands.resize_with(bands.len().max(threads), Band::default);
        let names = &BLOCK_NAMES[range.clone()];
        for (block, &name) in self.blocks[range].iter().zip(names) {
            let (oh, ow) = block.depthwise.geometry(h, w).out_size();
            let row = ow * block.project.c_out;
            let run = oh.div_ceil(threads.min(oh));
            let runs: Vec<_> = bufs
                .y
                .grow(oh * row)
                .chunks_mut(run * row)
                .map(Mutex::new)
                .collect();
            let bands: Vec<_> = bufs.bands.iter_mut().map(Mutex::new).collect();
            let x = &bufs.x[..];
            team::run_parts(threads, runs.len(), |member, i| {
                let mut band = bands[member].lock().expect("no panics while held");
                let mut y = runs[i].lock().expect("no panics while held");
                let rows = i * run..i * run + y.len() / row;
                block.forward_rows(x, (h, w), rows, &mut band, &mut y);
            });
            clock.lap(name, "fused");
            std::mem::swap(&mut bufs.x, &mut bufs.y);
            (h, w) = (oh, ow);
        }
        (h, w)
    }

    /// The blocks `range` on `n` dense images of `h` × `w` at the start of `bufs.x`, where their
    /// output ends; returns its height and width.
    fn run_blocks(
        &self,
        range: Range<usize>,
        n: usize,
        (mut h, mut w): (usize, usize),
        bufs: &mut Buffers,
        threads: usize,
        clock: &mut Clock,
    ) -> (usize, usize) {
        let names = &BLOCK_NAMES[range.clone()];
        for (block, &name) in self.blocks[range].iter().zip(names) {
            let pixels = n * h * w;
            let input: &[f32] = match &block.expand {
                Some(expand) => {
                    let mid = bufs.mid.grow(pixels * expand.c_out);
                    expand.multiply_dense(pixels, &bufs.x, mid, true, threads);
                    clock.lap(name, "expand");
                    mid
                }
                None => &bufs.x,
            };
            let dwc = &block.depthwise;
            let (oh, ow) = dwc.geometry(h, w).out_size();
            let rows = n * oh * ow;
            let dw = bufs.dw.grow(rows * dwc.c);
            dwc.forward(input, (n, h, w), dw, threads);
            clock.lap(name, "depthwise");
            let c_out = block.project.c_out;
            let y = bufs.y.grow(rows * c_out);
            block.project.multiply_dense(rows, dw, y, false, threads);
            let bias = block.project.bias();
            let skip = block.skip.then_some(&bufs.x[..]);
            // A pass of a few microseconds (from 28 × 28 on, at batch 1) runs on this thread
            // alone: a step across the team would cost more than it saves.
            let team = match rows * c_out < SMALL_PASS {
                true => 1,
                false => threads,
            };
            par_rows(team, rows, c_out, y, |first, chunk| {
                add_bias_and_residual(chunk, bias, skip.map(|x| &x[first * c_out..]));
            });
            clock.lap(name, "project");
            std::mem::swap(&mut bufs.x, &mut bufs.y);
            (h, w) = (oh, ow);
        }
        (h, w)
    }

    /// The ImageNet logits (N×1000) of a batch laid out as for [`FastEfficientNetLite0::features`].
    pub fn logits(&self, x: &Tensor) -> Result<Tensor, Error> {
        self.classify_features(&self.features(x)?)
    }

    /// The `_fc` layer alone, as [`EfficientNetLite0::classify_features`].
    pub fn classify_features(&self, features: &Tensor) -> Result<Tensor, Error> {
        Error::check_features(features, FEATURE_DIM)?;
        Ok(self.fc.forward(features)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_nn::VarBuilder;

    /// Sizes whose padding and bands differ: the checkpoint's, odd ones whose last bands and
    /// runs are cut short, and one so small that every window reaches past the image.
    const SIZES: [(usize, usize); 3] = [(224, 224), (97, 131), (9, 5)];

    fn random_net() -> FastEfficientNetLite0 {
        random_net_in(Format::F32)
    }

    /// The network of seeded random weights, its pointwise weights packed in `format`.
    fn random_net_in(format: Format) -> FastEfficientNetLite0 {
        let weights = crate::random_weights::efficientnet_lite0_weights(1).unwrap();
        let vb = VarBuilder::from_tensors(weights.into_iter().collect(), DType::F32, &Device::Cpu);
        let reference = EfficientNetLite0::new_with(vb, BatchNormMode::Folded).unwrap();
        let precision = match format {
            Format::F32 => Precision::F32,
            Format::Bf16 | Format::Bf16Pairs => Precision::Bf16,
        };
        FastEfficientNetLite0::from_reference_as(&reference, precision, format).unwrap()
    }

    /// `n` images of `h` × `w`, in [−1, 1) as a normalized input roughly is.
    fn pixels(n: usize, (h, w): (usize, usize)) -> Vec<f32> {
        let value = |i: usize| (i.wrapping_mul(2_654_435_761) >> 7) % 2000;
        (0..n * 3 * h * w)
            .map(|i| value(i) as f32 / 1000.0 - 1.0)
            .collect()
    }

    fn bits(v: &[f32]) -> Vec<u32> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    /// The features as the network ran before its early blocks were fused: each image's stem,
    /// then every block layer by layer on the whole batch, then the head.
    fn layer_by_layer(
        net: &FastEfficientNetLite0,
        pixels: &[f32],
        (n, h, w): (usize, usize, usize),
        threads: usize,
    ) -> Vec<f32> {
        let clock = &mut Clock::off();
        let mut bufs = Buffers::default();
        let mut batch = Vec::new();
        let mut size = (h, w);
        for one in pixels.chunks_exact(3 * h * w) {
            size = net.stem(one, (h, w), &mut bufs, threads, clock);
            batch.extend_from_slice(&bufs.x[..size.0 * size.1 * net.stem.c_out]);
        }
        bufs.x.grow(batch.len()).copy_from_slice(&batch);
        let size = net.run_blocks(0..net.blocks.len(), n, size, &mut bufs, threads, clock);
        let mut out = vec![0f32; n * FEATURE_DIM];
        net.head_and_pool(n, size, &mut bufs, &mut out, threads, clock);
        out
    }

    /// Block by block, the fused early blocks give the bits of the layer-by-layer ones on the
    /// same input, on one thread (one run of bands an image) and on two and three (runs that
    /// meet inside a band's window).
    #[test]
    fn each_fused_block_gives_the_layer_by_layer_bits() {
        let net = random_net();
        let clock = &mut Clock::off();
        for size in SIZES {
            for threads in [1, 2, 3] {
                let (mut layered, mut fused) = (Buffers::default(), Buffers::default());
                let mut hw = net.stem(&pixels(1, size), size, &mut layered, threads, clock);
                fused.x = layered.x.clone();
                for i in 0..BATCHED_FROM {
                    let want = net.run_blocks(i..i + 1, 1, hw, &mut layered, threads, clock);
                    let got = net.fused_blocks(i..i + 1, hw, &mut fused, threads, clock);
                    assert_eq!(got, want);
                    let len = want.0 * want.1 * net.blocks[i].project.c_out;
                    assert!(
                        bits(&fused.x[..len]) == bits(&layered.x[..len]),
                        "block {i} on {size:?}, {threads} threads"
                    );
                    hw = want;
                }
            }
        }
    }

    /// The whole forward, early blocks fused and each image on its own or on its member of the
    /// team, gives the features of the layer-by-layer pass on the whole batch, with the pointwise
    /// weights in f32 and in either bf16 format.
    #[test]
    fn the_fused_forward_gives_the_layer_by_layer_features() {
        for format in [Format::F32, Format::Bf16, Format::Bf16Pairs] {
            let net = random_net_in(format);
            // The bands are the same in every format: the bf16 ones on the smaller sizes only, which keeps the
            // test short under emulation.
            let sizes = if format == Format::F32 {
                &SIZES[..]
            } else {
                &SIZES[1..]
            };
            for &(h, w) in sizes {
                for n in [1, 3] {
                    let x = pixels(n, (h, w));
                    for threads in [1, 2] {
                        let want = layer_by_layer(&net, &x, (n, h, w), threads);
                        let got = net.features_nchw_on(&x, (n, h, w), threads).unwrap();
                        assert!(
                            bits(&got) == bits(&want),
                            "{format:?}: batch {n} of {h}x{w}, {threads} threads"
                        );
                    }
                }
            }
        }
    }

    /// The bf16 formats, whichever this CPU runs (the portable kernel computes the same products
    /// where it has not the instructions): features within cosine 0.999 of f32's on the parity
    /// fixture's three inputs, with bf16 weights (activations f32) and with bf16 pairs (the
    /// activations rounded to bf16 too, as AVX512_BF16 computes).
    #[test]
    fn both_bf16_formats_keep_a_cosine_of_0_999_to_f32() {
        let x = crate::random_weights::input_batch(1, 3, &Device::Cpu).unwrap();
        let pixels = x.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        super::super::bf16_check::both_formats_keep_a_cosine_of_0_999(FEATURE_DIM, |format| {
            random_net_in(format)
                .features_nchw_on(&pixels, (3, 224, 224), 2)
                .unwrap()
        });
    }
}
