//! Vectors of f32 for the element-wise loops that keep more values live than the compiler
//! manages in plain arrays (the Winograd transforms): one AVX-512, AVX2 or NEON register, or
//! eight portable lanes, and a single `f32` for a row's last channels. The loops are written once,
//! generic over [`Vector`], and [`simd_dispatch!`] compiles them for each kind.
//!
//! Values of an x86 kind exist only in code compiled for its features (NEON is part of every
//! aarch64 target, so its kind needs none): [`Vector::load`] and
//! [`Vector::splat`] are unsafe, and `simd_dispatch!` calls them only where the CPU has them.
//! Loads and stores take pointers, so that a loop checks its slices' lengths once, not at
//! every vector.

/// A register's worth of f32 lanes and the operations the loops use on them; each is the same
/// IEEE operation in every lane as on one `f32`, so all kinds give the same floats.
pub(crate) trait Vector: Copy {
    /// Lanes in a vector.
    const LANES: usize;

    /// The `LANES` floats at `src`.
    ///
    /// # Safety
    /// The CPU has the vector's features, and `src` points to `LANES` floats.
    unsafe fn load(src: *const f32) -> Self;

    /// `x` in every lane.
    ///
    /// # Safety
    /// The CPU has the vector's features.
    unsafe fn splat(x: f32) -> Self;

    /// Writes the lanes to the `LANES` floats at `dst`.
    ///
    /// # Safety
    /// `dst` points to `LANES` floats that nothing else reads or writes meanwhile.
    unsafe fn store(self, dst: *mut f32);

    fn add(self, b: Self) -> Self;
    fn sub(self, b: Self) -> Self;
    fn mul(self, b: Self) -> Self;
    /// The larger of each pair, the other one where either is NaN (the loops apply it only to
    /// numbers).
    fn max(self, b: Self) -> Self;
    /// The smaller of each pair, the other one where either is NaN (as `max`).
    fn min(self, b: Self) -> Self;
}

impl Vector for f32 {
    const LANES: usize = 1;

    #[inline(always)]
    unsafe fn load(src: *const f32) -> Self {
        // SAFETY: the caller's contract.
        unsafe { *src }
    }

    #[inline(always)]
    unsafe fn splat(x: f32) -> Self {
        x
    }

    #[inline(always)]
    unsafe fn store(self, dst: *mut f32) {
        // SAFETY: the caller's contract.
        unsafe { *dst = self }
    }

    #[inline(always)]
    fn add(self, b: Self) -> Self {
        self + b
    }

    #[inline(always)]
    fn sub(self, b: Self) -> Self {
        self - b
    }

    #[inline(always)]
    fn mul(self, b: Self) -> Self {
        self * b
    }

    #[inline(always)]
    fn max(self, b: Self) -> Self {
        if self > b {
            self
        } else {
            b
        }
    }

    #[inline(always)]
    fn min(self, b: Self) -> Self {
        if self < b {
            self
        } else {
            b
        }
    }
}

/// Eight lanes as an array, for the baseline: its loops over the lanes vectorize for whatever
/// the target has (SSE2, NEON).
#[derive(Clone, Copy)]
pub(crate) struct Lanes([f32; 8]);

impl Lanes {
    #[inline(always)]
    fn zip(self, b: Self, f: impl Fn(f32, f32) -> f32) -> Self {
        let mut out = self.0;
        for (o, b) in out.iter_mut().zip(b.0) {
            *o = f(*o, b);
        }
        Self(out)
    }
}

impl Vector for Lanes {
    const LANES: usize = 8;

    #[inline(always)]
    unsafe fn load(src: *const f32) -> Self {
        // SAFETY: the caller's contract.
        Self(unsafe { src.cast::<[f32; 8]>().read_unaligned() })
    }

    #[inline(always)]
    unsafe fn splat(x: f32) -> Self {
        Self([x; 8])
    }

    #[inline(always)]
    unsafe fn store(self, dst: *mut f32) {
        // SAFETY: the caller's contract.
        unsafe { dst.cast::<[f32; 8]>().write_unaligned(self.0) }
    }

    #[inline(always)]
    fn add(self, b: Self) -> Self {
        self.zip(b, |a, b| a + b)
    }

    #[inline(always)]
    fn sub(self, b: Self) -> Self {
        self.zip(b, |a, b| a - b)
    }

    #[inline(always)]
    fn mul(self, b: Self) -> Self {
        self.zip(b, |a, b| a * b)
    }

    #[inline(always)]
    fn max(self, b: Self) -> Self {
        self.zip(b, <f32 as Vector>::max)
    }

    #[inline(always)]
    fn min(self, b: Self) -> Self {
        self.zip(b, <f32 as Vector>::min)
    }
}

