//! The PPO losses (§3.2.3, docs/scenario.md §3) with their gradients w.r.t. the logits and the
//! values: the clipped surrogate with its entropy bonus (actor branch) and the 0.5 MSE value loss
//! (critic branch).
//!
//! A minibatch may be split across threads; every mean therefore divides by an explicit
//! `denom` (the full minibatch size), so that the chunks' losses, statistics and gradients
//! simply add up. Statistics are accumulated in f64.

use std::ops::{Add, AddAssign};

use faer::prelude::ReborrowMut;
use faer::{MatMut, MatRef};
use serde::{Deserialize, Serialize};

use crate::nn::heads::{col, col_mut, log_softmax_col};
use crate::nn::{Mask, Scalar, logp_entropy_col, logp_entropy_grad_col};

/// The loss hyper-parameters, as [`super::PpoConfig`] sets them ([`super::PpoConfig::loss`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LossConfig {
    /// PPO clip epsilon.
    pub clip_eps: f64,
    /// Entropy bonus coefficient.
    pub entropy_coef: f64,
}

/// Statistics of a (chunk of a) minibatch, each already divided by `denom`, so that adding the
/// chunks' statistics gives the minibatch's.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PolicyStats {
    /// The clipped surrogate loss `-mean(min(r A, clip(r) A))`.
    pub policy_loss: f64,
    /// Mean entropy.
    pub entropy: f64,
    /// The actor-branch loss `policy_loss - entropy_coef * entropy`.
    pub actor_loss: f64,
    /// Mean of `(r - 1) - ln r`.
    pub approx_kl: f64,
    /// Fraction of samples with `|r - 1| > clip_eps`.
    pub clip_frac: f64,
    /// The mask loss `mean(-ln P_allowed)` ([`mask_loss`]), unweighted; 0 when it is off.
    pub mask_loss: f64,
}

impl Add for PolicyStats {
    type Output = PolicyStats;
    fn add(self, o: Self) -> Self {
        PolicyStats {
            policy_loss: self.policy_loss + o.policy_loss,
            entropy: self.entropy + o.entropy,
            actor_loss: self.actor_loss + o.actor_loss,
            approx_kl: self.approx_kl + o.approx_kl,
            clip_frac: self.clip_frac + o.clip_frac,
            mask_loss: self.mask_loss + o.mask_loss,
        }
    }
}

impl AddAssign for PolicyStats {
    fn add_assign(&mut self, o: Self) {
        *self = *self + o;
    }
}

