//! 3×3, stride 1, padding 1 convolutions by Winograd's minimal filtering F(2×2, 3×3) (Lavin &
//! Gray, "Fast Algorithms for Convolutional Neural Networks", CVPR 2016, arXiv:1509.09308):
//! each 2×2 output tile comes from a 4×4 input tile with 16 multiplications per (c_in, c_out)
//! pair instead of 36, which cuts the work of GoogLeNet's 3×3 convs (two thirds of its FLOPs)
//! by 2.25× on full tiles.
//!
//! ```text
//! Y = Aᵀ [ (G g Gᵀ) ⊙ (Bᵀ d B) ] A          g: 3×3 kernel, d: 4×4 input tile, Y: 2×2 output
//!
//! Bᵀ = | 1  0 −1  0 |     G = | 1    0    0 |     Aᵀ = | 1  1  1  0 |
//!      | 0  1  1  0 |         | ½    ½    ½ |          | 0  1 −1 −1 |
//!      | 0 −1  1  0 |         | ½   −½    ½ |
//!      | 0  1  0 −1 |         | 0    0    1 |
//! ```
//!
//! Summed over the input channels, the element-wise product is 16 gemms, one per position ξ of
//! the 4×4 transformed tile: `M_ξ[tiles × c_out] = V_ξ[tiles × c_in] · U_ξ[c_in × c_out]`, with
//! `U = G g Gᵀ` computed once at load. V and M are stored tile-major (`[tile][ξ][channel]`), so
//! the transforms work on contiguous rows and split across threads by tiles.

use gemm::Parallelism;

use super::{par_rows, View};

/// Channels transformed together: one AVX-512 register of f32.
const LANES: usize = 16;

/// A 3×3 conv (stride 1, padding 1) with its BatchNorm folded in, its kernel transformed once.
#[derive(Debug, Clone)]
pub(crate) struct Winograd {
    /// `U_ξ = (G g Gᵀ)_ξ` for ξ = 0..16, each `c_in × c_out` row-major, one after another.
    u: Vec<f32>,
    bias: Vec<f32>,
    pub(crate) c_in: usize,
    pub(crate) c_out: usize,
}

impl Winograd {
    /// Transforms a folded conv's kernel; the conv must be 3×3 with stride 1 and padding 1.
    pub(crate) fn new(conv: &candle_nn::Conv2d) -> candle_core::Result<Self> {
        let (c_out, c_in, kh, kw) = conv.weight().dims4()?;
        let cfg = conv.config();
        if (kh, kw, cfg.stride, cfg.padding, cfg.dilation, cfg.groups) != (3, 3, 1, 1, 1, 1) {
            candle_core::bail!("Winograd F(2x2, 3x3) needs a 3x3 conv with stride 1, padding 1");
        }
        let g = conv.weight().flatten_all()?.to_vec1::<f32>()?;
        let bias = match conv.bias() {
            Some(b) => b.to_vec1::<f32>()?,
            None => vec![0.0; c_out],
        };
        let mut u = vec![0f32; 16 * c_in * c_out];
        for co in 0..c_out {
            for ci in 0..c_in {
                let k = &g[(co * c_in + ci) * 9..][..9];
                let t = kernel_transform(k.try_into().expect("9 taps"));
                for (xi, v) in t.iter().enumerate() {
                    u[(xi * c_in + ci) * c_out + co] = *v;
                }
            }
        }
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
        let tiles = n * h.div_ceil(2) * w.div_ceil(2);
        (16 * tiles * self.c_in, 16 * tiles * self.c_out)
    }

