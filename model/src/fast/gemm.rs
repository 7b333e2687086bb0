//! The one matrix product every layer here reduces to: `C = A·B`, or `C = relu(A·B + bias)`,
//! with B — a layer's weights — packed once, at load, into the layout the micro-kernel reads.
//!
//! - A is `rows × k` with row stride `lda`: an NHWC activation (or a column slice of one), a
//!   patch matrix, or one position of the Winograd-transformed tiles. It is read in place.
//! - B is `k × n`, cut into panels of [`NR`] = 32 columns (the last one zero-padded), each panel
//!   stored row after row, 64-byte aligned: the kernel reads it as one contiguous stream.
//! - C is `rows × n` with row stride `ldc`: typically a channel slice of a wider output, which
//!   the kernel writes with masked stores, bias and ReLU applied on the way out.
//!
//! The micro-kernel holds an `MR × 32` block of C in registers (AVX-512: 12 rows × 2 zmm; AVX2:
//! 6 rows × 2 ymm, over each half of a panel) and, for each `k`, broadcasts one element of each
//! of its MR rows of A against row `k` of the panel: 24 FMAs per two loads of B. With AVX-512,
//! panels are taken in groups that fit in L2, and every block of MR rows of A passes over the
//! group while its rows sit in L1; with AVX2, whose L1-resident block of C is half as wide, `k`
//! is cut into slabs and each half panel of a slab stays in L1 while a band of rows passes over
//! it (the order that keeps the loads of B in L1 on AMD's cores). With several threads, the
//! product is cut into a grid of row bands × panel groups, a few parts per thread, which the
//! threads take as they come free ([`grid`]).
//!
//! The kernel is chosen at run time: AVX-512, else AVX2 + FMA, else a portable loop.

use std::ops::Range;

use super::{team, SendPtr};
use crate::Precision;

/// Columns of one panel of packed B.
pub(crate) const NR: usize = 32;

/// Bytes of packed B one group of panels may take, so that it stays in L2 while all of A's row
/// blocks pass over it.
const L2_BUDGET: usize = 512 * 1024;

/// A `k × n` right-hand matrix in panels of [`NR`] columns: panel `p`, row `r` holds columns
/// `p·NR .. p·NR + NR` of row `r` at `(p·k + r)·NR`, as f32 or as bf16 ([`Panels`]).
#[derive(Debug, Clone)]
pub(crate) struct Packed {
    panels: Panels,
    pub(crate) k: usize,
    pub(crate) n: usize,
}

/// The elements of a [`Packed`] matrix.
#[derive(Debug, Clone)]
enum Panels {
    F32(Aligned<f32>),
    /// The upper 16 bits of each f32, rounded to nearest even: half the bytes to stream, 8
    /// significant bits instead of 24. Within each 16-column half of a panel row the columns
    /// are stored in the order [`bf16_slot`] gives, the order AVX2 widens them in.
    Bf16(Aligned<u16>),
}

impl Packed {
    /// Packs the row-major `k × n` matrix `b`, its elements stored in `precision`.
    pub(crate) fn new(b: &[f32], k: usize, n: usize, precision: Precision) -> Self {
        assert_eq!(b.len(), k * n, "packed matrix size");
        let len = n.div_ceil(NR) * k * NR;
        let panels = match precision {
            Precision::F32 => Panels::F32(pack(b, k, n, Aligned::zeros(len), |j| j, |x| x)),
            Precision::Bf16 => Panels::Bf16(pack(b, k, n, Aligned::zeros(len), bf16_slot, |x| {
                half::bf16::from_f32(x).to_bits()
            })),
        };
        Self { panels, k, n }
    }

    fn panels(&self) -> usize {
        self.n.div_ceil(NR)
    }

    /// What the panels are stored in.
    pub(crate) fn precision(&self) -> Precision {
        match self.panels {
            Panels::F32(_) => Precision::F32,
            Panels::Bf16(_) => Precision::Bf16,
        }
    }
}

/// `b` (row-major, `k × n`) into panels of `out`: column `j` of a panel at slot `slot(j)`, each
/// element converted by `convert`.
fn pack<T: Copy + Default>(
    b: &[f32],
    k: usize,
    n: usize,
    mut out: Aligned<T>,
    slot: impl Fn(usize) -> usize,
    convert: impl Fn(f32) -> T,
) -> Aligned<T> {
    let data = out.as_mut_slice();
    for (r, row) in b.chunks_exact(n.max(1)).enumerate() {
        for (p, cols) in row.chunks(NR).enumerate() {
            let panel_row = &mut data[(p * k + r) * NR..][..NR];
            for (j, &x) in cols.iter().enumerate() {
                panel_row[slot(j)] = convert(x);
            }
        }
    }
    out
}

/// Where column `j` (of [`NR`]) of a bf16 panel row is stored: within each half of 16 columns,
/// columns 4–7 and 8–11 trade places (bits 2 and 3 of `j` swap), so that AVX2's in-lane unpacks
/// of the half's 16 values give columns 0–7 and then 8–15 in order.
pub(crate) fn bf16_slot(j: usize) -> usize {
    (j & !0b1100) | ((j & 0b0100) << 1) | ((j & 0b1000) >> 1)
}

/// A zeroed buffer whose data starts on a 64-byte boundary.
#[derive(Debug)]
struct Aligned<T> {
    buf: Vec<T>,
    /// Where the aligned data starts in `buf`.
    start: usize,
    len: usize,
}

impl<T: Copy + Default> Aligned<T> {
    fn zeros(len: usize) -> Self {
        // Enough spare elements to start on a 64-byte boundary wherever the allocator put it.
        let spare = 64 / std::mem::size_of::<T>() - 1;
        let buf = vec![T::default(); len + spare];
        let start = buf.as_ptr().align_offset(64);
        assert!(start <= spare, "data can always be 64-byte aligned");
        Self { buf, start, len }
    }

    fn as_slice(&self) -> &[T] {
        &self.buf[self.start..][..self.len]
    }