/// The actor-branch loss `-mean(min(r A, clip(r, 1-eps, 1+eps) A)) - c mean(H)` with
/// `r = exp(logp_new - logp_old)`, and its gradient w.r.t. the logits, written into `dlogits`
/// (overwritten). Per sample, `d(-min)/d logp_new` is `-r A` when the unclipped term is the
/// minimum (`r A <= clip(r) A`, which includes every `r` inside the clip range) and 0
/// otherwise. Under an action `mask` (see [`crate::nn::Mask`]) every term is that of the
/// masked distribution: the log-probabilities in the ratio, the entropy, and a zero gradient
/// for masked logits.
///
/// ```
/// use faer::Mat;
/// use sbppo::nn::log_prob;
/// use sbppo::ppo::{PpoConfig, policy_loss};
///
/// // At the rollout policy itself (ratio 1) the surrogate is -mean(A).
/// let logits = Mat::<f64>::from_fn(17, 2, |k, j| (k + j) as f64 / 10.0);
/// let (actions, adv) = ([3, 9], [1.0, 3.0]);
/// let mut old = [0.0; 2];
/// log_prob(logits.as_ref(), None, &actions, &mut old);
/// let mut d = Mat::<f64>::zeros(17, 2);
/// let st = policy_loss(logits.as_ref(), None, &actions, &old, &adv, 2, &PpoConfig::default().loss(), d.as_mut());
/// assert!((st.policy_loss + 2.0).abs() < 1e-12 && st.clip_frac == 0.0);
/// ```
///
/// # Panics
/// If the slices are shorter than the number of columns, or `denom` is 0.
#[allow(clippy::too_many_arguments)]
pub fn policy_loss<T: Scalar>(
    logits: MatRef<'_, T>,
    mask: Mask<'_>,
    actions: &[usize],
    logp_old: &[T],
    advantages: &[T],
    denom: usize,
    cfg: &LossConfig,
    mut dlogits: MatMut<'_, T>,
) -> PolicyStats {
    let k = logits.nrows();
    let b = logits.ncols();
    assert!(k <= 256, "ppo: at most 256 actions");
    assert!(denom > 0, "ppo: zero denominator");
    assert!(
        actions.len() >= b && logp_old.len() >= b && advantages.len() >= b,
        "ppo: loss inputs shorter than the batch"
    );
    assert_eq!(dlogits.shape(), logits.shape(), "ppo: dlogits shape");
    let inv = T::from_f64(1.0 / denom as f64);
    let coef = T::from_f64(cfg.entropy_coef);
    let lo = T::from_f64(1.0 - cfg.clip_eps);
    let hi = T::from_f64(1.0 + cfg.clip_eps);
    let mut st = PolicyStats::default();
    let mut lp = [T::ZERO; 256];
    let mut p = [T::ZERO; 256];
    for j in 0..b {
        let z = col(logits, j);
        let lp = &mut lp[..k];
        let a = actions[j];
        let m = mask.map(|m| &m[j * k..(j + 1) * k]);
        let p = &mut p[..k];
        let (logp, h) = logp_entropy_col(z, a, m, lp, p);
        let log_ratio = logp - logp_old[j];
        let r = log_ratio.exp();
        let adv = advantages[j];
        let s1 = r * adv;
        let s2 = r.max(lo).min(hi) * adv;
        let unclipped = s1 <= s2;
        let loss = -(if unclipped { s1 } else { s2 });
        st.policy_loss += loss.to_f64();
        st.entropy += h.to_f64();
        st.approx_kl += (r - T::ONE - log_ratio).to_f64();
        if (r - T::ONE).abs() > T::from_f64(cfg.clip_eps) {
            st.clip_frac += 1.0;
        }
        // d loss / d logp, then through the log-softmax; entropy term: -c dH/dz.
        let g_logp = if unclipped { -s1 * inv } else { T::ZERO };
        let g_ent = -coef * inv;
        let d = col_mut(dlogits.rb_mut(), j);
        logp_entropy_grad_col(d, lp, p, m, a, h, (g_logp, g_ent));
    }
    let inv = 1.0 / denom as f64;
    st.policy_loss *= inv;
    st.entropy *= inv;
    st.approx_kl *= inv;
    st.clip_frac *= inv;
    st.actor_loss = st.policy_loss - cfg.entropy_coef * st.entropy;
    st
}

/// The critic-branch loss `0.5 * mean((v - target)^2)` (docs/scenario.md §3: "0.5 MSE", no value
/// clipping) over `denom`, with `dvalues = (v - target) / denom` (overwritten). Returns the loss.
pub fn value_loss<T: Scalar>(values: &[T], targets: &[T], denom: usize, dvalues: &mut [T]) -> f64 {
    assert!(denom > 0, "ppo: zero denominator");
    assert!(
        targets.len() >= values.len() && dvalues.len() >= values.len(),
        "ppo: slices too short"
    );
    let inv = T::from_f64(1.0 / denom as f64);
    let mut s = 0.0f64;
    for ((v, t), d) in values.iter().zip(targets).zip(dvalues.iter_mut()) {
        let e = *v - *t;
        s += e.to_f64() * e.to_f64();
        *d = e * inv;
    }
    0.5 * s / denom as f64
}

