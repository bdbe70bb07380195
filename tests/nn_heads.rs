//! The categorical head, the PPO losses and their gradients (f64 finite differences), and
//! `expf`, the exponential of the `f32` head.
//! Error measure: `rel = |a - n| / max(|a| + |n|, floor)`, five-point central differences
//! with step h; each test states h, floor and tolerance.

mod common;

use common::fd;
use faer::{Mat, MatRef};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sbppo::nn::{
    N_ACTIONS, Scalar, entropy, expf, greedy, log_prob, log_softmax, logp_entropy_backward,
    masked_mass, sample,
};
use sbppo::ppo::{PpoConfig, cross_entropy, mask_loss, policy_loss, value_loss};

const K: usize = N_ACTIONS;

fn flat(m: MatRef<'_, f64>) -> Vec<f64> {
    (0..m.ncols())
        .flat_map(|j| (0..m.nrows()).map(move |i| m[(i, j)]))
        .collect()
}

#[test]
fn log_softmax_is_stable_and_normalised() {
    // sum_k exp(log p_k) = 1 within 1e-12 for moderate and +-1000-shifted logits (the shift
    // costs ulp(1000) ~ 1e-13 per entry); no NaN / inf.
    let mut z = fd::uniform(1, K * 3, -3.0, 3.0);
    for v in &mut z[K..2 * K] {
        *v += 1000.0;
    }
    for v in &mut z[2 * K..] {
        *v -= 1000.0;
    }
    let zm = MatRef::from_column_major_slice(&z, K, 3);
    let mut lp = Mat::<f64>::zeros(K, 3);
    log_softmax(zm, None, lp.as_mut());
    for j in 0..3 {
        let s: f64 = (0..K).map(|k| lp[(k, j)].exp()).sum();
        assert!((s - 1.0).abs() <= 1e-12, "column {j}: sum {s}");
        assert!((0..K).all(|k| lp[(k, j)].is_finite()));
    }
    // The shifted columns have the same log-probabilities as the unshifted one, to 1e-12.
    for k in 0..K {
        assert!(
            (lp[(k, 0)] - (z[k] - z[..K].iter().map(|v| v.exp()).sum::<f64>().ln())).abs() < 1e-12
        );
    }
    let mut h = vec![0.0; 3];
    entropy(zm, None, &mut h);
    assert!(
        h.iter()
            .all(|v| v.is_finite() && *v > 0.0 && *v <= (K as f64).ln() + 1e-12)
    );
}

#[test]
fn log_prob_and_entropy_fd() {
    // L = sum_j (w_j log p_j(a_j) + v_j H_j) w.r.t. every logit of 30 columns;
    // h = 1e-4, floor 1e-8, tolerance 1e-6.
    let b = 30;
    let mut z = fd::uniform(2, K * b, -3.0, 3.0);
    let actions: Vec<usize> = fd::coords(3, 1000, b).iter().map(|c| c % K).collect();
    let w = fd::uniform(4, b, -1.0, 1.0);
    let v = fd::uniform(5, b, -1.0, 1.0);
    // Both terms together, then log-prob alone and entropy alone.
    let zeros = vec![0.0; b];
    for (name, wl, we) in [
        ("log-prob + entropy", &w, &v),
        ("log-prob", &w, &zeros),
        ("entropy", &zeros, &v),
    ] {
        let mut g = Mat::<f64>::zeros(K, b);
        logp_entropy_backward(
            MatRef::from_column_major_slice(&z, K, b),
            None,
            &actions,
            wl,
            we,
            g.as_mut(),
        );
        let g = flat(g.as_ref());
        let mut f = |z: &[f64]| {
            let zm = MatRef::from_column_major_slice(z, K, b);
            let (mut lp, mut h) = (vec![0.0; b], vec![0.0; b]);
            log_prob(zm, None, &actions, &mut lp);
            entropy(zm, None, &mut h);
            fd::sum((0..b).map(|j| wl[j] * lp[j] + we[j] * h[j]))
        };
        fd::check(name, &mut f, &mut z, &g, 0..K * b, 1e-4, 1e-6, 1e-6);
    }
}

