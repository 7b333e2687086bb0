//! The aarch64 micro-kernel of [`super`]: NEON, on f32 panels and on bf16 panels widened to f32
//! as they are loaded. NEON is part of every aarch64 target, so the kernel is compiled as the
//! rest of the crate is; `TOPOMAP_MAX_ISA=baseline` still chooses the portable loop instead.
//!
//! A tile is [`MR_NEON`] = 12 rows × 8 columns, a quarter of a panel: 24 accumulators of four
//! lanes. Each pair of steps of k loads the quarter's two rows of B (four registers) and, for
//! each row of A, its two elements at once (one 64-bit register); `fmla` by element multiplies a
//! row of B by either of them: 48 `fmla`, 192 multiply-adds, for 16 loads. 24 + 4 + the rows of
//! A in flight fit in the 32 vector registers, which the compiler keeps the sums in.

use std::arch::aarch64::*;
use std::ops::Range;

use super::{bf16_slot, Job, Runs, Tile, NR};

pub(super) const MR_NEON: usize = 12;
/// Columns of one tile: a quarter of a panel.
const QUARTER: usize = 8;
/// Rows of k in one slab: a quarter panel of it touches 256 cache lines (16 KiB) of L1.
const KC_NEON: usize = 256;
/// Rows of A that pass over one quarter panel of a slab: 96 KiB of A at most.
const MC_NEON: usize = 8 * MR_NEON;

/// A row of a quarter panel (8 columns) of packed B, as the kernel loads it.
pub(super) trait QuarterRow: Copy {
    /// The 8 elements at `p` as two vectors of f32.
    ///
    /// # Safety
    /// `p` points to a quarter of a panel row.
    unsafe fn load(p: *const Self) -> [float32x4_t; 2];

    /// The column of C that the four sums from slot `slot` of a panel row belong to, and the
    /// three after it.
    fn column(slot: usize) -> usize {
        slot
    }
}

impl QuarterRow for f32 {
    #[inline(always)]
    unsafe fn load(p: *const f32) -> [float32x4_t; 2] {
        // SAFETY: the caller's contract.
        unsafe { [vld1q_f32(p), vld1q_f32(p.add(4))] }
    }
}

/// bf16 bits, widened to f32 by a shift of 16. The slots are in [`bf16_slot`]'s order (AVX2's),
/// which moves whole groups of four columns: each vector of sums is stored where its group
/// belongs.
impl QuarterRow for u16 {
    #[inline(always)]
    unsafe fn load(p: *const u16) -> [float32x4_t; 2] {
        // SAFETY: the caller's contract.
        unsafe {
            let bits = vld1q_u16(p);
            [
                vreinterpretq_f32_u32(vshll_n_u16::<16>(vget_low_u16(bits))),
                vreinterpretq_f32_u32(vshll_high_n_u16::<16>(bits)),
            ]
        }
    }

    fn column(slot: usize) -> usize {
        bf16_slot(slot)
    }
}

/// [`Job::run`] with the NEON kernel (`packed` is the job's B), blocked for its caches as the
/// AVX2 kernel is: `k` in slabs of [`KC_NEON`], and each quarter of a panel's slab is multiplied
/// by [`MC_NEON`] rows of A, one tile of [`MR_NEON`] after another, before the next quarter is
/// read. Partial sums of a slab wait in C (stored and reloaded exactly, so the result is that of
/// one pass over `k`), and the epilogue is applied after the last slab.
///
/// # Safety
/// As [`Job::run`].
pub(super) unsafe fn run_neon<E: QuarterRow>(
    job: &Job,
    packed: &[E],
    rows: Range<usize>,
    panels: Range<usize>,
) {
    let (k, n) = (job.b.k, job.b.n);
    for k0 in (0..k).step_by(KC_NEON) {
        let kc = KC_NEON.min(k - k0);
        let last = k0 + kc == k;
        for m0 in rows.clone().step_by(MC_NEON) {
            let m1 = (m0 + MC_NEON).min(rows.end);
            for p in panels.clone() {
                let cols = NR.min(n - p * NR);
                let bias = match job.epilogue.bias() {
                    Some(bias) if last => Some(bias[p * NR..].as_ptr()),
                    _ => None,
                };
                for from in (0..NR).step_by(QUARTER) {
                    let groups = [E::column(from), E::column(from + 4)];
                    if groups.iter().all(|&g| g >= cols) {
                        continue;
                    }
                    for r0 in (m0..m1).step_by(MR_NEON) {
                        let t = Tile {
                            k: kc,
                            // SAFETY: row r0 < rows.end is inside A by the contract.
                            a: unsafe { job.a.0.add(r0 * job.lda) }.cast_const(),
                            from: k0,
                            runs: job.runs,
                            lda: job.lda,
                            panel: packed[(p * k + k0) * NR..].as_ptr(),
                            // SAFETY: row r0, column p·NR < n are inside C by the contract.
                            c: unsafe { job.c.0.add(r0 * job.ldc + p * NR) },
                            ldc: job.ldc,
                            rows: MR_NEON.min(m1 - r0),
                            cols,
                            bias,
                            upper: job.epilogue.upper(),
                        };
                        // SAFETY: forwarded.
                        unsafe { tile_neon_rows(&t, from, groups, k0 > 0) };
                    }
                }
            }
        }
    }
}

