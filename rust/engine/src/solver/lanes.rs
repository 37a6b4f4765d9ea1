//! Lanes: the arithmetic one contact update is made of, for one contact (`f64`) or four
//! contacts side by side ([`F64x4`], one AVX2 register). The contact law and the update are
//! written once over [`Lane`], so the scalar sweep and the blocked sweep are the same lines and
//! compute the same operations in the same order.
//!
//! Why bit-identity holds: every helper is one IEEE-754 operation per lane (add, sub, mul,
//! sign-bit and/or/xor, ordered compare, blend), rounding exactly as the scalar operator does;
//! nothing is fused (no FMA: Rust never contracts `a * b + c`, and the AVX2 helpers call the
//! separate mul and add instructions). Helpers are `#[inline(always)]` so that, inlined into the
//! `#[target_feature(enable = "avx2")]` sweep, the intrinsics inline too and no call remains.

use std::ops::{Add, Mul, Neg, Sub};

/// One value per contact of a lane group; `Mask` is the result of a comparison, per lane.
pub(super) trait Lane:
    Copy + Add<Output = Self> + Sub<Output = Self> + Mul<Output = Self> + Neg<Output = Self>
{
    type Mask: Copy;
    /// The lanes in contact order, for sums that must be added one contact at a time.
    type Array: AsRef<[f64]>;

    fn splat(v: f64) -> Self;
    fn abs(self) -> Self;
    /// |self| with the sign of `sign`.
    fn copysign(self, sign: Self) -> Self;
    /// self < other, false where either is NaN.
    fn lt(self, other: Self) -> Self::Mask;
    /// self > other, false where either is NaN.
    fn gt(self, other: Self) -> Self::Mask;
    /// `if_true` where `mask` holds, else `if_false`.
    fn select(mask: Self::Mask, if_true: Self, if_false: Self) -> Self;
    /// `self` where `mask` holds, else +0 (one AND in a register, cheaper than a blend).
    fn masked(self, mask: Self::Mask) -> Self;
    fn to_array(self) -> Self::Array;
}

impl Lane for f64 {
    type Mask = bool;
    type Array = [f64; 1];

    #[inline(always)]
    fn splat(v: f64) -> Self {
        v
    }
    #[inline(always)]
    fn abs(self) -> Self {
        f64::abs(self)
    }
    #[inline(always)]
    fn copysign(self, sign: Self) -> Self {
        f64::copysign(self, sign)
    }
    #[inline(always)]
    fn lt(self, other: Self) -> bool {
        self < other
    }
    #[inline(always)]
    fn gt(self, other: Self) -> bool {
        self > other
    }
    #[inline(always)]
    fn select(mask: bool, if_true: Self, if_false: Self) -> Self {
        if mask {
            if_true
        } else {
            if_false
        }
    }
    #[inline(always)]
    fn masked(self, mask: bool) -> Self {
        if mask {
            self
        } else {
            0.0
        }
    }
    #[inline(always)]
    fn to_array(self) -> [f64; 1] {
        [self]
    }
}

