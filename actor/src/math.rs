//! The scalar functions the actor needs that `core` does not provide (`core` has no `mul_add`
//! and no `sqrt`), written so that they return exactly what the training library computes.

/// `a * b + c` rounded once, to nearest even: IEEE 754 `fusedMultiplyAdd` for `f32`, in
/// portable software.
///
/// The training library's matrix products are chains of hardware fused multiply-adds, so the
/// on-board actor must fuse too to give the same bits. The product of two `f32` is exact in
/// `f64` (48 significant bits), so only the sum is rounded, first to `f64` and then to `f32`.
/// Rounding twice can go wrong when the `f64` sum lands on an `f32` rounding boundary; rounding
/// the first step *to odd* (the exact sum's `f64` neighbour with an odd last bit, whenever the
/// sum is inexact) cannot, because `f64` carries more than two extra bits (Boldo and Melquiond,
/// "Emulation of FMA and correctly rounded sums: proved algorithms using rounding to odd",
/// 2008). The rounding error of the `f64` sum comes exactly from Knuth's TwoSum.
#[inline]
pub fn fma(a: f32, b: f32, c: f32) -> f32 {
    let xy = f64::from(a) * f64::from(b);
    let z = f64::from(c);
    let s = xy + z;
    if !s.is_finite() {
        // Infinities and NaN propagate as in the hardware instruction.
        return s as f32;
    }
    // TwoSum: s + err == xy + z exactly.
    let bb = s - xy;
    let err = (xy - (s - bb)) + (z - bb);
    let bits = s.to_bits();
    if err == 0.0 || bits & 1 == 1 {
        return s as f32;
    }
    // Inexact with an even last bit: step to the odd neighbour on the side of the exact sum.
    // `s` is not zero here (a zero sum of these operands is always exact).
    let away_from_zero = (err > 0.0) == (s > 0.0);
    let odd = f64::from_bits(if away_from_zero { bits + 1 } else { bits - 1 });
    odd as f32
}

/// The correctly rounded square root of `x` (what `f64::sqrt` returns): the aggregator's
/// degree normalisation `1 / sqrt(d)` and the safety layers' distances are computed in `f64`
/// by the training library, and the on-board copy must round the same way. `core` has no
/// square root; on x86-64 this is the SSE2 instruction (part of every x86-64 CPU, and correctly
/// rounded by IEEE 754), elsewhere [`sqrt_portable`].
///
/// Negative numbers and NaN give NaN; `+-0` and `+inf` give themselves.
#[inline]
pub fn sqrt(x: f64) -> f64 {
    #[cfg(all(target_arch = "x86_64", target_feature = "sse2"))]
    {
        use core::arch::x86_64::{_mm_cvtsd_f64, _mm_set_sd, _mm_sqrt_pd};
        // SAFETY: the build targets SSE2 (the cfg above), so the instructions exist.
        return unsafe { _mm_cvtsd_f64(_mm_sqrt_pd(_mm_set_sd(x))) };
    }
    #[allow(unreachable_code)]
    sqrt_portable(x)
}

/// [`sqrt`] from integer arithmetic alone, for any target.
pub fn sqrt_portable(x: f64) -> f64 {
    if x.is_nan() || x < 0.0 {
        return f64::NAN;
    }
    if x == 0.0 || x == f64::INFINITY {
        return x;
    }
    let bits = x.to_bits();
    let field = ((bits >> 52) & 0x7ff) as i32;
    let frac = bits & ((1u64 << 52) - 1);
    // x = m 2^p with m in [2^52, 2^53).
    let (mut m, mut p) = if field == 0 {
        let shift = frac.leading_zeros() - 11;
        (frac << shift, -1074 - shift as i32)
    } else {
        (frac | (1u64 << 52), field - 1075)
    };
    if p & 1 != 0 {
        m <<= 1;
        p -= 1;
    }
    // sqrt(m 2^54) = sqrt(m) 2^27 lies in [2^53, 2^54): its floor has 53 bits of result, one
    // rounding bit, and the remainder says whether anything lies below.
    let (r, rem) = isqrt(u128::from(m) << 54);
    let mut q = (r >> 1) as u64;
    if r & 1 == 1 && (rem != 0 || q & 1 == 1) {
        q += 1;
    }
    let mut k = p / 2 - 26;
    if q == 1u64 << 53 {
        q >>= 1;
        k += 1;
    }
    // sqrt(x) = q 2^k with q in [2^52, 2^53): always a normal number.
    f64::from_bits(((k + 1075) as u64) << 52 | (q & ((1u64 << 52) - 1)))
}