    fn as_mut_slice(&mut self) -> &mut [T] {
        &mut self.buf[self.start..][..self.len]
    }
}

impl<T: Copy + Default> Clone for Aligned<T> {
    /// A fresh allocation has its own alignment, so the data is copied to its aligned start.
    fn clone(&self) -> Self {
        let mut copy = Self::zeros(self.len);
        copy.as_mut_slice().copy_from_slice(self.as_slice());
        copy
    }
}

/// What happens to a block of `A·B` on its way to C.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Epilogue<'a> {
    /// Stored as is.
    None,
    /// `max(x + bias[column], 0)`.
    BiasRelu(&'a [f32]),
}

/// `C = epilogue(A·B)`: `rows` rows of A (`k` floats each, row stride `lda`) times `b` into the
/// first `b.n` columns of `rows` rows of C (row stride `ldc`), on `threads` threads.
#[allow(clippy::too_many_arguments)]
pub(crate) fn gemm(
    rows: usize,
    a: &[f32],
    lda: usize,
    b: &Packed,
    c: &mut [f32],
    ldc: usize,
    epilogue: Epilogue,
    threads: usize,
) {
    if rows == 0 {
        return;
    }
    assert!(a.len() >= (rows - 1) * lda + b.k, "gemm: A too short");
    assert!(c.len() >= (rows - 1) * ldc + b.n, "gemm: C too short");
    assert!(lda >= b.k && ldc >= b.n, "gemm: row strides");
    if let Epilogue::BiasRelu(bias) = epilogue {
        assert_eq!(bias.len(), b.n, "gemm: bias length");
    }
    // SAFETY: the asserts keep rows × k of A at stride lda and rows × n of C at stride ldc
    // inside the slices; C is borrowed mutably, so it overlaps neither A nor B.
    unsafe {
        gemm_raw(
            rows,
            a.as_ptr(),
            lda,
            b,
            c.as_mut_ptr(),
            ldc,
            epilogue,
            threads,
        )
    }
}

/// [`gemm`] on raw pointers.
///
/// # Safety
/// `a` must be valid for reads of `rows` rows of `b.k` floats at stride `lda`, `c` for writes
/// of `rows` rows of `b.n` floats at stride `ldc`, with no other access to those C elements
/// during the call; `lda ≥ b.k`, `ldc ≥ b.n`; a bias holds `b.n` floats.
#[allow(clippy::too_many_arguments)]
unsafe fn gemm_raw(
    rows: usize,
    a: *const f32,
    lda: usize,
    b: &Packed,
    c: *mut f32,
    ldc: usize,
    epilogue: Epilogue,
    threads: usize,
) {
    let job = Job {
        a: SendPtr(a.cast_mut()),
        lda,
        b,
        c: SendPtr(c),
        ldc,
        epilogue,
    };
    let isa = Isa::detect(b.precision());
    let panels = b.panels();
    let mr = isa.mr();
    if threads <= 1 || rows * panels < 2 * mr {
        // SAFETY: the caller's contract covers all rows and panels.
        return unsafe { job.run(isa, 0..rows, 0..panels) };
    }
    // A grid of row bands × panel groups, a few parts per thread, taken as the threads come
    // free; the sizes of the bands (and of the groups) differ by at most one block.
    let row_blocks = rows.div_ceil(mr);
    let (bands, groups) = grid(row_blocks, panels, rows, b.n, threads);
    let even =
        |i: usize, parts: usize, units: usize| (i * units / parts)..((i + 1) * units / parts);
    team::run_parts(threads, bands * groups, |_, part| {
        let blocks = even(part / groups, bands, row_blocks);
        let rows = (blocks.start * mr)..(blocks.end * mr).min(rows);
        // SAFETY: the parts are disjoint blocks of C, within the caller's contract.
        unsafe { job.run(isa, rows, even(part % groups, groups, panels)) };
    });
}

/// How to cut a product of `row_blocks` blocks of rows (`rows` rows) by `panels` panels (`n`
/// columns) for `threads` threads: into (row bands, panel groups), about [`team::parts_for`]
/// parts in all. Each band reads all of its panels' B and each group all of its bands' A, so of
/// the cuts into a multiple of `threads` parts (where there is one) this takes the one that
/// reads the least: bands × n + groups × rows. A tall product (a 28 × 28 activation) is cut by
/// rows, a short, wide one (7 × 7) by panels.
fn grid(row_blocks: usize, panels: usize, rows: usize, n: usize, threads: usize) -> (usize, usize) {
    let want = team::parts_for(row_blocks * panels, threads);
    (1..=row_blocks.min(want))
        .map(|bands| (bands, (want / bands).min(panels)))
        .filter(|&(bands, groups)| 2 * bands * groups > want)
        .min_by_key(|&(bands, groups)| {
            let uneven = (bands * groups) % threads != 0;
            (uneven, bands * n + groups * rows)
        })
        .unwrap_or((1, 1))
}

/// One product's operands.
#[derive(Clone, Copy)]
struct Job<'a> {
    a: SendPtr,
    lda: usize,
    b: &'a Packed,
    c: SendPtr,
    ldc: usize,
    epilogue: Epilogue<'a>,
}

/// The micro-kernel this CPU runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Isa {
    #[cfg(target_arch = "x86_64")]
    Avx512,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    Portable,
}

impl Isa {
    /// The best kernel this CPU has for panels of `precision`: bf16 panels are widened to f32
    /// by the AVX2 kernel, on AVX-512 CPUs too.
    fn detect(precision: Precision) -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            if precision == Precision::F32 && std::arch::is_x86_feature_detected!("avx512f") {
                return Isa::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                return Isa::Avx2;
            }
        }
        Isa::Portable
    }

    /// Every kernel this CPU can run on panels of `precision`, the best first.
    #[cfg(test)]
    fn available(precision: Precision) -> Vec<Self> {
        let mut all = Vec::new();
        #[cfg(target_arch = "x86_64")]
        {
            if precision == Precision::F32 && std::arch::is_x86_feature_detected!("avx512f") {
                all.push(Isa::Avx512);
            }
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                all.push(Isa::Avx2);
            }
        }
        all.push(Isa::Portable);
        all
    }

    /// Rows of C one call of the micro-kernel computes.
    fn mr(self) -> usize {
        match self {
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => x86::MR_AVX512,
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => x86::MR_AVX2,
            Isa::Portable => 4,
        }
    }
}

