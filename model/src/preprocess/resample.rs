//! Pillow's antialiased bilinear resampling, reproduced bit for bit.
//!
//! This mirrors `ImagingResample` in Pillow's `src/libImaging/Resample.c` for 8-bit images, which is
//! what `Image.resize(size, Image.BILINEAR)` runs (torchvision's `Resize` on a PIL image):
//!
//! ```text
//! scale        = in_size / out_size                 (f64)
//! filterscale  = max(scale, 1)                      (antialias: the triangle widens when shrinking)
//! support      = 1 * filterscale
//! center(i)    = (i + 0.5) * scale
//! xmin(i)      = max(0, trunc(center - support + 0.5))
//! xmax(i)      = min(in_size, trunc(center + support + 0.5))
//! w(x)         = tri(((x - center) + 0.5) / filterscale),   tri(t) = max(0, 1 - |t|)
//! k(x)         = w(x) / Σ w                         then fixed point: trunc(k * 2^22 ± 0.5)
//! out(i)       = clamp((2^21 + Σ pixel(x) * k(x)) >> 22, 0, 255)
//! ```
//!
//! Two passes, each rounding to 8 bits: horizontal first, then vertical; a pass is skipped when its
//! dimension does not change. Pillow evaluates the horizontal pass only on the rows the vertical pass
//! reads; every output pixel depends only on its own coefficients, so computing a window of the output
//! (what [`super::preprocess`] does for the center crop) gives exactly the pixels of the full resize.
//!
//! `fast_image_resize` (6.1) is not used: its convolution quantizes the coefficients to `i16` with an
//! adaptive precision of at most 15 bits (Pillow-SIMD's scheme), not Pillow's 22 bits, and computes
//! the filter argument as `x - (center - 0.5)`, which rounds differently from Pillow's
//! `(x - center) + 0.5`. On this crate's fixtures it stays within one level of Pillow but matches
//! only 87–99.98 % of the values (96 % on one-pixel checkers), short of the 99 % required.

use image::RgbImage;
use std::cell::RefCell;
use std::ops::Range;
use std::rc::Rc;

/// Fractional bits of the fixed-point coefficients: 32 bits less 8 for the result and 2 for
/// overflow headroom (Pillow's `PRECISION_BITS`).
const PRECISION_BITS: u32 = 32 - 8 - 2;

/// Pillow's `BILINEAR` filter: a triangle of support 1.
fn triangle(x: f64) -> f64 {
    let x = x.abs();
    if x < 1.0 {
        1.0 - x
    } else {
        0.0
    }
}

/// Fixed-point filter taps for a contiguous range of output indices along one axis, padded to one
/// length: each output reads `width` consecutive inputs from its start, the inputs outside its
/// filter with a zero coefficient. Adding zeros leaves Pillow's integer sums unchanged, and a fixed
/// length lets the passes run without a loop per output.
#[derive(Debug, Clone)]
struct Taps {
    /// First input index read by each output index.
    starts: Vec<usize>,
    /// Inputs read per output: the longest filter of the set.
    width: usize,
    /// `width` coefficients per output.
    values: Vec<i32>,
}

