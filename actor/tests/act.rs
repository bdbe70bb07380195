//! Acting: the portable and SIMD kernels give the same bits, one UAV's path gives the swarm
//! step's bits whatever order its neighbours' messages arrive in, the observation writer
//! follows docs/scenario.md §1.6, and every malformed input is an error value.

mod common;

use common::{Rng, blob, inputs, paper_obs, swarm, tiny_obs};
use sbppo_actor::{ActError, Actor, Arch, Kernel, Neighbour, ObsError, Own, Peer};

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// Swarm-step logits and actions.
fn step(actor: &Actor<'_>, obs: &[f32], adj: &[f32]) -> (Vec<f32>, Vec<usize>) {
    let h = actor.header();
    let mut scratch = vec![0f32; actor.swarm_scratch_len()];
    let mut logits = vec![0f32; h.n_agents() * h.n_actions()];
    let mut actions = vec![0usize; h.n_agents()];
    actor
        .swarm_step(obs, adj, &mut scratch, &mut logits, &mut actions)
        .unwrap();
    (logits, actions)
}

#[test]
fn kernels_and_paths_agree_bit_for_bit() {
    let mut rng = Rng::new(11);
    for arch in Arch::ALL {
        let b = blob(arch, paper_obs(), 128, arch.code().into());
        let fast = Actor::new(&b).unwrap();
        let mut portable = fast.clone();
        portable.set_kernel(Kernel::Portable).unwrap();
        let h = *fast.header();
        let (n, d, hid, k) = (h.n_agents(), h.obs_dim(), h.hidden(), h.n_actions());
        for _ in 0..20 {
            let (pos, vel, ts) = swarm(&mut rng, &h.obs, 120);
            let (obs, adj) = inputs(&fast, &pos, &vel, &ts);
            let (logits, actions) = step(&fast, &obs, &adj);
            assert_eq!(
                bits(&step(&portable, &obs, &adj).0),
                bits(&logits),
                "{arch}"
            );
            let mut scratch = vec![0f32; fast.scratch_len()];
            let mut hs = vec![0f32; n * hid];
            for (o, hv) in obs.chunks_exact(d).zip(hs.chunks_exact_mut(hid)) {
                fast.encode(o, hv, &mut scratch).unwrap();
            }
            let degree = |j: usize| {
                adj[j * n..(j + 1) * n]
                    .iter()
                    .filter(|&&a| a == 1.0)
                    .count()
            };
            for i in 0..n {
                let mut msgs: Vec<Neighbour> = (0..n)
                    .filter(|&j| j != i && adj[i * n + j] == 1.0)
                    .map(|j| Neighbour {
                        id: j,
                        degree: degree(j),
                        h: &hs[j * hid..(j + 1) * hid],
                    })
                    .collect();
                // Radio order: shuffled.
                for s in (1..msgs.len()).rev() {
                    msgs.swap(s, rng.below(s + 1));
                }
                let mut li = vec![0f32; k];
                let a = fast
                    .act(i, &hs[i * hid..(i + 1) * hid], &msgs, &mut scratch, &mut li)
                    .unwrap();
                assert_eq!(
                    bits(&li),
                    bits(&logits[i * k..(i + 1) * k]),
                    "{arch} UAV {i}"
                );
                assert_eq!(a, actions[i]);
            }
        }
    }
}

#[test]
fn mlp_actors_ignore_the_graph_and_gcn_actors_use_it() {
    let mut rng = Rng::new(12);
    let obs_layout = paper_obs();
    let (pos, vel, ts) = swarm(&mut rng, &obs_layout, 120);
    for (arch, uses) in [(Arch::MlpShared, false), (Arch::GcnShared, true)] {
        let b = blob(arch, obs_layout, 128, 3);
        let actor = Actor::new(&b).unwrap();
        let (obs, adj) = inputs(&actor, &pos, &vel, &ts);
        let n = actor.header().n_agents();
        let alone: Vec<f32> = (0..n * n)
            .map(|e| f32::from(u8::from(e % (n + 1) == 0)))
            .collect();
        let (with, _) = step(&actor, &obs, &adj);
        let (without, _) = step(&actor, &obs, &alone);
        assert_eq!(bits(&with) != bits(&without), uses, "{arch}");
        if !uses {
            assert_eq!(bits(&step(&actor, &obs, &[]).0), bits(&with));
        }
    }
}

