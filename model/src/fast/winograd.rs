//! 3×3, stride 1, padding 1 convolutions by Winograd's minimal filtering F(4×4, 3×3) (Lavin &
//! Gray, "Fast Algorithms for Convolutional Neural Networks", CVPR 2016, arXiv:1509.09308):
//! each 4×4 output tile comes from a 6×6 input tile with 36 multiplications per (c_in, c_out)
//! pair instead of 144, which cuts the work of GoogLeNet's 3×3 convs (two thirds of its FLOPs)
//! by 4× on full tiles (interpolation points 0, ±1, ±2 and ∞).
//!
//! ```text
//! Y = Aᵀ [ (G g Gᵀ) ⊙ (Bᵀ d B) ] A          g: 3×3 kernel, d: 6×6 input tile, Y: 4×4 output
//!
//! Bᵀ = | 4  0 −5  0  1  0 |     G = |  ¼     0     0  |     Aᵀ = | 1  1  1  1  1  0 |
//!      | 0 −4 −4  1  1  0 |         | −⅙    −⅙    −⅙  |          | 0  1 −1  2 −2  0 |
//!      | 0  4 −4 −1  1  0 |         | −⅙     ⅙    −⅙  |          | 0  1  1  4  4  0 |
//!      | 0 −2 −1  2  1  0 |         | 1/24  1/12  ⅙  |          | 0  1 −1  8 −8  1 |
//!      | 0  2 −1 −2  1  0 |         | 1/24 −1/12  ⅙  |
//!      | 0  4  0 −5  0  1 |         |  0     0     1  |
//! ```
//!
//! Summed over the input channels, the element-wise product is 36 gemms, one per position ξ of
//! the 6×6 transformed tile: `M_ξ[tiles × c_out] = V_ξ[tiles × c_in] · U_ξ[c_in × c_out]`, with
//! `U = G g Gᵀ` computed once at load (in f64, rounded once). V and M are stored position-major
//! (`[ξ][tile][channel]`), so each gemm reads and writes dense matrices, and the 36 of them split
//! across threads by position; the transforms split by tiles.
//!
//! A conv can also run as one step of blocks of [`BLOCK`] tiles ([`Winograd::fused_step`]): each
//! block's input transform, 36 products and output transform back to back in a member's own
//! scratch, which stays in L2; U is then read once a block instead of once. Both ways compute
//! each tile's floats identically.

use std::ops::Range;
use std::ptr::NonNull;
use std::sync::Mutex;

use super::gemm::Format;
use super::gemm::{gemm, Epilogue, Packed};
use super::team::{self, Parts, Work};
use super::vector::Vector;
use super::{ColumnsMut, View};

/// Output pixels along a tile's side.
const M: usize = 4;
/// Input pixels along a tile's side: `M + 3 − 1`.
const T: usize = 6;
/// Positions of a transformed tile.
const XI: usize = T * T;
/// Tiles a part of [`Winograd::fused_step`] takes.
const BLOCK: usize = 12;

/// A 3×3 conv (stride 1, padding 1) with its BatchNorm folded in, its kernel transformed once.
#[derive(Debug, Clone)]
pub(crate) struct Winograd {
    /// `U_ξ = (G g Gᵀ)_ξ` for ξ = 0..36, each `c_in × c_out`.
    u: Vec<Packed>,
    bias: Vec<f32>,
    pub(crate) c_in: usize,
    pub(crate) c_out: usize,
}

/// Tiles of an `n`-image batch of `h` × `w` pixels: (tile rows, tile columns, all tiles).
fn tiles(n: usize, h: usize, w: usize) -> (usize, usize, usize) {
    let (th, tw) = (h.div_ceil(M), w.div_ceil(M));
    (th, tw, n * th * tw)
}

impl Winograd {
    /// Transforms a folded conv's kernel, stored in `format`; the conv must be 3×3 with
    /// stride 1 and padding 1.
    pub(crate) fn new(conv: &candle_nn::Conv2d, format: Format) -> candle_core::Result<Self> {
        let (c_out, c_in, kh, kw) = conv.weight().dims4()?;
        let cfg = conv.config();
        if (kh, kw, cfg.stride, cfg.padding, cfg.dilation, cfg.groups) != (3, 3, 1, 1, 1, 1) {
            candle_core::bail!("Winograd F(4x4, 3x3) needs a 3x3 conv with stride 1, padding 1");
        }
        let g = conv.weight().flatten_all()?.to_vec1::<f32>()?;
        let bias = match conv.bias() {
            Some(b) => b.to_vec1::<f32>()?,
            None => vec![0.0; c_out],
        };
        let mut u = vec![0f32; XI * c_in * c_out];
        for co in 0..c_out {
            for ci in 0..c_in {
                let k = &g[(co * c_in + ci) * 9..][..9];
                let t = kernel_transform(k.try_into().expect("9 taps"));
                for (xi, v) in t.iter().enumerate() {
                    u[(xi * c_in + ci) * c_out + co] = *v;
                }
            }
        }
        let u = u
            .chunks_exact(c_in * c_out)
            .map(|u| Packed::new(u, c_in, c_out, format))
            .collect();
        Ok(Self {
            u,
            bias,
            c_in,
            c_out,
        })
    }