/// `(floor(sqrt(n)), n - floor(sqrt(n))^2)` for `n` in `[2^106, 2^108)`, digit by digit.
fn isqrt(n: u128) -> (u128, u128) {
    let (mut rem, mut root, mut bit) = (n, 0u128, 1u128 << 106);
    while bit != 0 {
        if rem >= root + bit {
            rem -= root + bit;
            root = (root >> 1) + bit;
        } else {
            root >>= 1;
        }
        bit >>= 2;
    }
    (root, rem)
}

// The coefficients of Eigen's `generic_fast_tanh_float`, quoted as published (and as the
// training library quotes them).
#[allow(clippy::excessive_precision)]
mod tanh_coefficients {
    pub const CLAMP: f32 = 7.905_311_107_635_498_05;
    pub const A1: f32 = 4.893_524_558_917_86e-3;
    pub const A3: f32 = 6.372_619_288_754_36e-4;
    pub const A5: f32 = 1.485_722_357_179_79e-5;
    pub const A7: f32 = 5.122_297_090_371_14e-8;
    pub const A9: f32 = -8.604_671_522_137_35e-11;
    pub const A11: f32 = 2.000_187_904_824_77e-13;
    pub const A13: f32 = -2.760_768_477_423_55e-16;
    pub const B0: f32 = 4.893_525_185_543_85e-3;
    pub const B2: f32 = 2.268_434_632_439_00e-3;
    pub const B4: f32 = 1.185_347_056_866_54e-4;
    pub const B6: f32 = 1.198_258_394_667_02e-6;
}
use tanh_coefficients::*;

/// The coefficients of [`tanh`] by name, for the C header.
pub(crate) const TANH_COEFFICIENTS: [(&str, f32); 12] = [
    ("CLAMP", CLAMP),
    ("A1", A1),
    ("A3", A3),
    ("A5", A5),
    ("A7", A7),
    ("A9", A9),
    ("A11", A11),
    ("A13", A13),
    ("B0", B0),
    ("B2", B2),
    ("B4", B4),
    ("B6", B6),
];

/// The tanh the training library uses as activation in `f32`
/// (`sbppo::nn::scalar::tanh_f32_rational`): Eigen's branch-free rational approximation, an odd
/// degree-13 polynomial over an even degree-6 one on the input clamped to +-7.9053, each in
/// Horner's scheme of fused multiply-adds ([`fma`]), and `x` itself below 4e-4 in magnitude.
/// The library's operations in its order, so the bits are the same.
#[inline]
pub fn tanh(x: f32) -> f32 {
    tanh_by(x, fma)
}

/// [`tanh`] with `fma` as its fused multiply-add: [`fma`] itself, or the CPU's instruction where
/// the caller has it (the same bits, one instruction instead of a software emulation).
#[inline(always)]
pub fn tanh_by(x: f32, fma: impl Fn(f32, f32, f32) -> f32) -> f32 {
    let c = x.clamp(-CLAMP, CLAMP);
    let x2 = c * c;
    let mut p = fma(x2, A13, A11);
    p = fma(x2, p, A9);
    p = fma(x2, p, A7);
    p = fma(x2, p, A5);
    p = fma(x2, p, A3);
    p = fma(x2, p, A1);
    p *= c;
    let mut q = fma(x2, B6, B4);
    q = fma(x2, q, B2);
    q = fma(x2, q, B0);
    let r = p / q;
    if x.abs() < 4e-4 { x } else { r }
}

/// The index of the largest logit (the greedy action); the lowest index among equal ones, and
/// NaN never wins over a number. 0 for an empty slice.
pub fn argmax(logits: &[f32]) -> usize {
    let mut best = 0;
    for (k, &v) in logits.iter().enumerate().skip(1) {
        let b = logits[best];
        if v > b || (b.is_nan() && !v.is_nan()) {
            best = k;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn argmax_takes_the_first_of_equals_and_skips_nan() {
        assert_eq!(argmax(&[1.0, 3.0, 3.0, 2.0]), 1);
        assert_eq!(argmax(&[f32::NAN, -1.0, -2.0]), 1);
        assert_eq!(argmax(&[-1.0, f32::NAN, 0.5]), 2);
        assert_eq!(argmax(&[]), 0);
    }
}