/// Logits, actions and `logp_old` such that `r_j = exp(logp_new - logp_old)` equals `ratios[j]`.
fn surrogate_case(seed: u64, ratios: &[f64]) -> (Vec<f64>, Vec<usize>, Vec<f64>) {
    let b = ratios.len();
    let z = fd::uniform(seed, K * b, -2.0, 2.0);
    let actions: Vec<usize> = (0..b).map(|j| (j * 7 + seed as usize) % K).collect();
    let mut lp = vec![0.0; b];
    log_prob(
        MatRef::from_column_major_slice(&z, K, b),
        None,
        &actions,
        &mut lp,
    );
    let old: Vec<f64> = lp.iter().zip(ratios).map(|(l, r)| l - r.ln()).collect();
    (z, actions, old)
}

#[test]
fn clipped_surrogate_fd_all_regions() {
    // Five regions (eps = 0.2), 8 columns each, denominators larger than the chunk (32 = 4x):
    //   r = 0.5 with A > 0 (unclipped term is the min: gradient flows),
    //   r = 0.5 with A < 0 (clipped: only the entropy gradient),
    //   r = 1.5 with A > 0 (clipped), r = 1.5 with A < 0 (unclipped),
    //   r in {0.9, 1.1} inside the range with A of both signs (unclipped).
    // A step of 2h = 2e-4 on a logit moves r by at most 2e-4 r, far from 0.8 / 1.2.
    // h = 1e-4, floor 1e-8, tolerance 1e-6. Statistics checked against direct formulas (1e-14).
    let cfg = PpoConfig::default().loss();
    let cases: [(&str, f64, f64, bool); 6] = [
        ("r<1-eps, A>0", 0.5, 1.0, true),
        ("r<1-eps, A<0", 0.5, -1.0, false),
        ("r>1+eps, A>0", 1.5, 1.0, false),
        ("r>1+eps, A<0", 1.5, -1.0, true),
        ("inside r=0.9, A mixed", 0.9, 0.0, true),
        ("inside r=1.1, A mixed", 1.1, 0.0, true),
    ];
    let b = 8;
    let denom = 4 * b;
    for (ci, (name, r, sign, flows)) in cases.into_iter().enumerate() {
        let ratios = vec![r; b];
        let (mut z, actions, old) = surrogate_case(10 + ci as u64, &ratios);
        let adv: Vec<f64> = fd::uniform(20 + ci as u64, b, 0.2, 2.0)
            .iter()
            .enumerate()
            .map(|(j, a)| {
                if sign == 0.0 {
                    if j % 2 == 0 { *a } else { -*a }
                } else {
                    sign * a
                }
            })
            .collect();
        let mut g = Mat::<f64>::zeros(K, b);
        let st = policy_loss(
            MatRef::from_column_major_slice(&z, K, b),
            None,
            &actions,
            &old,
            &adv,
            denom,
            &cfg,
            g.as_mut(),
        );
        let g = flat(g.as_ref());
        // Statistics by the formulas.
        let lo = 1.0 - cfg.clip_eps;
        let hi = 1.0 + cfg.clip_eps;
        let mut h = vec![0.0; b];
        entropy(MatRef::from_column_major_slice(&z, K, b), None, &mut h);
        let pl: f64 = (0..b)
            .map(|j| -(r * adv[j]).min(r.clamp(lo, hi) * adv[j]))
            .sum::<f64>()
            / denom as f64;
        let ent: f64 = h.iter().sum::<f64>() / denom as f64;
        let kl = b as f64 * ((r - 1.0) - r.ln()) / denom as f64;
        let cf = if (r - 1.0).abs() > cfg.clip_eps {
            b as f64 / denom as f64
        } else {
            0.0
        };
        assert!(
            (st.policy_loss - pl).abs() <= 1e-14,
            "{name}: policy loss {} vs {pl}",
            st.policy_loss
        );
        assert!((st.entropy - ent).abs() <= 1e-14, "{name}: entropy");
        assert!(
            (st.approx_kl - kl).abs() <= 1e-14,
            "{name}: approx kl {} vs {kl}",
            st.approx_kl
        );
        assert!((st.clip_frac - cf).abs() <= 1e-15, "{name}: clip frac");
        assert!((st.actor_loss - (pl - cfg.entropy_coef * ent)).abs() <= 1e-14);
        // Gradient: the entropy part alone when clipped, more when the surrogate flows.
        let mut ge = Mat::<f64>::zeros(K, b);
        let w_ent = vec![-cfg.entropy_coef / denom as f64; b];
        logp_entropy_backward(
            MatRef::from_column_major_slice(&z, K, b),
            None,
            &actions,
            &vec![0.0; b],
            &w_ent,
            ge.as_mut(),
        );
        let diff = g
            .iter()
            .zip(flat(ge.as_ref()))
            .map(|(a, e)| (a - e).abs())
            .fold(0.0, f64::max);
        if flows {
            assert!(diff > 1e-4, "{name}: the surrogate gradient should flow");
        } else {
            assert!(
                diff <= 1e-16,
                "{name}: clipped samples must only carry the entropy gradient ({diff:e})"
            );
        }
        let mut f = |z: &[f64]| {
            let mut scratch = Mat::<f64>::zeros(K, b);
            policy_loss(
                MatRef::from_column_major_slice(z, K, b),
                None,
                &actions,
                &old,
                &adv,
                denom,
                &cfg,
                scratch.as_mut(),
            )
            .actor_loss
        };
        fd::check(
            &format!("surrogate {name}"),
            &mut f,
            &mut z,
            &g,
            0..K * b,
            1e-4,
            1e-8,
            1e-6,
        );
    }
}

