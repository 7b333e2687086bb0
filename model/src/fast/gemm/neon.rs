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
    let lanes = groups.map(|g| t.cols.saturating_sub(g).min(4));
    // SAFETY (whole body): the caller's contract; `load_lanes` and `store_lanes` touch only the
    // columns below cols.
    unsafe {
        let zero = vdupq_n_f32(0.0);
        let mut acc = [[zero; 2]; R];
        if accumulate {
            acc = std::array::from_fn(|r| {
                let c = t.c.add(r * t.ldc);
                [
                    load_lanes(c.add(groups[0]), lanes[0]),
                    load_lanes(c.add(groups[1]), lanes[1]),
                ]
            });
        }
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
        let bias = t.bias.map(|bias| {
            [
                load_lanes(bias.add(groups[0]), lanes[0]),
                load_lanes(bias.add(groups[1]), lanes[1]),
            ]
        });
        // `fmaxnm`, as `f32::max`: a NaN sum gives 0, as on x86; the upper clamp then sees a
        // number.
        let upper = vdupq_n_f32(t.upper);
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