    /// Floats of the transformed input (V) and of the gemms' output (M) for `n` images of
    /// `h` × `w`.
    pub(crate) fn scratch_len(&self, n: usize, h: usize, w: usize) -> (usize, usize) {
        let (_, _, tiles) = tiles(n, h, w);
        (XI * tiles * self.c_in, XI * tiles * self.c_out)
    }

    /// `dst = relu(conv(src) + b)` on `output` (same size as `input`) in its three steps, with
    /// `v` and `m` as scratch of at least [`Winograd::scratch_len`] floats.
    #[cfg(test)]
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn forward(
        &self,
        src: &[f32],
        input: View,
        v: &mut [f32],
        m: &mut [f32],
        dst: &mut [f32],
        output: View,
        threads: usize,
    ) {
        self.input_step(src, input, v, threads).run_alone(threads);
        self.products_step(v, m, input).run_alone(threads);
        self.output_step(m, ColumnsMut::of(dst, output), threads)
            .run_alone(threads);
    }

    /// `V = Bᵀ d B` of every tile of `input` into `v`, as the parts of a step: a few bands of
    /// tiles per thread, each band a slice of every position's plane.
    pub(crate) fn input_step<'a>(
        &self,
        src: &'a [f32],
        input: View,
        v: &'a mut [f32],
        threads: usize,
    ) -> impl Parts + 'a {
        assert_eq!(input.c, self.c_in, "Winograd input channels");
        let (th, tw, tiles) = tiles(input.n, input.h, input.w);
        let ci = self.c_in;
        let band = tiles.div_ceil(team::parts_for(tiles, threads.max(1)));
        let mut bands: Vec<Vec<&mut [f32]>> = Vec::new();
        for plane in v[..XI * tiles * ci].chunks_exact_mut(tiles * ci) {
            for (i, part) in plane.chunks_mut(band * ci).enumerate() {
                if bands.len() <= i {
                    bands.push(Vec::with_capacity(XI));
                }
                bands[i].push(part);
            }
        }
        let bands: Vec<Mutex<Vec<&mut [f32]>>> = bands.into_iter().map(Mutex::new).collect();
        let zeros = vec![0f32; ci];
        Work(bands.len(), move |_: usize, i: usize| {
            let mut planes = bands[i].lock().expect("each band has one thread");
            for local in 0..planes[0].len() / ci {
                let t = i * band + local;
                tile_in(
                    src,
                    input,
                    &zeros,
                    locate(t, (th, tw)),
                    &mut planes,
                    local * ci,
                );
            }
        })
    }

    /// The 36 gemms `M_ξ = V_ξ U_ξ` of the tiles of `input` as the parts of a step: each thread
    /// takes the next product as it finishes one.
    pub(crate) fn products_step<'a>(
        &'a self,
        v: &'a [f32],
        m: &'a mut [f32],
        input: View,
    ) -> impl Parts + 'a {
        let (_, _, tiles) = tiles(input.n, input.h, input.w);
        let (ci, co) = (self.c_in, self.c_out);
        let v = &v[..XI * tiles * ci];
        let planes: Vec<Mutex<&mut [f32]>> = m[..XI * tiles * co]
            .chunks_exact_mut(tiles * co)
            .map(Mutex::new)
            .collect();
        Work(XI, move |_: usize, xi: usize| {
            let lhs = &v[xi * tiles * ci..][..tiles * ci];
            let mut plane = planes[xi].lock().expect("each product has one thread");
            gemm(
                tiles,
                lhs,
                ci,
                &self.u[xi],
                &mut plane,
                co,
                Epilogue::None,
                1,
            );
        })
    }

    /// Floats of scratch each member of the team needs for [`Winograd::fused_step`].
    pub(crate) fn block_scratch_len(&self) -> usize {
        XI * BLOCK * (self.c_in + self.c_out)
    }

    /// The whole conv of `input` into the columns `out` as the parts of one step, a block of
    /// [`BLOCK`] tiles a part: the block's input transform, its 36 products and its output
    /// transform run back to back in the member's own `scratch` (a [`Winograd::block_scratch_len`]
    /// slice of it for each of `threads` members), so that V and M stay in the core's L2 instead
    /// of passing through memory; U is read once a block.
    pub(crate) fn fused_step<'a>(
        &'a self,
        src: &'a [f32],
        input: View,
        out: ColumnsMut<'a>,
        scratch: &'a mut [f32],
        threads: usize,
    ) -> impl Parts + 'a {
        assert_eq!(input.c, self.c_in, "Winograd input channels");
        let output = out.view;
        assert_eq!(output.c, self.c_out, "Winograd output channels");
        assert_eq!(
            (output.n, output.h, output.w),
            (input.n, input.h, input.w),
            "Winograd sizes"
        );
        let (th, tw, tiles) = tiles(input.n, input.h, input.w);
        let (ci, co) = (self.c_in, self.c_out);
        let members: Vec<Mutex<&mut [f32]>> = scratch
            .chunks_exact_mut(self.block_scratch_len())
            .take(threads.max(1))
            .map(Mutex::new)
            .collect();
        assert_eq!(
            members.len(),
            threads.max(1),
            "Winograd: scratch for every member"
        );
        let zeros = vec![0f32; ci];
        Work(tiles.div_ceil(BLOCK), move |member: usize, block: usize| {
            let mut scratch = members[member]
                .lock()
                .expect("a member runs one part at a time");
            let (v, m) = scratch.split_at_mut(XI * BLOCK * ci);
            let first = block * BLOCK;
            let count = BLOCK.min(tiles - first);
            let mut planes: Vec<&mut [f32]> = v.chunks_exact_mut(BLOCK * ci).collect();
            for local in 0..count {
                tile_in(
                    src,
                    input,
                    &zeros,
                    locate(first + local, (th, tw)),
                    &mut planes,
                    local * ci,
                );
            }
            drop(planes);
            for (xi, u) in self.u.iter().enumerate() {
                let lhs = &v[xi * BLOCK * ci..][..count * ci];
                let plane = &mut m[xi * BLOCK * co..][..count * co];
                gemm(count, lhs, ci, u, plane, co, Epilogue::None, 1);
            }
            for local in 0..count {
                let tile = Positions {
                    m,
                    plane: BLOCK * co,
                    at: local * co,
                };
                // SAFETY: a block's tiles, and so their pixels, are its own.
                unsafe { tile_out(tile, &self.bias, &out, locate(first + local, (th, tw))) };
            }
        })
    }

    /// `Y = Aᵀ M A` + bias through ReLU into the columns `out`, as the parts of a step: bands of
    /// tile rows (M image rows each) across the batch's images, tile row r being row r % th of
    /// image r / th.
    pub(crate) fn output_step<'a>(
        &'a self,
        m: &'a [f32],
        out: ColumnsMut<'a>,
        threads: usize,
    ) -> impl Parts + 'a {
        let output = out.view;
        assert_eq!(output.c, self.c_out, "Winograd output channels");
        let (th, tw, tiles) = tiles(output.n, output.h, output.w);
        let co = self.c_out;
        let m = &m[..XI * tiles * co];
        let rows = output.n * th;
        let band = rows.div_ceil(team::parts_for(rows, threads.max(1)));
        Work(rows.div_ceil(band), move |_: usize, i: usize| {
            for r in i * band..((i + 1) * band).min(rows) {
                let (b, ty) = (r / th, r % th);
                for tx in 0..tw {
                    let t = r * tw + tx;
                    let tile = Positions {
                        m,
                        plane: tiles * co,
                        at: t * co,
                    };
                    // SAFETY: a band's tiles, and so their pixels, are its own.
                    unsafe { tile_out(tile, &self.bias, &out, (b, ty, tx)) };
                }
            }
        })
    }
}