#[test]
fn loss_chunks_add_up() {
    // Two chunks with the full denominator give the full batch's statistics (to 1e-15) and
    // exactly the same per-column gradients.
    let cfg = PpoConfig::default().loss();
    let b = 40;
    let ratios: Vec<f64> = fd::uniform(30, b, 0.6, 1.4);
    let (z, actions, old) = surrogate_case(31, &ratios);
    let adv = fd::uniform(32, b, -2.0, 2.0);
    let zm = MatRef::from_column_major_slice(&z, K, b);
    let mut g = Mat::<f64>::zeros(K, b);
    let full = policy_loss(zm, None, &actions, &old, &adv, b, &cfg, g.as_mut());
    let mut g1 = Mat::<f64>::zeros(K, 15);
    let mut g2 = Mat::<f64>::zeros(K, 25);
    let s1 = policy_loss(
        zm.subcols(0, 15),
        None,
        &actions[..15],
        &old[..15],
        &adv[..15],
        b,
        &cfg,
        g1.as_mut(),
    );
    let s2 = policy_loss(
        zm.subcols(15, 25),
        None,
        &actions[15..],
        &old[15..],
        &adv[15..],
        b,
        &cfg,
        g2.as_mut(),
    );
    let sum = s1 + s2;
    for (a, c) in [
        (full.policy_loss, sum.policy_loss),
        (full.entropy, sum.entropy),
        (full.approx_kl, sum.approx_kl),
        (full.clip_frac, sum.clip_frac),
        (full.actor_loss, sum.actor_loss),
    ] {
        assert!((a - c).abs() <= 1e-15, "{a} vs {c}");
    }
    for j in 0..b {
        for k in 0..K {
            let c = if j < 15 { g1[(k, j)] } else { g2[(k, j - 15)] };
            assert_eq!(g[(k, j)], c);
        }
    }
}

#[test]
fn value_loss_fd() {
    // 0.5 mean((v - t)^2) over denom 50 for 30 values; h = 1e-4, floor 1e-8, tolerance 1e-8
    // (quadratic: the five-point difference is exact up to rounding).
    let b = 30;
    let mut v = fd::uniform(40, b, -2.0, 2.0);
    let t = fd::uniform(41, b, -2.0, 2.0);
    let mut dv = vec![0.0; b];
    let loss = value_loss(&v, &t, 50, &mut dv);
    let direct: f64 = v
        .iter()
        .zip(&t)
        .map(|(a, b)| 0.5 * (a - b) * (a - b))
        .sum::<f64>()
        / 50.0;
    assert!((loss - direct).abs() <= 1e-15);
    let mut f = |v: &[f64]| {
        let mut s = vec![0.0; b];
        value_loss(v, &t, 50, &mut s)
    };
    fd::check("value loss", &mut f, &mut v, &dv, 0..b, 1e-4, 1e-8, 1e-8);
}

