//! EfficientNet-Lite0's depthwise convolutions on NHWC activations: one k×k filter per channel
//! (k = 3 or 5), at stride 1 or 2, with TensorFlow's "same" padding, and the folded BatchNorm's
//! bias and ReLU6 after it:
//!
//! ```text
//! dst[b, oy, ox, ch] = min(max(bias[ch] + Σ_{ky, kx} src[b, oy·s + ky − top, ox·s + kx − left, ch]
//!                                                    · taps[(ky·k + kx)·c + ch], 0), 6)
//! ```
//!
//! the sum over the taps inside the image, in (ky, kx) order, each product rounded and then added
//! (no fused multiply-add), so every kind of vector gives the same bits as [`reference`].
//!
//! A layer does k² multiply-adds per value it reads: it is bound by memory, not arithmetic. The
//! channels of a pixel are contiguous in NHWC, so they sit in a vector's lanes: for each block
//! of a vector's channels the k² taps are loaded once per output row and kept in registers
//! while the row's pixels pass; a window that lies wholly inside the image (all but the first and
//! last pixels of a row) runs without bounds checks. The channels left over from the last full
//! vector (none in the network, whose widths are multiples of 16) run one at a time. The
//! kernel is compiled for AVX-512, AVX2 and the baseline (NEON on aarch64) and chosen at run
//! time as the other element-wise loops are ([`crate::cpu`]).

use super::vector::{Lanes, Vector};

/// ReLU6's upper bound.
const SIX: f32 = 6.0;

/// The shape of one depthwise layer's work: an `h` × `w` input of `c` channels, a `kernel` ×
/// `kernel` filter at `stride`, and the "same" padding's top and left rows and columns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Geometry {
    pub(crate) h: usize,
    pub(crate) w: usize,
    pub(crate) c: usize,
    pub(crate) kernel: usize,
    pub(crate) stride: usize,
    pub(crate) top: usize,
    pub(crate) left: usize,
}

impl Geometry {
    /// Output height and width: ⌈h / stride⌉ × ⌈w / stride⌉, as "same" padding gives.
    pub(crate) fn out_size(&self) -> (usize, usize) {
        (self.h.div_ceil(self.stride), self.w.div_ceil(self.stride))
    }
}

#[cfg(test)]
/// The definition, one float at a time: output rows `first .. first + rows` of the batch (row
/// `b·oh + oy`) into `dst`, `rows` × ow × c floats; `src` holds the whole batch.
pub(crate) fn reference(
    src: &[f32],
    g: Geometry,
    (taps, bias): (&[f32], &[f32]),
    first: usize,
    dst: &mut [f32],
) {
    let (oh, ow) = g.out_size();
    let (k, c) = (g.kernel, g.c);
    let min = |a: f32, b: f32| if a < b { a } else { b };
    let max = |a: f32, b: f32| if a > b { a } else { b };
    for (i, row) in dst.chunks_exact_mut(ow * c).enumerate() {
        let (b, oy) = ((first + i) / oh, (first + i) % oh);
        for (ox, out) in row.chunks_exact_mut(c).enumerate() {
            for (ch, o) in out.iter_mut().enumerate() {
                let mut acc = bias[ch];
                for ky in 0..k {
                    let iy = (oy * g.stride + ky).wrapping_sub(g.top);
                    for kx in 0..k {
                        let ix = (ox * g.stride + kx).wrapping_sub(g.left);
                        if iy < g.h && ix < g.w {
                            let x = src[((b * g.h + iy) * g.w + ix) * c + ch];
                            acc += x * taps[(ky * k + kx) * c + ch];
                        }
                    }
                }
                *o = min(max(acc, 0.0), SIX);
            }
        }
    }
}

/// [`reference`]'s function on the best kind of vector this CPU may use.
pub(crate) fn rows(
    src: &[f32],
    g: Geometry,
    weights: (&[f32], &[f32]),
    first: usize,
    dst: &mut [f32],
) {
    Kind::best().rows(src, g, weights, first, dst);
}

/// A kind of vector the kernel is compiled for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Kind {
    #[cfg(target_arch = "x86_64")]
    Avx512,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    #[cfg(target_arch = "aarch64")]
    Neon,
    /// Eight portable lanes, as the baseline compiles them.
    Lanes,
}

