//! The transcendental functions of the inner loop, inlined. The libm calls cost more than the
//! rest of a servo step together; these agree with them to a few units in the last place
//! (tested below), which is far inside any physical parameter's uncertainty, and they are as
//! deterministic.

/// 1.5·2^52: adding it rounds to the nearest integer, which then sits in the low bits (in
/// that binade one unit is one ulp). `f64::round` is a library call on baseline x86-64.
const SHIFTER: f64 = 6_755_399_441_055_744.0;

const LN2_HI: f64 = 6.931_471_803_691_238_2e-1;
const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;

/// `2^(j/256)`, j = 0..255, correctly rounded.
#[rustfmt::skip]
const EXP2_TABLE: [u64; 256] = [
    0x3ff0000000000000, 0x3ff00b1afa5abcbf, 0x3ff0163da9fb3335, 0x3ff02168143b0281,
    0x3ff02c9a3e778061, 0x3ff037d42e11bbcc, 0x3ff04315e86e7f85, 0x3ff04e5f72f654b1,
    0x3ff059b0d3158574, 0x3ff0650a0e3c1f89, 0x3ff0706b29ddf6de, 0x3ff07bd42b72a836,
    0x3ff0874518759bc8, 0x3ff092bdf66607e0, 0x3ff09e3ecac6f383, 0x3ff0a9c79b1f3919,
    0x3ff0b5586cf9890f, 0x3ff0c0f145e46c85, 0x3ff0cc922b7247f7, 0x3ff0d83b23395dec,
    0x3ff0e3ec32d3d1a2, 0x3ff0efa55fdfa9c5, 0x3ff0fb66affed31b, 0x3ff1073028d7233e,
    0x3ff11301d0125b51, 0x3ff11edbab5e2ab6, 0x3ff12abdc06c31cc, 0x3ff136a814f204ab,
    0x3ff1429aaea92de0, 0x3ff14e95934f312e, 0x3ff15a98c8a58e51, 0x3ff166a45471c3c2,
    0x3ff172b83c7d517b, 0x3ff17ed48695bbc0, 0x3ff18af9388c8dea, 0x3ff1972658375d2f,
    0x3ff1a35beb6fcb75, 0x3ff1af99f8138a1c, 0x3ff1bbe084045cd4, 0x3ff1c82f95281c6b,
    0x3ff1d4873168b9aa, 0x3ff1e0e75eb44027, 0x3ff1ed5022fcd91d, 0x3ff1f9c18438ce4d,
    0x3ff2063b88628cd6, 0x3ff212be3578a819, 0x3ff21f49917ddc96, 0x3ff22bdda27912d1,
    0x3ff2387a6e756238, 0x3ff2451ffb82140a, 0x3ff251ce4fb2a63f, 0x3ff25e85711ece75,
    0x3ff26b4565e27cdd, 0x3ff2780e341ddf29, 0x3ff284dfe1f56381, 0x3ff291ba7591bb70,
    0x3ff29e9df51fdee1, 0x3ff2ab8a66d10f13, 0x3ff2b87fd0dad990, 0x3ff2c57e39771b2f,
    0x3ff2d285a6e4030b, 0x3ff2df961f641589, 0x3ff2ecafa93e2f56, 0x3ff2f9d24abd886b,
    0x3ff306fe0a31b715, 0x3ff31432edeeb2fd, 0x3ff32170fc4cd831, 0x3ff32eb83ba8ea32,
    0x3ff33c08b26416ff, 0x3ff3496266e3fa2d, 0x3ff356c55f929ff1, 0x3ff36431a2de883b,
    0x3ff371a7373aa9cb, 0x3ff37f26231e754a, 0x3ff38cae6d05d866, 0x3ff39a401b7140ef,
    0x3ff3a7db34e59ff7, 0x3ff3b57fbfec6cf4, 0x3ff3c32dc313a8e5, 0x3ff3d0e544ede173,
    0x3ff3dea64c123422, 0x3ff3ec70df1c5175, 0x3ff3fa4504ac801c, 0x3ff40822c367a024,
    0x3ff4160a21f72e2a, 0x3ff423fb2709468a, 0x3ff431f5d950a897, 0x3ff43ffa3f84b9d4,
    0x3ff44e086061892d, 0x3ff45c2042a7d232, 0x3ff46a41ed1d0057, 0x3ff4786d668b3237,
    0x3ff486a2b5c13cd0, 0x3ff494e1e192aed2, 0x3ff4a32af0d7d3de, 0x3ff4b17dea6db7d7,
    0x3ff4bfdad5362a27, 0x3ff4ce41b817c114, 0x3ff4dcb299fddd0d, 0x3ff4eb2d81d8abff,
    0x3ff4f9b2769d2ca7, 0x3ff508417f4531ee, 0x3ff516daa2cf6642, 0x3ff5257de83f4eef,
    0x3ff5342b569d4f82, 0x3ff542e2f4f6ad27, 0x3ff551a4ca5d920f, 0x3ff56070dde910d2,
    0x3ff56f4736b527da, 0x3ff57e27dbe2c4cf, 0x3ff58d12d497c7fd, 0x3ff59c0827ff07cc,
    0x3ff5ab07dd485429, 0x3ff5ba11fba87a03, 0x3ff5c9268a5946b7, 0x3ff5d84590998b93,
    0x3ff5e76f15ad2148, 0x3ff5f6a320dceb71, 0x3ff605e1b976dc09, 0x3ff6152ae6cdf6f4,
    0x3ff6247eb03a5585, 0x3ff633dd1d1929fd, 0x3ff6434634ccc320, 0x3ff652b9febc8fb7,
    0x3ff6623882552225, 0x3ff671c1c70833f6, 0x3ff68155d44ca973, 0x3ff690f4b19e9538,
    0x3ff6a09e667f3bcd, 0x3ff6b052fa75173e, 0x3ff6c012750bdabf, 0x3ff6cfdcddd47645,
    0x3ff6dfb23c651a2f, 0x3ff6ef9298593ae5, 0x3ff6ff7df9519484, 0x3ff70f7466f42e87,
    0x3ff71f75e8ec5f74, 0x3ff72f8286ead08a, 0x3ff73f9a48a58174, 0x3ff74fbd35d7cbfd,
    0x3ff75feb564267c9, 0x3ff77024b1ab6e09, 0x3ff780694fde5d3f, 0x3ff790b938ac1cf6,
    0x3ff7a11473eb0187, 0x3ff7b17b0976cfdb, 0x3ff7c1ed0130c132, 0x3ff7d26a62ff86f0,
    0x3ff7e2f336cf4e62, 0x3ff7f3878491c491, 0x3ff80427543e1a12, 0x3ff814d2add106d9,
    0x3ff82589994cce13, 0x3ff8364c1eb941f7, 0x3ff8471a4623c7ad, 0x3ff857f4179f5b21,
    0x3ff868d99b4492ed, 0x3ff879cad931a436, 0x3ff88ac7d98a6699, 0x3ff89bd0a478580f,
    0x3ff8ace5422aa0db, 0x3ff8be05bad61778, 0x3ff8cf3216b5448c, 0x3ff8e06a5e0866d9,
    0x3ff8f1ae99157736, 0x3ff902fed0282c8a, 0x3ff9145b0b91ffc6, 0x3ff925c353aa2fe2,
    0x3ff93737b0cdc5e5, 0x3ff948b82b5f98e5, 0x3ff95a44cbc8520f, 0x3ff96bdd9a7670b3,
    0x3ff97d829fde4e50, 0x3ff98f33e47a22a2, 0x3ff9a0f170ca07ba, 0x3ff9b2bb4d53fe0d,
    0x3ff9c49182a3f090, 0x3ff9d674194bb8d5, 0x3ff9e86319e32323, 0x3ff9fa5e8d07f29e,
    0x3ffa0c667b5de565, 0x3ffa1e7aed8eb8bb, 0x3ffa309bec4a2d33, 0x3ffa42c980460ad8,
    0x3ffa5503b23e255d, 0x3ffa674a8af46052, 0x3ffa799e1330b358, 0x3ffa8bfe53c12e59,
    0x3ffa9e6b5579fdbf, 0x3ffab0e521356eba, 0x3ffac36bbfd3f37a, 0x3ffad5ff3a3c2774,
    0x3ffae89f995ad3ad, 0x3ffafb4ce622f2ff, 0x3ffb0e07298db666, 0x3ffb20ce6c9a8952,
    0x3ffb33a2b84f15fb, 0x3ffb468415b749b1, 0x3ffb59728de5593a, 0x3ffb6c6e29f1c52a,
    0x3ffb7f76f2fb5e47, 0x3ffb928cf22749e4, 0x3ffba5b030a1064a, 0x3ffbb8e0b79a6f1f,
    0x3ffbcc1e904bc1d2, 0x3ffbdf69c3f3a207, 0x3ffbf2c25bd71e09, 0x3ffc06286141b33d,
    0x3ffc199bdd85529c, 0x3ffc2d1cd9fa652c, 0x3ffc40ab5fffd07a, 0x3ffc544778fafb22,
    0x3ffc67f12e57d14b, 0x3ffc7ba88988c933, 0x3ffc8f6d9406e7b5, 0x3ffca3405751c4db,
    0x3ffcb720dcef9069, 0x3ffccb0f2e6d1675, 0x3ffcdf0b555dc3fa, 0x3ffcf3155b5bab74,
    0x3ffd072d4a07897c, 0x3ffd1b532b08c968, 0x3ffd2f87080d89f2, 0x3ffd43c8eacaa1d6,
    0x3ffd5818dcfba487, 0x3ffd6c76e862e6d3, 0x3ffd80e316c98398, 0x3ffd955d71ff6075,
    0x3ffda9e603db3285, 0x3ffdbe7cd63a8315, 0x3ffdd321f301b460, 0x3ffde7d5641c0658,
    0x3ffdfc97337b9b5f, 0x3ffe11676b197d17, 0x3ffe264614f5a129, 0x3ffe3b333b16ee12,
    0x3ffe502ee78b3ff6, 0x3ffe653924676d76, 0x3ffe7a51fbc74c83, 0x3ffe8f7977cdb740,
    0x3ffea4afa2a490da, 0x3ffeb9f4867cca6e, 0x3ffecf482d8e67f1, 0x3ffee4aaa2188510,
    0x3ffefa1bee615a27, 0x3fff0f9c1cb6412a, 0x3fff252b376bba97, 0x3fff3ac948dd7274,
    0x3fff50765b6e4540, 0x3fff6632798844f8, 0x3fff7bfdad9cbe14, 0x3fff91d802243c89,
    0x3fffa7c1819e90d8, 0x3fffbdba3692d514, 0x3fffd3c22b8f71f1, 0x3fffe9d96b2a23d9,
];