#[test]
fn sampler_matches_softmax_and_is_seeded() {
    // 100,000 draws (seed 2024) from one fixed column: |freq_k - p_k| <= 0.005 for every k
    // (the standard deviation of a frequency is at most 0.0016 here); the returned log-probs are
    // log_prob's; same seed gives the same actions; another seed gives different ones.
    let z32: Vec<f32> = fd::uniform(50, K, -2.0, 2.0)
        .iter()
        .map(|v| *v as f32)
        .collect();
    let zm = MatRef::from_column_major_slice(&z32, K, 1);
    let mut lp = Mat::<f32>::zeros(K, 1);
    log_softmax(zm, None, lp.as_mut());
    let p: Vec<f64> = (0..K).map(|k| f64::from(lp[(k, 0)]).exp()).collect();
    let draws = 100_000;
    let run = |seed: u64| {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut acts = Vec::with_capacity(draws);
        let (mut a, mut l) = ([0usize], [0f32]);
        for _ in 0..draws {
            sample(zm, None, &mut rng, &mut a, &mut l);
            assert_eq!(l[0], lp[(a[0], 0)]);
            acts.push(a[0]);
        }
        acts
    };
    let acts = run(2024);
    let mut counts = [0usize; K];
    for a in &acts {
        counts[*a] += 1;
    }
    let worst = (0..K)
        .map(|k| (counts[k] as f64 / draws as f64 - p[k]).abs())
        .fold(0.0, f64::max);
    let chi2: f64 = (0..K)
        .map(|k| (counts[k] as f64 - p[k] * draws as f64).powi(2) / (p[k] * draws as f64))
        .sum();
    println!("sampler: worst |freq - p| = {worst:.5}, chi2 = {chi2:.1} (16 dof) (p = {p:.4?})");
    assert!(worst <= 0.005, "worst |freq - p| = {worst}");
    // Also a goodness-of-fit bound: chi2 with 16 degrees of freedom exceeds 39.3 with
    // probability 0.001.
    assert!(chi2 <= 39.3, "chi2 = {chi2}");
    assert_eq!(acts, run(2024));
    assert_ne!(acts[..100], run(2025)[..100]);

    // A batch of columns draws one uniform per column, in column order.
    let b = 50;
    let zb: Vec<f32> = fd::uniform(51, K * b, -2.0, 2.0)
        .iter()
        .map(|v| *v as f32)
        .collect();
    let zbm = MatRef::from_column_major_slice(&zb, K, b);
    let (mut a1, mut l1) = (vec![0usize; b], vec![0f32; b]);
    sample(
        zbm,
        None,
        &mut ChaCha8Rng::seed_from_u64(9),
        &mut a1,
        &mut l1,
    );
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    for j in 0..b {
        let (mut a, mut l) = ([0usize], [0f32]);
        sample(zbm.subcols(j, 1), None, &mut rng, &mut a, &mut l);
        assert_eq!((a[0], l[0]), (a1[j], l1[j]));
    }
    let mut lpb = vec![0f32; b];
    log_prob(zbm, None, &a1, &mut lpb);
    assert_eq!(lpb, l1);
}

/// A seeded mask of `b` columns: about half the actions allowed, the taken action and at least
/// one more always among them.
fn mask_for(seed: u64, actions: &[usize]) -> Vec<u8> {
    let u = fd::uniform(seed, K * actions.len(), 0.0, 1.0);
    let mut m: Vec<u8> = u.iter().map(|&x| u8::from(x < 0.5)).collect();
    for (j, &a) in actions.iter().enumerate() {
        m[j * K + a] = 1;
        m[j * K + (a + 1) % K] = 1;
    }
    m
}

