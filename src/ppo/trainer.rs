//! One training run's state and its iteration, top to bottom like Algorithm 1 of the paper:
//! rollout -> GAE -> value targets -> epochs of minibatch updates -> log.

use super::rollout::{Lane, RolloutBuffer, RolloutPolicy, collect};
use super::update::{Objective, Phases, Updater};
use super::warm::{Phase, Teacher, WarmLog, WarmStart};
use super::{PidLagrangian, TrainConfig, ValueNorm, gae, shaped};
use crate::env::{EpisodeMetrics, VecEnv};
use crate::error::{Error, Result};
use crate::nn::{Adam, Model, ModelConfig, Owner, Params};
use crate::rng::{self, Stream};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Everything that determines the rest of a run (docs/scenario.md §4): resuming from it continues
/// the run bit for bit. Wall times are deliberately absent, so that checkpoint bytes are
/// reproducible.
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
    /// Each scenario's action-sampling stream.
    pub action_rngs: Vec<ChaCha8Rng>,
    /// The minibatch-shuffle stream.
    pub minibatch_rng: ChaCha8Rng,
    /// Each scenario's placement stream.
    pub scenario_rngs: Vec<ChaCha8Rng>,
    /// A digest of the rows logged for the first `iteration` iterations, kept by whoever
    /// writes the logs ([`crate::runs`]), so that a resumed run can tell its own log from
    /// another's. Training carries it along and never reads it.
    pub log_digest: u64,
    /// The connectivity cost's controller (docs/scenario.md §1.7; at its start when the cost
    /// is off).
    pub cost: PidLagrangian,
    /// The training arithmetic of the build that wrote it ([`NUMERICS`]; 1 in checkpoints of
    /// format 4 and older): a run resumes only under its own, since other arithmetic would not
    /// continue its bits.
    #[serde(default, deserialize_with = "crate::checkpoint::numerics_of")]
    pub numerics: u32,
}

/// The version of the training arithmetic this build runs: it moves whenever a deliberate change
/// makes the same seed and configuration train other bits (docs/performance.md, "Training
/// arithmetic"), so that a run is never resumed under arithmetic other than its own. 1: every
/// build before checkpoint format 5; 2: the tanh and the activation backward in fused
/// multiply-adds, the softmax from its log-softmax's exponentials, the gradient norm in 32
/// lanes.
pub const NUMERICS: u32 = 2;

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
        for (what, rngs) in [
            ("scenario", &self.scenario_rngs),
            ("action", &self.action_rngs),
        ] {
            if rngs.len() != self.config.env.scenarios {
                return Err(Error::Checkpoint(format!(
                    "holds {} {what} streams for {} scenarios",
                    rngs.len(),
                    self.config.env.scenarios
                )));
            }
        }
        for (what, values) in [
            ("parameters", &self.params),
            ("Adam first moments", &self.adam.m),
            ("Adam second moments", &self.adam.v),
        ] {
            if let Some(t) = first_non_finite(&model, values) {
                return Err(Error::Checkpoint(format!("holds non-finite {what} in {t}")));
            }
        }
        if !self.value_norm.is_finite() {
            return Err(Error::Checkpoint(
                "holds non-finite value-normalisation statistics".into(),
            ));
        }
        if !self.cost.is_finite() || self.cost.lambda < 0.0 || self.cost.integral < 0.0 {
            return Err(Error::Checkpoint(
                "holds a connectivity-cost controller with a negative or non-finite state".into(),
            ));
        }
        if let Some(why) = self.impossible(&model) {
            return Err(Error::Checkpoint(format!(
                "holds an impossible state: {why}"
            )));
        }
        Ok(model)
    }

    /// Whether the run can be trained further by this build: only under the training
    /// arithmetic that wrote it ([`NUMERICS`]); other arithmetic would not continue its bits.
    pub fn resumable(&self) -> Result<()> {
        if self.numerics != NUMERICS {
            return Err(Error::Checkpoint(format!(
                "trained with training arithmetic {} and this build's is {NUMERICS}: resuming \
                 it here would not continue its bits (resume it with the build that trained \
                 it; eval, report and export read it as it is)",
                self.numerics
            )));
        }
        Ok(())
    }

    /// Finite values no run can reach, naming the field: a negative Adam second moment (an
    /// average of squares), a step count or value-normalisation debias other than those of the
    /// iterations done, Adam hyper-parameters other than the configuration's, a cost-controller
    /// state with the cost off or a cost rate outside [0, 1].
    fn impossible(&self, model: &Model) -> Option<String> {
        let negative = model
            .layout()
            .tensors()
            .iter()
            .find(|t| self.adam.v[t.range()].iter().any(|&v| v < 0.0));
        if let Some(t) = negative {
            return Some(format!(
                "a negative Adam second moment (adam.v) in {}",
                t.name
            ));
        }
        let c = &self.config;
        if self.adam.config != c.ppo.adam {
            return Some(format!(
                "adam.config {:?} is not the configuration's ppo.adam {:?}",
                self.adam.config, c.ppo.adam
            ));
        }
        // One Adam step per minibatch of every epoch of every iteration done.
        let steps: u64 = if c.warm_start.is_on() {
            (0..self.iteration)
                .map(|k| c.warm_start.epochs(k, c.ppo.epochs) as u64)
                .sum()
        } else {
            self.iteration * c.ppo.epochs as u64
        } * c.ppo.minibatches as u64;
        if self.adam.t != steps {
            return Some(format!(
                "adam.t {} steps, {} iterations take {steps}",
                self.adam.t, self.iteration
            ));
        }
        let updates = if c.ppo.value_norm { self.iteration } else { 0 };
        if let Some(why) = self.value_norm.impossible(updates) {
            return Some(why);
        }
        if !c.ppo.connectivity_cost.is_on() && self.cost != PidLagrangian::default() {
            return Some("cost: a controller state with the connectivity cost off".into());
        }
        if let Some(rate) = self.cost.prev_rate
            && !(0.0..=1.0).contains(&rate)
        {
            return Some(format!("cost.prev_rate {rate} is outside [0, 1]"));
        }
        None
    }
}

