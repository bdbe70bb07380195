//! Collecting experience (Algorithm 1, "collect trajectories"): one episode in every parallel
//! scenario, with one batched forward per step for all agents of all scenarios.

use super::ValueNorm;
use super::warm::Teacher;
use crate::env::{EpisodeMetrics, VecEnv, VecStep};
use crate::error::Result;
use crate::nn::{Model, N_ACTIONS, Params, Workspace, sample};
use rand_chacha::ChaCha8Rng;

/// The rollout buffer of one iteration. The time steps of all scenarios are "units" of `n`
/// agents, numbered `u = t * scenarios + s`; agent `i` of unit `u` is sample `u * n + i`, so a
/// unit's observations, adjacency, actions, ... are contiguous.
#[derive(Debug, Clone, Default)]
pub struct RolloutBuffer {
    /// Observations, `obs_dim` per sample.
    pub obs: Vec<f32>,
    /// Adjacency, `n * n` per unit.
    pub adj: Vec<f32>,
    /// With the action mask on: the allowed actions, 17 per sample; empty otherwise.
    pub mask: Vec<u8>,
    /// Sampled actions (the heuristic's while it acts, see [`Teacher`]).
    pub actions: Vec<usize>,
    /// With a warm start: the heuristic's action per sample, the cloning target; empty
    /// otherwise.
    pub labels: Vec<usize>,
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
    /// With a warm start: the heuristic that labels (and may take) every action.
    pub teacher: Option<&'a mut Teacher>,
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
        mut teacher,
    } = policy;
    // The critic's outputs, mapped back to returns.
    let denormalize = |v: f32| value_norm.map_or(f64::from(v), |n| n.denormalize(f64::from(v)));
    let c = env.config();
    let (n, dim, s, steps) = (c.n_uavs, c.obs_dim(), c.scenarios, c.episode_length);
    let width = s * n;
    buf.obs.resize(steps * width * dim, 0.0);
    buf.adj.resize(steps * s * n * n, 0.0);
    let (k, masked) = (N_ACTIONS, c.action_mask);
    buf.mask
        .resize(if masked { steps * width * k } else { 0 }, 1);
    buf.actions.resize(steps * width, 0);
    buf.logp.resize(steps * width, 0.0);
    buf.values.resize(steps * width, 0.0);
    buf.rewards.resize(steps * width, 0.0);
    buf.bootstrap.resize(width, 0.0);
    match teacher.as_deref_mut() {
        Some(teacher) => teacher.start(buf, steps * width),
        None => buf.labels.clear(),
    }
    env.reset(None, step)?;
    for t in 0..steps {
        let at = t * width;
        buf.obs[at * dim..(at + width) * dim].copy_from_slice(&step.obs);
        buf.adj[t * s * n * n..(t + 1) * s * n * n].copy_from_slice(&step.adj);
        let mask = masked.then(|| {
            buf.mask[at * k..(at + width) * k].copy_from_slice(&step.mask);
            &step.mask[..]
        });
        let out = model.forward(params, ws, &step.obs, &step.adj, s);
        sample(
            out.logits,
            mask,
            rng,
            &mut buf.actions[at..at + width],
            &mut buf.logp[at..at + width],
        );
        if let Some(teacher) = teacher.as_deref_mut() {
            teacher.label(
                env.scenarios(),
                &step.obs,
                mask,
                out.logits,
                &mut buf.labels[at..at + width],
                &mut buf.actions[at..at + width],
                &mut buf.logp[at..at + width],
            );
        }
        for (v, &o) in buf.values[at..at + width].iter_mut().zip(out.values) {
            *v = denormalize(o);
        }
        env.step(&buf.actions[at..at + width], step)?;
        buf.rewards[at..at + width].copy_from_slice(&step.rewards);
    }
    // The episode ends by its time limit: bootstrap the last state with V (docs/scenario.md §3).
    let out = model.forward(params, ws, &step.obs, &step.adj, s);
    for (v, &o) in buf.bootstrap.iter_mut().zip(out.values) {
        *v = denormalize(o);
    }
    Ok(env
        .scenarios()
        .iter()
        .map(|s| s.episode_metrics())
        .collect())
}
