//! Element-wise passes of the hot path (bias + activation, activation backward + bias
//! gradient, and the optimiser step's sums and scalings), written as plain loops over
//! contiguous slices so that the compiler vectorises them, and compiled three times (baseline,
//! AVX2, AVX-512F) with a run-time choice (`multiversion!`, also used by Adam's loop). The
//! gradient norm's sum of squares keeps 32 lanes, each summed in order, for the same reason.
//! They use only IEEE `+ - * /`, comparisons and explicit fused multiply-adds
//! ([`Scalar::fused_mul_add`], one instruction in the AVX2 and AVX-512 versions, which are
//! compiled with FMA, and libm's correctly rounded `fma` in the baseline one); the compiler never
//! fuses on its own. So the result is the same bits whichever version runs.

use faer::prelude::ReborrowMut;
use faer::{MatMut, MatRef};

use serde::{Deserialize, Serialize};

use super::scalar::Scalar;

/// An element-wise activation, fused into the [`Linear`](super::Linear) passes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Act {
    /// No activation.
    Identity,
    /// `tanh` (see [`Scalar::act_tanh`]).
    Tanh,
    /// `max(x, 0)`; its derivative is taken as 0 at 0.
    Relu,
}

#[inline(always)]
pub(crate) fn col_mut<'a, T: Scalar>(m: &'a mut MatMut<'_, T>, j: usize) -> &'a mut [T] {
    m.rb_mut()
        .col_mut(j)
        .try_as_col_major_mut()
        .expect("nn: activations must have unit row stride")
        .as_slice_mut()
}

#[inline(always)]
pub(crate) fn col_ref<'a, T: Scalar>(m: MatRef<'a, T>, j: usize) -> &'a [T] {
    m.col(j)
        .try_as_col_major()
        .expect("nn: activations must have unit row stride")
        .as_slice()
}

#[inline(always)]
fn bias_act_impl<T: Scalar>(mut y: MatMut<'_, T>, bias: &[T], act: Act) {
    let rows = y.nrows();
    let bias = &bias[..rows];
    for j in 0..y.ncols() {
        let c = col_mut(&mut y, j);
        match act {
            Act::Identity => {
                for (v, b) in c.iter_mut().zip(bias) {
                    *v += *b;
                }
            }
            Act::Tanh => {
                for (v, b) in c.iter_mut().zip(bias) {
                    *v = (*v + *b).act_tanh();
                }
            }
            Act::Relu => {
                for (v, b) in c.iter_mut().zip(bias) {
                    let z = *v + *b;
                    *v = if z > T::ZERO { z } else { T::ZERO };
                }
            }
        }
    }
}

/// `dz = dy * act'(y)` with `dz` holding `dy` on entry; `db = sum_j dz[:, j]` if given.
#[inline(always)]
fn act_backward_inplace_impl<T: Scalar>(
    y: MatRef<'_, T>,
    mut dz: MatMut<'_, T>,
    mut db: Option<&mut [T]>,
    act: Act,
) {
    let rows = dz.nrows();
    if let Some(db) = db.as_deref_mut() {
        db[..rows].fill(T::ZERO);
    }
    for j in 0..dz.ncols() {
        let yc = &col_ref(y, j)[..rows];
        let c = col_mut(&mut dz, j);
        match act {
            Act::Identity => {}
            Act::Tanh => {
                for (g, y) in c.iter_mut().zip(yc) {
                    // 1 - y^2 rounded once.
                    *g *= (-*y).fused_mul_add(*y, T::ONE);
                }
            }
            Act::Relu => {
                for (g, y) in c.iter_mut().zip(yc) {
                    if *y <= T::ZERO {
                        *g = T::ZERO;
                    }
                }
            }
        }
        if let Some(db) = db.as_deref_mut() {
            for (b, g) in db[..rows].iter_mut().zip(c.iter()) {
                *b += *g;
            }
        }
    }
}

/// `dz = dy * act'(y)`; `db = sum_j dz[:, j]` if given.
#[inline(always)]
fn act_backward_impl<T: Scalar>(
    y: MatRef<'_, T>,
    dy: MatRef<'_, T>,
    mut dz: MatMut<'_, T>,
    mut db: Option<&mut [T]>,
    act: Act,
) {
    let rows = dz.nrows();
    if let Some(db) = db.as_deref_mut() {
        db[..rows].fill(T::ZERO);
    }
    for j in 0..dz.ncols() {
        let yc = &col_ref(y, j)[..rows];
        let gc = &col_ref(dy, j)[..rows];
        let c = col_mut(&mut dz, j);
        match act {
            Act::Identity => c.copy_from_slice(gc),
            Act::Tanh => {
                for ((o, g), y) in c.iter_mut().zip(gc).zip(yc) {
                    *o = *g * (-*y).fused_mul_add(*y, T::ONE);
                }
            }
            Act::Relu => {
                for ((o, g), y) in c.iter_mut().zip(gc).zip(yc) {
                    *o = if *y > T::ZERO { *g } else { T::ZERO };
                }
            }
        }
        if let Some(db) = db.as_deref_mut() {
            for (b, g) in db[..rows].iter_mut().zip(c.iter()) {
                *b += *g;
            }
        }
    }
}