impl Kind {
    /// The best kind the CPU has, up to `TOPOMAP_MAX_ISA`.
    pub(crate) fn best() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            if crate::cpu::avx512f() {
                return Self::Avx512;
            }
            if crate::cpu::avx2_fma() {
                return Self::Avx2;
            }
        }
        #[cfg(target_arch = "aarch64")]
        if crate::cpu::neon() {
            return Self::Neon;
        }
        Self::Lanes
    }

    /// Every kind this CPU can run, the best first.
    #[cfg(test)]
    pub(crate) fn available() -> Vec<Self> {
        let mut all = vec![Self::best()];
        #[cfg(target_arch = "x86_64")]
        if all[0] == Self::Avx512 && crate::cpu::avx2_fma() {
            all.push(Self::Avx2);
        }
        if all[0] != Self::Lanes {
            all.push(Self::Lanes);
        }
        all
    }

    /// [`reference`]'s function on this kind of vector, which the CPU must have ([`Kind::best`]
    /// and [`Kind::available`] give only those).
    pub(crate) fn rows(
        self,
        src: &[f32],
        g: Geometry,
        weights: (&[f32], &[f32]),
        first: usize,
        dst: &mut [f32],
    ) {
        check(src, g, weights, first, dst);
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx512f")]
        unsafe fn avx512(
            src: &[f32],
            g: Geometry,
            w: (&[f32], &[f32]),
            first: usize,
            dst: &mut [f32],
        ) {
            // SAFETY: the caller's contract.
            unsafe { kernel::<super::vector::Avx512>(src, g, w, first, dst) }
        }
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma")]
        unsafe fn avx2(
            src: &[f32],
            g: Geometry,
            w: (&[f32], &[f32]),
            first: usize,
            dst: &mut [f32],
        ) {
            // SAFETY: the caller's contract.
            unsafe { kernel::<super::vector::Avx2>(src, g, w, first, dst) }
        }
        // SAFETY: `check` keeps every access inside the slices; a kind is only given where the
        // CPU has its features.
        unsafe {
            match self {
                #[cfg(target_arch = "x86_64")]
                Self::Avx512 => avx512(src, g, weights, first, dst),
                #[cfg(target_arch = "x86_64")]
                Self::Avx2 => avx2(src, g, weights, first, dst),
                #[cfg(target_arch = "aarch64")]
                Self::Neon => kernel::<super::vector::Neon>(src, g, weights, first, dst),
                Self::Lanes => kernel::<Lanes>(src, g, weights, first, dst),
            }
        }
    }
}

/// Panics unless the slices hold what the kernel reads and writes: the whole batch of inputs
/// that the output rows `first ..` (as many as `dst` holds whole) lie in, k² · c taps, c biases.
fn check(src: &[f32], g: Geometry, (taps, bias): (&[f32], &[f32]), first: usize, dst: &[f32]) {
    let (oh, ow) = g.out_size();
    assert!(
        matches!(g.kernel, 3 | 5) && g.stride >= 1 && g.c > 0,
        "depthwise: {g:?}"
    );
    assert_eq!(dst.len() % (ow * g.c), 0, "depthwise: whole output rows");
    let last = first + dst.len() / (ow * g.c);
    let images = last.div_ceil(oh);
    assert!(
        src.len() >= images * g.h * g.w * g.c,
        "depthwise: the input of output rows {first}..{last}"
    );
    assert_eq!(taps.len(), g.kernel * g.kernel * g.c, "depthwise: taps");
    assert_eq!(bias.len(), g.c, "depthwise: bias");
}

/// The kernel for filters of 3 or 5 taps a side.
///
/// # Safety
/// The CPU has `V`'s features; the slices are as [`check`] asks.
#[inline(always)]
unsafe fn kernel<V: Vector>(
    src: &[f32],
    g: Geometry,
    weights: (&[f32], &[f32]),
    first: usize,
    dst: &mut [f32],
) {
    // SAFETY: forwarded.
    unsafe {
        match g.kernel {
            3 => sized::<V, 3>(src, g, weights, first, dst),
            _ => sized::<V, 5>(src, g, weights, first, dst),
        }
    }
}

/// The kernel for `K` × `K` filters: each output row, in blocks of `V::LANES` channels, then the
/// channels left over one at a time.
///
/// # Safety
/// As [`kernel`], with `g.kernel == K`.
#[inline(always)]
unsafe fn sized<V: Vector, const K: usize>(
    src: &[f32],
    g: Geometry,
    weights: (&[f32], &[f32]),
    first: usize,
    dst: &mut [f32],
) {
    let (oh, ow) = g.out_size();
    let c = g.c;
    let vectors = c / V::LANES * V::LANES;
    for (i, row) in dst.chunks_exact_mut(ow * c).enumerate() {
        let (b, oy) = ((first + i) / oh, (first + i) % oh);
        let image = &src[b * g.h * g.w * c..][..g.h * g.w * c];
        // SAFETY: forwarded; the blocks lie inside the channels.
        unsafe {
            for c0 in (0..vectors).step_by(V::LANES) {
                channels::<V, K>(image, g, weights, oy, c0, row);
            }
            for c0 in vectors..c {
                channels::<f32, K>(image, g, weights, oy, c0, row);
            }
        }
    }
}