#[test]
fn masked_log_prob_entropy_and_surrogate_fd() {
    // The masked distribution's log-prob and entropy, and the clipped surrogate on it, against
    // central differences w.r.t. every logit (h = 1e-4, floor 1e-8, tolerance 1e-6); masked
    // logits get exactly zero gradient, and moving them changes nothing.
    let b = 24;
    let mut z = fd::uniform(12, K * b, -3.0, 3.0);
    let actions: Vec<usize> = fd::coords(13, 1000, b).iter().map(|c| c % K).collect();
    let mask = mask_for(14, &actions);
    let (w, v) = (fd::uniform(15, b, -1.0, 1.0), fd::uniform(16, b, -1.0, 1.0));
    let mut g = Mat::<f64>::zeros(K, b);
    logp_entropy_backward(
        MatRef::from_column_major_slice(&z, K, b),
        Some(&mask),
        &actions,
        &w,
        &v,
        g.as_mut(),
    );
    let g = flat(g.as_ref());
    for (e, &m) in mask.iter().enumerate() {
        if m == 0 {
            assert_eq!(g[e], 0.0, "masked logit {e} has a gradient");
        }
    }
    let mut f = |z: &[f64]| {
        let zm = MatRef::from_column_major_slice(z, K, b);
        let (mut lp, mut h) = (vec![0.0; b], vec![0.0; b]);
        log_prob(zm, Some(&mask), &actions, &mut lp);
        entropy(zm, Some(&mask), &mut h);
        fd::sum((0..b).map(|j| w[j] * lp[j] + v[j] * h[j]))
    };
    fd::check(
        "masked log-prob + entropy",
        &mut f,
        &mut z,
        &g,
        0..K * b,
        1e-4,
        1e-8,
        1e-6,
    );

    // The surrogate at ratios in and out of the clip range, on the masked distribution.
    let mut lp = vec![0.0; b];
    log_prob(
        MatRef::from_column_major_slice(&z, K, b),
        Some(&mask),
        &actions,
        &mut lp,
    );
    let ratios: Vec<f64> = (0..b).map(|j| 0.6 + 0.05 * j as f64).collect();
    let old: Vec<f64> = lp.iter().zip(&ratios).map(|(l, r)| l - r.ln()).collect();
    let adv = fd::uniform(17, b, -2.0, 2.0);
    let cfg = PpoConfig::default().loss();
    let mut d = Mat::<f64>::zeros(K, b);
    policy_loss(
        MatRef::from_column_major_slice(&z, K, b),
        Some(&mask),
        &actions,
        &old,
        &adv,
        b,
        &cfg,
        d.as_mut(),
    );
    let d = flat(d.as_ref());
    assert!(mask.iter().zip(&d).all(|(&m, &g)| m == 1 || g == 0.0));
    let mut f = |z: &[f64]| {
        let mut scratch = Mat::<f64>::zeros(K, b);
        policy_loss(
            MatRef::from_column_major_slice(z, K, b),
            Some(&mask),
            &actions,
            &old,
            &adv,
            b,
            &cfg,
            scratch.as_mut(),
        )
        .actor_loss
    };
    // Skip coordinates within 1e-3 of a ratio's clip boundary (the loss has a kink there).
    let safe: Vec<usize> = (0..K * b)
        .filter(|&e| {
            let r = ratios[e / K];
            (r - 0.8).abs() > 1e-3 && (r - 1.2).abs() > 1e-3
        })
        .collect();
    fd::check(
        "masked surrogate",
        &mut f,
        &mut z,
        &d,
        safe,
        1e-4,
        1e-8,
        1e-6,
    );
}

#[test]
fn a_masked_action_is_never_sampled_and_its_log_prob_is_the_masked_one() {
    let b = 2_000;
    let z = fd::uniform(21, K * b, -2.0, 2.0);
    let zm = MatRef::from_column_major_slice(&z, K, b);
    let actions0: Vec<usize> = (0..b).map(|j| j % K).collect();
    let mask = mask_for(22, &actions0);
    let (mut actions, mut logp) = (vec![0usize; b], vec![0.0; b]);
    sample(
        zm,
        Some(&mask),
        &mut ChaCha8Rng::seed_from_u64(5),
        &mut actions,
        &mut logp,
    );
    let mut check = vec![0.0; b];
    log_prob(zm, Some(&mask), &actions, &mut check);
    for j in 0..b {
        assert_eq!(
            mask[j * K + actions[j]],
            1,
            "column {j}: a masked action was drawn"
        );
    }
    assert_eq!(
        logp, check,
        "the stored log-prob is not the masked distribution's"
    );
    // Greedy picks the largest allowed logit.
    let mut g = vec![0usize; b];
    greedy(zm, Some(&mask), &mut g);
    for j in 0..b {
        let best = (0..K)
            .filter(|&c| mask[j * K + c] == 1)
            .max_by(|&a, &c| z[j * K + a].total_cmp(&z[j * K + c]))
            .unwrap();
        assert_eq!(g[j], best);
    }
}