/// `db = sum_j dz[:, j]`, summed in column order.
#[inline(always)]
fn row_sums_impl<T: Scalar>(dz: MatRef<'_, T>, db: &mut [T]) {
    let rows = dz.nrows();
    let db = &mut db[..rows];
    db.fill(T::ZERO);
    for j in 0..dz.ncols() {
        for (b, g) in db.iter_mut().zip(col_ref(dz, j)) {
            *b += *g;
        }
    }
}

/// `y[:, j] = act(y[:, j] + c[:, j / n] + b)`.
#[inline(always)]
fn bias_group_act_impl<T: Scalar>(
    mut y: MatMut<'_, T>,
    c: MatRef<'_, T>,
    n: usize,
    bias: &[T],
    act: Act,
) {
    let rows = y.nrows();
    let bias = &bias[..rows];
    for j in 0..y.ncols() {
        let cc = &col_ref(c, j / n)[..rows];
        let v = col_mut(&mut y, j);
        match act {
            Act::Identity => {
                for ((v, c), b) in v.iter_mut().zip(cc).zip(bias) {
                    *v = *v + *c + *b;
                }
            }
            Act::Tanh => {
                for ((v, c), b) in v.iter_mut().zip(cc).zip(bias) {
                    *v = (*v + *c + *b).act_tanh();
                }
            }
            Act::Relu => {
                for ((v, c), b) in v.iter_mut().zip(cc).zip(bias) {
                    let z = *v + *c + *b;
                    *v = if z > T::ZERO { z } else { T::ZERO };
                }
            }
        }
    }
}

/// `dc[:, t] = sum_{i < n} dz[:, t n + i]`.
#[inline(always)]
fn group_sums_impl<T: Scalar>(dz: MatRef<'_, T>, n: usize, mut dc: MatMut<'_, T>) {
    let rows = dz.nrows();
    for t in 0..dc.ncols() {
        let o = &mut col_mut(&mut dc, t)[..rows];
        o.fill(T::ZERO);
        for i in 0..n {
            for (a, g) in o.iter_mut().zip(col_ref(dz, t * n + i)) {
                *a += *g;
            }
        }
    }
}

#[inline(always)]
fn add_into_impl<T: Scalar>(acc: &mut [T], src: &[T]) {
    for (a, g) in acc.iter_mut().zip(src) {
        *a += *g;
    }
}

#[inline(always)]
fn scale_into_impl<T: Scalar>(out: &mut [T], x: &[T], s: T) {
    for (o, x) in out.iter_mut().zip(x) {
        *o = *x * s;
    }
}

#[inline(always)]
fn scale_add_into_impl<T: Scalar>(out: &mut [T], x: &[T], sx: T, y: &[T], sy: T) {
    for ((o, x), y) in out.iter_mut().zip(x).zip(y) {
        *o = *x * sx + *y * sy;
    }
}

/// The accumulators of [`sum_squares`]: 32 f64 lanes, four AVX-512 registers, so that the
/// adds of one lane wait on each other at most every fourth vector add.
pub(crate) const LANES: usize = 32;

#[inline(always)]
fn sum_squares_impl<T: Scalar>(x: &[T], acc: &mut [f64; LANES]) {
    // A local copy stays in registers across the loop.
    let mut a = *acc;
    let mut blocks = x.chunks_exact(LANES);
    for b in &mut blocks {
        for (a, g) in a.iter_mut().zip(b) {
            let g = g.to_f64();
            *a += g * g;
        }
    }
    for (a, g) in a.iter_mut().zip(blocks.remainder()) {
        let g = g.to_f64();
        *a += g * g;
    }
    *acc = a;
}

/// The sum of [`sum_squares`]'s lanes, pairwise: lane `k` and lane `k + w` for `w` = 16, 8, 4,
/// 2, 1 (a fixed order, whatever the SIMD width).
pub(crate) fn sum_lanes(mut acc: [f64; LANES]) -> f64 {
    let mut w = LANES;
    while w > 1 {
        w /= 2;
        for k in 0..w {
            acc[k] += acc[k + w];
        }
    }
    acc[0]
}

