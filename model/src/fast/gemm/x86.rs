//! The x86-64 micro-kernels of [`super`]: AVX-512 (f32, and bf16 widened to f32), AVX512_BF16
//! (bf16 pairs), AVX2 + FMA (f32, and bf16 widened to f32). Each is compiled for its features and
//! chosen at run time by `Isa::detect`; the ones this CPU lacks are tested on an emulated CPU
//! (`model/emulation/`).

use std::arch::x86_64::*;
use std::ops::Range;

use super::{Job, Runs, Tile, NR};

/// `kernel::<R, …>(args)` for `rows`, one of the row counts listed (`ROWS_AVX512`,
/// `ROWS_AVX2`): the kernels are compiled once per row count, so that their accumulators stay in
/// registers.
macro_rules! by_rows {
    ($rows:expr, ROWS_AVX512, $kernel:ident::<_ $(, $extra:ty)*> $args:tt) => {
        by_rows!(@ $rows, [12, 11, 10, 9, 8, 7, 6, 5, 4, 3, 2, 1], $kernel, [$($extra),*], $args)
    };
    ($rows:expr, ROWS_AVX2, $kernel:ident::<_ $(, $extra:ty)*> $args:tt) => {
        by_rows!(@ $rows, [6, 5, 4, 3, 2, 1], $kernel, [$($extra),*], $args)
    };
    (@ $rows:expr, [$r:literal $(, $rest:literal)*], $kernel:ident, $extra:tt, $args:tt) => {
        if $rows == $r {
            by_rows!(@call $kernel, $r, $extra, $args)
        } else {
            by_rows!(@ $rows, [$($rest),*], $kernel, $extra, $args)
        }
    };
    (@ $rows:expr, [], $kernel:ident, $extra:tt, $args:tt) => {
        unreachable!("a tile of {} rows", $rows)
    };
    (@call $kernel:ident, $r:literal, [$($extra:ty),*], ($($arg:expr),*)) => {
        $kernel::<$r $(, $extra)*>($($arg),*)
    };
}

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
        job.blocks(packed, rows, panels, MR_AVX512, |t| {
            by_rows!(t.rows, ROWS_AVX512, tile_avx512::<_, f32>(&t))
        })
    }
}

/// Pairs of k of A that the AVX512_BF16 kernel converts to bf16 at a time, for a block of
/// [`MR_AVX512`] rows: 48 KiB on the stack, enough for every product of GoogLeNet in one
/// slab (k ≤ 1,728).
const KP_AVX512_BF16: usize = 1024;

/// [`Job::run`] with the AVX512_BF16 kernel on bf16 pairs (`packed` is the job's B). For each
/// block of [`MR_AVX512`] rows, a slab of up to [`KP_AVX512_BF16`] pairs of A is rounded to
/// bf16 pairs on the stack once, and every panel of a group that fits in L2 is multiplied by
/// it; partial sums of a slab wait in C, as in the AVX2 kernel.
#[target_feature(enable = "avx512f,avx512bf16")]
pub(super) unsafe fn run_avx512_bf16(
    job: &Job,
    packed: &[u32],
    rows: Range<usize>,
    panels: Range<usize>,
) {
    assert_eq!(
        job.runs,
        Runs::PLAIN,
        "the AVX512_BF16 kernel reads plain rows of A"
    );
    let (k, n) = (job.b.k, job.b.n);
    let pairs = k.div_ceil(2);
    let group = (super::L2_BUDGET / (pairs * NR * 4).max(1)).max(1);
    let mut a16 = [0u32; MR_AVX512 * KP_AVX512_BF16];
    for first in panels.clone().step_by(group) {
        let group = first..(first + group).min(panels.end);
        for r0 in rows.clone().step_by(MR_AVX512) {
            let rows_here = MR_AVX512.min(rows.end - r0);
            for q0 in (0..pairs).step_by(KP_AVX512_BF16) {
                let qc = KP_AVX512_BF16.min(pairs - q0);
                let last = q0 + qc == pairs;
                for r in 0..rows_here {
                    // SAFETY: row r0 + r < rows.end and columns 2·q0 .. k are inside A by
                    // the contract.
                    let row = unsafe { job.a.0.add((r0 + r) * job.lda + 2 * q0) };
                    let floats = (2 * qc).min(k - 2 * q0);
                    // SAFETY: the row has `floats` floats; its slot in a16 has qc pairs,
                    // rounded up to 8 within KP_AVX512_BF16.
                    unsafe { round_pairs(row, floats, a16[r * KP_AVX512_BF16..].as_mut_ptr()) };
                }
                for p in group.clone() {
                    let bias = match job.epilogue.bias() {
                        Some(bias) if last => Some(bias[p * NR..].as_ptr()),
                        _ => None,
                    };
                    let t = Tile {
                        k: qc,
                        a: std::ptr::null(),
                        from: 0,
                        runs: Runs::PLAIN,
                        lda: KP_AVX512_BF16,
                        panel: packed[(p * pairs + q0) * NR..].as_ptr(),
                        // SAFETY: row r0, column p·NR < n are inside C by the contract.
                        c: unsafe { job.c.0.add(r0 * job.ldc + p * NR) },
                        ldc: job.ldc,
                        rows: rows_here,
                        cols: NR.min(n - p * NR),
                        bias,
                        upper: job.epilogue.upper(),
                    };
                    // SAFETY: a16 holds the tile's rows × qc pairs at stride
                    // KP_AVX512_BF16; the rest is forwarded.
                    unsafe { tile_avx512_bf16_rows(&t, a16.as_ptr(), q0 > 0) };
                }
            }
        }
    }
}