#[test]
fn cross_entropy_to_labels_fd() {
    // The warm start's cloning loss w * mean(-log pi(label)) over denom 40 for 24 columns,
    // unmasked and masked, against central differences w.r.t. every logit (h = 1e-4, floor
    // 1e-8, tolerance 1e-6). The gradient is added to what dlogits holds; masked logits get
    // none; the returned value is the unweighted mean, checked against log_prob (1e-14).
    let (b, denom, w) = (24, 40, 0.7);
    let z0 = fd::uniform(21, K * b, -3.0, 3.0);
    let labels: Vec<usize> = fd::coords(22, 1000, b).iter().map(|c| c % K).collect();
    let masked = mask_for(23, &labels);
    for (name, mask) in [("unmasked", None), ("masked", Some(&masked[..]))] {
        let mut z = z0.clone();
        let base = fd::uniform(24, K * b, -1.0, 1.0);
        let mut g = Mat::<f64>::from_fn(K, b, |i, j| base[j * K + i]);
        let ce = cross_entropy(
            MatRef::from_column_major_slice(&z, K, b),
            mask,
            &labels,
            denom,
            w,
            g.as_mut(),
        );
        let mut g = flat(g.as_ref());
        // What the loss added, with the starting contents taken back out.
        for (d, b0) in g.iter_mut().zip(&base) {
            *d -= b0;
        }
        let mut lp = vec![0.0; b];
        log_prob(
            MatRef::from_column_major_slice(&z, K, b),
            mask,
            &labels,
            &mut lp,
        );
        let direct = -lp.iter().sum::<f64>() / denom as f64;
        assert!((ce - direct).abs() <= 1e-14, "{name}: {ce} vs {direct}");
        if let Some(m) = mask {
            for (e, &allowed) in m.iter().enumerate() {
                if allowed == 0 {
                    assert!(g[e].abs() <= 1e-15, "{name}: masked logit {e} moved");
                }
            }
        }
        let mut f = |z: &[f64]| {
            let mut lp = vec![0.0; b];
            log_prob(
                MatRef::from_column_major_slice(z, K, b),
                mask,
                &labels,
                &mut lp,
            );
            -w * fd::sum(lp.iter().copied()) / denom as f64
        };
        let coords: Vec<usize> = (0..K * b)
            .filter(|&e| mask.is_none_or(|m| m[e] != 0))
            .collect();
        fd::check(name, &mut f, &mut z, &g, coords, 1e-4, 1e-8, 1e-6);
    }
}

#[test]
fn the_mask_hit_mass_is_the_unmasked_probability_of_the_masked_actions() {
    let b = 300;
    // Logits up to +-30: the unmasked softmax is far from uniform.
    let z = fd::uniform(23, K * b, -30.0, 30.0);
    let zm = MatRef::from_column_major_slice(&z, K, b);
    let mask = mask_for(24, &(0..b).map(|j| (7 * j) % K).collect::<Vec<_>>());
    let mut lp = Mat::<f64>::zeros(K, b);
    log_softmax(zm, None, lp.as_mut());
    let expected: f64 = (0..b)
        .map(|j| {
            (0..K)
                .filter(|&c| mask[j * K + c] == 0)
                .map(|c| lp[(c, j)].exp())
                .sum::<f64>()
        })
        .sum();
    let got = masked_mass(zm, Some(&mask));
    assert!(
        (got - expected).abs() <= 1e-12 * b as f64,
        "{got} vs {expected}"
    );
    assert!(got > 0.0 && got < b as f64);
    assert_eq!(masked_mass(zm, None), 0.0);
    assert_eq!(masked_mass(zm, Some(&vec![1u8; K * b])), 0.0);
}