/// What one iteration reports (the columns of `metrics.csv`, docs/scenario.md §3, plus wall times).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct IterationLog {
    /// Iterations completed, from 1.
    pub iteration: u64,
    /// Agent steps collected so far.
    pub agent_steps: u64,
    /// Mean over the parallel scenarios of the episode metrics (docs/scenario.md §1.4);
    /// `interventions` is their total.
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
    /// The rollout's mask-hit rate ([`super::RolloutBuffer::mask_hit`]).
    pub mask_hit: f64,
    /// Mean auxiliary mask loss `-ln P_allowed` over the minibatch updates (0 with
    /// `ppo.mask_loss_coef` 0; `mask_loss.csv`).
    pub mask_loss: f64,
    /// Moves charged the connectivity cost per agent step of the rollout (docs/scenario.md
    /// §1.7; 0 with the cost off, whose steps do not charge it).
    pub cost_rate: f64,
    /// The multiplier the rollout's rewards were shaped with (0 with the cost off).
    pub lambda: f64,
    /// Seconds spent in the rollout (not deterministic; goes to `timing.csv`).
    pub rollout_seconds: f64,
    /// Seconds spent in the update (not deterministic; goes to `timing.csv`).
    pub update_seconds: f64,
    /// With a warm start: its phase, cross-entropy and agreement (`warm_start.csv`).
    pub warm: Option<WarmLog>,
}

