//! Collecting experience (Algorithm 1, "collect trajectories"): one episode in every parallel
//! scenario, with one batched forward per step for all agents of all scenarios.

use super::ValueNorm;
use crate::env::{EpisodeMetrics, Neighbors, VecEnv, VecStep};
use crate::error::Result;
use crate::nn::{Adjacency, Model, N_ACTIONS, Params, Workspace, sample};
use rand_chacha::ChaCha8Rng;

/// The rollout buffer of one iteration. The time steps of all scenarios are "units" of `n`
/// agents, numbered `u = t * scenarios + s`; agent `i` of unit `u` is sample `u * n + i`, so a
/// unit's observations, adjacency, actions, ... are contiguous.
#[derive(Debug, Clone, Default)]
pub struct RolloutBuffer {
    /// Observations, `obs_dim` per sample.
    pub obs: Vec<f32>,
    /// Adjacency, `n * n` per unit, when the environment writes it dense (swarms of up to
    /// [`crate::env::DENSE_MAX_UAVS`]); empty otherwise.
    pub adj: Vec<f32>,
    /// Otherwise the neighbour lists, one row per sample (empty when `adj` is dense).
    pub nbrs: Neighbors,
    /// With the action mask on: the allowed actions, 17 per sample; empty otherwise.
    pub mask: Vec<u8>,
    /// Sampled actions.
    pub actions: Vec<usize>,
    /// Their log-probabilities under the rollout policy.
    pub logp: Vec<f32>,
    /// V(s_t) (denormalised when value normalisation is on).
    pub values: Vec<f64>,
    /// Rewards.
    pub rewards: Vec<f64>,
    /// V of the state after the last step, per agent of the last unit of each scenario.
    pub bootstrap: Vec<f64>,
    /// GAE advantages.
    pub advantages: Vec<f64>,
    /// Returns, `A + V`.
    pub returns: Vec<f64>,
    /// The critic's regression targets (the returns, normalised when value norm is on).
    pub targets: Vec<f32>,
}

/// The adjacency of `units` (consecutive units of `n` agents) from a unit-major store: the dense
/// `n * n` values per unit when `dense` holds any, else rows of `lists`.
pub(crate) fn unit_adjacency<'a>(
    dense: &'a [f32],
    lists: &'a Neighbors,
    n: usize,
    units: std::ops::Range<usize>,
) -> Adjacency<'a, f32> {
    if dense.is_empty() {
        Adjacency::Lists {
            start: &lists.start[units.start * n..=units.end * n],
            nbrs: &lists.nbrs,
        }
    } else {
        Adjacency::Dense(&dense[units.start * n * n..units.end * n * n])
    }
}

/// The scenario interface of a rollout: the parallel environment and its step buffers.
pub struct Envs<'a> {
    /// The parallel scenarios.
    pub env: &'a mut VecEnv,
    /// Their step buffers.
    pub step: &'a mut VecStep,
}

/// The policy of a rollout: network, parameters, a workspace, the action stream and the
/// value normalisation its critic's outputs are mapped back through (`None`: off).
pub struct RolloutPolicy<'a> {
    /// The network.
    pub model: &'a Model,
    /// Its parameters.
    pub params: &'a Params<f32>,
    /// A forward workspace.
    pub ws: &'a mut Workspace<f32>,
    /// The action-sampling stream.
    pub rng: &'a mut ChaCha8Rng,
    /// The value normalisation, if on.
    pub value_norm: Option<&'a ValueNorm>,
}

/// Runs one episode in every scenario, filling `buf` up to (not including) the advantages;
/// returns each scenario's episode metrics.
pub fn collect(
    buf: &mut RolloutBuffer,
    envs: Envs<'_>,
    policy: RolloutPolicy<'_>,
) -> Result<Vec<EpisodeMetrics>> {
    let Envs { env, step } = envs;
    let RolloutPolicy {
        model,
        params,
        ws,
        rng,
        value_norm,
    } = policy;
    // The critic's outputs, mapped back to returns.
    let denormalize = |v: f32| value_norm.map_or(f64::from(v), |n| n.denormalize(f64::from(v)));
    let c = env.config();
    let (n, dim, s, steps) = (c.n_uavs, c.obs_dim(), c.scenarios, c.episode_length);
    let width = s * n;
    buf.obs.resize(steps * width * dim, 0.0);
    let dense = !step.adj.is_empty();
    buf.adj
        .resize(if dense { steps * s * n * n } else { 0 }, 0.0);
    buf.nbrs.clear();
    let (k, masked) = (N_ACTIONS, c.action_mask);
    buf.mask
        .resize(if masked { steps * width * k } else { 0 }, 1);
    buf.actions.resize(steps * width, 0);
    buf.logp.resize(steps * width, 0.0);
    buf.values.resize(steps * width, 0.0);
    buf.rewards.resize(steps * width, 0.0);
    buf.bootstrap.resize(width, 0.0);
    env.reset(None, step)?;
    for t in 0..steps {
        let at = t * width;
        buf.obs[at * dim..(at + width) * dim].copy_from_slice(&step.obs);
        if dense {
            buf.adj[t * s * n * n..(t + 1) * s * n * n].copy_from_slice(&step.adj);
        } else {
            buf.nbrs.extend_rows(&step.nbrs, 0..width);
        }
        let mask = masked.then(|| {
            buf.mask[at * k..(at + width) * k].copy_from_slice(&step.mask);
            &step.mask[..]
        });
        let out = model.forward(
            params,
            ws,
            &step.obs,
            unit_adjacency(&step.adj, &step.nbrs, n, 0..s),
            s,
        );
        sample(
            out.logits,
            mask,
            rng,
            &mut buf.actions[at..at + width],
            &mut buf.logp[at..at + width],
        );
        for (v, &o) in buf.values[at..at + width].iter_mut().zip(out.values) {
            *v = denormalize(o);
        }
        env.step(&buf.actions[at..at + width], step)?;
        buf.rewards[at..at + width].copy_from_slice(&step.rewards);
    }
    // The episode ends by its time limit: bootstrap the last state with V (docs/scenario.md §3).
    let out = model.forward(
        params,
        ws,
        &step.obs,
        unit_adjacency(&step.adj, &step.nbrs, n, 0..s),
        s,
    );
    for (v, &o) in buf.bootstrap.iter_mut().zip(out.values) {
        *v = denormalize(o);
    }
    Ok(env
        .scenarios()
        .iter()
        .map(|s| s.episode_metrics())
        .collect())
}
