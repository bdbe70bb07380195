//! The PPO update (Algorithm 1, "update"; docs/scenario.md §3), in the order CleanRL's `ppo.py`
//! reads: for every epoch, shuffle the rollout's time steps; for every minibatch of whole time
//! steps, normalise its advantages, run the network forward, take the clipped-surrogate and value
//! losses, back-propagate each into its own branch buffer, clip each branch, route the shared
//! backbone's gradient, and step Adam.
//!
//! A minibatch is always split into `ppo.chunks` chunks of whole time steps (a fixed part of the
//! configuration), whatever the thread count; each chunk's losses divide by the whole
//! minibatch's size, the chunks run on any number of threads, and their gradients are summed in
//! chunk order, so the update's bits do not depend on the threads.

use super::loss::{LossConfig, PolicyStats, cross_entropy, policy_loss, value_loss};
use super::rollout::RolloutBuffer;
use super::routing::{GradNorms, Routing};
#[cfg(doc)]
use super::routing::{clip_and_combine, combine};
use super::trainer::first_non_finite;
use super::{PpoConfig, TrainConfig};
use crate::error::{Error, Result};
use crate::nn::kernels::{add_into, scale_add_into, scale_into};
use crate::nn::{
    Adam, Adjacency, Grads, ListMixing, Model, N_ACTIONS, Owner, ParamLayout, Params, Scalar,
    SharedReach, Workspace, clip_factor, grad_norm,
};
use faer::{MatMut, MatRef};
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use std::ops::Range;
use std::time::Instant;

/// The most chunks a minibatch may be split into (`ppo.chunks`): each holds two gradient
/// buffers the size of the network.
pub const MAX_CHUNKS: usize = 256;

/// Seconds spent in each phase of training, summed over iterations; measured only when a
/// [`super::Trainer`] is asked to profile (`sbppo bench train`), since the clock is not free.
/// The chunk phases (`forward`, `losses`, `backward`) are summed over chunks, so on several
/// threads they are thread-seconds; `chunks` is the wall time of the chunk sections.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Phases {
    /// Iterations measured.
    pub iterations: usize,
    /// The rollout (environment steps and forwards of every scenario).
    pub rollout: f64,
    /// GAE, value normalisation and the critic's targets.
    pub advantages: f64,
    /// Shuffles, minibatch gathers (all but the observations) and advantage normalisation.
    pub gather: f64,
    /// Forwards of the chunks, with the gather of their observations (thread-seconds).
    pub forward: f64,
    /// Clipped-surrogate and value losses with their output gradients (thread-seconds).
    pub losses: f64,
    /// Backwards of the chunks (thread-seconds).
    pub backward: f64,
    /// Wall time of the chunk sections (forward, losses and backward of every chunk).
    pub chunks: f64,
    /// Summing the chunks' gradient buffers.
    pub reduce: f64,
    /// Per-branch clipping, routing and the Adam step.
    pub step: f64,
}

/// Seconds since `t`, then `t` reset to now.
fn lap(t: &mut Instant) -> f64 {
    let now = Instant::now();
    let d = (now - *t).as_secs_f64();
    *t = now;
    d
}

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

/// What an update trains: PPO's two losses by default ([`Objective::ppo`]); the phases of a
/// warm start (docs/scenario.md §3.2) switch either off and add the cross-entropy to the
/// heuristic's actions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Objective {
    /// Passes over the rollout.
    pub epochs: usize,
    /// Whether the clipped surrogate with its entropy bonus trains the actor.
    pub surrogate: bool,
    /// Whether the value loss trains the critic.
    pub value: bool,
    /// The weight of the cross-entropy to the rollout's labels (0: none, and no labels
    /// needed).
    pub ce_weight: f64,
}

