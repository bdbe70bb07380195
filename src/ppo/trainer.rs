//! One training run's state and its iteration, top to bottom like Algorithm 1 of the paper:
//! rollout -> GAE -> value targets -> epochs of minibatch updates -> log.

use super::{TrainConfig, ValueNorm, gae};
use crate::env::{EpisodeMetrics, VecEnv, VecStep};
use crate::error::{Error, Result};
use crate::nn::{
    Adam, GradNorms, Grads, LossConfig, Model, ModelConfig, N_ACTIONS, Params, PolicyStats,
    Routing, Workspace, clip_and_combine, policy_loss, sample, value_loss,
};
use crate::policy::mean_metrics;
use crate::rng::{self, Stream};
use faer::MatMut;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Everything that determines the rest of a run (SPEC 4): resuming from it continues the run
/// bit for bit. Wall times are deliberately absent, so that checkpoint bytes are reproducible.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Checkpoint {
    /// The run's configuration.
    pub config: TrainConfig,
    /// Iterations completed.
    pub iteration: u64,
    /// The network's parameters (the layout follows from `config`).
    pub params: Vec<f32>,
    /// Adam moments and step count.
    pub adam: Adam<f32>,
    /// Running return statistics.
    pub value_norm: ValueNorm,
    /// The action-sampling stream.
    pub action_rng: ChaCha8Rng,
    /// The minibatch-shuffle stream.
    pub minibatch_rng: ChaCha8Rng,
    /// Each scenario's placement stream.
    pub scenario_rngs: Vec<ChaCha8Rng>,
}

impl Checkpoint {
    /// The network the parameters belong to, after checking that the checkpoint is
    /// consistent with its own configuration (a decodable but edited file is refused here).
    pub fn model(&self) -> Result<Model> {
        self.config
            .validate()
            .map_err(|e| Error::Checkpoint(format!("holds an invalid config: {e}")))?;
        let model = model_for(&self.config)?;
        let n = model.n_params();
        if self.params.len() != n || self.adam.m.len() != n || self.adam.v.len() != n {
            return Err(Error::Checkpoint(format!(
                "holds {} parameters, {} needs {n}",
                self.params.len(),
                self.config.arch
            )));
        }
        if self.iteration > self.config.ppo.iterations as u64 {
            return Err(Error::Checkpoint(format!(
                "at iteration {} beyond its configured {}",
                self.iteration, self.config.ppo.iterations
            )));
        }
        if self.scenario_rngs.len() != self.config.env.scenarios {
            return Err(Error::Checkpoint(format!(
                "holds {} scenario streams for {} scenarios",
                self.scenario_rngs.len(),
                self.config.env.scenarios
            )));
        }
        Ok(model)
    }
}

/// What one iteration reports (the columns of `metrics.csv`, SPEC 3, plus wall times).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct IterationLog {
    /// Iterations completed, from 1.
    pub iteration: u64,
    /// Agent steps collected so far.
    pub agent_steps: u64,
    /// Mean over the parallel scenarios of the episode metrics (SPEC 1.3); `interventions`
    /// is their total.
    pub episode: EpisodeMetrics,
    /// Mean clipped-surrogate loss over all minibatch updates.
    pub policy_loss: f64,
    /// Mean value loss (on normalised targets when value normalisation is on).
    pub value_loss: f64,
    /// Mean policy entropy.
    pub entropy: f64,
    /// Mean approximate KL divergence between the rollout policy and the updated one.
    pub approx_kl: f64,
    /// Mean fraction of samples whose probability ratio left the clip range.
    pub clip_frac: f64,
    /// 1 - Var(returns - values) / Var(returns) over the rollout.
    pub explained_variance: f64,
    /// Seconds spent in the rollout (not deterministic; goes to `timing.csv`).
    pub rollout_seconds: f64,
    /// Seconds spent in the update (not deterministic; goes to `timing.csv`).
    pub update_seconds: f64,
}

/// The rollout buffer of one iteration. Time steps of all scenarios are "units" of n agents,
/// numbered `u = t * scenarios + s`; agent i of unit u is sample `u * n + i`.
#[derive(Debug, Clone, Default)]
struct Rollout {
    obs: Vec<f32>,
    adj: Vec<f32>,
    actions: Vec<usize>,
    logp: Vec<f32>,
    values: Vec<f64>,
    rewards: Vec<f64>,
    bootstrap: Vec<f64>,
    advantages: Vec<f64>,
    returns: Vec<f64>,
    targets: Vec<f32>,
}

