//! Gradient buffers: norms, clipping and the routing table of docs/scenario.md §3.

use sbppo::nn::{
    Arch, Grads, Model, ModelConfig, Owner, ParamLayout, TensorInit, clip_grad_norm, grad_norm,
};
use sbppo::ppo::{GradNorms, Routing, clip_and_combine, combine};

/// A layout with one tensor per owner: actor (2 entries), critic (3), shared (2).
fn layout() -> ParamLayout {
    let mut l = ParamLayout::new();
    l.push("actor.w", 2, 1, Owner::Actor, TensorInit::Zeros);
    l.push("critic.w", 3, 1, Owner::Critic, TensorInit::Zeros);
    l.push("shared.w", 1, 2, Owner::Shared, TensorInit::Zeros);
    l
}

#[test]
fn norms_over_owner_sets() {
    let l = layout();
    let g = [3.0, 4.0, 1.0, 2.0, 2.0, 0.0, 12.0];
    assert_eq!(grad_norm(&l, &g, &[Owner::Actor]), 5.0);
    assert_eq!(grad_norm(&l, &g, &[Owner::Critic]), 3.0);
    assert_eq!(grad_norm(&l, &g, &[Owner::Actor, Owner::Shared]), 13.0);
    assert_eq!(grad_norm(&l, &g, &[]), 0.0);
}

#[test]
fn clip_scales_only_the_chosen_owners_like_pytorch() {
    // coef = max / (norm + 1e-6), applied only when < 1; returns the pre-clip norm.
    let l = layout();
    let mut g = vec![3.0f64, 4.0, 1.0, 2.0, 2.0, 0.0, 12.0];
    let n = clip_grad_norm(&l, &mut g, &[Owner::Actor, Owner::Shared], 0.5);
    assert_eq!(n, 13.0);
    let c = 0.5 / (13.0 + 1e-6);
    assert_eq!(g, vec![3.0 * c, 4.0 * c, 1.0, 2.0, 2.0, 0.0, 12.0 * c]);
    assert!((grad_norm(&l, &g, &[Owner::Actor, Owner::Shared]) - 0.5).abs() < 1e-7);
    // Below the threshold: untouched.
    let mut h = vec![0.1f64, 0.0, 0.0, 0.0, 0.0, 0.0, 0.1];
    let before = h.clone();
    clip_grad_norm(&l, &mut h, &[Owner::Actor, Owner::Shared], 0.5);
    assert_eq!(h, before);
}

#[test]
fn routing_table_of_spec_3() {
    // actor buffer clipped over actor-owned (+ shared unless Critic), critic buffer over
    // critic-owned (+ shared unless Actor); shared params take critic / actor / sum.
    let l = layout();
    let a0 = [3.0f64, 4.0, 100.0, 100.0, 100.0, 0.0, 12.0];
    let c0 = [100.0f64, 100.0, 1.0, 2.0, 2.0, 4.0, 0.0];
    let norm = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
    for routing in Routing::ALL {
        let (mut a, mut c) = (a0.to_vec(), c0.to_vec());
        let mut out = vec![f64::NAN; 7];
        let GradNorms { actor, critic } =
            clip_and_combine(&l, routing, 0.5, &mut a, &mut c, &mut out);
        let (an, cn) = match routing {
            Routing::Critic => (norm(&a0[..2]), norm(&c0[2..7])),
            Routing::Both => (norm(&[a0[0], a0[1], a0[5], a0[6]]), norm(&c0[2..7])),
            Routing::Actor => (norm(&[a0[0], a0[1], a0[5], a0[6]]), norm(&c0[2..5])),
        };
        assert_eq!((actor, critic), (an, cn), "{routing}");
        let (ca, cc) = (0.5 / (an + 1e-6), 0.5 / (cn + 1e-6));
        let sa = |i: usize| a0[i] * ca;
        let sc = |i: usize| c0[i] * cc;
        let shared: Vec<f64> = (5..7)
            .map(|i| match routing {
                Routing::Critic => sc(i),
                Routing::Actor => sa(i),
                Routing::Both => sa(i) + sc(i),
            })
            .collect();
        let want = [sa(0), sa(1), sc(2), sc(3), sc(4), shared[0], shared[1]];
        assert_eq!(out, want, "{routing}");
        // Tensors a buffer does not update are neither clipped nor used.
        if routing == Routing::Critic {
            assert_eq!(&a[5..], &a0[5..]);
        }
        if routing == Routing::Actor {
            assert_eq!(&c[5..], &c0[5..]);
        }
    }
}

#[test]
fn combine_without_clipping_and_buffer_helpers() {
    let m = Model::new(ModelConfig {
        arch: Arch::MlpShared,
        ..ModelConfig::default()
    })
    .unwrap();
    let l = m.layout();
    let a = Grads::from_vec((0..l.len()).map(|i| i as f64).collect());
    let c = Grads::from_vec((0..l.len()).map(|i| -(i as f64) * 0.5).collect());
    let mut out = m.zero_grads::<f64>();
    combine(l, Routing::Both, &a, &c, &mut out);
    for t in l.tensors() {
        for i in t.range() {
            let want = match t.owner {
                Owner::Actor => a[i],
                Owner::Critic => c[i],
                Owner::Shared => a[i] + c[i],
            };
            assert_eq!(out[i], want);
        }
    }
    let mut s = a.clone();
    s.add_assign(&c);
    assert_eq!(s[10], a[10] + c[10]);
    s.zero();
    assert!(s.iter().all(|v| *v == 0.0));
    let f: Grads<f32> = a.cast();
    assert_eq!(f.cast::<f64>(), a);
    assert_eq!(
        l.count(Owner::Actor) + l.count(Owner::Critic) + l.count(Owner::Shared),
        l.len()
    );
    assert!(l.find("shared.enc.0.weight").is_some());
}

/// The norm's fixed order (see `grad_norm`): entry `i` of each chosen tensor into lane `i % 32`,
/// the lanes summed pairwise, bit for bit, whichever vector width the machine's kernel uses;
/// tensors shorter and longer than the lanes, and not multiples of them.
#[test]
fn the_norm_sums_in_32_lanes_then_pairwise() {
    let mut l = ParamLayout::new();
    for (k, len) in [1, 31, 32, 33, 100, 4099].into_iter().enumerate() {
        let owner = [Owner::Actor, Owner::Critic, Owner::Shared][k % 3];
        l.push(format!("t{k}"), len, 1, owner, TensorInit::Zeros);
    }
    let g: Vec<f32> = (0..l.len())
        .map(|i| ((i * 7919 % 1013) as f32 - 506.0) * 1e-3 * (1.0 + i as f32).sqrt())
        .collect();
    for owners in [
        &[Owner::Actor][..],
        &[Owner::Critic, Owner::Shared],
        &[Owner::Actor, Owner::Critic, Owner::Shared],
    ] {
        let mut acc = [0.0f64; 32];
        for t in l.tensors().iter().filter(|t| owners.contains(&t.owner)) {
            for (i, x) in g[t.range()].iter().enumerate() {
                acc[i % 32] += f64::from(*x) * f64::from(*x);
            }
        }
        let mut w = 32;
        while w > 1 {
            w /= 2;
            for k in 0..w {
                acc[k] += acc[k + w];
            }
        }
        let got = grad_norm(&l, &g, owners);
        assert_eq!(got.to_bits(), acc[0].sqrt().to_bits(), "{owners:?}");
    }
}
