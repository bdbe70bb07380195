//! Environment throughput: one `VecEnv` step (dynamics, reward, observations, adjacency) at
//! paper size and at 1,000 UAVs. `sbppo bench env` prints agent-steps per second.

use criterion::{Criterion, criterion_group, criterion_main};
use sbppo::env::{N_ACTIONS, VecEnv};
use std::hint::black_box;

fn step(c: &mut Criterion) {
    for (name, cfg) in sbppo::bench::env_sizes() {
        let mut env = VecEnv::new(cfg.clone(), 0).unwrap();
        let mut buf = env.buffers();
        env.reset(None, &mut buf).unwrap();
        let agents = cfg.n_uavs * cfg.scenarios;
        let actions: Vec<usize> = (0..agents).map(|k| (k * 7919) % N_ACTIONS).collect();
        c.bench_function(&format!("env step: {name}"), |b| {
            b.iter(|| {
                if buf.truncated {
                    env.reset(None, &mut buf).unwrap();
                }
                env.step(black_box(&actions), &mut buf).unwrap();
            })
        });
    }
}

criterion_group!(benches, step);
criterion_main!(benches);
