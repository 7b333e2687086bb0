//! Pooling on NHWC activations: every window is a handful of contiguous channel rows, so the
//! max runs across channels in SIMD lanes. It is [`Vector::max`], one `maxps` a vector:
//! `f32::max` also picks the number out of a NaN pair, which costs two more instructions a
//! vector. No NaN reaches a pool: every one follows a ReLU, which maps NaN to 0.

use super::team::Parts;
use super::vector::Vector;
use super::{RowBands, View};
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
    geometry: (usize, usize, usize),
    dst: &mut [f32],
    output: View,
    threads: usize,
) {
    max_pool_step(src, input, geometry, dst, output, threads).run_alone(threads);
}

/// [`max_pool`] as the parts of a step.
pub(crate) fn max_pool_step<'a>(
    src: &'a [f32],
    input: View,
    geometry: (usize, usize, usize),
    dst: &'a mut [f32],
    output: View,
    threads: usize,
) -> impl Parts + 'a {
    let len = output.pixels() * input.c;
    RowBands::new(
        threads,
        output.pixels(),
        input.c,
        &mut dst[..len],
        move |first, chunk| max_pool_band(src, input, geometry, output, first, chunk),
    )
}

/// Channels [`max_pool_band`] keeps the max of in registers at a time: four AVX-512 registers.
const BLOCK: usize = 64;

