//! Convolutions on NHWC activations as single gemm calls.
//!
//! An activation is a matrix with one row per pixel (image-major, then row, then column) and one
//! column per channel; a [`View`] may be a column slice of a wider matrix, which is how the
//! inception branches write straight into their part of the concatenated output and how the
//! next layer reads it back without a copy.
//!
//! A k×k convolution is `dst[pixels × c_out] = patches[pixels × k·k·c_in] · W[k·k·c_in × c_out]`.
//! For k = 1, stride 1, the patches are the input itself (no im2col). The 7 × 7 stem reads them
//! in place from its zero-padded input ([`Conv::forward_padded`]); elsewhere [`im2col_rows`]
//! gathers them. Either way a patch is in (ky, kx, c) order, the order [`Conv::new`] packs the
//! weights in.

use candle_core::Tensor;

use super::gemm::Format;
use super::gemm::{gemm_runs, Epilogue, GemmStep, Packed, Runs};
use super::team::{self, Parts};
use super::{par_rows, ColumnsMut, RowBands, SendPtr, View};

/// A convolution with its BatchNorm folded in, its weights packed once as the gemm's right-hand
/// matrix.
#[derive(Debug, Clone)]
pub(crate) struct Conv {
    /// `k·k·c_in` rows × `c_out` columns; row `(ky·k + kx)·c_in + c`.
    weight: Packed,
    bias: Vec<f32>,
    pub(crate) c_in: usize,
    pub(crate) c_out: usize,
    pub(crate) kernel: usize,
    pub(crate) stride: usize,
    pub(crate) padding: usize,
    /// ReLU6 in place of ReLU where the bias is added ([`Conv::with_relu6`]).
    relu6: bool,
}

impl Conv {
    /// Packs folded convolutions that read the same input side by side, as one with their
    /// output channels concatenated in the order given, the weights stored in `format`.
    pub(crate) fn new(convs: &[&candle_nn::Conv2d], format: Format) -> candle_core::Result<Self> {
        let first = convs[0];
        let (_, c_in, kernel, _) = first.weight().dims4()?;
        let (stride, padding) = (first.config().stride, first.config().padding);
        let mut weights = Vec::new();
        let mut bias = Vec::new();
        for conv in convs {
            let (c_out, ci, kh, kw) = conv.weight().dims4()?;
            let cfg = conv.config();
            if (ci, kh, kw, cfg.stride, cfg.padding) != (c_in, kernel, kernel, stride, padding) {
                candle_core::bail!("merged convolutions must share their input and geometry");
            }
            // (c_out, c_in, ky, kx) → (ky, kx, c_in, c_out)
            weights.push(conv.weight().permute((2, 3, 1, 0))?.contiguous()?);
            let b = match conv.bias() {
                Some(b) => b.clone(),
                None => Tensor::zeros(c_out, candle_core::DType::F32, conv.weight().device())?,
            };
            bias.extend(b.to_vec1::<f32>()?);
        }
        let weight = Tensor::cat(&weights, 3)?;
        let c_out = bias.len();
        let k = kernel * kernel * c_in;
        Ok(Self {
            weight: Packed::new(&weight.flatten_all()?.to_vec1()?, k, c_out, format),
            bias,
            c_in,
            c_out,
            kernel,
            stride,
            padding,
            relu6: false,
        })
    }

    /// This conv with ReLU6, `min(max(x + b, 0), 6)`, in place of ReLU wherever it applies its
    /// bias and activation.
    pub(crate) fn with_relu6(self) -> Self {
        Self {
            relu6: true,
            ..self
        }
    }