#[test]
fn malformed_inputs_are_errors() {
    let b = blob(Arch::GcnShared, tiny_obs(), 8, 4);
    let actor = Actor::new(&b).unwrap();
    let h = actor.header();
    let (n, d, hid, k) = (h.n_agents(), h.obs_dim(), h.hidden(), h.n_actions());
    let mut s = vec![0f32; actor.swarm_scratch_len()];
    let (obs, mut adj) = (vec![0f32; n * d], vec![1f32; n * n]);
    let (mut l, mut a) = (vec![0f32; n * k], vec![0usize; n]);
    let len = |what, expected, found| ActError::Length {
        what,
        expected,
        found,
    };
    assert_eq!(
        actor.swarm_step(&obs[1..], &adj, &mut s, &mut l, &mut a),
        Err(len("obs", n * d, n * d - 1))
    );
    assert_eq!(
        actor.swarm_step(&obs, &adj[1..], &mut s, &mut l, &mut a),
        Err(len("adj", n * n, n * n - 1))
    );
    assert_eq!(
        actor.swarm_step(&obs, &adj, &mut s, &mut l[1..], &mut a),
        Err(len("logits", n * k, n * k - 1))
    );
    assert_eq!(
        actor.swarm_step(&obs, &adj, &mut s, &mut l, &mut a[1..]),
        Err(len("actions", n, n - 1))
    );
    let short = actor.swarm_scratch_len() - 1;
    assert_eq!(
        actor.swarm_step(&obs, &adj, &mut s[..short], &mut l, &mut a),
        Err(len("scratch", short + 1, short))
    );
    adj[1] = 0.5;
    assert_eq!(
        actor.swarm_step(&obs, &adj, &mut s, &mut l, &mut a),
        Err(ActError::Adjacency { row: 0, col: 1 })
    );
    adj[1] = 1.0;
    adj[n + 1] = 0.0;
    assert_eq!(
        actor.swarm_step(&obs, &adj, &mut s, &mut l, &mut a),
        Err(ActError::Adjacency { row: 1, col: 1 })
    );
    let hv = vec![0f32; hid];
    let mut li = vec![0f32; k];
    let nb = |id, degree| Neighbour { id, degree, h: &hv };
    assert_eq!(
        actor.act(n, &hv, &[], &mut s, &mut li),
        Err(ActError::Id { id: n })
    );
    assert_eq!(
        actor.act(0, &hv, &[nb(0, 2)], &mut s, &mut li),
        Err(ActError::Neighbour { id: 0 })
    );
    assert_eq!(
        actor.act(0, &hv, &[nb(1, 2), nb(1, 2)], &mut s, &mut li),
        Err(ActError::Neighbour { id: 1 })
    );
    assert_eq!(
        actor.act(0, &hv, &[nb(n, 2)], &mut s, &mut li),
        Err(ActError::Neighbour { id: n })
    );
    assert_eq!(
        actor.act(0, &hv, &[nb(1, 1)], &mut s, &mut li),
        Err(ActError::Neighbour { id: 1 })
    );
    assert_eq!(
        actor.act(0, &hv, &[nb(1, n + 1)], &mut s, &mut li),
        Err(ActError::Neighbour { id: 1 })
    );
    let short_h = Neighbour {
        id: 1,
        degree: 2,
        h: &hv[1..],
    };
    assert_eq!(
        actor.act(0, &hv, &[short_h], &mut s, &mut li),
        Err(len("neighbour h", hid, hid - 1))
    );
    assert_eq!(
        actor.act(0, &hv, &[], &mut s, &mut li[1..]),
        Err(len("logits", k, k - 1))
    );
    let mut hout = vec![0f32; hid];
    assert_eq!(
        actor.encode(&obs[..d - 1], &mut hout, &mut s),
        Err(len("obs", d, d - 1))
    );
    assert_eq!(
        actor.encode(&obs[..d], &mut hout[1..], &mut s),
        Err(len("h", hid, hid - 1))
    );
    for e in [ActError::KernelUnavailable, ActError::Id { id: 3 }] {
        assert!(!e.to_string().contains('\n'));
    }
    assert_eq!(actor.acceleration(17), None);
    assert_eq!(actor.acceleration(9), Some([1.0, 0.0]));
}