#[cfg(target_arch = "x86_64")]
pub(super) use avx2::{F64x4, F64x4x2};

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::Lane;
    use std::arch::x86_64::*;
    use std::ops::{Add, Mul, Neg, Sub};

    /// Four f64 lanes in one 256-bit register.
    ///
    /// Only values made inside an AVX2 context exist (the blocked sweep, entered after
    /// `is_x86_feature_detected!("avx2")`), which is what makes the intrinsic calls below sound.
    #[derive(Clone, Copy, Debug)]
    #[repr(transparent)]
    pub(in crate::solver) struct F64x4(__m256d);

    /// The sign bit of every lane: −0.0.
    #[inline(always)]
    fn sign_bit() -> __m256d {
        unsafe { _mm256_set1_pd(-0.0) }
    }

    impl F64x4 {
        /// Four aligned f64 (a lane array of a contact block, or one body record).
        #[inline(always)]
        pub(in crate::solver) fn load(a: &[f64; 4]) -> Self {
            // `[f64; 4]` fields of the blocks and bodies are 32-byte aligned (repr(align(32))).
            debug_assert!((a.as_ptr() as usize).is_multiple_of(32));
            Self(unsafe { _mm256_load_pd(a.as_ptr()) })
        }

        #[inline(always)]
        pub(in crate::solver) fn store(self, a: &mut [f64; 4]) {
            debug_assert!((a.as_ptr() as usize).is_multiple_of(32));
            unsafe { _mm256_store_pd(a.as_mut_ptr(), self.0) }
        }

        /// Rows ↔ columns of a 4 × 4 block: four body records (vx, vy, ω, pad) become the
        /// vx, vy, ω and pad lanes of four contacts, and back.
        #[inline(always)]
        pub(in crate::solver) fn transpose(r: [Self; 4]) -> [Self; 4] {
            unsafe {
                let t0 = _mm256_unpacklo_pd(r[0].0, r[1].0);
                let t1 = _mm256_unpackhi_pd(r[0].0, r[1].0);
                let t2 = _mm256_unpacklo_pd(r[2].0, r[3].0);
                let t3 = _mm256_unpackhi_pd(r[2].0, r[3].0);
                [
                    Self(_mm256_permute2f128_pd::<0x20>(t0, t2)),
                    Self(_mm256_permute2f128_pd::<0x20>(t1, t3)),
                    Self(_mm256_permute2f128_pd::<0x31>(t0, t2)),
                    Self(_mm256_permute2f128_pd::<0x31>(t1, t3)),
                ]
            }
        }
    }

    impl Add for F64x4 {
        type Output = Self;
        #[inline(always)]
        fn add(self, other: Self) -> Self {
            Self(unsafe { _mm256_add_pd(self.0, other.0) })
        }
    }

    impl Sub for F64x4 {
        type Output = Self;
        #[inline(always)]
        fn sub(self, other: Self) -> Self {
            Self(unsafe { _mm256_sub_pd(self.0, other.0) })
        }
    }

    impl Mul for F64x4 {
        type Output = Self;
        #[inline(always)]
        fn mul(self, other: Self) -> Self {
            Self(unsafe { _mm256_mul_pd(self.0, other.0) })
        }
    }

    impl Neg for F64x4 {
        type Output = Self;
        /// Flips the sign bit, as scalar negation does.
        #[inline(always)]
        fn neg(self) -> Self {
            Self(unsafe { _mm256_xor_pd(self.0, sign_bit()) })
        }
    }

    /// Two blocks' lanes side by side: lanes 0–3 are the first block's, 4–7 the second's, in
    /// contact order. Each operation is the [`F64x4`] one on either half, written one after the
    /// other, so the two blocks' updates are interleaved instruction by instruction: one block's
    /// update is a chain of ~70 cycles of latency, longer than the ~25 cycles its instructions
    /// need, and the out-of-order window (~1 block of instructions) cannot reach far enough
    /// ahead to overlap two blocks written one after the other.
    #[derive(Clone, Copy, Debug)]
    pub(in crate::solver) struct F64x4x2(pub(in crate::solver) F64x4, pub(in crate::solver) F64x4);

    impl Add for F64x4x2 {
        type Output = Self;
        #[inline(always)]
        fn add(self, other: Self) -> Self {
            Self(self.0 + other.0, self.1 + other.1)
        }
    }

    impl Sub for F64x4x2 {
        type Output = Self;
        #[inline(always)]
        fn sub(self, other: Self) -> Self {
            Self(self.0 - other.0, self.1 - other.1)
        }
    }

    impl Mul for F64x4x2 {
        type Output = Self;
        #[inline(always)]
        fn mul(self, other: Self) -> Self {
            Self(self.0 * other.0, self.1 * other.1)
        }
    }

    impl Neg for F64x4x2 {
        type Output = Self;
        #[inline(always)]
        fn neg(self) -> Self {
            Self(-self.0, -self.1)
        }
    }

    impl Lane for F64x4x2 {
        type Mask = (__m256d, __m256d);
        type Array = [f64; 8];

        #[inline(always)]
        fn splat(v: f64) -> Self {
            Self(F64x4::splat(v), F64x4::splat(v))
        }
        #[inline(always)]
        fn abs(self) -> Self {
            Self(self.0.abs(), self.1.abs())
        }
        #[inline(always)]
        fn copysign(self, sign: Self) -> Self {
            Self(self.0.copysign(sign.0), self.1.copysign(sign.1))
        }
        #[inline(always)]
        fn lt(self, other: Self) -> Self::Mask {
            (self.0.lt(other.0), self.1.lt(other.1))
        }
        #[inline(always)]
        fn gt(self, other: Self) -> Self::Mask {
            (self.0.gt(other.0), self.1.gt(other.1))
        }
        #[inline(always)]
        fn select(mask: Self::Mask, if_true: Self, if_false: Self) -> Self {
            Self(
                F64x4::select(mask.0, if_true.0, if_false.0),
                F64x4::select(mask.1, if_true.1, if_false.1),
            )
        }
        #[inline(always)]
        fn masked(self, mask: Self::Mask) -> Self {
            Self(self.0.masked(mask.0), self.1.masked(mask.1))
        }
        #[inline(always)]
        fn to_array(self) -> [f64; 8] {
            let (a, b) = (self.0.to_array(), self.1.to_array());
            [a[0], a[1], a[2], a[3], b[0], b[1], b[2], b[3]]
        }
    }

    impl Lane for F64x4 {
        type Mask = __m256d;
        type Array = [f64; 4];

        #[inline(always)]
        fn splat(v: f64) -> Self {
            Self(unsafe { _mm256_set1_pd(v) })
        }
        #[inline(always)]
        fn abs(self) -> Self {
            Self(unsafe { _mm256_andnot_pd(sign_bit(), self.0) })
        }
        #[inline(always)]
        fn copysign(self, sign: Self) -> Self {
            unsafe {
                let magnitude = _mm256_andnot_pd(sign_bit(), self.0);
                Self(_mm256_or_pd(magnitude, _mm256_and_pd(sign_bit(), sign.0)))
            }
        }
        #[inline(always)]
        fn lt(self, other: Self) -> __m256d {
            unsafe { _mm256_cmp_pd::<_CMP_LT_OQ>(self.0, other.0) }
        }
        #[inline(always)]
        fn gt(self, other: Self) -> __m256d {
            unsafe { _mm256_cmp_pd::<_CMP_GT_OQ>(self.0, other.0) }
        }
        #[inline(always)]
        fn select(mask: __m256d, if_true: Self, if_false: Self) -> Self {
            Self(unsafe { _mm256_blendv_pd(if_false.0, if_true.0, mask) })
        }
        #[inline(always)]
        fn masked(self, mask: __m256d) -> Self {
            Self(unsafe { _mm256_and_pd(mask, self.0) })
        }
        #[inline(always)]
        fn to_array(self) -> [f64; 4] {
            let mut a = [0.0; 4];
            unsafe { _mm256_storeu_pd(a.as_mut_ptr(), self.0) };
            a
        }
    }
}