    /// `dst = relu(conv(src) + b)` on `output` (same size as `input`), with `v` and `m` as
    /// scratch of at least [`Winograd::scratch_len`] floats.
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
        self.transform_input(src, input, v, threads);
        self.finish(v, m, dst, output, threads);
    }

    /// `V = Bᵀ d B` of every tile of `input` into `v`. Split from [`Winograd::finish`] so that
    /// a conv may read from and write to columns of the same matrix.
    pub(crate) fn transform_input(&self, src: &[f32], input: View, v: &mut [f32], threads: usize) {
        assert_eq!(input.c, self.c_in, "Winograd input channels");
        let (th, tw) = (input.h.div_ceil(2), input.w.div_ceil(2));
        let tiles = input.n * th * tw;
        let ci = self.c_in;
        let v = &mut v[..16 * tiles * ci];
        par_rows(threads, tiles, 16 * ci, v, |first, chunk| {
            let zeros = vec![0f32; ci];
            for (i, tile) in chunk.chunks_exact_mut(16 * ci).enumerate() {
                let t = first + i;
                let (b, ty, tx) = (t / (th * tw), t / tw % th, t % tw);
                let rows: [[&[f32]; 4]; 4] = std::array::from_fn(|r| {
                    std::array::from_fn(|c| {
                        let (y, x) = ((2 * ty + r).wrapping_sub(1), (2 * tx + c).wrapping_sub(1));
                        if y < input.h && x < input.w {
                            let at = input.at(b, y, x);
                            &src[at..at + ci]
                        } else {
                            &zeros[..]
                        }
                    })
                });
                input_transform(&rows, tile, ci);
            }
        });
    }

    /// The 16 gemms `M_ξ = V_ξ U_ξ`, then `Y = Aᵀ M A` + bias through ReLU into `output`.
    pub(crate) fn finish(
        &self,
        v: &[f32],
        m: &mut [f32],
        dst: &mut [f32],
        output: View,
        threads: usize,
    ) {
        assert_eq!(output.c, self.c_out, "Winograd output channels");
        let (th, tw) = (output.h.div_ceil(2), output.w.div_ceil(2));
        let tiles = output.n * th * tw;
        let (ci, co) = (self.c_in, self.c_out);
        let m = &mut m[..16 * tiles * co];
        let parallelism = if threads > 1 {
            Parallelism::Rayon(threads)
        } else {
            Parallelism::None
        };
        for xi in 0..16 {
            let lhs = &v[xi * ci..];
            let rhs = &self.u[xi * ci * co..(xi + 1) * ci * co];
            let out = &mut m[xi * co..];
            assert!(lhs.len() >= (tiles - 1) * 16 * ci + ci);
            assert!(out.len() >= (tiles - 1) * 16 * co + co);
            // SAFETY: the asserts keep the tiles × ci lhs (row stride 16·ci), the ci × co rhs
            // and the tiles × co dst (row stride 16·co) inside their slices; dst is borrowed
            // mutably, so it overlaps neither operand.
            unsafe {
                gemm::gemm(
                    tiles,
                    co,
                    ci,
                    out.as_mut_ptr(),
                    1,
                    (16 * co) as isize,
                    false,
                    lhs.as_ptr(),
                    1,
                    (16 * ci) as isize,
                    rhs.as_ptr(),
                    1,
                    co as isize,
                    0.0,
                    1.0,
                    false,
                    false,
                    false,
                    parallelism,
                );
            }
        }

        // Each image's output, in bands of tile rows (two image rows each).
        let m = &*m;
        for b in 0..output.n {
            let start = output.at(b, 0, 0);
            let end = output.at(b, output.h - 1, output.w - 1) + co;
            let band = 2 * output.w * output.stride;
            par_rows(threads, th, band, &mut dst[start..end], |first, chunk| {
                let mut y = vec![0f32; 4 * co];
                for ty in first..(first + chunk.len().div_ceil(band)).min(th) {
                    for tx in 0..tw {
                        let t = (b * th + ty) * tw + tx;
                        output_transform(&m[t * 16 * co..(t + 1) * 16 * co], &self.bias, &mut y);
                        for (p, yp) in y.chunks_exact(co).enumerate() {
                            let (y, x) = (2 * ty + p / 2, 2 * tx + p % 2);
                            if y < output.h && x < output.w {
                                let at = ((y - 2 * first) * output.w + x) * output.stride;
                                chunk[at..at + co].copy_from_slice(yp);
                            }
                        }
                    }
                }
            });
        }
    }
}

