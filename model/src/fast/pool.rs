//! Pooling on NHWC activations: every window is a handful of contiguous channel rows, so the
//! max runs across channels in SIMD lanes.

use super::{par_rows, View};
use crate::googlenet::ceil_mode_output_len;

/// The output view of [`max_pool`] on `input`: PyTorch's `MaxPool2d(kernel, stride, padding,
/// ceil_mode=True)` sizes, stored contiguously.
pub(crate) fn max_pool_view(
    input: View,
    kernel: usize,
    stride: usize,
    padding: usize,
) -> candle_core::Result<View> {
    Ok(View::dense(
        input.n,
        ceil_mode_output_len(input.h, kernel, stride, padding)?,
        ceil_mode_output_len(input.w, kernel, stride, padding)?,
        input.c,
    ))
}

/// `MaxPool2d(kernel, stride, padding, ceil_mode=True)` of `src` into the dense `dst`.
///
/// Each window is clipped to the image instead of padding with −∞; the two agree because
/// ceil mode never lets a window start in the padding (see [`ceil_mode_output_len`]), so every
/// clipped window keeps at least one pixel.
pub(crate) fn max_pool(
    src: &[f32],
    input: View,
    (kernel, stride, padding): (usize, usize, usize),
    dst: &mut [f32],
    output: View,
    threads: usize,
) {
    let c = input.c;
    let (oh, ow) = (output.h, output.w);
    let window = |o: usize, len: usize| {
        let start = (o * stride).saturating_sub(padding);
        let end = (o * stride + kernel - padding).min(len);
        start..end
    };
    par_rows(
        threads,
        output.pixels(),
        c,
        &mut dst[..output.pixels() * c],
        |first, chunk| {
            for (i, out) in chunk.chunks_exact_mut(c).enumerate() {
                let p = first + i;
                let (b, oy, ox) = (p / (oh * ow), p / ow % oh, p % ow);
                let (ys, xs) = (window(oy, input.h), window(ox, input.w));
                let at = input.at(b, ys.start, xs.start);
                out.copy_from_slice(&src[at..at + c]);
                for y in ys {
                    for x in xs.clone() {
                        let at = input.at(b, y, x);
                        max_into(out, &src[at..at + c]);
                    }
                }
            }
        },
    );
}

simd_dispatch! {
    /// `out = max(out, x)` elementwise.
    fn max_into(out: &mut [f32], x: &[f32]) {
        for (o, v) in out.iter_mut().zip(x) {
            *o = o.max(*v);
        }
    }
}

/// `AdaptiveAvgPool2d((1, 1))` and flatten: the mean over each image's pixels, n × c.
pub(crate) fn global_avg_pool(src: &[f32], input: View, dst: &mut [f32]) {
    let c = input.c;
    let inv = 1.0 / (input.h * input.w) as f32;
    for (b, out) in dst.chunks_exact_mut(c).enumerate().take(input.n) {
        out.fill(0.0);
        for y in 0..input.h {
            for x in 0..input.w {
                let at = input.at(b, y, x);
                add_into(out, &src[at..at + c]);
            }
        }
        out.iter_mut().for_each(|v| *v *= inv);
    }
}

simd_dispatch! {
    /// `out += x` elementwise.
    fn add_into(out: &mut [f32], x: &[f32]) {
        for (o, v) in out.iter_mut().zip(x) {
            *o += v;
        }
    }
}