/// Output row `oy` of one image (`image`, h × w × c), channels `c0 .. c0 + V::LANES`, into `row`
/// (ow × c).
///
/// # Safety
/// The CPU has `V`'s features; `c0 + V::LANES ≤ c`; the slices are as [`check`] asks.
#[inline(always)]
unsafe fn channels<V: Vector, const K: usize>(
    image: &[f32],
    g: Geometry,
    (taps, bias): (&[f32], &[f32]),
    oy: usize,
    c0: usize,
    row: &mut [f32],
) {
    let (_, ow) = g.out_size();
    let (c, s) = (g.c, g.stride);
    // SAFETY (whole body): every load is of V::LANES channels from c0 of a pixel inside the
    // image (ky, kx are cut to the image), of a tap (K² · c floats) or of the bias (c floats),
    // and every store of an output pixel of `row`, whose ow × c floats `check` asked for.
    unsafe {
        let (zero, six) = (V::splat(0.0), V::splat(SIX));
        let t: [V; 25] = std::array::from_fn(|j| match j < K * K {
            true => V::load(taps.as_ptr().add(j * c + c0)),
            false => zero,
        });
        let b0 = V::load(bias.as_ptr().add(c0));
        // The kernel rows inside the image.
        let y0 = oy * s;
        let ky0 = g.top.saturating_sub(y0);
        let ky1 = K.min((g.h + g.top).saturating_sub(y0));
        let src = image.as_ptr().add(c0);
        let out = row.as_mut_ptr().add(c0);
        for ox in 0..ow {
            let x0 = ox * s;
            let kx0 = g.left.saturating_sub(x0);
            let kx1 = K.min((g.w + g.left).saturating_sub(x0));
            let mut acc = b0;
            if kx0 == 0 && kx1 == K {
                // The window is inside the image's columns: K taps a row, unrolled.
                for ky in ky0..ky1 {
                    let p = src.add(((y0 + ky - g.top) * g.w + x0 - g.left) * c);
                    for kx in 0..K {
                        let x = V::load(p.add(kx * c));
                        acc = acc.add(x.mul(t[ky * K + kx]));
                    }
                }
            } else {
                for ky in ky0..ky1 {
                    let p = src.add((y0 + ky - g.top) * g.w * c);
                    for kx in kx0..kx1 {
                        let x = V::load(p.add((x0 + kx - g.left) * c));
                        acc = acc.add(x.mul(t[ky * K + kx]));
                    }
                }
            }
            acc.max(zero).min(six).store(out.add(ox * c));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A 3 × 3 image of one channel, 3 × 3 taps at stride 1, padding 1 all round: the output's
    /// centre sums all nine products, a corner four. Inputs 1..9, taps 0.5, bias −1: top-left
    /// corner −1 + 0.5 · (1 + 2 + 4 + 5) = 5, top middle −1 + 0.5 · 21 = 9.5 → 6 (ReLU6), and the
    /// rest more; with taps −0.5 everything is below zero → 0.
    #[test]
    fn a_three_by_three_image_by_hand() {
        let g = Geometry {
            h: 3,
            w: 3,
            c: 1,
            kernel: 3,
            stride: 1,
            top: 1,
            left: 1,
        };
        let src: Vec<f32> = (1..=9).map(|v| v as f32).collect();
        for kind in Kind::available() {
            for (tap, want) in [
                (0.5, [5.0, 6.0, 6.0, 6.0, 6.0, 6.0, 6.0, 6.0, 6.0]),
                (-0.5, [0.0; 9]),
            ] {
                let mut dst = [f32::NAN; 9];
                kind.rows(&src, g, (&[tap; 9], &[-1.0]), 0, &mut dst);
                assert_eq!(dst, want, "{kind:?}, taps {tap}");
            }
        }
        // The corner by itself, smaller values: taps 0.25, bias 0: top-left 0.25 · 12 = 3,
        // top-middle 0.25 · (1 + 2 + 3 + 4 + 5 + 6) = 5.25, centre 0.25 · 45 = 11.25 → 6.
        let mut dst = [f32::NAN; 9];
        reference(&src, g, (&[0.25; 9], &[0.0]), 0, &mut dst);
        assert_eq!(dst[..2], [3.0, 5.25]);
        assert_eq!(dst[4], 6.0);
    }

    /// At stride 2 on a 4 × 4 image, "same" padding is (0, 1): the output is 2 × 2, the first
    /// window starts at pixel (0, 0) and the last reaches one past the image. Ones in, taps 1,
    /// bias 0, 0.5 × values: (0, 0) sums 9 halves (4.5), (0, 1) and (1, 0) six (3), (1, 1) four (2).
    #[test]
    fn stride_two_pads_only_the_bottom_and_right_by_hand() {
        let g = Geometry {
            h: 4,
            w: 4,
            c: 1,
            kernel: 3,
            stride: 2,
            top: 0,
            left: 0,
        };
        for kind in Kind::available() {
            let mut dst = [f32::NAN; 4];
            kind.rows(&[0.5; 16], g, (&[1.0; 9], &[0.0]), 0, &mut dst);
            assert_eq!(dst, [4.5, 3.0, 3.0, 2.0], "{kind:?}");
        }
    }

    /// A geometry, an input, taps and a bias from `seed`, NaN-free, with sums past 6 and below 0
    /// (both clamps work).
    fn case(g: Geometry, images: usize, seed: u64) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        let value = |i: usize, salt: u64| {
            let x = (i as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ seed.wrapping_mul(salt);
            ((x >> 40) % 20_001) as f32 / 1000.0 - 10.0
        };
        let src = (0..images * g.h * g.w * g.c).map(|i| value(i, 3)).collect();
        let taps = (0..g.kernel * g.kernel * g.c)
            .map(|i| value(i, 5) / 8.0)
            .collect();
        let bias = (0..g.c).map(|i| value(i, 7) / 4.0).collect();
        (src, taps, bias)
    }

    proptest! {
        /// Every kind of vector this CPU has gives the reference's bits, on odd and even sizes,
        /// both kernels and strides 1–3, channel counts that leave a tail after the vectors (or
        /// fill none), and any band of output rows of a batch of two.
        #[test]
        fn every_kind_gives_the_references_bits(
            (h, w) in (1usize..12, 1usize..12),
            c in 1usize..40,
            kernel in prop::sample::select(vec![3usize, 5]),
            stride in 1usize..4,
            seed in any::<u64>(),
            band in (0usize..100, 1usize..100),
        ) {
            let (top, _) = crate::efficientnet_lite0::same_padding(h, kernel, stride);
            let (left, _) = crate::efficientnet_lite0::same_padding(w, kernel, stride);
            let g = Geometry { h, w, c, kernel, stride, top, left };
            let (oh, ow) = g.out_size();
            let (src, taps, bias) = case(g, 2, seed);
            let first = band.0 % (2 * oh);
            let rows = band.1.min(2 * oh - first);
            let mut want = vec![f32::NAN; rows * ow * c];
            reference(&src, g, (&taps, &bias), first, &mut want);
            for kind in Kind::available() {
                let mut got = vec![f32::NAN; rows * ow * c];
                kind.rows(&src, g, (&taps, &bias), first, &mut got);
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                prop_assert_eq!(bits(&got), bits(&want), "{:?} on {:?}", kind, g);
            }
        }
    }

    #[test]
    fn the_reference_is_candles_grouped_convolution_with_relu6() {
        use candle_core::{Device, Tensor};
        // 2 images of 9 x 8 x 5, 5x5 at stride 2: "same" padding (2, 2) on 9 rows, (1, 2) on 8
        // columns.
        let same = crate::efficientnet_lite0::same_padding;
        let ((top, bottom), (left, right)) = (same(9, 5, 2), same(8, 5, 2));
        assert_eq!((top, bottom, left, right), (2, 2, 1, 2));
        let g = Geometry {
            h: 9,
            w: 8,
            c: 5,
            kernel: 5,
            stride: 2,
            top,
            left,
        };
        let (src, taps, bias) = case(g, 2, 11);
        let (oh, ow) = g.out_size();
        let mut got = vec![0f32; 2 * oh * ow * g.c];
        reference(&src, g, (&taps, &bias), 0, &mut got);
        let dev = &Device::Cpu;
        let x = Tensor::from_slice(&src, (2, g.h, g.w, g.c), dev).unwrap();
        let x = x.permute((0, 3, 1, 2)).unwrap();
        let x = x.pad_with_zeros(2, top, bottom).unwrap();
        let x = x.pad_with_zeros(3, left, right).unwrap();
        let wt = Tensor::from_slice(&taps, (5, 5, g.c), dev).unwrap();
        let wt = wt
            .permute((2, 0, 1))
            .unwrap()
            .unsqueeze(1)
            .unwrap()
            .contiguous()
            .unwrap();
        let b = Tensor::from_slice(&bias, (1, g.c, 1, 1), dev).unwrap();
        let want = x
            .conv2d(&wt, 0, 2, 1, g.c)
            .unwrap()
            .broadcast_add(&b)
            .unwrap();
        let want = want
            .clamp(0f32, SIX)
            .unwrap()
            .permute((0, 2, 3, 1))
            .unwrap();
        let want = want.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert_eq!(want.len(), got.len());
        for (i, (a, b)) in got.iter().zip(&want).enumerate() {
            assert!(
                (a - b).abs() <= 1e-5 * (1.0 + b.abs()),
                "value {i}: {a} vs {b}"
            );
        }
    }
}
