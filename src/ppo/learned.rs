//! The trained actor as a [`Policy`]: actions sampled from its categorical head.

use super::trainer::model_for;
use super::{Checkpoint, TrainConfig};
use crate::env::{MaskScratch, N_ACTIONS, Scenario};
use crate::error::Result;
use crate::nn::{Model, Workspace, greedy, sample};
use crate::policy::Policy;
use crate::rng::{self, Stream};
use rand_chacha::ChaCha8Rng;

/// How a [`Learned`] policy acts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Acting {
    /// The most probable action instead of a sample.
    pub greedy: bool,
    /// The raw network: no action mask even if the scenario has one (see
    /// [`crate::env::EnvConfig::action_mask`]).
    pub no_mask: bool,
}

/// A trained (or freshly initialised) network acting through its actor branch, sampling from
/// the `Actions` stream of the evaluation seed (or greedily), under the scenario's action mask
/// when it has one.
pub struct Learned {
    model: Model,
    params: Vec<f32>,
    ws: Workspace<f32>,
    rng: ChaCha8Rng,
    adj: Vec<f32>,
    logp: Vec<f32>,
    acting: Acting,
    mask: Vec<u8>,
    scratch: MaskScratch,
}

impl Learned {
    /// The policy of a checkpoint, sampling with stream `Actions` of `seed`.
    pub fn from_checkpoint(ck: &Checkpoint, seed: u64) -> Result<Self> {
        Ok(Self::new(ck.model()?, ck.params.clone(), seed))
    }

    /// The untrained policy of a configuration (its initial parameters, as training starts).
    pub fn initial(cfg: &TrainConfig, seed: u64) -> Result<Self> {
        let model = model_for(cfg)?;
        let params = model.init_params::<f32, _>(&mut rng::stream(cfg.seed, Stream::Init));
        Ok(Self::new(model, params.values, seed))
    }

    /// Acts as `acting` says.
    pub fn with(mut self, acting: Acting) -> Self {
        self.acting = acting;
        self
    }

    fn new(model: Model, params: Vec<f32>, seed: u64) -> Self {
        let n = model.config().n_agents;
        Learned {
            model,
            params,
            ws: Workspace::new(),
            rng: rng::stream(seed, Stream::Actions),
            adj: vec![0.0; n * n],
            logp: vec![0.0; n],
            acting: Acting::default(),
            mask: vec![1; n * N_ACTIONS],
            scratch: MaskScratch::default(),
        }
    }
}

impl Policy for Learned {
    fn act(&mut self, scenario: &Scenario, obs: &[f32], actions: &mut [usize]) {
        scenario.graph().write_adjacency(&mut self.adj);
        let masked = scenario.config().action_mask && !self.acting.no_mask;
        if masked {
            scenario.write_action_mask(&mut self.scratch, &mut self.mask);
        }
        let mask = masked.then_some(&self.mask[..]);
        let out = self
            .model
            .forward(&self.params, &mut self.ws, obs, &self.adj, 1);
        if self.acting.greedy {
            greedy(out.logits, mask, actions);
        } else {
            sample(out.logits, mask, &mut self.rng, actions, &mut self.logp);
        }
    }
}
