//! The categorical action distribution over the actor head's logits (`n_actions x B`, one
//! column per sample) and its gradients. The value head is the critic head [`super::Mlp`]
//! `Linear(128,128)-tanh-Linear(128,1)`, whose single output row holds the values.

use faer::prelude::ReborrowMut;
use faer::{MatMut, MatRef};
use rand::{Rng, RngExt};

use super::scalar::Scalar;

/// Number of actions (docs/scenario.md §1.2).
pub const N_ACTIONS: usize = 17;

/// Column `j` of a column-major matrix (logits, their gradient) as a slice.
#[inline]
pub(crate) fn col<'a, T: Scalar>(m: MatRef<'a, T>, j: usize) -> &'a [T] {
    m.col(j)
        .try_as_col_major()
        .expect("nn: logits must have unit row stride")
        .as_slice()
}

/// Column `j` of a column-major matrix as a mutable slice.
#[inline]
pub(crate) fn col_mut<'a, T: Scalar>(m: MatMut<'a, T>, j: usize) -> &'a mut [T] {
    m.col_mut(j)
        .try_as_col_major_mut()
        .expect("nn: unit row stride")
        .as_slice_mut()
}

/// An action mask: for column `j`, entry `j * k + a` is 1 if action `a` may be taken and 0 if
/// not (`k` actions); `None` allows every action. A masked action has probability 0: it is
/// never sampled, its log-probability is `-inf`, it adds nothing to the entropy, and its logit
/// gets a zero gradient, so every quantity is that of the masked (renormalised) distribution.
pub type Mask<'a> = Option<&'a [u8]>;

/// Column `j`'s slice of a mask of `k` actions per column.
#[inline]
fn mask_col(mask: Mask<'_>, j: usize, k: usize) -> Option<&[u8]> {
    mask.map(|m| &m[j * k..(j + 1) * k])
}

#[inline]
fn allowed(mask: Option<&[u8]>, c: usize) -> bool {
    mask.is_none_or(|m| m[c] != 0)
}

/// The largest allowed entry `m` of `z`, `e_k = exp(z_k - m)` in `e` for the allowed entries
/// (taken together: they vectorise; a masked entry's is left at `exp(0)` and not used), and
/// their sum `s`: the softmax is `e / s`, the log-softmax `z - (m + ln s)`.
///
/// # Panics
/// If no entry is allowed, or `e` is not as long as `z`.
#[inline]
fn shifted_exps<T: Scalar>(z: &[T], mask: Option<&[u8]>, e: &mut [T]) -> (T, T) {
    assert_eq!(e.len(), z.len(), "nn: log-softmax output length");
    let mut m: Option<T> = None;
    for (c, v) in z.iter().enumerate() {
        if allowed(mask, c) {
            m = Some(m.map_or(*v, |m| m.max(*v)));
        }
    }
    let m = m.expect("nn: a mask allows no action");
    // A masked entry's shift is 0, which keeps it off the slow path of special values.
    for (c, (o, v)) in e.iter_mut().zip(z).enumerate() {
        *o = if allowed(mask, c) { *v - m } else { T::ZERO };
    }
    T::exp_in_place(e);
    let mut s = T::ZERO;
    for (c, e) in e.iter().enumerate() {
        if allowed(mask, c) {
            s += *e;
        }
    }
    (m, s)
}

/// Stable log-softmax of one column over its allowed entries:
/// `out_k = z_k - max - ln sum exp(z - max)`, `-inf` where masked.
///
/// # Panics
/// If no entry is allowed, or `out` is not as long as `z`.
pub fn log_softmax_col<T: Scalar>(z: &[T], mask: Option<&[u8]>, out: &mut [T]) {
    // `out` holds the exponentials first, then is overwritten.
    let (m, s) = shifted_exps(z, mask, out);
    let lse = m + s.ln();
    let neg_inf = T::from_f64(f64::NEG_INFINITY);
    for (c, (o, v)) in out.iter_mut().zip(z).enumerate() {
        *o = if allowed(mask, c) { *v - lse } else { neg_inf };
    }
}

/// Log-softmax of every column.
pub fn log_softmax<T: Scalar>(logits: MatRef<'_, T>, mask: Mask<'_>, mut out: MatMut<'_, T>) {
    assert_eq!(logits.shape(), out.shape(), "nn: shapes differ");
    let k = logits.nrows();
    for j in 0..logits.ncols() {
        log_softmax_col(
            col(logits, j),
            mask_col(mask, j, k),
            col_mut(out.rb_mut(), j),
        );
    }
}