/// One tile's transformed outputs: position ξ's channels start at `m[ξ · plane + at]`.
#[derive(Clone, Copy)]
pub(crate) struct Positions<'a> {
    m: &'a [f32],
    plane: usize,
    at: usize,
}

/// Tile `t` of a batch whose images have `th` × `tw` tiles: (image, tile row, tile column).
fn locate(t: usize, (th, tw): (usize, usize)) -> (usize, usize, usize) {
    (t / (th * tw), t / tw % th, t % tw)
}

/// `Bᵀ d B` of tile `(b, ty, tx)` of `input` (pixels outside it read as `zeros`) into
/// `planes[ξ][at ..]`.
fn tile_in(
    src: &[f32],
    input: View,
    zeros: &[f32],
    (b, ty, tx): (usize, usize, usize),
    planes: &mut [&mut [f32]],
    at: usize,
) {
    // Loops over an array of `zeros`, not std::array::from_fn, whose closures ran as calls.
    let mut pixels: [[&[f32]; T]; T] = [[zeros; T]; T];
    for (r, row) in pixels.iter_mut().enumerate() {
        let y = (M * ty + r).wrapping_sub(1);
        if y >= input.h {
            continue;
        }
        for (c, pixel) in row.iter_mut().enumerate() {
            let x = (M * tx + c).wrapping_sub(1);
            if x < input.w {
                let at = input.at(b, y, x);
                *pixel = &src[at..at + input.c];
            }
        }
    }
    input_transform(&pixels, planes, at);
}

