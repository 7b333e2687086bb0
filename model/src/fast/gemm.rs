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
//! B's elements are f32, or bf16 ([`Format`]): widened to f32 as the AVX-512, AVX2 or NEON kernel
//! loads them, or taken as pairs of rows by AVX512_BF16's `vdpbf16ps` or aarch64 BF16's `bfdot`,
//! for which the activations are rounded to bf16 too.
//!
//! The kernel is chosen at run time: AVX-512, else AVX2 + FMA, else a portable loop; for bf16
//! pairs, AVX512_BF16, else the portable loop. On aarch64 f32 and bf16 panels run on NEON
//! (12 rows × a quarter panel of 8 columns, [`neon`]), and bf16 pairs, on a CPU with BF16
//! (FEAT_BF16), on `bfdot` in the same tiles; `TOPOMAP_MAX_ISA=baseline` chooses the portable
//! loop instead. The x86 kernels this CPU lacks are tested on an emulated one
//! (`model/emulation/`), the NEON kernels under qemu-user (`scripts/aarch64.sh`).

use std::marker::PhantomData;
use std::ops::Range;

use super::aligned::Aligned;
use super::team::{self, Parts};
use super::SendPtr;
use crate::Precision;

/// Columns of one panel of packed B.
pub(crate) const NR: usize = 32;

/// Bytes of packed B one group of panels may take, so that it stays in L2 while all of A's row
/// blocks pass over it.
const L2_BUDGET: usize = 512 * 1024;

/// A `k × n` right-hand matrix in panels of [`NR`] columns: panel `p`, row `r` holds columns
/// `p·NR .. p·NR + NR` of row `r` at `(p·k + r)·NR`, as f32 or as bf16 ([`Format`]); bf16 pairs
/// hold rows `2q` and `2q + 1` in row `q`.
#[derive(Debug, Clone)]
pub(crate) struct Packed {
    panels: Panels,
    pub(crate) k: usize,
    pub(crate) n: usize,
}

/// How a [`Packed`] matrix stores its elements, which decides the kernels that read it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Format {
    /// f32.
    F32,
    /// bf16 (the upper 16 bits of each f32, rounded to nearest even: half the bytes to stream, 8
    /// significant bits instead of 24), each column within a 16-column half of a panel row at
    /// [`bf16_slot`], the order AVX2 widens them in; the activations stay f32.
    Bf16,
    /// bf16 pairs: rows `2q` and `2q + 1` of a column in the low and high half of one u32 (a
    /// zero pads an odd `k`), as AVX512_BF16's `vdpbf16ps` and aarch64's `bfdot` read them. The activations are
    /// rounded to bf16 too as they enter each product, and every product is of two bf16 (exact
    /// in f32), summed in f32.
    Bf16Pairs,
}

impl Format {
    /// The format this CPU runs `precision` in best.
    pub(crate) fn for_cpu(precision: Precision) -> Self {
        match precision {
            Precision::F32 => Format::F32,
            #[cfg(target_arch = "x86_64")]
            Precision::Bf16 if crate::cpu::avx512bf16() => Format::Bf16Pairs,
            #[cfg(target_arch = "aarch64")]
            Precision::Bf16 if crate::cpu::neon_bf16() => Format::Bf16Pairs,
            Precision::Bf16 => Format::Bf16,
        }
    }
}

/// The elements of a [`Packed`] matrix, in its [`Format`].
#[derive(Debug, Clone)]
enum Panels {
    F32(Aligned<f32>),
    Bf16(Aligned<u16>),
    Bf16Pairs(Aligned<u32>),
}

fn bf16_bits(x: f32) -> u16 {
    half::bf16::from_f32(x).to_bits()
}

fn widen(bits: u16) -> f32 {
    f32::from_bits(u32::from(bits) << 16)
}

impl Packed {
    /// Packs the row-major `k × n` matrix `b`, its elements stored in `format`.
    pub(crate) fn new(b: &[f32], k: usize, n: usize, format: Format) -> Self {
        assert_eq!(b.len(), k * n, "packed matrix size");
        let len = n.div_ceil(NR) * k * NR;
        let panels = match format {
            Format::F32 => Panels::F32(pack(b, k, n, Aligned::zeros(len), |j| j, |x| x)),
            Format::Bf16 => Panels::Bf16(pack(b, k, n, Aligned::zeros(len), bf16_slot, bf16_bits)),
            Format::Bf16Pairs => Panels::Bf16Pairs(pack_pairs(b, k, n)),
        };
        Self { panels, k, n }
    }