/// Rounds `floats` floats at `src` to bf16, pairs of consecutive ones into the u32s at `dst`
/// (the first in the low half), a zero padding an odd count, 8 pairs at a time.
///
/// # Safety
/// The CPU has AVX-512F and AVX512_BF16; `src` holds `floats` floats, `dst` has room for
/// `floats / 2` pairs rounded up to a multiple of 8.
#[inline(always)]
unsafe fn round_pairs(src: *const f32, floats: usize, dst: *mut u32) {
    // SAFETY: the caller's contract; loads are masked to the floats there are.
    unsafe {
        for at in (0..floats).step_by(16) {
            let lanes = ((1u32 << (floats - at).min(16)) - 1) as __mmask16;
            let x = _mm512_maskz_loadu_ps(lanes, src.add(at));
            let bf16: __m256i = std::mem::transmute(_mm512_cvtneps_pbh(x));
            _mm256_storeu_si256(dst.add(at / 2).cast(), bf16);
        }
    }
}

/// [`tile_avx512_bf16`] for the tile's number of rows.
#[inline(always)]
unsafe fn tile_avx512_bf16_rows(t: &Tile<u32>, a16: *const u32, accumulate: bool) {
    // SAFETY: forwarded.
    unsafe {
        by_rows!(
            t.rows,
            ROWS_AVX512,
            tile_avx512_bf16::<_>(t, a16, accumulate)
        )
    }
}

/// `R ≤ 12` rows × 32 columns from `t.k` pairs of k: for each pair, one `vdpbf16ps` per row
/// and 16 columns adds both products to the f32 sums. Row `r` of A's bf16 pairs is at
/// `a16 + r·t.lda`; the sums start from zero, or with `accumulate` from what C holds.
#[inline(always)]
unsafe fn tile_avx512_bf16<const R: usize>(t: &Tile<u32>, a16: *const u32, accumulate: bool) {
    // SAFETY (whole body): R rows × t.k pairs at a16, t.k pair rows of the 64-byte aligned
    // panel and the tile's rows × cols of C are valid (Tile's contract and the caller's);
    // the loads and stores of C and of the bias are masked to cols.
    unsafe {
        let masks = masks_avx512(t);
        let mut acc = [[_mm512_setzero_ps(); 2]; R];
        if accumulate {
            for (r, acc) in acc.iter_mut().enumerate() {
                for (v, acc) in acc.iter_mut().enumerate() {
                    *acc = _mm512_maskz_loadu_ps(masks[v], t.c.add(r * t.ldc + 16 * v));
                }
            }
        }
        let mut b = t.panel;
        for q in 0..t.k {
            // Loads the compiler cannot fold into `vdpbf16ps`: Bochs, which the emulated test
            // runs this kernel on, scales the compressed displacement of its memory operand
            // wrongly; the loads are separate micro-ops either way.
            let b0: __m512bh = std::mem::transmute(std::ptr::read_volatile(b.cast::<__m512i>()));
            let b1: __m512bh =
                std::mem::transmute(std::ptr::read_volatile(b.add(16).cast::<__m512i>()));
            for (r, acc) in acc.iter_mut().enumerate() {
                let pair = *a16.add(r * t.lda + q);
                let x: __m512bh = std::mem::transmute(_mm512_set1_epi32(pair as i32));
                acc[0] = _mm512_dpbf16_ps(acc[0], x, b0);
                acc[1] = _mm512_dpbf16_ps(acc[1], x, b1);
            }
            b = b.add(NR);
        }
        store_avx512(t, &acc);
    }
}

/// A row of a half panel (16 columns) of packed B, as the AVX2 kernel loads it.
pub(super) trait HalfRow: Copy {
    /// Columns 0–7 and 8–15 of the half row at `p`, 32-byte aligned.
    ///
    /// # Safety
    /// The CPU has AVX2; `p` points to a half row of a panel.
    unsafe fn load(p: *const Self) -> [__m256; 2];

    /// `k` steps of a full 6-row tile in assembly ([`steps_6x16`]).
    ///
    /// # Safety
    /// As [`steps_6x16`].
    unsafe fn steps_6(
        k: usize,
        a: *const f32,
        lda: usize,
        b: *const Self,
        acc: &mut [[__m256; 2]; 6],
    );
}

impl HalfRow for f32 {
    #[inline(always)]
    unsafe fn load(p: *const f32) -> [__m256; 2] {
        // SAFETY: the caller's contract.
        unsafe { [_mm256_load_ps(p), _mm256_load_ps(p.add(8))] }
    }

    #[inline(always)]
    unsafe fn steps_6(
        k: usize,
        a: *const f32,
        lda: usize,
        b: *const f32,
        acc: &mut [[__m256; 2]; 6],
    ) {
        // SAFETY: forwarded.
        unsafe { steps_6x16(k, a, lda, b, acc) }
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

    #[inline(always)]
    unsafe fn steps_6(
        k: usize,
        a: *const f32,
        lda: usize,
        b: *const u16,
        acc: &mut [[__m256; 2]; 6],
    ) {
        // SAFETY: forwarded.
        unsafe { steps_6x16_bf16(k, a, lda, b, acc) }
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
                let bias = match job.epilogue.bias() {
                    Some(bias) if last => Some(bias[p * NR..].as_ptr()),
                    _ => None,
                };
                for from in [0, 16].into_iter().filter(|&from| from < cols) {
                    for r0 in (m0..m1).step_by(MR_AVX2) {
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
                            rows: MR_AVX2.min(m1 - r0),
                            cols,
                            bias,
                            upper: job.epilogue.upper(),
                        };
                        // SAFETY: forwarded; the CPU has AVX2 and FMA.
                        unsafe { tile_avx2_rows(&t, from, k0 > 0) };
                    }
                }
            }
        }
    }
}