    /// The bias and activation, as the gemm applies them.
    fn epilogue(&self) -> Epilogue<'_> {
        match self.relu6 {
            true => Epilogue::BiasRelu6(&self.bias),
            false => Epilogue::BiasRelu(&self.bias),
        }
    }

    /// Output height and width for an input of `h` × `w`.
    pub(crate) fn out_size(&self, h: usize, w: usize) -> (usize, usize) {
        let o = |len: usize| (len + 2 * self.padding - self.kernel) / self.stride + 1;
        (o(h), o(w))
    }

    /// Whether the input itself is the patch matrix.
    pub(crate) fn is_pointwise(&self) -> bool {
        self.kernel == 1 && self.stride == 1 && self.padding == 0
    }

    /// `dst = relu(src ∗ W + b)` for a pointwise conv: writes `dst`'s `c_out` columns.
    pub(crate) fn forward(
        &self,
        src: &[f32],
        input: View,
        dst: &mut [f32],
        output: View,
        threads: usize,
    ) {
        self.pointwise_step(src, input, ColumnsMut::of(dst, output), threads)
            .run_alone(threads);
    }

    /// [`Conv::forward`] of a pointwise conv into the columns `out`, as the parts of a step.
    pub(crate) fn pointwise_step<'a>(
        &'a self,
        src: &'a [f32],
        input: View,
        out: ColumnsMut<'a>,
        threads: usize,
    ) -> GemmStep<'a> {
        let output = out.view;
        assert!(self.is_pointwise(), "a pointwise conv");
        assert_eq!(input.c, self.c_in, "conv input channels");
        assert_eq!((output.n, output.h, output.w), (input.n, input.h, input.w));
        let (lhs, epilogue) = (&src[input.offset..], self.epilogue());
        GemmStep::on_columns(lhs, input.stride, &self.weight, out, epilogue, threads)
    }

    /// `dst = relu(src ∗ W + b)` for a conv whose dense input `padded` already has its zero
    /// border ([`nchw_to_nhwc`] writes one), `padding` pixels wide on every side. Each output
    /// row is one gemm that reads its patches in place: the patch of pixel `x` is `kernel` runs
    /// of `kernel · c_in` floats (a kernel row each), the padded image's row stride apart, and
    /// the next pixel's starts `stride · c_in` floats on; no patch matrix is gathered, and each
    /// pixel's sums are those of the gathered patch, in the same order. The rows are shared out
    /// among the threads.
    pub(crate) fn forward_padded(
        &self,
        src: &[f32],
        padded: View,
        dst: &mut [f32],
        output: View,
        threads: usize,
    ) {
        assert_eq!(
            (padded.c, padded.stride),
            (self.c_in, self.c_in),
            "dense conv input"
        );
        let (h, w) = (padded.h - 2 * self.padding, padded.w - 2 * self.padding);
        let (oh, ow) = self.out_size(h, w);
        assert_eq!((output.n, output.h, output.w), (padded.n, oh, ow));
        self.forward_in_place(src, padded, dst, output, threads);
    }

    /// [`Conv::forward_padded`] on an input whose border (of any width on each side: the
    /// asymmetric "same" padding of a strided conv, say) the caller chose: output pixel `(y, x)`
    /// reads the padded input's window at `(y·stride, x·stride)`, which must lie inside it.
    pub(crate) fn forward_in_place(
        &self,
        src: &[f32],
        padded: View,
        dst: &mut [f32],
        output: View,
        threads: usize,
    ) {
        assert_eq!(
            (padded.c, padded.stride),
            (self.c_in, self.c_in),
            "dense conv input"
        );
        assert!(
            output.n == padded.n
                && (output.h - 1) * self.stride + self.kernel <= padded.h
                && (output.w - 1) * self.stride + self.kernel <= padded.w,
            "the windows of {output:?} inside {padded:?}"
        );
        assert_eq!(
            (output.c, output.stride),
            (self.c_out, self.c_out),
            "dense conv output"
        );
        let runs = Runs {
            len: self.kernel * self.c_in,
            stride: padded.w * self.c_in,
        };
        let lda = self.stride * self.c_in;
        let row = output.w * self.c_out;
        let dst = SendPtr(dst[..output.len()].as_mut_ptr());
        team::run_parts(threads, output.n * output.h, |_, r| {
            let (b, y) = (r / output.h, r % output.h);
            let a = &src[padded.at(b, y * self.stride, 0)..];
            // SAFETY: the parts are the output's rows, each written by one part only, and `dst`
            // is borrowed mutably for the whole call.
            let c = unsafe { std::slice::from_raw_parts_mut(dst.get().add(r * row), row) };
            let epilogue = self.epilogue();
            gemm_runs(
                output.w,
                a,
                lda,
                runs,
                &self.weight,
                c,
                self.c_out,
                epilogue,
            );
        });
    }

    /// The folded bias, one per output channel.
    pub(crate) fn bias(&self) -> &[f32] {
        &self.bias
    }

    /// `dst = a · W`, then `+ b` and ReLU (ReLU6, [`Conv::with_relu6`]) if `relu`, for `rows` dense rows of `patch_len()`
    /// floats in `a` into `rows` dense rows of `c_out` in `dst`: a pointwise conv on a dense
    /// activation, or any conv on the patches its caller gathered. Without `relu` the bias is
    /// left to the caller, which adds it in its own pass (with a residual, say).
    pub(crate) fn multiply_dense(
        &self,
        rows: usize,
        a: &[f32],
        dst: &mut [f32],
        relu: bool,
        threads: usize,
    ) {
        let epilogue = match relu {
            true => self.epilogue(),
            false => Epilogue::None,
        };
        let (k, n) = (self.patch_len(), self.c_out);
        GemmStep::new(
            rows,
            &a[..rows * k],
            k,
            &self.weight,
            &mut dst[..rows * n],
            n,
            epilogue,
            threads,
        )
        .run_alone(threads);
    }

    /// Floats of one pixel's patch: a row of the patch matrix.
    pub(crate) fn patch_len(&self) -> usize {
        self.kernel * self.kernel * self.c_in
    }

    /// Gathers every patch of `input` (in `src`) into `col`, for [`Conv::multiply_step`], as the
    /// parts of a step: the two halves of [`Conv::forward`] for a conv whose input and output are
    /// columns of one matrix.
    pub(crate) fn gather_step<'a>(
        &self,
        src: &'a [f32],
        input: View,
        col: &'a mut [f32],
        threads: usize,
    ) -> impl Parts + 'a {
        let (oh, ow) = self.out_size(input.h, input.w);
        let (rows, k) = (input.n * oh * ow, self.patch_len());
        let geometry = (self.kernel, self.stride, self.padding);
        RowBands::new(
            threads,
            rows,
            k,
            &mut col[..rows * k],
            move |first, chunk| im2col_rows(src, input, geometry, first, chunk),
        )
    }

    /// `out = relu(patches · W + b)` on the patches [`Conv::gather_step`] wrote, as the parts of
    /// a step.
    pub(crate) fn multiply_step<'a>(
        &'a self,
        col: &'a [f32],
        out: ColumnsMut<'a>,
        threads: usize,
    ) -> GemmStep<'a> {
        let epilogue = self.epilogue();
        GemmStep::on_columns(col, self.patch_len(), &self.weight, out, epilogue, threads)
    }
}

