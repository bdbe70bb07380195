//! The on-board actor (`sbppo-actor`) against the library, for every architecture, on the
//! states of real episodes: the exported blob's logits and greedy actions against the full
//! model's forward pass, the on-board observation writer against the environment's, one-UAV
//! acting against the swarm step, and the portable kernel against the SIMD one.

use rand::RngExt;
use sbppo::env::{ACTIONS, EnvConfig, Scenario, Thrust};
use sbppo::export;
use sbppo::nn::{Arch, Workspace};
use sbppo::ppo::{TrainConfig, Trainer};
use sbppo::rng::{Stream, stream};
use sbppo_actor::{Actor, Kernel, Neighbour, Own, Peer};

/// Episodes per architecture (of 100 steps: 1,000 swarm states, 10,000 agent states).
const EPISODES: u64 = 10;
/// The relative bound of the issue: per state, |on-board - library| <= REL * max |library|.
const REL: f32 = 1e-5;

/// A network trained from seed 7 for three iterations of two epochs (24 Adam steps, so not
/// just its initialisation, at a tenth of the default update's cost), and its exported blob.
fn trained(arch: Arch) -> (Trainer, Vec<u8>) {
    let mut cfg = TrainConfig {
        arch,
        seed: 7,
        ..TrainConfig::default()
    };
    cfg.ppo.iterations = 3;
    cfg.ppo.epochs = 2;
    let mut t = Trainer::new(cfg).unwrap();
    while !t.finished() {
        t.iterate().unwrap();
    }
    let blob = export::checkpoint_blob(&t.checkpoint()).unwrap();
    (t, blob)
}

#[derive(Debug, Default)]
struct Tally {
    states: usize,
    logits: usize,
    differing_bits: usize,
    max_rel: f32,
    ties: usize,
}

/// The sensor data of UAV `i`: its state, every terminal (the writer keeps those in range),
/// and every other UAV as the radio would report it.
fn write_onboard_obs(actor: &Actor<'_>, sc: &Scenario, i: usize, out: &mut [f32]) {
    let (pos, vel) = (sc.positions(), sc.velocities());
    let peers: Vec<Peer> = (0..pos.len())
        .filter(|&j| j != i)
        .map(|j| Peer { id: j, pos: pos[j] })
        .collect();
    let own = Own {
        id: i,
        pos: pos[i],
        vel: vel[i],
    };
    actor
        .header()
        .obs
        .write(&own, sc.terminals(), &peers, out)
        .unwrap();
}

/// One UAV's path: encode every observation, then act from the messages of the neighbours in
/// the adjacency (delivered in decreasing id order, to exercise the reordering).
fn act_per_uav(actor: &Actor<'_>, obs: &[f32], adj: &[f32], logits: &mut [f32]) {
    let hd = actor.header();
    let (n, d, hid, k) = (hd.n_agents(), hd.obs_dim(), hd.hidden(), hd.n_actions());
    let mut scratch = vec![0f32; actor.scratch_len()];
    let mut hs = vec![0f32; n * hid];
    for (o, h) in obs.chunks_exact(d).zip(hs.chunks_exact_mut(hid)) {
        actor.encode(o, h, &mut scratch).unwrap();
    }
    let degree = |j: usize| {
        adj[j * n..(j + 1) * n]
            .iter()
            .filter(|&&a| a == 1.0)
            .count()
    };
    for i in 0..n {
        let msgs: Vec<Neighbour> = (0..n)
            .rev()
            .filter(|&j| j != i && adj[i * n + j] == 1.0)
            .map(|j| Neighbour {
                id: j,
                degree: degree(j),
                h: &hs[j * hid..(j + 1) * hid],
            })
            .collect();
        let li = &mut logits[i * k..(i + 1) * k];
        actor
            .act(i, &hs[i * hid..(i + 1) * hid], &msgs, &mut scratch, li)
            .unwrap();
    }
}