#[test]
fn observation_follows_spec_1_5() {
    let layout = tiny_obs(); // 3 UAVs, 4 bits, 2 terminal slots, 1 UAV slot, map 100: 22 values
    let own = Own {
        id: 2,
        pos: [50.0, 99.0],
        vel: [1.0, -3.0],
    };
    let terminals = [
        [60.0, 99.0],
        [50.0, 90.0],
        [52.0, 100.0],
        [90.0, 90.0],
        [50.0, 108.0],
    ];
    let peers = [
        Peer {
            id: 0,
            pos: [75.0, 99.0],
        },
        Peer {
            id: 1,
            pos: [50.0, 72.0],
        },
    ];
    let mut o = vec![9f32; layout.obs_dim()];
    layout.write(&own, &terminals, &peers, &mut o).unwrap();
    let code = |x: f64| {
        let q = (x / 100.0 * 15.0) as u32;
        (0..4).map(move |k| ((q >> k) & 1) as f32)
    };
    let mut want = vec![0.0, 0.0, 1.0];
    want.extend(code(50.0).chain(code(99.0)));
    want.extend([0.5, -1.0]);
    // Terminals: [52, 100] (d2 5) and [50, 90] (d2 81) are nearest; [50, 108] lies at 9 too,
    // but ties go to the lower index; [60, 99] at 10 does not fit the two slots.
    want.extend([
        1.0,
        (2.0 / 19.0) as f32,
        (1.0 / 19.0) as f32,
        1.0,
        0.0,
        (-9.0 / 19.0) as f32,
    ]);
    // The nearer of the two peers (25 away), not the other (27 away).
    want.extend([1.0, (25.0 / 30.0) as f32, 0.0]);
    assert_eq!(o, want);
    // None in range: zero-padded.
    layout.write(&own, &[[0.0, 0.0]], &[], &mut o).unwrap();
    assert!(o[layout.obs_dim() - 9..].iter().all(|&v| v == 0.0));
    let err = |own: &Own, peers: &[Peer], out: &mut [f32]| {
        layout.write(own, &terminals, peers, out).unwrap_err()
    };
    assert_eq!(
        err(&own, &peers, &mut o[1..]),
        ObsError::Length {
            expected: 22,
            found: 21
        }
    );
    assert_eq!(
        err(&Own { id: 3, ..own }, &peers, &mut o),
        ObsError::Id { id: 3 }
    );
    assert_eq!(
        err(
            &own,
            &[Peer {
                id: 2,
                pos: [0.0; 2]
            }],
            &mut o
        ),
        ObsError::Peer { id: 2 }
    );
    assert_eq!(
        err(&own, &[peers[0], peers[0]], &mut o),
        ObsError::Peer { id: 0 }
    );
    assert_eq!(
        err(
            &own,
            &[Peer {
                id: 7,
                pos: [0.0; 2]
            }],
            &mut o
        ),
        ObsError::Peer { id: 7 }
    );
    let mut adj = vec![0f32; 9];
    layout
        .write_adjacency(&[[0.0, 0.0], [30.0, 0.0], [30.0, 30.1]], &mut adj)
        .unwrap();
    assert_eq!(adj, [1.0, 1.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
    assert_eq!(
        layout.write_adjacency(&[[0.0; 2]; 2], &mut adj),
        Err(ObsError::Length {
            expected: 3,
            found: 2
        })
    );
}