/// `lanes[..src.len()] = src`; a full register's worth as one fixed-size move, since a
/// variable-length copy becomes a call to memcpy.
#[inline(always)]
fn load(lanes: &mut [f32; LANES], src: &[f32]) {
    match <&[f32; LANES]>::try_from(src) {
        Ok(full) => *lanes = *full,
        Err(_) => lanes[..src.len()].copy_from_slice(src),
    }
}

/// `dst = lanes[..dst.len()]`, as [`load`].
#[inline(always)]
fn store(dst: &mut [f32], lanes: &[f32; LANES]) {
    match <&mut [f32; LANES]>::try_from(&mut *dst) {
        Ok(full) => *full = *lanes,
        Err(_) => {
            let n = dst.len();
            dst.copy_from_slice(&lanes[..n]);
        }
    }
}

/// `G g Gᵀ` for one 3×3 kernel (row-major), computed in f64 and rounded once.
fn kernel_transform(g: &[f32; 9]) -> [f32; 16] {
    const G: [[f64; 3]; 4] = [
        [1.0, 0.0, 0.0],
        [0.5, 0.5, 0.5],
        [0.5, -0.5, 0.5],
        [0.0, 0.0, 1.0],
    ];
    let mut out = [0f32; 16];
    for i in 0..4 {
        for j in 0..4 {
            let mut s = 0f64;
            for a in 0..3 {
                for b in 0..3 {
                    s += G[i][a] * f64::from(g[a * 3 + b]) * G[j][b];
                }
            }
            out[i * 4 + j] = s as f32;
        }
    }
    out
}

simd_dispatch! {
    /// `Bᵀ d B` of one 4×4 tile, for all `c` channels: `rows[r][col]` holds the channels of the
    /// tile's pixel (r, col); `out` gets `[ξ][channel]`.
    fn input_transform(rows: &[[&[f32]; 4]; 4], out: &mut [f32], c: usize) {
        let mut start = 0;
        while start < c {
            let len = LANES.min(c - start);
            let mut d = [[[0f32; LANES]; 4]; 4];
            for r in 0..4 {
                for col in 0..4 {
                    load(&mut d[r][col], &rows[r][col][start..start + len]);
                }
            }
            // Bᵀ d: combine rows.
            let mut t = [[[0f32; LANES]; 4]; 4];
            for col in 0..4 {
                for l in 0..LANES {
                    t[0][col][l] = d[0][col][l] - d[2][col][l];
                    t[1][col][l] = d[1][col][l] + d[2][col][l];
                    t[2][col][l] = d[2][col][l] - d[1][col][l];
                    t[3][col][l] = d[1][col][l] - d[3][col][l];
                }
            }
            // (Bᵀ d) B: combine columns.
            for (r, tr) in t.iter().enumerate() {
                let mut v = [[0f32; LANES]; 4];
                for l in 0..LANES {
                    v[0][l] = tr[0][l] - tr[2][l];
                    v[1][l] = tr[1][l] + tr[2][l];
                    v[2][l] = tr[2][l] - tr[1][l];
                    v[3][l] = tr[1][l] - tr[3][l];
                }
                for (j, vj) in v.iter().enumerate() {
                    let at = (r * 4 + j) * c + start;
                    store(&mut out[at..at + len], vj);
                }
            }
            start += len;
        }
    }
}

