//! The six architectures end to end (f64 finite differences of both branch losses w.r.t.
//! every tensor, under every routing), initialisation, names, thread splitting.
//! Error measure: `rel = |a - n| / max(|a| + |n|, floor)`, five-point central differences.

mod common;

use common::fd::{self, Worst};
use faer::{Mat, MatRef};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sbppo::nn::{
    Arch, Grads, Model, ModelConfig, N_ACTIONS, Owner, Params, SharedReach, Workspace, cast_slice,
    grad_norm, sample,
};
use sbppo::ppo::{PpoConfig, Routing, clip_and_combine, policy_loss, value_loss};
use sbppo::rng::{Stream, stream};

fn model(arch: Arch) -> Model {
    let (n, d) = common::env_dims();
    model_with(arch, n, d)
}

fn model_with(arch: Arch, n_agents: usize, obs_dim: usize) -> Model {
    Model::new(ModelConfig {
        arch,
        obs_dim,
        n_agents,
        ..ModelConfig::default()
    })
    .unwrap()
}

/// The outputs of the last forward on `ws` (logits, values) and both branch gradients of a
/// backward from `dl` and `dv` with both losses reaching the backbone.
fn outputs_and_grads(
    m: &Model,
    params: &[f32],
    ws: &mut Workspace<f32>,
    dl: &[f32],
    dv: &[f32],
) -> (Mat<f32>, Vec<f32>, Vec<f32>, Vec<f32>) {
    let out = m.outputs(ws);
    let (logits, values) = (out.logits.to_owned(), out.values.to_vec());
    let (mut ga, mut gc): (Grads<f32>, Grads<f32>) = (m.zero_grads(), m.zero_grads());
    let dlm = MatRef::from_column_major_slice(dl, N_ACTIONS, dv.len());
    m.backward(params, ws, dlm, dv, SharedReach::BOTH, &mut ga, &mut gc);
    (logits, values, ga.values, gc.values)
}

/// A minibatch for the loss: actions sampled from the model, `logp_old` set so that the
/// ratios cycle through 0.5, 0.9, 1.1, 1.5 (both clipped regions and the inside, never within
/// 0.1 of a clip boundary), advantages and returns uniform in [-1, 1).
struct Batch {
    obs: Vec<f64>,
    adj: Vec<f64>,
    steps: usize,
    actions: Vec<usize>,
    logp_old: Vec<f64>,
    adv: Vec<f64>,
    ret: Vec<f64>,
}

fn batch(m: &Model, params: &[f64], seed: u64, steps: usize) -> Batch {
    let (obs, adj) = common::env_batch(seed, steps);
    let b = steps * m.config().n_agents;
    let mut ws = Workspace::new();
    let out = m.forward(params, &mut ws, &obs, &adj, steps);
    let mut actions = vec![0usize; b];
    let mut logp = vec![0.0; b];
    sample(
        out.logits,
        None,
        &mut stream(seed, Stream::Actions),
        &mut actions,
        &mut logp,
    );
    let ratios = [0.5, 0.9, 1.1, 1.5];
    let logp_old = logp
        .iter()
        .enumerate()
        .map(|(j, l)| l - f64::ln(ratios[j % 4]))
        .collect();
    Batch {
        obs,
        adj,
        steps,
        actions,
        logp_old,
        adv: fd::uniform(seed + 100, b, -1.0, 1.0),
        ret: fd::uniform(seed + 200, b, -1.0, 1.0),
    }
}

/// Forward and both losses at `params`: `(actor loss, critic loss, d actor loss / d logits,
/// d critic loss / d values)`.
fn forward_losses(
    m: &Model,
    ws: &mut Workspace<f64>,
    params: &[f64],
    bt: &Batch,
) -> (f64, f64, Mat<f64>, Vec<f64>) {
    let b = bt.actions.len();
    let out = m.forward(params, ws, &bt.obs, &bt.adj, bt.steps);
    let mut dl = Mat::<f64>::zeros(N_ACTIONS, b);
    let st = policy_loss(
        out.logits,
        None,
        &bt.actions,
        &bt.logp_old,
        &bt.adv,
        b,
        &PpoConfig::default().loss(),
        dl.as_mut(),
    );
    let mut dv = vec![0.0; b];
    let vl = value_loss(out.values, &bt.ret, b, &mut dv);
    (st.actor_loss, vl, dl, dv)
}