/// One thread's share of a minibatch: whole units, their workspace and gradient buffers.
#[derive(Debug, Clone)]
struct Chunk {
    units: usize,
    obs: Vec<f32>,
    adj: Vec<f32>,
    actions: Vec<usize>,
    logp: Vec<f32>,
    adv: Vec<f32>,
    targets: Vec<f32>,
    dlogits: Vec<f32>,
    dvalues: Vec<f32>,
    ws: Workspace<f32>,
    actor: Grads<f32>,
    critic: Grads<f32>,
}

/// A minibatch is always split into this many chunks, whatever the thread count, and their
/// gradients are summed in chunk order: the update's bits do not depend on the threads.
pub const CHUNKS: usize = 2;

/// The training state of one run.
pub struct Trainer {
    cfg: TrainConfig,
    model: Model,
    params: Params<f32>,
    adam: Adam<f32>,
    value_norm: ValueNorm,
    env: VecEnv,
    action_rng: ChaCha8Rng,
    minibatch_rng: ChaCha8Rng,
    iteration: u64,
    threads: usize,
    step: VecStep,
    rollout: Rollout,
    rollout_ws: Workspace<f32>,
    chunks: Vec<Chunk>,
    combined: Grads<f32>,
    order: Vec<usize>,
}

impl std::fmt::Debug for Trainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Trainer")
            .field("arch", &self.cfg.arch)
            .field("seed", &self.cfg.seed)
            .field("iteration", &self.iteration)
            .finish_non_exhaustive()
    }
}

impl Trainer {
    /// A fresh run: parameters from stream `Init` of the seed (SPEC 2), zero Adam moments, and
    /// every other stream at its start. It is built as the checkpoint of iteration 0, so that a
    /// fresh run and a resumed one are assembled by the same code.
    pub fn new(cfg: TrainConfig) -> Result<Self> {
        cfg.validate()?;
        let model = model_for(&cfg)?;
        let params = model.init_params::<f32, _>(&mut rng::stream(cfg.seed, Stream::Init));
        Self::from_checkpoint(Checkpoint {
            iteration: 0,
            params: params.values,
            adam: Adam::new(model.n_params(), cfg.ppo.adam),
            value_norm: ValueNorm::default(),
            action_rng: rng::stream(cfg.seed, Stream::Actions),
            minibatch_rng: rng::stream(cfg.seed, Stream::Minibatch),
            scenario_rngs: VecEnv::new(cfg.env.clone(), cfg.seed)?.rngs(),
            config: cfg,
        })
    }

    /// The run a checkpoint saved, checked for consistency with its own configuration.
    pub fn from_checkpoint(ck: Checkpoint) -> Result<Self> {
        let model = ck.model()?;
        let mut env = VecEnv::new(ck.config.env.clone(), ck.config.seed)?;
        env.set_rngs(ck.scenario_rngs)?;
        let chunk = Chunk {
            units: 0,
            obs: Vec::new(),
            adj: Vec::new(),
            actions: Vec::new(),
            logp: Vec::new(),
            adv: Vec::new(),
            targets: Vec::new(),
            dlogits: Vec::new(),
            dvalues: Vec::new(),
            ws: Workspace::new(),
            actor: model.zero_grads(),
            critic: model.zero_grads(),
        };
        let threads = std::thread::available_parallelism()
            .map_or(1, |n| n.get())
            .min(CHUNKS);
        Ok(Trainer {
            step: env.buffers(),
            combined: model.zero_grads(),
            chunks: vec![chunk; CHUNKS],
            rollout: Rollout::default(),
            rollout_ws: Workspace::new(),
            order: Vec::new(),
            cfg: ck.config,
            model,
            params: Params::from_vec(ck.params),
            adam: ck.adam,
            value_norm: ck.value_norm,
            env,
            action_rng: ck.action_rng,
            minibatch_rng: ck.minibatch_rng,
            iteration: ck.iteration,
            threads,
        })
    }

    /// Runs the chunks of a minibatch on `threads` threads (1 or 2); the results are the same
    /// bits either way.
    pub fn set_threads(&mut self, threads: usize) {
        self.threads = threads.clamp(1, CHUNKS);
    }

    /// The configuration.
    pub fn config(&self) -> &TrainConfig {
        &self.cfg
    }

    /// Sets the number of iterations the run aims for (resuming a run to a new end).
    pub fn set_iterations(&mut self, iterations: usize) -> Result<()> {
        let mut cfg = self.cfg.clone();
        cfg.ppo.iterations = iterations;
        cfg.validate()?;
        if (iterations as u64) < self.iteration {
            return Err(Error::Usage(format!(
                "--iterations {iterations} is below the {} iterations already done",
                self.iteration
            )));
        }
        self.cfg = cfg;
        Ok(())
    }