simd_dispatch! {
    /// The output pixels `first ..` of [`max_pool`] that `chunk` holds.
    fn max_pool_band(
        src: &[f32],
        input: View,
        geometry: (usize, usize, usize),
        output: View,
        first: usize,
        chunk: &mut [f32]
    ) {
        let (kernel, stride, padding) = geometry;
        let c = input.c;
        let (oh, ow) = (output.h, output.w);
        let window = |o: usize, len: usize| {
            let start = (o * stride).saturating_sub(padding);
            let end = (o * stride + kernel - padding).min(len);
            start..end
        };
        // The first pixel's place by division, the others' by counting on from it.
        let (mut b, mut oy, mut ox) = (first / (oh * ow), first / ow % oh, first % ow);
        for out in chunk.chunks_exact_mut(c) {
            let (ys, xs) = (window(oy, input.h), window(ox, input.w));
            // 64 channels at a time, their max kept in registers over the window, then the rest
            // in place.
            let mut blocks = out.chunks_exact_mut(BLOCK);
            for (j, out) in blocks.by_ref().enumerate() {
                let mut max = [f32::NEG_INFINITY; BLOCK];
                for y in ys.clone() {
                    for x in xs.clone() {
                        let at = input.at(b, y, x) + j * BLOCK;
                        let v: &[f32; BLOCK] = src[at..at + BLOCK].try_into().expect("a block");
                        for (m, &v) in max.iter_mut().zip(v) {
                            *m = Vector::max(*m, v);
                        }
                    }
                }
                out.copy_from_slice(&max);
            }
            // The rest, if any (a copy of nothing would still be a call to memcpy).
            let rest = blocks.into_remainder();
            if !rest.is_empty() {
                let (done, left) = (c - rest.len(), rest.len());
                let at = input.at(b, ys.start, xs.start) + done;
                rest.copy_from_slice(&src[at..at + left]);
                for y in ys {
                    for x in xs.clone() {
                        let at = input.at(b, y, x) + done;
                        for (o, &v) in rest.iter_mut().zip(&src[at..at + left]) {
                            *o = Vector::max(*o, v);
                        }
                    }
                }
            }
            ox += 1;
            if ox == ow {
                (ox, oy) = (0, oy + 1);
                if oy == oh {
                    (oy, b) = (0, b + 1);
                }
            }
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

#[cfg(test)]
mod tests {
    use super::*;

    fn pool(x: &[f32], input: View, geometry: (usize, usize, usize)) -> Vec<f32> {
        let out = max_pool_view(input, geometry.0, geometry.1, geometry.2).unwrap();
        let mut dst = vec![f32::NAN; out.len()];
        max_pool(x, input, geometry, &mut dst, out, 1);
        dst
    }

    #[test]
    fn ceil_mode_keeps_the_partial_window_and_padding_never_wins() {
        // All values ≤ 0, so zero padding would show as 0 in the partial windows.
        //   -0  -1  -2  -3
        //   -4  -5  -6  -7        3x3 windows, stride 2: rows/cols {0,1,2} and {2,3}
        //   -8  -9 -10 -11
        //  -12 -13 -14 -15
        let x: Vec<f32> = (0..16).map(|v| -(v as f32)).collect();
        let y = pool(&x, View::dense(1, 4, 4, 1), (3, 2, 0));
        assert_eq!(y, [0.0, -2.0, -8.0, -10.0]);
    }

    #[test]
    fn inception_branch4_pool_on_a_column_view_of_two_channels() {
        // Channel 0, 3x3 windows, stride 1, padding 1:
        //   1 5 2        max over rows y-1..=y+1, cols x-1..=x+1 clipped to the image:
        //   0 3 0        5 5 5
        //   4 0 6        5 6 6
        //                4 6 6
        // Channel 1 is channel 0 turned by 180°; the windows are symmetric, so its result is
        // the one above turned by 180°.
        let c0 = [1.0, 5.0, 2.0, 0.0, 3.0, 0.0, 4.0, 0.0, 6.0];
        // Stored with a row stride of 3 floats and the two channels at columns 1..3, as a
        // block output's column slice is; column 0 is junk that must never be read.
        let mut x = Vec::new();
        for v in c0 {
            x.extend([99.0, v, 0.0]);
        }
        for (i, &v) in c0.iter().rev().enumerate() {
            x[3 * i + 2] = v;
        }
        let input = View {
            stride: 3,
            offset: 1,
            ..View::dense(1, 3, 3, 2)
        };
        let y = pool(&x, input, (3, 1, 1));
        let ch0: Vec<f32> = y.iter().step_by(2).copied().collect();
        let ch1: Vec<f32> = y.iter().skip(1).step_by(2).copied().collect();
        assert_eq!(ch0, [5.0, 5.0, 5.0, 5.0, 6.0, 6.0, 4.0, 6.0, 6.0]);
        assert_eq!(ch1, [6.0, 6.0, 4.0, 6.0, 6.0, 5.0, 5.0, 5.0, 5.0]);
    }

    #[test]
    fn every_channel_of_many_matches_the_definition_on_any_band() {
        // 83 channels: a block of 64 in registers, then 19 one by one. Two 7 × 9 images,
        // stored with 2 floats after each pixel's channels; 1 to 3 threads, so that bands start
        // and end inside output rows. The values are all different, so any wrong window shows.
        let (n, h, w, c) = (2, 7, 9, 83);
        let input = View {
            stride: c + 2,
            ..View::dense(n, h, w, c)
        };
        let x: Vec<f32> = (0..input.pixels() * input.stride)
            .map(|i| (i * 7919 % 10007) as f32 - 5000.0)
            .collect();
        for geometry in [(3, 1, 1), (3, 2, 0), (2, 2, 0)] {
            let (kernel, stride, padding) = geometry;
            let out = max_pool_view(input, kernel, stride, padding).unwrap();
            for threads in [1, 2, 3] {
                let mut y = vec![f32::NAN; out.len()];
                max_pool(&x, input, geometry, &mut y, out, threads);
                for (b, oy, ox, ch) in (0..n).flat_map(|b| {
                    (0..out.h).flat_map(move |oy| {
                        (0..out.w).flat_map(move |ox| (0..c).map(move |ch| (b, oy, ox, ch)))
                    })
                }) {
                    let window = |o: usize, len: usize| {
                        (o * stride).saturating_sub(padding)
                            ..(o * stride + kernel - padding).min(len)
                    };
                    let want = window(oy, h)
                        .flat_map(|iy| window(ox, w).map(move |ix| (iy, ix)))
                        .map(|(iy, ix)| x[input.at(b, iy, ix) + ch])
                        .fold(f32::NEG_INFINITY, f32::max);
                    assert_eq!(
                        y[out.at(b, oy, ox) + ch],
                        want,
                        "{geometry:?}, {threads} threads, image {b} ({oy},{ox}) channel {ch}"
                    );
                }
            }
        }
    }

    #[test]
    fn global_average_is_the_mean_of_each_images_pixels() {
        // 2 images of 1x2 pixels, 2 channels: image 0 (1,10),(3,30) → (2, 20); image 1
        // (-1,0),(1,4) → (0, 2).
        let x = [1.0, 10.0, 3.0, 30.0, -1.0, 0.0, 1.0, 4.0];
        let mut y = [f32::NAN; 4];
        global_avg_pool(&x, View::dense(2, 1, 2, 2), &mut y);
        assert_eq!(y, [2.0, 20.0, 0.0, 2.0]);
    }
}