impl Taps {
    /// Pillow's `precompute_coeffs` followed by `normalize_coeffs_8bpc`, for the outputs `outputs`
    /// of a resize from `in_size` to `out_size` samples.
    fn new(in_size: u32, out_size: u32, outputs: Range<u32>) -> Self {
        // Pillow divides the box width, a C `float`; every size an image can have is exact in f32.
        let scale = f64::from(in_size) / f64::from(out_size);
        let filterscale = scale.max(1.0);
        let support = filterscale;
        let ss = 1.0 / filterscale;
        let one = f64::from(1u32 << PRECISION_BITS);

        let mut filters = Vec::with_capacity(outputs.len());
        let mut weights = Vec::new();
        for i in outputs {
            let center = (f64::from(i) + 0.5) * scale;
            // `as i32` truncates toward zero like C's `(int)`; negative starts are clamped anyway.
            let xmin = ((center - support + 0.5) as i32).max(0);
            let xmax = ((center + support + 0.5) as i32).min(in_size as i32) - xmin;
            weights.clear();
            weights.extend(
                (0..xmax.max(0)).map(|x| triangle((f64::from(x + xmin) - center + 0.5) * ss)),
            );
            // Summed in index order, as Pillow does, so the normalized doubles round the same way.
            let ww: f64 = weights.iter().fold(0.0, |acc, w| acc + w);
            let coeffs: Vec<i32> = weights
                .iter()
                .map(|&w| {
                    let k = if ww != 0.0 { w / ww } else { w };
                    if k < 0.0 {
                        (-0.5 + k * one) as i32
                    } else {
                        (0.5 + k * one) as i32
                    }
                })
                .collect();
            filters.push((xmin as usize, coeffs));
        }

        // A filter never reads more than the whole axis, so every padded window fits in it.
        let width = filters
            .iter()
            .map(|(_, c)| c.len())
            .max()
            .unwrap_or(0)
            .max(1);
        let mut taps = Taps {
            starts: Vec::with_capacity(filters.len()),
            width,
            values: vec![0; filters.len() * width],
        };
        for ((xmin, coeffs), row) in filters.iter().zip(taps.values.chunks_exact_mut(width)) {
            let start = (*xmin).min(in_size as usize - width);
            let offset = xmin - start;
            row[offset..offset + coeffs.len()].copy_from_slice(coeffs);
            taps.starts.push(start);
        }
        taps
    }

    /// [`Taps::new`], from a cache of the last few on this thread: a stream of frames of one size asks
    /// for the same two sets every image, and computing them (f64 weights, normalized one output at a
    /// time) took about a twentieth of the preprocessing.
    fn cached(in_size: u32, out_size: u32, outputs: Range<u32>) -> Rc<Taps> {
        type Key = (u32, u32, Range<u32>);
        /// Both axes of two image sizes.
        const KEPT: usize = 4;
        thread_local! {
            static CACHE: RefCell<Vec<(Key, Rc<Taps>)>> = const { RefCell::new(Vec::new()) };
        }
        let key = (in_size, out_size, outputs);
        CACHE.with_borrow_mut(|cache| {
            if let Some(i) = cache.iter().position(|(k, _)| *k == key) {
                let hit = cache.remove(i);
                let taps = Rc::clone(&hit.1);
                cache.push(hit);
                return taps;
            }
            let taps = Rc::new(Taps::new(key.0, key.1, key.2.clone()));
            if cache.len() == KEPT {
                cache.remove(0);
            }
            cache.push((key, Rc::clone(&taps)));
            taps
        })
    }

    fn len(&self) -> usize {
        self.starts.len()
    }

    /// Input index range read by output `i` (relative to the first output of this set).
    fn input_range(&self, i: usize) -> Range<usize> {
        self.starts[i]..self.starts[i] + self.width
    }

    fn coeffs(&self, i: usize) -> &[i32] {
        &self.values[i * self.width..(i + 1) * self.width]
    }
}

/// Pillow's `clip8`: drop the fractional bits and saturate to a byte.
#[inline(always)]
fn clip8(acc: i32) -> u8 {
    (acc >> PRECISION_BITS).clamp(0, 255) as u8
}

/// The rounding offset every accumulator starts from: one half in fixed point.
const HALF: i32 = 1 << (PRECISION_BITS - 1);

/// Resize `img` to `width` × `height` exactly as Pillow's `Image.resize((width, height), BILINEAR)`.
pub fn resize(img: &RgbImage, width: u32, height: u32) -> RgbImage {
    resize_window(img, width, height, 0..width, 0..height)
}

/// The window `cols` × `rows` of [`resize`]`(img, width, height)`, computing only those pixels.
///
/// # Panics
/// If the window is empty or extends past `width` × `height`, or the image is empty.
pub fn resize_window(
    img: &RgbImage,
    width: u32,
    height: u32,
    cols: Range<u32>,
    rows: Range<u32>,
) -> RgbImage {
    let (out_w, out_h) = (cols.len(), rows.len());
    let mut out = vec![0u8; out_h * out_w * 3];
    resize_window_rows(img, width, height, cols, rows, |y, row| {
        out[y * out_w * 3..(y + 1) * out_w * 3].copy_from_slice(row);
    });
    RgbImage::from_raw(out_w as u32, out_h as u32, out).expect("buffer sized for the window")
}

