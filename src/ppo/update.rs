//! The PPO update (Algorithm 1, "update"; docs/scenario.md §3), in the order CleanRL's `ppo.py`
//! reads: for every epoch, shuffle the rollout's time steps; for every minibatch of whole time
//! steps, normalise its advantages, run the network forward, take the clipped-surrogate and value
//! losses, back-propagate each into its own branch buffer, clip each branch, route the shared
//! backbone's gradient, and step Adam.
//!
//! A minibatch is always split into `ppo.chunks` chunks of whole time steps (a fixed part of the
//! configuration), whatever the thread count; each chunk's losses divide by the whole
//! minibatch's size, the chunks run on any number of threads, and their gradients are summed in
//! chunk order, so the update's bits do not depend on the threads. The threads are started once
//! per update (`with_crew`) and take each minibatch's chunks from a common pool, whoever is
//! free taking the next, then share its optimiser step: the chunk sum and Adam split over
//! parameter ranges, the two gradient norms side by side (element-wise work, and each norm on
//! one thread, so the bits stay). A thread kept off its core by another process delays nothing:
//! the caller finishes the pool without it.

use super::loss::{LossConfig, PolicyStats, cross_entropy, mask_loss, policy_loss, value_loss};
use super::rollout::{RolloutBuffer, add_prior};
use super::routing::{GradNorms, Routing};
#[cfg(doc)]
use super::routing::{clip_and_combine, combine};
use super::trainer::first_non_finite;
use super::{PpoConfig, TrainConfig};
use crate::error::{Error, Result};
use crate::nn::adam::AdamStep;
use crate::nn::kernels::{add_into, scale_add_into, scale_into};
use crate::nn::{
    Adam, Adjacency, Grads, ListMixing, Model, N_ACTIONS, Owner, ParamLayout, Params, Scalar,
    SharedReach, Workspace, clip_factor, grad_norm,
};
use faer::{MatMut, MatRef};
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use std::any::Any;
use std::ops::{Deref, Range};
use std::panic::AssertUnwindSafe;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Mutex, MutexGuard, PoisonError, RwLock, RwLockReadGuard, RwLockWriteGuard};
use std::time::Instant;

/// The most chunks a minibatch may be split into (`ppo.chunks`): each holds two gradient
/// buffers the size of the network.
pub const MAX_CHUNKS: usize = 256;

/// The parameters a thread of the optimiser step takes at a time: taking one costs a lock, and
/// with several per thread the threads finish together.
const PIECE: usize = 4096;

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
    /// The weight of the auxiliary mask loss (`ppo.mask_loss_coef`; 0: none), added to the
    /// actor's loss while the surrogate trains it.
    pub mask_weight: f64,
}