/// `e^x`; flushes results below 1e-307 to 0.
#[inline]
pub fn exp(x: f64) -> f64 {
    if x < -707.0 {
        return 0.0;
    }
    if x > 709.0 {
        return f64::INFINITY;
    }
    exp_in_range(x)
}

/// `e^x` for -707 ≤ x ≤ 709, unchecked.
///
/// `x = (256·n + j)·ln2/256 + r` with |r| ≤ ln2/512, so `e^x = 2^n · 2^(j/256) · e^r`,
/// and `e^r` is a degree-4 series (error below 4e-17) in Estrin's form: the servo step
/// is latency-bound, and this keeps the dependency chain short.
#[inline]
fn exp_in_range(x: f64) -> f64 {
    // Round to nearest by the SHIFTER trick (cheaper than the rest of this function).
    let shifted = x * (256.0 * std::f64::consts::LOG2_E) + SHIFTER;
    let k = shifted - SHIFTER;
    let r = (x - k * (LN2_HI / 256.0)) - k * (LN2_LO / 256.0);
    // In the binade of SHIFTER one unit is one ulp, so the integer is in the low bits.
    let k = shifted.to_bits() as i64 - SHIFTER.to_bits() as i64;
    let j = (k & 255) as usize;
    // 2^n with n = k >> 8, built as ((n + 1023) << 8) << 44 from k + 1023·256, which is
    // positive over the whole range: logical operations only, which vector units have.
    let scale = (((k + 1023 * 256) as u64) & !255) << 44;
    let r2 = r * r;
    let p = (1.0 + r) + r2 * ((0.5 + r * (1.0 / 6.0)) + r2 * (1.0 / 24.0));
    p * f64::from_bits(EXP2_TABLE[j]) * f64::from_bits(scale)
}

