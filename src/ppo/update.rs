//! The PPO update (Algorithm 1, "update"; docs/scenario.md §3), in the order CleanRL's `ppo.py`
//! reads: for every epoch, shuffle the rollout's time steps; for every minibatch of whole time
//! steps, normalise its advantages, run the network forward, take the clipped-surrogate and value
//! losses, back-propagate each into its own branch buffer, clip each branch, route the shared
//! backbone's gradient, and step Adam.
//!
//! A minibatch is always split into [`CHUNKS`] chunks of whole time steps, whatever the thread
//! count; each chunk's losses divide by the whole minibatch's size, and the chunks' gradients
//! are summed in chunk order, so the update's bits do not depend on the threads.

use super::loss::{LossConfig, PolicyStats, policy_loss, value_loss};
use super::rollout::{RolloutBuffer, unit_adjacency};
use super::routing::{GradNorms, Routing, clip_and_combine};
use super::trainer::first_non_finite;
use super::{PpoConfig, TrainConfig};
use crate::env::Neighbors;
use crate::error::{Error, Result};
use crate::nn::{Adam, Grads, Model, N_ACTIONS, Params, SharedReach, Workspace};
use faer::{MatMut, MatRef};
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

/// A minibatch is always split into this many chunks, whatever the thread count, and their
/// gradients are summed in chunk order: the update's bits do not depend on the threads.
pub const CHUNKS: usize = 2;

/// Sums over the minibatches of one update.
#[derive(Debug, Clone, Copy, Default)]
pub struct UpdateStats {
    /// The policy statistics, summed over minibatches.
    pub policy: PolicyStats,
    /// The value loss, summed over minibatches.
    pub value_loss: f64,
    /// Minibatch updates made.
    pub updates: usize,
}

/// One minibatch of whole time steps ("units", see [`RolloutBuffer`]), gathered contiguously.
#[derive(Debug, Clone, Default)]
struct Minibatch {
    units: usize,
    obs: Vec<f32>,
    adj: Vec<f32>,
    nbrs: Neighbors,
    mask: Vec<u8>,
    actions: Vec<usize>,
    logp: Vec<f32>,
    raw_advantages: Vec<f64>,
    advantages: Vec<f32>,
    targets: Vec<f32>,
}

impl Minibatch {
    /// Copies `units` of the rollout, in the order given.
    fn gather(&mut self, r: &RolloutBuffer, units: &[usize], n: usize, dim: usize) {
        self.units = units.len();
        self.obs.clear();
        self.adj.clear();
        self.nbrs.clear();
        self.mask.clear();
        self.actions.clear();
        self.logp.clear();
        self.raw_advantages.clear();
        self.targets.clear();
        for &u in units {
            let agents = u * n..(u + 1) * n;
            self.obs
                .extend_from_slice(&r.obs[u * n * dim..(u + 1) * n * dim]);
            if r.adj.is_empty() {
                self.nbrs.extend_rows(&r.nbrs, agents.clone());
            } else {
                self.adj
                    .extend_from_slice(&r.adj[u * n * n..(u + 1) * n * n]);
            }
            if !r.mask.is_empty() {
                let k = N_ACTIONS;
                self.mask
                    .extend_from_slice(&r.mask[u * n * k..(u + 1) * n * k]);
            }
            self.actions.extend_from_slice(&r.actions[agents.clone()]);
            self.logp.extend_from_slice(&r.logp[agents.clone()]);
            self.raw_advantages
                .extend_from_slice(&r.advantages[agents.clone()]);
            self.targets.extend_from_slice(&r.targets[agents]);
        }
    }
}

/// Per-minibatch advantage normalisation (docs/scenario.md §3): `(A - mean) / (std + 1e-8)` with
/// the unbiased standard deviation, computed in f64 in sample order, then rounded to f32.
pub fn normalize_advantages(raw: &[f64], out: &mut Vec<f32>) {
    let k = raw.len();
    let mean = raw.iter().sum::<f64>() / k as f64;
    let var = raw.iter().map(|a| (a - mean) * (a - mean)).sum::<f64>() / (k.max(2) - 1) as f64;
    let scale = 1.0 / (var.sqrt() + 1e-8);
    out.clear();
    out.extend(raw.iter().map(|a| ((a - mean) * scale) as f32));
}