simd_dispatch! {
    /// `Aᵀ M A` of one tile (`m` is `[ξ][channel]`), plus bias, through ReLU: the tile's four
    /// output pixels `[(0,0), (0,1), (1,0), (1,1)][channel]` into `y`.
    fn output_transform(m: &[f32], bias: &[f32], y: &mut [f32]) {
        let c = bias.len();
        let mut start = 0;
        while start < c {
            let len = LANES.min(c - start);
            let mut mm = [[[0f32; LANES]; 4]; 4];
            for (xi, row) in mm.iter_mut().flatten().enumerate() {
                load(row, &m[xi * c + start..xi * c + start + len]);
            }
            // Aᵀ M: rows (1, 1, 1, 0) and (0, 1, −1, −1).
            let mut s = [[[0f32; LANES]; 4]; 2];
            for j in 0..4 {
                for l in 0..LANES {
                    s[0][j][l] = mm[0][j][l] + mm[1][j][l] + mm[2][j][l];
                    s[1][j][l] = mm[1][j][l] - mm[2][j][l] - mm[3][j][l];
                }
            }
            // (Aᵀ M) A, + bias, ReLU.
            for (dy, sr) in s.iter().enumerate() {
                let mut out = [[0f32; LANES]; 2];
                for l in 0..len {
                    let b = bias[start + l];
                    out[0][l] = (sr[0][l] + sr[1][l] + sr[2][l] + b).max(0.0);
                    out[1][l] = (sr[1][l] - sr[2][l] - sr[3][l] + b).max(0.0);
                }
                for (dx, o) in out.iter().enumerate() {
                    let at = (dy * 2 + dx) * c + start;
                    store(&mut y[at..at + len], o);
                }
            }
            start += len;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Tensor};
    use candle_nn::{Conv2d, Conv2dConfig};

    #[test]
    fn kernel_transform_by_hand() {
        // g = 1 2 3 / 4 5 6 / 7 8 9. Row 1 of G g is ½(g0 + g1 + g2) = (6, 7.5, 9); times
        // column 1 of Gᵀ, ½(x0 + x1 + x2): ½·22.5 = 11.25. Row 0 × column 3: g[0][2] = 3.
        // Row 2 ½(g0 − g1 + g2) = (2, 2.5, 3), column 2 ½(x0 − x1 + x2): ½·2.5 = 1.25.
        let u = kernel_transform(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]);
        assert_eq!(u[5], 11.25);
        assert_eq!(u[3], 3.0);
        assert_eq!(u[10], 1.25);
        assert_eq!(u[0], 1.0);
        assert_eq!(u[15], 9.0);
    }

    #[test]
    fn matches_the_direct_convolution_on_odd_sizes_and_a_column_view() {
        // A 5x3 image (odd, so the last tiles are partial), 3 channels in, 2 out, stored as
        // columns 1..4 of a 5-wide matrix; the conv by the definition beside it, in f64.
        let (h, w, ci, co) = (5, 3, 3, 2);
        let val = |i: usize| ((i * 7919 % 23) as f32 - 11.0) / 8.0;
        let kernel: Vec<f32> = (0..co * ci * 9).map(|i| val(i + 5)).collect();
        let bias = [0.25f32, -0.5];
        let weight = Tensor::from_slice(&kernel, (co, ci, 3, 3), &Device::Cpu).unwrap();
        let b = Tensor::from_slice(&bias, co, &Device::Cpu).unwrap();
        let config = Conv2dConfig {
            padding: 1,
            ..Default::default()
        };
        let conv = Winograd::new(&Conv2d::new(weight, Some(b), config)).unwrap();
        let input = View {
            stride: 5,
            offset: 1,
            ..View::dense(1, h, w, ci)
        };
        let x: Vec<f32> = (0..input.len()).map(val).collect();
        let (vl, ml) = conv.scratch_len(1, h, w);
        let (mut v, mut m) = (vec![f32::NAN; vl], vec![f32::NAN; ml]);
        let out = View::dense(1, h, w, co);
        let mut y = vec![f32::NAN; out.len()];
        conv.forward(&x, input, &mut v, &mut m, &mut y, out, 1);
        for oy in 0..h {
            for ox in 0..w {
                for o in 0..co {
                    let mut s = f64::from(bias[o]);
                    for c in 0..ci {
                        for ky in 0..3 {
                            for kx in 0..3 {
                                let (iy, ix) =
                                    ((oy + ky).wrapping_sub(1), (ox + kx).wrapping_sub(1));
                                if iy < h && ix < w {
                                    let k = kernel[((o * ci + c) * 3 + ky) * 3 + kx];
                                    s += f64::from(k) * f64::from(x[input.at(0, iy, ix) + c]);
                                }
                            }
                        }
                    }
                    let got = y[out.at(0, oy, ox) + o];
                    let want = s.max(0.0) as f32;
                    assert!(
                        (got - want).abs() < 1e-5,
                        "({oy},{ox},{o}): {got} vs {want}"
                    );
                }
            }
        }
        assert!(y.iter().any(|&v| v > 0.5), "ReLU left something to compare");
    }
}
