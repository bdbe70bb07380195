//! One scenario: its state, the step that advances it (docs/scenario.md §1.3: integrate, shield,
//! cover, reward) and the per-episode metrics (docs/scenario.md §1.4).

use super::comm_graph::CommGraph;
use super::config::{Connectivity, EnvConfig};
use super::connectivity::RepairScratch;
use super::coverage::Coverage;
use super::observation::ObservationWriter;
use super::pivotal::{self, PivotScratch};
use super::reward::RewardTerms;
use super::safety::{self, MaskScratch};
use super::state::{Swarm, Terminals};
use super::{N_ACTIONS, connectivity, dynamics, placement, reward};
use crate::error::{Error, Result};
use crate::rng::{self, Stream};
use rand_chacha::ChaCha8Rng;

/// What one step reports besides the rewards.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepInfo {
    /// Distinct terminals covered by any UAV after the move.
    pub covered: usize,
    /// `covered / terminals`.
    pub coverage: f64,
    /// Whether the communication graph after the step is connected.
    pub connected: bool,
    /// Moves the safety layer changed this step (docs/scenario.md §1.5): undone by the shield,
    /// or replaced (or undone) by the `repair` filter; 0 in other modes.
    pub interventions: usize,
    /// Of those, the moves of pivotal movers (docs/scenario.md §1.7): the UAVs whose own move
    /// broke the swarm (counted with [`Scenario::set_cost_tracking`] on, else 0).
    pub undone_pivotal: usize,
    /// Of those, the moves of UAVs that were not pivotal and outside the largest component
    /// before the shield: the cut-off side. The others were undone inside the largest one
    /// (counted with [`Scenario::set_cost_tracking`] on, else 0).
    pub undone_cut_off: usize,
    /// UAVs charged the connectivity cost this step (docs/scenario.md §1.7; see
    /// [`Scenario::costs`]).
    pub charged: usize,
    /// The episode reached its time limit with this step (a truncation, not a terminal state).
    pub truncated: bool,
}

/// Per-episode metrics (docs/scenario.md §1.4).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct EpisodeMetrics {
    /// Sum over steps of the reward, averaged over agents.
    pub reward: f64,
    /// Mean over steps of covered / terminals.
    pub coverage: f64,
    /// Mean over agents and steps of energy_i.
    pub energy: f64,
    /// Fraction of steps whose communication graph is connected.
    pub connectivity: f64,
    /// Safety-layer interventions in the episode (moves undone by the shield, or changed by
    /// the `repair` filter).
    pub interventions: usize,
    /// Of those, undone moves of pivotal movers (docs/scenario.md §1.7).
    pub undone_pivotal: usize,
    /// Of those, undone moves on the cut-off side (not pivotal, outside the largest component).
    pub undone_cut_off: usize,
    /// Moves charged the connectivity cost in the episode (docs/scenario.md §1.7).
    pub charged: usize,
}

impl EpisodeMetrics {
    /// The mean of each metric over episodes, except the counts (`interventions`,
    /// `undone_pivotal`, `undone_cut_off`, `charged`), which are the episodes' totals.
    pub fn mean(all: &[EpisodeMetrics]) -> EpisodeMetrics {
        let k = all.len().max(1) as f64;
        let sum = |f: fn(&EpisodeMetrics) -> f64| all.iter().map(f).sum::<f64>() / k;
        EpisodeMetrics {
            reward: sum(|m| m.reward),
            coverage: sum(|m| m.coverage),
            energy: sum(|m| m.energy),
            connectivity: sum(|m| m.connectivity),
            interventions: all.iter().map(|m| m.interventions).sum(),
            undone_pivotal: all.iter().map(|m| m.undone_pivotal).sum(),
            undone_cut_off: all.iter().map(|m| m.undone_cut_off).sum(),
            charged: all.iter().map(|m| m.charged).sum(),
        }
    }
}

/// The counts of one step that [`Scenario::record`] adds up.
#[derive(Debug, Clone, Copy)]
struct Charges {
    interventions: usize,
    undone_pivotal: usize,
    undone_cut_off: usize,
    charged: usize,
}

