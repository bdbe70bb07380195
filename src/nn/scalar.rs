//! The scalar type of the networks: [`Scalar`], implemented for `f32` (training) and `f64`
//! (gradient checks), plus the element-wise kernels of the hot path.

use std::fmt;
use std::ops::Neg;

use faer::traits::RealField;
use serde::Serialize;
use serde::de::DeserializeOwned;

/// A real floating-point type the networks can run on.
///
/// It extends what faer 0.24's `matmul` needs ([`faer::traits::RealField`], which implies
/// `ComplexField<Real = Self>` and the `num_traits` arithmetic operators) with the handful of
/// elementary functions the layers, losses and optimiser use, and with serde so that parameters
/// and optimiser moments can be checkpointed. It is implemented for `f32` and `f64` only.
///
/// [`Scalar::act_tanh`] is the tanh that the layers use as activation: for `f64` it is the
/// correctly rounded-ish `f64::tanh` of the platform (so that finite-difference checks see the
/// exact function whose derivative `1 - y^2` the backward pass uses); for `f32` it is a
/// branch-free rational approximation (the one of Eigen / XLA) that vectorises, with a measured
/// maximum absolute error below `3e-7` (see `tests/nn_layers.rs`). It uses only IEEE `+ * /`,
/// fused multiply-adds and comparisons, so its results do not depend on the SIMD width the
/// compiler picks.
/// [`Scalar::exp`] is `f64::exp` for `f64` and [`expf`] (glibc's algorithm, our copy) for `f32`.
pub trait Scalar:
    RealField
    + Copy
    + Default
    + Send
    + Sync
    + PartialOrd
    + Neg<Output = Self>
    + fmt::Debug
    + fmt::Display
    + Serialize
    + DeserializeOwned
    + 'static
{
    /// 0.
    const ZERO: Self;
    /// 1.
    const ONE: Self;

    /// The nearest value of this type (a cast).
    fn from_f64(x: f64) -> Self;
    /// The exact value as `f64`.
    fn to_f64(self) -> f64;
    /// The tanh used as activation (see the trait docs).
    fn act_tanh(self) -> Self;
    /// `self * a + b` rounded once (IEEE 754 `fusedMultiplyAdd`): one instruction where the
    /// code is compiled for FMA (every `multiversion!` kernel's AVX2 and AVX-512 versions), the
    /// correctly rounded `fma` of the platform's libm elsewhere, so the bits are the same.
    fn fused_mul_add(self, a: Self, b: Self) -> Self;
    /// `e^x`.
    fn exp(self) -> Self;
    /// `x = e^x` for every entry: what [`Scalar::exp`] gives each, computed several at a time
    /// where the type has a vectorised kernel (`f32`: [`expf`]).
    fn exp_in_place(xs: &mut [Self]) {
        for x in xs {
            *x = x.exp();
        }
    }
    /// Natural logarithm.
    fn ln(self) -> Self;
    /// Square root.
    fn sqrt(self) -> Self;
    /// Absolute value.
    fn abs(self) -> Self;
    /// The larger of the two (the non-NaN one if one is NaN).
    fn max(self, other: Self) -> Self;
    /// The smaller of the two (the non-NaN one if one is NaN).
    fn min(self, other: Self) -> Self;
}

impl Scalar for f64 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;

    #[inline(always)]
    fn from_f64(x: f64) -> Self {
        x
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self
    }
    #[inline(always)]
    fn act_tanh(self) -> Self {
        f64::tanh(self)
    }
    #[inline(always)]
    fn fused_mul_add(self, a: Self, b: Self) -> Self {
        f64::mul_add(self, a, b)
    }
    #[inline(always)]
    fn exp(self) -> Self {
        f64::exp(self)
    }
    #[inline(always)]
    fn ln(self) -> Self {
        f64::ln(self)
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    #[inline(always)]
    fn abs(self) -> Self {
        f64::abs(self)
    }
    #[inline(always)]
    fn max(self, other: Self) -> Self {
        f64::max(self, other)
    }
    #[inline(always)]
    fn min(self, other: Self) -> Self {
        f64::min(self, other)
    }
}