/// [`resize_window`], handing each output row (packed RGB, `cols.len()` pixels) to `emit` with
/// its index in the window instead of building an image.
///
/// # Panics
/// As [`resize_window`].
pub fn resize_window_rows(
    img: &RgbImage,
    width: u32,
    height: u32,
    cols: Range<u32>,
    rows: Range<u32>,
    emit: impl FnMut(usize, &[u8]),
) {
    let (in_w, in_h) = img.dimensions();
    assert!(
        in_w > 0 && in_h > 0,
        "cannot resize an empty {in_w}x{in_h} image"
    );
    assert!(
        !cols.is_empty() && cols.end <= width && !rows.is_empty() && rows.end <= height,
        "window {cols:?} x {rows:?} is not inside a {width}x{height} resize"
    );
    let horizontal = (width != in_w).then(|| Taps::cached(in_w, width, cols.clone()));
    let vertical = (height != in_h).then(|| Taps::cached(in_h, height, rows.clone()));
    let passes = Passes {
        img,
        cols,
        rows,
        horizontal,
        vertical,
    };
    #[cfg(target_arch = "x86_64")]
    if crate::cpu::avx2() {
        // SAFETY: the CPU has AVX2.
        return unsafe { passes.run_avx2(emit) };
    }
    passes.run(emit, horizontal_rows)
}

/// The two passes of one window resize: the taps of each axis that changes size.
struct Passes<'a> {
    img: &'a RgbImage,
    cols: Range<u32>,
    rows: Range<u32>,
    horizontal: Option<Rc<Taps>>,
    vertical: Option<Rc<Taps>>,
}

impl Passes<'_> {
    /// [`Passes::run`] compiled for AVX2: the vertical pass's 32-bit products are one instruction
    /// per eight values, and the horizontal pass weighs a pixel's three channels in two rows at
    /// once ([`horizontal_rows_avx2`]).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn run_avx2(&self, emit: impl FnMut(usize, &[u8])) {
        self.run(emit, |src, in_stride, rows, taps, mid| {
            horizontal_rows_avx2(src, in_stride, rows, taps, mid)
        })
    }

    /// Both passes, each output row handed to `emit`; `horizontal(src, in_stride, rows, taps,
    /// mid)` computes the horizontal pass of `rows` of the packed RGB image `src` (`in_stride`
    /// bytes a row) into `mid`, one packed row of `taps.len()` pixels after another.
    #[inline(always)]
    fn run(
        &self,
        mut emit: impl FnMut(usize, &[u8]),
        horizontal: impl Fn(&[u8], usize, Range<usize>, &Taps, &mut [u8]),
    ) {
        let out_w = self.cols.len();
        let stride = out_w * 3;
        // Rows of the input that the output window needs (all of `rows` when height is unchanged).
        let needed = match &self.vertical {
            Some(v) => v.starts[0]..v.input_range(v.len() - 1).end,
            None => self.rows.start as usize..self.rows.end as usize,
        };

        // Horizontal pass on the needed rows only, into a packed RGB buffer `out_w` pixels wide.
        let src = self.img.as_raw();
        let in_stride = self.img.width() as usize * 3;
        let mut mid = vec![0u8; needed.len() * stride];
        match &self.horizontal {
            Some(h) => horizontal(src, in_stride, needed.clone(), h, &mut mid),
            None => {
                let x0 = self.cols.start as usize * 3;
                for (y, dst) in needed.clone().zip(mid.chunks_exact_mut(stride)) {
                    dst.copy_from_slice(&src[y * in_stride + x0..][..stride]);
                }
            }
        }

        let Some(vertical) = &self.vertical else {
            for (y, row) in mid.chunks_exact(stride).enumerate() {
                emit(y, row);
            }
            return;
        };

        // Vertical pass. Accumulating a run of columns tap by tap reorders Pillow's sums, which is
        // exact in integers and lets the inner loop run over contiguous memory; a run's sums stay in
        // registers across the taps.
        let mut row = vec![0u8; stride];
        for i in 0..vertical.len() {
            let first = vertical.starts[i] - needed.start;
            let window = &mid[first * stride..(first + vertical.width) * stride];
            let coeffs = vertical.coeffs(i);
            let mut runs = row.chunks_exact_mut(VERTICAL_RUN);
            for (r, out) in runs.by_ref().enumerate() {
                vertical_run::<VERTICAL_RUN>(window, stride, r * VERTICAL_RUN, coeffs, out);
            }
            let done = stride - runs.into_remainder().len();
            for (c, out) in row[done..].iter_mut().enumerate() {
                vertical_run::<1>(window, stride, done + c, coeffs, std::slice::from_mut(out));
            }
            emit(i, &row);
        }
    }
}