/// The assembly of step `$i` of a 12-row tile's group of steps in [`steps_12x32`]: two loads of
/// the panel's row `$i` into zmm24 and zmm25, then [`fmas_12x32`] (the registers are
/// [`steps_12x32_asm`]'s).
#[rustfmt::skip] // an instruction a line
macro_rules! step_12x32 {
    ($i:literal) => {
        concat!(
            "vmovaps zmm24, [{b} + 128*", $i, "]\n",
            "vmovaps zmm25, [{b} + 128*", $i, " + 64]\n",
            fmas_12x32!($i),
        )
    };
}

/// Step `$i` of [`steps_12x32_bf16`]: one load of the panel's row `$i` (32 bf16), widened to two
/// vectors of f32 by placing each value above 16 zero bits (in [`super::bf16_slot`]'s order),
/// then [`fmas_12x32`].
#[rustfmt::skip] // an instruction a line
macro_rules! step_12x32_bf16 {
    ($i:literal) => {
        concat!(
            "vmovdqa64 zmm25, [{b} + 64*", $i, "]\n",
            "vpunpcklwd zmm24, zmm27, zmm25\n",
            "vpunpckhwd zmm25, zmm27, zmm25\n",
            fmas_12x32!($i),
        )
    };
}

/// The FMAs of step `$i` of a 12-row tile, once the panel's row is in zmm24 and zmm25: for each
/// row `r` of A, a broadcast of its element `$i` into zmm26 and two FMAs into zmm(2r) and
/// zmm(2r + 1).
#[rustfmt::skip] // an instruction a line
macro_rules! fmas_12x32 {
    ($i:literal) => {
        concat!(
            "vbroadcastss zmm26, dword ptr [{a0} + 4*", $i, "]\n",
            "vfmadd231ps zmm0, zmm26, zmm24\n",
            "vfmadd231ps zmm1, zmm26, zmm25\n",
            "vbroadcastss zmm26, dword ptr [{a0} + {l} + 4*", $i, "]\n",
            "vfmadd231ps zmm2, zmm26, zmm24\n",
            "vfmadd231ps zmm3, zmm26, zmm25\n",
            "vbroadcastss zmm26, dword ptr [{a0} + {l}*2 + 4*", $i, "]\n",
            "vfmadd231ps zmm4, zmm26, zmm24\n",
            "vfmadd231ps zmm5, zmm26, zmm25\n",
            "vbroadcastss zmm26, dword ptr [{a3} + 4*", $i, "]\n",
            "vfmadd231ps zmm6, zmm26, zmm24\n",
            "vfmadd231ps zmm7, zmm26, zmm25\n",
            "vbroadcastss zmm26, dword ptr [{a3} + {l} + 4*", $i, "]\n",
            "vfmadd231ps zmm8, zmm26, zmm24\n",
            "vfmadd231ps zmm9, zmm26, zmm25\n",
            "vbroadcastss zmm26, dword ptr [{a3} + {l}*2 + 4*", $i, "]\n",
            "vfmadd231ps zmm10, zmm26, zmm24\n",
            "vfmadd231ps zmm11, zmm26, zmm25\n",
            "vbroadcastss zmm26, dword ptr [{a6} + 4*", $i, "]\n",
            "vfmadd231ps zmm12, zmm26, zmm24\n",
            "vfmadd231ps zmm13, zmm26, zmm25\n",
            "vbroadcastss zmm26, dword ptr [{a6} + {l} + 4*", $i, "]\n",
            "vfmadd231ps zmm14, zmm26, zmm24\n",
            "vfmadd231ps zmm15, zmm26, zmm25\n",
            "vbroadcastss zmm26, dword ptr [{a6} + {l}*2 + 4*", $i, "]\n",
            "vfmadd231ps zmm16, zmm26, zmm24\n",
            "vfmadd231ps zmm17, zmm26, zmm25\n",
            "vbroadcastss zmm26, dword ptr [{a9} + 4*", $i, "]\n",
            "vfmadd231ps zmm18, zmm26, zmm24\n",
            "vfmadd231ps zmm19, zmm26, zmm25\n",
            "vbroadcastss zmm26, dword ptr [{a9} + {l} + 4*", $i, "]\n",
            "vfmadd231ps zmm20, zmm26, zmm24\n",
            "vfmadd231ps zmm21, zmm26, zmm25\n",
            "vbroadcastss zmm26, dword ptr [{a9} + {l}*2 + 4*", $i, "]\n",
            "vfmadd231ps zmm22, zmm26, zmm24\n",
            "vfmadd231ps zmm23, zmm26, zmm25\n",
        )
    };
}