/// [`tile_neon`] for the tile's number of rows: compiled once per count, so that the sums stay
/// in registers.
#[inline(always)]
unsafe fn tile_neon_rows<E: QuarterRow>(
    t: &Tile<E>,
    from: usize,
    groups: [usize; 2],
    accumulate: bool,
) {
    macro_rules! by_rows {
        ($($r:literal)+) => {
            match t.rows {
                // SAFETY: forwarded.
                $($r => unsafe { tile_neon::<$r, E>(t, from, groups, accumulate) },)+
                rows => unreachable!("a tile of {rows} rows"),
            }
        };
    }
    by_rows!(12 11 10 9 8 7 6 5 4 3 2 1)
}

/// `R ≤ 12` rows × the 8 columns from slot `from` of the panel: 2R accumulators, starting from
/// zero, or with `accumulate` from what C holds. The sums of slots `from ..` and `from + 4 ..`
/// are columns `groups[0] ..` and `groups[1] ..` of C, four each, of which those below the
/// tile's `cols` are loaded and stored.
///
/// # Safety
/// The tile's R rows × k floats of A (where its runs put them) and k rows of the panel are
/// readable, its rows × cols of C (and its bias) valid.
#[inline(always)]
unsafe fn tile_neon<const R: usize, E: QuarterRow>(
    t: &Tile<E>,
    from: usize,
    groups: [usize; 2],
    accumulate: bool,
) {
    // SAFETY (whole body): the caller's contract.
    unsafe {
        let mut acc = start::<R, E>(t, groups, accumulate);
        let b = t.panel.add(from);
        // Plain rows, all but the stem's, make one call for their whole k.
        if t.runs == Runs::PLAIN {
            acc = steps_neon(acc, t.a.add(t.from), t.lda, t.k, b);
        } else {
            let mut b = b;
            for (offset, k) in t.runs.pieces(t.from, t.k) {
                acc = steps_neon(acc, t.a.add(offset), t.lda, k, b);
                b = b.add(k * NR);
            }
        }
        finish(t, groups, acc);
    }
}

/// The columns of each of a tile's two groups of four (from `groups`) that are below its `cols`.
fn lanes<E>(t: &Tile<E>, groups: [usize; 2]) -> [usize; 2] {
    groups.map(|g| t.cols.saturating_sub(g).min(4))
}

/// A tile's `R ≤ 12` rows × two groups of four sums, as they start: zero, or with `accumulate`
/// what C holds in the groups' columns (`groups`).
///
/// # Safety
/// The tile's rows × cols of C are readable.
#[inline(always)]
unsafe fn start<const R: usize, E>(
    t: &Tile<E>,
    groups: [usize; 2],
    accumulate: bool,
) -> [[float32x4_t; 2]; R] {
    let lanes = lanes(t, groups);
    // SAFETY: the caller's contract; `load_lanes` touches only the columns below cols.
    unsafe {
        let zero = vdupq_n_f32(0.0);
        match accumulate {
            false => [[zero; 2]; R],
            true => std::array::from_fn(|r| {
                let c = t.c.add(r * t.ldc);
                [
                    load_lanes(c.add(groups[0]), lanes[0]),
                    load_lanes(c.add(groups[1]), lanes[1]),
                ]
            }),
        }
    }
}

/// Stores a tile's sums (`acc`, as [`start`] laid them out) in C, the epilogue applied.
///
/// # Safety
/// The tile's rows × cols of C (and its bias) are valid.
#[inline(always)]
unsafe fn finish<const R: usize, E>(t: &Tile<E>, groups: [usize; 2], acc: [[float32x4_t; 2]; R]) {
    let lanes = lanes(t, groups);
    // SAFETY: the caller's contract; `load_lanes` and `store_lanes` touch only the columns below
    // cols.
    unsafe {
        let bias = t.bias.map(|bias| {
            [
                load_lanes(bias.add(groups[0]), lanes[0]),
                load_lanes(bias.add(groups[1]), lanes[1]),
            ]
        });
        // `fmaxnm`, as `f32::max`: a NaN sum gives 0, as on x86; the upper clamp then sees a
        // number.
        let (zero, upper) = (vdupq_n_f32(0.0), vdupq_n_f32(t.upper));
        for (r, [mut lo, mut hi]) in acc.into_iter().enumerate() {
            if let Some([b0, b1]) = bias {
                lo = vminq_f32(vmaxnmq_f32(vaddq_f32(lo, b0), zero), upper);
                hi = vminq_f32(vmaxnmq_f32(vaddq_f32(hi, b1), zero), upper);
            }
            let c = t.c.add(r * t.ldc);
            store_lanes(c.add(groups[0]), lanes[0], lo);
            store_lanes(c.add(groups[1]), lanes[1], hi);
        }
    }
}