    /// Iterations completed.
    pub fn iteration(&self) -> u64 {
        self.iteration
    }

    /// Whether the configured iterations are done.
    pub fn finished(&self) -> bool {
        self.iteration >= self.cfg.ppo.iterations as u64
    }

    /// The network.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// The current parameters.
    pub fn params(&self) -> &Params<f32> {
        &self.params
    }

    /// The state that continues this run exactly.
    pub fn checkpoint(&self) -> Checkpoint {
        Checkpoint {
            config: self.cfg.clone(),
            iteration: self.iteration,
            params: self.params.values.clone(),
            adam: self.adam.clone(),
            value_norm: self.value_norm.clone(),
            action_rng: self.action_rng.clone(),
            minibatch_rng: self.minibatch_rng.clone(),
            scenario_rngs: self.env.rngs(),
        }
    }

    /// One iteration of Algorithm 1: an episode in every scenario, then the PPO update.
    pub fn iterate(&mut self) -> Result<IterationLog> {
        let t0 = Instant::now();
        let episode = self.collect()?;
        let rollout_seconds = t0.elapsed().as_secs_f64();
        let explained_variance = self.advantages();
        let t1 = Instant::now();
        let (stats, value_loss, updates) = self.update();
        let update_seconds = t1.elapsed().as_secs_f64();
        self.iteration += 1;
        let k = updates.max(1) as f64;
        let c = &self.cfg.env;
        Ok(IterationLog {
            iteration: self.iteration,
            agent_steps: self.iteration * (c.episode_length * c.scenarios * c.n_uavs) as u64,
            episode,
            policy_loss: stats.policy_loss / k,
            value_loss: value_loss / k,
            entropy: stats.entropy / k,
            approx_kl: stats.approx_kl / k,
            clip_frac: stats.clip_frac / k,
            explained_variance,
            rollout_seconds,
            update_seconds,
        })
    }

    /// Rollout: one episode per scenario with one batched forward per step for all agents of
    /// all scenarios; stores observations, adjacency, actions, log-probs, values and rewards.
    fn collect(&mut self) -> Result<EpisodeMetrics> {
        let c = &self.cfg.env;
        let (n, dim, s, steps) = (c.n_uavs, c.obs_dim(), c.scenarios, c.episode_length);
        let width = s * n;
        let r = &mut self.rollout;
        r.obs.resize(steps * width * dim, 0.0);
        r.adj.resize(steps * s * n * n, 0.0);
        r.actions.resize(steps * width, 0);
        r.logp.resize(steps * width, 0.0);
        r.values.resize(steps * width, 0.0);
        r.rewards.resize(steps * width, 0.0);
        r.bootstrap.resize(width, 0.0);
        self.env.reset(None, &mut self.step)?;
        for t in 0..steps {
            let at = t * width;
            r.obs[at * dim..(at + width) * dim].copy_from_slice(&self.step.obs);
            r.adj[t * s * n * n..(t + 1) * s * n * n].copy_from_slice(&self.step.adj);
            let out = self.model.forward(
                &self.params,
                &mut self.rollout_ws,
                &self.step.obs,
                &self.step.adj,
                s,
            );
            sample(
                out.logits,
                &mut self.action_rng,
                &mut r.actions[at..at + width],
                &mut r.logp[at..at + width],
            );
            for (v, &o) in r.values[at..at + width].iter_mut().zip(out.values) {
                *v = denormalize(&self.value_norm, self.cfg.ppo.value_norm, o);
            }
            self.env.step(&r.actions[at..at + width], &mut self.step)?;
            r.rewards[at..at + width].copy_from_slice(&self.step.rewards);
        }
        // The episode ends by its time limit: bootstrap the last state with V (SPEC 3).
        let out = self.model.forward(
            &self.params,
            &mut self.rollout_ws,
            &self.step.obs,
            &self.step.adj,
            s,
        );
        for (v, &o) in r.bootstrap.iter_mut().zip(out.values) {
            *v = denormalize(&self.value_norm, self.cfg.ppo.value_norm, o);
        }
        let per: Vec<EpisodeMetrics> = self
            .env
            .scenarios()
            .iter()
            .map(|s| s.episode_metrics())
            .collect();
        Ok(mean_metrics(&per))
    }

