//! The parallel scenarios of one PPO update (§4.3: five), stepped together.

use super::{EnvConfig, MaskScratch, N_ACTIONS, Neighbors, Scenario, StepInfo};
use crate::error::{Error, Result};
use crate::rng::{self, Stream};
use rand_chacha::ChaCha8Rng;

/// The largest swarm whose adjacency [`VecEnv::buffers`] keeps dense (the graph aggregator's
/// limit for its dense form, docs/scenario.md §2.1): `n x n` floats per scenario and step cost
/// `n` per agent-step, which above a few dozen UAVs outweighs the rest of the step.
pub const DENSE_MAX_UAVS: usize = 32;

/// Caller-owned buffers for [`VecEnv`], laid out scenario-major: agent i of scenario s is
/// sample `s * n + i`. Sized once by [`VecEnv::buffers`]; stepping allocates nothing.
#[derive(Debug, Clone, Default)]
pub struct VecStep {
    /// Observations, `obs_dim` values per sample.
    pub obs: Vec<f32>,
    /// Adjacency, one n x n row-major matrix per scenario, written only when it has room for
    /// them: [`VecEnv::buffers`] sizes it for swarms of up to [`DENSE_MAX_UAVS`] UAVs and leaves
    /// it empty above (resize it to `scenarios n n` to have it anyway).
    pub adj: Vec<f32>,
    /// The same graphs as neighbour lists, one row per sample (ids within the scenario),
    /// always written.
    pub nbrs: Neighbors,
    /// With [`EnvConfig::action_mask`]: the allowed actions, 17 per sample (see
    /// [`Scenario::write_action_mask`]); empty otherwise.
    pub mask: Vec<u8>,
    /// Rewards, one per sample.
    pub rewards: Vec<f64>,
    /// The connectivity cost of the step, one per sample ([`Scenario::costs`]; 0 unless
    /// [`VecEnv::set_cost_tracking`] is on).
    pub costs: Vec<f64>,
    /// Per-scenario step info.
    pub infos: Vec<StepInfo>,
    /// Whether the episodes reached their time limit (they all have the same length).
    pub truncated: bool,
}

/// `cfg.scenarios` scenarios with independent placement streams of one master seed.
#[derive(Debug, Clone)]
pub struct VecEnv {
    cfg: EnvConfig,
    scenarios: Vec<Scenario>,
    mask: MaskScratch,
}

impl VecEnv {
    /// Scenario k draws its placements from stream `Scenario(k)` of `seed`.
    pub fn new(cfg: EnvConfig, seed: u64) -> Result<Self> {
        cfg.validate()?;
        let scenarios = (0..cfg.scenarios)
            .map(|k| Scenario::new(cfg.clone(), rng::stream(seed, Stream::Scenario(k as u32))))
            .collect::<Result<_>>()?;
        Ok(VecEnv {
            cfg,
            scenarios,
            mask: MaskScratch::default(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &EnvConfig {
        &self.cfg
    }

    /// Buffers of the right sizes for [`VecEnv::reset`] and [`VecEnv::step`].
    pub fn buffers(&self) -> VecStep {
        let (s, n) = (self.cfg.scenarios, self.cfg.n_uavs);
        VecStep {
            obs: vec![0.0; s * n * self.cfg.obs_dim()],
            adj: vec![0.0; if n <= DENSE_MAX_UAVS { s * n * n } else { 0 }],
            nbrs: Neighbors::default(),
            mask: if self.cfg.action_mask.is_on() {
                vec![1; s * n * N_ACTIONS]
            } else {
                Vec::new()
            },
            rewards: vec![0.0; s * n],
            costs: vec![0.0; s * n],
            infos: vec![StepInfo::default(); s],
            truncated: false,
        }
    }

    /// Turns the connectivity cost on or off in every scenario
    /// ([`Scenario::set_cost_tracking`]); [`VecStep::costs`] stays 0 while it is off.
    pub fn set_cost_tracking(&mut self, on: bool) {
        self.scenarios
            .iter_mut()
            .for_each(|s| s.set_cost_tracking(on));
    }

    /// The scenarios.
    pub fn scenarios(&self) -> &[Scenario] {
        &self.scenarios
    }

    /// The scenarios, to step each on its own (the training rollout steps them on several
    /// threads, each writing straight into its share of the rollout buffer).
    pub fn scenarios_mut(&mut self) -> &mut [Scenario] {
        &mut self.scenarios
    }

    /// The placement streams, for a checkpoint.
    pub fn rngs(&self) -> Vec<ChaCha8Rng> {
        self.scenarios.iter().map(|s| s.rng().clone()).collect()
    }

    /// Restores the placement streams saved by [`VecEnv::rngs`].
    pub fn set_rngs(&mut self, rngs: Vec<ChaCha8Rng>) -> Result<()> {
        if rngs.len() != self.scenarios.len() {
            return Err(Error::Checkpoint(format!(
                "{} scenario streams for {} scenarios",
                rngs.len(),
                self.scenarios.len()
            )));
        }
        for (s, r) in self.scenarios.iter_mut().zip(rngs) {
            s.set_rng(r);
        }
        Ok(())
    }

    /// Starts new episodes everywhere and writes the first observations and adjacency. With
    /// `Some(seed)` the placement streams restart from that seed first.
    pub fn reset(&mut self, seed: Option<u64>, out: &mut VecStep) -> Result<()> {
        if let Some(seed) = seed {
            for (k, s) in self.scenarios.iter_mut().enumerate() {
                s.set_rng(rng::stream(seed, Stream::Scenario(k as u32)));
            }
        }
        for s in &mut self.scenarios {
            s.reset()?;
        }
        out.truncated = false;
        out.costs.iter_mut().for_each(|c| *c = 0.0);
        self.observe(out);
        Ok(())
    }

    /// One step of every scenario; `actions` holds one action per sample.
    pub fn step(&mut self, actions: &[usize], out: &mut VecStep) -> Result<()> {
        let n = self.cfg.n_uavs;
        if actions.len() != n * self.scenarios.len() {
            return Err(Error::Episode(format!(
                "{} actions for {} agents",
                actions.len(),
                n * self.scenarios.len()
            )));
        }
        for (k, s) in self.scenarios.iter_mut().enumerate() {
            let r = &mut out.rewards[k * n..(k + 1) * n];
            out.infos[k] = s.step(&actions[k * n..(k + 1) * n], r)?;
            out.costs[k * n..(k + 1) * n].copy_from_slice(s.costs());
        }
        out.truncated = out.infos.iter().all(|i| i.truncated);
        self.observe(out);
        Ok(())
    }

    fn observe(&mut self, out: &mut VecStep) {
        let (n, dim) = (self.cfg.n_uavs, self.cfg.obs_dim());
        let dense = out.adj.len() == self.scenarios.len() * n * n;
        out.nbrs.clear();
        for (k, s) in self.scenarios.iter_mut().enumerate() {
            s.write_observations(&mut out.obs[k * n * dim..(k + 1) * n * dim]);
            if dense {
                s.graph()
                    .write_adjacency(&mut out.adj[k * n * n..(k + 1) * n * n]);
            }
            s.graph().append_lists(&mut out.nbrs);
            if self.cfg.action_mask.is_on() {
                let w = n * N_ACTIONS;
                s.write_action_mask(&mut self.mask, &mut out.mask[k * w..(k + 1) * w]);
            }
        }
    }
}