/// `(actor loss, critic loss)` at `params`.
fn losses(m: &Model, ws: &mut Workspace<f64>, params: &[f64], bt: &Batch) -> (f64, f64) {
    let (actor, critic, _, _) = forward_losses(m, ws, params, bt);
    (actor, critic)
}

/// Analytic branch gradients.
fn grads(m: &Model, params: &[f64], bt: &Batch) -> (Grads<f64>, Grads<f64>) {
    grads_reaching(m, params, bt, SharedReach::BOTH)
}

/// Analytic branch gradients, each head's reaching a shared backbone only as `reach` says.
fn grads_reaching(
    m: &Model,
    params: &[f64],
    bt: &Batch,
    reach: SharedReach,
) -> (Grads<f64>, Grads<f64>) {
    let mut ws = Workspace::new();
    let (_, _, dl, dv) = forward_losses(m, &mut ws, params, bt);
    let mut ga = m.zero_grads();
    let mut gc = m.zero_grads();
    m.backward(params, &mut ws, dl.as_ref(), &dv, reach, &mut ga, &mut gc);
    (ga, gc)
}

/// Init plus uniform noise in [-0.05, 0.05) (non-zero biases, non-trivial logits).
fn noisy_params(m: &Model, seed: u64) -> Params<f64> {
    let mut p: Params<f64> = m.init_params(&mut stream(seed, Stream::Init));
    for (v, e) in p
        .iter_mut()
        .zip(fd::uniform(seed + 7, m.n_params(), -0.05, 0.05))
    {
        *v += e;
    }
    p
}