/// The warm start's cloning loss (docs/scenario.md §3.2) `weight * mean(-log pi(label | o))`
/// over `denom`, with its gradient w.r.t. the logits *added* to `dlogits` (so that it joins
/// the surrogate's): `weight (p_k - [k = label]) / denom`, and 0 for a masked logit. The
/// probabilities are those of the masked distribution under a `mask`, which must allow every
/// label. Returns the unweighted mean `-log pi(label | o)` over `denom`.
///
/// # Panics
/// If `labels` is shorter than the number of columns, or `denom` is 0.
pub fn cross_entropy<T: Scalar>(
    logits: MatRef<'_, T>,
    mask: Mask<'_>,
    labels: &[usize],
    denom: usize,
    weight: f64,
    mut dlogits: MatMut<'_, T>,
) -> f64 {
    let k = logits.nrows();
    let b = logits.ncols();
    assert!(k <= 256, "ppo: at most 256 actions");
    assert!(denom > 0, "ppo: zero denominator");
    assert!(labels.len() >= b, "ppo: fewer labels than the batch");
    assert_eq!(dlogits.shape(), logits.shape(), "ppo: dlogits shape");
    let w = T::from_f64(weight / denom as f64);
    let mut lp = [T::ZERO; 256];
    let mut p = [T::ZERO; 256];
    let mut sum = 0.0;
    for j in 0..b {
        let z = col(logits, j);
        let lp = &mut lp[..k];
        let a = labels[j];
        let m = mask.map(|m| &m[j * k..(j + 1) * k]);
        let p = &mut p[..k];
        let (logp, _) = logp_entropy_col(z, a, m, lp, p);
        sum -= logp.to_f64();
        let d = col_mut(dlogits.rb_mut(), j);
        for (c, (o, &p)) in d.iter_mut().zip(p.iter()).enumerate() {
            if m.is_none_or(|m| m[c] != 0) {
                let onehot = if c == a { T::ONE } else { T::ZERO };
                *o += w * (p - onehot);
            }
        }
    }
    sum / denom as f64
}

/// The auxiliary mask loss (docs/scenario.md §3) `weight * mean(-ln P_allowed)` over `denom`,
/// where `P_allowed` is the total probability the *unmasked* softmax of a column's logits gives
/// the actions its `mask` allows: it teaches the raw network the mask, so that it needs the
/// mask less. Its gradient w.r.t. the logits is *added* to `dlogits`: `weight (p_a - q_a) /
/// denom`, with `p` the unmasked softmax and `q` the masked one (0 at a masked action), i.e.
/// `p_a` for a masked action and `p_a - p_a / P_allowed` for an allowed one. Returns the
/// unweighted mean `-ln P_allowed` over `denom`. A column whose mask allows nothing adds
/// nothing (the masks always allow braking).
///
/// # Panics
/// If `mask` is shorter than the logits, or `denom` is 0.
pub fn mask_loss<T: Scalar>(
    logits: MatRef<'_, T>,
    mask: &[u8],
    denom: usize,
    weight: f64,
    mut dlogits: MatMut<'_, T>,
) -> f64 {
    let k = logits.nrows();
    let b = logits.ncols();
    assert!(k <= 256, "ppo: at most 256 actions");
    assert!(denom > 0, "ppo: zero denominator");
    assert!(mask.len() >= k * b, "ppo: mask shorter than the batch");
    assert_eq!(dlogits.shape(), logits.shape(), "ppo: dlogits shape");
    let w = T::from_f64(weight / denom as f64);
    let (mut all, mut allowed) = ([T::ZERO; 256], [T::ZERO; 256]);
    let mut sum = 0.0;
    for j in 0..b {
        let z = col(logits, j);
        let m = &mask[j * k..(j + 1) * k];
        let Some(first) = m.iter().position(|&x| x != 0) else {
            continue;
        };
        let (all, allowed) = (&mut all[..k], &mut allowed[..k]);
        log_softmax_col(z, None, all);
        log_softmax_col(z, Some(m), allowed);
        // ln p_a - ln q_a = ln P_allowed for any allowed a.
        sum += (allowed[first] - all[first]).to_f64();
        let d = col_mut(dlogits.rb_mut(), j);
        for (c, o) in d.iter_mut().enumerate() {
            let q = if m[c] != 0 { allowed[c].exp() } else { T::ZERO };
            *o += w * (all[c].exp() - q);
        }
    }
    sum / denom as f64
}