/// `tanh(x)`.
#[inline]
pub fn tanh(x: f64) -> f64 {
    let a = x.abs();
    let t = if a > 20.0 {
        1.0
    } else if a < 0.05 {
        // Odd Taylor series; the first omitted term is below 1e-17 relative here.
        let a2 = a * a;
        let mut p = -1382.0 / 155_925.0;
        p = p * a2 + 62.0 / 2835.0;
        p = p * a2 - 17.0 / 315.0;
        p = p * a2 + 2.0 / 15.0;
        p = p * a2 - 1.0 / 3.0;
        a + a * a2 * p
    } else {
        let e = exp_in_range(-2.0 * a); // 0.05 ≤ a ≤ 20: in range
        (1.0 - e) / (1.0 + e)
    };
    t.copysign(x)
}

/// `sin(x)`: a series on |x| ≤ π/4 (pitch and yaw never leave it); beyond, reduced by the
/// nearest multiple of π/2 onto that interval (Cody–Waite, π/2 in three parts, exact for
/// |x| < 1e5: a cogging ripple's `n·th` is there), libm beyond that.
#[inline]
pub fn sin(x: f64) -> f64 {
    let a = x.abs();
    if a <= std::f64::consts::FRAC_PI_4 {
        return sin_series(x);
    }
    if a > 1e5 {
        return x.sin();
    }
    // π/2 = P1 + P2 + P3, the first two with 33 significant bits, so k·P1 and k·P2 are exact
    // for |k| < 2^20.
    const P1: f64 = 1.570_796_326_734_125_614_17;
    const P2: f64 = 6.077_100_506_303_965_976_60e-11;
    const P3: f64 = 2.022_266_248_795_950_631_54e-21;
    let shifted = x * std::f64::consts::FRAC_2_PI + SHIFTER;
    let k = shifted - SHIFTER;
    let quadrant = (shifted.to_bits() as i64 - SHIFTER.to_bits() as i64) & 3;
    let r = ((x - k * P1) - k * P2) - k * P3;
    match quadrant {
        0 => sin_series(r),
        1 => cos_series(r),
        2 => -sin_series(r),
        _ => -cos_series(r),
    }
}

