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
/// maximum absolute error below `3e-7` (see `tests/nn_layers.rs`). It uses only IEEE `+ * /`
/// and comparisons, so its results do not depend on the SIMD width the compiler picks.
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
    /// `e^x`.
    fn exp(self) -> Self;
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
    fn exp(self) -> Self {
        f32::exp(self)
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

/// Branch-free f32 tanh: an odd degree-13 over even degree-6 rational function on the input
/// clamped to +-7.9053 (where tanh rounds to +-1 in f32), and `x` itself below 4e-4 in magnitude.
/// The coefficients are those of Eigen's `generic_fast_tanh_float`, quoted as published. NaN
/// propagates.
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
    let mut p = x2 * A13 + A11;
    p = x2 * p + A9;
    p = x2 * p + A7;
    p = x2 * p + A5;
    p = x2 * p + A3;
    p = x2 * p + A1;
    p *= c;
    let mut q = x2 * B6 + B4;
    q = x2 * q + B2;
    q = x2 * q + B0;
    let r = p / q;
    if x.abs() < 4e-4 { x } else { r }
}