/// Columns of the vertical pass summed together: four AVX2 registers of sums.
const VERTICAL_RUN: usize = 32;

/// `N` bytes of one output row of the vertical pass, from column `col` of the `coeffs.len()` rows of
/// `window` (`stride` bytes each) that its filter reads.
#[inline(always)]
fn vertical_run<const N: usize>(
    window: &[u8],
    stride: usize,
    col: usize,
    coeffs: &[i32],
    out: &mut [u8],
) {
    let mut acc = [HALF; N];
    for (t, &k) in coeffs.iter().enumerate() {
        let src: &[u8; N] = window[t * stride + col..][..N].try_into().expect("N bytes");
        for (a, &s) in acc.iter_mut().zip(src) {
            *a += i32::from(s) * k;
        }
    }
    for (d, &a) in out.iter_mut().zip(&acc) {
        *d = clip8(a);
    }
}

/// The horizontal pass of `rows` of the packed RGB image `src` (`in_stride` bytes a row) into
/// `mid`, row by row.
fn horizontal_rows(src: &[u8], in_stride: usize, rows: Range<usize>, taps: &Taps, mid: &mut [u8]) {
    for (y, dst) in rows.zip(mid.chunks_exact_mut(taps.len() * 3)) {
        horizontal_row(&src[y * in_stride..(y + 1) * in_stride], taps, dst);
    }
}

/// One row of the horizontal pass: `dst` (packed RGB) from the input row `src`. The common tap
/// counts get a loop of known length each.
#[inline(always)]
fn horizontal_row(src: &[u8], taps: &Taps, dst: &mut [u8]) {
    match taps.width {
        1 => horizontal_fixed(src, taps, dst, 1),
        2 => horizontal_fixed(src, taps, dst, 2),
        3 => horizontal_fixed(src, taps, dst, 3),
        4 => horizontal_fixed(src, taps, dst, 4),
        5 => horizontal_fixed(src, taps, dst, 5),
        6 => horizontal_fixed(src, taps, dst, 6),
        7 => horizontal_fixed(src, taps, dst, 7),
        8 => horizontal_fixed(src, taps, dst, 8),
        n => horizontal_fixed(src, taps, dst, n),
    }
}

/// [`horizontal_rows`] for AVX2: two rows at a time, which share their taps, from a copy of
/// the pair interleaved pixel by pixel ([`interleave_pair`]), so that one 256-bit multiply weighs
/// one tap of a pixel of both rows; an odd last row goes alone ([`horizontal_row_avx2`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn horizontal_rows_avx2(
    src: &[u8],
    in_stride: usize,
    rows: Range<usize>,
    taps: &Taps,
    mid: &mut [u8],
) {
    let stride = taps.len() * 3;
    let mut pair = vec![0u8; in_stride / 3 * 8];
    for (y, dst) in rows.step_by(2).zip(mid.chunks_mut(2 * stride)) {
        let row = |y: usize| &src[y * in_stride..(y + 1) * in_stride];
        let Some((d0, d1)) = dst
            .split_at_mut_checked(stride)
            .filter(|(_, d1)| !d1.is_empty())
        else {
            // The last row, alone: its horizontal pass reads a byte past it (the next row's
            // first, or a copy's spare one).
            let copy;
            let padded = match src.get(y * in_stride..(y + 1) * in_stride + 1) {
                Some(padded) => padded,
                None => {
                    copy = [row(y), &[0]].concat();
                    &copy
                }
            };
            horizontal_row_avx2(padded, taps, dst);
            break;
        };
        interleave_pair(row(y), row(y + 1), &mut pair);
        // SAFETY: AVX2 is enabled here; `horizontal_pair_avx2` checks its reads.
        unsafe {
            match taps.width {
                1 => horizontal_pair_avx2(&pair, taps, d0, d1, 1),
                2 => horizontal_pair_avx2(&pair, taps, d0, d1, 2),
                3 => horizontal_pair_avx2(&pair, taps, d0, d1, 3),
                4 => horizontal_pair_avx2(&pair, taps, d0, d1, 4),
                5 => horizontal_pair_avx2(&pair, taps, d0, d1, 5),
                6 => horizontal_pair_avx2(&pair, taps, d0, d1, 6),
                n => horizontal_pair_avx2(&pair, taps, d0, d1, n),
            }
        }
    }
}