#[test]
fn end_to_end_fd_every_arch_every_tensor_every_routing() {
    // Per architecture: 2 environment steps x 10 agents, 20 random coordinates of every tensor
    // (all of them for tensors with <= 20 entries). For each coordinate the five-point central
    // differences (h = 1e-4) of the actor loss (clipped surrogate - 0.01 entropy) and of the
    // critic loss (0.5 MSE) are taken once; then for each routing the combined gradient
    // (clip_and_combine with an infinite max norm, i.e. no clipping) must match:
    //   actor-owned -> FD(actor loss), critic-owned -> FD(critic loss),
    //   shared -> FD(critic) [Critic], FD(actor) [Actor], FD(actor + critic) [Both],
    // with rel <= 1e-6 (floor 1e-8); and bitwise, the shared entries of the combined gradient
    // must be the critic buffer, the actor buffer, or their sum. The branch buffers are exactly
    // zero on the other branch's tensors, and the FD of a loss w.r.t. a tensor that its branch
    // does not reach is below 1e-12 in magnitude.
    let h = 1e-4;
    let floor = 1e-8;
    let tol = 1e-6;
    for (ai, arch) in Arch::ALL.into_iter().enumerate() {
        let m = model(arch);
        let layout = m.layout();
        assert_eq!(layout.has_shared(), arch.is_shared());
        let mut p = noisy_params(&m, 300 + ai as u64);
        let bt = batch(&m, &p, 400 + ai as u64, 2);
        let (ga, gc) = grads(&m, &p, &bt);
        for t in layout.tensors() {
            match t.owner {
                Owner::Critic => assert!(
                    ga[t.range()].iter().all(|v| *v == 0.0),
                    "{arch}: {}",
                    t.name
                ),
                Owner::Actor => assert!(
                    gc[t.range()].iter().all(|v| *v == 0.0),
                    "{arch}: {}",
                    t.name
                ),
                Owner::Shared => {}
            }
        }
        // FD of both losses on the chosen coordinates.
        let mut ws = Workspace::new();
        let mut f = |x: &[f64]| {
            let (a, c) = losses(&m, &mut ws, x, &bt);
            vec![a, c]
        };
        let mut fds: Vec<(usize, usize, f64, f64)> = Vec::new(); // (tensor, coord, dA, dC)
        for (ti, t) in layout.tensors().iter().enumerate() {
            for c in fd::coords(1000 * ai as u64 + ti as u64, t.len(), 20) {
                let i = t.offset + c;
                let d = fd::central_multi(&mut f, &mut p, i, h);
                fds.push((ti, i, d[0], d[1]));
            }
        }
        for routing in Routing::ALL {
            let (mut a, mut c) = (ga.clone(), gc.clone());
            let mut out = m.zero_grads::<f64>();
            let norms = clip_and_combine(layout, routing, f64::INFINITY, &mut a, &mut c, &mut out);
            assert_eq!(norms.actor, grad_norm(layout, &ga, routing.actor_owners()));
            assert_eq!(
                norms.critic,
                grad_norm(layout, &gc, routing.critic_owners())
            );
            assert_eq!(
                (a.values.as_slice(), c.values.as_slice()),
                (ga.values.as_slice(), gc.values.as_slice()),
                "no clipping"
            );
            for t in layout.tensors() {
                for i in t.range() {
                    let want = match (t.owner, routing) {
                        (Owner::Actor, _) | (Owner::Shared, Routing::Actor) => ga[i],
                        (Owner::Critic, _) | (Owner::Shared, Routing::Critic) => gc[i],
                        (Owner::Shared, Routing::Both) => ga[i] + gc[i],
                    };
                    assert_eq!(
                        out[i].to_bits(),
                        want.to_bits(),
                        "{arch} {routing}: {}",
                        t.name
                    );
                }
            }
            let mut worst = Worst::default();
            for &(ti, i, da, dc) in &fds {
                let t = &layout.tensors()[ti];
                let numeric = match (t.owner, routing) {
                    (Owner::Actor, _) | (Owner::Shared, Routing::Actor) => da,
                    (Owner::Critic, _) | (Owner::Shared, Routing::Critic) => dc,
                    (Owner::Shared, Routing::Both) => da + dc,
                };
                worst.add(
                    || format!("{} [{}]", t.name, i - t.offset),
                    out[i],
                    numeric,
                    floor,
                );
            }
            worst.assert_below(&format!("{arch} routing {routing}"), tol);
        }
        let mut both_reach_shared = 0;
        for &(ti, _, da, dc) in &fds {
            let t = &layout.tensors()[ti];
            match t.owner {
                Owner::Actor => assert!(
                    dc.abs() <= 1e-12,
                    "{arch}: critic loss depends on {}",
                    t.name
                ),
                Owner::Critic => assert!(
                    da.abs() <= 1e-12,
                    "{arch}: actor loss depends on {}",
                    t.name
                ),
                Owner::Shared => {
                    both_reach_shared += usize::from(da.abs() > 1e-9 && dc.abs() > 1e-9)
                }
            }
        }
        // In the shared architectures both losses do reach the backbone.
        assert_eq!(both_reach_shared > 0, arch.is_shared(), "{arch}");
        let tensors = layout.tensors().len();
        println!(
            "{arch}: {tensors} tensors, {} coordinates, {} parameters",
            fds.len(),
            m.n_params()
        );
    }
}

#[test]
fn a_branch_left_out_of_the_backbone_changes_nothing_else() {
    // Skipping a head's backward into a shared backbone (what a routing discards) leaves every
    // other gradient entry bit-identical and zeroes that branch's shared entries; for the
    // non-shared architectures the reach is irrelevant.
    let skip_actor = SharedReach {
        actor: false,
        critic: true,
    };
    let skip_critic = SharedReach {
        actor: true,
        critic: false,
    };
    for arch in Arch::ALL {
        let m = model(arch);
        let p = noisy_params(&m, 7);
        let bt = batch(&m, &p, 8, 2);
        let (fa, fc) = grads(&m, &p, &bt);
        for (reach, skipped_actor) in [(skip_actor, true), (skip_critic, false)] {
            let (ga, gc) = grads_reaching(&m, &p, &bt, reach);
            for t in m.layout().tensors() {
                let r = t.range();
                let (full, got, skipped) = if skipped_actor {
                    (
                        &fa[r.clone()],
                        &ga[r.clone()],
                        gc[r.clone()] == fc[r.clone()],
                    )
                } else {
                    (
                        &fc[r.clone()],
                        &gc[r.clone()],
                        ga[r.clone()] == fa[r.clone()],
                    )
                };
                assert!(skipped, "{arch}: {}: the kept branch changed", t.name);
                if t.owner == Owner::Shared {
                    assert!(
                        got.iter().all(|&g| g == 0.0),
                        "{arch}: {} not zeroed",
                        t.name
                    );
                    assert!(full.iter().any(|&g| g != 0.0), "{arch}: {} is zero", t.name);
                } else {
                    assert_eq!(full, got, "{arch}: {} changed", t.name);
                }
            }
        }
    }
}