    fn panels(&self) -> usize {
        self.n.div_ceil(NR)
    }

    /// The address and bytes of the panels.
    #[cfg(feature = "emulation")]
    pub(crate) fn memory(&self) -> (usize, usize) {
        fn of<T: Copy + Default>(a: &Aligned<T>) -> (usize, usize) {
            (a.as_ptr() as usize, std::mem::size_of_val(&a[..]))
        }
        match &self.panels {
            Panels::F32(a) => of(a),
            Panels::Bf16(a) => of(a),
            Panels::Bf16Pairs(a) => of(a),
        }
    }

    /// How the panels are stored.
    pub(crate) fn format(&self) -> Format {
        match self.panels {
            Panels::F32(_) => Format::F32,
            Panels::Bf16(_) => Format::Bf16,
            Panels::Bf16Pairs(_) => Format::Bf16Pairs,
        }
    }
}

/// `b` (row-major, `k × n`) as bf16 pairs of rows ([`Format::Bf16Pairs`]).
fn pack_pairs(b: &[f32], k: usize, n: usize) -> Aligned<u32> {
    let pairs = k.div_ceil(2);
    let mut out = Aligned::zeros(n.div_ceil(NR) * pairs * NR);
    let data = out.as_mut_slice();
    for (r, row) in b.chunks_exact(n.max(1)).enumerate() {
        let shift = 16 * (r % 2);
        for (p, cols) in row.chunks(NR).enumerate() {
            let panel_row = &mut data[(p * pairs + r / 2) * NR..][..NR];
            for (slot, &x) in panel_row.iter_mut().zip(cols) {
                *slot |= u32::from(bf16_bits(x)) << shift;
            }
        }
    }
    out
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

/// What happens to a block of `A·B` on its way to C.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Epilogue<'a> {
    /// Stored as is.
    None,
    /// `max(x + bias[column], 0)`.
    BiasRelu(&'a [f32]),
    /// `min(max(x + bias[column], 0), 6)`: ReLU6 (EfficientNet-Lite0's activation).
    BiasRelu6(&'a [f32]),
}

impl<'a> Epilogue<'a> {
    /// The bias, where there is one.
    pub(crate) fn bias(self) -> Option<&'a [f32]> {
        match self {
            Epilogue::None => None,
            Epilogue::BiasRelu(bias) | Epilogue::BiasRelu6(bias) => Some(bias),
        }
    }

    /// The upper clamp that follows the bias and ReLU: 6 for ReLU6, else none (+∞, which leaves
    /// every number as it is).
    pub(crate) fn upper(self) -> f32 {
        match self {
            Epilogue::BiasRelu6(_) => 6.0,
            _ => f32::INFINITY,
        }
    }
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
    GemmStep::new(rows, a, lda, b, c, ldc, epilogue, threads).run_alone(threads);
}

/// [`gemm`] on the calling thread, each row of A laid out as `runs` says (its `b.k` floats span
/// `runs.span(b.k)` from its start); rows may overlap. The panels must be f32 or bf16.
#[allow(clippy::too_many_arguments)]
pub(crate) fn gemm_runs(
    rows: usize,
    a: &[f32],
    lda: usize,
    runs: Runs,
    b: &Packed,
    c: &mut [f32],
    ldc: usize,
    epilogue: Epilogue,
) {
    assert_ne!(
        b.format(),
        Format::Bf16Pairs,
        "gemm: runs of A on bf16 pairs"
    );
    let c = (SendPtr(c.as_mut_ptr()), c.len());
    // SAFETY: C is borrowed mutably for the call, so it overlaps neither A nor B.
    unsafe { GemmStep::from_raw(rows, (a, lda, runs), b, c, ldc, epilogue, 1) }.run_alone(1);
}

/// A [`gemm`] as the parts of a step: a grid of row bands × panel groups, a few parts per thread
/// (one part on one thread, or for a product too small to share), the sizes of the bands (and of
/// the groups) differing by at most one block.
pub(crate) struct GemmStep<'a> {
    job: Job<'a>,
    isa: Isa,
    rows: usize,
    row_blocks: usize,
    panels: usize,
    bands: usize,
    groups: usize,
    /// C is written through `job.c` while the step lives.
    _c: PhantomData<&'a mut [f32]>,
}