/// Sums over the steps of the episode so far, for [`EpisodeMetrics`].
#[derive(Debug, Clone, Default)]
struct Accumulator {
    reward: f64,
    coverage: f64,
    energy: f64,
    connected: usize,
    interventions: usize,
    undone_pivotal: usize,
    undone_cut_off: usize,
    charged: usize,
}

/// One map with its UAVs and terminals (paper §3.1, §4.2).
///
/// Build it with [`Scenario::seeded`] (or [`Scenario::new`] from a placement stream), start an episode with [`Scenario::reset`] (or
/// [`Scenario::reset_to`] a given state), then alternate [`Scenario::write_observations`] (and
/// the adjacency, [`CommGraph::write_adjacency`] of [`Scenario::graph`]) with
/// [`Scenario::step`] until [`StepInfo::truncated`]. Every buffer is sized at construction:
/// a step allocates only when a neighbour or coverage list outgrows its largest size so far.
///
/// ```
/// use sbppo::env::{EnvConfig, Scenario};
/// use sbppo::policy::{Policy, Random};
///
/// let cfg = EnvConfig::default();
/// let mut sc = Scenario::seeded(cfg.clone(), 7)?;
/// sc.reset()?;
/// let (n, mut policy) = (cfg.n_uavs, Random::new(7));
/// let (mut obs, mut actions, mut rewards) = (vec![0.0; n * cfg.obs_dim()], vec![0; n], vec![0.0; n]);
/// loop {
///     sc.write_observations(&mut obs);
///     policy.act(&sc, &obs, &mut actions);
///     let info = sc.step(&actions, &mut rewards)?;
///     assert_eq!(info.connected, sc.graph().is_connected());
///     if info.truncated {
///         break;
///     }
/// }
/// assert_eq!(sc.steps(), cfg.episode_length);
/// assert!(sc.episode_metrics().coverage > 0.0);
/// # Ok::<(), sbppo::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct Scenario {
    cfg: EnvConfig,
    rng: ChaCha8Rng,
    ready: bool,
    t: usize,
    swarm: Swarm,
    terminals: Terminals,
    graph: CommGraph,
    coverage: Coverage,
    /// Per UAV, energy_i of the last step.
    energy: Vec<f64>,
    /// Per UAV, the connectivity cost of the last step (docs/scenario.md §1.7).
    cost: Vec<f64>,
    pivot: PivotScratch,
    repair: RepairScratch,
    /// The actions of the last step as executed: the proposed ones, but where the `repair`
    /// filter replaced them.
    executed: Vec<usize>,
    /// Per UAV, whether it was outside the largest component before this step's shield.
    cut_off: Vec<bool>,
    /// Whether steps charge the connectivity cost (off unless asked for: it costs graph
    /// rebuilds on the steps that break the swarm).
    track_cost: bool,
    /// Per UAV, the terms of the last step's reward.
    terms: Vec<RewardTerms>,
    observer: ObservationWriter,
    acc: Accumulator,
}

impl Scenario {
    /// A scenario drawing its placements from `rng`. Validates `cfg`; call [`Scenario::reset`]
    /// before stepping.
    pub fn new(cfg: EnvConfig, rng: ChaCha8Rng) -> Result<Self> {
        cfg.validate()?;
        Ok(Scenario {
            rng,
            ready: false,
            t: 0,
            swarm: Swarm::new(cfg.n_uavs),
            terminals: Terminals::new(&cfg),
            graph: CommGraph::new(&cfg),
            coverage: Coverage::new(&cfg),
            energy: vec![0.5; cfg.n_uavs],
            cost: vec![0.0; cfg.n_uavs],
            pivot: PivotScratch::new(&cfg),
            repair: RepairScratch::new(&cfg),
            executed: vec![0; cfg.n_uavs],
            cut_off: vec![false; cfg.n_uavs],
            track_cost: false,
            terms: vec![RewardTerms::default(); cfg.n_uavs],
            observer: ObservationWriter::new(&cfg),
            acc: Accumulator::default(),
            cfg,
        })
    }