/// Taylor series of sin on |x| ≤ π/4; the first omitted term is below 1e-17 relative.
#[inline]
fn sin_series(x: f64) -> f64 {
    let x2 = x * x;
    let mut p = -1.0 / 1_307_674_368_000.0;
    p = p * x2 + 1.0 / 6_227_020_800.0;
    p = p * x2 - 1.0 / 39_916_800.0;
    p = p * x2 + 1.0 / 362_880.0;
    p = p * x2 - 1.0 / 5_040.0;
    p = p * x2 + 1.0 / 120.0;
    p = p * x2 - 1.0 / 6.0;
    x + x * x2 * p
}

/// Taylor series of cos on |x| ≤ π/4, to x^16; the first omitted term is below 3e-18.
#[inline]
fn cos_series(x: f64) -> f64 {
    let x2 = x * x;
    let mut p = 1.0 / 20_922_789_888_000.0;
    p = p * x2 - 1.0 / 87_178_291_200.0;
    p = p * x2 + 1.0 / 479_001_600.0;
    p = p * x2 - 1.0 / 3_628_800.0;
    p = p * x2 + 1.0 / 40_320.0;
    p = p * x2 - 1.0 / 720.0;
    p = p * x2 + 1.0 / 24.0;
    p = p * x2 - 0.5;
    1.0 + x2 * p
}

/// Four values at once for the servo lanes (the rig's four joints stepped side by side), in
/// SIMD registers. Branch-free: every path is computed and the result selected, so no branch
/// depends on the state (velocities cross zero all the time, and a mispredicted branch costs
/// more than the arithmetic it skips). Each gives the same bits as its scalar form above, lane
/// by lane, on every [`Lane`] type (tested below): the same operations in the same order, and
/// no fused multiply-add.
pub(crate) mod lanes {
    use super::{EXP2_TABLE, LN2_HI, LN2_LO, SHIFTER};
    use std::ops::{Add, AddAssign, BitAnd, BitOr, Div, Mul, Neg, Sub, SubAssign};

    /// Four `f64` lanes and what the servo needs of them.
    pub(crate) trait Lane:
        Copy
        + Add<Output = Self>
        + Sub<Output = Self>
        + Mul<Output = Self>
        + Div<Output = Self>
        + Neg<Output = Self>
        + AddAssign
        + SubAssign
        + BitAnd<Output = Self>
        + BitOr<Output = Self>
    {
        fn splat(x: f64) -> Self;
        fn new(lanes: [f64; 4]) -> Self;
        fn to_array(self) -> [f64; 4];
        /// `if mask { t } else { f }`, lane by lane; a mask lane is all ones or all zeros.
        fn select(mask: Self, t: Self, f: Self) -> Self;
        fn gt(self, other: Self) -> Self;
        fn lt(self, other: Self) -> Self;
        fn le(self, other: Self) -> Self;
        /// Every lane of the mask is set.
        fn all(self) -> bool;
        fn abs(self) -> Self;
        fn min(self, other: Self) -> Self;
        fn max(self, other: Self) -> Self;

        /// The integer half of `exp_in_range` from `shifted = x·256·log2(e) + 1.5·2^52`
        /// (in that binade one unit is one ulp, so `k` is in the low bits): the table entry
        /// `2^(j/256)` and the scale `2^n` for `k = 256·n + j`. Lane by lane; a vector unit
        /// with 64-bit integers and gathers does it in registers.
        #[inline(always)]
        fn exp_parts(shifted: Self) -> (Self, Self) {
            let bits = shifted.to_array().map(f64::to_bits);
            let (mut table, mut scale) = ([0.0; 4], [0.0; 4]);
            for i in 0..4 {
                let k = (bits[i] as i64).wrapping_sub(SHIFTER.to_bits() as i64);
                table[i] = f64::from_bits(EXP2_TABLE[(k & 255) as usize]);
                // 2^n with n = k >> 8, built as ((n + 1023) << 8) << 44 from k + 1023·256,
                // which is positive over the whole range: logical operations only.
                scale[i] = f64::from_bits(((k.wrapping_add(1023 * 256) as u64) & !255) << 44);
            }
            (Self::new(table), Self::new(scale))
        }

        /// `sin`'s quadrant from `shifted = x·2/π + 1.5·2^52` as two masks: odd (use the
        /// cosine series) and negative; quadrant 0 where `inside` is set.
        #[inline(always)]
        fn quadrant_masks(shifted: Self, inside: Self) -> (Self, Self) {
            let bits = shifted.to_array().map(f64::to_bits);
            let inside = inside.to_array();
            let (mut odd, mut negative) = ([0.0; 4], [0.0; 4]);
            for i in 0..4 {
                let quadrant = if inside[i].to_bits() != 0 {
                    0
                } else {
                    (bits[i] as i64).wrapping_sub(SHIFTER.to_bits() as i64) & 3
                };
                // All-ones lanes are the masks `select` takes.
                odd[i] = f64::from_bits(if quadrant & 1 == 1 { u64::MAX } else { 0 });
                negative[i] = f64::from_bits(if quadrant & 2 == 2 { u64::MAX } else { 0 });
            }
            (Self::new(odd), Self::new(negative))
        }
    }