impl<'a> GemmStep<'a> {
    /// The step of [`gemm`] with these operands.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn new(
        rows: usize,
        a: &'a [f32],
        lda: usize,
        b: &'a Packed,
        c: &'a mut [f32],
        ldc: usize,
        epilogue: Epilogue<'a>,
        threads: usize,
    ) -> Self {
        // SAFETY: C is borrowed mutably for 'a, so it overlaps neither A nor B.
        unsafe {
            Self::from_raw(
                rows,
                (a, lda, Runs::PLAIN),
                b,
                (SendPtr(c.as_mut_ptr()), c.len()),
                ldc,
                epilogue,
                threads,
            )
        }
    }

    /// The step of a [`gemm`] into the columns `c` of a matrix (its rows, at its stride), which
    /// other works of the same step may share by rows but not by columns.
    pub(crate) fn on_columns(
        a: &'a [f32],
        lda: usize,
        b: &'a Packed,
        c: super::ColumnsMut<'a>,
        epilogue: Epilogue<'a>,
        threads: usize,
    ) -> Self {
        assert_eq!(c.view.c, b.n, "gemm: the columns of C");
        let (rows, ldc) = (c.view.pixels(), c.view.stride);
        // SAFETY: `ColumnsMut` holds the matrix's mutable borrow for 'a, these columns its own.
        unsafe {
            Self::from_raw(
                rows,
                (a, lda, Runs::PLAIN),
                b,
                c.raw(),
                ldc,
                epilogue,
                threads,
            )
        }
    }

    /// # Safety
    /// `c` (a pointer and the floats after it) must be valid for writes of the rows × `b.n`
    /// columns at stride `ldc` for 'a, with no other access to those elements, and overlap
    /// neither A nor B.
    #[allow(clippy::too_many_arguments)]
    unsafe fn from_raw(
        rows: usize,
        (a, lda, runs): (&'a [f32], usize, Runs),
        b: &'a Packed,
        (c, c_len): (SendPtr, usize),
        ldc: usize,
        epilogue: Epilogue<'a>,
        threads: usize,
    ) -> Self {
        if rows > 0 {
            assert!(
                a.len() >= (rows - 1) * lda + runs.span(b.k),
                "gemm: A too short"
            );
            assert!(c_len >= (rows - 1) * ldc + b.n, "gemm: C too short");
        }
        assert!(runs != Runs::PLAIN || lda >= b.k, "gemm: row stride of A");
        assert!(ldc >= b.n, "gemm: row stride of C");
        if let Some(bias) = epilogue.bias() {
            assert_eq!(bias.len(), b.n, "gemm: bias length");
        }
        // SAFETY (of every `run`): the asserts keep rows × k of A at stride lda and rows × n of C
        // at stride ldc inside their buffers, and the parts are disjoint blocks of C.
        let job = Job {
            a: SendPtr(a.as_ptr().cast_mut()),
            lda,
            runs,
            b,
            c,
            ldc,
            epilogue,
        };
        let isa = Isa::detect(b.format());
        let (panels, mr) = (b.panels(), isa.mr());
        let row_blocks = rows.div_ceil(mr);
        let (bands, groups) = match threads <= 1 || rows * panels < 2 * mr {
            true => (1, 1),
            false => grid(row_blocks, panels, rows, b.n, threads),
        };
        Self {
            job,
            isa,
            rows,
            row_blocks,
            panels,
            bands,
            groups,
            _c: PhantomData,
        }
    }
}

impl team::Parts for GemmStep<'_> {
    fn count(&self) -> usize {
        match self.rows {
            0 => 0,
            _ => self.bands * self.groups,
        }
    }

    fn run(&self, _member: usize, part: usize) {
        let even =
            |i: usize, parts: usize, units: usize| (i * units / parts)..((i + 1) * units / parts);
        let blocks = even(part / self.groups, self.bands, self.row_blocks);
        let mr = self.isa.mr();
        let rows = (blocks.start * mr)..(blocks.end * mr).min(self.rows);
        let panels = even(part % self.groups, self.groups, self.panels);
        // SAFETY: see `new`; the parts are disjoint blocks of C.
        unsafe { self.job.run(self.isa, rows, panels) };
    }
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

/// Where the `k` floats of a row of A lie, counted from the row's start: in runs of `len` floats,
/// each `stride` floats after the one before. A plain row is one run ([`Runs::PLAIN`]); the 7 × 7
/// stem reads its patches in place as seven runs, one per kernel row, of the zero-padded image
/// (`Conv::forward_padded`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Runs {
    pub(crate) len: usize,
    pub(crate) stride: usize,
}

impl Runs {
    /// A row's `k` floats one after another.
    pub(crate) const PLAIN: Self = Self {
        len: usize::MAX,
        stride: 0,
    };