impl Objective {
    /// The paper's update: `ppo.epochs` of both PPO losses, no cross-entropy.
    pub fn ppo(cfg: &PpoConfig) -> Self {
        Objective {
            epochs: cfg.epochs,
            surrogate: true,
            value: true,
            ce_weight: 0.0,
        }
    }
}

/// One minibatch of whole time steps ("units", see [`RolloutBuffer`]), gathered contiguously;
/// the observations, the bulk of it, are gathered by each chunk straight into its forward's
/// input (in parallel, and without a staging copy), from `ids`.
#[derive(Debug, Clone, Default)]
struct Minibatch {
    units: usize,
    ids: Vec<usize>,
    adj: Vec<f32>,
    mask: Vec<u8>,
    actions: Vec<usize>,
    labels: Vec<usize>,
    logp: Vec<f32>,
    raw_advantages: Vec<f64>,
    advantages: Vec<f32>,
    targets: Vec<f32>,
}

impl Minibatch {
    /// Copies `units` of the rollout, in the order given.
    fn gather(&mut self, r: &RolloutBuffer, units: &[usize], n: usize) {
        self.units = units.len();
        self.ids.clear();
        self.ids.extend_from_slice(units);
        self.adj.clear();
        self.mask.clear();
        self.actions.clear();
        self.labels.clear();
        self.logp.clear();
        self.raw_advantages.clear();
        self.targets.clear();
        for &u in units {
            let agents = u * n..(u + 1) * n;
            // Neighbour lists are read through the update's `ListMixing`, per unit.
            if !r.adj.is_empty() {
                self.adj
                    .extend_from_slice(&r.adj[u * n * n..(u + 1) * n * n]);
            }
            if !r.mask.is_empty() {
                let k = N_ACTIONS;
                self.mask
                    .extend_from_slice(&r.mask[u * n * k..(u + 1) * n * k]);
            }
            self.actions.extend_from_slice(&r.actions[agents.clone()]);
            if !r.labels.is_empty() {
                self.labels.extend_from_slice(&r.labels[agents.clone()]);
            }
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
    /// The chunk's policy statistics and value loss of the last minibatch.
    result: (PolicyStats, f64),
    /// Seconds of its forward, losses and backward in the last minibatch (when profiling).
    seconds: [f64; 3],
}

/// The update's buffers: the minibatch, a workspace and two branch buffers per chunk, the
/// combined gradient and the shuffled unit order.
#[derive(Debug, Clone)]
pub struct Updater {
    mb: Minibatch,
    /// With neighbour lists: every unit's mixing weights, once per update (they are the same
    /// in every epoch).
    mixing: ListMixing<f32>,
    chunks: Vec<Chunk>,
    combined: Grads<f32>,
    order: Vec<usize>,
    threads: usize,
    /// The phase times, when profiling.
    pub(crate) phases: Option<Phases>,
}

impl Updater {
    /// Buffers for `model` and `chunks` chunks per minibatch, run on `threads` threads.
    pub fn new(model: &Model, chunks: usize, threads: usize) -> Self {
        let chunk = Chunk {
            units: 0..0,
            ws: Workspace::new(),
            actor: model.zero_grads(),
            critic: model.zero_grads(),
            dlogits: Vec::new(),
            dvalues: Vec::new(),
            result: (PolicyStats::default(), 0.0),
            seconds: [0.0; 3],
        };
        Updater {
            mb: Minibatch::default(),
            mixing: ListMixing::default(),
            chunks: vec![chunk; chunks.max(1)],
            combined: model.zero_grads(),
            order: Vec::new(),
            threads: threads.max(1),
            phases: None,
        }
    }

    /// Runs the chunks on `threads` threads (at least 1; more than the chunks would idle); the
    /// bits are the same for any count.
    pub fn set_threads(&mut self, threads: usize) {
        self.threads = threads.max(1);
    }

    /// Epochs of shuffled minibatches of whole units over the rollout, each a full step of
    /// `objective` (a PPO step by default). A non-finite loss or gradient stops the update
    /// before it reaches the parameters.
    #[allow(clippy::too_many_arguments)]
    pub fn update(
        &mut self,
        cfg: &TrainConfig,
        model: &Model,
        params: &mut Params<f32>,
        adam: &mut Adam<f32>,
        rollout: &RolloutBuffer,
        minibatch_rng: &mut ChaCha8Rng,
        objective: Objective,
    ) -> Result<UpdateStats> {
        let epochs = objective.epochs;
        let PpoConfig {
            minibatches,
            max_grad_norm,
            ..
        } = cfg.ppo;
        let n = cfg.env.n_uavs;
        let units = cfg.env.episode_length * cfg.env.scenarios;
        let loss = cfg.ppo.loss();
        let mut stats = UpdateStats::default();
        let mut order = std::mem::take(&mut self.order);
        order.clear();
        order.extend(0..units);
        let profile = self.phases.is_some();
        let spans = live_spans(model, cfg.routing.reach());
        let mut clock = Instant::now();
        let mut p = Phases::default();
        if rollout.adj.is_empty() && model.arch().uses_graph() {
            let lists = &rollout.nbrs;
            self.mixing
                .compute(&lists.start, &lists.nbrs, n, model.config().alpha);
            if profile {
                p.gather += lap(&mut clock);
            }
        }
        for _ in 0..epochs {
            order.shuffle(minibatch_rng);
            let mut start = 0;
            for m in 0..minibatches {
                // Minibatch sizes differ by at most one unit when they do not divide evenly.
                let len = units / minibatches + usize::from(m < units % minibatches);
                self.mb.gather(rollout, &order[start..start + len], n);
                start += len;
                normalize_advantages(&self.mb.raw_advantages, &mut self.mb.advantages);
                if profile {
                    p.gather += lap(&mut clock);
                }
                let (policy, value_loss) = self.gradients(
                    model,
                    params,
                    rollout,
                    &loss,
                    cfg.routing.reach(),
                    objective,
                    profile,
                );
                stats.policy += policy;
                stats.value_loss += value_loss;
                stats.updates += 1;
                if profile {
                    p.chunks += lap(&mut clock);
                    for c in &self.chunks {
                        p.forward += c.seconds[0];
                        p.losses += c.seconds[1];
                        p.backward += c.seconds[2];
                    }
                }
                sum_chunks(&mut self.chunks, &spans);
                if profile {
                    p.reduce += lap(&mut clock);
                }
                apply_update(
                    model,
                    cfg.routing,
                    max_grad_norm,
                    &self.chunks[0].actor,
                    &self.chunks[0].critic,
                    &mut self.combined,
                    adam,
                    params,
                )?;
                if profile {
                    p.step += lap(&mut clock);
                }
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
        if let Some(all) = &mut self.phases {
            all.gather += p.gather;
            all.forward += p.forward;
            all.losses += p.losses;
            all.backward += p.backward;
            all.chunks += p.chunks;
            all.reduce += p.reduce;
            all.step += p.step;
        }
        Ok(stats)
    }

    /// Forward, losses and backward of every chunk of the minibatch, chunk `k` on thread
    /// `k % threads`; returns the minibatch's policy statistics and value loss, summed in chunk
    /// order.
    #[allow(clippy::too_many_arguments)]
    fn gradients(
        &mut self,
        model: &Model,
        params: &[f32],
        rollout: &RolloutBuffer,
        loss: &LossConfig,
        reach: SharedReach,
        objective: Objective,
        profile: bool,
    ) -> (PolicyStats, f64) {
        let (mb, mixing) = (&self.mb, &self.mixing);
        let per_chunk = mb.units.div_ceil(self.chunks.len());
        for (k, c) in self.chunks.iter_mut().enumerate() {
            c.units = (k * per_chunk).min(mb.units)..((k + 1) * per_chunk).min(mb.units);
        }
        let denom = mb.units * model.config().n_agents;
        let run = |c: &mut Chunk| {
            c.result = chunk_gradients(
                model, params, rollout, mb, mixing, c, denom, loss, reach, objective, profile,
            );
        };
        let t = self.threads.min(self.chunks.len());
        if t > 1 {
            let mut work: Vec<Vec<&mut Chunk>> = (0..t).map(|_| Vec::new()).collect();
            for (k, c) in self.chunks.iter_mut().enumerate() {
                work[k % t].push(c);
            }
            on_threads(work, |w| w.into_iter().for_each(&run));
        } else {
            self.chunks.iter_mut().for_each(run);
        }
        self.chunks
            .iter()
            .fold((PolicyStats::default(), 0.0), |(s, v), c| {
                (s + c.result.0, v + c.result.1)
            })
    }
}

/// The parameter spans each branch buffer (actor, critic) can hold a non-zero gradient in under
/// `reach`: the backward fills the rest with zeros, alike in every chunk, so the chunks' sum need
/// not visit them (adjacent tensors merged into one span).
fn live_spans(model: &Model, reach: SharedReach) -> [Vec<Range<usize>>; 2] {
    let mut spans: [Vec<Range<usize>>; 2] = [Vec::new(), Vec::new()];
    for t in model.layout().tensors() {
        let live = match t.owner {
            Owner::Actor => [true, false],
            Owner::Critic => [false, true],
            Owner::Shared => [reach.actor, reach.critic],
        };
        for (branch, on) in spans.iter_mut().zip(live) {
            let r = t.range();
            match branch.last_mut() {
                Some(last) if on && last.end == r.start => last.end = r.end,
                _ if on => branch.push(r),
                _ => {}
            }
        }
    }
    spans
}

/// Runs `work` on every part, each on its own thread (the first on this one), and returns when
/// all are done; a panic in a part is resumed here.
fn on_threads<P: Send>(parts: Vec<P>, work: impl Fn(P) + Sync) {
    let work = &work;
    std::thread::scope(|scope| {
        let mut parts = parts.into_iter();
        let first = parts.next();
        let handles: Vec<_> = parts.map(|p| scope.spawn(move || work(p))).collect();
        if let Some(p) = first {
            work(p);
        }
        for h in handles {
            h.join().unwrap_or_else(|p| std::panic::resume_unwind(p));
        }
    });
}

/// Adds every other non-empty chunk's branch buffers into the first chunk's, in chunk order
/// (each entry is `((g0 + g1) + g2) + ...`), over the live spans only, a block at a time so
/// that each entry is read and written once.
fn sum_chunks(chunks: &mut [Chunk], spans: &[Vec<Range<usize>>; 2]) {
    const BLOCK: usize = 512;
    let (first, rest) = chunks.split_at_mut(1);
    let first = &mut first[0];
    for (branch, spans) in spans.iter().enumerate() {
        let dst: &mut [f32] = if branch == 0 {
            &mut first.actor
        } else {
            &mut first.critic
        };
        for span in spans {
            let mut at = span.start;
            while at < span.end {
                let end = (at + BLOCK).min(span.end);
                for c in rest.iter().filter(|c| !c.units.is_empty()) {
                    let src: &[f32] = if branch == 0 { &c.actor } else { &c.critic };
                    add_into(&mut dst[at..end], &src[at..end]);
                }
                at = end;
            }
        }
    }
}

/// One chunk's share of the minibatch step: forward, the clipped surrogate with its entropy
/// bonus and the value loss (means over the whole minibatch, `denom` samples), and the backward
/// into the chunk's two branch buffers; `objective` may switch a loss off or add the
/// cross-entropy (whose value then joins `actor_loss`).
#[allow(clippy::too_many_arguments)]
fn chunk_gradients(
    model: &Model,
    params: &[f32],
    rollout: &RolloutBuffer,
    mb: &Minibatch,
    mixing: &ListMixing<f32>,
    c: &mut Chunk,
    denom: usize,
    loss: &LossConfig,
    reach: SharedReach,
    objective: Objective,
    profile: bool,
) -> (PolicyStats, f64) {
    let mut clock = profile.then(Instant::now);
    let mut mark = |k: usize, c: &mut Chunk| {
        if let Some(t) = &mut clock {
            c.seconds[k] = lap(t);
        }
    };
    if c.units.is_empty() {
        c.seconds = [0.0; 3];
        return (PolicyStats::default(), 0.0);
    }
    let cfg = model.config();
    let (n, dim) = (cfg.n_agents, cfg.obs_dim);
    let (steps, s) = (c.units.len(), c.units.start * n..c.units.end * n);
    let cols = s.len();
    let units = &mb.ids[c.units.clone()];
    let rows = model.id_rows();
    if rows > 0 && !rollout.ids.is_empty() {
        // The observations past their id one-hot, and the ids (at 1,000 UAVs 85 of 1,085
        // values per sample to copy).
        let (obs, ids) = model
            .obs_input_ids(&mut c.ws, steps)
            .expect("nn: id rows without an id input");
        let rest = dim - rows;
        for ((to, to_ids), &u) in obs
            .chunks_exact_mut(n * rest)
            .zip(ids.chunks_exact_mut(n))
            .zip(units)
        {
            let from = rollout.obs[u * n * dim..(u + 1) * n * dim].chunks_exact(dim);
            for (t, f) in to.chunks_exact_mut(rest).zip(from) {
                t.copy_from_slice(&f[rows..]);
            }
            to_ids.copy_from_slice(&rollout.ids[u * n..(u + 1) * n]);
        }
    } else {
        let obs = model.obs_input(&mut c.ws, steps);
        for (to, &u) in obs.chunks_exact_mut(n * dim).zip(units) {
            to.copy_from_slice(&rollout.obs[u * n * dim..(u + 1) * n * dim]);
        }
    }
    let adj = if mb.adj.is_empty() {
        Adjacency::Mixed { mixing, units }
    } else {
        Adjacency::Dense(&mb.adj[c.units.start * n * n..c.units.end * n * n])
    };
    c.dlogits.resize(N_ACTIONS * cols, 0.0);
    c.dvalues.resize(cols, 0.0);

    model.forward_filled(params, &mut c.ws, adj, steps);
    mark(0, c);
    let out = model.outputs(&c.ws);
    let dl = MatMut::from_column_major_slice_mut(&mut c.dlogits, N_ACTIONS, cols);
    let mask = (!mb.mask.is_empty()).then(|| &mb.mask[s.start * N_ACTIONS..s.end * N_ACTIONS]);
    let mut stats = policy_loss(
        out.logits,
        mask,
        &mb.actions[s.clone()],
        &mb.logp[s.clone()],
        &mb.advantages[s.clone()],
        denom,
        loss,
        dl,
    );
    let value_loss = value_loss(out.values, &mb.targets[s.clone()], denom, &mut c.dvalues);
    if !objective.surrogate {
        c.dlogits.fill(0.0);
        stats.actor_loss = 0.0;
    }
    if objective.ce_weight > 0.0 {
        let dl = MatMut::from_column_major_slice_mut(&mut c.dlogits, N_ACTIONS, cols);
        let ce = cross_entropy(
            out.logits,
            mask,
            &mb.labels[s],
            denom,
            objective.ce_weight,
            dl,
        );
        stats.actor_loss += objective.ce_weight * ce;
    }
    if !objective.value {
        c.dvalues.fill(0.0);
    }
    mark(1, c);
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
    mark(2, c);
    (stats, value_loss)
}

/// The optimiser step of docs/scenario.md §3 from the two branch buffers of a minibatch: each
/// buffer is clipped to `max_norm` over the parameters it updates under `routing`, the routing
/// picks which buffer (or the sum) updates the shared parameters, and Adam applies the result.
/// Bit for bit [`clip_and_combine`] followed by [`Adam::step`] (the reference, in tests), in two
/// passes instead of four: the clipping factors are applied while routing into `combined`, the
/// branch buffers are read, not clipped in place. The actor buffer never reaches the shared
/// parameters under `Routing::Critic`. A non-finite gradient (seen as a non-finite norm) is an
/// error naming its first tensor, and nothing is applied.
#[allow(clippy::too_many_arguments)]
pub fn apply_update(
    model: &Model,
    routing: Routing,
    max_norm: f64,
    actor: &[f32],
    critic: &[f32],
    combined: &mut [f32],
    adam: &mut Adam<f32>,
    params: &mut [f32],
) -> Result<GradNorms> {
    let layout = model.layout();
    let norms = GradNorms {
        actor: grad_norm(layout, actor, routing.actor_owners()),
        critic: grad_norm(layout, critic, routing.critic_owners()),
    };
    for (branch, norm, grads) in [
        ("actor", norms.actor, actor),
        ("critic", norms.critic, critic),
    ] {
        if !norm.is_finite() {
            let t = first_non_finite(model, grads).unwrap_or("a tensor");
            return Err(Error::Diverged(format!(
                "non-finite gradient of the {branch} loss in {t}"
            )));
        }
    }
    // clip_grad_norm's factor where it binds, else 1: x * 1 is x, bit for bit, for every
    // value that gets here (the norms are finite, so are the entries they cover).
    let factor = |norm: f64| clip_factor(norm, max_norm).map_or(1.0, f32::from_f64);
    let scales = [factor(norms.actor), factor(norms.critic)];
    clip_combine(layout, routing, actor, critic, scales, combined);
    adam.step(params, combined);
    Ok(norms)
}

/// Writes into `out` what [`clip_and_combine`] writes there: each branch's entry times its
/// clipping factor (`scales`, actor then critic; 1 where the clip does not bind), routed as
/// [`combine`] routes.
fn clip_combine(
    layout: &ParamLayout,
    routing: Routing,
    actor: &[f32],
    critic: &[f32],
    [sa, sc]: [f32; 2],
    out: &mut [f32],
) {
    assert!(
        [actor.len(), critic.len(), out.len()] == [layout.len(); 3],
        "ppo: gradient buffers do not match the layout"
    );
    for t in layout.tensors() {
        let r = t.range();
        let (a, c, out) = (&actor[r.clone()], &critic[r.clone()], &mut out[r]);
        match (t.owner, routing) {
            (Owner::Actor, _) | (Owner::Shared, Routing::Actor) => scale_into(out, a, sa),
            (Owner::Critic, _) | (Owner::Shared, Routing::Critic) => scale_into(out, c, sc),
            (Owner::Shared, Routing::Both) => scale_add_into(out, a, sa, c, sc),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::{AdamConfig, Arch, ModelConfig};
    use crate::ppo::clip_and_combine;
    use rand::{RngExt, SeedableRng};

    /// Chunk buffers as a backward leaves them: values on the live spans (of magnitude
    /// `scale`), zeros elsewhere; chunk `stale` holds garbage everywhere and no units, as a
    /// chunk of a short minibatch does.
    fn chunks(m: &Model, reach: SharedReach, scale: f32, stale: usize, seed: u64) -> Vec<Chunk> {
        let spans = live_spans(m, reach);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut up = Updater::new(m, 5, 1);
        for (k, c) in up.chunks.iter_mut().enumerate() {
            c.units = if k == stale { 0..0 } else { k..k + 1 };
            for (branch, buf) in [&mut c.actor, &mut c.critic].into_iter().enumerate() {
                for (i, g) in buf.iter_mut().enumerate() {
                    let live = spans[branch].iter().any(|s| s.contains(&i));
                    *g = if live || k == stale {
                        scale * (rng.random::<f32>() - 0.5)
                    } else {
                        0.0
                    };
                }
            }
        }
        up.chunks
    }

    fn bits(x: &[f32]) -> Vec<u32> {
        x.iter().map(|v| v.to_bits()).collect()
    }

    // The chunk sum, clipping, routing and Adam step of a minibatch against the plain
    // composition of their definitions (each entry summed in chunk order, `clip_and_combine`,
    // `Adam::step`): the same bits for every routing, with the clip binding or not, over two
    // steps (so that Adam's moments are not zero).
    #[test]
    fn the_minibatch_step_is_the_reference_bit_for_bit() {
        for arch in [Arch::GcnShared, Arch::MlpGlobal] {
            let m = Model::new(ModelConfig {
                arch,
                ..ModelConfig::default()
            })
            .unwrap();
            let n = m.layout().len();
            let params = m
                .init_params::<f32, _>(&mut ChaCha8Rng::seed_from_u64(1))
                .values;
            for routing in [Routing::Critic, Routing::Both, Routing::Actor] {
                for scale in [1e-4, 30.0] {
                    let what = format!("{arch} {routing} x{scale}");
                    let spans = live_spans(&m, routing.reach());
                    let (mut p_ref, mut adam_ref) =
                        (params.clone(), Adam::new(n, AdamConfig::default()));
                    let (mut p, mut adam) = (params.clone(), Adam::new(n, AdamConfig::default()));
                    let mut combined = vec![0.0f32; n];
                    for (stale, seed) in [(3, 7), (4, 8)] {
                        let mut step = chunks(&m, routing.reach(), scale, stale, seed);
                        let (mut a, mut c) = (vec![0.0f32; n], vec![0.0f32; n]);
                        for ch in step.iter().filter(|c| !c.units.is_empty()) {
                            for i in 0..n {
                                a[i] += ch.actor[i];
                                c[i] += ch.critic[i];
                            }
                        }
                        let mut out = vec![0.0f32; n];
                        let want =
                            clip_and_combine(m.layout(), routing, 0.5, &mut a, &mut c, &mut out);
                        adam_ref.step(&mut p_ref, &out);

                        sum_chunks(&mut step, &spans);
                        let got = apply_update(
                            &m,
                            routing,
                            0.5,
                            &step[0].actor,
                            &step[0].critic,
                            &mut combined,
                            &mut adam,
                            &mut p,
                        )
                        .unwrap();
                        assert_eq!(got, want, "{what}: norms");
                        assert!(
                            bits(&combined) == bits(&out),
                            "{what}: applied gradients differ"
                        );
                    }
                    assert!(bits(&p) == bits(&p_ref), "{what}: parameters differ");
                    assert!(
                        bits(&adam.m) == bits(&adam_ref.m),
                        "{what}: first moments differ"
                    );
                    assert!(
                        bits(&adam.v) == bits(&adam_ref.v),
                        "{what}: second moments differ"
                    );
                    assert_eq!(adam.t, 2);
                }
            }
        }
    }

    #[test]
    fn a_non_finite_gradient_applies_nothing() {
        let m = Model::new(ModelConfig::default()).unwrap();
        let n = m.layout().len();
        let p0 = m
            .init_params::<f32, _>(&mut ChaCha8Rng::seed_from_u64(1))
            .values;
        let (a, mut c) = (vec![0.1f32; n], vec![0.1f32; n]);
        c[n - 1] = f32::NAN;
        let (mut p, mut adam) = (p0.clone(), Adam::new(n, AdamConfig::default()));
        let mut combined = vec![0.0f32; n];
        let err = apply_update(
            &m,
            Routing::Critic,
            0.5,
            &a,
            &c,
            &mut combined,
            &mut adam,
            &mut p,
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("critic"), "{err}");
        assert_eq!((p == p0, adam.t), (true, 0));
    }
}