    /// Portable: `wide` (two SSE2 registers on any x86-64).
    impl Lane for wide::f64x4 {
        #[inline(always)]
        fn splat(x: f64) -> Self {
            wide::f64x4::splat(x)
        }
        #[inline(always)]
        fn new(lanes: [f64; 4]) -> Self {
            wide::f64x4::new(lanes)
        }
        #[inline(always)]
        fn to_array(self) -> [f64; 4] {
            wide::f64x4::to_array(self)
        }
        #[inline(always)]
        fn select(mask: Self, t: Self, f: Self) -> Self {
            mask.bitselect(t, f)
        }
        #[inline(always)]
        fn gt(self, other: Self) -> Self {
            self.simd_gt(other)
        }
        #[inline(always)]
        fn lt(self, other: Self) -> Self {
            self.simd_lt(other)
        }
        #[inline(always)]
        fn le(self, other: Self) -> Self {
            self.simd_le(other)
        }
        #[inline(always)]
        fn all(self) -> bool {
            wide::f64x4::all(self)
        }
        #[inline(always)]
        fn abs(self) -> Self {
            wide::f64x4::abs(self)
        }
        #[inline(always)]
        fn min(self, other: Self) -> Self {
            wide::f64x4::min(self, other)
        }
        #[inline(always)]
        fn max(self, other: Self) -> Self {
            wide::f64x4::max(self, other)
        }
    }

    /// One AVX register. Only ever built inside a function compiled for AVX2 on a CPU that
    /// has it (`ServoLanes::advance`).
    #[cfg(target_arch = "x86_64")]
    pub(crate) mod avx {
        use std::arch::x86_64::*;
        use std::ops::{Add, AddAssign, BitAnd, BitOr, Div, Mul, Neg, Sub, SubAssign};

        #[derive(Clone, Copy, Debug)]
        pub(crate) struct Avx(__m256d);

        // SAFETY (every `unsafe` below): AVX intrinsics, reached only from code that runs
        // after `is_x86_feature_detected!("avx2")`.
        macro_rules! binary {
            ($trait:ident, $method:ident, $intrinsic:ident) => {
                impl $trait for Avx {
                    type Output = Avx;
                    #[inline(always)]
                    fn $method(self, o: Avx) -> Avx {
                        Avx(unsafe { $intrinsic(self.0, o.0) })
                    }
                }
            };
        }
        binary!(Add, add, _mm256_add_pd);
        binary!(Sub, sub, _mm256_sub_pd);
        binary!(Mul, mul, _mm256_mul_pd);
        binary!(Div, div, _mm256_div_pd);
        binary!(BitAnd, bitand, _mm256_and_pd);
        binary!(BitOr, bitor, _mm256_or_pd);

        impl Neg for Avx {
            type Output = Avx;
            #[inline(always)]
            fn neg(self) -> Avx {
                // Flips the sign bit, as `-x` does.
                Avx(unsafe { _mm256_xor_pd(self.0, _mm256_set1_pd(-0.0)) })
            }
        }
        impl AddAssign for Avx {
            #[inline(always)]
            fn add_assign(&mut self, o: Avx) {
                *self = *self + o;
            }
        }
        impl SubAssign for Avx {
            #[inline(always)]
            fn sub_assign(&mut self, o: Avx) {
                *self = *self - o;
            }
        }