    /// GAE, returns, and the critic's targets; returns the explained variance of the values.
    fn advantages(&mut self) -> f64 {
        let c = &self.cfg;
        let r = &mut self.rollout;
        let width = c.env.scenarios * c.env.n_uavs;
        r.advantages.resize(r.rewards.len(), 0.0);
        r.returns.resize(r.rewards.len(), 0.0);
        gae(
            &r.rewards,
            &r.values,
            &r.bootstrap,
            width,
            c.ppo.gamma,
            c.ppo.lambda,
            &mut r.advantages,
            &mut r.returns,
        );
        if c.ppo.value_norm {
            self.value_norm.update(&r.returns);
        }
        r.targets.clear();
        r.targets.extend(r.returns.iter().map(|&g| {
            (if c.ppo.value_norm {
                self.value_norm.normalize(g)
            } else {
                g
            }) as f32
        }));
        explained_variance(&r.values, &r.returns)
    }

    /// Epochs of shuffled minibatches of whole units; returns summed stats and update count.
    fn update(&mut self) -> (PolicyStats, f64, usize) {
        let c = &self.cfg;
        let (n, dim) = (c.env.n_uavs, c.env.obs_dim());
        let units = c.env.episode_length * c.env.scenarios;
        let (epochs, minibatches, routing, max_norm) = (
            c.ppo.epochs,
            c.ppo.minibatches,
            c.routing,
            c.ppo.max_grad_norm,
        );
        let loss_cfg = LossConfig {
            clip_eps: c.ppo.clip_eps,
            entropy_coef: c.ppo.entropy_coef,
        };
        let (mut stats, mut vloss, mut updates) = (PolicyStats::default(), 0.0, 0);
        let mut order = std::mem::take(&mut self.order);
        order.clear();
        order.extend(0..units);
        for _ in 0..epochs {
            order.shuffle(&mut self.minibatch_rng);
            let mut start = 0;
            for m in 0..minibatches {
                // Minibatch sizes differ by at most one unit when they do not divide evenly.
                let len = units / minibatches + usize::from(m < units % minibatches);
                self.gather(&order[start..start + len], n, dim);
                start += len;
                let (st, vl) = self.minibatch_gradients(len * n, &loss_cfg);
                stats += st;
                vloss += vl;
                updates += 1;
                // Sum the chunk buffers in chunk order, then clip, route and step.
                let (first, rest) = self.chunks.split_at_mut(1);
                for other in rest.iter().filter(|c| c.units > 0) {
                    first[0].actor.add_assign(&other.actor);
                    first[0].critic.add_assign(&other.critic);
                }
                let Chunk { actor, critic, .. } = &mut first[0];
                apply_update(
                    &self.model,
                    routing,
                    max_norm,
                    actor,
                    critic,
                    &mut self.combined,
                    &mut self.adam,
                    &mut self.params,
                );
            }
        }
        self.order = order;
        (stats, vloss, updates)
    }

    /// Copies the minibatch's units into the chunks, normalising its advantages (mean,
    /// unbiased std + 1e-8, SPEC 3) over the whole minibatch.
    fn gather(&mut self, mb: &[usize], n: usize, dim: usize) {
        let r = &self.rollout;
        let samples = mb.len() * n;
        let mean = mb
            .iter()
            .flat_map(|&u| &r.advantages[u * n..(u + 1) * n])
            .sum::<f64>()
            / samples as f64;
        let var = mb
            .iter()
            .flat_map(|&u| &r.advantages[u * n..(u + 1) * n])
            .map(|a| (a - mean) * (a - mean))
            .sum::<f64>()
            / (samples.max(2) - 1) as f64;
        let scale = 1.0 / (var.sqrt() + 1e-8);
        let per_chunk = mb.len().div_ceil(CHUNKS);
        for (k, chunk) in self.chunks.iter_mut().enumerate() {
            let lo = (k * per_chunk).min(mb.len());
            let hi = ((k + 1) * per_chunk).min(mb.len());
            let units = &mb[lo..hi];
            chunk.units = units.len();
            chunk.obs.clear();
            chunk.adj.clear();
            chunk.actions.clear();
            chunk.logp.clear();
            chunk.adv.clear();
            chunk.targets.clear();
            for &u in units {
                chunk
                    .obs
                    .extend_from_slice(&r.obs[u * n * dim..(u + 1) * n * dim]);
                chunk
                    .adj
                    .extend_from_slice(&r.adj[u * n * n..(u + 1) * n * n]);
                chunk
                    .actions
                    .extend_from_slice(&r.actions[u * n..(u + 1) * n]);
                chunk.logp.extend_from_slice(&r.logp[u * n..(u + 1) * n]);
                chunk.adv.extend(
                    r.advantages[u * n..(u + 1) * n]
                        .iter()
                        .map(|a| ((a - mean) * scale) as f32),
                );
                chunk
                    .targets
                    .extend_from_slice(&r.targets[u * n..(u + 1) * n]);
            }
            chunk.dlogits.resize(N_ACTIONS * units.len() * n, 0.0);
            chunk.dvalues.resize(units.len() * n, 0.0);
        }
    }