impl Objective {
    /// The paper's update: `ppo.epochs` of both PPO losses, no cross-entropy.
    pub fn ppo(cfg: &PpoConfig) -> Self {
        Objective {
            epochs: cfg.epochs,
            surrogate: true,
            value: true,
            ce_weight: 0.0,
            mask_weight: cfg.mask_loss_coef,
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
    prior: Vec<f32>,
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
        self.prior.clear();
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
            if !r.prior.is_empty() {
                let k = N_ACTIONS;
                self.prior
                    .extend_from_slice(&r.prior[u * n * k..(u + 1) * n * k]);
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
    /// The reach whose unwritten entries `actor` and `critic` hold as 0 (see
    /// `chunk_gradients`); `None` before the first backward.
    zeroed_for: Option<SharedReach>,
    /// A residual policy's logits, the network's plus the rollout's prior term.
    logits: Vec<f32>,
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
            zeroed_for: None,
            logits: Vec::new(),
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
        // The minibatch, the parameters and the chunks are shared with the crew for the whole
        // update; the phases take turns (this thread writes between the chunk sections, the
        // crew reads or works on its own chunks during them), so no lock is ever contended.
        let t = self.threads.min(self.chunks.len());
        let chunks: Vec<Mutex<Chunk>> = std::mem::take(&mut self.chunks)
            .into_iter()
            .map(Mutex::new)
            .collect();
        let mb = RwLock::new(std::mem::take(&mut self.mb));
        let params = RwLock::new(params);
        let (mixing, reach) = (&self.mixing, cfg.routing.reach());
        // A chunk section: each thread takes the next chunk not taken yet (the pool of this
        // minibatch, `next`), so that whoever is free works; each chunk's result is its own.
        let next = AtomicUsize::new(0);
        let work = || {
            let (mb, params) = (read(&mb), read(&params));
            let denom = mb.units * model.config().n_agents;
            while let Some(c) = chunks.get(next.fetch_add(1, Ordering::Relaxed)) {
                let c = &mut *lock(c);
                c.result = chunk_gradients(
                    model, &params, rollout, &mb, mixing, c, denom, &loss, reach, objective,
                    profile,
                );
            }
        };
        let combined = &mut self.combined;
        let result = with_crew(t, |run| -> Result<()> {
            for _ in 0..epochs {
                order.shuffle(minibatch_rng);
                let mut start = 0;
                for m in 0..minibatches {
                    // Minibatch sizes differ by at most one unit when they do not divide evenly.
                    let len = units / minibatches + usize::from(m < units % minibatches);
                    {
                        let mut mb = write(&mb);
                        let mb = &mut *mb;
                        mb.gather(rollout, &order[start..start + len], n);
                        normalize_advantages(&mb.raw_advantages, &mut mb.advantages);
                        let per_chunk = mb.units.div_ceil(chunks.len());
                        for (k, c) in chunks.iter().enumerate() {
                            lock(c).units =
                                (k * per_chunk).min(mb.units)..((k + 1) * per_chunk).min(mb.units);
                        }
                    }
                    start += len;
                    if profile {
                        p.gather += lap(&mut clock);
                    }
                    next.store(0, Ordering::Relaxed);
                    run(&work);
                    let mut all: Vec<MutexGuard<'_, Chunk>> = chunks.iter().map(lock).collect();
                    // The minibatch's policy statistics and value loss, summed in chunk order.
                    let (policy, value_loss) =
                        all.iter().fold((PolicyStats::default(), 0.0), |(s, v), c| {
                            (s + c.result.0, v + c.result.1)
                        });
                    stats.policy += policy;
                    stats.value_loss += value_loss;
                    stats.updates += 1;
                    if profile {
                        p.chunks += lap(&mut clock);
                        for c in &all {
                            p.forward += c.seconds[0];
                            p.losses += c.seconds[1];
                            p.backward += c.seconds[2];
                        }
                    }
                    let (first, rest) = all.split_at_mut(1);
                    let first = &mut *first[0];
                    sum_chunks(run, first, rest, &spans);
                    if profile {
                        p.reduce += lap(&mut clock);
                    }
                    crew_step(
                        run,
                        model,
                        cfg.routing,
                        max_grad_norm,
                        &first.actor,
                        &first.critic,
                        combined,
                        adam,
                        &mut write(&params),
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
            Ok(())
        });
        self.chunks = chunks
            .into_iter()
            .map(|c| c.into_inner().unwrap_or_else(PoisonError::into_inner))
            .collect();
        self.mb = mb.into_inner().unwrap_or_else(PoisonError::into_inner);
        self.order = order;
        result?;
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
}

/// The lock's value; a lock poisoned by a panic elsewhere (which is resumed on this thread by
/// [`with_crew`]) is taken as it is.
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

fn read<T>(l: &RwLock<T>) -> RwLockReadGuard<'_, T> {
    l.read().unwrap_or_else(PoisonError::into_inner)
}

fn write<T>(l: &RwLock<T>) -> RwLockWriteGuard<'_, T> {
    l.write().unwrap_or_else(PoisonError::into_inner)
}

/// The function [`with_crew`] gives its body: `run(work)` calls `work` on this thread and on
/// every crew thread that arrives while this one is still at it, and returns when this one is
/// done and no other is inside. `work` must therefore take its share of a pool the calls have in
/// common (a queue of chunks or parameter pieces) and return when the pool is empty: this
/// thread alone can finish it, and a thread that arrives after that does nothing.
type Run<'r> = &'r dyn Fn(&(dyn Fn() + Sync));

/// A call's task as the crew's threads see it (its lifetime erased by [`Crew::run`], which does
/// not return while a thread may still call it).
type Task = &'static (dyn Fn() + Sync);

/// Runs `body` with a [`Run`]: each call runs its task on this thread and on the `t - 1` threads
/// started once for the whole body (not once per call: a thread's start and join cost tens of
/// microseconds, and an update makes 160 such calls), as many of them as arrive in time. Between
/// calls they wait spinning briefly, then yielding. A thread the scheduler keeps off its core
/// (another process competes for it) delays nobody: the caller finishes the pool and moves on
/// without it. A panic in any thread's call is resumed here after the call; when `body`
/// returns or unwinds, the threads stop.
fn with_crew<R>(t: usize, body: impl FnOnce(Run<'_>) -> R) -> R {
    if t <= 1 {
        return body(&|work| work());
    }
    let crew = Crew {
        // Spinning only pays where every thread has a core of its own.
        spins: if t <= std::thread::available_parallelism().map_or(1, |c| c.get()) {
            1 << 14
        } else {
            0
        },
        ..Crew::default()
    };
    std::thread::scope(|scope| {
        let _stop = StopOnDrop(&crew);
        for _ in 1..t {
            let crew = &crew;
            scope.spawn(move || crew.serve());
        }
        body(&|work| crew.run(work))
    })
}

/// [`Crew::state`] once the caller has closed a call: no thread may join it any more.
const CLOSED: usize = 1;
/// What each thread inside the current call adds to [`Crew::state`].
const INSIDE: usize = 2;

/// The signals between [`with_crew`]'s caller and its threads.
#[derive(Default)]
struct Crew {
    /// Calls so far: a thread tries to join a call when this moves past the last it saw.
    go: AtomicUsize,
    /// [`CLOSED`] plus [`INSIDE`] times the threads inside the current call. A thread joins
    /// only while the call is open (one compare-and-swap); the caller closes it only when
    /// nobody is inside (another), so no thread touches a call's task after `run` returned.
    state: AtomicUsize,
    quit: AtomicBool,
    /// The current call's task; `None` between calls.
    task: Mutex<Option<Task>>,
    panic: Mutex<Option<Box<dyn Any + Send>>>,
    spins: u32,
}

impl Crew {
    fn wait(&self, ready: impl Fn() -> bool) {
        let mut spins = 0;
        while !ready() {
            if spins < self.spins {
                std::hint::spin_loop();
                spins += 1;
            } else {
                std::thread::yield_now();
            }
        }
    }

    fn serve(&self) {
        let mut seen = 0;
        loop {
            self.wait(|| {
                self.go.load(Ordering::Acquire) != seen || self.quit.load(Ordering::Acquire)
            });
            if self.quit.load(Ordering::Acquire) {
                return;
            }
            seen = self.go.load(Ordering::Acquire);
            // Join whichever call is open now (a late thread may have missed some: it never
            // runs a finished call's task, whose pool would be empty anyway).
            let mut s = self.state.load(Ordering::Acquire);
            let joined = loop {
                if s & CLOSED != 0 {
                    break false;
                }
                match self.state.compare_exchange_weak(
                    s,
                    s + INSIDE,
                    Ordering::AcqRel,
                    Ordering::Acquire,
                ) {
                    Ok(_) => break true,
                    Err(now) => s = now,
                }
            };
            if !joined {
                continue;
            }
            // Set before the call opened, cleared only after it closed.
            let task = *lock(&self.task);
            if let Some(work) = task
                && let Err(p) = std::panic::catch_unwind(AssertUnwindSafe(work))
            {
                lock(&self.panic).get_or_insert(p);
            }
            self.state.fetch_sub(INSIDE, Ordering::Release);
        }
    }

    fn run(&self, work: &(dyn Fn() + Sync)) {
        // SAFETY: only the lifetime changes. A thread calls the task only from inside the call
        // (between its join and its leave); this returns only after closing the call, which
        // takes nobody being inside and lets nobody in after (also when `work` panics here:
        // that is caught), so no call of the task outlives `work`.
        let task = unsafe { std::mem::transmute::<&(dyn Fn() + Sync), Task>(work) };
        *lock(&self.task) = Some(task);
        // The last call is closed and empty: open this one.
        self.state.store(0, Ordering::Release);
        self.go.fetch_add(1, Ordering::Release);
        let mine = std::panic::catch_unwind(AssertUnwindSafe(work));
        self.wait(|| {
            self.state
                .compare_exchange(0, CLOSED, Ordering::AcqRel, Ordering::Acquire)
                .is_ok()
        });
        *lock(&self.task) = None;
        if let Some(p) = lock(&self.panic).take() {
            std::panic::resume_unwind(p);
        }
        if let Err(p) = mine {
            std::panic::resume_unwind(p);
        }
    }
}

/// Tells the crew's threads to stop, however its scope is left.
struct StopOnDrop<'a>(&'a Crew);

impl Drop for StopOnDrop<'_> {
    fn drop(&mut self) {
        self.0.quit.store(true, Ordering::Release);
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

/// Adds the branch buffers of every non-empty chunk of `rest` into `first`'s, in chunk order
/// (each entry is `((g0 + g1) + g2) + ...`), over the live spans only, a block at a time so
/// that each entry is read and written once. The threads of `run` take [`PIECE`]s of the
/// parameters in turn; an entry's sum is the same whichever thread makes it.
fn sum_chunks<C: Deref<Target = Chunk> + Sync>(
    run: Run<'_>,
    first: &mut Chunk,
    rest: &[C],
    spans: &[Vec<Range<usize>>; 2],
) {
    const BLOCK: usize = 512;
    let pieces = Mutex::new(
        first
            .actor
            .chunks_mut(PIECE)
            .zip(first.critic.chunks_mut(PIECE))
            .enumerate(),
    );
    run(&|| {
        loop {
            let next = lock(&pieces).next();
            let Some((k, (actor, critic))) = next else {
                return;
            };
            let piece = k * PIECE..k * PIECE + actor.len();
            for (branch, dst) in [actor, critic].into_iter().enumerate() {
                for span in &spans[branch] {
                    let (mut at, end) = (span.start.max(piece.start), span.end.min(piece.end));
                    while at < end {
                        let to = (at + BLOCK).min(end);
                        let dst = &mut dst[at - piece.start..to - piece.start];
                        for c in rest.iter().filter(|c| !c.units.is_empty()) {
                            let src: &[f32] = if branch == 0 { &c.actor } else { &c.critic };
                            add_into(dst, &src[at..to]);
                        }
                        at = to;
                    }
                }
            }
        }
    });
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
        for ((to, to_ids), &u) in obs
            .chunks_exact_mut(n * (dim - rows))
            .zip(ids.chunks_exact_mut(n))
            .zip(units)
        {
            let (from, from_ids) = (u * n * dim..(u + 1) * n * dim, u * n..(u + 1) * n);
            model.copy_obs_ids(&rollout.obs[from], &rollout.ids[from_ids], to, to_ids);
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
    // A residual policy's logits are z + beta log pi_h; the prior is a constant, so the
    // gradient w.r.t. the sum is the gradient w.r.t. z.
    let logits = if mb.prior.is_empty() {
        out.logits
    } else {
        let prior = &mb.prior[s.start * N_ACTIONS..s.end * N_ACTIONS];
        add_prior(out.logits, prior, &mut c.logits)
    };
    let dl = MatMut::from_column_major_slice_mut(&mut c.dlogits, N_ACTIONS, cols);
    let mask = (!mb.mask.is_empty()).then(|| &mb.mask[s.start * N_ACTIONS..s.end * N_ACTIONS]);
    let mut stats = policy_loss(
        logits,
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
        let ce = cross_entropy(logits, mask, &mb.labels[s], denom, objective.ce_weight, dl);
        stats.actor_loss += objective.ce_weight * ce;
    }
    if let (true, true, Some(m)) = (objective.surrogate, objective.mask_weight > 0.0, mask) {
        let dl = MatMut::from_column_major_slice_mut(&mut c.dlogits, N_ACTIONS, cols);
        let ml = mask_loss(logits, m, denom, objective.mask_weight, dl);
        stats.mask_loss += ml;
        stats.actor_loss += objective.mask_weight * ml;
    }
    if !objective.value {
        c.dvalues.fill(0.0);
    }
    mark(1, c);
    let dl = MatRef::from_column_major_slice(&c.dlogits, N_ACTIONS, cols);
    // The entries a backward under `reach` does not write are 0 in the branch buffers once set
    // (nothing else writes there: the chunk sum and the step only read them, and the sum skips
    // them), so they are set once, not on every call; a new reach sets them again.
    if c.zeroed_for != Some(reach) {
        model.zero_unreached(reach, &mut c.actor, &mut c.critic);
        c.zeroed_for = Some(reach);
    }
    model.backward_reached(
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
    // The update's own step on a crew of one (no thread is started): one code path for both.
    with_crew(1, |run| {
        crew_step(
            run, model, routing, max_norm, actor, critic, combined, adam, params,
        )
    })
}

/// [`apply_update`] on the threads of `run`: the two norms side by side (each on one thread,
/// as [`grad_norm`] takes it), then routing, clipping and Adam a [`PIECE`] of the parameters at
/// a time (all element-wise, so the bits do not depend on the threads).
#[allow(clippy::too_many_arguments)]
fn crew_step(
    run: Run<'_>,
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
    let n = layout.len();
    assert!(
        [combined.len(), params.len(), adam.m.len(), adam.v.len()] == [n; 4],
        "ppo: optimiser buffers do not match the layout"
    );
    // The longer norm is taken first, so that the other thread's shorter one ends no later.
    let live = |owners: &[Owner]| -> usize {
        let tensors = layout.tensors().iter();
        tensors
            .filter(|t| owners.contains(&t.owner))
            .map(|t| t.len())
            .sum()
    };
    let (a, c) = (routing.actor_owners(), routing.critic_owners());
    let mut branches = [(0, actor, a), (1, critic, c)];
    if live(a) < live(c) {
        branches.swap(0, 1);
    }
    let branches = Mutex::new(branches.into_iter());
    let found = Mutex::new([0.0f64; 2]);
    run(&|| {
        loop {
            let next = lock(&branches).next();
            let Some((b, grads, owners)) = next else {
                return;
            };
            let norm = grad_norm(layout, grads, owners);
            lock(&found)[b] = norm;
        }
    });
    let [actor_norm, critic_norm] = *lock(&found);
    let norms = GradNorms {
        actor: actor_norm,
        critic: critic_norm,
    };
    let scales = clip_scales(model, norms, max_norm, actor, critic)?;
    let (step, m, v): (AdamStep<f32>, _, _) = adam.begin_step();
    let pieces = Mutex::new(
        params
            .chunks_mut(PIECE)
            .zip(m.chunks_mut(PIECE))
            .zip(v.chunks_mut(PIECE))
            .zip(combined.chunks_mut(PIECE))
            .enumerate(),
    );
    run(&|| {
        loop {
            let next = lock(&pieces).next();
            let Some((k, (((p, m), v), out))) = next else {
                return;
            };
            clip_combine(layout, routing, actor, critic, scales, k * PIECE, out);
            step.apply(p, out, m, v);
        }
    });
    Ok(norms)
}

/// Each branch's clipping factor (actor, critic) for gradients of `norms`, or the error of a
/// non-finite norm, naming the first non-finite tensor.
fn clip_scales(
    model: &Model,
    norms: GradNorms,
    max_norm: f64,
    actor: &[f32],
    critic: &[f32],
) -> Result<[f32; 2]> {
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
    Ok([factor(norms.actor), factor(norms.critic)])
}

/// Writes into `out`, the parameters from `at` on, what [`clip_and_combine`] writes there:
/// each branch's entry times its clipping factor (`scales`, actor then critic; 1 where the clip
/// does not bind), routed as [`combine`] routes.
#[allow(clippy::too_many_arguments)]
fn clip_combine(
    layout: &ParamLayout,
    routing: Routing,
    actor: &[f32],
    critic: &[f32],
    [sa, sc]: [f32; 2],
    at: usize,
    out: &mut [f32],
) {
    assert!(
        [actor.len(), critic.len()] == [layout.len(); 2] && at + out.len() <= layout.len(),
        "ppo: gradient buffers do not match the layout"
    );
    let piece = at..at + out.len();
    for t in layout.tensors() {
        let r = t.range();
        let r = r.start.max(piece.start)..r.end.min(piece.end);
        if r.is_empty() {
            continue;
        }
        let out = &mut out[r.start - at..r.end - at];
        let (a, c) = (&actor[r.clone()], &critic[r]);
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

    // The chunk sum, clipping, routing and Adam step of a minibatch, by `apply_update` (threads
    // 0 below) and by `crew_step` on 1, 2 and 3 threads, against the plain composition of their
    // definitions (each entry summed in chunk order, `clip_and_combine`, `Adam::step`): the same
    // bits for every routing, with the clip binding or not, over two steps (so that Adam's
    // moments are not zero).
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
            for (routing, scale, threads) in [Routing::Critic, Routing::Both, Routing::Actor]
                .into_iter()
                .flat_map(|r| [1e-4, 30.0].map(|s| (r, s)))
                .flat_map(|(r, s)| [0, 1, 2, 3].map(|t| (r, s, t)))
            {
                let what = format!("{arch} {routing} x{scale}, {threads} threads");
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
                    let want = clip_and_combine(m.layout(), routing, 0.5, &mut a, &mut c, &mut out);
                    adam_ref.step(&mut p_ref, &out);

                    let (first, rest) = step.split_at_mut(1);
                    let (first, rest) = (&mut first[0], rest.iter().collect::<Vec<_>>());
                    let got = with_crew(threads.max(1), |run| {
                        sum_chunks(run, first, &rest, &spans);
                        let (a, c) = (&first.actor, &first.critic);
                        let (combined, adam, p) = (&mut combined, &mut adam, &mut p);
                        if threads == 0 {
                            apply_update(&m, routing, 0.5, a, c, combined, adam, p)
                        } else {
                            crew_step(run, &m, routing, 0.5, a, c, combined, adam, p)
                        }
                    })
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

    #[test]
    fn a_non_finite_gradient_applies_nothing() {
        let m = Model::new(ModelConfig::default()).unwrap();
        let n = m.layout().len();
        let p0 = m
            .init_params::<f32, _>(&mut ChaCha8Rng::seed_from_u64(1))
            .values;
        let (a, mut c) = (vec![0.1f32; n], vec![0.1f32; n]);
        c[n - 1] = f32::NAN;
        // `apply_update`, then `crew_step` on 1 and 2 threads.
        for threads in [0, 1, 2] {
            let (mut p, mut adam) = (p0.clone(), Adam::new(n, AdamConfig::default()));
            let mut combined = vec![0.0f32; n];
            let (combined, adam_, p_) = (&mut combined, &mut adam, &mut p);
            let r = Routing::Critic;
            let err = with_crew(threads.max(1), |run| {
                if threads == 0 {
                    apply_update(&m, r, 0.5, &a, &c, combined, adam_, p_)
                } else {
                    crew_step(run, &m, r, 0.5, &a, &c, combined, adam_, p_)
                }
            })
            .unwrap_err()
            .to_string();
            assert!(err.contains("critic"), "{threads} threads: {err}");
            assert_eq!((p == p0, adam.t), (true, 0), "{threads} threads");
        }
    }
    #[test]
    fn the_crew_takes_every_item_of_a_pool_once_per_call_and_resumes_a_panic() {
        // 1, 2, 3 and 8 threads (more than this machine's cores: no spinning, so threads often
        // arrive late or not at all), 200 calls of a 64-item pool: every item is taken exactly
        // once per call, whoever takes it, and its write is seen by the caller after the call;
        // a panic on any thread reaches the caller after the call, and the crew's threads stop
        // (the scope returns).
        const ITEMS: usize = 64;
        for t in [1, 2, 3, 8] {
            let next = AtomicUsize::new(0);
            let slots: Vec<Mutex<usize>> = (0..ITEMS).map(|_| Mutex::new(0)).collect();
            let takers = Mutex::new(std::collections::HashSet::new());
            let work = || {
                loop {
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    let Some(slot) = slots.get(k) else { return };
                    *lock(slot) += k + 1;
                    lock(&takers).insert(std::thread::current().id());
                }
            };
            // Another task between the calls of `work`, on a pool of its own.
            let other = AtomicUsize::new(0);
            let done = AtomicUsize::new(0);
            let all_seen = with_crew(t, |run| {
                (1..=200).all(|call| {
                    next.store(0, Ordering::Relaxed);
                    run(&work);
                    let seen = (0..ITEMS).all(|k| *lock(&slots[k]) == call * (k + 1));
                    other.store(0, Ordering::Relaxed);
                    run(&|| {
                        while other.fetch_add(1, Ordering::Relaxed) < ITEMS {
                            done.fetch_add(1, Ordering::Relaxed);
                        }
                    });
                    seen && done.load(Ordering::Relaxed) == call * ITEMS
                })
            });
            assert!(
                all_seen,
                "{t} threads: an item was missed, repeated or not seen"
            );
            assert!(lock(&takers).len() <= t, "{t} threads");
            for bad in [0, ITEMS - 1] {
                let calls = AtomicUsize::new(0);
                let next = AtomicUsize::new(0);
                let work = || {
                    while let k @ 0..ITEMS = next.fetch_add(1, Ordering::Relaxed) {
                        if k == bad && calls.load(Ordering::Relaxed) == 3 {
                            panic!("item {k} fails");
                        }
                    }
                };
                let caught = std::panic::catch_unwind(AssertUnwindSafe(|| {
                    with_crew(t, |run| {
                        for _ in 0..10 {
                            next.store(0, Ordering::Relaxed);
                            run(&work);
                            calls.fetch_add(1, Ordering::Relaxed);
                        }
                    })
                }));
                let msg = caught.expect_err("the panic reaches the caller");
                assert_eq!(
                    msg.downcast_ref::<String>().unwrap(),
                    &format!("item {bad} fails")
                );
                assert_eq!(calls.load(Ordering::Relaxed), 3, "{t} threads");
            }
            // Leaving the body early (an error) stops the crew too.
            let r: std::result::Result<(), ()> = with_crew(t, |run| {
                run(&|| {});
                Err(())
            });
            assert!(r.is_err());
        }
    }
}