        impl super::Lane for Avx {
            #[inline(always)]
            fn splat(x: f64) -> Self {
                Avx(unsafe { _mm256_set1_pd(x) })
            }
            #[inline(always)]
            fn new(lanes: [f64; 4]) -> Self {
                Avx(unsafe { _mm256_loadu_pd(lanes.as_ptr()) })
            }
            #[inline(always)]
            fn to_array(self) -> [f64; 4] {
                let mut out = [0.0; 4];
                unsafe { _mm256_storeu_pd(out.as_mut_ptr(), self.0) };
                out
            }
            #[inline(always)]
            fn select(mask: Self, t: Self, f: Self) -> Self {
                Avx(unsafe { _mm256_blendv_pd(f.0, t.0, mask.0) })
            }
            #[inline(always)]
            fn gt(self, o: Self) -> Self {
                Avx(unsafe { _mm256_cmp_pd::<_CMP_GT_OQ>(self.0, o.0) })
            }
            #[inline(always)]
            fn lt(self, o: Self) -> Self {
                Avx(unsafe { _mm256_cmp_pd::<_CMP_LT_OQ>(self.0, o.0) })
            }
            #[inline(always)]
            fn le(self, o: Self) -> Self {
                Avx(unsafe { _mm256_cmp_pd::<_CMP_LE_OQ>(self.0, o.0) })
            }
            #[inline(always)]
            fn all(self) -> bool {
                unsafe { _mm256_movemask_pd(self.0) == 0b1111 }
            }
            #[inline(always)]
            fn abs(self) -> Self {
                Avx(unsafe { _mm256_andnot_pd(_mm256_set1_pd(-0.0), self.0) })
            }
            // Where neither is NaN, the same as `f64::min`/`max` and `wide`'s.
            #[inline(always)]
            fn min(self, o: Self) -> Self {
                Avx(unsafe { _mm256_min_pd(self.0, o.0) })
            }
            #[inline(always)]
            fn max(self, o: Self) -> Self {
                Avx(unsafe { _mm256_max_pd(self.0, o.0) })
            }
            // The same integer arithmetic as the lane-by-lane forms, in AVX2 registers.
            #[inline(always)]
            fn exp_parts(shifted: Self) -> (Self, Self) {
                unsafe {
                    let bits = _mm256_castpd_si256(shifted.0);
                    let k =
                        _mm256_sub_epi64(bits, _mm256_set1_epi64x(super::SHIFTER.to_bits() as i64));
                    let j = _mm256_and_si256(k, _mm256_set1_epi64x(255));
                    let table =
                        _mm256_i64gather_pd::<8>(super::EXP2_TABLE.as_ptr() as *const f64, j);
                    let biased = _mm256_add_epi64(k, _mm256_set1_epi64x(1023 * 256));
                    let scale =
                        _mm256_slli_epi64::<44>(_mm256_and_si256(biased, _mm256_set1_epi64x(!255)));
                    (Avx(table), Avx(_mm256_castsi256_pd(scale)))
                }
            }
            #[inline(always)]
            fn quadrant_masks(shifted: Self, inside: Self) -> (Self, Self) {
                unsafe {
                    let k = _mm256_sub_epi64(
                        _mm256_castpd_si256(shifted.0),
                        _mm256_set1_epi64x(super::SHIFTER.to_bits() as i64),
                    );
                    let quadrant = _mm256_andnot_si256(
                        _mm256_castpd_si256(inside.0),
                        _mm256_and_si256(k, _mm256_set1_epi64x(3)),
                    );
                    let bit = |b: i64| {
                        let b = _mm256_set1_epi64x(b);
                        _mm256_castsi256_pd(_mm256_cmpeq_epi64(_mm256_and_si256(quadrant, b), b))
                    };
                    (Avx(bit(1)), Avx(bit(2)))
                }
            }
        }
    }

    #[inline(always)]
    pub(crate) fn splat<L: Lane>(x: f64) -> L {
        L::splat(x)
    }

    /// `clamp(x, -limit, limit)` written as the scalar code writes it (limits may be ∞).
    #[inline(always)]
    pub(crate) fn clamp_symmetric<L: Lane>(x: L, limit: L) -> L {
        let x = L::select(x.gt(limit), limit, x);
        L::select(x.lt(-limit), -limit, x)
    }

    /// `|x|` with the sign of `sign`.
    #[inline(always)]
    pub(crate) fn copysign<L: Lane>(x: L, sign: L) -> L {
        x.abs() | (sign & L::splat(-0.0))
    }