/// The assembly of a full tile's `k` steps, for the AVX-512 and AVX2 kernels: groups of four
/// steps, then the rest one at a time. `$step!(i)` writes step `i`, reading row `r` of A at
/// `{aR} + 4·i` (one pointer for every third row, `$ptr = $row0` being row `$row0`, and `{l}` the
/// row stride in bytes) and the panel's row `i` at `{b}` plus `i` rows; a panel row is `$row`
/// bytes and four of them `$group`. `$operands` name the vector registers.
macro_rules! steps_asm {
    (
        $step:ident, $row:literal, $group:literal, $k:expr, $a:expr, $lda:expr, $b:expr;
        [$($ptr:ident = $row0:literal),+]; $($operands:tt)*
    ) => {
        std::arch::asm!(
            "test {n}, {n}",
            "jz 3f",
            "2:",
            $step!(0),
            $step!(1),
            $step!(2),
            $step!(3),
            $(concat!("add {", stringify!($ptr), "}, 16"),)+
            concat!("add {b}, ", $group),
            "dec {n}",
            "jnz 2b",
            "3:",
            "test {m}, {m}",
            "jz 5f",
            "4:",
            $step!(0),
            $(concat!("add {", stringify!($ptr), "}, 4"),)+
            concat!("add {b}, ", $row),
            "dec {m}",
            "jnz 4b",
            "5:",
            n = inout(reg) $k / 4 => _,
            m = inout(reg) $k % 4 => _,
            $($ptr = inout(reg) $a.add($row0 * $lda) => _,)+
            l = in(reg) $lda * 4,
            b = inout(reg) $b => _,
            $($operands)*
            options(nostack),
        )
    };
}

/// [`steps_asm`] for [`steps_12x32`] and [`steps_12x32_bf16`]; `$extra` are further operands.
///
/// The vector registers are named, not left to the compiler: the sum of row `r` and half `h` is
/// in zmm(2r + h), the panel's row in zmm24 and zmm25, the broadcast element of A in zmm26 (and
/// the bf16 step's zero in zmm27). Left to the register allocator, 27 or 28 of the 32 vector
/// registers failed to be found ("inline assembly requires more registers than available") in
/// builds where the crate's code happened to be split and inlined differently (a checkout at
/// another path was enough); named registers leave it nothing to choose.
macro_rules! steps_12x32_asm {
    (
        $step:ident, $row:literal, $group:literal,
        $k:expr, $a:expr, $lda:expr, $b:expr, $acc:expr; $($extra:tt)*
    ) => {
        steps_asm!(
            $step, $row, $group, $k, $a, $lda, $b;
            [a0 = 0, a3 = 3, a6 = 6, a9 = 9];
            out("zmm24") _,
            out("zmm25") _,
            out("zmm26") _,
            inout("zmm0") $acc[0][0],
            inout("zmm1") $acc[0][1],
            inout("zmm2") $acc[1][0],
            inout("zmm3") $acc[1][1],
            inout("zmm4") $acc[2][0],
            inout("zmm5") $acc[2][1],
            inout("zmm6") $acc[3][0],
            inout("zmm7") $acc[3][1],
            inout("zmm8") $acc[4][0],
            inout("zmm9") $acc[4][1],
            inout("zmm10") $acc[5][0],
            inout("zmm11") $acc[5][1],
            inout("zmm12") $acc[6][0],
            inout("zmm13") $acc[6][1],
            inout("zmm14") $acc[7][0],
            inout("zmm15") $acc[7][1],
            inout("zmm16") $acc[8][0],
            inout("zmm17") $acc[8][1],
            inout("zmm18") $acc[9][0],
            inout("zmm19") $acc[9][1],
            inout("zmm20") $acc[10][0],
            inout("zmm21") $acc[10][1],
            inout("zmm22") $acc[11][0],
            inout("zmm23") $acc[11][1],
            $($extra)*
        )
    };
}

/// `k` steps of k of a full 12-row tile, written out as assembly: groups of four, then the rest
/// one at a time, so that the accumulators stay in registers from the first step to the last
/// (a tile of rows in runs makes one call per run: the stem's seven of 21 steps). Every way of
/// writing this loop in Rust that the compiler's generic x86-64 scheduling sees lets it hoist
/// the next steps' 36 broadcasts above the FMAs and spill them, which halves the speed; one
/// step at a time in Rust runs 10–15 % slower than this, and a Rust loop after the assembly
/// made the compiler keep the accumulators on the stack in between.
///
/// Row `r` of A is read at `a + r·lda + i`, B's panel at `b + i·NR` for step `i`.
///
/// # Safety
/// The CPU has AVX-512F; the 12 rows × `k` floats of A and `k` rows of the 64-byte aligned
/// panel are readable.
#[target_feature(enable = "avx512f")]
unsafe fn steps_12x32(
    k: usize,
    a: *const f32,
    lda: usize,
    b: *const f32,
    acc: &mut [[__m512; 2]; 12],
) {
    // SAFETY: the caller's contract; the assembly reads only the memory it names and
    // writes only its register operands.
    unsafe { steps_12x32_asm!(step_12x32, "128", "512", k, a, lda, b, acc;) }
}