/// The training state of one run.
pub struct Trainer {
    cfg: TrainConfig,
    model: Model,
    params: Params<f32>,
    adam: Adam<f32>,
    value_norm: ValueNorm,
    env: VecEnv,
    action_rngs: Vec<ChaCha8Rng>,
    minibatch_rng: ChaCha8Rng,
    iteration: u64,
    log_digest: u64,
    cost: PidLagrangian,
    rollout: RolloutBuffer,
    lanes: Vec<Lane>,
    updater: Updater,
    /// With a warm start: the heuristic that labels the rollouts.
    teacher: Option<Teacher>,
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
    /// A fresh run: parameters from stream `Init` of the seed (docs/scenario.md §2.1), zero Adam
    /// moments, and every other stream at its start. It is built as the checkpoint of iteration 0,
    /// so that a fresh run and a resumed one are assembled by the same code.
    pub fn new(cfg: TrainConfig) -> Result<Self> {
        cfg.validate()?;
        let model = model_for(&cfg)?;
        let params = initial_params(&cfg, &model);
        Self::from_checkpoint(Checkpoint {
            iteration: 0,
            params: params.values,
            adam: Adam::new(model.n_params(), cfg.ppo.adam),
            value_norm: ValueNorm::default(),
            action_rngs: (0..cfg.env.scenarios)
                .map(|k| rng::stream(cfg.seed, Stream::ScenarioActions(k as u32)))
                .collect(),
            minibatch_rng: rng::stream(cfg.seed, Stream::Minibatch),
            scenario_rngs: VecEnv::new(cfg.env.clone(), cfg.seed)?.rngs(),
            log_digest: crate::checkpoint::FNV_BASIS,
            cost: PidLagrangian::default(),
            numerics: NUMERICS,
            config: cfg,
        })
    }

    /// The run a checkpoint saved, checked for consistency with its own configuration.
    pub fn from_checkpoint(ck: Checkpoint) -> Result<Self> {
        ck.resumable()?;
        let model = ck.model()?;
        let mut env = VecEnv::new(ck.config.env.clone(), ck.config.seed)?;
        env.set_rngs(ck.scenario_rngs)?;
        env.set_cost_tracking(ck.config.ppo.connectivity_cost.is_on());
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
        let teacher = match ck.config.warm_start {
            WarmStart::Off => None,
            WarmStart::Heuristic { teacher, .. } => Some(Teacher::new(teacher)),
            WarmStart::Residual { .. } => None,
        };
        let prior = ck.config.warm_start.prior();
        Ok(Trainer {
            teacher,
            updater: Updater::new(&model, ck.config.ppo.chunks, threads),
            rollout: RolloutBuffer::default(),
            lanes: vec![Lane::new(prior); threads.min(ck.config.env.scenarios)],
            cfg: ck.config,
            model,
            params: Params::from_vec(ck.params),
            adam: ck.adam,
            value_norm: ck.value_norm,
            env,
            action_rngs: ck.action_rngs,
            minibatch_rng: ck.minibatch_rng,
            iteration: ck.iteration,
            log_digest: ck.log_digest,
            cost: ck.cost,
        })
    }

    /// Runs the rollout's scenarios and the chunks of each minibatch on `threads` threads (at
    /// least 1; beyond the scenarios, or `ppo.chunks`, threads idle in that phase); the results
    /// are the same bits for any count.
    pub fn set_threads(&mut self, threads: usize) {
        let threads = threads.max(1);
        self.updater.set_threads(threads);
        let prior = self.cfg.warm_start.prior();
        self.lanes
            .resize_with(threads.min(self.cfg.env.scenarios), || {
                Lane::new(prior.clone())
            });
    }

    /// Starts (or, with `false`, stops) measuring the time of each phase of the iterations
    /// (for `sbppo bench train`; off by default, since the clock is not free); restarting clears
    /// the sums.
    pub fn set_profiling(&mut self, on: bool) {
        self.updater.phases = on.then(Phases::default);
    }