    /// `e^-s` for a decay `s ≥ 0` (NaN-free), as a factor that multiplies a difference: the
    /// argument is clamped at 40, where `e^-40` < 2^-57 already leaves any difference below
    /// half an ulp of what it is added to, so the result is `exp`'s wherever it counts, with
    /// no range checks.
    #[inline(always)]
    pub(crate) fn decay<L: Lane>(s: L) -> L {
        exp_in_range(-(s.min(splat(40.0))))
    }

    /// `e^x` for -707 ≤ x ≤ 709, unchecked; the scalar `exp_in_range` in four lanes (the
    /// table lookup and the exponent bits lane by lane).
    #[inline(always)]
    fn exp_in_range<L: Lane>(x: L) -> L {
        let shifted = x * splat(256.0 * std::f64::consts::LOG2_E) + splat(SHIFTER);
        let k = shifted - splat(SHIFTER);
        let r = (x - k * splat(LN2_HI / 256.0)) - k * splat(LN2_LO / 256.0);
        let (table, scale) = L::exp_parts(shifted);
        let r2 = r * r;
        let p = (splat::<L>(1.0) + r)
            + r2 * ((splat::<L>(0.5) + r * splat(1.0 / 6.0)) + r2 * splat(1.0 / 24.0));
        p * table * scale
    }

    #[inline(always)]
    pub(crate) fn exp<L: Lane>(x: L) -> L {
        let e = exp_in_range(x.max(splat(-707.0)).min(splat(709.0)));
        let e = L::select(x.lt(splat(-707.0)), splat(0.0), e);
        L::select(x.gt(splat(709.0)), splat(f64::INFINITY), e)
    }

    #[inline(always)]
    pub(crate) fn tanh<L: Lane>(x: L) -> L {
        let a = x.abs();
        let a2 = a * a;
        let mut p: L = splat(-1382.0 / 155_925.0);
        p = p * a2 + splat(62.0 / 2835.0);
        p = p * a2 - splat(17.0 / 315.0);
        p = p * a2 + splat(2.0 / 15.0);
        p = p * a2 - splat(1.0 / 3.0);
        let small = a + a * a2 * p;
        let e = exp_in_range(splat::<L>(-2.0) * a.min(splat(20.0)));
        let middle = (splat::<L>(1.0) - e) / (splat::<L>(1.0) + e);
        let t = L::select(a.lt(splat(0.05)), small, middle);
        let t = L::select(a.gt(splat(20.0)), splat(1.0), t);
        copysign(t, x)
    }

    #[inline(always)]
    pub(crate) fn sin<L: Lane>(x: L) -> L {
        if !x.abs().le(splat(1e5)).all() {
            // Far outside anything a joint reaches: libm, lane by lane.
            return L::new(x.to_array().map(super::sin));
        }
        const P1: f64 = 1.570_796_326_734_125_614_17;
        const P2: f64 = 6.077_100_506_303_965_976_60e-11;
        const P3: f64 = 2.022_266_248_795_950_631_54e-21;
        let shifted = x * splat(std::f64::consts::FRAC_2_PI) + splat(SHIFTER);
        // Inside ±π/4 no reduction (k = 0 gives r = x exactly), as the scalar form.
        let inside = x.abs().le(splat(std::f64::consts::FRAC_PI_4));
        let k = L::select(inside, splat(0.0), shifted - splat(SHIFTER));
        let r = ((x - k * splat(P1)) - k * splat(P2)) - k * splat(P3);
        let (odd, negative) = L::quadrant_masks(shifted, inside);
        let v = sin_or_cos_series(r, odd);
        L::select(negative, -v, v)
    }

    /// `cos_series(x)` in the lanes of `odd`, `sin_series(x)` in the others, in one chain of
    /// multiplies and adds instead of both series in full (half the arithmetic of a sine).
    /// The bits are each series' own: the coefficients are chosen lane by lane, and the
    /// sine's chain, one step shorter, starts from 0 (`0·x² + c` is `c` exactly); the last
    /// step is `x + (x·x²)·p` for the sine and `1 + x²·p` for the cosine, as they write it.
    #[inline(always)]
    fn sin_or_cos_series<L: Lane>(x: L, odd: L) -> L {
        let x2 = x * x;
        let c = |cos: f64, sin: f64| L::select(odd, splat(cos), splat(sin));
        let mut p: L = c(1.0 / 20_922_789_888_000.0, 0.0);
        p = p * x2 + c(-1.0 / 87_178_291_200.0, -1.0 / 1_307_674_368_000.0);
        p = p * x2 + c(1.0 / 479_001_600.0, 1.0 / 6_227_020_800.0);
        p = p * x2 + c(-1.0 / 3_628_800.0, -1.0 / 39_916_800.0);
        p = p * x2 + c(1.0 / 40_320.0, 1.0 / 362_880.0);
        p = p * x2 + c(-1.0 / 720.0, -1.0 / 5_040.0);
        p = p * x2 + c(1.0 / 24.0, 1.0 / 120.0);
        p = p * x2 + c(-0.5, -1.0 / 6.0);
        let scale = L::select(odd, x2, x * x2);
        let lead = L::select(odd, splat(1.0), x);
        lead + scale * p
    }
}