    /// A scenario whose placements come from master seed `seed` (its placement stream of
    /// scenario 0, [`Stream::Scenario`]`(0)`): the maps that `sbppo rollout --seed` and
    /// [`crate::policy::evaluate`] use. Validates `cfg`.
    pub fn seeded(cfg: EnvConfig, seed: u64) -> Result<Self> {
        Scenario::new(cfg, rng::stream(seed, Stream::Scenario(0)))
    }

    /// The configuration.
    pub fn config(&self) -> &EnvConfig {
        &self.cfg
    }

    /// The placement stream (for checkpoints: restoring it restores all future episodes).
    pub fn rng(&self) -> &ChaCha8Rng {
        &self.rng
    }

    /// Replaces the placement stream.
    pub fn set_rng(&mut self, rng: ChaCha8Rng) {
        self.rng = rng;
    }

    /// Starts a new episode: new terminals, a connected swarm at rest (docs/scenario.md §1.1).
    pub fn reset(&mut self) -> Result<()> {
        self.ready = false;
        placement::place_terminals(&self.cfg, &mut self.rng, &mut self.terminals.pos)?;
        placement::place_uavs(&self.cfg, &mut self.rng, &mut self.swarm.pos)?;
        self.swarm.vel.iter_mut().for_each(|v| *v = [0.0; 2]);
        self.start_episode();
        Ok(())
    }

    /// Starts an episode from a given state (used by trace replay). Positions must lie on the map.
    pub fn reset_to(
        &mut self,
        terminals: &[[f64; 2]],
        positions: &[[f64; 2]],
        velocities: &[[f64; 2]],
    ) -> Result<()> {
        let (n, m, map) = (self.cfg.n_uavs, self.cfg.n_terminals, self.cfg.map_size);
        if terminals.len() != m || positions.len() != n || velocities.len() != n {
            return Err(Error::Episode(format!(
                "state has {} terminals and {} UAVs, config says {m} and {n}",
                terminals.len(),
                positions.len()
            )));
        }
        let on_map = |p: &[f64; 2]| p.iter().all(|&c| (0.0..=map).contains(&c));
        if !terminals.iter().chain(positions).all(on_map) {
            return Err(Error::Episode("a position lies off the map".into()));
        }
        if !velocities.iter().flatten().all(|v| v.is_finite()) {
            return Err(Error::Episode("a velocity is not finite".into()));
        }
        self.ready = false;
        self.terminals.pos.copy_from_slice(terminals);
        self.swarm.pos.copy_from_slice(positions);
        self.swarm.vel.copy_from_slice(velocities);
        self.start_episode();
        Ok(())
    }

    fn start_episode(&mut self) {
        self.terminals.reindex();
        self.graph.rebuild(&self.swarm.pos);
        self.coverage
            .update(&self.terminals.pos, &self.terminals.grid, &self.swarm.pos);
        self.energy.iter_mut().for_each(|e| *e = 0.5);
        self.cost.iter_mut().for_each(|c| *c = 0.0);
        self.terms.fill(RewardTerms::default());
        self.swarm.undone.fill(false);
        self.t = 0;
        self.acc = Accumulator::default();
        self.ready = true;
    }