    /// The phase times summed since profiling started, if it is on.
    pub fn phases(&self) -> Option<Phases> {
        self.updater.phases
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
            return Err(Error::config(
                "ppo.iterations",
                format!(
                    "{iterations} is below the {} iterations already done",
                    self.iteration
                ),
            ));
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

    /// The rollout of the last iteration, with its advantages, returns and targets (empty
    /// before the first); tests recompute an iteration from it.
    pub fn rollout(&self) -> &RolloutBuffer {
        &self.rollout
    }

    /// The state that continues this run exactly.
    pub fn checkpoint(&self) -> Checkpoint {
        Checkpoint {
            config: self.cfg.clone(),
            iteration: self.iteration,
            params: self.params.values.clone(),
            adam: self.adam.clone(),
            value_norm: self.value_norm.clone(),
            action_rngs: self.action_rngs.clone(),
            minibatch_rng: self.minibatch_rng.clone(),
            scenario_rngs: self.env.rngs(),
            log_digest: self.log_digest,
            cost: self.cost,
            numerics: NUMERICS,
        }
    }

    /// The digest of the rows logged so far (see [`Checkpoint::log_digest`]).
    pub fn log_digest(&self) -> u64 {
        self.log_digest
    }

    /// Sets the digest of the rows logged so far.
    pub fn set_log_digest(&mut self, digest: u64) {
        self.log_digest = digest;
    }

    /// One iteration of Algorithm 1: an episode in every scenario, GAE, then the PPO update.
    /// A non-finite loss, gradient or parameter ends it with [`Error::Diverged`] naming the
    /// tensor; the trainer must then be rebuilt from its last checkpoint.
    pub fn iterate(&mut self) -> Result<IterationLog> {
        let warm = self.cfg.warm_start;
        let phase = warm.phase(self.iteration);
        if let Some(t) = self.teacher.as_mut() {
            t.acts = phase == Phase::Clone;
        }
        let t0 = Instant::now();
        let per_scenario = collect(
            &mut self.rollout,
            &mut self.env,
            RolloutPolicy {
                model: &self.model,
                params: &self.params,
                rngs: &mut self.action_rngs,
                value_norm: self.cfg.ppo.value_norm.then_some(&self.value_norm),
                teacher: self.teacher.as_mut(),
            },
            &mut self.lanes,
        )?;
        let rollout_seconds = t0.elapsed().as_secs_f64();
        let (cost_rate, lambda) = self.charge_connectivity_cost();
        let explained_variance = self.advantages_and_targets();
        let t1 = Instant::now();
        let number = self.iteration + 1;
        if let Some(p) = &mut self.updater.phases {
            p.rollout += rollout_seconds;
            p.advantages += (t1 - t0).as_secs_f64() - rollout_seconds;
            p.iterations += 1;
        }
        let at = |e: Error| match e {
            Error::Diverged(m) => Error::Diverged(format!("iteration {number}: {m}")),
            other => other,
        };
        let objective = match phase {
            _ if !warm.is_on() => Objective::ppo(&self.cfg.ppo),
            Phase::Clone | Phase::Dagger => Objective {
                epochs: warm.epochs(self.iteration, self.cfg.ppo.epochs),
                surrogate: false,
                value: false,
                ce_weight: warm.ce_weight(self.iteration),
                mask_weight: 0.0,
            },
            Phase::CriticWarmup => Objective {
                value: true,
                surrogate: false,
                ..Objective::ppo(&self.cfg.ppo)
            },
            Phase::Ppo => Objective {
                ce_weight: warm.ce_weight(self.iteration),
                ..Objective::ppo(&self.cfg.ppo)
            },
        };
        // The critic warm-up freezes the actor: its gradients are zero, but Adam's moments
        // from the cloning phases would still move it, so its parameters and moments are put
        // back after the update (the critic's gradients do not depend on them).
        let frozen = (phase == Phase::CriticWarmup && warm.is_on()).then(|| self.actor_state());
        let stats = self
            .updater
            .update(
                &self.cfg,
                &self.model,
                &mut self.params,
                &mut self.adam,
                &self.rollout,
                &mut self.minibatch_rng,
                objective,
            )
            .map_err(at)?;
        if let Some(saved) = frozen {
            self.restore_actor_state(&saved);
        }
        if let Some(t) = first_non_finite(&self.model, &self.params) {
            return Err(at(Error::Diverged(format!(
                "non-finite parameters in {t} after the update"
            ))));
        }
        let update_seconds = t1.elapsed().as_secs_f64();
        self.iteration += 1;
        let k = stats.updates.max(1) as f64;
        let c = &self.cfg.env;
        Ok(IterationLog {
            iteration: self.iteration,
            agent_steps: self.iteration * (c.episode_length * c.scenarios * c.n_uavs) as u64,
            episode: EpisodeMetrics::mean(&per_scenario),
            policy_loss: stats.policy.policy_loss / k,
            value_loss: stats.value_loss / k,
            entropy: stats.policy.entropy / k,
            approx_kl: stats.policy.approx_kl / k,
            clip_frac: stats.policy.clip_frac / k,
            explained_variance,
            cost_rate,
            lambda,
            mask_hit: self.rollout.mask_hit,
            mask_loss: stats.policy.mask_loss / k,
            rollout_seconds,
            update_seconds,
            warm: self.teacher.as_ref().map(|t| {
                let (ce_loss, agreement) = t.scores();
                WarmLog {
                    phase,
                    ce_weight: objective.ce_weight,
                    ce_loss,
                    agreement,
                }
            }),
        })
    }

    /// The rollout's cost rate, and with the cost on the controller's new multiplier, with
    /// which the rollout's rewards are shaped in place (docs/scenario.md §1.7).
    fn charge_connectivity_cost(&mut self) -> (f64, f64) {
        let r = &mut self.rollout;
        let rate = r.costs.iter().sum::<f64>() / r.costs.len().max(1) as f64;
        let mode = self.cfg.ppo.connectivity_cost;
        if !mode.is_on() {
            return (rate, 0.0);
        }
        let lambda = self.cost.update(mode, rate);
        for (reward, &c) in r.rewards.iter_mut().zip(&r.costs) {
            *reward = shaped(*reward, c, lambda);
        }
        (rate, lambda)
    }

    /// The actor-owned parameters with their Adam moments, in layout order.
    fn actor_state(&self) -> Vec<[f32; 3]> {
        let mut out = Vec::new();
        for t in self.model.layout().tensors() {
            if t.owner == Owner::Actor {
                for k in t.range() {
                    out.push([self.params[k], self.adam.m[k], self.adam.v[k]]);
                }
            }
        }
        out
    }

    /// Puts back what [`Trainer::actor_state`] saved.
    fn restore_actor_state(&mut self, saved: &[[f32; 3]]) {
        let mut it = saved.iter();
        for t in self.model.layout().tensors() {
            if t.owner == Owner::Actor {
                for k in t.range() {
                    let [p, m, v] = *it.next().expect("the same layout");
                    (self.params[k], self.adam.m[k], self.adam.v[k]) = (p, m, v);
                }
            }
        }
    }

    /// GAE and returns, the value-normalisation update (once per iteration), and the critic's
    /// targets; returns the explained variance of the rollout's values.
    fn advantages_and_targets(&mut self) -> f64 {
        let c = &self.cfg;
        let r = &mut self.rollout;
        let n = c.env.n_uavs;
        let per = c.env.episode_length * n;
        r.advantages.resize(r.rewards.len(), 0.0);
        r.returns.resize(r.rewards.len(), 0.0);
        // Scenario-major: each scenario's episode is `episode_length` steps of `n` agents.
        for ((((rewards, values), bootstrap), advantages), returns) in r
            .rewards
            .chunks(per)
            .zip(r.values.chunks(per))
            .zip(r.bootstrap.chunks(n))
            .zip(r.advantages.chunks_mut(per))
            .zip(r.returns.chunks_mut(per))
        {
            gae(
                rewards,
                values,
                bootstrap,
                n,
                c.ppo.gamma,
                c.ppo.lambda,
                advantages,
                returns,
            );
        }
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

/// The name of the first tensor of `model` with a non-finite entry in `values`.
pub(crate) fn first_non_finite<'m>(model: &'m Model, values: &[f32]) -> Option<&'m str> {
    model
        .layout()
        .tensors()
        .iter()
        .find(|t| values[t.range()].iter().any(|v| !v.is_finite()))
        .map(|t| t.name.as_str())
}

/// The network a configuration describes.
/// The parameters a run starts from: stream `Init` of the seed (docs/scenario.md §2.1), with
/// the actor's output layer at 0 for a residual policy (§3.3).
pub(crate) fn initial_params(cfg: &TrainConfig, model: &Model) -> Params<f32> {
    let mut params = model.init_params::<f32, _>(&mut rng::stream(cfg.seed, Stream::Init));
    if cfg.warm_start.prior().is_some() {
        model.zero_actor_output(&mut params.values);
    }
    params
}

pub(crate) fn model_for(cfg: &TrainConfig) -> Result<Model> {
    Model::new(ModelConfig {
        arch: cfg.arch,
        obs_dim: cfg.env.obs_dim(),
        n_agents: cfg.env.n_uavs,
        alpha: cfg.alpha,
        ..ModelConfig::default()
    })
}
