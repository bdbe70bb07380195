//! The software arithmetic against the platform's: `fma` against `f32::mul_add` (libm's
//! correctly rounded `fmaf`), `sqrt` against `f64::sqrt`, on random bit patterns (every
//! exponent range, subnormals included), special values and the cases where rounding twice
//! goes wrong.

mod common;

use common::Rng;
use sbppo_actor::math::{fma, sqrt, sqrt_portable};

fn same(a: f32, b: f32) -> bool {
    a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
}

#[test]
fn fma_is_correctly_rounded() {
    let mut rng = Rng::new(1);
    let check = |a: f32, b: f32, c: f32| {
        let want = a.mul_add(b, c);
        assert!(same(fma(a, b, c), want), "fma({a:e}, {b:e}, {c:e})");
    };
    // Random bit patterns: every exponent, sign, NaN, infinity and subnormal.
    for _ in 0..1_000_000 {
        let w = rng.next_u64();
        let (a, b) = (f32::from_bits(w as u32), f32::from_bits((w >> 32) as u32));
        check(a, b, f32::from_bits(rng.next_u64() as u32));
    }
    // Operands of similar size, so the sum cancels or carries.
    for _ in 0..1_000_000 {
        let (a, b) = (rng.f32_in(-4.0, 4.0), rng.f32_in(-4.0, 4.0));
        check(a, b, rng.f32_in(-16.0, 16.0));
    }
    // The hard cases: a * b exactly halfway between two f32 (with a = 1 + 2^-k, b = 1 + 2^-m,
    // k + m = 24, the product ends in a lone 2^-24 bit), and a c too small to show in the f64
    // sum but deciding the side: rounding the f64 sum to f32 would take the even side, the
    // fused result must take c's.
    let mut naive_wrong = 0;
    for _ in 0..200_000 {
        let k = 1 + rng.below(23) as i32;
        let sign = |r: &mut Rng| if r.next_u64() & 1 == 0 { 1.0 } else { -1.0 };
        let (ea, eb) = (rng.below(40) as i32 - 20, rng.below(40) as i32 - 20);
        let a = sign(&mut rng) * (1.0 + 2f32.powi(-k)) * 2f32.powi(ea);
        let b = sign(&mut rng) * (1.0 + 2f32.powi(k - 24)) * 2f32.powi(eb);
        let c =
            sign(&mut rng) * rng.f32_in(1.0, 2.0) * 2f32.powi(ea + eb - 30 - rng.below(40) as i32);
        let naive = (f64::from(a) * f64::from(b) + f64::from(c)) as f32;
        naive_wrong += usize::from(naive != a.mul_add(b, c));
        check(a, b, c);
    }
    assert!(
        naive_wrong > 10_000,
        "only {naive_wrong} double-rounding cases"
    );
    let special = [
        0.0,
        -0.0,
        1.0,
        -1.0,
        f32::MIN_POSITIVE,
        -f32::MIN_POSITIVE,
        1e-45,
        -1e-45,
        f32::MAX,
        f32::MIN,
        f32::INFINITY,
        f32::NEG_INFINITY,
        f32::NAN,
        0.5,
        3.0,
        1e-20,
        1e20,
    ];
    for a in special {
        for b in special {
            for c in special {
                check(a, b, c);
            }
        }
    }
}

#[test]
fn sqrt_is_correctly_rounded() {
    for sqrt in [sqrt, sqrt_portable] {
        correctly_rounded(sqrt);
    }
}

fn correctly_rounded(sqrt: fn(f64) -> f64) {
    let mut rng = Rng::new(2);
    for _ in 0..1_000_000 {
        let x = f64::from_bits(rng.next_u64() >> 1);
        let (a, b) = (sqrt(x), x.sqrt());
        assert!(
            a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()),
            "sqrt({x:e})"
        );
    }
    for d in 0..200_000u32 {
        let x = f64::from(d);
        assert_eq!(sqrt(x).to_bits(), x.sqrt().to_bits(), "sqrt({d})");
    }
    for x in [
        0.0,
        -0.0,
        f64::INFINITY,
        f64::MIN_POSITIVE,
        5e-324,
        f64::MAX,
        2.0,
        0.25,
    ] {
        assert_eq!(sqrt(x).to_bits(), x.sqrt().to_bits(), "sqrt({x:e})");
    }
    assert!(sqrt(-1.0).is_nan() && sqrt(f64::NAN).is_nan() && sqrt(f64::NEG_INFINITY).is_nan());
}