#[test]
fn layouts_have_the_spec_shapes() {
    let (n, d) = common::env_dims();
    let names = |a: Arch| -> Vec<(String, usize, usize, Owner)> {
        model(a)
            .layout()
            .tensors()
            .iter()
            .map(|t| (t.name.clone(), t.rows, t.cols, t.owner))
            .collect()
    };
    let gs = names(Arch::GcnShared);
    let want = [
        ("shared.agg.enc.0.weight", 128, d, Owner::Shared),
        ("shared.agg.enc.0.bias", 128, 1, Owner::Shared),
        ("shared.agg.enc.1.weight", 128, 128, Owner::Shared),
        ("shared.agg.enc.1.bias", 128, 1, Owner::Shared),
        ("actor.head.0.weight", 128, 128, Owner::Actor),
        ("actor.head.0.bias", 128, 1, Owner::Actor),
        ("actor.head.1.weight", 17, 128, Owner::Actor),
        ("actor.head.1.bias", 17, 1, Owner::Actor),
        ("critic.head.0.weight", 128, 128, Owner::Critic),
        ("critic.head.0.bias", 128, 1, Owner::Critic),
        ("critic.head.1.weight", 1, 128, Owner::Critic),
        ("critic.head.1.bias", 1, 1, Owner::Critic),
    ];
    let want: Vec<(String, usize, usize, Owner)> = want
        .iter()
        .map(|(a, b, c, o)| (a.to_string(), *b, *c, *o))
        .collect();
    assert_eq!(gs, want);
    let mg = names(Arch::MlpGlobal);
    assert!(mg.contains(&(
        "critic.enc.0.weight".into(),
        128,
        d * (n + 1),
        Owner::Critic
    )));
    assert!(mg.contains(&("actor.enc.0.weight".into(), 128, d, Owner::Actor)));
    assert!(names(Arch::GcnIndividual).contains(&(
        "actor.agg.enc.1.weight".into(),
        128,
        128,
        Owner::Actor
    )));
    assert!(names(Arch::GcnIndividual).contains(&(
        "critic.enc.0.weight".into(),
        128,
        d,
        Owner::Critic
    )));
    assert!(names(Arch::MlpShared).contains(&(
        "shared.enc.0.weight".into(),
        128,
        d,
        Owner::Shared
    )));
    assert_eq!(names(Arch::MlpShared).len(), 12);
    assert_eq!(names(Arch::MlpIndividual).len(), 16);
    // Offsets are contiguous and in order.
    for a in Arch::ALL {
        let m = model(a);
        let mut off = 0;
        for t in m.layout().tensors() {
            assert_eq!(t.offset, off);
            off += t.len();
        }
        assert_eq!(off, m.n_params());
    }
}

#[test]
fn arch_and_routing_names() {
    let names = [
        "mlp-individual",
        "mlp-global",
        "mlp-shared",
        "gcn-individual",
        "gcn-global",
        "gcn-shared",
    ];
    for (a, n) in Arch::ALL.into_iter().zip(names) {
        assert_eq!(a.to_string(), n);
        assert_eq!(n.parse::<Arch>().unwrap(), a);
        let bytes = bincode::serde::encode_to_vec(a, bincode::config::standard()).unwrap();
        let (back, _): (Arch, usize) =
            bincode::serde::decode_from_slice(&bytes, bincode::config::standard()).unwrap();
        assert_eq!(back, a);
    }
    let err = "gcn".parse::<Arch>().unwrap_err().to_string();
    for n in names {
        assert!(err.contains(n), "error message should list {n}: {err}");
    }
    assert_eq!(Arch::default(), Arch::GcnShared);
    for (r, n) in Routing::ALL.into_iter().zip(["critic", "both", "actor"]) {
        assert_eq!(r.to_string(), n);
        assert_eq!(n.parse::<Routing>().unwrap(), r);
    }
    assert_eq!(Routing::default(), Routing::Critic);
    let err = "none".parse::<Routing>().unwrap_err().to_string();
    assert!(err.contains("critic") && err.contains("both") && err.contains("actor"));
    assert!(
        Model::new(ModelConfig {
            alpha: 1.5,
            ..ModelConfig::default()
        })
        .is_err()
    );
    assert!(
        Model::new(ModelConfig {
            obs_dim: 0,
            ..ModelConfig::default()
        })
        .is_err()
    );
}