    /// Advances one step (docs/scenario.md §1.3) with one action per UAV, writing each UAV's
    /// reward: integrate the dynamics, charge the connectivity cost (docs/scenario.md §1.7),
    /// preserve connectivity, count coverage, then the rewards.
    pub fn step(&mut self, actions: &[usize], rewards: &mut [f64]) -> Result<StepInfo> {
        self.check_step(actions, rewards)?;
        self.executed.copy_from_slice(actions);
        dynamics::integrate(&self.cfg, actions, &mut self.swarm);
        self.graph.rebuild(&self.swarm.pos);
        let charged = if self.track_cost {
            pivotal::charge_pivotal(
                &self.swarm.prev_pos,
                &self.swarm.pos,
                &self.graph,
                &mut self.pivot,
                &mut self.cost,
            )
        } else {
            0
        };
        let (mut undone_pivotal, mut undone_cut_off) = (0, 0);
        let interventions = match self.cfg.connectivity {
            Connectivity::Shield { .. } if self.track_cost => {
                for (i, c) in self.cut_off.iter_mut().enumerate() {
                    *c = !self.graph.in_largest(i);
                }
                let k = connectivity::shield(&mut self.graph, &mut self.swarm);
                for i in (0..self.cfg.n_uavs).filter(|&i| self.swarm.undone[i]) {
                    if self.cost[i] > 0.0 {
                        undone_pivotal += 1;
                    } else if self.cut_off[i] {
                        undone_cut_off += 1;
                    }
                }
                k
            }
            Connectivity::Shield { .. } => connectivity::shield(&mut self.graph, &mut self.swarm),
            Connectivity::Repair { .. } => connectivity::repair(
                &self.cfg,
                &mut self.graph,
                &mut self.swarm,
                &mut self.executed,
                &mut self.repair,
            ),
            _ => 0,
        };
        let covered =
            self.coverage
                .update(&self.terminals.pos, &self.terminals.grid, &self.swarm.pos);
        reward::write_rewards(
            &self.cfg,
            &self.graph,
            &mut self.coverage,
            &self.swarm,
            &mut self.energy,
            &mut self.terms,
            rewards,
        );
        Ok(self.record(
            rewards,
            covered,
            Charges {
                interventions,
                undone_pivotal,
                undone_cut_off,
                charged,
            },
        ))
    }

    /// `Ok` if [`Scenario::step`] may be called now, else the [`Error::Episode`] it would
    /// return: a step before the first reset, or after the episode's last step. For callers
    /// that check their own inputs before stepping (the Python bindings convert and check
    /// actions first): they can report an episode out of order with the library's message.
    pub fn can_step(&self) -> Result<()> {
        if !self.ready {
            return Err(Error::Episode("step before reset".into()));
        }
        if self.t >= self.cfg.episode_length {
            return Err(Error::Episode(format!(
                "the episode ended after {} steps; reset first",
                self.cfg.episode_length
            )));
        }
        Ok(())
    }

    fn check_step(&self, actions: &[usize], rewards: &[f64]) -> Result<()> {
        let n = self.cfg.n_uavs;
        self.can_step()?;
        if actions.len() != n || rewards.len() != n {
            return Err(Error::Episode(format!(
                "{} actions and {} reward slots for {n} UAVs",
                actions.len(),
                rewards.len()
            )));
        }
        if let Some(i) = actions.iter().position(|&a| a >= N_ACTIONS) {
            return Err(Error::Episode(format!(
                "action {} of UAV {i} is not in 0..{N_ACTIONS}",
                actions[i]
            )));
        }
        Ok(())
    }

    /// Adds the step to the episode's sums and advances the clock.
    fn record(&mut self, rewards: &[f64], covered: usize, charges: Charges) -> StepInfo {
        let Charges {
            interventions,
            undone_pivotal,
            undone_cut_off,
            charged,
        } = charges;
        let connected = self.graph.is_connected();
        let coverage = covered as f64 / self.cfg.n_terminals as f64;
        self.acc.reward += rewards.iter().sum::<f64>();
        self.acc.coverage += coverage;
        self.acc.energy += self.energy.iter().sum::<f64>();
        self.acc.connected += usize::from(connected);
        self.acc.interventions += interventions;
        self.acc.undone_pivotal += undone_pivotal;
        self.acc.undone_cut_off += undone_cut_off;
        self.acc.charged += charged;
        self.t += 1;
        StepInfo {
            covered,
            coverage,
            connected,
            interventions,
            undone_pivotal,
            undone_cut_off,
            charged,
            truncated: self.t == self.cfg.episode_length,
        }
    }

    /// Writes the observations of all UAVs (docs/scenario.md §1.6), agent-major: agent i's
    /// `obs_dim` values at `[i * obs_dim ..]`, every value in [-1, 1].
    pub fn write_observations(&mut self, out: &mut [f32]) {
        self.observer.write(
            &self.cfg,
            &self.swarm,
            &self.terminals.pos,
            &self.graph,
            &self.coverage,
            out,
        );
    }