/// [`steps_12x32`] on a panel of bf16 ([`super::Format::Bf16`]), each row widened to f32 as it
/// is loaded; the sums' columns are in [`super::bf16_slot`]'s order.
///
/// # Safety
/// The CPU has AVX-512F and BW; the 12 rows × `k` floats of A and `k` rows of the 64-byte
/// aligned panel are readable.
#[target_feature(enable = "avx512f,avx512bw")]
unsafe fn steps_12x32_bf16(
    k: usize,
    a: *const f32,
    lda: usize,
    b: *const u16,
    acc: &mut [[__m512; 2]; 12],
) {
    // SAFETY: as steps_12x32.
    unsafe {
        let zero = _mm512_setzero_ps();
        steps_12x32_asm!(step_12x32_bf16, "64", "256", k, a, lda, b, acc; in("zmm27") zero,)
    }
}

/// A row of a panel of packed B (32 columns), as the AVX-512 kernel reads it: f32, or bf16
/// widened to f32 as it is loaded.
trait PanelRow: ColumnOrder + Copy {
    /// The row at `p` as two vectors of f32 (bf16: in [`super::bf16_slot`]'s order).
    ///
    /// # Safety
    /// The CPU has AVX-512F and BW; `p` points to a 64-byte aligned panel row.
    unsafe fn load(p: *const Self) -> [__m512; 2];

    /// `k` steps of a full 12-row tile in assembly ([`steps_12x32`]).
    ///
    /// # Safety
    /// As [`steps_12x32`].
    unsafe fn steps_12(
        k: usize,
        a: *const f32,
        lda: usize,
        b: *const Self,
        acc: &mut [[__m512; 2]; 12],
    );
}

impl PanelRow for f32 {
    #[inline(always)]
    unsafe fn load(p: *const f32) -> [__m512; 2] {
        // SAFETY: the caller's contract.
        unsafe { [_mm512_load_ps(p), _mm512_load_ps(p.add(16))] }
    }

    #[inline(always)]
    unsafe fn steps_12(
        k: usize,
        a: *const f32,
        lda: usize,
        b: *const f32,
        acc: &mut [[__m512; 2]; 12],
    ) {
        // SAFETY: forwarded.
        unsafe { steps_12x32(k, a, lda, b, acc) }
    }
}

/// bf16 bits: one load of the 32 values and two in-lane unpacks, which give columns 0–7 and
/// 16–23, then 8–15 and 24–31.
impl PanelRow for u16 {
    #[inline(always)]
    unsafe fn load(p: *const u16) -> [__m512; 2] {
        // SAFETY: the caller's contract.
        unsafe {
            let bits = _mm512_load_si512(p.cast());
            let zero = _mm512_setzero_si512();
            [
                _mm512_castsi512_ps(_mm512_unpacklo_epi16(zero, bits)),
                _mm512_castsi512_ps(_mm512_unpackhi_epi16(zero, bits)),
            ]
        }
    }

    #[inline(always)]
    unsafe fn steps_12(
        k: usize,
        a: *const f32,
        lda: usize,
        b: *const u16,
        acc: &mut [[__m512; 2]; 12],
    ) {
        // SAFETY: forwarded.
        unsafe { steps_12x32_bf16(k, a, lda, b, acc) }
    }
}

/// The elements of packed B an AVX-512 kernel's sums come from, which decide the order of their
/// columns.
trait ColumnOrder {
    /// A row's two vectors of sums, from the order the kernel computes the columns in to theirs.
    ///
    /// # Safety
    /// The CPU has AVX-512F.
    unsafe fn in_column_order(sums: [__m512; 2]) -> [__m512; 2] {
        sums
    }
}

impl ColumnOrder for f32 {}

/// bf16 pairs: `vdpbf16ps` sums each column in its place.
impl ColumnOrder for u32 {}

impl ColumnOrder for u16 {
    /// [0–7 | 16–23], [8–15 | 24–31] → [0–7 | 8–15], [16–23 | 24–31], by 256-bit halves.
    #[inline(always)]
    unsafe fn in_column_order([lo, hi]: [__m512; 2]) -> [__m512; 2] {
        // SAFETY: the caller's contract.
        unsafe {
            [
                _mm512_shuffle_f32x4::<0b01_00_01_00>(lo, hi),
                _mm512_shuffle_f32x4::<0b11_10_11_10>(lo, hi),
            ]
        }
    }
}

/// `R ≤ 12` rows × 32 columns: up to 24 zmm accumulators.
#[inline(always)]
unsafe fn tile_avx512<const R: usize, E: PanelRow>(t: &Tile<E>) {
    // SAFETY (whole body): the tile's R rows × k of A, k × 32 of the 64-byte aligned panel
    // and its rows × cols of C are valid (Tile's contract); stores are masked to cols.
    unsafe {
        let mut acc = [[_mm512_setzero_ps(); 2]; R];
        // Plain rows, all but the stem's, take the path they took before runs existed.
        if t.runs == Runs::PLAIN {
            steps_avx512(&mut acc, t.a.add(t.from), t.lda, t.k, t.panel);
        } else {
            let mut b = t.panel;
            for (offset, k) in t.runs.pieces(t.from, t.k) {
                steps_avx512(&mut acc, t.a.add(offset), t.lda, k, b);
                b = b.add(k * NR);
            }
        }
        store_avx512(t, &acc);
    }
}