/// `Aᵀ M A` + bias through ReLU of tile `(b, ty, tx)` into its pixels of `out` inside the image.
///
/// # Safety
/// No other thread touches the tile's pixels of `out` meanwhile.
unsafe fn tile_out(
    tile: Positions,
    bias: &[f32],
    out: &ColumnsMut,
    (b, ty, tx): (usize, usize, usize),
) {
    let output = out.view;
    // Loops, not std::array::from_fn, as in `tile_in`.
    let mut pixels: [[Option<&mut [f32]>; M]; M] = [const { [const { None }; M] }; M];
    for (dy, row) in pixels.iter_mut().enumerate() {
        for (dx, pixel) in row.iter_mut().enumerate() {
            let (y, x) = (M * ty + dy, M * tx + dx);
            if y < output.h && x < output.w {
                // SAFETY: the caller's contract.
                *pixel = Some(unsafe { out.pixel(b, y, x) });
            }
        }
    }
    output_transform(tile, bias, &mut pixels);
}

/// `G g Gᵀ` for one 3×3 kernel (row-major), computed in f64 and rounded once.
fn kernel_transform(g: &[f32; 9]) -> [f32; XI] {
    const G: [[f64; 3]; T] = [
        [1.0 / 4.0, 0.0, 0.0],
        [-1.0 / 6.0, -1.0 / 6.0, -1.0 / 6.0],
        [-1.0 / 6.0, 1.0 / 6.0, -1.0 / 6.0],
        [1.0 / 24.0, 1.0 / 12.0, 1.0 / 6.0],
        [1.0 / 24.0, -1.0 / 12.0, 1.0 / 6.0],
        [0.0, 0.0, 1.0],
    ];
    let mut out = [0f32; XI];
    for i in 0..T {
        for j in 0..T {
            let mut s = 0f64;
            for a in 0..3 {
                for b in 0..3 {
                    s += G[i][a] * f64::from(g[a * 3 + b]) * G[j][b];
                }
            }
            out[i * T + j] = s as f32;
        }
    }
    out
}

/// `Bᵀ d` along one axis: six vectors to six.
#[inline(always)]
fn b_t<V: Vector>([d0, d1, d2, d3, d4, d5]: [V; T]) -> [V; T] {
    // SAFETY: values of V exist, so the CPU has its features (see `vector`).
    let [two, four, five] = unsafe { [V::splat(2.0), V::splat(4.0), V::splat(5.0)] };
    // SAFETY: as above.
    let minus_four = unsafe { V::splat(-4.0) };
    [
        four.mul(d0).sub(five.mul(d2)).add(d4),
        minus_four.mul(d1.add(d2)).add(d3).add(d4),
        four.mul(d1.sub(d2)).sub(d3).add(d4),
        two.mul(d3.sub(d1)).sub(d2).add(d4),
        two.mul(d1.sub(d3)).sub(d2).add(d4),
        four.mul(d1).sub(five.mul(d3)).add(d5),
    ]
}

/// `Aᵀ m` along one axis: six vectors to four.
#[inline(always)]
fn a_t<V: Vector>([m0, m1, m2, m3, m4, m5]: [V; T]) -> [V; M] {
    // SAFETY: as in `b_t`.
    let [two, four, eight] = unsafe { [V::splat(2.0), V::splat(4.0), V::splat(8.0)] };
    let (p12, d12) = (m1.add(m2), m1.sub(m2));
    let (p34, d34) = (m3.add(m4), m3.sub(m4));
    [
        m0.add(p12).add(p34),
        d12.add(two.mul(d34)),
        p12.add(four.mul(p34)),
        d12.add(eight.mul(d34)).add(m5),
    ]
}

