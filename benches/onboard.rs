//! Criterion benchmarks of the on-board actor (`sbppo-actor`) against the library, one thread,
//! on one paper-size state (10 UAVs, obs 95), for every architecture:
//! - `onboard swarm step {arch}`: [`sbppo_actor::Actor::swarm_step`] with the kernel the CPU
//!   runs (AVX2 + FMA here), logits and greedy actions of all 10 UAVs;
//! - `onboard portable {arch}`: the same with the portable kernel (software FMA);
//! - `library forward 10 {arch}`: the full model's forward on the same batch of 10 (actor and
//!   critic, as the library always runs both);
//! - `onboard one uav gcn-shared`: one UAV's encode and act from its neighbours' messages;
//! - `safety shield`, `safety repair`: the on-board move filters (`sbppo_actor::safety`) on a
//!   paper-size state whose proposed random moves split the swarm;
//! - `safety mask v1`, `safety mask v2`, and `library mask v1`, `library mask v2`: the masks of
//!   that state on board and in the library.
//!
//! Also prints the blob size of each architecture. Run:
//! `cargo bench --bench onboard`.

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use sbppo::env::{ActionMask, Connectivity, EnvConfig, MaskScratch, Scenario};
use sbppo::export;
use sbppo::nn::{Arch, Workspace};
use sbppo::policy::{Policy, Random};
use sbppo::ppo::{TrainConfig, Trainer};
use sbppo::rng::{Stream, stream};
use sbppo_actor::safety::{self, Outcome, Scratch};
use sbppo_actor::{Actor, Kernel, Neighbour};

fn onboard(c: &mut Criterion) {
    let mut g = c.benchmark_group("onboard");
    g.warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2));
    for arch in Arch::ALL {
        let cfg = TrainConfig {
            arch,
            ..TrainConfig::default()
        };
        let trainer = Trainer::new(cfg.clone()).unwrap();
        let blob = export::checkpoint_blob(&trainer.checkpoint()).unwrap();
        println!("blob {arch}: {} bytes", blob.len());
        let env = &cfg.env;
        let (n, d) = (env.n_uavs, env.obs_dim());
        let mut sc = Scenario::new(env.clone(), stream(0, Stream::Scenario(0))).unwrap();
        sc.reset().unwrap();
        let (mut obs, mut adj) = (vec![0f32; n * d], vec![0f32; n * n]);
        sc.write_observations(&mut obs);
        sc.graph().write_adjacency(&mut adj);
        let actor = Actor::new(&blob).unwrap();
        let mut portable = actor.clone();
        portable.set_kernel(Kernel::Portable).unwrap();
        let mut scratch = vec![0f32; actor.swarm_scratch_len()];
        let (mut logits, mut actions) = (vec![0f32; n * 17], vec![0usize; n]);
        for (name, a) in [("swarm step", &actor), ("portable", &portable)] {
            g.bench_function(format!("{name} {arch}"), |b| {
                b.iter(|| {
                    a.swarm_step(&obs, &adj, &mut scratch, &mut logits, &mut actions)
                        .unwrap();
                    black_box(&actions);
                })
            });
        }
        let (model, params) = (trainer.model(), &trainer.params().values);
        let mut ws = Workspace::new();
        g.bench_function(format!("library forward 10 {arch}"), |b| {
            b.iter(|| {
                black_box(model.forward(params, &mut ws, &obs, &adj, 1).logits);
            })
        });
        if arch == Arch::GcnShared {
            let hid = actor.header().hidden();
            let mut hs = vec![0f32; n * hid];
            let mut s = vec![0f32; actor.scratch_len()];
            for (o, h) in obs.chunks_exact(d).zip(hs.chunks_exact_mut(hid)) {
                actor.encode(o, h, &mut s).unwrap();
            }
            let degree = |j: usize| {
                adj[j * n..(j + 1) * n]
                    .iter()
                    .filter(|&&a| a == 1.0)
                    .count()
            };
            let msgs: Vec<Neighbour> = (1..n)
                .filter(|&j| adj[j] == 1.0)
                .map(|j| Neighbour {
                    id: j,
                    degree: degree(j),
                    h: &hs[j * hid..(j + 1) * hid],
                })
                .collect();
            let (mut h0, mut l0) = (vec![0f32; hid], vec![0f32; 17]);
            g.bench_function("one uav gcn-shared", |b| {
                b.iter(|| {
                    actor.encode(&obs[..d], &mut h0, &mut s).unwrap();
                    black_box(actor.act(0, &h0, &msgs, &mut s, &mut l0).unwrap());
                })
            });
        }
    }
    g.finish();
}