#[cfg(target_arch = "x86_64")]
pub(crate) use x86::{Avx2, Avx512};

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    use super::Vector;

    /// Implements [`Vector`] for `$name`, a wrapper of `$reg` with `$lanes` lanes, by the
    /// intrinsics named after it. Every method is inlined into the `simd_dispatch!` variant
    /// compiled for the features, where the intrinsics inline in turn.
    macro_rules! vector {
        ($name:ident, $reg:ty, $lanes:literal, $load:ident, $store:ident, $set1:ident,
         $add:ident, $sub:ident, $mul:ident, $max:ident, $min:ident) => {
            #[derive(Clone, Copy)]
            pub(crate) struct $name($reg);

            impl Vector for $name {
                const LANES: usize = $lanes;

                #[inline(always)]
                unsafe fn load(src: *const f32) -> Self {
                    // SAFETY: the caller's contract.
                    Self(unsafe { $load(src) })
                }

                #[inline(always)]
                unsafe fn splat(x: f32) -> Self {
                    // SAFETY: the caller's contract.
                    Self(unsafe { $set1(x) })
                }

                #[inline(always)]
                unsafe fn store(self, dst: *mut f32) {
                    // SAFETY: the caller's contract; a vector exists only where the CPU has
                    // its features (see the module docs).
                    unsafe { $store(dst, self.0) }
                }

                #[inline(always)]
                fn add(self, b: Self) -> Self {
                    // SAFETY: a vector exists only where the CPU has its features.
                    Self(unsafe { $add(self.0, b.0) })
                }

                #[inline(always)]
                fn sub(self, b: Self) -> Self {
                    // SAFETY: a vector exists only where the CPU has its features.
                    Self(unsafe { $sub(self.0, b.0) })
                }

                #[inline(always)]
                fn mul(self, b: Self) -> Self {
                    // SAFETY: a vector exists only where the CPU has its features.
                    Self(unsafe { $mul(self.0, b.0) })
                }

                #[inline(always)]
                fn max(self, b: Self) -> Self {
                    // SAFETY: a vector exists only where the CPU has its features. `maxps` returns its second operand where either
                    // is NaN.
                    Self(unsafe { $max(self.0, b.0) })
                }

                #[inline(always)]
                fn min(self, b: Self) -> Self {
                    // SAFETY: a vector exists only where the CPU has its features. `minps`
                    // returns its second operand where either is NaN.
                    Self(unsafe { $min(self.0, b.0) })
                }
            }
        };
    }

    vector!(
        Avx512,
        __m512,
        16,
        _mm512_loadu_ps,
        _mm512_storeu_ps,
        _mm512_set1_ps,
        _mm512_add_ps,
        _mm512_sub_ps,
        _mm512_mul_ps,
        _mm512_max_ps,
        _mm512_min_ps
    );
    vector!(
        Avx2,
        __m256,
        8,
        _mm256_loadu_ps,
        _mm256_storeu_ps,
        _mm256_set1_ps,
        _mm256_add_ps,
        _mm256_sub_ps,
        _mm256_mul_ps,
        _mm256_max_ps,
        _mm256_min_ps
    );
}

#[cfg(target_arch = "aarch64")]
pub(crate) use arm::Neon;

#[cfg(target_arch = "aarch64")]
mod arm {
    use std::arch::aarch64::*;

    use super::Vector;

    /// One NEON register of four lanes.
    #[derive(Clone, Copy)]
    pub(crate) struct Neon(float32x4_t);

    impl Vector for Neon {
        const LANES: usize = 4;

        #[inline(always)]
        unsafe fn load(src: *const f32) -> Self {
            // SAFETY: the caller's contract.
            Self(unsafe { vld1q_f32(src) })
        }

        #[inline(always)]
        unsafe fn splat(x: f32) -> Self {
            // SAFETY: every aarch64 CPU has NEON.
            Self(unsafe { vdupq_n_f32(x) })
        }

        #[inline(always)]
        unsafe fn store(self, dst: *mut f32) {
            // SAFETY: the caller's contract.
            unsafe { vst1q_f32(dst, self.0) }
        }

        #[inline(always)]
        fn add(self, b: Self) -> Self {
            // SAFETY: every aarch64 CPU has NEON.
            Self(unsafe { vaddq_f32(self.0, b.0) })
        }

        #[inline(always)]
        fn sub(self, b: Self) -> Self {
            // SAFETY: every aarch64 CPU has NEON.
            Self(unsafe { vsubq_f32(self.0, b.0) })
        }

        #[inline(always)]
        fn mul(self, b: Self) -> Self {
            // SAFETY: every aarch64 CPU has NEON.
            Self(unsafe { vmulq_f32(self.0, b.0) })
        }