/// `acc` plus `k` steps of k, for `R ≤ 12` rows × 8 columns: row `r` of A at `a + r·lda`, the
/// quarter panel's rows from `b`. Steps go in pairs, each row's two elements of A in one 64-bit
/// load and each taken by `fmla` by element; an odd last step takes one element. (The sums go in
/// and out by value: through a reference the compiler kept them in memory as well, and stored
/// every one after each `fmla`.)
///
/// # Safety
/// The R rows × k floats of A and k rows of the quarter panel are readable.
#[inline(always)]
unsafe fn steps_neon<const R: usize, E: QuarterRow>(
    mut acc: [[float32x4_t; 2]; R],
    mut a: *const f32,
    lda: usize,
    k: usize,
    mut b: *const E,
) -> [[float32x4_t; 2]; R] {
    // SAFETY: the caller's contract.
    unsafe {
        for _ in 0..k / 2 {
            let [b00, b01] = E::load(b);
            let [b10, b11] = E::load(b.add(NR));
            for (r, acc) in acc.iter_mut().enumerate() {
                let x = vld1_f32(a.add(r * lda));
                acc[0] = vfmaq_lane_f32::<0>(acc[0], b00, x);
                acc[1] = vfmaq_lane_f32::<0>(acc[1], b01, x);
                acc[0] = vfmaq_lane_f32::<1>(acc[0], b10, x);
                acc[1] = vfmaq_lane_f32::<1>(acc[1], b11, x);
            }
            a = a.add(2);
            b = b.add(2 * NR);
        }
        if k % 2 == 1 {
            let [b0, b1] = E::load(b);
            for (r, acc) in acc.iter_mut().enumerate() {
                let x = *a.add(r * lda);
                acc[0] = vfmaq_n_f32(acc[0], b0, x);
                acc[1] = vfmaq_n_f32(acc[1], b1, x);
            }
        }
    }
    acc
}

/// Pairs of k in one slab of the BF16 kernel: a quarter panel of it touches 256 cache lines
/// (16 KiB) of L1, as a slab of f32 panels does.
const KP_NEON_BF16: usize = 256;

/// [`Job::run`] with the BF16 kernel on bf16 pairs (`packed` is the job's B), blocked as
/// [`run_neon`] is, by pairs of k: for each slab of [`KP_NEON_BF16`] pairs and band of
/// [`MC_NEON`] rows, the band's slab of A is rounded to bf16 pairs once (as the panels were,
/// to nearest even), and each quarter of each panel's slab is multiplied by it, one tile of
/// [`MR_NEON`] rows after another.
///
/// # Safety
/// As [`Job::run`]; the CPU has BF16.
#[target_feature(enable = "bf16")]
pub(super) unsafe fn run_neon_bf16(
    job: &Job,
    packed: &[u32],
    rows: Range<usize>,
    panels: Range<usize>,
) {
    assert_eq!(
        job.runs,
        Runs::PLAIN,
        "the BF16 kernel reads plain rows of A"
    );
    let (k, n) = (job.b.k, job.b.n);
    let pairs = k.div_ceil(2);
    // Row `r` of a band's slab of A, `stride` pairs.
    let stride = KP_NEON_BF16.min(pairs);
    let mut a16 = vec![0u32; MC_NEON.min(rows.len()) * stride];
    for q0 in (0..pairs).step_by(KP_NEON_BF16) {
        let qc = KP_NEON_BF16.min(pairs - q0);
        let last = q0 + qc == pairs;
        for m0 in rows.clone().step_by(MC_NEON) {
            let m1 = (m0 + MC_NEON).min(rows.end);
            for (r, row16) in (m0..m1).zip(a16.chunks_exact_mut(stride)) {
                // SAFETY: row r < rows.end and its floats 2·q0 .. k are inside A by the
                // contract.
                let row = unsafe { job.a.0.add(r * job.lda + 2 * q0) };
                // SAFETY: as above, for the slab's floats (the last pair of an odd k has one).
                unsafe { round_pairs(row, (2 * qc).min(k - 2 * q0), &mut row16[..qc]) };
            }
            for p in panels.clone() {
                let cols = NR.min(n - p * NR);
                let bias = match job.epilogue.bias() {
                    Some(bias) if last => Some(bias[p * NR..].as_ptr()),
                    _ => None,
                };
                for from in (0..cols).step_by(QUARTER) {
                    for r0 in (m0..m1).step_by(MR_NEON) {
                        let t = Tile {
                            k: qc,
                            a: std::ptr::null(),
                            from: 0,
                            runs: Runs::PLAIN,
                            lda: stride,
                            panel: packed[(p * pairs + q0) * NR..].as_ptr(),
                            // SAFETY: row r0, column p·NR < n are inside C by the contract.
                            c: unsafe { job.c.0.add(r0 * job.ldc + p * NR) },
                            ldc: job.ldc,
                            rows: MR_NEON.min(m1 - r0),
                            cols,
                            bias,
                            upper: job.epilogue.upper(),
                        };
                        let a = a16[(r0 - m0) * stride..].as_ptr();
                        // SAFETY: a16 holds the tile's rows × qc pairs at stride `stride`; the
                        // rest is forwarded; the CPU has BF16.
                        unsafe { tile_neon_bf16_rows(&t, a, from, q0 > 0) };
                    }
                }
            }
        }
    }
}