/// Two packed RGB rows of equal length into `pair`, 8 bytes a pixel: the pixel of `r0`, a zero,
/// the pixel of `r1`, a zero.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn interleave_pair(r0: &[u8], r1: &[u8], pair: &mut [u8]) {
    use std::arch::x86_64::*;
    let width = r0.len() / 3;
    assert!(
        r1.len() == r0.len() && pair.len() == width * 8,
        "rows and pair agree"
    );
    // Four pixels a step, read as 16 bytes (12 and 4 of the next pixels), while those are inside
    // the row.
    let steps = if r0.len() >= 16 {
        (r0.len() - 16) / 12 + 1
    } else {
        0
    };
    // Each pixel's three bytes, then a zero (a set high bit makes `pshufb` write one).
    let spread = _mm_setr_epi8(0, 1, 2, -1, 3, 4, 5, -1, 6, 7, 8, -1, 9, 10, 11, -1);
    for i in 0..steps {
        // SAFETY: pixels 4i .. 4i + 4 and the 4 bytes after them are inside both rows (`steps`),
        // and their 32 bytes of output inside `pair` (asserted above).
        unsafe {
            let a = _mm_shuffle_epi8(_mm_loadu_si128(r0.as_ptr().add(12 * i).cast()), spread);
            let b = _mm_shuffle_epi8(_mm_loadu_si128(r1.as_ptr().add(12 * i).cast()), spread);
            let out = pair.as_mut_ptr().add(32 * i);
            _mm_storeu_si128(out.cast(), _mm_unpacklo_epi32(a, b));
            _mm_storeu_si128(out.add(16).cast(), _mm_unpackhi_epi32(a, b));
        }
    }
    let done = 4 * steps;
    let rest = r0[3 * done..]
        .chunks_exact(3)
        .zip(r1[3 * done..].chunks_exact(3));
    for ((p0, p1), out) in rest.zip(pair[8 * done..].chunks_exact_mut(8)) {
        out.copy_from_slice(&[p0[0], p0[1], p0[2], 0, p1[0], p1[1], p1[2], 0]);
    }
}

/// The horizontal pass of two rows from their interleaved `pair` into `d0` and `d1`, for
/// `width` taps, unrolled when `width` is a constant.
///
/// # Safety
/// The CPU has AVX2.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn horizontal_pair_avx2(
    pair: &[u8],
    taps: &Taps,
    d0: &mut [u8],
    d1: &mut [u8],
    width: usize,
) {
    use std::arch::x86_64::*;
    let last = taps.starts.last().map_or(0, |s| s + width);
    assert!(
        last * 8 <= pair.len() && d0.len() == taps.len() * 3 && d1.len() == d0.len(),
        "the taps read inside the pair"
    );
    let outputs = d0.chunks_exact_mut(3).zip(d1.chunks_exact_mut(3));
    for (((p0, p1), &start), k) in outputs
        .zip(&taps.starts)
        .zip(taps.values.chunks_exact(width))
    {
        // SAFETY: AVX2 as the caller guarantees; every window is inside `pair` (asserted above).
        unsafe {
            let window = pair.as_ptr().add(start * 8);
            let mut acc = _mm256_set1_epi32(HALF);
            for (t, &k) in k.iter().enumerate() {
                // The pixel of both rows: lanes 0–2 and 4–6.
                let s = _mm256_cvtepu8_epi32(_mm_loadl_epi64(window.add(t * 8).cast()));
                acc = _mm256_add_epi32(acc, _mm256_mullo_epi32(s, _mm256_set1_epi32(k)));
            }
            // `clip8` on each lane: shift, then saturate to i16 and to u8, within each half.
            let v = _mm256_srai_epi32::<{ PRECISION_BITS as i32 }>(acc);
            let v = _mm256_packus_epi16(_mm256_packs_epi32(v, v), v);
            p0.copy_from_slice(&_mm256_cvtsi256_si32(v).to_le_bytes()[..3]);
            p1.copy_from_slice(&_mm256_extract_epi32::<4>(v).to_le_bytes()[..3]);
        }
    }
}