#[test]
fn init_is_seeded_orthogonal_with_spec_gains() {
    // Same seed -> identical bits; other seed -> different weights; biases 0;
    // W W^T = gain^2 I (rows <= cols) or W^T W = gain^2 I, max abs deviation <= 1e-12 in f64;
    // gains: 0.01 actor output, 1 critic output, sqrt 2 elsewhere; f32 init = f64 init rounded.
    for arch in Arch::ALL {
        let m = model(arch);
        let a: Params<f64> = m.init_params(&mut stream(5, Stream::Init));
        let b: Params<f64> = m.init_params(&mut stream(5, Stream::Init));
        let c: Params<f64> = m.init_params(&mut stream(6, Stream::Init));
        assert_eq!(a, b);
        let f: Params<f32> = m.init_params(&mut stream(5, Stream::Init));
        assert_eq!(f, a.cast::<f32>());
        for t in m.layout().tensors() {
            let wa = &a[t.range()];
            if t.cols == 1 && t.name.ends_with(".bias") {
                assert!(wa.iter().all(|v| *v == 0.0), "{}", t.name);
                continue;
            }
            assert_ne!(wa, &c[t.range()], "{arch} {}: seeds 5 and 6 agree", t.name);
            let gain = if t.name == "actor.head.1.weight" {
                0.01
            } else if t.name == "critic.head.1.weight" {
                1.0
            } else {
                2f64.sqrt()
            };
            let w = MatRef::from_column_major_slice(wa, t.rows, t.cols);
            let (k, gram) = if t.rows <= t.cols {
                (
                    t.rows,
                    Mat::from_fn(t.rows, t.rows, |i, j| {
                        (0..t.cols).map(|l| w[(i, l)] * w[(j, l)]).sum::<f64>()
                    }),
                )
            } else {
                (
                    t.cols,
                    Mat::from_fn(t.cols, t.cols, |i, j| {
                        (0..t.rows).map(|l| w[(l, i)] * w[(l, j)]).sum::<f64>()
                    }),
                )
            };
            let mut dev = 0.0f64;
            for i in 0..k {
                for j in 0..k {
                    let e = if i == j { gain * gain } else { 0.0 };
                    dev = dev.max((gram[(i, j)] - e).abs());
                }
            }
            assert!(
                dev <= 1e-12,
                "{arch} {}: orthogonality deviation {dev:e}",
                t.name
            );
        }
    }
}

#[test]
fn mlp_archs_ignore_adjacency_and_f32_tracks_f64() {
    // mlp-* accept an empty adjacency; f32 and f64 forwards of the same (rounded) parameters
    // and inputs agree to 1e-4 relative on logits and values.
    for arch in Arch::ALL {
        let m = model(arch);
        let p = noisy_params(&m, 40);
        let (obs, adj) = common::env_batch(41, 3);
        let adj_in: &[f64] = if arch.uses_graph() { &adj } else { &[] };
        let mut ws = Workspace::new();
        let o64 = m.forward(&p, &mut ws, &obs, adj_in, 3);
        let (l64, v64) = (o64.logits.to_owned(), o64.values.to_vec());
        let p32 = p.cast::<f32>();
        let (obs32, adj32): (Vec<f32>, Vec<f32>) = (cast_slice(&obs), cast_slice(adj_in));
        let mut ws32 = Workspace::new();
        let o32 = m.forward(&p32, &mut ws32, &obs32, &adj32, 3);
        let scale = l64.norm_max().max(1e-3);
        for j in 0..30 {
            for k in 0..N_ACTIONS {
                let e = (f64::from(o32.logits[(k, j)]) - l64[(k, j)]).abs() / scale;
                assert!(e <= 1e-4, "{arch}: logits differ by {e:e}");
            }
            let vs = v64.iter().fold(1e-3f64, |a, v| a.max(v.abs()));
            assert!(
                (f64::from(o32.values[j]) - v64[j]).abs() / vs <= 1e-4,
                "{arch}: values"
            );
        }
    }
}