/// The `floats` floats at `src` rounded to bf16 as [`super::bf16_bits`] rounds them (to nearest
/// even, a NaN kept quiet), consecutive ones paired into the u32s of `dst` (the first in the low
/// half), a zero padding an odd count.
///
/// # Safety
/// The `floats` floats at `src` are readable; `dst` holds `floats / 2` pairs, rounded up.
#[inline(always)]
unsafe fn round_pairs(src: *const f32, floats: usize, dst: &mut [u32]) {
    assert_eq!(dst.len(), floats.div_ceil(2), "pairs of A");
    let eights = floats / 8;
    // SAFETY: the caller's contract; the vectors take 8 of the floats, 4 of the pairs, at a time.
    unsafe {
        for i in 0..eights {
            let bits = src.add(8 * i).cast::<u32>();
            let halves = vcombine_u16(bf16_of(vld1q_u32(bits)), bf16_of(vld1q_u32(bits.add(4))));
            vst1q_u16(dst.as_mut_ptr().add(4 * i).cast(), halves);
        }
        for (q, pair) in dst.iter_mut().enumerate().skip(4 * eights) {
            let low = super::bf16_bits(*src.add(2 * q));
            let high = match 2 * q + 1 < floats {
                true => super::bf16_bits(*src.add(2 * q + 1)),
                false => 0,
            };
            *pair = u32::from(low) | u32::from(high) << 16;
        }
    }
}

/// Four f32 (as bits) rounded to bf16 as [`super::bf16_bits`] does: `(x + 0x7FFF + the bit that
/// will be last) >> 16`, to nearest with ties to even (a carry reaches the exponent, or
/// infinity), but a NaN keeps its upper bits and is made quiet.
#[inline(always)]
fn bf16_of(x: uint32x4_t) -> uint16x4_t {
    // SAFETY: NEON, part of every aarch64 CPU; no memory is touched.
    unsafe {
        let nan = vcgtq_u32(
            vandq_u32(x, vdupq_n_u32(0x7FFF_FFFF)),
            vdupq_n_u32(0x7F80_0000),
        );
        let last = vandq_u32(vshrq_n_u32::<16>(x), vdupq_n_u32(1));
        let rounded = vaddq_u32(x, vaddq_u32(vdupq_n_u32(0x7FFF), last));
        let quiet = vorrq_u32(x, vdupq_n_u32(0x0040_0000));
        vshrn_n_u32::<16>(vbslq_u32(nan, quiet, rounded))
    }
}

/// [`tile_neon_bf16`] for the tile's number of rows.
///
/// # Safety
/// As [`tile_neon_bf16`].
#[inline(always)]
unsafe fn tile_neon_bf16_rows(t: &Tile<u32>, a: *const u32, from: usize, accumulate: bool) {
    macro_rules! by_rows {
        ($($r:literal)+) => {
            match t.rows {
                // SAFETY: forwarded.
                $($r => unsafe { tile_neon_bf16::<$r>(t, a, from, accumulate) },)+
                rows => unreachable!("a tile of {rows} rows"),
            }
        };
    }
    by_rows!(12 11 10 9 8 7 6 5 4 3 2 1)
}

/// `R ≤ 12` rows × the 8 columns from `from` of the panel, from `t.k` pairs of k: row `r` of A's
/// bf16 pairs at `a + r·t.lda`; the sums start from zero, or with `accumulate` from what C holds.
///
/// # Safety
/// The CPU has BF16; R rows × t.k pairs at `a` and t.k pair rows of the panel are readable, the
/// tile's rows × cols of C (and its bias) valid.
#[inline(always)]
unsafe fn tile_neon_bf16<const R: usize>(
    t: &Tile<u32>,
    a: *const u32,
    from: usize,
    accumulate: bool,
) {
    // Bf16 pairs are stored in column order.
    let groups = [from, from + 4];
    // SAFETY: the caller's contract.
    unsafe {
        let acc = start::<R, u32>(t, groups, accumulate);
        let acc = steps_neon_bf16(acc, a, t.lda, t.k, t.panel.add(from));
        finish(t, groups, acc);
    }
}