macro_rules! multiversion {
    ($(#[$doc:meta])* $vis:vis fn $name:ident / $imp:ident ( $($arg:ident : $ty:ty),* $(,)? )) => {
        $(#[$doc])*
        $vis fn $name<T: Scalar>($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,fma")]
                fn avx512<T: Scalar>($($arg: $ty),*) {
                    $imp($($arg),*)
                }
                #[target_feature(enable = "avx2,fma")]
                fn avx2<T: Scalar>($($arg: $ty),*) {
                    $imp($($arg),*)
                }
                if std::arch::is_x86_feature_detected!("avx512f")
                    && std::arch::is_x86_feature_detected!("fma")
                {
                    // SAFETY: the CPU supports AVX-512F and FMA (checked just above).
                    return unsafe { avx512::<T>($($arg),*) };
                }
                if std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
                {
                    // SAFETY: the CPU supports AVX2 and FMA (checked just above).
                    return unsafe { avx2::<T>($($arg),*) };
                }
            }
            $imp($($arg),*)
        }
    };
}

pub(crate) use multiversion;

multiversion!(
    /// `y = act(y + b)` column by column (the bias broadcast over columns).
    pub(crate) fn bias_act / bias_act_impl(y: MatMut<'_, T>, bias: &[T], act: Act)
);
multiversion!(
    /// In place: `dz = dz * act'(y)`, and `db = sum_j dz[:, j]` if given.
    pub(crate) fn act_backward_inplace / act_backward_inplace_impl(
        y: MatRef<'_, T>,
        dz: MatMut<'_, T>,
        db: Option<&mut [T]>,
        act: Act,
    )
);
multiversion!(
    /// `dz = dy * act'(y)`, and `db = sum_j dz[:, j]` if given.
    pub(crate) fn act_backward / act_backward_impl(
        y: MatRef<'_, T>,
        dy: MatRef<'_, T>,
        dz: MatMut<'_, T>,
        db: Option<&mut [T]>,
        act: Act,
    )
);
multiversion!(
    /// `db = sum_j dz[:, j]`.
    pub(crate) fn row_sums / row_sums_impl(dz: MatRef<'_, T>, db: &mut [T])
);
multiversion!(
    /// `y[:, j] = act(y[:, j] + c[:, j / n] + b)`.
    pub(crate) fn bias_group_act / bias_group_act_impl(
        y: MatMut<'_, T>,
        c: MatRef<'_, T>,
        n: usize,
        bias: &[T],
        act: Act,
    )
);
multiversion!(
    /// `dc[:, t] = sum_{i < n} dz[:, t n + i]`.
    pub(crate) fn group_sums / group_sums_impl(dz: MatRef<'_, T>, n: usize, dc: MatMut<'_, T>)
);
multiversion!(
    /// `acc += src`, entry by entry (over the shorter of the two).
    pub(crate) fn add_into / add_into_impl(acc: &mut [T], src: &[T])
);
multiversion!(
    /// `out = x s`, entry by entry.
    pub(crate) fn scale_into / scale_into_impl(out: &mut [T], x: &[T], s: T)
);
multiversion!(
    /// `out = x sx + y sy`, entry by entry (two products, then the sum: no fused multiply-add).
    pub(crate) fn scale_add_into / scale_add_into_impl(
        out: &mut [T],
        x: &[T],
        sx: T,
        y: &[T],
        sy: T,
    )
);

multiversion!(
    /// `acc[i % LANES] += x[i]^2` in f64 for every `i`, in order of `i` within each lane: every
    /// lane is its own sequential sum, so the vector width does not change a bit (IEEE `+` and
    /// `*`, no fused multiply-add).
    pub(crate) fn sum_squares / sum_squares_impl(x: &[T], acc: &mut [f64; LANES])
);

/// `x = expf(x)` for every entry ([`super::scalar::expf`]): the ordinary path over the whole slice
/// (where it vectorises), then the rare special cases one by one.
#[inline(always)]
fn expf_in_place_impl(xs: &mut [f32]) {
    let special = xs
        .iter()
        .fold(false, |any, &x| any | super::scalar::expf_is_special(x));
    if special {
        for x in xs.iter_mut() {
            *x = super::scalar::expf(*x);
        }
    } else {
        for x in xs.iter_mut() {
            *x = super::scalar::expf_core(*x);
        }
    }
}

/// [`expf_in_place_impl`] compiled for AVX-512 or AVX2 with FMA where the CPU has them (the fused
/// multiply-adds of `expf` are then single instructions; elsewhere `f64::mul_add` computes the
/// same values in software).
pub(crate) fn expf_in_place(xs: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx512f,fma")]
        fn avx512(xs: &mut [f32]) {
            expf_in_place_impl(xs)
        }
        #[target_feature(enable = "avx2,fma")]
        fn avx2(xs: &mut [f32]) {
            expf_in_place_impl(xs)
        }
        if std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU supports AVX-512F and FMA (checked just above).
            return unsafe { avx512(xs) };
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU supports AVX2 and FMA (checked just above).
            return unsafe { avx2(xs) };
        }
    }
    expf_in_place_impl(xs)
}