/// A paper-size state (positions, velocities) and random proposals that split its swarm: the
/// first such step of seed 0's random episode.
fn breaking_state(cfg: &EnvConfig) -> (Vec<[f64; 2]>, Vec<[f64; 2]>, Vec<usize>) {
    let mut sc = Scenario::seeded(cfg.clone(), 0).unwrap();
    sc.reset().unwrap();
    let n = cfg.n_uavs;
    let mut policy = Random::new(0);
    let (mut obs, mut actions, mut rewards) =
        (vec![0f32; n * cfg.obs_dim()], vec![0; n], vec![0.0; n]);
    loop {
        sc.write_observations(&mut obs);
        policy.act(&sc, &obs, &mut actions);
        let (pos, vel) = (sc.positions().to_vec(), sc.velocities().to_vec());
        if sc.step(&actions, &mut rewards).unwrap().interventions > 0 {
            return (pos, vel, actions);
        }
    }
}

fn safety_layers(c: &mut Criterion) {
    let mut g = c.benchmark_group("safety");
    g.warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2));
    let cfg = EnvConfig {
        connectivity: Connectivity::SHIELD,
        ..EnvConfig::default()
    };
    let (pos, vel, proposed) = breaking_state(&cfg);
    let blob = export::checkpoint_blob(
        &Trainer::new(TrainConfig {
            env: cfg.clone(),
            ..TrainConfig::default()
        })
        .unwrap()
        .checkpoint(),
    )
    .unwrap();
    let d = Actor::new(&blob).unwrap().header().dynamics();
    let n = cfg.n_uavs;
    let (mut ints, mut reals) = (
        vec![0u32; safety::int_scratch_len(n)],
        vec![0f64; safety::real_scratch_len(n)],
    );
    let (mut p, mut v, mut a, mut changed) = (
        vec![[0.0; 2]; n],
        vec![[0.0; 2]; n],
        vec![0; n],
        vec![false; n],
    );
    let filters = [
        ("shield", safety::shield as safety::Filter),
        ("repair", safety::repair),
    ];
    for (name, filter) in filters {
        g.bench_function(name, |b| {
            b.iter(|| {
                let mut out = Outcome {
                    pos: &mut p,
                    vel: &mut v,
                    actions: &mut a,
                    changed: &mut changed,
                };
                let mut sc = Scratch {
                    ints: &mut ints,
                    reals: &mut reals,
                };
                black_box(filter(&d, &pos, &vel, &proposed, &mut out, &mut sc).unwrap());
            })
        });
    }
    let mut mask = vec![0u8; n * 17];
    for (name, on_board, lib) in [
        ("v1", safety::ActionMask::V1, ActionMask::On),
        ("v2", safety::ActionMask::V2, ActionMask::V2),
    ] {
        g.bench_function(format!("mask {name}"), |b| {
            b.iter(|| {
                let mut sc = Scratch {
                    ints: &mut ints,
                    reals: &mut reals,
                };
                safety::write_mask(&d, on_board, &pos, &vel, &mut mask, &mut sc).unwrap();
                black_box(&mask);
            })
        });
        let lib_cfg = EnvConfig {
            action_mask: lib,
            ..cfg.clone()
        };
        let mut lib_scratch = MaskScratch::default();
        g.bench_function(format!("library mask {name}"), |b| {
            b.iter(|| {
                sbppo::env::write_action_mask(&lib_cfg, &pos, &vel, &mut lib_scratch, &mut mask);
                black_box(&mask);
            })
        });
    }
    g.finish();
}

criterion_group!(benches, onboard, safety_layers);
criterion_main!(benches);