/// `acc` plus `pairs` pairs of steps of k, for `R ≤ 12` rows × 8 columns: row `r`'s bf16 pairs
/// of A at `a + r·lda`, the quarter panel's pair rows from `b`. As [`steps_neon`] does with
/// floats, each row's next two pairs come in one 64-bit load, and `bfdot` by element adds the
/// products of either pair with a row of pairs of B (four columns) to four sums: 48 `bfdot`,
/// 384 multiply-adds, for 16 loads; an odd last pair takes one.
///
/// # Safety
/// The CPU has BF16; the R rows × `pairs` pairs of A and `pairs` pair rows of the quarter panel
/// are readable.
#[inline(always)]
unsafe fn steps_neon_bf16<const R: usize>(
    mut acc: [[float32x4_t; 2]; R],
    mut a: *const u32,
    lda: usize,
    pairs: usize,
    mut b: *const u32,
) -> [[float32x4_t; 2]; R] {
    // SAFETY: the caller's contract.
    unsafe {
        if let Ok(full) = <&mut [_; 12]>::try_from(&mut acc[..]) {
            steps_12_bf16(full, a, lda, pairs, b);
            return acc;
        }
        for _ in 0..pairs / 2 {
            let (b00, b01) = (vld1q_u32(b), vld1q_u32(b.add(4)));
            let (b10, b11) = (vld1q_u32(b.add(NR)), vld1q_u32(b.add(NR + 4)));
            for (r, acc) in acc.iter_mut().enumerate() {
                let x = vld1_u32(a.add(r * lda));
                acc[0] = bfdot::<0>(acc[0], b00, x);
                acc[1] = bfdot::<0>(acc[1], b01, x);
                acc[0] = bfdot::<1>(acc[0], b10, x);
                acc[1] = bfdot::<1>(acc[1], b11, x);
            }
            a = a.add(2);
            b = b.add(2 * NR);
        }
        if pairs % 2 == 1 {
            let (b0, b1) = (vld1q_u32(b), vld1q_u32(b.add(4)));
            for (r, acc) in acc.iter_mut().enumerate() {
                let x = vld1_dup_u32(a.add(r * lda));
                acc[0] = bfdot::<0>(acc[0], b0, x);
                acc[1] = bfdot::<0>(acc[1], b1, x);
            }
        }
    }
    acc
}

/// The four `bfdot` of a row of a 12-row tile in [`steps_12_bf16`], its next two pairs of A in
/// `v$x`: the row's sums are `v$lo` (columns 0–3) and `v$hi` (4–7), the quarter panel's two pair
/// rows v24, v25 and v26, v27.
#[rustfmt::skip] // an instruction a line
macro_rules! bfdots_12 {
    ($lo:literal, $hi:literal, $x:literal) => {
        concat!(
            "bfdot v", $lo, ".4s, v24.8h, v", $x, ".2h[0]\n",
            "bfdot v", $hi, ".4s, v25.8h, v", $x, ".2h[0]\n",
            "bfdot v", $lo, ".4s, v26.8h, v", $x, ".2h[1]\n",
            "bfdot v", $hi, ".4s, v27.8h, v", $x, ".2h[1]\n",
        )
    };
}

/// The load and the two `bfdot` of row `$p` of a 12-row tile's odd last pair (into lane 0 of
/// v28), its sums `v$lo` and `v$hi`, the pair row of B in v24 and v25.
#[rustfmt::skip] // an instruction a line
macro_rules! bfdots_12_last {
    ($lo:literal, $hi:literal, $p:literal) => {
        concat!(
            "ldr s28, [{p", $p, "}]\n",
            "bfdot v", $lo, ".4s, v24.8h, v28.2h[0]\n",
            "bfdot v", $hi, ".4s, v25.8h, v28.2h[0]\n",
        )
    };
}