    /// The floats from a row's start to the end of its `k`-th.
    fn span(self, k: usize) -> usize {
        match k {
            0 => 0,
            k => (k - 1) / self.len * self.stride + (k - 1) % self.len + 1,
        }
    }

    /// Floats `first .. first + k` of a row as (offset from the row's start, length) pieces,
    /// one for each run they touch, in order.
    fn pieces(self, first: usize, k: usize) -> impl Iterator<Item = (usize, usize)> {
        let (mut at, end) = (first, first + k);
        std::iter::from_fn(move || {
            (at < end).then(|| {
                let (run, within) = (at / self.len, at % self.len);
                let len = (self.len - within).min(end - at);
                at += len;
                (run * self.stride + within, len)
            })
        })
    }
}

/// One product's operands.
#[derive(Clone, Copy)]
pub(crate) struct Job<'a> {
    pub(crate) a: SendPtr,
    pub(crate) lda: usize,
    /// How a row's `b.k` floats lie from its start.
    pub(crate) runs: Runs,
    pub(crate) b: &'a Packed,
    pub(crate) c: SendPtr,
    pub(crate) ldc: usize,
    pub(crate) epilogue: Epilogue<'a>,
}

/// The micro-kernel this CPU runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Isa {
    #[cfg(target_arch = "x86_64")]
    Avx512,
    /// AVX-512 with `vdpbf16ps`, for [`Format::Bf16Pairs`].
    #[cfg(target_arch = "x86_64")]
    Avx512Bf16,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    #[cfg(target_arch = "aarch64")]
    Neon,
    /// NEON with BF16's `bfdot`, for [`Format::Bf16Pairs`].
    #[cfg(target_arch = "aarch64")]
    NeonBf16,
    Portable,
}

impl Isa {
    /// The best kernel this CPU has for panels of `format`: f32 and bf16 panels (widened to f32
    /// as they are loaded) run on AVX-512 or AVX2, or NEON, bf16 pairs on AVX512_BF16 or BF16.
    fn detect(format: Format) -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            use crate::cpu;
            match format {
                Format::F32 if cpu::avx512f() => return Isa::Avx512,
                Format::Bf16 if cpu::avx512bw() => return Isa::Avx512,
                Format::F32 | Format::Bf16 if cpu::avx2_fma() => return Isa::Avx2,
                Format::Bf16Pairs if cpu::avx512bf16() => return Isa::Avx512Bf16,
                _ => {}
            }
        }
        #[cfg(target_arch = "aarch64")]
        match format {
            Format::Bf16Pairs if crate::cpu::neon_bf16() => return Isa::NeonBf16,
            Format::F32 | Format::Bf16 if crate::cpu::neon() => return Isa::Neon,
            _ => {}
        }
        Isa::Portable
    }

    /// Every kernel this CPU can run on panels of `format`, the best first.
    #[cfg(test)]
    fn available(format: Format) -> Vec<Self> {
        let mut all = vec![Self::detect(format)];
        if all[0] != Isa::Portable {
            #[cfg(target_arch = "x86_64")]
            if all[0] == Isa::Avx512 && crate::cpu::avx2_fma() {
                all.push(Isa::Avx2);
            }
            all.push(Isa::Portable);
        }
        all
    }

    /// Rows of C one call of the micro-kernel computes.
    fn mr(self) -> usize {
        match self {
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 | Isa::Avx512Bf16 => x86::MR_AVX512,
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => x86::MR_AVX2,
            #[cfg(target_arch = "aarch64")]
            Isa::Neon | Isa::NeonBf16 => neon::MR_NEON,
            Isa::Portable => 4,
        }
    }
}

/// One call of a micro-kernel: `rows ≤ MR` rows of C from as many rows of A (`k` floats each) and
/// one panel of B (elements `E`: f32, or bf16 bits), `cols ≤ NR` columns stored.
#[derive(Clone, Copy)]
struct Tile<E> {
    k: usize,
    /// The start of the tile's first row of A, whose floats `from .. from + k` (where `runs`
    /// puts them) enter the product.
    a: *const f32,
    from: usize,
    runs: Runs,
    lda: usize,
    panel: *const E,
    c: *mut f32,
    ldc: usize,
    rows: usize,
    cols: usize,
    bias: Option<*const f32>,
    /// With a bias, the upper clamp after its ReLU ([`Epilogue::upper`]).
    upper: f32,
}