#[cfg(test)]
mod tests {
    fn ulps(a: f64, b: f64) -> f64 {
        if a == b {
            0.0
        } else {
            ((a - b) / b.abs().max(f64::MIN_POSITIVE)).abs() / f64::EPSILON
        }
    }

    fn lanes_agree<L: super::lanes::Lane>() {
        use super::lanes;
        for i in 0..=100_000 {
            let x = -3000.0 + 6000.0 * i as f64 / 100_000.0;
            let xs = [x, x * 1e-3, x * 0.37, -x * 1e-5];
            let (e, t, s) = (
                lanes::exp(L::new(xs.map(|v| -v.abs() * 0.3))).to_array(),
                lanes::tanh(L::new(xs)).to_array(),
                lanes::sin(L::new(xs)).to_array(),
            );
            for k in 0..4 {
                assert_eq!(e[k].to_bits(), super::exp(-xs[k].abs() * 0.3).to_bits());
                assert_eq!(t[k].to_bits(), super::tanh(xs[k]).to_bits());
                assert_eq!(
                    s[k].to_bits(),
                    super::sin(xs[k]).to_bits(),
                    "sin({})",
                    xs[k]
                );
            }
        }
        let edges = [
            std::f64::consts::FRAC_PI_4,
            -std::f64::consts::FRAC_PI_4,
            0.05,
            20.0,
        ];
        let (s, t) = (
            lanes::sin(L::new(edges)).to_array(),
            lanes::tanh(L::new(edges)).to_array(),
        );
        for k in 0..4 {
            assert_eq!(s[k].to_bits(), super::sin(edges[k]).to_bits());
            assert_eq!(t[k].to_bits(), super::tanh(edges[k]).to_bits());
        }
    }

    #[test]
    fn agree_with_libm() {
        let (mut worst_exp, mut worst_tanh, mut worst_sin) = (0.0f64, 0.0f64, 0.0f64);
        for i in 0..=200_000 {
            let x = -700.0 + 1400.0 * i as f64 / 200_000.0;
            worst_exp = worst_exp.max(ulps(super::exp(x), x.exp()));
            let y = -25.0 + 50.0 * i as f64 / 200_000.0;
            worst_tanh = worst_tanh.max(ulps(super::tanh(y), y.tanh()));
            let s = -0.0999 * (i as f64 / 20_000.0 - 5.0) * 1.6;
            worst_sin = worst_sin.max(ulps(super::sin(s), s.sin()));
        }
        for x in [1e-300, 1e-10, 1e-3, 0.049999, 0.05, 0.050001] {
            worst_tanh = worst_tanh.max(ulps(super::tanh(x), x.tanh()));
            worst_sin = worst_sin.max(ulps(super::sin(x), x.sin()));
        }
        assert!(worst_exp <= 4.0, "exp off by {worst_exp} ulp");
        // (1 - e)/(1 + e) loses a few bits where e is near 1 (|x| just above 0.05): 8e-16
        // relative there, 4e-17 absolute, invisible next to any friction coefficient.
        assert!(worst_tanh <= 12.0, "tanh off by {worst_tanh} ulp");
        assert!(worst_sin <= 4.0, "sin off by {worst_sin} ulp");
        // Reduced arguments (a cogging ripple's n·th): absolute error, since sin is near 0 at
        // every multiple of π and its ulps mean nothing there.
        let mut worst_reduced = 0.0f64;
        for i in 0..=400_000 {
            let x = -2000.0 + 4000.0 * i as f64 / 400_000.0;
            worst_reduced = worst_reduced.max((super::sin(x) - x.sin()).abs());
        }
        assert!(worst_reduced <= 4e-16, "reduced sin off by {worst_reduced}");
        // The servo lanes' branch-free forms: the same bits, portable and AVX2.
        lanes_agree::<wide::f64x4>();
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            lanes_agree::<super::lanes::avx::Avx>();
        }
        assert_eq!(super::exp(-800.0), 0.0);
        assert_eq!(super::tanh(0.0), 0.0);
        assert_eq!(super::tanh(-30.0), -1.0);
    }
}