#[test]
fn two_threads_on_two_halves_match_the_full_batch_and_are_bit_reproducible() {
    // gcn-shared, 4 steps split into 2 + 2 (whole time steps), denominators = the full batch.
    // f64: chunk gradients summed = full-batch gradients to rel 1e-12 of the largest entry.
    // f32: the two halves computed on two threads (own workspaces and buffers) and summed
    // first + second give the same bits as computing both halves on one thread, every time.
    let m = model(Arch::GcnShared);
    let (n, d) = common::env_dims();
    let p = noisy_params(&m, 50);
    let bt = batch(&m, &p, 51, 4);
    let (fa, fc) = grads(&m, &p, &bt);
    let half = |k: usize| -> Batch {
        let (s, e) = (k * 2 * n, (k + 1) * 2 * n);
        Batch {
            obs: bt.obs[s * d..e * d].to_vec(),
            adj: bt.adj[k * 2 * n * n..(k + 1) * 2 * n * n].to_vec(),
            steps: 2,
            actions: bt.actions[s..e].to_vec(),
            logp_old: bt.logp_old[s..e].to_vec(),
            adv: bt.adv[s..e].to_vec(),
            ret: bt.ret[s..e].to_vec(),
        }
    };
    let halves = [half(0), half(1)];
    let full_b = bt.actions.len();
    let chunk_grads = |m: &Model, p: &[f64], h: &Batch| -> (Grads<f64>, Grads<f64>) {
        let b = h.actions.len();
        let mut ws = Workspace::new();
        let out = m.forward(p, &mut ws, &h.obs, &h.adj, h.steps);
        let mut dl = Mat::<f64>::zeros(N_ACTIONS, b);
        policy_loss(
            out.logits,
            None,
            &h.actions,
            &h.logp_old,
            &h.adv,
            full_b,
            &PpoConfig::default().loss(),
            dl.as_mut(),
        );
        let mut dv = vec![0.0; b];
        value_loss(out.values, &h.ret, full_b, &mut dv);
        let (mut ga, mut gc) = (m.zero_grads(), m.zero_grads());
        m.backward(
            p,
            &mut ws,
            dl.as_ref(),
            &dv,
            SharedReach::BOTH,
            &mut ga,
            &mut gc,
        );
        (ga, gc)
    };
    let (mut a0, mut c0) = chunk_grads(&m, &p, &halves[0]);
    let (a1, c1) = chunk_grads(&m, &p, &halves[1]);
    a0.add_assign(&a1);
    c0.add_assign(&c1);
    for (x, y) in [(&a0, &fa), (&c0, &fc)] {
        let scale = y.iter().fold(0.0f64, |s, v| s.max(v.abs()));
        let diff = x
            .iter()
            .zip(y.iter())
            .fold(0.0f64, |s, (a, b)| s.max((a - b).abs()));
        assert!(
            diff <= 1e-12 * scale,
            "chunks vs full: {diff:e} (scale {scale:e})"
        );
    }

    // f32, threads.
    let p32 = p.cast::<f32>();
    struct H32 {
        obs: Vec<f32>,
        adj: Vec<f32>,
        actions: Vec<usize>,
        old: Vec<f32>,
        adv: Vec<f32>,
        ret: Vec<f32>,
    }
    let h32: Vec<H32> = halves
        .iter()
        .map(|h| H32 {
            obs: cast_slice(&h.obs),
            adj: cast_slice(&h.adj),
            actions: h.actions.clone(),
            old: cast_slice(&h.logp_old),
            adv: cast_slice(&h.adv),
            ret: cast_slice(&h.ret),
        })
        .collect();
    let run32 = |h: &H32| -> (Grads<f32>, Grads<f32>) {
        let b = h.actions.len();
        let mut ws = Workspace::new();
        let out = m.forward(&p32, &mut ws, &h.obs, &h.adj, 2);
        let mut dl = vec![0f32; N_ACTIONS * b];
        let dlm = faer::MatMut::from_column_major_slice_mut(&mut dl, N_ACTIONS, b);
        policy_loss(
            out.logits,
            None,
            &h.actions,
            &h.old,
            &h.adv,
            full_b,
            &PpoConfig::default().loss(),
            dlm,
        );
        let mut dv = vec![0f32; b];
        value_loss(out.values, &h.ret, full_b, &mut dv);
        let (mut ga, mut gc) = (m.zero_grads(), m.zero_grads());
        m.backward(
            &p32,
            &mut ws,
            MatRef::from_column_major_slice(&dl, N_ACTIONS, b),
            &dv,
            SharedReach::BOTH,
            &mut ga,
            &mut gc,
        );
        (ga, gc)
    };
    let sequential = {
        let (mut a, mut c) = run32(&h32[0]);
        let (a1, c1) = run32(&h32[1]);
        a.add_assign(&a1);
        c.add_assign(&c1);
        (a, c)
    };
    for _ in 0..3 {
        let (r0, r1) = std::thread::scope(|s| {
            let t0 = s.spawn(|| run32(&h32[0]));
            let t1 = s.spawn(|| run32(&h32[1]));
            (t0.join().unwrap(), t1.join().unwrap())
        });
        let (mut a, mut c) = r0;
        a.add_assign(&r1.0);
        c.add_assign(&r1.1);
        let bits = |g: &Grads<f32>| g.iter().map(|v| v.to_bits()).collect::<Vec<u32>>();
        assert_eq!(bits(&a), bits(&sequential.0));
        assert_eq!(bits(&c), bits(&sequential.1));
    }
}