/// Gathers the k×k patches of `src` (zero outside the image) for the output pixels `first..`
/// into `chunk`, one row of `k·k·c` floats per pixel, in (ky, kx, c) order. On a dense input the
/// pixels of a kernel row are adjacent, so each kernel row is one copy.
fn im2col_rows(
    src: &[f32],
    input: View,
    (kernel, stride, padding): (usize, usize, usize),
    first: usize,
    chunk: &mut [f32],
) {
    let out = |len: usize| (len + 2 * padding - kernel) / stride + 1;
    let (oh, ow) = (out(input.h), out(input.w));
    let c = input.c;
    let k = kernel * kernel * c;
    let dense = input.stride == c;
    for (i, patch) in chunk.chunks_exact_mut(k).enumerate() {
        let p = first + i;
        let (b, oy, ox) = (p / (oh * ow), p / ow % oh, p % ow);
        // The kernel columns that land inside the image: kx0..kx1.
        let left = ox * stride;
        let kx0 = padding.saturating_sub(left);
        let kx1 = (input.w + padding).saturating_sub(left).min(kernel);
        for ky in 0..kernel {
            let iy = (oy * stride + ky).wrapping_sub(padding);
            let line = &mut patch[ky * kernel * c..(ky + 1) * kernel * c];
            if iy >= input.h || kx0 >= kx1 {
                line.fill(0.0);
                continue;
            }
            // Most kernel rows lie inside the image: no call to memset for nothing.
            if kx0 > 0 {
                line[..kx0 * c].fill(0.0);
            }
            if kx1 < kernel {
                line[kx1 * c..].fill(0.0);
            }
            let ix0 = left + kx0 - padding;
            if dense {
                let at = input.at(b, iy, ix0);
                line[kx0 * c..kx1 * c].copy_from_slice(&src[at..at + (kx1 - kx0) * c]);
            } else {
                for (j, to) in line[kx0 * c..kx1 * c].chunks_exact_mut(c).enumerate() {
                    let at = input.at(b, iy, ix0 + j);
                    to.copy_from_slice(&src[at..at + c]);
                }
            }
        }
    }
}

