//! Shared test helpers: environment batches (observations and adjacency from fixed seeds) and
//! finite-difference utilities.
//!
//! The environment inputs come from the project's environment, `sbppo::env` (`EnvConfig`,
//! `Scenario::new(cfg, rng)`, `reset`, `write_observations`, `graph().write_adjacency`, `step`,
//! `Connectivity::None`), with fixed seeds: scenario stream `Scenario(0)` and action stream
//! `Actions` of the seed. (This file was first written against a stand-in with the same API;
//! the switch to the real environment touched this file only.)

#![allow(dead_code, clippy::field_reassign_with_default)]

pub mod alloc;
pub mod fd;
pub mod svg;

use rand::RngExt;
use sbppo::rng::{Stream, stream};

pub use sbppo::env;

use env::{Connectivity, EnvConfig, Scenario};

/// Observations (`steps * n * obs_dim`, sample-major, step-major) and adjacency
/// (`steps * n * n`) of the first `steps` states of an episode of scenario 0 of `seed` under
/// `cfg`, with uniformly random actions from the seed's action stream.
pub fn batch_with(cfg: &EnvConfig, seed: u64, steps: usize) -> (Vec<f64>, Vec<f64>) {
    assert!(
        steps <= cfg.episode_length + 1,
        "an episode has episode_length + 1 states"
    );
    let n = cfg.n_uavs;
    let d = cfg.obs_dim();
    let mut sc = Scenario::new(cfg.clone(), stream(seed, Stream::Scenario(0))).expect("scenario");
    sc.reset().expect("reset");
    let mut act_rng = stream(seed, Stream::Actions);
    let mut obs = vec![0f32; steps * n * d];
    let mut adj = vec![0f32; steps * n * n];
    let mut rewards = vec![0f64; n];
    for t in 0..steps {
        sc.write_observations(&mut obs[t * n * d..(t + 1) * n * d]);
        sc.graph()
            .write_adjacency(&mut adj[t * n * n..(t + 1) * n * n]);
        if t + 1 < steps {
            let actions: Vec<usize> = (0..n).map(|_| act_rng.random_range(0..17usize)).collect();
            sc.step(&actions, &mut rewards).expect("step");
        }
    }
    (to_f64(&obs), to_f64(&adj))
}

/// [`batch_with`] under the default configuration.
pub fn env_batch(seed: u64, steps: usize) -> (Vec<f64>, Vec<f64>) {
    batch_with(&EnvConfig::default(), seed, steps)
}

/// A batch in which some step has an isolated agent (its adjacency row is the diagonal alone):
/// random actions with `Connectivity::None`, seeds searched in order from 0. Returns
/// `(obs, adj, seed, step index in the batch, agent)`; the isolated step is the last one.
pub fn isolated_agent_batch(steps: usize) -> (Vec<f64>, Vec<f64>, u64, usize, usize) {
    let mut cfg = EnvConfig::default();
    cfg.connectivity = Connectivity::None;
    let n = cfg.n_uavs;
    let d = cfg.obs_dim();
    for seed in 0..1_000u64 {
        let mut sc =
            Scenario::new(cfg.clone(), stream(seed, Stream::Scenario(0))).expect("scenario");
        sc.reset().expect("reset");
        let mut act_rng = stream(seed, Stream::Actions);
        let mut hist_obs: Vec<Vec<f32>> = Vec::new();
        let mut hist_adj: Vec<Vec<f32>> = Vec::new();
        let mut rewards = vec![0f64; n];
        for t in 0..=cfg.episode_length {
            let mut o = vec![0f32; n * d];
            let mut a = vec![0f32; n * n];
            sc.write_observations(&mut o);
            sc.graph().write_adjacency(&mut a);
            hist_obs.push(o);
            hist_adj.push(a.clone());
            let isolated = (0..n).find(|&i| (0..n).all(|j| (a[i * n + j] != 0.0) == (i == j)));
            if let (Some(agent), true) = (isolated, hist_obs.len() >= steps) {
                let k = hist_obs.len();
                let obs: Vec<f32> = hist_obs[k - steps..].concat();
                let adj: Vec<f32> = hist_adj[k - steps..].concat();
                return (to_f64(&obs), to_f64(&adj), seed, steps - 1, agent);
            }
            if t == cfg.episode_length {
                break;
            }
            let actions: Vec<usize> = (0..n).map(|_| act_rng.random_range(0..17usize)).collect();
            sc.step(&actions, &mut rewards).expect("step");
        }
    }
    panic!("no isolated agent found in 1000 seeds");
}