simd_dispatch! {
    /// `Bᵀ d B` of one 6×6 tile, for all its channels: `pixels[r][col]` holds the channels of
    /// the tile's pixel (r, col); position ξ goes to `planes[ξ][at ..]`.
    fn input_transform<V>(pixels: &[[&[f32]; T]; T], planes: &mut [&mut [f32]], at: usize) {
        let c = pixels[0][0].len();
        assert!(
            pixels.iter().flatten().all(|p| p.len() == c)
                && planes.len() == XI
                && planes.iter().all(|p| p.len() >= at + c),
            "Winograd input transform: {c} channels a pixel and a position"
        );
        // The pixels column by column: columns[col][r] is pixel (r, col).
        let mut columns = [[std::ptr::null(); T]; T];
        for (r, pixels) in pixels.iter().enumerate() {
            for (column, pixel) in columns.iter_mut().zip(pixels) {
                column[r] = pixel.as_ptr();
            }
        }
        let mut dst = [std::ptr::null_mut(); XI];
        for (dst, plane) in dst.iter_mut().zip(planes.iter_mut()) {
            *dst = plane[at..].as_mut_ptr();
        }
        let full = c - c % V::LANES;
        // SAFETY: every pointer is to c floats, checked above, and channels end at c.
        unsafe {
            input_channels::<V>(&columns, &dst, 0..full);
            input_channels::<f32>(&columns, &dst, full..c);
        }
    }
}

/// [`input_transform`] of `channels`, [`Vector::LANES`] of them at a time (their count a
/// multiple of it), from the tile's pixels (`src[col][r]`: pixel (r, col)) to the positions
/// `dst[ξ]`.
///
/// # Safety
/// Each pointer is to `channels.end` floats, `dst`'s to floats nothing else uses meanwhile, and
/// only the variant of [`input_transform`] compiled for `V`'s features calls this with `V`.
#[inline(always)]
unsafe fn input_channels<V: Vector>(
    src: &[[*const f32; T]; T],
    dst: &[*mut f32; XI],
    channels: Range<usize>,
) {
    for start in channels.step_by(V::LANES) {
        // Row r of (Bᵀ d) B is b_t of row r of Bᵀ d. Each row's six vectors are computed as
        // the row needs them, from the pixels again: the 36 of Bᵀ d do not fit in the
        // registers at once, and their spills to the stack cost more than the loads from L1
        // this repeats. (Functions, not closures: a closure called at several places ran as an
        // out-of-line call compiled without the SIMD features.)
        // SAFETY: the caller's contract.
        unsafe {
            input_row::<V, 0>(src, dst, start);
            input_row::<V, 1>(src, dst, start);
            input_row::<V, 2>(src, dst, start);
            input_row::<V, 3>(src, dst, start);
            input_row::<V, 4>(src, dst, start);
            input_row::<V, 5>(src, dst, start);
        }
    }
}

/// Row `R` of `(Bᵀ d) B` for the channels from `start` (a constant row, so that only its row of
/// each column's b_t is computed).
///
/// # Safety
/// As [`input_channels`], `start + V::LANES` within its channels.
#[inline(always)]
unsafe fn input_row<V: Vector, const R: usize>(
    src: &[[*const f32; T]; T],
    dst: &[*mut f32; XI],
    start: usize,
) {
    // SAFETY: the caller's contract.
    let row = unsafe {
        [
            b_t(column::<V>(&src[0], start))[R],
            b_t(column::<V>(&src[1], start))[R],
            b_t(column::<V>(&src[2], start))[R],
            b_t(column::<V>(&src[3], start))[R],
            b_t(column::<V>(&src[4], start))[R],
            b_t(column::<V>(&src[5], start))[R],
        ]
    };
    for (j, v) in b_t(row).into_iter().enumerate() {
        // SAFETY: the caller's contract.
        unsafe { v.store(dst[R * T + j].add(start)) };
    }
}

/// The vectors at the six pointers of a column of pixels or positions, from channel `start`.
///
/// # Safety
/// As [`input_row`].
#[inline(always)]
unsafe fn column<V: Vector>(pointers: &[*const f32; T], start: usize) -> [V; T] {
    // SAFETY: the caller's contract.
    unsafe {
        [
            V::load(pointers[0].add(start)),
            V::load(pointers[1].add(start)),
            V::load(pointers[2].add(start)),
            V::load(pointers[3].add(start)),
            V::load(pointers[4].add(start)),
            V::load(pointers[5].add(start)),
        ]
    }
}