impl Job<'_> {
    /// Computes rows `rows` × panels `panels` of C.
    ///
    /// # Safety
    /// `a` must be valid for reads of these rows of `b.k` floats at stride `lda`, `c` for writes
    /// of these rows × panels' columns at stride `ldc`, with no other access to those C elements
    /// during the call (what [`GemmStep::new`] checks of its slices); a bias holds `b.n` floats.
    pub(crate) unsafe fn run(&self, isa: Isa, rows: Range<usize>, panels: Range<usize>) {
        // SAFETY: forwarded.
        unsafe {
            match (isa, &self.b.panels) {
                #[cfg(target_arch = "x86_64")]
                (Isa::Avx512, Panels::F32(b)) => x86::run_avx512(self, b.as_slice(), rows, panels),
                #[cfg(target_arch = "x86_64")]
                (Isa::Avx2, Panels::F32(b)) => x86::run_avx2(self, b.as_slice(), rows, panels),
                #[cfg(target_arch = "x86_64")]
                (Isa::Avx2, Panels::Bf16(b)) => x86::run_avx2(self, b.as_slice(), rows, panels),
                #[cfg(target_arch = "x86_64")]
                (Isa::Avx512, Panels::Bf16(b)) => {
                    x86::run_avx512_widen(self, b.as_slice(), rows, panels)
                }
                #[cfg(target_arch = "aarch64")]
                (Isa::Neon, Panels::F32(b)) => neon::run_neon(self, b.as_slice(), rows, panels),
                #[cfg(target_arch = "aarch64")]
                (Isa::Neon, Panels::Bf16(b)) => neon::run_neon(self, b.as_slice(), rows, panels),
                #[cfg(target_arch = "aarch64")]
                (Isa::NeonBf16, Panels::Bf16Pairs(b)) => {
                    neon::run_neon_bf16(self, b.as_slice(), rows, panels)
                }
                (Isa::Portable, Panels::F32(b)) => {
                    self.blocks(b.as_slice(), rows, panels, 4, |t| portable_tile(&t))
                }
                (Isa::Portable, Panels::Bf16(b)) => {
                    self.blocks(b.as_slice(), rows, panels, 4, |t| portable_tile(&t))
                }
                #[cfg(target_arch = "x86_64")]
                (Isa::Avx512Bf16, Panels::Bf16Pairs(b)) => {
                    x86::run_avx512_bf16(self, b.as_slice(), rows, panels)
                }
                (Isa::Portable, Panels::Bf16Pairs(b)) => {
                    self.blocks(b.as_slice(), rows, panels, 4, |t| portable_tile(&t))
                }
                #[allow(unreachable_patterns)]
                (isa, panels) => unreachable!("{isa:?} does not read {panels:?} panels"),
            }
        }
    }

    /// Walks the blocks of `mr` rows × one panel of `packed` (this job's B), panel groups
    /// outermost; the last block of rows may be shorter.
    ///
    /// # Safety
    /// As [`Job::run`]; `kernel` must compute exactly the [`Tile`] it is given.
    #[inline(always)]
    unsafe fn blocks<E: Element>(
        &self,
        packed: &[E],
        rows: Range<usize>,
        panels: Range<usize>,
        mr: usize,
        mut kernel: impl FnMut(Tile<E>),
    ) {
        let (k, n) = (self.b.k, self.b.n);
        let stored = E::rows(k);
        let group = (L2_BUDGET / (stored * NR * std::mem::size_of::<E>()).max(1)).max(1);
        for first in panels.clone().step_by(group) {
            let group = first..(first + group).min(panels.end);
            for r0 in rows.clone().step_by(mr) {
                for p in group.clone() {
                    let bias = self.epilogue.bias().map(|bias| bias[p * NR..].as_ptr());
                    kernel(Tile {
                        k,
                        // SAFETY: row r0 < rows.end is inside A by the contract.
                        a: unsafe { self.a.0.add(r0 * self.lda) }.cast_const(),
                        from: 0,
                        runs: self.runs,
                        lda: self.lda,
                        panel: packed[p * stored * NR..].as_ptr(),
                        // SAFETY: row r0, column p·NR < n are inside C by the contract.
                        c: unsafe { self.c.0.add(r0 * self.ldc + p * NR) },
                        ldc: self.ldc,
                        rows: mr.min(rows.end - r0),
                        cols: NR.min(n - p * NR),
                        bias,
                        upper: self.epilogue.upper(),
                    });
                }
            }
        }
    }
}

/// An element of packed B as the portable kernel reads it.
trait Element: Copy {
    /// Rows of a panel of a matrix of `k` rows.
    fn rows(k: usize) -> usize {
        k
    }