/// [`horizontal_row`] with a pixel's three channels in one vector: each tap loads four bytes
/// (the pixel and the next one's red, whose lane is dropped), so `src` must have a spare byte
/// after the row.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn horizontal_row_avx2(src: &[u8], taps: &Taps, dst: &mut [u8]) {
    let last = taps.starts.last().map_or(0, |s| s + taps.width);
    assert!(
        last * 3 < src.len() && dst.len() <= taps.len() * 3,
        "the taps read inside the padded row"
    );
    // SAFETY: AVX2 is enabled here, and every window read is inside `src` (asserted above).
    unsafe {
        match taps.width {
            1 => horizontal_avx2(src, taps, dst, 1),
            2 => horizontal_avx2(src, taps, dst, 2),
            3 => horizontal_avx2(src, taps, dst, 3),
            4 => horizontal_avx2(src, taps, dst, 4),
            5 => horizontal_avx2(src, taps, dst, 5),
            6 => horizontal_avx2(src, taps, dst, 6),
            n => horizontal_avx2(src, taps, dst, n),
        }
    }
}

/// The body of [`horizontal_row_avx2`] for `width` taps, unrolled when `width` is a constant.
///
/// # Safety
/// The CPU has AVX2, and `src` holds every window `taps` reads plus one byte.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn horizontal_avx2(src: &[u8], taps: &Taps, dst: &mut [u8], width: usize) {
    use std::arch::x86_64::*;
    // SAFETY: as the caller guarantees.
    unsafe {
        for ((px, &start), k) in dst
            .chunks_exact_mut(3)
            .zip(&taps.starts)
            .zip(taps.values.chunks_exact(width))
        {
            let window = src.as_ptr().add(start * 3);
            let mut acc = _mm_set1_epi32(HALF);
            for (t, &k) in k.iter().enumerate() {
                let s = _mm_cvtepu8_epi32(_mm_loadu_si32(window.add(t * 3)));
                acc = _mm_add_epi32(acc, _mm_mullo_epi32(s, _mm_set1_epi32(k)));
            }
            // `clip8` on each lane: shift, then saturate to i16 and to u8.
            let v = _mm_srai_epi32::<{ PRECISION_BITS as i32 }>(acc);
            let v = _mm_packus_epi16(_mm_packs_epi32(v, v), v);
            px.copy_from_slice(&_mm_cvtsi128_si32(v).to_le_bytes()[..3]);
        }
    }
}