/// A batch of a fully connected swarm (comm range larger than the map diagonal).
pub fn fully_connected_batch(seed: u64, steps: usize) -> (Vec<f64>, Vec<f64>) {
    let mut cfg = EnvConfig::default();
    cfg.comm_range = 1_000.0;
    let (obs, adj) = batch_with(&cfg, seed, steps);
    assert!(adj.iter().all(|&a| a == 1.0), "not fully connected");
    (obs, adj)
}

/// Agents per step and observation length of the default environment.
pub fn env_dims() -> (usize, usize) {
    let cfg = EnvConfig::default();
    (cfg.n_uavs, cfg.obs_dim())
}

/// Copies the tree `from` into `to`, leaving out each file or directory whose path relative to
/// `from` `skip` names.
pub fn copy_tree(
    from: &std::path::Path,
    to: &std::path::Path,
    skip: &dyn Fn(&std::path::Path) -> bool,
) {
    let mut stack = vec![std::path::PathBuf::new()];
    while let Some(rel) = stack.pop() {
        std::fs::create_dir_all(to.join(&rel)).unwrap();
        for e in std::fs::read_dir(from.join(&rel)).unwrap() {
            let r = rel.join(e.unwrap().file_name());
            if skip(&r) {
                continue;
            }
            if from.join(&r).is_dir() {
                stack.push(r);
            } else {
                std::fs::copy(from.join(&r), to.join(&r)).unwrap();
            }
        }
    }
}

/// A path under the temp dir unique to this test process, `sbppo-{tag}-{pid}-{name}`, with
/// whatever an earlier run left there removed.
pub fn tmp_dir(tag: &str, name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("sbppo-{tag}-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// A training configuration small enough for logic tests: 2 scenarios of 12 steps,
/// 2 epochs x 2 minibatches.
pub fn tiny_train(seed: u64, arch: sbppo::nn::Arch, iterations: usize) -> sbppo::ppo::TrainConfig {
    sbppo::ppo::TrainConfig {
        seed,
        arch,
        env: EnvConfig {
            scenarios: 2,
            episode_length: 12,
            ..EnvConfig::default()
        },
        ppo: sbppo::ppo::PpoConfig {
            iterations,
            epochs: 2,
            minibatches: 2,
            ..sbppo::ppo::PpoConfig::default()
        },
        ..sbppo::ppo::TrainConfig::default()
    }
}

/// `max_k |a_k - b_k|` (0 for empty slices).
pub fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len(), "lengths differ");
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

pub fn to_f64(xs: &[f32]) -> Vec<f64> {
    xs.iter().map(|&x| f64::from(x)).collect()
}

/// A small run whose update is not trivial, shared by the f64 reference of tests/ppo_reference.rs
/// (which asserts that in it the surrogate clip and both branches' gradient-norm clips bind)
/// and the second golden fixture of tests/ppo.rs: 4 UAVs, 2 scenarios of 8 steps, uneven
/// minibatches (16 units into 3), 2 epochs, a large learning rate (3e-3) so that later
/// minibatches leave the clip range, a large entropy coefficient (0.5) so that the advantages'
/// scale matters to Adam (which is otherwise invariant to it), value normalisation on.
pub fn binding_clips(routing: sbppo::ppo::Routing, action_mask: bool) -> sbppo::ppo::TrainConfig {
    let mut cfg = sbppo::ppo::TrainConfig {
        seed: 7,
        arch: sbppo::nn::Arch::GcnShared,
        routing,
        env: EnvConfig {
            scenarios: 2,
            episode_length: 8,
            n_uavs: 4,
            action_mask: if action_mask {
                sbppo::env::ActionMask::On
            } else {
                sbppo::env::ActionMask::Off
            },
            ..EnvConfig::default()
        },
        ppo: sbppo::ppo::PpoConfig {
            iterations: 2,
            epochs: 2,
            minibatches: 3,
            entropy_coef: 0.5,
            value_norm: true,
            ..sbppo::ppo::PpoConfig::default()
        },
        ..sbppo::ppo::TrainConfig::default()
    };
    cfg.ppo.adam.lr = 3e-3;
    cfg
}
