//! Criterion benchmarks of the on-board actor (`sbppo-actor`) against the library, one thread,
//! on one paper-size state (10 UAVs, obs 95), for every architecture:
//! - `onboard swarm step {arch}`: [`sbppo_actor::Actor::swarm_step`] with the kernel the CPU
//!   runs (AVX2 + FMA here), logits and greedy actions of all 10 UAVs;
//! - `onboard portable {arch}`: the same with the portable kernel (software FMA);
//! - `library forward 10 {arch}`: the full model's forward on the same batch of 10 (actor and
//!   critic, as the library always runs both);
//! - `onboard one uav gcn-shared`: one UAV's encode and act from its neighbours' messages.
//!
//! Also prints the blob size of each architecture. Run:
//! `cargo bench --bench onboard`.

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use sbppo::env::Scenario;
use sbppo::export;
use sbppo::nn::{Arch, Workspace};
use sbppo::ppo::{TrainConfig, Trainer};
use sbppo::rng::{Stream, stream};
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

criterion_group!(benches, onboard);
criterion_main!(benches);