/// Adds `k` steps of k to the sums of `R ≤ 12` rows × 32 columns: row `r` of A at `a + r·lda`,
/// the panel's rows from `b`. A tile of plain rows makes one call for its whole k, a tile of rows
/// in runs one call per run.
///
/// # Safety
/// The CPU has AVX-512F (and BW for bf16); the R rows × k floats of A and k rows of the 64-byte
/// aligned panel are readable.
#[inline(always)]
unsafe fn steps_avx512<const R: usize, E: PanelRow>(
    acc: &mut [[__m512; 2]; R],
    mut a: *const f32,
    lda: usize,
    k: usize,
    mut b: *const E,
) {
    // SAFETY: the caller's contract.
    unsafe {
        if let Ok(full) = <&mut [_; 12]>::try_from(&mut acc[..]) {
            return E::steps_12(k, a, lda, b, full);
        }
        for _ in 0..k {
            let [b0, b1] = E::load(b);
            for (r, acc) in acc.iter_mut().enumerate() {
                let x = _mm512_set1_ps(*a.add(r * lda));
                acc[0] = _mm512_fmadd_ps(x, b0, acc[0]);
                acc[1] = _mm512_fmadd_ps(x, b1, acc[1]);
            }
            a = a.add(1);
            b = b.add(NR);
        }
    }
}

/// The masks of a tile's two 16-column vectors of C: its `cols` columns.
#[inline(always)]
fn masks_avx512<E>(t: &Tile<E>) -> [__mmask16; 2] {
    [0, 16].map(|from| {
        let lanes = t.cols.saturating_sub(from).min(16);
        ((1u32 << lanes) - 1) as __mmask16
    })
}

/// Stores the `R` rows × 32 columns of `acc` into the tile's C, put in column order, the epilogue
/// applied, masked to its columns.
///
/// # Safety
/// The CPU has AVX-512F; the tile's rows × cols of C (and its bias) are valid.
#[inline(always)]
unsafe fn store_avx512<const R: usize, E: ColumnOrder>(t: &Tile<E>, acc: &[[__m512; 2]; R]) {
    // SAFETY: the caller's contract; loads and stores are masked to the columns (a zero mask
    // touches no memory).
    unsafe {
        let (zero, upper) = (_mm512_setzero_ps(), _mm512_set1_ps(t.upper));
        let [m0, m1] = masks_avx512(t);
        let bias = t.bias.map(|p| {
            [
                _mm512_maskz_loadu_ps(m0, p),
                _mm512_maskz_loadu_ps(m1, p.add(16)),
            ]
        });
        // Both halves of a row in one iteration: a loop over the halves indexed the sums by a
        // variable, which kept them in memory (zeroed by a call to memset before every tile).
        for (r, &sums) in acc.iter().enumerate() {
            let [mut lo, mut hi] = E::in_column_order(sums);
            if let Some([b0, b1]) = bias {
                lo = _mm512_min_ps(_mm512_max_ps(_mm512_add_ps(lo, b0), zero), upper);
                hi = _mm512_min_ps(_mm512_max_ps(_mm512_add_ps(hi, b1), zero), upper);
            }
            let c = t.c.add(r * t.ldc);
            _mm512_mask_storeu_ps(c, m0, lo);
            _mm512_mask_storeu_ps(c.add(16), m1, hi);
        }
    }
}

/// [`Job::run`] with the AVX-512 kernel on bf16 panels ([`super::Format::Bf16`]), for CPUs
/// without AVX512_BF16; `packed` is the job's B.
#[target_feature(enable = "avx512f,avx512bw")]
pub(super) unsafe fn run_avx512_widen(
    job: &Job,
    packed: &[u16],
    rows: Range<usize>,
    panels: Range<usize>,
) {
    // SAFETY: forwarded; the CPU has AVX-512F and BW.
    unsafe {
        job.blocks(packed, rows, panels, MR_AVX512, |t| {
            by_rows!(t.rows, ROWS_AVX512, tile_avx512::<_, u16>(&t))
        })
    }
}

/// [`tile_avx2`] for the tile's number of rows.
#[inline(always)]
unsafe fn tile_avx2_rows<E: HalfRow>(t: &Tile<E>, from: usize, accumulate: bool) {
    // SAFETY: forwarded.
    unsafe { by_rows!(t.rows, ROWS_AVX2, tile_avx2::<_, E>(t, from, accumulate)) }
}

/// `R ≤ 6` rows × columns `from .. from + 16` of the panel: up to 12 ymm accumulators,
/// starting from zero, or with `accumulate` from what C holds.
#[inline(always)]
unsafe fn tile_avx2<const R: usize, E: HalfRow>(t: &Tile<E>, from: usize, accumulate: bool) {
    // SAFETY (whole body): as tile_avx512, with R ≤ 6 rows; `Edge` keeps the loads of the bias
    // and of C, and the stores of C, to the tile's cols.
    unsafe {
        let edge = Edge::of(t.cols, from);
        let mut acc = [[_mm256_setzero_ps(); 2]; R];
        if accumulate {
            for (r, acc) in acc.iter_mut().enumerate() {
                *acc = edge.load(t.c.add(r * t.ldc + from));
            }
        }
        let b = t.panel.add(from);
        // Plain rows, all but the stem's, make one call for their whole k.
        if t.runs == Runs::PLAIN {
            steps_avx2(&mut acc, t.a.add(t.from), t.lda, t.k, b);
        } else {
            let mut b = b;
            for (offset, k) in t.runs.pieces(t.from, t.k) {
                steps_avx2(&mut acc, t.a.add(offset), t.lda, k, b);
                b = b.add(k * NR);
            }
        }
        // Not `Option::map`: a closure is compiled without the caller's AVX2.
        #[allow(clippy::manual_map)]
        let bias = match t.bias {
            Some(bias) => Some(edge.load(bias.add(from))),
            None => None,
        };
        let (zero, upper) = (_mm256_setzero_ps(), _mm256_set1_ps(t.upper));
        // Both vectors of a row in one iteration: indexing the sums by a variable kept them in
        // memory, stored after every FMA.
        for (r, &[mut lo, mut hi]) in acc.iter().enumerate() {
            if let Some([b0, b1]) = bias {
                lo = _mm256_min_ps(_mm256_max_ps(_mm256_add_ps(lo, b0), zero), upper);
                hi = _mm256_min_ps(_mm256_max_ps(_mm256_add_ps(hi, b1), zero), upper);
            }
            edge.store(t.c.add(r * t.ldc + from), [lo, hi]);
        }
    }
}