/// Log-probability and entropy of one column: `(log p_a, H = -sum p ln p)` over the allowed
/// entries, with the log-probabilities left in `lp` (as [`log_softmax_col`] gives them) and the
/// probabilities in `p` (0 where masked), which the gradients reuse. The probabilities are the
/// log-softmax's exponentials over their sum, `p_k = e_k / s`, so every exponential is taken
/// once.
///
/// # Panics
/// As [`log_softmax_col`], and if `p` is not as long as `z`.
#[inline]
pub fn logp_entropy_col<T: Scalar>(
    z: &[T],
    a: usize,
    mask: Option<&[u8]>,
    lp: &mut [T],
    p: &mut [T],
) -> (T, T) {
    assert_eq!(lp.len(), z.len(), "nn: log-softmax output length");
    let (m, s) = shifted_exps(z, mask, p);
    let lse = m + s.ln();
    let neg_inf = T::from_f64(f64::NEG_INFINITY);
    let mut h = T::ZERO;
    for (c, ((l, p), v)) in lp.iter_mut().zip(p.iter_mut()).zip(z).enumerate() {
        // A masked entry's ln p is -inf: it adds nothing (not 0 x -inf).
        if allowed(mask, c) {
            *l = *v - lse;
            *p /= s;
            h -= *p * *l;
        } else {
            *l = neg_inf;
            *p = T::ZERO;
        }
    }
    (lp[a], h)
}

/// `log p(a_j)` of every column.
pub fn log_prob<T: Scalar>(
    logits: MatRef<'_, T>,
    mask: Mask<'_>,
    actions: &[usize],
    out: &mut [T],
) {
    let mut lp = [T::ZERO; 256];
    let k = logits.nrows();
    assert!(k <= 256, "nn: at most 256 actions");
    for (j, (o, a)) in out.iter_mut().zip(actions).take(logits.ncols()).enumerate() {
        log_softmax_col(col(logits, j), mask_col(mask, j, k), &mut lp[..k]);
        *o = lp[*a];
    }
}

/// The entropy `-sum_k p_k ln p_k` of every column.
pub fn entropy<T: Scalar>(logits: MatRef<'_, T>, mask: Mask<'_>, out: &mut [T]) {
    let mut lp = [T::ZERO; 256];
    let mut p = [T::ZERO; 256];
    let k = logits.nrows();
    assert!(k <= 256, "nn: at most 256 actions");
    for (j, o) in out.iter_mut().take(logits.ncols()).enumerate() {
        *o = logp_entropy_col(
            col(logits, j),
            0,
            mask_col(mask, j, k),
            &mut lp[..k],
            &mut p[..k],
        )
        .1;
    }
}

/// Gradient w.r.t. the logits of `sum_j (w_logp_j log p_j(a_j) + w_ent_j H_j)`:
/// `d log p_a / dz_k = [k = a] - p_k`, `dH / dz_k = -p_k (ln p_k + H)`, and 0 for a masked
/// logit. Overwrites `dlogits`.
pub fn logp_entropy_backward<T: Scalar>(
    logits: MatRef<'_, T>,
    mask: Mask<'_>,
    actions: &[usize],
    w_logp: &[T],
    w_ent: &[T],
    mut dlogits: MatMut<'_, T>,
) {
    let mut lp = [T::ZERO; 256];
    let mut p = [T::ZERO; 256];
    let k = logits.nrows();
    assert!(k <= 256, "nn: at most 256 actions");
    for j in 0..logits.ncols() {
        let lp = &mut lp[..k];
        let m = mask_col(mask, j, k);
        let p = &mut p[..k];
        let (_, h) = logp_entropy_col(col(logits, j), actions[j], m, lp, p);
        let d = col_mut(dlogits.rb_mut(), j);
        logp_entropy_grad_col(d, lp, p, m, actions[j], h, (w_logp[j], w_ent[j]));
    }
}

/// One column of [`logp_entropy_backward`], from what [`logp_entropy_col`] left (`lp`, `p`,
/// the entropy `h`): `d_k = w_logp ([k = a] - p_k) - w_ent p_k (ln p_k + H)`, 0 where masked.
/// Overwrites `d`.
#[inline]
pub fn logp_entropy_grad_col<T: Scalar>(
    d: &mut [T],
    lp: &[T],
    p: &[T],
    mask: Option<&[u8]>,
    a: usize,
    h: T,
    (w_logp, w_ent): (T, T),
) {
    for (c, ((o, l), &p)) in d.iter_mut().zip(lp).zip(p).enumerate() {
        *o = if allowed(mask, c) {
            let onehot = if c == a { T::ONE } else { T::ZERO };
            w_logp * (onehot - p) - w_ent * p * (*l + h)
        } else {
            T::ZERO
        };
    }
}

