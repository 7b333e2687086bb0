//! What one lane of aarch64's `bfdot` computes, in portable arithmetic: the definition the BF16
//! NEON kernel is held to bit for bit.
//!
//! The Arm ARM's `BFDotAdd` with FPCR.EBF = 0 (every CPU without FEAT_EBF16, and the FPCR that
//! Linux starts a program with on those that have it):
//!
//! ```text
//! bfdot(sum, (a0, a1), (b0, b1)) = odd(sum + odd(odd(a0·b0) + odd(a1·b1)))
//! ```
//!
//! where `odd` rounds to f32 toward zero and then sets the last bit of the significand if that
//! lost anything (round to odd), subnormal inputs and results are flushed to zero, NaNs are the
//! default NaN, and the FPCR is ignored. A product of two bf16 (8 significant bits each) is exact
//! in f32, so only its two sums round; an FMA chain of the same products would round each sum to
//! nearest, within half a unit rather than one, which is why the kernel's sums are not those of
//! the portable kernel, although both are within the products' f32 rounding of the exact sum.

/// One lane of `bfdot`: `sum` plus the products of the low and high bf16 halves of `a` and `b`.
pub(crate) fn bfdot(sum: f32, a: u32, b: u32) -> f32 {
    let half =
        |x: u32, high: bool| flush(f32::from_bits(if high { x & 0xFFFF_0000 } else { x << 16 }));
    let product = |high: bool| odd(f64::from(half(a, high)) * f64::from(half(b, high)), 0.0);
    add(flush(sum), add(product(false), product(true)))
}

/// `x + y`, rounded to odd.
fn add(x: f32, y: f32) -> f32 {
    let (x, y) = (f64::from(x), f64::from(y));
    // Knuth's two-sum: `s + e` is `x + y` exactly (f64 holds every f32 and does not overflow here).
    let s = x + y;
    let v = s - x;
    let e = (x - (s - v)) + (y - v);
    odd(s, e)
}

/// A subnormal f32 as the zero of its sign.
fn flush(x: f32) -> f32 {
    if x.is_subnormal() {
        0f32.copysign(x)
    } else {
        x
    }
}

/// The exact value `hi + lo` (`|lo|` at most half a unit in the last place of the f64 `hi`, and
/// zero if `hi` is zero) rounded to an odd f32: truncated toward zero, the last bit set if that
/// was inexact; below the least normal f32, the zero of its sign (tininess before rounding); at
/// or above 2^128, infinity.
fn odd(hi: f64, lo: f64) -> f32 {
    if hi.is_nan() {
        return f32::NAN;
    }
    let below = lo != 0.0 && lo.is_sign_negative() != hi.is_sign_negative();
    let min = f64::from(f32::MIN_POSITIVE);
    if hi.abs() < min || (hi.abs() == min && below) {
        return 0f32.copysign(hi as f32);
    }
    if hi.abs() >= 2f64.powi(128) {
        return f32::INFINITY.copysign(hi as f32);
    }
    // Toward zero: `as` rounds to nearest, which may have gone away from zero.
    let mut t = hi as f32;
    if f64::from(t).abs() > hi.abs() {
        t = f32::from_bits(t.to_bits() - 1);
    }
    let exact_hi = f64::from(t) == hi;
    if exact_hi && below {
        // `hi` is an f32 and the exact value lies just inside it.
        t = f32::from_bits(t.to_bits() - 1);
    }
    if !exact_hi || lo != 0.0 {
        t = f32::from_bits(t.to_bits() | 1);
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    /// bf16 bits of `lo` and `hi` as one pair.
    fn pair(lo: f32, hi: f32) -> u32 {
        let bits = |x: f32| x.to_bits() >> 16;
        bits(lo) | bits(hi) << 16
    }

    /// Exact sums are the sums: 1 + (2·3 + 4·0.5) = 9; 0 + (−1·1 + 1·1) = +0.
    #[test]
    fn exact_sums_are_exact() {
        assert_eq!(bfdot(1.0, pair(2.0, 4.0), pair(3.0, 0.5)), 9.0);
        let zero = bfdot(0.0, pair(-1.0, 1.0), pair(1.0, 1.0));
        assert_eq!(zero.to_bits(), 0);
    }

    /// 1 + 2^-24 is halfway between 1 and 1 + 2^-23: to nearest it is 1 (even), to odd
    /// 1 + 2^-23 (the odd neighbour, last bit set). 1 + 3·2^-25 (three quarters of a unit) truncates
    /// to 1 and becomes 1 + 2^-23 too; 1 + 2^-23 + 2^-25 truncates to 1 + 2^-23, already odd.
    /// 2 + 2^-24 − 2^-60 truncates to 2 (a unit above 2 is 2^-22), inexact: 2 + 2^-22.
    #[test]
    fn inexact_sums_round_to_odd_by_hand() {
        let u = 2f32.powi(-23);
        let one_odd = f32::from_bits(1f32.to_bits() | 1);
        assert_eq!(one_odd, 1.0 + u);
        // 2^-24 = 2^-12 · 2^-12, both bf16.
        let tiny = 2f32.powi(-12);
        assert_eq!(bfdot(1.0, pair(tiny, 0.0), pair(tiny, 0.0)), 1.0 + u);
        assert_eq!(add(1.0, 3.0 * 2f32.powi(-25)), 1.0 + u);
        assert_eq!(add(1.0 + u, 2f32.powi(-25)), 1.0 + u);
        assert_eq!(odd(2.0 + 2f64.powi(-24), -2f64.powi(-60)), 2.0 + 2.0 * u);
        // The exact value just inside an f32: 2 − 2^-60 truncates to 2 − 2^-23 (the f32 below 2,
        // a unit being 2^-23 below 2), whose last bit is already set.
        assert_eq!(odd(2.0, -2f64.powi(-60)), 2.0 - u);
        assert_eq!(odd(-2.0, 2f64.powi(-60)), -(2.0 - u));
    }

    /// Products of bf16 are exact: (1 + 2^-7)² = 1 + 2^-6 + 2^-14, within f32's 24 bits.
    #[test]
    fn products_of_bf16_are_exact() {
        let x = 1.0 + 2f32.powi(-7);
        assert_eq!(
            bfdot(0.0, pair(x, 0.0), pair(x, 0.0)),
            1.0 + 2f32.powi(-6) + 2f32.powi(-14)
        );
    }

    /// Subnormals in and out are zeros: 2^-70 · 2^-70 = 2^-140 is below the least normal f32
    /// (2^-126), and a subnormal sum adds nothing.
    #[test]
    fn subnormals_flush_to_zero() {
        let tiny = 2f32.powi(-70);
        assert_eq!(bfdot(0.0, pair(tiny, 0.0), pair(tiny, 0.0)).to_bits(), 0);
        let sub = f32::from_bits(1);
        assert_eq!(bfdot(sub, pair(0.0, 0.0), pair(0.0, 0.0)).to_bits(), 0);
        assert_eq!(odd(-1e-40, 0.0).to_bits(), (-0f32).to_bits());
    }
}