/// One call of a micro-kernel: `rows ≤ MR` rows of C from as many rows of A (`k` floats each) and
/// one panel of B (elements `E`: f32, or bf16 bits), `cols ≤ NR` columns stored.
#[derive(Clone, Copy)]
struct Tile<E> {
    k: usize,
    a: *const f32,
    lda: usize,
    panel: *const E,
    c: *mut f32,
    ldc: usize,
    rows: usize,
    cols: usize,
    bias: Option<*const f32>,
}

impl Job<'_> {
    /// Computes rows `rows` × panels `panels` of C.
    ///
    /// # Safety
    /// The pointers must satisfy [`gemm_raw`]'s contract for these rows and panels.
    unsafe fn run(&self, isa: Isa, rows: Range<usize>, panels: Range<usize>) {
        // SAFETY: forwarded.
        unsafe {
            match (isa, &self.b.panels) {
                #[cfg(target_arch = "x86_64")]
                (Isa::Avx512, Panels::F32(b)) => x86::run_avx512(self, b.as_slice(), rows, panels),
                #[cfg(target_arch = "x86_64")]
                (Isa::Avx2, Panels::F32(b)) => x86::run_avx2(self, b.as_slice(), rows, panels),
                #[cfg(target_arch = "x86_64")]
                (Isa::Avx2, Panels::Bf16(b)) => x86::run_avx2(self, b.as_slice(), rows, panels),
                (Isa::Portable, Panels::F32(b)) => {
                    self.blocks(b.as_slice(), rows, panels, 4, |t| portable_tile(&t))
                }
                (Isa::Portable, Panels::Bf16(b)) => {
                    self.blocks(b.as_slice(), rows, panels, 4, |t| portable_tile(&t))
                }
                #[cfg(target_arch = "x86_64")]
                (Isa::Avx512, Panels::Bf16(_)) => unreachable!("bf16 panels run on AVX2"),
            }
        }
    }

    /// Walks the blocks of `mr` rows × one panel of `packed` (this job's B), panel groups
    /// outermost; the last block of rows may be shorter.
    ///
    /// # Safety
    /// As [`Job::run`]; `kernel` must compute exactly the [`Tile`] it is given.
    #[inline(always)]
    unsafe fn blocks<E>(
        &self,
        packed: &[E],
        rows: Range<usize>,
        panels: Range<usize>,
        mr: usize,
        mut kernel: impl FnMut(Tile<E>),
    ) {
        let (k, n) = (self.b.k, self.b.n);
        let group = (L2_BUDGET / (k * NR * std::mem::size_of::<E>()).max(1)).max(1);
        for first in panels.clone().step_by(group) {
            let group = first..(first + group).min(panels.end);
            for r0 in rows.clone().step_by(mr) {
                for p in group.clone() {
                    let bias = match self.epilogue {
                        Epilogue::None => None,
                        Epilogue::BiasRelu(bias) => Some(bias[p * NR..].as_ptr()),
                    };
                    kernel(Tile {
                        k,
                        // SAFETY: row r0 < rows.end is inside A by the contract.
                        a: unsafe { self.a.0.add(r0 * self.lda) }.cast_const(),
                        lda: self.lda,
                        panel: packed[p * k * NR..].as_ptr(),
                        // SAFETY: row r0, column p·NR < n are inside C by the contract.
                        c: unsafe { self.c.0.add(r0 * self.ldc + p * NR) },
                        ldc: self.ldc,
                        rows: mr.min(rows.end - r0),
                        cols: NR.min(n - p * NR),
                        bias,
                    });
                }
            }
        }
    }
}

/// An element of packed B as the portable kernel reads it.
trait Element: Copy {
    /// Column `j` of a panel row.
    fn column(row: &[Self; NR], j: usize) -> f32;
}

impl Element for f32 {
    fn column(row: &[f32; NR], j: usize) -> f32 {
        row[j]
    }
}

/// bf16 bits, stored at [`bf16_slot`].
impl Element for u16 {
    fn column(row: &[u16; NR], j: usize) -> f32 {
        f32::from_bits(u32::from(row[bf16_slot(j)]) << 16)
    }
}