/// Draws one action per column from `softmax(logits)` with `rng`, writing the actions and
/// their log-probabilities (as computed by [`log_prob`], so a later loss sees the same value).
///
/// Each draw takes one `f64` uniform `u` in [0, 1) (two 32-bit words of the stream) and returns
/// the first `k` whose cumulative probability (in f64, from the log-softmax) exceeds
/// `u * total`; rounding that leaves `u * total` past the last cumulative value picks the last
/// action of non-zero probability.
///
/// ```
/// use faer::Mat;
/// use sbppo::nn::{log_prob, sample};
/// use sbppo::rng::{Stream, stream};
///
/// let logits = Mat::<f32>::from_fn(17, 5, |k, j| (k * j) as f32 / 20.0);
/// let (mut actions, mut logp, mut check) = ([0usize; 5], [0f32; 5], [0f32; 5]);
/// sample(logits.as_ref(), None, &mut stream(1, Stream::Actions), &mut actions, &mut logp);
/// log_prob(logits.as_ref(), None, &actions, &mut check);
/// assert!(actions.iter().all(|&a| a < 17) && logp == check);
/// // Under a mask allowing actions 0 and 5 only, nothing else is drawn.
/// let mask: Vec<u8> = (0..17 * 5).map(|e| u8::from(e % 17 == 0 || e % 17 == 5)).collect();
/// sample(logits.as_ref(), Some(&mask), &mut stream(2, Stream::Actions), &mut actions, &mut logp);
/// assert!(actions.iter().all(|&a| a == 0 || a == 5));
/// ```
pub fn sample<T: Scalar, R: Rng + ?Sized>(
    logits: MatRef<'_, T>,
    mask: Mask<'_>,
    rng: &mut R,
    actions: &mut [usize],
    logp: &mut [T],
) {
    let k = logits.nrows();
    assert!(k <= 256, "nn: at most 256 actions");
    let b = logits.ncols();
    assert!(
        actions.len() >= b && logp.len() >= b,
        "nn: output slices too short"
    );
    let mut lp = [T::ZERO; 256];
    let mut p = [0.0f64; 256];
    for j in 0..b {
        let lp = &mut lp[..k];
        log_softmax_col(col(logits, j), mask_col(mask, j, k), lp);
        let mut total = 0.0;
        for (q, l) in p[..k].iter_mut().zip(lp.iter()) {
            *q = l.to_f64().exp();
            total += *q;
        }
        let u: f64 = rng.random();
        let target = u * total;
        let mut acc = 0.0;
        let mut choice = None;
        let mut last_nonzero = 0;
        for (c, q) in p[..k].iter().enumerate() {
            if *q > 0.0 {
                last_nonzero = c;
            }
            acc += *q;
            if target < acc {
                choice = Some(c);
                break;
            }
        }
        let a = choice.unwrap_or(last_nonzero);
        actions[j] = a;
        logp[j] = lp[a];
    }
}

/// The most probable allowed action of every column (the first on ties): greedy acting.
pub fn greedy<T: Scalar>(logits: MatRef<'_, T>, mask: Mask<'_>, actions: &mut [usize]) {
    let k = logits.nrows();
    for (j, a) in actions.iter_mut().take(logits.ncols()).enumerate() {
        let m = mask_col(mask, j, k);
        let z = col(logits, j);
        let mut best: Option<usize> = None;
        for c in (0..k).filter(|&c| allowed(m, c)) {
            if best.is_none_or(|b| z[c] > z[b]) {
                best = Some(c);
            }
        }
        *a = best.expect("nn: a mask allows no action");
    }
}

/// The probability mass the mask removes, summed over the columns: for each column, the
/// unmasked softmax's total probability of the masked actions (the mask-hit rate of
/// docs/scenario.md §1.5, before its mean). Computed in f64; 0 without a mask.
///
/// ```
/// use faer::Mat;
/// use sbppo::nn::masked_mass;
///
/// // Two equal logits, one of them masked: half the mass is removed.
/// let logits = Mat::<f32>::zeros(2, 1);
/// assert_eq!(masked_mass(logits.as_ref(), Some(&[1, 0])), 0.5);
/// assert_eq!(masked_mass(logits.as_ref(), None), 0.0);
/// ```
pub fn masked_mass<T: Scalar>(logits: MatRef<'_, T>, mask: Mask<'_>) -> f64 {
    let Some(mask) = mask else { return 0.0 };
    let k = logits.nrows();
    let mut removed = 0.0;
    for j in 0..logits.ncols() {
        let (z, m) = (col(logits, j), &mask[j * k..(j + 1) * k]);
        let top = z.iter().fold(f64::NEG_INFINITY, |a, v| a.max(v.to_f64()));
        let (mut all, mut cut) = (0.0, 0.0);
        for (v, &ok) in z.iter().zip(m) {
            let e = (v.to_f64() - top).exp();
            all += e;
            if ok == 0 {
                cut += e;
            }
        }
        removed += cut / all;
    }
    removed
}