/// An N×C×H×W (NCHW) batch to a dense NHWC one with a zero border `padding` pixels wide (`out`
/// is the bordered view: `h + 2·padding` rows of `w + 2·padding` pixels), applying the
/// per-channel affine map `x·scale + shift` on the way (`transform_input`), so the first layer
/// needs one pass for all three.
pub(crate) fn nchw_to_nhwc(
    src: &[f32],
    scale_shift: (&[f32], &[f32]),
    out: View,
    padding: usize,
    dst: &mut [f32],
    threads: usize,
) {
    let size = (out.h - 2 * padding, out.w - 2 * padding);
    nchw_to_nhwc_at(
        src,
        scale_shift,
        out,
        (padding, padding),
        size,
        dst,
        threads,
    );
}

/// [`nchw_to_nhwc`] with a border of its own width on each side: the `h` × `w` images start at
/// row `top`, column `left` of `out`, and the rest of `out` is zero.
pub(crate) fn nchw_to_nhwc_at(
    src: &[f32],
    (scale, shift): (&[f32], &[f32]),
    out: View,
    (top, left): (usize, usize),
    (h, w): (usize, usize),
    dst: &mut [f32],
    threads: usize,
) {
    let c = out.c;
    assert!(
        top + h <= out.h && left + w <= out.w,
        "the images inside {out:?}"
    );
    par_rows(
        threads,
        out.n * out.h,
        out.w * c,
        &mut dst[..out.len()],
        |first, chunk| {
            for (i, row) in chunk.chunks_exact_mut(out.w * c).enumerate() {
                let (b, y) = ((first + i) / out.h, (first + i) % out.h);
                let Some(y) = y.checked_sub(top).filter(|&y| y < h) else {
                    row.fill(0.0);
                    continue;
                };
                row[..left * c].fill(0.0);
                row[(left + w) * c..].fill(0.0);
                let inside = &mut row[left * c..(left + w) * c];
                for ch in 0..c {
                    let line = &src[((b * c + ch) * h + y) * w..][..w];
                    for (x, v) in line.iter().enumerate() {
                        inside[x * c + ch] = v * scale[ch] + shift[ch];
                    }
                }
            }
        },
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Module};
    use candle_nn::{Conv2d, Conv2dConfig};

    fn conv2d(
        weight: &[f32],
        shape: (usize, usize, usize, usize),
        bias: &[f32],
        padding: usize,
    ) -> Conv2d {
        let w = Tensor::from_slice(weight, shape, &Device::Cpu).unwrap();
        let b = Tensor::from_slice(bias, bias.len(), &Device::Cpu).unwrap();
        let config = Conv2dConfig {
            padding,
            ..Default::default()
        };
        Conv2d::new(w, Some(b), config)
    }

    /// `x` (N×C×H×W) in NHWC with a zero border `padding` pixels wide, as the stem reads it.
    fn padded(
        x: &[f32],
        (n, c, h, w): (usize, usize, usize, usize),
        padding: usize,
    ) -> (Vec<f32>, View) {
        let view = View::dense(n, h + 2 * padding, w + 2 * padding, c);
        let mut out = vec![f32::NAN; view.len()];
        let (one, zero) = (vec![1.0; c], vec![0.0; c]);
        nchw_to_nhwc(x, (&one, &zero), view, padding, &mut out, 1);
        (out, view)
    }

    /// A 7 × 7, stride-2 conv (the stem's shape, with 70 output channels: two full panels and a
    /// short one) on two images whose output rows are longer than a tile, on one thread and on
    /// two: within 1e-5 of candle's conv2d + ReLU, and the same bits as the gemm of the gathered
    /// patch matrix.
    #[test]
    fn the_padded_stem_matches_candle_and_the_gathered_patches_bit_for_bit() {
        let (c_in, c_out, k) = (3, 70, 7);
        let wave = |i: usize, f: f32| (i as f32 * f).sin() * 0.5;
        let weight: Vec<f32> = (0..c_out * c_in * k * k).map(|i| wave(i, 0.37)).collect();
        let bias: Vec<f32> = (0..c_out).map(|i| wave(i, 1.3)).collect();
        let w = Tensor::from_slice(&weight, (c_out, c_in, k, k), &Device::Cpu).unwrap();
        let b = Tensor::from_slice(&bias, c_out, &Device::Cpu).unwrap();
        let config = Conv2dConfig {
            padding: 3,
            stride: 2,
            ..Default::default()
        };
        let candle = Conv2d::new(w, Some(b), config);
        let conv = Conv::new(&[&candle], Format::F32).unwrap();
        let (n, h, wd) = (2, 45, 39);
        let x_nchw: Vec<f32> = (0..n * c_in * h * wd).map(|i| wave(i, 0.071)).collect();
        let x = Tensor::from_slice(&x_nchw, (n, c_in, h, wd), &Device::Cpu).unwrap();
        let expected = candle.forward(&x).unwrap().relu().unwrap();
        // N x C x H x W -> N x H x W x C, as the fast path stores both.
        let nhwc = |t: &Tensor| {
            t.permute((0, 2, 3, 1))
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap()
        };
        let (expected, x) = (nhwc(&expected), nhwc(&x));
        let (oh, ow) = conv.out_size(h, wd);
        assert_eq!((oh, ow), (23, 20));
        let out = View::dense(n, oh, ow, c_out);
        let input = View::dense(n, h, wd, c_in);
        let mut patches = vec![0.0; out.pixels() * conv.patch_len()];
        im2col_rows(&x, input, (k, 2, 3), 0, &mut patches);
        let mut gathered = vec![f32::NAN; out.len()];
        let epilogue = conv.epilogue();
        let lda = conv.patch_len();
        GemmStep::new(
            out.pixels(),
            &patches,
            lda,
            &conv.weight,
            &mut gathered,
            c_out,
            epilogue,
            1,
        )
        .run_alone(1);
        let (src, view) = padded(&x_nchw, (n, c_in, h, wd), 3);
        for threads in [1, 2] {
            let mut y = vec![f32::NAN; out.len()];
            conv.forward_padded(&src, view, &mut y, out, threads);
            for (i, (a, b)) in y.iter().zip(&expected).enumerate() {
                assert!(
                    (a - b).abs() < 1e-5,
                    "{threads} threads, value {i}: {a} vs {b}"
                );
            }
            let bits = |y: &[f32]| y.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&y), bits(&gathered), "{threads} threads");
        }
    }

    #[test]
    fn im2col_gathers_zero_padded_patches_in_ky_kx_c_order() {
        // One 2x2 image, 1 channel: a b / c d = 1 2 / 3 4; 3x3 kernel, padding 1.
        // Pixel (0,0): ky=0 is above the image; ky=1 → 0 a b; ky=2 → 0 c d.
        let x = [1.0, 2.0, 3.0, 4.0];
        let mut col = vec![f32::NAN; 4 * 9];
        im2col_rows(&x, View::dense(1, 2, 2, 1), (3, 1, 1), 0, &mut col);
        assert_eq!(&col[..9], [0.0, 0.0, 0.0, 0.0, 1.0, 2.0, 0.0, 3.0, 4.0]);
        // Pixel (1,1): ky=0 → a b 0; ky=1 → c d 0; ky=2 below the image.
        assert_eq!(&col[27..], [1.0, 2.0, 0.0, 3.0, 4.0, 0.0, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn im2col_with_stride_2_clips_each_kernel_row_to_the_image() {
        // One 3x3 image, 1 channel, 1..9; kernel 3, stride 2, padding 1 → 2x2 outputs centred
        // on input pixels (0,0), (0,2), (2,0), (2,2).
        let x: Vec<f32> = (1..=9).map(|v| v as f32).collect();
        let mut col = vec![f32::NAN; 4 * 9];
        im2col_rows(&x, View::dense(1, 3, 3, 1), (3, 2, 1), 0, &mut col);
        assert_eq!(&col[..9], [0.0, 0.0, 0.0, 0.0, 1.0, 2.0, 0.0, 4.0, 5.0]);
        assert_eq!(&col[9..18], [0.0, 0.0, 0.0, 2.0, 3.0, 0.0, 5.0, 6.0, 0.0]);
        assert_eq!(&col[27..], [5.0, 6.0, 0.0, 8.0, 9.0, 0.0, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn nchw_to_nhwc_applies_the_per_channel_affine_map_inside_a_zero_border() {
        // Channels 1 2 / 3 4 and 5 6 / 7 8; scale (2, 1), shift (0, 10):
        // pixel (y, x) = (2·c0, c1 + 10).
        let x = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0];
        let affine: (&[f32], &[f32]) = (&[2.0, 1.0], &[0.0, 10.0]);
        let mut y = vec![f32::NAN; 8];
        nchw_to_nhwc(&x, affine, View::dense(1, 2, 2, 2), 0, &mut y, 1);
        assert_eq!(y, [2.0, 15.0, 4.0, 16.0, 6.0, 17.0, 8.0, 18.0]);
        // The same inside a border of one pixel: 4 × 4 pixels, the middle 2 × 2 as above.
        let mut y = vec![f32::NAN; 32];
        nchw_to_nhwc(&x, affine, View::dense(1, 4, 4, 2), 1, &mut y, 2);
        let mut want = [0.0; 32];
        want[10..14].copy_from_slice(&[2.0, 15.0, 4.0, 16.0]);
        want[18..22].copy_from_slice(&[6.0, 17.0, 8.0, 18.0]);
        assert_eq!(y, want);
        // "Same" padding at stride 2, (0, 1) on both axes: 3 × 3 pixels, the image at the top
        // left, the last row and column zero.
        let mut y = vec![f32::NAN; 18];
        let out = View::dense(1, 3, 3, 2);
        nchw_to_nhwc_at(&x, affine, out, (0, 0), (2, 2), &mut y, 2);
        let mut want = [0.0; 18];
        want[..4].copy_from_slice(&[2.0, 15.0, 4.0, 16.0]);
        want[6..10].copy_from_slice(&[6.0, 17.0, 8.0, 18.0]);
        assert_eq!(y, want);
    }

    /// A 3×3 conv at stride 2 read in place from an input padded only at the bottom and right
    /// (TensorFlow's "same" padding of a 2 × 2 image: (0, 1)), as EfficientNet-Lite0's stem runs:
    /// the one output pixel's window is the image and its zero border. Input 1 2 / 3 4, kernel
    /// 1..9 (row-major), bias −10, ReLU6: 1·1 + 2·2 + 3·4 + 4·5 = 37 → 27 → 6; with ReLU, 27.
    #[test]
    fn a_conv_reads_its_windows_in_place_inside_an_uneven_border() {
        let w: Vec<f32> = (1..=9).map(|v| v as f32).collect();
        let mut conv = conv2d(&w, (1, 1, 3, 3), &[-10.0], 0);
        conv = Conv2d::new(
            conv.weight().clone(),
            conv.bias().cloned(),
            Conv2dConfig {
                stride: 2,
                ..Default::default()
            },
        );
        let padded = View::dense(1, 3, 3, 1);
        let mut x = vec![f32::NAN; 9];
        nchw_to_nhwc_at(
            &[1.0, 2.0, 3.0, 4.0],
            (&[1.0], &[0.0]),
            padded,
            (0, 0),
            (2, 2),
            &mut x,
            1,
        );
        let out = View::dense(1, 1, 1, 1);
        for (relu6, want) in [(false, 27.0), (true, 6.0)] {
            let mut conv = Conv::new(&[&conv], Format::F32).unwrap();
            if relu6 {
                conv = conv.with_relu6();
            }
            let mut y = [f32::NAN];
            conv.forward_in_place(&x, padded, &mut y, out, 1);
            assert_eq!(y, [want], "ReLU6: {relu6}");
        }
    }

    #[test]
    fn a_3x3_conv_with_bias_and_relu_by_hand() {
        // Input 2x2, 1 channel: 1 2 / 3 4. Kernel (row-major) 1..9, bias -20, padding 1.
        // Output (0,0): patch 0 0 0 / 0 1 2 / 0 3 4 → 5·1 + 6·2 + 8·3 + 9·4 = 77 → 77 − 20 = 57.
        // Output (0,1): patch 0 0 0 / 1 2 0 / 3 4 0 → 4·1 + 5·2 + 7·3 + 8·4 = 67 → 47.
        // Output (1,0): patch 0 1 2 / 0 3 4 / 0 0 0 → 2·1 + 3·2 + 5·3 + 6·4 = 47 → 27.
        // Output (1,1): patch 1 2 0 / 3 4 0 / 0 0 0 → 1·1 + 2·2 + 4·3 + 5·4 = 37 → 17.
        // A second output channel, kernel all −1, bias 0: −10 everywhere → ReLU → 0.
        let mut w: Vec<f32> = (1..=9).map(|v| v as f32).collect();
        w.extend([-1.0; 9]);
        let conv = Conv::new(&[&conv2d(&w, (2, 1, 3, 3), &[-20.0, 0.0], 1)], Format::F32).unwrap();
        let (x, input) = padded(&[1.0, 2.0, 3.0, 4.0], (1, 1, 2, 2), 1);
        let out = View::dense(1, 2, 2, 2);
        let mut y = vec![f32::NAN; out.len()];
        conv.forward_padded(&x, input, &mut y, out, 1);
        assert_eq!(y, [57.0, 0.0, 47.0, 0.0, 27.0, 0.0, 17.0, 0.0]);
    }

    #[test]
    fn merged_pointwise_convs_write_only_their_columns_of_a_wider_output() {
        // Two 1x1 convs of a 2-channel input (p, q): u = p + 2q + 1 and v = 3p − q − 1,
        // merged into one gemm writing columns 1..3 of a 4-wide output; columns 0 and 3 keep
        // their 7s. Pixel (1, 2): u = 6, v = 0 (ReLU of 0). Pixel (−1, 1): u = 2, v = max(−5, 0).
        let u = conv2d(&[1.0, 2.0], (1, 2, 1, 1), &[1.0], 0);
        let v = conv2d(&[3.0, -1.0], (1, 2, 1, 1), &[-1.0], 0);
        let conv = Conv::new(&[&u, &v], Format::F32).unwrap();
        assert_eq!(conv.c_out, 2);
        let x = [1.0, 2.0, -1.0, 1.0];
        let mut y = vec![7.0; 8];
        let out = View {
            stride: 4,
            ..View::dense(1, 1, 2, 4)
        }
        .columns(1, 2);
        conv.forward(&x, View::dense(1, 1, 2, 2), &mut y, out, 1);
        assert_eq!(y, [7.0, 6.0, 0.0, 7.0, 7.0, 2.0, 0.0, 7.0]);
    }
}