/// Adds `k` steps of k to the sums of `R ≤ 6` rows × 16 columns: row `r` of A at `a + r·lda`,
/// the half panel's rows from `b`.
///
/// # Safety
/// The CPU has AVX2 and FMA; the R rows × k floats of A and k rows of the half panel are
/// readable.
#[inline(always)]
unsafe fn steps_avx2<const R: usize, E: HalfRow>(
    acc: &mut [[__m256; 2]; R],
    mut a: *const f32,
    lda: usize,
    k: usize,
    mut b: *const E,
) {
    // SAFETY: the caller's contract.
    unsafe {
        if let Ok(full) = <&mut [_; 6]>::try_from(&mut acc[..]) {
            return E::steps_6(k, a, lda, b, full);
        }
        for _ in 0..k {
            let [b0, b1] = E::load(b);
            for (r, acc) in acc.iter_mut().enumerate() {
                let x = _mm256_set1_ps(*a.add(r * lda));
                acc[0] = _mm256_fmadd_ps(x, b0, acc[0]);
                acc[1] = _mm256_fmadd_ps(x, b1, acc[1]);
            }
            a = a.add(1);
            b = b.add(NR);
        }
    }
}

/// The columns of C a tile's two 8-column vectors cover, from `from`: a vector of 8 is loaded
/// and stored plainly, one at the ragged edge masked, and one of none not at all. On AMD's cores
/// a masked store costs several times a plain one, which at small `k` is a fifth of a tile's
/// time.
#[derive(Clone, Copy)]
struct Edge {
    lanes: [usize; 2],
    masks: [__m256i; 2],
}

impl Edge {
    /// The edge of the columns `from .. from + 16` of a tile of `cols` columns.
    ///
    /// # Safety
    /// The CPU has AVX2.
    #[inline(always)]
    unsafe fn of(cols: usize, from: usize) -> Self {
        let lanes = [
            cols.saturating_sub(from).min(8),
            cols.saturating_sub(from + 8).min(8),
        ];
        // SAFETY: the caller's contract.
        unsafe {
            let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
            Self {
                lanes,
                masks: [
                    _mm256_cmpgt_epi32(_mm256_set1_epi32(lanes[0] as i32), lane),
                    _mm256_cmpgt_epi32(_mm256_set1_epi32(lanes[1] as i32), lane),
                ],
            }
        }
    }

    /// The covered columns of the 16 floats at `p` (zero elsewhere).
    ///
    /// # Safety
    /// The CPU has AVX2; the covered floats at `p` are readable.
    #[inline(always)]
    unsafe fn load(&self, p: *const f32) -> [__m256; 2] {
        // SAFETY: the caller's contract; a masked load reads only the covered floats.
        unsafe { [self.load_part(p, 0), self.load_part(p.add(8), 1)] }
    }

    /// Vector `v`'s covered columns of the 8 floats at `p`.
    ///
    /// # Safety
    /// As [`Edge::load`].
    #[inline(always)]
    unsafe fn load_part(&self, p: *const f32, v: usize) -> __m256 {
        // SAFETY: the caller's contract.
        unsafe {
            match self.lanes[v] {
                8 => _mm256_loadu_ps(p),
                _ => _mm256_maskload_ps(p, self.masks[v]),
            }
        }
    }

    /// Stores the covered columns of `x` to the 16 floats at `p`.
    ///
    /// # Safety
    /// The CPU has AVX2; the covered floats at `p` are writable.
    #[inline(always)]
    unsafe fn store(&self, p: *mut f32, x: [__m256; 2]) {
        // SAFETY: the caller's contract; a masked store writes only the covered floats.
        unsafe {
            for (v, x) in x.into_iter().enumerate() {
                match self.lanes[v] {
                    0 => {}
                    8 => _mm256_storeu_ps(p.add(8 * v), x),
                    _ => _mm256_maskstore_ps(p.add(8 * v), self.masks[v], x),
                }
            }
        }
    }
}