/// The portable micro-kernel: the same tile, one float at a time.
fn portable_tile<E: Element>(t: &Tile<E>) {
    for r in 0..t.rows {
        let mut acc = [0f32; NR];
        for kk in 0..t.k {
            // SAFETY: the tile's rows of A and row kk of the panel are readable (Tile's contract).
            let (x, b) = unsafe {
                (
                    *t.a.add(r * t.lda + kk),
                    &*t.panel.add(kk * NR).cast::<[E; NR]>(),
                )
            };
            for (j, acc) in acc.iter_mut().enumerate() {
                *acc += x * E::column(b, j);
            }
        }
        for (j, &v) in acc.iter().enumerate().take(t.cols) {
            let v = match t.bias {
                // SAFETY: the bias holds one float per stored column.
                Some(bias) => (v + unsafe { *bias.add(j) }).max(0.0),
                None => v,
            };
            // SAFETY: the tile's rows × cols of C are writable.
            unsafe { *t.c.add(r * t.ldc + j) = v };
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;
    use std::ops::Range;

    use super::{Epilogue, Job, Tile, NR};

    pub(super) const MR_AVX512: usize = 12;
    pub(super) const MR_AVX2: usize = 6;
    /// Rows of k in one slab of the AVX2 kernel: a half panel of it is 16 KiB.
    const KC_AVX2: usize = 256;
    /// Rows of A that pass over one half panel of a slab: 96 KiB of A at most.
    const MC_AVX2: usize = 16 * MR_AVX2;

    /// [`Job::run`] with the AVX-512 kernel; `packed` is the job's B.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn run_avx512(
        job: &Job,
        packed: &[f32],
        rows: Range<usize>,
        panels: Range<usize>,
    ) {
        // SAFETY: forwarded; the CPU has AVX-512F.
        unsafe {
            job.blocks(packed, rows, panels, MR_AVX512, |t| match t.rows {
                12 => tile_avx512::<12>(&t),
                11 => tile_avx512::<11>(&t),
                10 => tile_avx512::<10>(&t),
                9 => tile_avx512::<9>(&t),
                8 => tile_avx512::<8>(&t),
                7 => tile_avx512::<7>(&t),
                6 => tile_avx512::<6>(&t),
                5 => tile_avx512::<5>(&t),
                4 => tile_avx512::<4>(&t),
                3 => tile_avx512::<3>(&t),
                2 => tile_avx512::<2>(&t),
                _ => tile_avx512::<1>(&t),
            })
        }
    }

    /// A row of a half panel (16 columns) of packed B, as the AVX2 kernel loads it.
    pub(super) trait HalfRow: Copy {
        /// Columns 0–7 and 8–15 of the half row at `p`, 32-byte aligned.
        ///
        /// # Safety
        /// The CPU has AVX2; `p` points to a half row of a panel.
        unsafe fn load(p: *const Self) -> [__m256; 2];
    }

    impl HalfRow for f32 {
        #[inline(always)]
        unsafe fn load(p: *const f32) -> [__m256; 2] {
            // SAFETY: the caller's contract.
            unsafe { [_mm256_load_ps(p), _mm256_load_ps(p.add(8))] }
        }
    }

    /// bf16 bits: one load of the 16 values, widened to f32 by placing each above 16 zero bits;
    /// the unpacks work within each 128-bit lane, which [`super::bf16_slot`]'s order undoes.
    impl HalfRow for u16 {
        #[inline(always)]
        unsafe fn load(p: *const u16) -> [__m256; 2] {
            // SAFETY: the caller's contract.
            unsafe {
                let bits = _mm256_load_si256(p.cast());
                let zero = _mm256_setzero_si256();
                [
                    _mm256_castsi256_ps(_mm256_unpacklo_epi16(zero, bits)),
                    _mm256_castsi256_ps(_mm256_unpackhi_epi16(zero, bits)),
                ]
            }
        }
    }

    /// [`Job::run`] with the AVX2 kernel (`packed` is the job's B), blocked for its caches: `k`
    /// in slabs of [`KC_AVX2`], and each 16-column half of a panel's slab (16 KiB of f32, in L1)
    /// is multiplied by [`MC_AVX2`] rows of A (in L2) one block of [`MR_AVX2`] after another,
    /// before the next half is read. Partial sums of a slab wait in C (stored and reloaded
    /// exactly, so the result is the same as one pass over `k`), and the epilogue is applied
    /// after the last slab.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn run_avx2<E: HalfRow>(
        job: &Job,
        packed: &[E],
        rows: Range<usize>,
        panels: Range<usize>,
    ) {
        let (k, n) = (job.b.k, job.b.n);
        for k0 in (0..k).step_by(KC_AVX2) {
            let kc = KC_AVX2.min(k - k0);
            let last = k0 + kc == k;
            for m0 in rows.clone().step_by(MC_AVX2) {
                let m1 = (m0 + MC_AVX2).min(rows.end);
                for p in panels.clone() {
                    let cols = NR.min(n - p * NR);
                    let bias = match job.epilogue {
                        Epilogue::BiasRelu(bias) if last => Some(bias[p * NR..].as_ptr()),
                        _ => None,
                    };
                    for from in [0, 16].into_iter().filter(|&from| from < cols) {
                        for r0 in (m0..m1).step_by(MR_AVX2) {
                            let t = Tile {
                                k: kc,
                                // SAFETY: row r0 < rows.end, column k0 < k are inside A by the
                                // contract.
                                a: unsafe { job.a.0.add(r0 * job.lda + k0) }.cast_const(),
                                lda: job.lda,
                                panel: packed[(p * k + k0) * NR..].as_ptr(),
                                // SAFETY: row r0, column p·NR < n are inside C by the contract.
                                c: unsafe { job.c.0.add(r0 * job.ldc + p * NR) },
                                ldc: job.ldc,
                                rows: MR_AVX2.min(m1 - r0),
                                cols,
                                bias,
                            };
                            // SAFETY: forwarded; the CPU has AVX2 and FMA.
                            unsafe { tile_avx2_rows(&t, from, k0 > 0) };
                        }
                    }
                }
            }
        }
    }

    /// `steps` groups of four steps of k of a full 12-row tile, written out as assembly: every
    /// way of writing this loop in Rust that the compiler's generic x86-64 scheduling sees lets
    /// it hoist the next steps' 36 broadcasts above the FMAs and spill them, which halves the
    /// speed; one step at a time in Rust runs 10–15 % slower than this.
    ///
    /// Row `r` of A is read at `a + r·lda + i`, B's panel at `b + i·NR` for step `i`.
    ///
    /// # Safety
    /// The CPU has AVX-512F; the 12 rows × `4·steps` floats of A and `4·steps` rows of the
    /// 64-byte aligned panel are readable; `steps ≥ 1`.
    #[target_feature(enable = "avx512f")]
    unsafe fn steps_12x32(
        steps: usize,
        a: *const f32,
        lda: usize,
        b: *const f32,
        acc: &mut [[__m512; 2]; 12],
    ) {
        // SAFETY: the caller's contract; the assembly reads only the memory it names and
        // writes only its register operands.
        unsafe {
            std::arch::asm!(
                "2:",
                "vmovaps {b0}, [{b} + 128*0]",
                "vmovaps {b1}, [{b} + 128*0 + 64]",
                "vbroadcastss {x}, dword ptr [{a0} + 4*0]",
                "vfmadd231ps {c0}, {x}, {b0}",
                "vfmadd231ps {c1}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a0} + {l} + 4*0]",
                "vfmadd231ps {c2}, {x}, {b0}",
                "vfmadd231ps {c3}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a0} + {l}*2 + 4*0]",
                "vfmadd231ps {c4}, {x}, {b0}",
                "vfmadd231ps {c5}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a3} + 4*0]",
                "vfmadd231ps {c6}, {x}, {b0}",
                "vfmadd231ps {c7}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a3} + {l} + 4*0]",
                "vfmadd231ps {c8}, {x}, {b0}",
                "vfmadd231ps {c9}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a3} + {l}*2 + 4*0]",
                "vfmadd231ps {c10}, {x}, {b0}",
                "vfmadd231ps {c11}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a6} + 4*0]",
                "vfmadd231ps {c12}, {x}, {b0}",
                "vfmadd231ps {c13}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a6} + {l} + 4*0]",
                "vfmadd231ps {c14}, {x}, {b0}",
                "vfmadd231ps {c15}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a6} + {l}*2 + 4*0]",
                "vfmadd231ps {c16}, {x}, {b0}",
                "vfmadd231ps {c17}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a9} + 4*0]",
                "vfmadd231ps {c18}, {x}, {b0}",
                "vfmadd231ps {c19}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a9} + {l} + 4*0]",
                "vfmadd231ps {c20}, {x}, {b0}",
                "vfmadd231ps {c21}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a9} + {l}*2 + 4*0]",
                "vfmadd231ps {c22}, {x}, {b0}",
                "vfmadd231ps {c23}, {x}, {b1}",
                "vmovaps {b0}, [{b} + 128*1]",
                "vmovaps {b1}, [{b} + 128*1 + 64]",
                "vbroadcastss {x}, dword ptr [{a0} + 4*1]",
                "vfmadd231ps {c0}, {x}, {b0}",
                "vfmadd231ps {c1}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a0} + {l} + 4*1]",
                "vfmadd231ps {c2}, {x}, {b0}",
                "vfmadd231ps {c3}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a0} + {l}*2 + 4*1]",
                "vfmadd231ps {c4}, {x}, {b0}",
                "vfmadd231ps {c5}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a3} + 4*1]",
                "vfmadd231ps {c6}, {x}, {b0}",
                "vfmadd231ps {c7}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a3} + {l} + 4*1]",
                "vfmadd231ps {c8}, {x}, {b0}",
                "vfmadd231ps {c9}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a3} + {l}*2 + 4*1]",
                "vfmadd231ps {c10}, {x}, {b0}",
                "vfmadd231ps {c11}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a6} + 4*1]",
                "vfmadd231ps {c12}, {x}, {b0}",
                "vfmadd231ps {c13}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a6} + {l} + 4*1]",
                "vfmadd231ps {c14}, {x}, {b0}",
                "vfmadd231ps {c15}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a6} + {l}*2 + 4*1]",
                "vfmadd231ps {c16}, {x}, {b0}",
                "vfmadd231ps {c17}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a9} + 4*1]",
                "vfmadd231ps {c18}, {x}, {b0}",
                "vfmadd231ps {c19}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a9} + {l} + 4*1]",
                "vfmadd231ps {c20}, {x}, {b0}",
                "vfmadd231ps {c21}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a9} + {l}*2 + 4*1]",
                "vfmadd231ps {c22}, {x}, {b0}",
                "vfmadd231ps {c23}, {x}, {b1}",
                "vmovaps {b0}, [{b} + 128*2]",
                "vmovaps {b1}, [{b} + 128*2 + 64]",
                "vbroadcastss {x}, dword ptr [{a0} + 4*2]",
                "vfmadd231ps {c0}, {x}, {b0}",
                "vfmadd231ps {c1}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a0} + {l} + 4*2]",
                "vfmadd231ps {c2}, {x}, {b0}",
                "vfmadd231ps {c3}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a0} + {l}*2 + 4*2]",
                "vfmadd231ps {c4}, {x}, {b0}",
                "vfmadd231ps {c5}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a3} + 4*2]",
                "vfmadd231ps {c6}, {x}, {b0}",
                "vfmadd231ps {c7}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a3} + {l} + 4*2]",
                "vfmadd231ps {c8}, {x}, {b0}",
                "vfmadd231ps {c9}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a3} + {l}*2 + 4*2]",
                "vfmadd231ps {c10}, {x}, {b0}",
                "vfmadd231ps {c11}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a6} + 4*2]",
                "vfmadd231ps {c12}, {x}, {b0}",
                "vfmadd231ps {c13}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a6} + {l} + 4*2]",
                "vfmadd231ps {c14}, {x}, {b0}",
                "vfmadd231ps {c15}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a6} + {l}*2 + 4*2]",
                "vfmadd231ps {c16}, {x}, {b0}",
                "vfmadd231ps {c17}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a9} + 4*2]",
                "vfmadd231ps {c18}, {x}, {b0}",
                "vfmadd231ps {c19}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a9} + {l} + 4*2]",
                "vfmadd231ps {c20}, {x}, {b0}",
                "vfmadd231ps {c21}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a9} + {l}*2 + 4*2]",
                "vfmadd231ps {c22}, {x}, {b0}",
                "vfmadd231ps {c23}, {x}, {b1}",
                "vmovaps {b0}, [{b} + 128*3]",
                "vmovaps {b1}, [{b} + 128*3 + 64]",
                "vbroadcastss {x}, dword ptr [{a0} + 4*3]",
                "vfmadd231ps {c0}, {x}, {b0}",
                "vfmadd231ps {c1}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a0} + {l} + 4*3]",
                "vfmadd231ps {c2}, {x}, {b0}",
                "vfmadd231ps {c3}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a0} + {l}*2 + 4*3]",
                "vfmadd231ps {c4}, {x}, {b0}",
                "vfmadd231ps {c5}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a3} + 4*3]",
                "vfmadd231ps {c6}, {x}, {b0}",
                "vfmadd231ps {c7}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a3} + {l} + 4*3]",
                "vfmadd231ps {c8}, {x}, {b0}",
                "vfmadd231ps {c9}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a3} + {l}*2 + 4*3]",
                "vfmadd231ps {c10}, {x}, {b0}",
                "vfmadd231ps {c11}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a6} + 4*3]",
                "vfmadd231ps {c12}, {x}, {b0}",
                "vfmadd231ps {c13}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a6} + {l} + 4*3]",
                "vfmadd231ps {c14}, {x}, {b0}",
                "vfmadd231ps {c15}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a6} + {l}*2 + 4*3]",
                "vfmadd231ps {c16}, {x}, {b0}",
                "vfmadd231ps {c17}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a9} + 4*3]",
                "vfmadd231ps {c18}, {x}, {b0}",
                "vfmadd231ps {c19}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a9} + {l} + 4*3]",
                "vfmadd231ps {c20}, {x}, {b0}",
                "vfmadd231ps {c21}, {x}, {b1}",
                "vbroadcastss {x}, dword ptr [{a9} + {l}*2 + 4*3]",
                "vfmadd231ps {c22}, {x}, {b0}",
                "vfmadd231ps {c23}, {x}, {b1}",
                "add {a0}, 16",
                "add {a3}, 16",
                "add {a6}, 16",
                "add {a9}, 16",
                "add {b}, 512",
                "dec {n}",
                "jnz 2b",
                n = inout(reg) steps => _,
                a0 = inout(reg) a => _,
                a3 = inout(reg) a.add(3 * lda) => _,
                a6 = inout(reg) a.add(6 * lda) => _,
                a9 = inout(reg) a.add(9 * lda) => _,
                l = in(reg) lda * 4,
                b = inout(reg) b => _,
                b0 = out(zmm_reg) _,
                b1 = out(zmm_reg) _,
                x = out(zmm_reg) _,
                c0 = inout(zmm_reg) acc[0][0],
                c1 = inout(zmm_reg) acc[0][1],
                c2 = inout(zmm_reg) acc[1][0],
                c3 = inout(zmm_reg) acc[1][1],
                c4 = inout(zmm_reg) acc[2][0],
                c5 = inout(zmm_reg) acc[2][1],
                c6 = inout(zmm_reg) acc[3][0],
                c7 = inout(zmm_reg) acc[3][1],
                c8 = inout(zmm_reg) acc[4][0],
                c9 = inout(zmm_reg) acc[4][1],
                c10 = inout(zmm_reg) acc[5][0],
                c11 = inout(zmm_reg) acc[5][1],
                c12 = inout(zmm_reg) acc[6][0],
                c13 = inout(zmm_reg) acc[6][1],
                c14 = inout(zmm_reg) acc[7][0],
                c15 = inout(zmm_reg) acc[7][1],
                c16 = inout(zmm_reg) acc[8][0],
                c17 = inout(zmm_reg) acc[8][1],
                c18 = inout(zmm_reg) acc[9][0],
                c19 = inout(zmm_reg) acc[9][1],
                c20 = inout(zmm_reg) acc[10][0],
                c21 = inout(zmm_reg) acc[10][1],
                c22 = inout(zmm_reg) acc[11][0],
                c23 = inout(zmm_reg) acc[11][1],
                options(nostack),
            );
        }
    }

    /// `R ≤ 12` rows × 32 columns: up to 24 zmm accumulators.
    #[inline(always)]
    unsafe fn tile_avx512<const R: usize>(t: &Tile<f32>) {
        // SAFETY (whole body): the tile's R rows × k of A, k × 32 of the 64-byte aligned panel
        // and its rows × cols of C are valid (Tile's contract); stores are masked to cols.
        unsafe {
            let mut acc = [[_mm512_setzero_ps(); 2]; R];
            let (mut a, mut b) = (t.a, t.panel);
            let mut k = t.k;
            if let (Ok(full), 4..) = (<&mut [_; 12]>::try_from(&mut acc[..]), k) {
                steps_12x32(k / 4, a, t.lda, b, full);
                (a, b, k) = (a.add(k / 4 * 4), b.add(k / 4 * 4 * NR), k % 4);
            }
            for _ in 0..k {
                let b0 = _mm512_load_ps(b);
                let b1 = _mm512_load_ps(b.add(16));
                for (r, acc) in acc.iter_mut().enumerate() {
                    let x = _mm512_set1_ps(*a.add(r * t.lda));
                    acc[0] = _mm512_fmadd_ps(x, b0, acc[0]);
                    acc[1] = _mm512_fmadd_ps(x, b1, acc[1]);
                }
                a = a.add(1);
                b = b.add(NR);
            }
            let mask = |from: usize| -> __mmask16 {
                let lanes = t.cols.saturating_sub(from).min(16);
                ((1u32 << lanes) - 1) as __mmask16
            };
            let zero = _mm512_setzero_ps();
            for (v, mask) in [mask(0), mask(16)].into_iter().enumerate() {
                if mask == 0 {
                    continue;
                }
                let bias = t.bias.map(|p| _mm512_maskz_loadu_ps(mask, p.add(16 * v)));
                for (r, acc) in acc.iter().enumerate() {
                    let mut x = acc[v];
                    if let Some(bias) = bias {
                        x = _mm512_max_ps(_mm512_add_ps(x, bias), zero);
                    }
                    _mm512_mask_storeu_ps(t.c.add(r * t.ldc + 16 * v), mask, x);
                }
            }
        }
    }

    /// [`tile_avx2`] for the tile's number of rows.
    #[inline(always)]
    unsafe fn tile_avx2_rows<E: HalfRow>(t: &Tile<E>, from: usize, accumulate: bool) {
        // SAFETY: forwarded.
        unsafe {
            match t.rows {
                6 => tile_avx2::<6, E>(t, from, accumulate),
                5 => tile_avx2::<5, E>(t, from, accumulate),
                4 => tile_avx2::<4, E>(t, from, accumulate),
                3 => tile_avx2::<3, E>(t, from, accumulate),
                2 => tile_avx2::<2, E>(t, from, accumulate),
                _ => tile_avx2::<1, E>(t, from, accumulate),
            }
        }
    }

    /// `R ≤ 6` rows × columns `from .. from + 16` of the panel: up to 12 ymm accumulators,
    /// starting from zero, or with `accumulate` from what C holds. Only the vectors at the ragged
    /// edge of C are loaded and stored masked: on AMD's cores a masked store costs several times
    /// a plain one, which at small `k` is a fifth of the tile's time.
    #[inline(always)]
    unsafe fn tile_avx2<const R: usize, E: HalfRow>(t: &Tile<E>, from: usize, accumulate: bool) {
        // SAFETY (whole body): as tile_avx512, with R ≤ 6 rows; the column masks keep the loads of
        // the bias and of C, and the stores of C, to the tile's cols.
        unsafe {
            // Columns of C each of the two vectors covers: 8 is a plain load or store.
            let lanes: [usize; 2] =
                std::array::from_fn(|v| t.cols.saturating_sub(from + 8 * v).min(8));
            let masks: [__m256i; 2] = lanes.map(|lanes| {
                let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
                _mm256_cmpgt_epi32(_mm256_set1_epi32(lanes as i32), lane)
            });
            let read = |p: *const f32, v: usize| match lanes[v] {
                8 => _mm256_loadu_ps(p),
                _ => _mm256_maskload_ps(p, masks[v]),
            };
            let mut acc = [[_mm256_setzero_ps(); 2]; R];
            if accumulate {
                for (r, acc) in acc.iter_mut().enumerate() {
                    for (v, acc) in acc.iter_mut().enumerate() {
                        *acc = read(t.c.add(r * t.ldc + from + 8 * v), v);
                    }
                }
            }
            let (mut a, mut b) = (t.a, t.panel.add(from));
            for _ in 0..t.k {
                let [b0, b1] = E::load(b);
                for (r, acc) in acc.iter_mut().enumerate() {
                    let x = _mm256_set1_ps(*a.add(r * t.lda));
                    acc[0] = _mm256_fmadd_ps(x, b0, acc[0]);
                    acc[1] = _mm256_fmadd_ps(x, b1, acc[1]);
                }
                a = a.add(1);
                b = b.add(NR);
            }
            let zero = _mm256_setzero_ps();
            for v in 0..2 {
                let start = from + 8 * v;
                if lanes[v] == 0 {
                    continue;
                }
                let bias = t.bias.map(|p| read(p.add(start), v));
                for (r, acc) in acc.iter().enumerate() {
                    let mut x = acc[v];
                    if let Some(bias) = bias {
                        x = _mm256_max_ps(_mm256_add_ps(x, bias), zero);
                    }
                    let c = t.c.add(r * t.ldc + start);
                    match lanes[v] {
                        8 => _mm256_storeu_ps(c, x),
                        _ => _mm256_maskstore_ps(c, masks[v], x),
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// C by the definition, in f64.
    fn reference(rows: usize, a: &[f32], lda: usize, b: &[f32], k: usize, n: usize) -> Vec<f64> {
        let mut c = vec![0f64; rows * n];
        for r in 0..rows {
            for j in 0..n {
                c[r * n + j] = (0..k)
                    .map(|i| f64::from(a[r * lda + i]) * f64::from(b[i * n + j]))
                    .sum();
            }
        }
        c
    }

    fn val(i: usize) -> f32 {
        ((i * 7919 % 29) as f32 - 14.0) / 8.0
    }

    /// B's elements as a precision stores them.
    fn rounded(b: &[f32], precision: Precision) -> Vec<f32> {
        match precision {
            Precision::F32 => b.to_vec(),
            Precision::Bf16 => b
                .iter()
                .map(|&x| half::bf16::from_f32(x).to_f32())
                .collect(),
        }
    }

    /// Every kernel the CPU has, for f32 and bf16 panels, on sizes that leave short row blocks
    /// and short panels, with strided A and C, with k and the rows longer than a kernel's blocks,
    /// with and without the epilogue, on one and two threads. B's elements are not all
    /// representable in bf16, and the bf16 products must equal those of the rounded B.
    #[test]
    fn matches_the_definition_on_ragged_sizes_strides_and_threads() {
        for precision in Precision::ALL {
            matches_the_definition_in(precision);
        }
    }

    fn matches_the_definition_in(precision: Precision) {
        for (rows, k, n) in [
            (1, 1, 1),
            (13, 5, 33),
            (25, 17, 48),
            (7, 64, 100),
            (40, 3, 8),
            (24, 67, 40),
            // more than one slab of k for the kernels that block k, and more rows than one pass
            (110, 600, 50),
        ] {
            let (lda, ldc, offset) = (k + 3, n + 5, 2);
            let a: Vec<f32> = (0..rows * lda).map(val).collect();
            let b: Vec<f32> = (0..k * n)
                .map(|i| val(i + 11) + (i as f32 * 0.37).sin() / 64.0)
                .collect();
            let bias: Vec<f32> = (0..n).map(|j| val(j + 3)).collect();
            let packed = Packed::new(&b, k, n, precision);
            let want = reference(rows, &a, lda, &rounded(&b, precision), k, n);
            // `gemm` as the network calls it (the kernel this CPU picks, on one and on two
            // threads), then every kernel this CPU can run, one thread.
            let runs = [(None, 1), (None, 2)].into_iter().chain(
                Isa::available(precision)
                    .into_iter()
                    .map(|isa| (Some(isa), 1)),
            );
            for (isa, threads) in runs {
                for relu in [false, true] {
                    let mut c = vec![99f32; offset + rows * ldc];
                    let epilogue = if relu {
                        Epilogue::BiasRelu(&bias)
                    } else {
                        Epilogue::None
                    };
                    match isa {
                        None => gemm(
                            rows,
                            &a,
                            lda,
                            &packed,
                            &mut c[offset..],
                            ldc,
                            epilogue,
                            threads,
                        ),
                        Some(isa) => {
                            let job = Job {
                                a: SendPtr(a.as_ptr().cast_mut()),
                                lda,
                                b: &packed,
                                c: SendPtr(c[offset..].as_mut_ptr()),
                                ldc,
                                epilogue,
                            };
                            // SAFETY: A and C hold rows × lda and rows × ldc floats.
                            unsafe { job.run(isa, 0..rows, 0..packed.panels()) };
                        }
                    }
                    for r in 0..rows {
                        for j in 0..ldc {
                            let got = c[offset + r * ldc + j];
                            if j >= n {
                                assert_eq!(got, 99.0, "wrote past n at ({r},{j})");
                                continue;
                            }
                            let mut w = want[r * n + j];
                            if relu {
                                w = (w + f64::from(bias[j])).max(0.0);
                            }
                            let tol = 1e-5 * (1.0 + w.abs());
                            assert!(
                                (f64::from(got) - w).abs() < tol,
                                "{rows}x{k}x{n} {precision} {isa:?} threads={threads} relu={relu} ({r},{j}): {got} vs {w}"
                            );
                        }
                    }
                    assert!(c[..offset].iter().all(|&v| v == 99.0), "wrote before C");
                }
            }
        }
    }

    /// The cuts of GoogLeNet's products at batch 1 on two threads (8 parts): 7 × 7 by panels,
    /// 14 × 14 in a 2 × 4 grid, 28 × 28 in 3 × 2; traffic `bands·n + groups·rows` by hand:
    /// 49 × 624: (1, 8) → 624 + 392 = 1016 beats (2, 4) → 1248 + 196 = 1444;
    /// 196 × 448: (2, 4) → 896 + 784 = 1680 beats (1, 8) → 2016 and (4, 2) → 2184;
    /// 784 × 288: (3, 2) → 864 + 1568 = 2432 beats (4, 2) → 2720 and (8, 1) → 3088; (5, 1)
    /// → 2224 reads less, but 5 parts do not share out evenly between 2 threads.
    #[test]
    fn grid_cuts_short_products_by_panels_and_tall_ones_by_rows() {
        assert_eq!(grid(9, 20, 49, 624, 2), (1, 8));
        assert_eq!(grid(33, 14, 196, 448, 2), (2, 4));
        assert_eq!(grid(131, 9, 784, 288, 2), (3, 2));
        // Fewer blocks than parts: every block its own part.
        assert_eq!(grid(1, 3, 5, 70, 2), (1, 3));
        assert_eq!(grid(1, 1, 5, 20, 4), (1, 1));
    }

    /// A bf16 panel row of 32 columns: column j holds j + 1 + 1/256 (halfway between two bf16
    /// values above 2, so rounded to the even one, j + 1 for j + 1 ≥ 2) at slot j with columns
    /// 4–7 and 8–11 of each half swapped; 1 + 3/512 (over halfway) rounds up to 1 + 1/128.
    #[test]
    fn bf16_panels_round_to_nearest_even_in_the_widening_order() {
        let mut row: Vec<f32> = (0..NR).map(|j| j as f32 + 1.0 + 1.0 / 256.0).collect();
        row[0] = 1.0 + 3.0 / 512.0;
        let packed = Packed::new(&row, 1, NR, Precision::Bf16);
        let Panels::Bf16(bits) = &packed.panels else {
            panic!("bf16 panels")
        };
        let stored: Vec<f32> = bits
            .as_slice()
            .iter()
            .map(|&b| f32::from_bits(u32::from(b) << 16))
            .collect();
        let mut want: Vec<f32> = (0..NR).map(|j| (j + 1) as f32).collect();
        want[0] = 1.0 + 1.0 / 128.0;
        // Slot by slot: columns 0-3, 8-11, 4-7, 12-15, then the same for 16..32.
        let order = [0, 1, 2, 3, 8, 9, 10, 11, 4, 5, 6, 7, 12, 13, 14, 15];
        let slots: Vec<usize> = (0..2).flat_map(|h| order.map(|j| 16 * h + j)).collect();
        for (slot, &column) in slots.iter().enumerate() {
            assert_eq!(bf16_slot(column), slot);
            assert_eq!(stored[slot], want[column], "column {column} at slot {slot}");
        }
        assert_eq!(packed.precision(), Precision::Bf16);
    }

    #[test]
    fn portable_kernel_matches_the_definition() {
        // (2×3)·(3×2): [1 2 3; 4 5 6]·[1 0; 0 1; 1 1] = [4 5; 10 11]; with bias (−5, 0) and
        // ReLU: [0 5; 5 11].
        let a = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        let b = Packed::new(&[1.0, 0.0, 0.0, 1.0, 1.0, 1.0], 3, 2, Precision::F32);
        let job = Job {
            a: SendPtr(a.as_ptr().cast_mut()),
            lda: 3,
            b: &b,
            c: SendPtr(std::ptr::null_mut()),
            ldc: 2,
            epilogue: Epilogue::None,
        };
        let bias = [-5.0, 0.0];
        for (epilogue, want) in [
            (Epilogue::None, [4.0, 5.0, 10.0, 11.0]),
            (Epilogue::BiasRelu(&bias), [0.0, 5.0, 5.0, 11.0]),
        ] {
            let mut c = [f32::NAN; 4];
            let job = Job {
                c: SendPtr(c.as_mut_ptr()),
                epilogue,
                ..job
            };
            // SAFETY: A is 2×3, C is 2×2, both as the job says.
            unsafe { job.run(Isa::Portable, 0..2, 0..1) };
            assert_eq!(c, want);
        }
    }
}