/// `expf` at inputs around every branch of glibc's `expf` (0, subnormal inputs, the overflow
/// bound, the underflow bounds, infinities, NaN) and ordinary ones: the outputs glibc 2.36's
/// `expf` gave on x86-64 with FMA, recorded as bits. Runs on every platform.
#[test]
fn expf_gives_the_recorded_outputs_of_glibcs_expf() {
    let cases: [(u32, u32); 38] = [
        (0x00000000, 0x3f800000), // 0e0
        (0x80000000, 0x3f800000), // -0e0
        (0x3f800000, 0x402df854), // 1e0
        (0xbf800000, 0x3ebc5ab2), // -1e0
        (0x3f000000, 0x3fd3094c), // 5e-1
        (0x322bcc77, 0x3f800000), // 1e-8
        (0x8da24260, 0x3f800000), // -1e-30
        (0x41200000, 0x46ac14ee), // 1e1
        (0xc1200000, 0x383e6bce), // -1e1
        (0x42afcccd, 0x7ee0dcae), // 8.79e1
        (0x42b00000, 0x7ef882b7), // 8.8e1
        (0x42b10000, 0x7f4cdcc4), // 8.85e1
        (0x42b17217, 0x7f7fff84), // 8.872283e1
        (0x42b17218, 0x7f800000), // 8.872284e1
        (0x42b17220, 0x7f800000), // 8.87229e1
        (0x42c80000, 0x7f800000), // 1e2
        (0xc2ae0000, 0x00b33687), // -8.7e1
        (0xc2b00000, 0x0041edc4), // -8.8e1
        (0xc2c80000, 0x0000001b), // -1e2
        (0xc2ce0000, 0x00000001), // -1.03e2
        (0xc2ce8ed9, 0x00000001), // -1.03279e2
        (0xc2cf0000, 0x00000001), // -1.035e2
        (0xc2cff1aa, 0x00000001), // -1.03972e2
        (0xc2d00000, 0x00000000), // -1.04e2
        (0x7f800000, 0x7f800000), // inf
        (0xff800000, 0x00000000), // -inf
        (0x7fc00000, 0x7fc00000), // NaN
        (0x00000001, 0x3f800000), // 1e-45
        (0x80000001, 0x3f800000), // -1e-45
        (0x3f317218, 0x40000000), // 6.931472e-1
        (0xc2aeac50, 0x007fffe6), // -8.733655e1
        (0xc2ce8ece, 0x00000001), // -1.03278915e2
        (0xc2ce8ecf, 0x00000001), // -1.0327892e2
        (0xc2ce8ed0, 0x00000001), // -1.0327893e2
        (0xc2cff1b3, 0x00000001), // -1.0397207e2
        (0xc2cff1b4, 0x00000001), // -1.0397208e2
        (0xc2cff1b5, 0x00000000), // -1.03972084e2
        (0x42b17216, 0x7f7fff04), // 8.8722824e1
    ];
    for (x, want) in cases {
        let got = expf(f32::from_bits(x)).to_bits();
        if f32::from_bits(want).is_nan() {
            assert!(
                f32::from_bits(got).is_nan(),
                "expf({x:#010x}) = {got:#010x}, not NaN"
            );
        } else {
            assert_eq!(
                got, want,
                "expf({x:#010x}) = {got:#010x}, glibc {want:#010x}"
            );
        }
    }
}

/// `expf` against the platform's own `f32::exp` for all 2^32 inputs, where that is glibc's
/// `expf` in its FMA variant (x86-64 Linux on a CPU with FMA): the same bits for every input
/// (NaN for NaN). About 30 s in release on two threads.
#[cfg(all(target_arch = "x86_64", target_os = "linux", target_env = "gnu"))]
#[test]
fn expf_is_glibcs_expf_for_every_input() {
    if !std::arch::is_x86_feature_detected!("fma") {
        eprintln!("skipped: without FMA glibc takes another variant of expf");
        return;
    }
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(8) as u64;
    let span = (1u64 << 32).div_ceil(threads);
    let mismatches: Vec<(u32, u32, u32)> = std::thread::scope(|s| {
        let parts: Vec<_> = (0..threads)
            .map(|t| {
                s.spawn(move || {
                    let mut bad = Vec::new();
                    let end = ((t + 1) * span).min(1 << 32);
                    for b in t * span..end {
                        let x = f32::from_bits(b as u32);
                        let (ours, theirs) = (expf(x), x.exp());
                        let same = ours.to_bits() == theirs.to_bits()
                            || (ours.is_nan() && theirs.is_nan());
                        if !same && bad.len() < 10 {
                            bad.push((b as u32, ours.to_bits(), theirs.to_bits()));
                        }
                    }
                    bad
                })
            })
            .collect();
        parts.into_iter().flat_map(|p| p.join().unwrap()).collect()
    });
    assert!(mismatches.is_empty(), "(x, ours, glibc): {mismatches:x?}");
}

/// `Scalar::exp_in_place` (the vectorised kernel for `f32`) is `expf` entry by entry, for
/// slices of every length up to 40, with and without special cases among the entries.
#[test]
fn exp_in_place_is_expf_entry_by_entry() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let specials = [
        f32::NEG_INFINITY,
        f32::INFINITY,
        f32::NAN,
        -103.5,
        88.9,
        -87.5,
    ];
    for len in 0..=40 {
        for with_special in [false, true] {
            let mut xs: Vec<f32> = (0..len)
                .map(|_| rand::RngExt::random_range(&mut rng, -30.0f32..5.0))
                .collect();
            if with_special && len > 0 {
                xs[len / 2] = specials[len % specials.len()];
            }
            let mut got = xs.clone();
            f32::exp_in_place(&mut got);
            for (x, g) in xs.iter().zip(&got) {
                let want = expf(*x);
                assert!(
                    g.to_bits() == want.to_bits() || (g.is_nan() && want.is_nan()),
                    "len {len}: exp_in_place({x}) = {g}, expf {want}"
                );
            }
        }
    }
}