        /// `fmax` would differ from `f32`'s `max` on NaN and on zeros of both signs (it takes
        /// +0 over −0 whichever comes first): a comparison and a select give `f32`'s bits.
        #[inline(always)]
        fn max(self, b: Self) -> Self {
            // SAFETY: every aarch64 CPU has NEON.
            Self(unsafe { vbslq_f32(vcgtq_f32(self.0, b.0), self.0, b.0) })
        }

        /// As `max`: a comparison and a select give `f32`'s bits.
        #[inline(always)]
        fn min(self, b: Self) -> Self {
            // SAFETY: every aarch64 CPU has NEON.
            Self(unsafe { vbslq_f32(vcltq_f32(self.0, b.0), self.0, b.0) })
        }
    }
}

/// `V`'s add, sub, mul and max of each lane of `a` and `b`, operation by operation: for the
/// tests, and for the check of the kinds on an emulated CPU (`model/emulation/`).
///
/// # Safety
/// The CPU has `V`'s features.
#[cfg(any(test, feature = "emulation"))]
#[inline(always)]
pub(crate) unsafe fn lane_ops<V: Vector>(a: &[f32; 16], b: &[f32; 16]) -> [[f32; 16]; 4] {
    let mut out = [[0f32; 16]; 4];
    for start in (0..16).step_by(V::LANES) {
        // SAFETY: the caller's contract; start + LANES ≤ 16, and 16 is a multiple of LANES.
        let (x, y) = unsafe { (V::load(a[start..].as_ptr()), V::load(b[start..].as_ptr())) };
        for (op, v) in [x.add(y), x.sub(y), x.mul(y), x.max(y)]
            .into_iter()
            .enumerate()
        {
            // SAFETY: start + LANES ≤ 16.
            unsafe { v.store(out[op][start..].as_mut_ptr()) };
        }
    }
    out
}

/// [`lane_ops`] on NEON registers.
#[cfg(all(target_arch = "aarch64", any(test, feature = "emulation")))]
pub(crate) fn lane_ops_neon(a: &[f32; 16], b: &[f32; 16]) -> [[f32; 16]; 4] {
    // SAFETY: every aarch64 CPU has NEON.
    unsafe { lane_ops::<Neon>(a, b) }
}

/// [`lane_ops`] on one AVX-512 register.
///
/// # Safety
/// The CPU has AVX-512.
#[cfg(all(target_arch = "x86_64", any(test, feature = "emulation")))]
#[target_feature(enable = "avx512f")]
pub(crate) unsafe fn lane_ops_avx512(a: &[f32; 16], b: &[f32; 16]) -> [[f32; 16]; 4] {
    // SAFETY: the caller's contract.
    unsafe { lane_ops::<Avx512>(a, b) }
}