/// [`steps_neon_bf16`] for a full tile of 12 rows, as assembly: left to the compiler, the loop
/// over the 12 rows of `bfdot` (opaque to it) was not unrolled, and the 24 sums lived on the
/// stack, loaded and stored around every instruction. Here they stay in v0–v23, the quarter
/// panel's two pair rows come in v24–v27, and the rows of A in v28–v31, each row's load four rows
/// ahead of its `bfdot`: per two pairs, 2 `ldp` of B, 12 loads of A, 48 `bfdot`.
///
/// # Safety
/// The CPU has BF16; the 12 rows × `pairs` pairs at `a` (row stride `lda`) and `pairs` pair rows
/// of the quarter panel at `b` are readable.
#[inline(always)]
unsafe fn steps_12_bf16(
    acc: &mut [[float32x4_t; 2]; 12],
    a: *const u32,
    lda: usize,
    pairs: usize,
    b: *const u32,
) {
    // SAFETY: the caller's contract; the assembly reads only the memory it is given and writes
    // only its register operands.
    unsafe {
        let row = |r: usize| a.add(r * lda);
        std::arch::asm!(
            "cbz {n}, 3f",
            "2:",
            "ldp q24, q25, [{b}]",
            "ldp q26, q27, [{b}, #128]",
            "add {b}, {b}, #256",
            "ldr d28, [{p0}], #8",
            "ldr d29, [{p1}], #8",
            "ldr d30, [{p2}], #8",
            "ldr d31, [{p3}], #8",
            bfdots_12!("0", "1", "28"),
            "ldr d28, [{p4}], #8",
            bfdots_12!("2", "3", "29"),
            "ldr d29, [{p5}], #8",
            bfdots_12!("4", "5", "30"),
            "ldr d30, [{p6}], #8",
            bfdots_12!("6", "7", "31"),
            "ldr d31, [{p7}], #8",
            bfdots_12!("8", "9", "28"),
            "ldr d28, [{p8}], #8",
            bfdots_12!("10", "11", "29"),
            "ldr d29, [{p9}], #8",
            bfdots_12!("12", "13", "30"),
            "ldr d30, [{p10}], #8",
            bfdots_12!("14", "15", "31"),
            "ldr d31, [{p11}], #8",
            bfdots_12!("16", "17", "28"),
            bfdots_12!("18", "19", "29"),
            bfdots_12!("20", "21", "30"),
            bfdots_12!("22", "23", "31"),
            "subs {n}, {n}, #1",
            "b.ne 2b",
            "3:",
            "tbz {odd:w}, #0, 4f",
            "ldp q24, q25, [{b}]",
            bfdots_12_last!("0", "1", "0"),
            bfdots_12_last!("2", "3", "1"),
            bfdots_12_last!("4", "5", "2"),
            bfdots_12_last!("6", "7", "3"),
            bfdots_12_last!("8", "9", "4"),
            bfdots_12_last!("10", "11", "5"),
            bfdots_12_last!("12", "13", "6"),
            bfdots_12_last!("14", "15", "7"),
            bfdots_12_last!("16", "17", "8"),
            bfdots_12_last!("18", "19", "9"),
            bfdots_12_last!("20", "21", "10"),
            bfdots_12_last!("22", "23", "11"),
            "4:",
            n = inout(reg) pairs / 2 => _,
            odd = in(reg) pairs % 2,
            b = inout(reg) b => _,
            p0 = inout(reg) row(0) => _,
            p1 = inout(reg) row(1) => _,
            p2 = inout(reg) row(2) => _,
            p3 = inout(reg) row(3) => _,
            p4 = inout(reg) row(4) => _,
            p5 = inout(reg) row(5) => _,
            p6 = inout(reg) row(6) => _,
            p7 = inout(reg) row(7) => _,
            p8 = inout(reg) row(8) => _,
            p9 = inout(reg) row(9) => _,
            p10 = inout(reg) row(10) => _,
            p11 = inout(reg) row(11) => _,
            inout("v0") acc[0][0],
            inout("v1") acc[0][1],
            inout("v2") acc[1][0],
            inout("v3") acc[1][1],
            inout("v4") acc[2][0],
            inout("v5") acc[2][1],
            inout("v6") acc[3][0],
            inout("v7") acc[3][1],
            inout("v8") acc[4][0],
            inout("v9") acc[4][1],
            inout("v10") acc[5][0],
            inout("v11") acc[5][1],
            inout("v12") acc[6][0],
            inout("v13") acc[6][1],
            inout("v14") acc[7][0],
            inout("v15") acc[7][1],
            inout("v16") acc[8][0],
            inout("v17") acc[8][1],
            inout("v18") acc[9][0],
            inout("v19") acc[9][1],
            inout("v20") acc[10][0],
            inout("v21") acc[10][1],
            inout("v22") acc[11][0],
            inout("v23") acc[11][1],
            out("v24") _,
            out("v25") _,
            out("v26") _,
            out("v27") _,
            out("v28") _,
            out("v29") _,
            out("v30") _,
            out("v31") _,
            options(nostack, readonly),
        );
    }
}

/// `bfdot` by element: to each lane `i` of `acc`, the products of the bf16 pair `i` of `b` with
/// pair `LANE` of `a` (the Arm ARM's `BFDotAdd`; `super::bfdot` is its definition). Written as
/// assembly: the standard library's BF16 intrinsics are not stable.
///
/// # Safety
/// The CPU has BF16.
#[inline(always)]
unsafe fn bfdot<const LANE: u32>(acc: float32x4_t, b: uint32x4_t, a: uint32x2_t) -> float32x4_t {
    let mut acc = acc;
    // SAFETY: the caller's contract; the instruction reads and writes only its registers.
    unsafe {
        std::arch::asm!(
            "bfdot {acc:v}.4s, {b:v}.8h, {a:v}.2h[{lane}]",
            acc = inout(vreg) acc,
            b = in(vreg) b,
            a = in(vreg) a,
            lane = const LANE,
            options(pure, nomem, nostack, preserves_flags),
        );
    }
    acc
}

/// The first `lanes` (≤ 4) floats at `p`, zero after them.
///
/// # Safety
/// The `lanes` floats at `p` are readable.
#[inline(always)]
unsafe fn load_lanes(p: *const f32, lanes: usize) -> float32x4_t {
    // SAFETY: the caller's contract.
    unsafe {
        match lanes {
            4 => vld1q_f32(p),
            _ => {
                let mut x = [0f32; 4];
                std::ptr::copy_nonoverlapping(p, x.as_mut_ptr(), lanes);
                vld1q_f32(x.as_ptr())
            }
        }
    }
}