    /// Element `(kk, j)` of a panel.
    ///
    /// # Safety
    /// `panel` points to a panel of at least `kk + 1` rows.
    unsafe fn at(panel: *const Self, kk: usize, j: usize) -> f32;

    /// An element of A as it enters a product.
    fn activation(x: f32) -> f32 {
        x
    }
}

impl Element for f32 {
    unsafe fn at(panel: *const f32, kk: usize, j: usize) -> f32 {
        // SAFETY: the caller's contract.
        unsafe { *panel.add(kk * NR + j) }
    }
}

/// bf16 bits, stored at [`bf16_slot`].
impl Element for u16 {
    unsafe fn at(panel: *const u16, kk: usize, j: usize) -> f32 {
        // SAFETY: the caller's contract.
        widen(unsafe { *panel.add(kk * NR + bf16_slot(j)) })
    }
}

/// bf16 pairs of rows; the activations are rounded to bf16 as well.
impl Element for u32 {
    fn rows(k: usize) -> usize {
        k.div_ceil(2)
    }

    unsafe fn at(panel: *const u32, kk: usize, j: usize) -> f32 {
        // SAFETY: the caller's contract.
        let pair = unsafe { *panel.add(kk / 2 * NR + j) };
        widen((pair >> (16 * (kk % 2))) as u16)
    }

    fn activation(x: f32) -> f32 {
        widen(bf16_bits(x))
    }
}