    /// Writes the preemptive connectivity mask of the current state: `out[i * 17 + a]` is 1 if
    /// UAV `i` may take action `a` (see [`crate::env::write_action_mask`]).
    ///
    /// # Panics
    /// If `out` does not hold `n_uavs * 17` entries or `drag >= 1`.
    pub fn write_action_mask(&self, scratch: &mut MaskScratch, out: &mut [u8]) {
        safety::write_action_mask(&self.cfg, &self.swarm.pos, &self.swarm.vel, scratch, out);
    }

    /// The actions of the last step as the UAVs executed them: the ones given to
    /// [`Scenario::step`], except those the `repair` filter replaced (docs/scenario.md §1.5).
    pub fn executed_actions(&self) -> &[usize] {
        &self.executed
    }

    /// The communication graph of the current positions (links, components, adjacency).
    pub fn graph(&self) -> &CommGraph {
        &self.graph
    }

    /// The coverage of the terminals by the current positions.
    pub fn coverage(&self) -> &Coverage {
        &self.coverage
    }

    /// UAV positions.
    pub fn positions(&self) -> &[[f64; 2]] {
        &self.swarm.pos
    }

    /// UAV velocities.
    pub fn velocities(&self) -> &[[f64; 2]] {
        &self.swarm.vel
    }

    /// Terminal positions of this episode.
    pub fn terminals(&self) -> &[[f64; 2]] {
        &self.terminals.pos
    }

    /// Terminals close to `p` (a superset of those within the sensing radius): for policies.
    pub fn terminals_near(&self, p: [f64; 2], f: impl FnMut(usize)) {
        self.terminals.grid.for_each_near(p, f)
    }

    /// Per UAV, the connectivity cost c_i in {0, 1} of the last step (docs/scenario.md §1.7): 1
    /// for a pivotal mover, the UAV whose move broke the swarm; 0 before the first step, and
    /// always 0 unless [`Scenario::set_cost_tracking`] is on.
    pub fn costs(&self) -> &[f64] {
        &self.cost
    }

    /// Turns the connectivity cost (docs/scenario.md §1.7) on or off for the following steps:
    /// with it on, each step charges the pivotal movers ([`Scenario::costs`],
    /// [`StepInfo::charged`]) and, under the shield, sorts its undone moves by side
    /// ([`StepInfo::undone_pivotal`], [`StepInfo::undone_cut_off`]). Off by default, since a
    /// step that breaks the swarm then costs graph rebuilds; the dynamics, rewards and every
    /// other metric are the same either way.
    pub fn set_cost_tracking(&mut self, on: bool) {
        self.track_cost = on;
        if !on {
            self.cost.iter_mut().for_each(|c| *c = 0.0);
        }
    }

    /// Per UAV, the terms of the last step's reward (zero before the first step).
    pub fn reward_terms(&self) -> &[RewardTerms] {
        &self.terms
    }

    /// Per UAV, whether the safety layer changed its move at the last step (docs/scenario.md
    /// §1.5): undone by the shield, or replaced (or undone) by the `repair` filter; always false
    /// in the other connectivity modes and before the first step.
    pub fn undone(&self) -> &[bool] {
        &self.swarm.undone
    }

    /// Per UAV, energy_i of the last step (0.5 before the first).
    pub fn energy(&self) -> &[f64] {
        &self.energy
    }

    /// Steps taken in this episode.
    pub fn steps(&self) -> usize {
        self.t
    }

    /// Metrics of the episode so far (docs/scenario.md §1.4); all zero before the first step.
    pub fn episode_metrics(&self) -> EpisodeMetrics {
        let steps = self.t.max(1) as f64;
        EpisodeMetrics {
            reward: self.acc.reward / self.cfg.n_uavs as f64,
            coverage: self.acc.coverage / steps,
            energy: self.acc.energy / (steps * self.cfg.n_uavs as f64),
            connectivity: self.acc.connected as f64 / steps,
            interventions: self.acc.interventions,
            undone_pivotal: self.acc.undone_pivotal,
            undone_cut_off: self.acc.undone_cut_off,
            charged: self.acc.charged,
        }
    }
}