impl Scalar for f32 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;

    #[inline(always)]
    fn from_f64(x: f64) -> Self {
        x as f32
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        f64::from(self)
    }
    #[inline(always)]
    fn act_tanh(self) -> Self {
        tanh_f32_rational(self)
    }
    #[inline(always)]
    fn fused_mul_add(self, a: Self, b: Self) -> Self {
        f32::mul_add(self, a, b)
    }
    #[inline(always)]
    fn exp(self) -> Self {
        expf(self)
    }
    fn exp_in_place(xs: &mut [Self]) {
        super::kernels::expf_in_place(xs);
    }
    #[inline(always)]
    fn ln(self) -> Self {
        f32::ln(self)
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        f32::sqrt(self)
    }
    #[inline(always)]
    fn abs(self) -> Self {
        f32::abs(self)
    }
    #[inline(always)]
    fn max(self, other: Self) -> Self {
        f32::max(self, other)
    }
    #[inline(always)]
    fn min(self, other: Self) -> Self {
        f32::min(self, other)
    }
}

/// `e^x` in `f32` by the algorithm of glibc's `expf` (Szabolcs Nagy's, from Arm's
/// optimized-routines, in glibc since 2.28; the variant glibc's x86-64 build selects on CPUs
/// with FMA), reproduced operation for operation: it returns what
/// that `expf` returns for every input (checked exhaustively in `tests/nn_heads.rs`), on any
/// platform, whatever the platform's own `expf` (docs/scenario.md §4).
///
/// In `f64`: `x 32 / ln 2 = k + r` with `k` an integer rounded to nearest and `|r| <= 1/2`,
/// `e^x = 2^(k/32) 2^(r/32)`, the first factor from a 32-entry table with `k / 32`'s integer
/// part added to its exponent, the second a cubic in `r`; the product is rounded to `f32` once.
/// Arguments of magnitude 88 or more, infinities and NaN take glibc's special cases.
#[inline(always)]
pub fn expf(x: f32) -> f32 {
    if expf_is_special(x) {
        expf_special(x)
    } else {
        expf_core(x)
    }
}

/// `2^(i/32)` with `i << 47` subtracted from its bits, `i < 32` (glibc's `__exp2f_data.tab`).
const EXPF_TABLE: [u64; 32] = [
    0x3ff0000000000000,
    0x3fefd9b0d3158574,
    0x3fefb5586cf9890f,
    0x3fef9301d0125b51,
    0x3fef72b83c7d517b,
    0x3fef54873168b9aa,
    0x3fef387a6e756238,
    0x3fef1e9df51fdee1,
    0x3fef06fe0a31b715,
    0x3feef1a7373aa9cb,
    0x3feedea64c123422,
    0x3feece086061892d,
    0x3feebfdad5362a27,
    0x3feeb42b569d4f82,
    0x3feeab07dd485429,
    0x3feea47eb03a5585,
    0x3feea09e667f3bcd,
    0x3fee9f75e8ec5f74,
    0x3feea11473eb0187,
    0x3feea589994cce13,
    0x3feeace5422aa0db,
    0x3feeb737b0cdc5e5,
    0x3feec49182a3f090,
    0x3feed503b23e255d,
    0x3feee89f995ad3ad,
    0x3feeff76f2fb5e47,
    0x3fef199bdd85529c,
    0x3fef3720dcef9069,
    0x3fef5818dcfba487,
    0x3fef7c97337b9b5f,
    0x3fefa4afa2a490da,
    0x3fefd0765b6e4540,
];

/// Whether [`expf`] takes a special case: `|x| >= 88` (the top 12 bits of `|x|` at least those of
/// 88), infinities and NaN.
#[inline(always)]
pub(crate) fn expf_is_special(x: f32) -> bool {
    (x.to_bits() >> 20) & 0x7ff > 0x42a
}