/// The portable micro-kernel: the same tile, one float at a time.
fn portable_tile<E: Element>(t: &Tile<E>) {
    for r in 0..t.rows {
        let mut acc = [0f32; NR];
        let mut kk = 0;
        for (offset, len) in t.runs.pieces(t.from, t.k) {
            for i in 0..len {
                // SAFETY: the tile's rows of A are readable (Tile's contract).
                let x = E::activation(unsafe { *t.a.add(r * t.lda + offset + i) });
                for (j, acc) in acc.iter_mut().enumerate() {
                    // SAFETY: the panel has t.k rows (Tile's contract).
                    *acc += x * unsafe { E::at(t.panel, kk, j) };
                }
                kk += 1;
            }
        }
        for (j, &v) in acc.iter().enumerate().take(t.cols) {
            let v = match t.bias {
                // SAFETY: the bias holds one float per stored column.
                Some(bias) => (v + unsafe { *bias.add(j) }).max(0.0).min(t.upper),
                None => v,
            };
            // SAFETY: the tile's rows × cols of C are writable.
            unsafe { *t.c.add(r * t.ldc + j) = v };
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod x86;

#[cfg(target_arch = "aarch64")]
mod neon;

#[cfg(test)]
mod bfdot;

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
    fn rounded(x: &[f32]) -> Vec<f32> {
        x.iter().map(|&x| widen(bf16_bits(x))).collect()
    }

    /// Every kernel the CPU has, for f32, bf16 and bf16-pair panels, on sizes that leave short
    /// row blocks and short panels, an odd k, with strided A and C, with k and the rows longer than
    /// a kernel's blocks, with no epilogue, bias and ReLU, and bias and ReLU6 (some sums
    /// above 6), on one and two threads. Neither A's nor
    /// B's elements are all representable in bf16: bf16 products must equal those of the rounded
    /// B, bf16-pair products those of the rounded A and B. The epilogues: none, bias and ReLU,
    /// bias and ReLU6 (sums here reach ±50, so the clamp at 6 is exercised).
    #[test]
    fn matches_the_definition_on_ragged_sizes_strides_and_threads() {
        for format in [Format::F32, Format::Bf16, Format::Bf16Pairs] {
            matches_the_definition_in(format);
        }
    }

    fn matches_the_definition_in(format: Format) {
        let mut above_six = 0;
        for (rows, k, n) in [
            (1, 1, 1),
            (13, 5, 33),
            (25, 17, 48),
            (7, 64, 100),
            (40, 3, 8),
            (24, 67, 40),
            // more than one slab of k for the kernels that block k, and more rows than one pass
            (110, 600, 50),
            // more than one slab of bf16 pairs for the AVX512_BF16 kernel, an odd k
            (13, 2101, 40),
        ] {
            let (lda, ldc, offset) = (k + 3, n + 5, 2);
            let a: Vec<f32> = (0..rows * lda)
                .map(|i| val(i) + (i as f32 * 0.91).sin() / 64.0)
                .collect();
            let b: Vec<f32> = (0..k * n)
                .map(|i| val(i + 11) + (i as f32 * 0.37).sin() / 64.0)
                .collect();
            let bias: Vec<f32> = (0..n).map(|j| val(j + 3)).collect();
            let packed = Packed::new(&b, k, n, format);
            let want = match format {
                Format::F32 => reference(rows, &a, lda, &b, k, n),
                Format::Bf16 => reference(rows, &a, lda, &rounded(&b), k, n),
                Format::Bf16Pairs => reference(rows, &rounded(&a), lda, &rounded(&b), k, n),
            };
            // `gemm` as the network calls it (the kernel this CPU picks, on one and on two
            // threads), then every kernel this CPU can run, one thread.
            let runs = [(None, 1), (None, 2)]
                .into_iter()
                .chain(Isa::available(format).into_iter().map(|isa| (Some(isa), 1)));
            for (isa, threads) in runs {
                for relu in ["none", "relu", "relu6"] {
                    let mut c = vec![99f32; offset + rows * ldc];
                    let epilogue = match relu {
                        "relu" => Epilogue::BiasRelu(&bias),
                        "relu6" => Epilogue::BiasRelu6(&bias),
                        _ => Epilogue::None,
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
                                runs: Runs::PLAIN,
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
                            match relu {
                                "relu" => w = (w + f64::from(bias[j])).max(0.0),
                                "relu6" => {
                                    above_six += usize::from(w + f64::from(bias[j]) > 6.0);
                                    w = (w + f64::from(bias[j])).clamp(0.0, 6.0);
                                }
                                _ => {}
                            }
                            let tol = 1e-5 * (1.0 + w.abs());
                            assert!(
                                (f64::from(got) - w).abs() < tol,
                                "{rows}x{k}x{n} {format:?} {isa:?} threads={threads} relu={relu} ({r},{j}): {got} vs {w}"
                            );
                        }
                    }
                    assert!(c[..offset].iter().all(|&v| v == 99.0), "wrote before C");
                }
            }
        }
        assert!(
            above_six > 0,
            "{format:?}: the clamp at 6 was never exercised"
        );
    }

    /// Every number of rows a tile of each kernel takes (1 ..= 12, and 13: a full tile and one
    /// row), with k odd and even (the NEON kernels' pairs of steps and their single last step;
    /// for bf16 pairs, 9 and 4 are an odd and an even number of pairs, 3 one pair and a half) and
    /// 20 columns (a full quarter, a half and a tail of a panel), f32, bf16 and bf16-pair panels.
    #[test]
    fn every_tile_height_matches_the_definition() {
        for format in [Format::F32, Format::Bf16, Format::Bf16Pairs] {
            for (rows, k) in (1..=13).flat_map(|rows| [(rows, 9), (rows, 4), (rows, 3)]) {
                let n = 20;
                let a: Vec<f32> = (0..rows * k).map(|i| val(i) + 1.0 / 256.0).collect();
                let b: Vec<f32> = (0..k * n).map(|i| val(i + 5)).collect();
                let packed = Packed::new(&b, k, n, format);
                let (a, b) = match format {
                    Format::F32 => (a, b),
                    Format::Bf16 => (a, rounded(&b)),
                    Format::Bf16Pairs => (rounded(&a), rounded(&b)),
                };
                let want = reference(rows, &a, k, &b, k, n);
                for isa in Isa::available(format) {
                    let mut c = vec![f32::NAN; rows * n];
                    let job = Job {
                        a: SendPtr(a.as_ptr().cast_mut()),
                        lda: k,
                        runs: Runs::PLAIN,
                        b: &packed,
                        c: SendPtr(c.as_mut_ptr()),
                        ldc: n,
                        epilogue: Epilogue::None,
                    };
                    // SAFETY: A holds rows × k floats, C rows × n.
                    unsafe { job.run(isa, 0..rows, 0..packed.panels()) };
                    for (i, (&got, &w)) in c.iter().zip(&want).enumerate() {
                        let tol = 1e-5 * (1.0 + w.abs());
                        assert!(
                            (f64::from(got) - w).abs() < tol,
                            "{rows}x{k}x{n} {format:?} {isa:?}, value {i}: {got} vs {w}"
                        );
                    }
                }
            }
        }
    }

    /// Runs of 3 floats, 10 apart: floats 2 .. 9 of a row are 2 (run 0), 10 11 12 (run 1),
    /// 20 21 22 (run 2), 30 (run 3); its first 7 floats (0 1 2, 10 11 12, 20) end at 21 from the
    /// row's start.
    #[test]
    fn runs_cut_a_row_into_pieces_by_hand() {
        let runs = Runs { len: 3, stride: 10 };
        let pieces: Vec<_> = runs.pieces(2, 8).collect();
        assert_eq!(pieces, [(2, 1), (10, 3), (20, 3), (30, 1)]);
        assert_eq!(runs.span(7), 21);
        assert_eq!(runs.span(0), 0);
        assert_eq!(Runs::PLAIN.pieces(5, 4).collect::<Vec<_>>(), [(5, 4)]);
        assert_eq!(Runs::PLAIN.span(9), 9);
    }

    /// Rows of A in runs, as the stem reads its padded image (runs of 21 floats, rows 6 floats
    /// apart, so that they overlap), on every kernel this CPU has for f32 and bf16 panels: 7 runs
    /// (the stem's k) and 14, whose k is more than one slab of the AVX2 kernel and cuts a run.
    #[test]
    fn runs_of_a_match_the_definition_on_every_kernel() {
        for format in [Format::F32, Format::Bf16] {
            for (rows, count, n) in [(13, 7, 70), (112, 7, 64), (9, 14, 33)] {
                let (runs, lda) = (
                    Runs {
                        len: 21,
                        stride: 700,
                    },
                    6,
                );
                let k = 21 * count;
                let a: Vec<f32> = (0..(rows - 1) * lda + runs.span(k))
                    .map(|i| val(i) + (i as f32 * 0.91).sin() / 64.0)
                    .collect();
                let dense: Vec<f32> = (0..rows)
                    .flat_map(|r| {
                        let row = &a[r * lda..];
                        runs.pieces(0, k)
                            .flat_map(move |(at, len)| &row[at..at + len])
                    })
                    .copied()
                    .collect();
                let b: Vec<f32> = (0..k * n).map(|i| val(i + 11)).collect();
                let packed = Packed::new(&b, k, n, format);
                let b = if format == Format::F32 {
                    b
                } else {
                    rounded(&b)
                };
                let want = reference(rows, &dense, k, &b, k, n);
                for isa in Isa::available(format) {
                    let mut c = vec![f32::NAN; rows * n];
                    let job = Job {
                        a: SendPtr(a.as_ptr().cast_mut()),
                        lda,
                        runs,
                        b: &packed,
                        c: SendPtr(c.as_mut_ptr()),
                        ldc: n,
                        epilogue: Epilogue::None,
                    };
                    // SAFETY: A holds the rows' runs, C rows × n floats.
                    unsafe { job.run(isa, 0..rows, 0..packed.panels()) };
                    for (i, (&got, &w)) in c.iter().zip(&want).enumerate() {
                        let tol = 1e-5 * (1.0 + w.abs());
                        assert!(
                            (f64::from(got) - w).abs() < tol,
                            "{rows} rows, {count} runs, {format:?} {isa:?}, value {i}: {got} vs {w}"
                        );
                    }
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
        let packed = Packed::new(&row, 1, NR, Format::Bf16);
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
        assert_eq!(packed.format(), Format::Bf16);
    }

    /// bf16 pairs of a 3 × 2 matrix [[1, 2], [3, 4], [5, 6]]: pair row 0 holds rows 0 (low half)
    /// and 1 (high half), pair row 1 holds row 2 and a zero; bf16 bits of 1 … 6 are 0x3F80,
    /// 0x4000, 0x4040, 0x4080, 0x40A0, 0x40C0.
    #[test]
    fn bf16_pairs_hold_two_rows_of_a_column_low_half_first() {
        let packed = Packed::new(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], 3, 2, Format::Bf16Pairs);
        let Panels::Bf16Pairs(pairs) = &packed.panels else {
            panic!("bf16 pairs")
        };
        let data = pairs.as_slice();
        assert_eq!(data.len(), 2 * NR);
        assert_eq!(data[..2], [0x4040_3F80, 0x4080_4000]);
        assert_eq!(data[NR..NR + 2], [0x0000_40A0, 0x0000_40C0]);
        assert!(data[2..NR].iter().chain(&data[NR + 2..]).all(|&x| x == 0));
    }

    #[test]
    fn portable_kernel_matches_the_definition() {
        // (2×3)·(3×2): [1 2 3; 4 5 6]·[1 0; 0 1; 1 1] = [4 5; 10 11]; with bias (−5, 0) and
        // ReLU: [0 5; 5 11].
        let a = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        let b = Packed::new(&[1.0, 0.0, 0.0, 1.0, 1.0, 1.0], 3, 2, Format::F32);
        let job = Job {
            a: SendPtr(a.as_ptr().cast_mut()),
            lda: 3,
            runs: Runs::PLAIN,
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