/// Flies `EPISODES` episodes with the on-board actor (greedy, with a seeded 30% of random
/// actions so that the states spread), checking each state's observation and the three
/// on-board paths as it goes, then compares the recorded logits with the library's forward.
fn check(arch: Arch) -> Tally {
    let (trainer, blob) = trained(arch);
    let (model, params) = (trainer.model(), &trainer.params().values);
    let actor = Actor::new(&blob).unwrap();
    let env: EnvConfig = trainer.config().env.clone();
    let hd = *actor.header();
    let (n, d, k, len) = (
        env.n_uavs,
        env.obs_dim(),
        hd.n_actions(),
        env.episode_length,
    );
    assert_eq!((hd.n_agents(), hd.obs_dim(), k), (n, d, 17));
    let mut portable = actor.clone();
    portable.set_kernel(Kernel::Portable).unwrap();
    let mut scratch = vec![0f32; actor.swarm_scratch_len()];
    let mut pick = stream(99, Stream::Actions);
    let mut ws = Workspace::new();
    let mut tally = Tally::default();
    for e in 0..EPISODES {
        let mut sc = Scenario::new(env.clone(), stream(7, Stream::Scenario(e as u32))).unwrap();
        sc.reset().unwrap();
        let (mut obs, mut adj) = (vec![0f32; len * n * d], vec![0f32; len * n * n]);
        let mut onboard = vec![0f32; len * n * k];
        let (mut actions, mut rewards) = (vec![0usize; n], vec![0f64; n]);
        let mut mine = vec![0f32; d];
        let mut per_uav = vec![0f32; n * k];
        for t in 0..len {
            let (o, a) = (
                &mut obs[t * n * d..(t + 1) * n * d],
                &mut adj[t * n * n..(t + 1) * n * n],
            );
            sc.write_observations(o);
            sc.graph().write_adjacency(a);
            for i in 0..n {
                write_onboard_obs(&actor, &sc, i, &mut mine);
                let env_obs = &o[i * d..(i + 1) * d];
                assert!(
                    mine.iter()
                        .zip(env_obs)
                        .all(|(x, y)| x.to_bits() == y.to_bits()),
                    "{arch}: episode {e} step {t} UAV {i}: observation differs"
                );
            }
            let mut check_adj = vec![0f32; n * n];
            hd.obs
                .write_adjacency(sc.positions(), &mut check_adj)
                .unwrap();
            assert_eq!(&check_adj[..], &a[..], "{arch}: adjacency differs");
            let logits = &mut onboard[t * n * k..(t + 1) * n * k];
            actor
                .swarm_step(o, a, &mut scratch, logits, &mut actions)
                .unwrap();
            act_per_uav(&actor, o, a, &mut per_uav);
            assert!(
                per_uav
                    .iter()
                    .zip(logits.iter())
                    .all(|(x, y)| x.to_bits() == y.to_bits()),
                "{arch}: one-UAV logits differ from the swarm step's"
            );
            if e == 0 && t < 10 {
                let (mut pl, mut pa) = (vec![0f32; n * k], vec![0usize; n]);
                portable
                    .swarm_step(o, a, &mut scratch, &mut pl, &mut pa)
                    .unwrap();
                assert!(
                    pl.iter()
                        .zip(logits.iter())
                        .all(|(x, y)| x.to_bits() == y.to_bits()),
                    "{arch}: the portable kernel differs from {:?}",
                    actor.kernel()
                );
            }
            for a in actions.iter_mut() {
                if pick.random_bool(0.3) {
                    *a = pick.random_range(0..17);
                }
            }
            sc.step(&actions, &mut rewards).unwrap();
        }
        let out = model.forward(params, &mut ws, &obs, &adj, len);
        for s in 0..len * n {
            let lib: Vec<f32> = (0..k).map(|r| out.logits[(r, s)]).collect();
            let ours = &onboard[s * k..(s + 1) * k];
            let scale = lib.iter().fold(0f32, |m, v| m.max(v.abs()));
            for (x, y) in ours.iter().zip(&lib) {
                tally.differing_bits += usize::from(x.to_bits() != y.to_bits());
                tally.max_rel = tally.max_rel.max((x - y).abs() / scale);
            }
            let best = sbppo_actor::math::argmax(&lib);
            let second = lib
                .iter()
                .enumerate()
                .filter(|&(r, _)| r != best)
                .fold(f32::NEG_INFINITY, |m, (_, &v)| m.max(v));
            if lib[best] - second > REL * scale {
                assert_eq!(
                    sbppo_actor::math::argmax(ours),
                    best,
                    "{arch}: greedy action differs at sample {s} of episode {e}"
                );
            } else {
                tally.ties += 1;
            }
        }
        tally.states += len * n;
        tally.logits += len * n * k;
    }
    tally
}