/// [`lane_ops`] on AVX2 registers.
///
/// # Safety
/// The CPU has AVX2 and FMA.
#[cfg(all(target_arch = "x86_64", any(test, feature = "emulation")))]
#[target_feature(enable = "avx2,fma")]
pub(crate) unsafe fn lane_ops_avx2(a: &[f32; 16], b: &[f32; 16]) -> [[f32; 16]; 4] {
    // SAFETY: the caller's contract.
    unsafe { lane_ops::<Avx2>(a, b) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_kind_computes_what_f32_does_in_each_lane() {
        let a: [f32; 16] = std::array::from_fn(|i| (i as f32 - 7.5) / 3.0);
        let b: [f32; 16] = std::array::from_fn(|i| (5.0 - i as f32) * 0.7);
        let bits = |ops: [[f32; 16]; 4]| ops.map(|op| op.map(f32::to_bits));
        // SAFETY: f32 and Lanes need no features.
        let (want, lanes) = unsafe { (lane_ops::<f32>(&a, &b), lane_ops::<Lanes>(&a, &b)) };
        assert_eq!(bits(lanes), bits(want), "eight portable lanes");
        #[cfg(target_arch = "aarch64")]
        assert_eq!(bits(lane_ops_neon(&a, &b)), bits(want), "NEON");
        #[cfg(target_arch = "x86_64")]
        {
            if crate::cpu::avx2_fma() {
                // SAFETY: the CPU has AVX2 and FMA.
                assert_eq!(bits(unsafe { lane_ops_avx2(&a, &b) }), bits(want), "AVX2");
            }
            // (model/emulation/ checks AVX-512 on an emulated CPU where this one lacks it.)
            if crate::cpu::avx512f() {
                // SAFETY: the CPU has AVX-512.
                assert_eq!(
                    bits(unsafe { lane_ops_avx512(&a, &b) }),
                    bits(want),
                    "AVX-512"
                );
            }
        }
    }

    /// `min` as `f32`'s `if a < b { a } else { b }` on every kind: the second of zeros of both
    /// signs and where either is NaN, the smaller of numbers (what the depthwise kernel's clamp
    /// at 6 relies on).
    #[test]
    fn every_kind_takes_f32s_min() {
        #[inline(always)]
        unsafe fn mins<V: Vector>(a: &[f32; 16], b: &[f32; 16]) -> [u32; 16] {
            let mut out = [0f32; 16];
            for at in (0..16).step_by(V::LANES) {
                // SAFETY: the caller's contract; at + LANES ≤ 16.
                unsafe {
                    let v = V::load(a[at..].as_ptr()).min(V::load(b[at..].as_ptr()));
                    v.store(out[at..].as_mut_ptr());
                }
            }
            out.map(f32::to_bits)
        }
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma")]
        unsafe fn avx2(a: &[f32; 16], b: &[f32; 16]) -> [u32; 16] {
            // SAFETY: forwarded.
            unsafe { mins::<Avx2>(a, b) }
        }
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx512f")]
        unsafe fn avx512(a: &[f32; 16], b: &[f32; 16]) -> [u32; 16] {
            // SAFETY: forwarded.
            unsafe { mins::<Avx512>(a, b) }
        }
        let (nan, inf) = (f32::NAN, f32::INFINITY);
        let pairs = [
            (-0.0, 0.0),
            (0.0, -0.0),
            (nan, 6.0),
            (7.5, nan),
            (inf, 6.0),
            (-inf, 6.0),
            (5.0, 6.0),
            (6.5, 6.0),
        ];
        let a: [f32; 16] = std::array::from_fn(|i| pairs[i % 8].0);
        let b: [f32; 16] = std::array::from_fn(|i| pairs[i % 8].1);
        // SAFETY: f32 and Lanes need no features.
        let want = unsafe { mins::<f32>(&a, &b) };
        let by_hand = [0.0, -0.0, 6.0, nan, 6.0, -inf, 5.0, 6.0];
        for (i, (&got, want)) in want.iter().zip(by_hand).enumerate() {
            assert_eq!(f32::from_bits(got).to_bits(), want.to_bits(), "pair {i}");
        }
        // SAFETY: as above.
        assert_eq!(unsafe { mins::<Lanes>(&a, &b) }, want, "lanes");
        #[cfg(target_arch = "aarch64")]
        // SAFETY: every aarch64 CPU has NEON.
        assert_eq!(unsafe { mins::<Neon>(&a, &b) }, want, "NEON");
        #[cfg(target_arch = "x86_64")]
        {
            if crate::cpu::avx2_fma() {
                // SAFETY: the CPU has AVX2 and FMA.
                assert_eq!(unsafe { avx2(&a, &b) }, want, "AVX2");
            }
            if crate::cpu::avx512f() {
                // SAFETY: the CPU has AVX-512.
                assert_eq!(unsafe { avx512(&a, &b) }, want, "AVX-512");
            }
        }
    }

    /// The max of zeros of both signs, of NaN and of infinities in either order: what `f32`'s
    /// `if a > b { a } else { b }` gives, on every kind (`fmax` would take +0 and the NaN).
    #[test]
    fn every_kind_takes_f32s_max_of_signed_zeros_and_nan() {
        let (nan, inf) = (f32::NAN, f32::INFINITY);
        let pairs = [
            (-0.0, 0.0),
            (0.0, -0.0),
            (nan, 1.0),
            (1.0, nan),
            (-inf, -1.0),
            (inf, nan),
            (-0.0, -0.0),
            (2.0, 3.0),
        ];
        let a: [f32; 16] = std::array::from_fn(|i| pairs[i % 8].0);
        let b: [f32; 16] = std::array::from_fn(|i| pairs[i % 8].1);
        let max_bits = |ops: [[f32; 16]; 4]| ops[3].map(f32::to_bits);
        // SAFETY: f32 and Lanes need no features.
        let want = max_bits(unsafe { lane_ops::<f32>(&a, &b) });
        assert_eq!(want[0], 0f32.to_bits(), "-0 > +0 is false: +0, the second");
        assert_eq!(want[1], (-0f32).to_bits());
        assert_eq!(want[2], 1f32.to_bits());
        assert!(f32::from_bits(want[3]).is_nan());
        // SAFETY: as above.
        assert_eq!(
            max_bits(unsafe { lane_ops::<Lanes>(&a, &b) }),
            want,
            "lanes"
        );
        #[cfg(target_arch = "aarch64")]
        assert_eq!(max_bits(lane_ops_neon(&a, &b)), want, "NEON");
        #[cfg(target_arch = "x86_64")]
        if crate::cpu::avx2_fma() {
            // SAFETY: the CPU has AVX2 and FMA.
            assert_eq!(max_bits(unsafe { lane_ops_avx2(&a, &b) }), want, "AVX2");
        }
    }
}