/// One chunk's workspace and buffers, kept across minibatches so that nothing allocates.
#[derive(Debug, Clone)]
struct Chunk {
    /// The minibatch units of this chunk.
    units: std::ops::Range<usize>,
    ws: Workspace<f32>,
    actor: Grads<f32>,
    critic: Grads<f32>,
    dlogits: Vec<f32>,
    dvalues: Vec<f32>,
}

/// The update's buffers: the minibatch, a workspace and two branch buffers per chunk, the
/// combined gradient and the shuffled unit order.
#[derive(Debug, Clone)]
pub struct Updater {
    mb: Minibatch,
    chunks: Vec<Chunk>,
    combined: Grads<f32>,
    order: Vec<usize>,
    threads: usize,
}

impl Updater {
    /// Buffers for `model`, running the chunks on `threads` threads (at most [`CHUNKS`]).
    pub fn new(model: &Model, threads: usize) -> Self {
        let chunk = Chunk {
            units: 0..0,
            ws: Workspace::new(),
            actor: model.zero_grads(),
            critic: model.zero_grads(),
            dlogits: Vec::new(),
            dvalues: Vec::new(),
        };
        Updater {
            mb: Minibatch::default(),
            chunks: vec![chunk; CHUNKS],
            combined: model.zero_grads(),
            order: Vec::new(),
            threads: threads.clamp(1, CHUNKS),
        }
    }

    /// Runs the chunks on `threads` threads (1 ..= [`CHUNKS`]); the bits are the same.
    pub fn set_threads(&mut self, threads: usize) {
        self.threads = threads.clamp(1, CHUNKS);
    }

    /// Epochs of shuffled minibatches of whole units over the rollout, each a full PPO step.
    /// A non-finite loss or gradient stops the update before it reaches the parameters.
    pub fn update(
        &mut self,
        cfg: &TrainConfig,
        model: &Model,
        params: &mut Params<f32>,
        adam: &mut Adam<f32>,
        rollout: &RolloutBuffer,
        minibatch_rng: &mut ChaCha8Rng,
    ) -> Result<UpdateStats> {
        let PpoConfig {
            epochs,
            minibatches,
            max_grad_norm,
            ..
        } = cfg.ppo;
        let (n, dim) = (cfg.env.n_uavs, cfg.env.obs_dim());
        let units = cfg.env.episode_length * cfg.env.scenarios;
        let loss = cfg.ppo.loss();
        let mut stats = UpdateStats::default();
        let mut order = std::mem::take(&mut self.order);
        order.clear();
        order.extend(0..units);
        for _ in 0..epochs {
            order.shuffle(minibatch_rng);
            let mut start = 0;
            for m in 0..minibatches {
                // Minibatch sizes differ by at most one unit when they do not divide evenly.
                let len = units / minibatches + usize::from(m < units % minibatches);
                self.mb.gather(rollout, &order[start..start + len], n, dim);
                start += len;
                normalize_advantages(&self.mb.raw_advantages, &mut self.mb.advantages);
                let (policy, value_loss) =
                    self.gradients(model, params, &loss, cfg.routing.reach());
                stats.policy += policy;
                stats.value_loss += value_loss;
                stats.updates += 1;
                let first = sum_chunks(&mut self.chunks);
                apply_update(
                    model,
                    cfg.routing,
                    max_grad_norm,
                    &mut first.actor,
                    &mut first.critic,
                    &mut self.combined,
                    adam,
                    params,
                )?;
                // Finite gradients but a non-finite loss (an overflow the gradients skipped).
                if !(policy.actor_loss.is_finite() && value_loss.is_finite()) {
                    return Err(Error::Diverged(format!(
                        "non-finite loss (actor {}, critic {value_loss})",
                        policy.actor_loss
                    )));
                }
            }
        }
        self.order = order;
        Ok(stats)
    }

    /// Forward, losses and backward of every chunk of the minibatch, on up to
    /// [`CHUNKS`] threads; returns the minibatch's policy statistics and value loss.
    fn gradients(
        &mut self,
        model: &Model,
        params: &[f32],
        loss: &LossConfig,
        reach: SharedReach,
    ) -> (PolicyStats, f64) {
        let mb = &self.mb;
        let per_chunk = mb.units.div_ceil(CHUNKS);
        for (k, c) in self.chunks.iter_mut().enumerate() {
            c.units = (k * per_chunk).min(mb.units)..((k + 1) * per_chunk).min(mb.units);
        }
        let denom = mb.units * model.config().n_agents;
        let run = |c: &mut Chunk| chunk_gradients(model, params, mb, c, denom, loss, reach);
        let results: Vec<(PolicyStats, f64)> = if self.threads > 1 {
            let (first, rest) = self.chunks.split_at_mut(1);
            std::thread::scope(|scope| {
                let handles: Vec<_> = rest.iter_mut().map(|c| scope.spawn(|| run(c))).collect();
                let mut out = vec![run(&mut first[0])];
                for h in handles {
                    out.push(h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)));
                }
                out
            })
        } else {
            self.chunks.iter_mut().map(run).collect()
        };
        results
            .into_iter()
            .fold((PolicyStats::default(), 0.0), |(s, v), (s2, v2)| {
                (s + s2, v + v2)
            })
    }
}