    /// Forward, losses and backward of every chunk, on up to two threads.
    fn minibatch_gradients(&mut self, denom: usize, loss_cfg: &LossConfig) -> (PolicyStats, f64) {
        let (model, params) = (&self.model, &self.params.values);
        let results: Vec<(PolicyStats, f64)> = if self.threads > 1 {
            let (first, rest) = self.chunks.split_at_mut(1);
            std::thread::scope(|scope| {
                let handles: Vec<_> = rest
                    .iter_mut()
                    .map(|c| {
                        scope.spawn(move || chunk_gradients(model, params, c, denom, loss_cfg))
                    })
                    .collect();
                let mut out = vec![chunk_gradients(
                    model,
                    params,
                    &mut first[0],
                    denom,
                    loss_cfg,
                )];
                for h in handles {
                    out.push(h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)));
                }
                out
            })
        } else {
            self.chunks
                .iter_mut()
                .map(|c| chunk_gradients(model, params, c, denom, loss_cfg))
                .collect()
        };
        results
            .into_iter()
            .fold((PolicyStats::default(), 0.0), |(s, v), (s2, v2)| {
                (s + s2, v + v2)
            })
    }
}

/// The optimiser step of SPEC 3 from the two branch buffers of a minibatch: each is clipped
/// to `max_norm` over the parameters it updates under `routing`, the routing picks which
/// buffer (or the sum) updates the shared parameters, and Adam applies the result. The actor
/// buffer never reaches the shared parameters under `Routing::Critic`.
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
) -> GradNorms {
    let norms = clip_and_combine(model.layout(), routing, max_norm, actor, critic, combined);
    adam.step(params, combined);
    norms
}

/// One chunk's forward, clipped-surrogate and value losses (means over the whole minibatch,
/// `denom` samples), and backward into its two branch buffers.
fn chunk_gradients(
    model: &Model,
    params: &[f32],
    c: &mut Chunk,
    denom: usize,
    loss_cfg: &LossConfig,
) -> (PolicyStats, f64) {
    if c.units == 0 {
        return (PolicyStats::default(), 0.0);
    }
    let cols = c.actions.len();
    let out = model.forward(params, &mut c.ws, &c.obs, &c.adj, c.units);
    let dl = MatMut::from_column_major_slice_mut(&mut c.dlogits, N_ACTIONS, cols);
    let stats = policy_loss(out.logits, &c.actions, &c.logp, &c.adv, denom, loss_cfg, dl);
    let vl = value_loss(out.values, &c.targets, denom, &mut c.dvalues);
    let dl = faer::MatRef::from_column_major_slice(&c.dlogits, N_ACTIONS, cols);
    model.backward(
        params,
        &mut c.ws,
        dl,
        &c.dvalues,
        &mut c.actor,
        &mut c.critic,
    );
    (stats, vl)
}

fn denormalize(norm: &ValueNorm, on: bool, v: f32) -> f64 {
    if on {
        norm.denormalize(f64::from(v))
    } else {
        f64::from(v)
    }
}

/// 1 - Var(returns - values) / Var(returns); NaN when the returns do not vary.
fn explained_variance(values: &[f64], returns: &[f64]) -> f64 {
    let k = returns.len() as f64;
    let var = |xs: &mut dyn Iterator<Item = f64>| {
        let v: Vec<f64> = xs.collect();
        let m = v.iter().sum::<f64>() / k;
        v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / k
    };
    let var_r = var(&mut returns.iter().copied());
    let var_e = var(&mut returns.iter().zip(values).map(|(r, v)| r - v));
    if var_r == 0.0 {
        f64::NAN
    } else {
        1.0 - var_e / var_r
    }
}

/// The network a configuration describes.
pub(crate) fn model_for(cfg: &TrainConfig) -> Result<Model> {
    Model::new(ModelConfig {
        arch: cfg.arch,
        obs_dim: cfg.env.obs_dim(),
        n_agents: cfg.env.n_uavs,
        alpha: cfg.alpha,
        ..ModelConfig::default()
    })
}