/// `b` mask columns from the environment: the masks (v1, then v2) of the paper's scenario
/// under a random policy over the allowed actions, from seed 5, every UAV of every step of the
/// episode's second half (where the swarm has spread and the masks bind), the first `b` rows
/// that remove at least one action.
fn env_masks(mask: sbppo::env::ActionMask, b: usize) -> Vec<u8> {
    use rand::RngExt;
    use sbppo::env::{EnvConfig, MaskScratch, Scenario};
    let cfg = EnvConfig {
        action_mask: mask,
        ..EnvConfig::default()
    };
    let n = cfg.n_uavs;
    let mut sc = Scenario::seeded(cfg, 5).unwrap();
    sc.reset().unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let (mut m, mut scratch) = (vec![0u8; n * K], MaskScratch::default());
    let (mut actions, mut rewards) = (vec![0usize; n], vec![0.0; n]);
    let mut out = Vec::new();
    for t in 0.. {
        sc.write_action_mask(&mut scratch, &mut m);
        for (i, a) in actions.iter_mut().enumerate() {
            let row = &m[i * K..(i + 1) * K];
            if t >= 50 && row.contains(&0) && out.len() < b * K {
                out.extend_from_slice(row);
            }
            let ok: Vec<usize> = (0..K).filter(|&k| row[k] == 1).collect();
            *a = ok[rng.random_range(0..ok.len())];
        }
        if sc.step(&actions, &mut rewards).unwrap().truncated {
            break;
        }
    }
    assert_eq!(out.len(), b * K, "too few binding mask rows");
    out
}

#[test]
fn mask_loss_fd() {
    // The auxiliary mask loss w * mean(-ln P_allowed) over denom 40 for 24 columns, on masks of
    // the environment (v1 and v2), against central differences w.r.t. every logit, masked ones
    // included (h = 1e-4, floor 1e-6: the differences of an O(1) loss carry ~1e-13 of
    // rounding; tolerance 1e-6). The gradient is added to what dlogits
    // holds; the returned value is the unweighted mean, checked against the masked mass
    // (1e-12): -ln P_allowed = -ln(1 - masked mass).
    use sbppo::env::ActionMask;
    use sbppo::nn::masked_mass;
    let (b, denom, w) = (24, 40, 0.3);
    for (name, mask) in [("v1", ActionMask::On), ("v2", ActionMask::V2)] {
        let m = env_masks(mask, b);
        let mut z = fd::uniform(31, K * b, -3.0, 3.0);
        let base = fd::uniform(32, K * b, -1.0, 1.0);
        let mut g = Mat::<f64>::from_fn(K, b, |i, j| base[j * K + i]);
        let loss = mask_loss(
            MatRef::from_column_major_slice(&z, K, b),
            &m,
            denom,
            w,
            g.as_mut(),
        );
        let mut g = flat(g.as_ref());
        for (d, b0) in g.iter_mut().zip(&base) {
            *d -= b0;
        }
        let direct: f64 = (0..b)
            .map(|j| {
                let zj = MatRef::from_column_major_slice(&z[j * K..(j + 1) * K], K, 1);
                -(1.0 - masked_mass(zj, Some(&m[j * K..(j + 1) * K]))).ln()
            })
            .sum::<f64>()
            / denom as f64;
        assert!(loss > 0.0, "{name}: the masks remove nothing");
        assert!((loss - direct).abs() <= 1e-12, "{name}: {loss} vs {direct}");
        let mut f = |z: &[f64]| {
            let mut zero = Mat::<f64>::zeros(K, b);
            w * mask_loss(
                MatRef::from_column_major_slice(z, K, b),
                &m,
                denom,
                1.0,
                zero.as_mut(),
            )
        };
        fd::check(name, &mut f, &mut z, &g, 0..K * b, 1e-4, 1e-6, 1e-6);
    }
}