/// Adds every chunk's branch buffers into the first chunk's, in chunk order.
fn sum_chunks(chunks: &mut [Chunk]) -> &mut Chunk {
    let (first, rest) = chunks.split_at_mut(1);
    for other in rest.iter().filter(|c| !c.units.is_empty()) {
        first[0].actor.add_assign(&other.actor);
        first[0].critic.add_assign(&other.critic);
    }
    &mut first[0]
}

/// One chunk's share of the minibatch step: forward, the clipped surrogate with its entropy
/// bonus and the value loss (means over the whole minibatch, `denom` samples), and the backward
/// into the chunk's two branch buffers.
fn chunk_gradients(
    model: &Model,
    params: &[f32],
    mb: &Minibatch,
    c: &mut Chunk,
    denom: usize,
    loss: &LossConfig,
    reach: SharedReach,
) -> (PolicyStats, f64) {
    if c.units.is_empty() {
        return (PolicyStats::default(), 0.0);
    }
    let cfg = model.config();
    let (n, dim) = (cfg.n_agents, cfg.obs_dim);
    let (steps, s) = (c.units.len(), c.units.start * n..c.units.end * n);
    let cols = s.len();
    let obs = &mb.obs[s.start * dim..s.end * dim];
    let adj = unit_adjacency(&mb.adj, &mb.nbrs, n, c.units.clone());
    c.dlogits.resize(N_ACTIONS * cols, 0.0);
    c.dvalues.resize(cols, 0.0);

    let out = model.forward(params, &mut c.ws, obs, adj, steps);
    let dl = MatMut::from_column_major_slice_mut(&mut c.dlogits, N_ACTIONS, cols);
    let mask = (!mb.mask.is_empty()).then(|| &mb.mask[s.start * N_ACTIONS..s.end * N_ACTIONS]);
    let stats = policy_loss(
        out.logits,
        mask,
        &mb.actions[s.clone()],
        &mb.logp[s.clone()],
        &mb.advantages[s.clone()],
        denom,
        loss,
        dl,
    );
    let value_loss = value_loss(out.values, &mb.targets[s], denom, &mut c.dvalues);
    let dl = MatRef::from_column_major_slice(&c.dlogits, N_ACTIONS, cols);
    model.backward(
        params,
        &mut c.ws,
        dl,
        &c.dvalues,
        reach,
        &mut c.actor,
        &mut c.critic,
    );
    (stats, value_loss)
}

/// The optimiser step of docs/scenario.md §3 from the two branch buffers of a minibatch: each is
/// clipped to `max_norm` over the parameters it updates under `routing`, the routing picks which
/// buffer (or the sum) updates the shared parameters, and Adam applies the result. The actor buffer
/// never reaches the shared parameters under `Routing::Critic`. A non-finite gradient (seen as a
/// non-finite norm) is an error naming its first tensor, and nothing is applied.
#[allow(clippy::too_many_arguments)]
pub fn apply_update(
    model: &Model,
    routing: Routing,
    max_norm: f64,
    actor: &mut [f32],
    critic: &mut [f32],
    combined: &mut [f32],
    adam: &mut Adam<f32>,
    params: &mut [f32],
) -> Result<GradNorms> {
    let norms = clip_and_combine(model.layout(), routing, max_norm, actor, critic, combined);
    for (branch, norm, grads) in [
        ("actor", norms.actor, &*actor),
        ("critic", norms.critic, &*critic),
    ] {
        if !norm.is_finite() {
            let t = first_non_finite(model, grads).unwrap_or("a tensor");
            return Err(Error::Diverged(format!(
                "non-finite gradient of the {branch} loss in {t}"
            )));
        }
    }
    adam.step(params, combined);
    Ok(norms)
}