#[test]
fn onboard_actor_matches_the_library_for_every_architecture() {
    // On a CPU with FMA the library's products are fused multiply-add chains, as ours are,
    // so the bits agree; elsewhere the library rounds each product and only the bound holds.
    let fused = Kernel::X86Fma.is_available();
    for arch in Arch::ALL {
        let t = check(arch);
        eprintln!(
            "{arch}: {} agent states, {} logits, {} differing bits, max relative error {:e}, {} near-ties",
            t.states, t.logits, t.differing_bits, t.max_rel, t.ties
        );
        assert_eq!(t.states, EPISODES as usize * 1000);
        assert!(t.max_rel <= REL, "{arch}: relative error {}", t.max_rel);
        if fused {
            assert_eq!(t.differing_bits, 0, "{arch}: logits are not bit-identical");
        }
    }
}

#[test]
fn onboard_tanh_and_action_table_are_the_library_s() {
    for bits in (0..=u32::MAX).step_by(4_099) {
        let x = f32::from_bits(bits);
        let (a, b) = (
            sbppo::nn::scalar::tanh_f32_rational(x),
            sbppo_actor::math::tanh(x),
        );
        assert!(
            a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()),
            "{x}"
        );
    }
    let env = EnvConfig::default();
    let accel = sbppo_actor::Accel {
        low: env.accel_low,
        high: env.accel_high,
    };
    for (a, (thrust, dir)) in ACTIONS.iter().enumerate() {
        let mag = match thrust {
            Thrust::Zero => 0.0,
            Thrust::Low => env.accel_low,
            Thrust::High => env.accel_high,
        };
        assert_eq!(
            accel.of(a),
            Some([mag * dir[0], mag * dir[1]]),
            "action {a}"
        );
    }
    assert_eq!(accel.of(17), None);
}

#[test]
fn export_keeps_the_actor_only_and_refuses_bad_weights() {
    for arch in Arch::ALL {
        let t = Trainer::new(TrainConfig {
            arch,
            ..TrainConfig::default()
        })
        .unwrap();
        let ck = t.checkpoint();
        let blob = export::checkpoint_blob(&ck).unwrap();
        let actor = Actor::new(&blob).unwrap();
        let h = actor.header();
        assert_eq!(h.arch.name(), arch.name());
        assert_eq!(h.uses_graph(), arch.uses_graph());
        // Encoder 95-128-128 and head 128-128-17, weights and biases: 47,505 values whatever
        // the critic (which for the global critics is several times larger).
        assert_eq!(
            h.data_len,
            95 * 128 + 128 + 2 * (128 * 128 + 128) + 128 * 17 + 17
        );
        assert!(h.data_len < t.model().n_params());
        let header = export::c_header(&blob).unwrap();
        assert!(header.contains(&format!(
            "#define SBPPO_ACTOR_CHECKSUM 0x{:016x}ull",
            h.checksum
        )));
        let mut bad = ck.clone();
        bad.params[3] = f32::NAN;
        let e = export::checkpoint_blob(&bad).unwrap_err().to_string();
        assert!(e.contains("finite"), "{e}");
    }
}