simd_dispatch! {
    /// `Aᵀ M A` of one tile, plus bias, through ReLU: output pixel (dy, dx) of the tile goes to
    /// `pixels[dy][dx]` unless it is outside the image.
    fn output_transform<V>(
        tile: Positions,
        bias: &[f32],
        pixels: &mut [[Option<&mut [f32]>; M]; M]
    ) {
        let c = bias.len();
        assert!(
            tile.at + (XI - 1) * tile.plane + c <= tile.m.len()
                && pixels.iter().flatten().flatten().all(|p| p.len() == c),
            "Winograd output transform: {c} channels a position and a pixel"
        );
        // The positions column by column: columns[col][r] is position r·T + col.
        let mut columns = [[std::ptr::null(); T]; T];
        for xi in 0..XI {
            columns[xi % T][xi / T] = tile.m[xi * tile.plane + tile.at..].as_ptr();
        }
        let mut dst = [[None; M]; M];
        for (dst, pixels) in dst.iter_mut().zip(pixels.iter_mut()) {
            for (dst, pixel) in dst.iter_mut().zip(pixels.iter_mut()) {
                *dst = pixel.as_mut().map(|p| NonNull::from(&mut **p).cast());
            }
        }
        let full = c - c % V::LANES;
        // SAFETY: as in `input_transform`.
        unsafe {
            output_channels::<V>(&columns, bias.as_ptr(), &dst, 0..full);
            output_channels::<f32>(&columns, bias.as_ptr(), &dst, full..c);
        }
    }
}

/// [`output_transform`] of `channels`, as [`input_channels`]: from the transformed tile
/// (`src[col][r]`: position r·T + col) and the bias at `bias` to the pixels `dst[dy][dx]` inside
/// the image.
///
/// # Safety
/// As [`input_channels`].
#[inline(always)]
unsafe fn output_channels<V: Vector>(
    src: &[[*const f32; T]; T],
    bias: *const f32,
    dst: &[[Option<NonNull<f32>>; M]; M],
    channels: Range<usize>,
) {
    for start in channels.step_by(V::LANES) {
        // Row dy of (Aᵀ M) A is a_t of row dy of Aᵀ M, computed as the row needs it (as in
        // `input_channels`).
        // SAFETY: the caller's contract.
        unsafe {
            let b = V::load(bias.add(start));
            output_row::<V, 0>(src, b, dst, start);
            output_row::<V, 1>(src, b, dst, start);
            output_row::<V, 2>(src, b, dst, start);
            output_row::<V, 3>(src, b, dst, start);
        }
    }
}