/// [`horizontal_row`] for `width` taps; inlined with a constant `width`, its loops unroll.
#[inline(always)]
fn horizontal_fixed(src: &[u8], taps: &Taps, dst: &mut [u8], width: usize) {
    for ((px, &start), k) in dst
        .chunks_exact_mut(3)
        .zip(&taps.starts)
        .zip(taps.values.chunks_exact(width))
    {
        let window = &src[start * 3..(start + width) * 3];
        let mut acc = [HALF; 3];
        for (s, &k) in window.chunks_exact(3).zip(k) {
            for (a, &s) in acc.iter_mut().zip(s) {
                *a += i32::from(s) * k;
            }
        }
        px.copy_from_slice(&acc.map(clip8));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn halving_averages_pixel_pairs() {
        // 4 -> 2: scale 2, support 2. Output 0 has center 1: xmin = trunc(1 - 2 + 0.5) = 0 (clamped),
        // xmax = trunc(1 + 2 + 0.5) = 3; w = tri((x - 1 + 0.5) / 2) = 0.75, 0.75, 0.25 for x = 0, 1, 2.
        let taps = Taps::new(4, 2, 0..2);
        assert_eq!(taps.input_range(0), 0..3);
        let one = 1 << PRECISION_BITS;
        // 0.75 / 1.75 = 3/7 and 0.25 / 1.75 = 1/7 of 2^22, rounded.
        let three_sevenths = (0.5 + 3.0 / 7.0 * f64::from(one)) as i32;
        let one_seventh = (0.5 + 1.0 / 7.0 * f64::from(one)) as i32;
        assert_eq!(
            taps.coeffs(0),
            &[three_sevenths, three_sevenths, one_seventh]
        );
        // Output 1 has center 3: inputs 1..4 with weights 0.25, 0.75, 0.75.
        assert_eq!(taps.input_range(1), 1..4);
        assert_eq!(
            taps.coeffs(1),
            &[one_seventh, three_sevenths, three_sevenths]
        );

        // Row [0, 70, 140, 210] -> (3*0 + 3*70 + 140) / 7 = 50 and (70 + 3*140 + 3*210) / 7 = 160.
        let img = RgbImage::from_fn(4, 1, |x, _| image::Rgb([(70 * x) as u8; 3]));
        let out = resize(&img, 2, 1);
        assert_eq!(out.as_raw(), &[50, 50, 50, 160, 160, 160]);
    }

    #[test]
    fn unchanged_size_is_a_copy_and_constant_stays_constant() {
        let img = RgbImage::from_fn(7, 5, |x, y| image::Rgb([x as u8, y as u8, (x * y) as u8]));
        assert_eq!(resize(&img, 7, 5), img);
        let flat = RgbImage::from_pixel(13, 9, image::Rgb([200, 17, 255]));
        for (w, h) in [(5, 4), (31, 20), (13, 2), (1, 1)] {
            assert_eq!(
                resize(&flat, w, h),
                RgbImage::from_pixel(w, h, image::Rgb([200, 17, 255]))
            );
        }
    }

    type HorizontalRows = dyn Fn(&[u8], usize, Range<usize>, &Taps, &mut [u8]);

    /// Image rows through the portable pass and the AVX2 one (when the CPU has it), for shrinking
    /// and growing filters of 1 to 9 taps, in pairs and alone, up to the image's last byte.
    #[test]
    fn portable_and_avx2_horizontal_passes_agree() {
        // 61 pixels wide, read 4 at a time by the pair's interleave, and images narrower than
        // its first step of 16 bytes.
        for (in_w, widths) in [
            (61, &[15, 30, 45, 60, 61, 62, 100, 183][..]),
            (5, &[1, 2, 4, 9][..]),
            (1, &[1, 3][..]),
        ] {
            let img = RgbImage::from_fn(in_w, 7, |x, y| {
                image::Rgb([(x * 37 + y) as u8, (x * x * 3) as u8, (255 - x * 4) as u8])
            });
            for &width in widths {
                // Seven rows (three pairs and the last row alone), six, and one inside the image.
                for rows in [0..7, 1..7, 3..4] {
                    let passes = |h| Passes {
                        img: &img,
                        cols: 0..width,
                        rows: rows.clone(),
                        horizontal: Some(h),
                        vertical: None,
                    };
                    let taps = Rc::new(Taps::new(in_w, width, 0..width));
                    let run = |f: &HorizontalRows| {
                        let mut out = Vec::new();
                        passes(taps.clone()).run(|_, row| out.extend_from_slice(row), f);
                        out
                    };
                    let portable = run(&horizontal_rows);
                    assert_eq!(portable.len(), rows.len() * width as usize * 3);
                    #[cfg(target_arch = "x86_64")]
                    if crate::cpu::avx2() {
                        // SAFETY: the CPU has AVX2.
                        let avx2 =
                            run(&|s, st, r, t, m| unsafe { horizontal_rows_avx2(s, st, r, t, m) });
                        assert_eq!(
                            avx2, portable,
                            "{in_w} -> {width} columns ({} taps), rows {rows:?}",
                            taps.width
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn window_equals_slice_of_full_resize() {
        let img = RgbImage::from_fn(37, 23, |x, y| {
            image::Rgb([
                (x * 7 + y * 3) as u8,
                (x * x + y) as u8,
                ((x ^ y) * 11) as u8,
            ])
        });
        for (w, h) in [(20, 40), (37, 11), (50, 23), (9, 9)] {
            let full = resize(&img, w, h);
            let (cols, rows) = (w / 4..w - w / 5, h / 3..h - 1);
            let window = resize_window(&img, w, h, cols.clone(), rows.clone());
            let expected = image::imageops::crop_imm(
                &full,
                cols.start,
                rows.start,
                cols.len() as u32,
                rows.len() as u32,
            )
            .to_image();
            assert_eq!(window, expected, "window of a 37x23 -> {w}x{h} resize");
        }
    }
}