#[test]
fn workspace_reuse_keeps_buffers() {
    // After a forward + backward on 125 steps, smaller batches (1, 5, 50 steps) and the same
    // size reuse every buffer: addresses and capacities unchanged. (tests/nn_alloc.rs checks
    // with a counting allocator that no allocation happens at all.)
    let (n, _) = common::env_dims();
    let m = model(Arch::GcnShared);
    let p: Params<f32> = m.init_params(&mut ChaCha8Rng::seed_from_u64(1));
    let steps_max = 125;
    let (obs, adj) = common::env_batch(60, 100);
    let obs: Vec<f32> = cast_slice(&obs);
    let adj: Vec<f32> = cast_slice(&adj);
    let obs_big: Vec<f32> = obs
        .iter()
        .chain(obs[..25 * n * m.config().obs_dim].iter())
        .copied()
        .collect();
    let adj_big: Vec<f32> = adj
        .iter()
        .chain(adj[..25 * n * n].iter())
        .copied()
        .collect();
    let mut ws = Workspace::new();
    let (mut ga, mut gc) = (m.zero_grads::<f32>(), m.zero_grads::<f32>());
    let run = |ws: &mut Workspace<f32>, ga: &mut Grads<f32>, gc: &mut Grads<f32>, steps: usize| {
        let b = steps * n;
        let d = m.config().obs_dim;
        m.forward(&p, ws, &obs_big[..b * d], &adj_big[..steps * n * n], steps);
        let dl = vec![1e-3f32; N_ACTIONS * b];
        let dv = vec![1e-3f32; b];
        m.backward(
            &p,
            ws,
            MatRef::from_column_major_slice(&dl, N_ACTIONS, b),
            &dv,
            SharedReach::BOTH,
            ga,
            gc,
        );
    };
    run(&mut ws, &mut ga, &mut gc, steps_max);
    let before = ws.footprint();
    for steps in [1, 5, 50, 125, 7] {
        run(&mut ws, &mut ga, &mut gc, steps);
        assert_eq!(
            ws.footprint(),
            before,
            "buffers changed after a {steps}-step batch"
        );
    }
}