/// Row `DY` of `(Aᵀ M) A` + `b`, through ReLU, for the channels from `start` (a constant row,
/// as in [`input_row`]).
///
/// # Safety
/// As [`input_row`].
#[inline(always)]
unsafe fn output_row<V: Vector, const DY: usize>(
    src: &[[*const f32; T]; T],
    b: V,
    dst: &[[Option<NonNull<f32>>; M]; M],
    start: usize,
) {
    // SAFETY: the caller's contract.
    let row = unsafe {
        [
            a_t(column::<V>(&src[0], start))[DY],
            a_t(column::<V>(&src[1], start))[DY],
            a_t(column::<V>(&src[2], start))[DY],
            a_t(column::<V>(&src[3], start))[DY],
            a_t(column::<V>(&src[4], start))[DY],
            a_t(column::<V>(&src[5], start))[DY],
        ]
    };
    // SAFETY: as in `b_t`.
    let zero = unsafe { V::splat(0.0) };
    for (y, pixel) in a_t(row).into_iter().zip(dst[DY]) {
        if let Some(pixel) = pixel {
            // SAFETY: the caller's contract.
            unsafe { y.add(b).max(zero).store(pixel.as_ptr().add(start)) };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Tensor};
    use candle_nn::{Conv2d, Conv2dConfig};

    /// Both transforms of one tile of `c` channels on vectors of kind `V` (then single floats
    /// for the channels after the last whole vector), as the dispatched functions run them:
    /// (the 36 positions, the 16 output pixels). Pixel (r, col) and position ξ of channel `i`
    /// hold distinct values, some negative, so that the ReLU keeps some outputs and not others.
    ///
    /// # Safety
    /// The CPU has `V`'s features.
    unsafe fn transforms_on<V: Vector>(c: usize) -> (Vec<f32>, Vec<f32>) {
        let val = |i: usize| ((i * 7919 % 61) as f32 - 30.0) / 7.0;
        let pixels: Vec<Vec<f32>> = (0..XI)
            .map(|p| (0..c).map(|i| val(p * c + i)).collect())
            .collect();
        let mut src = [[std::ptr::null(); T]; T];
        for (p, pixel) in pixels.iter().enumerate() {
            src[p % T][p / T] = pixel.as_ptr();
        }
        // Every pointer into a buffer from one pointer to its start.
        let mut planes = vec![f32::NAN; XI * c];
        let base = planes.as_mut_ptr();
        let dst: [*mut f32; XI] = std::array::from_fn(|xi| base.wrapping_add(xi * c));
        let full = c - c % V::LANES;
        // SAFETY: every pointer is to c floats; the caller's contract.
        unsafe {
            input_channels::<V>(&src, &dst, 0..full);
            input_channels::<f32>(&src, &dst, full..c);
        }
        // The positions back through the output transform (as if the products were the identity).
        let mut columns = [[std::ptr::null(); T]; T];
        for xi in 0..XI {
            columns[xi % T][xi / T] = base.wrapping_add(xi * c).cast_const();
        }
        let bias: Vec<f32> = (0..c).map(|i| val(i + 3) / 4.0).collect();
        let mut out = vec![f32::NAN; M * M * c];
        let base = out.as_mut_ptr();
        let pixel = |i: usize| NonNull::new(base.wrapping_add(i * c));
        let dst: [[Option<NonNull<f32>>; M]; M] =
            std::array::from_fn(|dy| std::array::from_fn(|dx| pixel(dy * M + dx)));
        // SAFETY: as above.
        unsafe {
            output_channels::<V>(&columns, bias.as_ptr(), &dst, 0..full);
            output_channels::<f32>(&columns, bias.as_ptr(), &dst, full..c);
        }
        (planes, out)
    }

    /// Every vector kind computes both transforms with the same operations in the same order as
    /// single floats do, so their floats are the same bits: whole vectors and a tail of single
    /// channels (19 and 5 channels), and fewer channels than a vector (3).
    fn transforms_match_single_floats<V: Vector>(kind: &str) {
        let bits = |v: Vec<f32>| v.into_iter().map(f32::to_bits).collect::<Vec<_>>();
        for c in [19, 5, 3] {
            // SAFETY: f32 needs no features; the caller's CPU has V's.
            let (want, got) = unsafe { (transforms_on::<f32>(c), transforms_on::<V>(c)) };
            assert_eq!(
                bits(got.0),
                bits(want.0.clone()),
                "{kind}, {c} channels: input"
            );
            assert_eq!(
                bits(got.1),
                bits(want.1.clone()),
                "{kind}, {c} channels: output"
            );
            assert!(want.1.contains(&0.0) && want.1.iter().any(|&v| v > 0.0));
        }
    }

    #[test]
    fn portable_lanes_transform_as_single_floats() {
        transforms_match_single_floats::<crate::fast::vector::Lanes>("lanes");
    }

    #[cfg(target_arch = "aarch64")]
    #[test]
    fn neon_transforms_as_single_floats() {
        transforms_match_single_floats::<crate::fast::vector::Neon>("NEON");
    }

    #[test]
    fn kernel_transform_by_hand() {
        // g = 1 2 3 / 4 5 6 / 7 8 9. Corners: G's first row picks ¼ g[0][·] and its last row
        // g[2][·], so U[0][0] = ¼·¼·1 = 1/16, U[0][5] = ¼·3 = 0.75, U[5][5] = 9.
        // U[1][1]: row 1 of G g is −⅙(g0 + g1 + g2) = (−2, −2.5, −3); times column 1 of Gᵀ,
        // −⅙(x0 + x1 + x2): ⅙·7.5 = 1.25.
        // U[3][5]: row 3 of G g is g0/24 + g1/12 + g2/6 = (1/24 + 4/12 + 7/6, …); its last
        // entry (3/24 + 6/12 + 9/6) = 2.125 is what column 5 of Gᵀ picks.
        let u = kernel_transform(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]);
        assert_eq!(u[0], 1.0 / 16.0);
        assert_eq!(u[5], 0.75);
        assert_eq!(u[35], 9.0);
        assert_eq!(u[T + 1], 1.25);
        assert_eq!(u[3 * T + 5], 2.125);
    }

    #[test]
    fn matches_the_direct_convolution_on_odd_sizes_and_column_views() {
        // 3 channels in and 2 out (the transforms' single-channel loop alone), then 19 in and
        // 27 out: whole vectors of 16 or 8 lanes and then single channels, in both transforms.
        for (ci, co) in [(3, 2), (19, 27)] {
            matches_the_direct_convolution(ci, co);
        }
    }

    fn matches_the_direct_convolution(ci: usize, co: usize) {
        // Three 9x10 images (the last tile row and column are partial: 9 tiles an image), ci
        // channels in, co out; the input is columns 1..ci + 1 of a matrix one column wider on
        // each side, the output likewise; the conv by the definition beside it, in f64. On 1
        // thread the bands of tile rows of the three steps cross from one image to the next; on
        // 2 and 3, each band is one tile row. The fused step's blocks of 12 tiles cross images
        // too, and the last is short; it must give the three steps' floats bit for bit.
        let (n, h, w) = (3, 9, 10);
        let val = |i: usize| ((i * 7919 % 23) as f32 - 11.0) / 8.0;
        let kernel: Vec<f32> = (0..co * ci * 9).map(|i| val(i + 5)).collect();
        let bias: Vec<f32> = (0..co).map(|o| [0.25f32, -0.5][o % 2]).collect();
        let weight = Tensor::from_slice(&kernel, (co, ci, 3, 3), &Device::Cpu).unwrap();
        let b = Tensor::from_slice(&bias, co, &Device::Cpu).unwrap();
        let config = Conv2dConfig {
            padding: 1,
            ..Default::default()
        };
        let conv = Winograd::new(&Conv2d::new(weight, Some(b), config), Format::F32).unwrap();
        assert!(tiles(n, h, w).2 > 2 * BLOCK, "more than two blocks");
        let input = View {
            stride: ci + 2,
            offset: 1,
            ..View::dense(n, h, w, ci)
        };
        let x: Vec<f32> = (0..input.len()).map(val).collect();
        let (vl, ml) = conv.scratch_len(n, h, w);
        let out = View {
            stride: co + 2,
            offset: 1,
            ..View::dense(n, h, w, co)
        };
        for threads in [1, 2, 3] {
            let (mut v, mut m) = (vec![f32::NAN; vl], vec![f32::NAN; ml]);
            let mut y = vec![f32::NAN; out.len()];
            conv.forward(&x, input, &mut v, &mut m, &mut y, out, threads);
            let mut fused = vec![f32::NAN; out.len()];
            let mut blocks = vec![f32::NAN; threads * conv.block_scratch_len()];
            conv.fused_step(
                &x,
                input,
                ColumnsMut::of(&mut fused, out),
                &mut blocks,
                threads,
            )
            .run_alone(threads);
            let bits = |y: &[f32]| y.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(
                bits(&fused),
                bits(&y),
                "{ci} -> {co} channels, {threads} threads: fused and three steps"
            );
            for b in 0..n {
                for oy in 0..h {
                    for ox in 0..w {
                        for o in 0..co {
                            let mut s = f64::from(bias[o]);
                            // The sum of the terms' sizes, which the rounding errors scale with.
                            let mut size = s.abs();
                            for c in 0..ci {
                                for ky in 0..3 {
                                    for kx in 0..3 {
                                        let (iy, ix) =
                                            ((oy + ky).wrapping_sub(1), (ox + kx).wrapping_sub(1));
                                        if iy < h && ix < w {
                                            let k = kernel[((o * ci + c) * 3 + ky) * 3 + kx];
                                            let at = input.at(b, iy, ix) + c;
                                            let term = f64::from(k) * f64::from(x[at]);
                                            s += term;
                                            size += term.abs();
                                        }
                                    }
                                }
                            }
                            let got = y[out.at(b, oy, ox) + o];
                            let want = s.max(0.0) as f32;
                            assert!(
                                f64::from((got - want).abs()) < 1e-6 * size,
                                "{ci} -> {co}, {threads} threads, image {b} ({oy},{ox},{o}): \
                                 {got} vs {want}"
                            );
                        }
                    }
                }
            }
            // The columns beside the output's are left alone.
            for p in 0..n * h * w {
                let first = p * out.stride;
                assert!(
                    y[first].is_nan(),
                    "{threads} threads: column 0 of pixel {p}"
                );
                if first + co + 1 < y.len() {
                    assert!(
                        y[first + co + 1].is_nan(),
                        "{threads} threads: the column after pixel {p}'s"
                    );
                }
            }
            assert!(y.iter().any(|&v| v > 0.5), "ReLU left something to compare");
        }
    }
}