/// The FMAs of step `$i` of a 6-row tile, once the half panel's row is in ymm12 and ymm13: for
/// each row `r` of A, a broadcast of its element `$i` into ymm14 and two FMAs into ymm(2r) and
/// ymm(2r + 1).
#[rustfmt::skip] // an instruction a line
macro_rules! fmas_6x16 {
    ($i:literal) => {
        concat!(
            "vbroadcastss ymm14, dword ptr [{a0} + 4*", $i, "]\n",
            "vfmadd231ps ymm0, ymm14, ymm12\n",
            "vfmadd231ps ymm1, ymm14, ymm13\n",
            "vbroadcastss ymm14, dword ptr [{a0} + {l} + 4*", $i, "]\n",
            "vfmadd231ps ymm2, ymm14, ymm12\n",
            "vfmadd231ps ymm3, ymm14, ymm13\n",
            "vbroadcastss ymm14, dword ptr [{a0} + {l}*2 + 4*", $i, "]\n",
            "vfmadd231ps ymm4, ymm14, ymm12\n",
            "vfmadd231ps ymm5, ymm14, ymm13\n",
            "vbroadcastss ymm14, dword ptr [{a3} + 4*", $i, "]\n",
            "vfmadd231ps ymm6, ymm14, ymm12\n",
            "vfmadd231ps ymm7, ymm14, ymm13\n",
            "vbroadcastss ymm14, dword ptr [{a3} + {l} + 4*", $i, "]\n",
            "vfmadd231ps ymm8, ymm14, ymm12\n",
            "vfmadd231ps ymm9, ymm14, ymm13\n",
            "vbroadcastss ymm14, dword ptr [{a3} + {l}*2 + 4*", $i, "]\n",
            "vfmadd231ps ymm10, ymm14, ymm12\n",
            "vfmadd231ps ymm11, ymm14, ymm13\n",
        )
    };
}

/// Step `$i` of [`steps_6x16`]: two loads of the half panel's row `$i` (a panel row is 128
/// bytes), then [`fmas_6x16`].
#[rustfmt::skip] // an instruction a line
macro_rules! step_6x16 {
    ($i:literal) => {
        concat!(
            "vmovaps ymm12, [{b} + 128*", $i, "]\n",
            "vmovaps ymm13, [{b} + 128*", $i, " + 32]\n",
            fmas_6x16!($i),
        )
    };
}

/// Step `$i` of [`steps_6x16_bf16`]: one load of the half panel's row `$i` (16 bf16; a panel
/// row is 64 bytes), widened to two vectors of f32 by placing each value above 16 zero bits (in
/// [`super::bf16_slot`]'s order), then [`fmas_6x16`].
#[rustfmt::skip] // an instruction a line
macro_rules! step_6x16_bf16 {
    ($i:literal) => {
        concat!(
            "vmovdqa ymm13, [{b} + 64*", $i, "]\n",
            "vpunpcklwd ymm12, ymm15, ymm13\n",
            "vpunpckhwd ymm13, ymm15, ymm13\n",
            fmas_6x16!($i),
        )
    };
}

/// [`steps_asm`] for [`steps_6x16`] and [`steps_6x16_bf16`], as [`steps_12x32_asm`] is for the
/// AVX-512 ones; `$extra` are further operands. The sum of row `r` and vector `h` is in
/// ymm(2r + h), the half panel's row in ymm12 and ymm13, the broadcast element of A in ymm14 (and
/// the bf16 step's zero in ymm15): all 16 registers, named.
macro_rules! steps_6x16_asm {
    (
        $step:ident, $row:literal, $group:literal,
        $k:expr, $a:expr, $lda:expr, $b:expr, $acc:expr; $($extra:tt)*
    ) => {
        steps_asm!(
            $step, $row, $group, $k, $a, $lda, $b;
            [a0 = 0, a3 = 3];
            out("ymm12") _,
            out("ymm13") _,
            out("ymm14") _,
            inout("ymm0") $acc[0][0],
            inout("ymm1") $acc[0][1],
            inout("ymm2") $acc[1][0],
            inout("ymm3") $acc[1][1],
            inout("ymm4") $acc[2][0],
            inout("ymm5") $acc[2][1],
            inout("ymm6") $acc[3][0],
            inout("ymm7") $acc[3][1],
            inout("ymm8") $acc[4][0],
            inout("ymm9") $acc[4][1],
            inout("ymm10") $acc[5][0],
            inout("ymm11") $acc[5][1],
            $($extra)*
        )
    };
}

/// `k` steps of k of a full 6-row tile over a half panel, written out as assembly for the
/// reasons [`steps_12x32`] gives: left to the compiler, the accumulators of this loop were
/// stored to the stack after every FMA, which ran at a third of the speed.
///
/// Row `r` of A is read at `a + r·lda + i`, the half panel at `b + i·NR` for step `i`.
///
/// # Safety
/// The CPU has AVX2 and FMA; the 6 rows × `k` floats of A and `k` rows of the 32-byte aligned
/// half panel are readable.
#[target_feature(enable = "avx2,fma")]
unsafe fn steps_6x16(
    k: usize,
    a: *const f32,
    lda: usize,
    b: *const f32,
    acc: &mut [[__m256; 2]; 6],
) {
    // SAFETY: the caller's contract; the assembly reads only the memory it names and
    // writes only its register operands.
    unsafe { steps_6x16_asm!(step_6x16, "128", "512", k, a, lda, b, acc;) }
}

/// [`steps_6x16`] on a half panel of bf16 ([`super::Format::Bf16`]), each row widened to f32
/// as it is loaded.
///
/// # Safety
/// As [`steps_6x16`].
#[target_feature(enable = "avx2,fma")]
unsafe fn steps_6x16_bf16(
    k: usize,
    a: *const f32,
    lda: usize,
    b: *const u16,
    acc: &mut [[__m256; 2]; 6],
) {
    // SAFETY: as steps_6x16.
    unsafe {
        let zero = _mm256_setzero_ps();
        steps_6x16_asm!(step_6x16_bf16, "64", "256", k, a, lda, b, acc; in("ymm15") zero,)
    }
}