/// Stores the first `lanes` (≤ 4) lanes of `x` to the floats at `p`.
///
/// # Safety
/// The `lanes` floats at `p` are writable.
#[inline(always)]
unsafe fn store_lanes(p: *mut f32, lanes: usize, x: float32x4_t) {
    // SAFETY: the caller's contract.
    unsafe {
        match lanes {
            4 => vst1q_f32(p, x),
            0 => {}
            _ => {
                let mut lanes_of = [0f32; 4];
                vst1q_f32(lanes_of.as_mut_ptr(), x);
                std::ptr::copy_nonoverlapping(lanes_of.as_ptr(), p, lanes);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::bfdot::bfdot;
    use super::super::{bf16_bits, gemm, Epilogue, Format, Isa, Packed};
    use super::*;
    use crate::fast::SendPtr;
    use proptest::prelude::*;
    use proptest::test_runner::{Config, TestRunner};

    /// Whether this CPU has BF16; if not, `test` says that it is skipped.
    fn has_bf16(test: &str) -> bool {
        let has = std::arch::is_aarch64_feature_detected!("bf16");
        if !has {
            eprintln!("{test}: skipped, this CPU has no BF16 (FEAT_BF16)");
        }
        has
    }

    /// Values in [−scale, scale) from `seed`, few of them bf16 (13 random bits of significand
    /// and more).
    fn values(len: usize, seed: u64, scale: f32) -> Vec<f32> {
        (0..len as u64)
            .map(|i| {
                let x = (i + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ seed;
                let x = x.wrapping_mul(0xBF58_476D_1CE4_E5B9);
                ((x >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0) * scale
            })
            .collect()
    }

    /// C by `bfdot`'s definition: each sum from zero, adding the pairs of k in order, then the
    /// epilogue in f32, as the kernel applies it.
    #[allow(clippy::too_many_arguments)]
    fn definition(
        rows: usize,
        a: &[f32],
        lda: usize,
        b: &[f32],
        k: usize,
        n: usize,
        epilogue: Epilogue,
    ) -> Vec<f32> {
        let bits = |x: Option<&f32>| u32::from(x.map_or(0, |&x| bf16_bits(x)));
        let pair = |lo: Option<&f32>, hi: Option<&f32>| bits(lo) | bits(hi) << 16;
        let mut c = vec![0f32; rows * n];
        for r in 0..rows {
            let row = &a[r * lda..][..k];
            for j in 0..n {
                let column = |i: usize| (i < k).then(|| &b[i * n + j]);
                let sum = (0..k.div_ceil(2)).fold(0f32, |sum, q| {
                    let x = pair(row.get(2 * q), row.get(2 * q + 1));
                    bfdot(sum, x, pair(column(2 * q), column(2 * q + 1)))
                });
                c[r * n + j] = match epilogue.bias() {
                    Some(bias) => (sum + bias[j]).max(0.0).min(epilogue.upper()),
                    None => sum,
                };
            }
        }
        c
    }

    /// Runs the BF16 kernel (or `gemm` on `threads` threads, which chooses it) on `rows × k` of
    /// A (row stride `k + pad_a`) and B (`k × n`) into C (row stride `n + pad_c`, after two
    /// floats), and holds each element of C to [`definition`]'s bits (a zero's sign aside: the
    /// clamp at 0 may give either) and the rest of C to its 99s.
    #[allow(clippy::too_many_arguments)]
    fn check(
        (rows, k, n): (usize, usize, usize),
        (pad_a, pad_c): (usize, usize),
        relu: usize,
        threads: Option<usize>,
        seed: u64,
    ) {
        let (lda, ldc, offset) = (k + pad_a, n + pad_c, 2);
        let a = values(rows * lda, seed, 10.0);
        let b = values(k * n, seed ^ 1, 1.25);
        let bias = values(n, seed ^ 2, 8.0);
        let epilogue = match relu {
            0 => Epilogue::None,
            1 => Epilogue::BiasRelu(&bias),
            _ => Epilogue::BiasRelu6(&bias),
        };
        let packed = Packed::new(&b, k, n, Format::Bf16Pairs);
        let mut c = vec![99f32; offset + rows * ldc];
        match threads {
            Some(threads) => gemm(
                rows,
                &a,
                lda,
                &packed,
                &mut c[offset..],
                ldc,
                epilogue,
                threads,
            ),
            None => {
                let job = Job {
                    a: SendPtr(a.as_ptr().cast_mut()),
                    lda,
                    runs: Runs::PLAIN,
                    b: &packed,
                    c: SendPtr(c[offset..].as_mut_ptr()),
                    ldc,
                    epilogue,
                };
                // SAFETY: A and C hold rows × lda and rows × ldc floats; the CPU has BF16.
                unsafe { job.run(Isa::NeonBf16, 0..rows, 0..n.div_ceil(NR)) };
            }
        }
        let want = definition(rows, &a, lda, &b, k, n, epilogue);
        let shape = format!("{rows}x{k}x{n} lda={lda} ldc={ldc} {epilogue:?} threads={threads:?}");
        assert!(
            c[..offset].iter().all(|&x| x == 99.0),
            "{shape}: wrote before C"
        );
        for r in 0..rows {
            for j in 0..ldc {
                let got = c[offset + r * ldc + j];
                if j >= n {
                    assert_eq!(got, 99.0, "{shape}: wrote past n at ({r},{j})");
                    continue;
                }
                let w = want[r * n + j];
                assert!(
                    got.to_bits() == w.to_bits() || (got == 0.0 && w == 0.0),
                    "{shape} ({r},{j}): {got:e} ({:#010x}) vs {w:e} ({:#010x})",
                    got.to_bits(),
                    w.to_bits()
                );
            }
        }
    }

    /// Every tile height (1 ..= 12, and 13: a full tile and one row), numbers of pairs of k odd
    /// and even with k odd and even (1 to 16), 3, 20 and 40 columns (a short quarter, a quarter
    /// and a half, a panel and a quarter), each epilogue; then products of two bands of rows, three
    /// slabs of pairs, or both; all to `bfdot`'s bits.
    #[test]
    fn every_tile_shape_gives_bfdots_bits() {
        if !has_bf16("every_tile_shape_gives_bfdots_bits") {
            return;
        }
        for rows in 1..=13 {
            for k in [1, 2, 3, 4, 9, 16] {
                for n in [3, 20, 40] {
                    for relu in 0..3 {
                        check((rows, k, n), (1, 3), relu, None, (rows * k * n) as u64);
                    }
                }
            }
        }
        for shape in [(110, 600, 50), (20, 1030, 33), (97, 1030, 70)] {
            check(shape, (3, 5), 2, None, 7);
        }
        check((110, 600, 50), (0, 0), 1, Some(2), 8);
    }

    /// The BF16 kernel gives `bfdot`'s bits on random shapes (up to 40 rows, up to 640 of k, two
    /// slabs of pairs, and 80 columns), strides and epilogues, alone or as `gemm` cuts it for two
    /// threads.
    #[test]
    fn bf16_kernel_gives_bfdots_bits_on_random_shapes() {
        if !has_bf16("bf16_kernel_gives_bfdots_bits_on_random_shapes") {
            return;
        }
        let shapes = (1usize..=40, 1usize..=640, 1usize..=80);
        let cases = (
            shapes,
            (0usize..4, 0usize..4),
            0usize..3,
            any::<bool>(),
            any::<u64>(),
        );
        let config = Config {
            cases: 48,
            // No file to keep failing cases in: the failure and its input are in the output.
            failure_persistence: None,
            ..Config::default()
        };
        TestRunner::new(config)
            .run(&cases, |(shape, pads, relu, threads, seed)| {
                check(shape, pads, relu, threads.then_some(2), seed);
                Ok(())
            })
            .unwrap();
    }

    /// A's floats rounded to pairs by NEON, as the panels are rounded one by one: ties to even
    /// both ways (1 + 2^-8 down to 1, 1 + 3·2^-8 up to 1 + 2^-6), past halfway up, the largest
    /// float up to infinity, NaNs kept quiet, zeros, subnormals and infinities, on every count of
    /// floats up to 19 (the vectors' 8 and the pairs' tails).
    #[test]
    fn rounding_a_to_pairs_is_the_panels_rounding() {
        let special = [
            1.0 + 2f32.powi(-8),
            1.0 + 3.0 * 2f32.powi(-8),
            1.0 + 2f32.powi(-8) + 2f32.powi(-20),
            f32::MAX,
            -f32::MAX,
            f32::NAN,
            f32::from_bits(0xFF80_0001),
            0.0,
            -0.0,
            f32::from_bits(1),
            f32::INFINITY,
            f32::NEG_INFINITY,
            -1.0 - 2f32.powi(-8),
            core::f32::consts::PI,
        ];
        let floats: Vec<f32> = special.iter().copied().chain(values(5, 3, 100.0)).collect();
        for count in 0..=floats.len() {
            let mut pairs = vec![0u32; count.div_ceil(2)];
            // SAFETY: `floats` holds `count` floats, `pairs` their pairs.
            unsafe { round_pairs(floats.as_ptr(), count, &mut pairs) };
            for (i, &x) in floats[..count].iter().enumerate() {
                let got = (pairs[i / 2] >> (16 * (i % 2))) as u16;
                assert_eq!(got, bf16_bits(x), "{count} floats, float {i} ({x:e})");
            }
            if count % 2 == 1 {
                assert_eq!(pairs[count / 2] >> 16, 0, "{count} floats: the padding");
            }
        }
    }

    /// bf16 pairs run on the BF16 kernel exactly where the CPU has BF16 (and the cap allows the
    /// NEON kernels), and only then are bf16 weights packed as pairs.
    #[test]
    fn bf16_pairs_run_on_bfdot_where_the_cpu_has_it() {
        let bf16 = crate::cpu::neon_bf16();
        eprintln!("BF16 (FEAT_BF16): {bf16}");
        let (isa, format) = (
            Isa::detect(Format::Bf16Pairs),
            Format::for_cpu(crate::Precision::Bf16),
        );
        assert_eq!(isa == Isa::NeonBf16, bf16, "{isa:?}");
        assert_eq!(format == Format::Bf16Pairs, bf16, "{format:?}");
    }
}