/// [`expf`] outside its special cases (any input gives a value; only those it is meant for give
/// `expf`'s). Branch-free, so that a loop of it vectorises.
#[inline(always)]
pub(crate) fn expf_core(x: f32) -> f32 {
    // 32 / ln 2, 1.5 2^52 (adding it rounds to an integer, kept in the low bits), and the cubic
    // 2^(r/32) ~ C0 r^3 + C1 r^2 + C2 r + 1, all as glibc stores them.
    let inv_ln2_n = f64::from_bits(0x40471547652b82fe);
    let shift = f64::from_bits(0x4338000000000000);
    let c0 = f64::from_bits(0x3ebc6af84b912394);
    let c1 = f64::from_bits(0x3f2ebfce50fac4f3);
    let c2 = f64::from_bits(0x3f962e42ff0c52d6);
    let xd = f64::from(x);
    // Each `mul_add` is one of the fused multiply-adds of glibc's FMA build.
    let kd_shifted = inv_ln2_n.mul_add(xd, shift);
    let ki = kd_shifted.to_bits();
    let kd = kd_shifted - shift;
    let r = inv_ln2_n.mul_add(xd, -kd);
    let t = EXPF_TABLE[(ki % 32) as usize].wrapping_add(ki << 47);
    let s = f64::from_bits(t);
    let z = r.mul_add(c0, c1);
    let r2 = r * r;
    let y = r.mul_add(c2, 1.0);
    let y = z.mul_add(r2, y);
    (y * s) as f32
}

/// glibc's special cases of `expf`: `-inf` gives 0, `inf` and NaN `x + x`, overflow `inf`,
/// underflow 0 or the smallest subnormal (what glibc's `0x1.4p-75f * 0x1.4p-75f` rounds to);
/// the rest of `|x| >= 88` the ordinary path.
#[cold]
fn expf_special(x: f32) -> f32 {
    if x == f32::NEG_INFINITY {
        return 0.0;
    }
    if (x.to_bits() >> 20) & 0x7ff >= 0x7f8 {
        return x + x;
    }
    if x > f32::from_bits(0x42b17217) {
        // x > ln 2^128
        return f32::INFINITY;
    }
    if x < f32::from_bits(0xc2cff1b4) {
        // x < ln 2^-150
        return 0.0;
    }
    if x < f32::from_bits(0xc2ce8ecf) {
        // x < ln 2^-149
        return f32::from_bits(1);
    }
    expf_core(x)
}

/// Branch-free f32 tanh: an odd degree-13 over even degree-6 rational function on the input
/// clamped to +-7.9053 (where tanh rounds to +-1 in f32), and `x` itself below 4e-4 in magnitude.
/// The coefficients are those of Eigen's `generic_fast_tanh_float`, quoted as published, and
/// both polynomials are evaluated as Eigen evaluates them on FMA hardware: Horner's scheme in
/// fused multiply-adds (`pmadd`), which is 10 instructions where separate products and sums are
/// 20. NaN propagates.
#[inline(always)]
#[allow(clippy::excessive_precision)]
pub fn tanh_f32_rational(x: f32) -> f32 {
    const CLAMP: f32 = 7.905_311_107_635_498_05;
    const A1: f32 = 4.893_524_558_917_86e-3;
    const A3: f32 = 6.372_619_288_754_36e-4;
    const A5: f32 = 1.485_722_357_179_79e-5;
    const A7: f32 = 5.122_297_090_371_14e-8;
    const A9: f32 = -8.604_671_522_137_35e-11;
    const A11: f32 = 2.000_187_904_824_77e-13;
    const A13: f32 = -2.760_768_477_423_55e-16;
    const B0: f32 = 4.893_525_185_543_85e-3;
    const B2: f32 = 2.268_434_632_439_00e-3;
    const B4: f32 = 1.185_347_056_866_54e-4;
    const B6: f32 = 1.198_258_394_667_02e-6;
    let c = x.clamp(-CLAMP, CLAMP);
    let x2 = c * c;
    let mut p = x2.mul_add(A13, A11);
    p = x2.mul_add(p, A9);
    p = x2.mul_add(p, A7);
    p = x2.mul_add(p, A5);
    p = x2.mul_add(p, A3);
    p = x2.mul_add(p, A1);
    p *= c;
    let mut q = x2.mul_add(B6, B4);
    q = x2.mul_add(q, B2);
    q = x2.mul_add(q, B0);
    let r = p / q;
    if x.abs() < 4e-4 { x } else { r }
}