/// A forward on observations written into the workspace's input (the PPO update gathers them
/// there) gives the bits of a forward that copies them, also through a workspace that last held
/// another batch, and the backward after it too.
#[test]
fn a_forward_on_gathered_observations_matches_one_that_copies_them() {
    for arch in Arch::ALL {
        let m = model(arch);
        let params: Params<f32> = m.init_params(&mut stream(5, Stream::Init));
        let (obs64, adj64) = common::env_batch(9, 4);
        let (obs, adj): (Vec<f32>, Vec<f32>) = (cast_slice(&obs64), cast_slice(&adj64));
        let (other64, other_adj64) = common::env_batch(10, 6);
        let b = 4 * m.config().n_agents;
        let dl: Vec<f32> = (0..N_ACTIONS * b).map(|e| (e % 7) as f32 * 1e-3).collect();
        let dv: Vec<f32> = (0..b).map(|e| (e % 5) as f32 * 1e-3 - 2e-3).collect();
        let run = |filled: bool| {
            let mut ws = Workspace::new();
            m.forward(
                &params,
                &mut ws,
                &cast_slice::<f64, f32>(&other64),
                &cast_slice::<f64, f32>(&other_adj64),
                6,
            );
            if filled {
                m.obs_input(&mut ws, 4).copy_from_slice(&obs);
                m.forward_filled(&params, &mut ws, &adj, 4);
            } else {
                m.forward(&params, &mut ws, &obs, &adj, 4);
            }
            outputs_and_grads(&m, &params, &mut ws, &dl, &dv)
        };
        let (a, c) = (run(true), run(false));
        assert!(a.0 == c.0 && a.1 == c.1, "{arch}: outputs differ");
        assert!(a.2 == c.2 && a.3 == c.3, "{arch}: gradients differ");
    }
}

#[test]
fn a_forward_on_observations_without_their_id_block_matches_the_whole_ones_bit_for_bit() {
    // 40 UAVs (above the dense size: every encoder gathers the id one-hot), 3 steps of the
    // environment, after a forward on other data (stale buffers): the outputs and both branch
    // gradients through `obs_input_ids` (values past the id block, plus the ids) equal those
    // through `obs_input` bit for bit, for every architecture that takes ids; the global
    // critics take none.
    let cfg = sbppo::env::EnvConfig::scaled(40);
    let (n, d, steps) = (cfg.n_uavs, cfg.obs_dim(), 3);
    let (obs64, adj64) = common::batch_with(&cfg, 12, steps);
    let (other64, other_adj64) = common::batch_with(&cfg, 13, 2);
    let (obs, adj): (Vec<f32>, Vec<f32>) = (cast_slice(&obs64), cast_slice(&adj64));
    let b = steps * n;
    let dl: Vec<f32> = (0..N_ACTIONS * b).map(|e| (e % 7) as f32 * 1e-3).collect();
    let dv: Vec<f32> = (0..b).map(|e| (e % 5) as f32 * 1e-3 - 2e-3).collect();
    for arch in Arch::ALL {
        let m = model_with(arch, n, d);
        let params: Params<f32> = m.init_params(&mut stream(6, Stream::Init));
        if arch.has_global_critic() {
            assert_eq!(m.id_rows(), 0, "{arch}");
            assert!(
                m.obs_input_ids(&mut Workspace::<f32>::new(), steps)
                    .is_none()
            );
            continue;
        }
        assert_eq!(m.id_rows(), n, "{arch}");
        let run = |ids: bool| {
            let mut ws = Workspace::new();
            m.forward(
                &params,
                &mut ws,
                &cast_slice::<f64, f32>(&other64),
                &cast_slice::<f64, f32>(&other_adj64),
                2,
            );
            if ids {
                let (rest, id) = m.obs_input_ids(&mut ws, steps).unwrap();
                for (c, o) in obs.chunks_exact(d).enumerate() {
                    rest[c * (d - n)..(c + 1) * (d - n)].copy_from_slice(&o[n..]);
                    id[c] = sbppo::nn::one_hot_id(&o[..n]).expect("one-hot id block");
                    assert_eq!(id[c] as usize, c % n, "the id of agent {}", c % n);
                }
            } else {
                m.obs_input(&mut ws, steps).copy_from_slice(&obs);
            }
            m.forward_filled(&params, &mut ws, &adj, steps);
            outputs_and_grads(&m, &params, &mut ws, &dl, &dv)
        };
        let (a, c) = (run(true), run(false));
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert!(
            a.0 == c.0 && bits(&a.1) == bits(&c.1),
            "{arch}: outputs differ"
        );
        assert!(
            bits(&a.2) == bits(&c.2) && bits(&a.3) == bits(&c.3),
            "{arch}: gradients differ"
        );
    }
}
