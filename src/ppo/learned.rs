//! The trained actor as a [`Policy`]: actions sampled from its categorical head.

use super::trainer::model_for;
use super::{Checkpoint, TrainConfig};
use crate::env::Scenario;
use crate::error::Result;
use crate::nn::{Model, Workspace, sample};
use crate::policy::Policy;
use crate::rng::{self, Stream};
use rand_chacha::ChaCha8Rng;

/// A trained (or freshly initialised) network acting through its actor branch, sampling from
/// the `Actions` stream of the evaluation seed.
pub struct Learned {
    model: Model,
    params: Vec<f32>,
    ws: Workspace<f32>,
    rng: ChaCha8Rng,
    adj: Vec<f32>,
    logp: Vec<f32>,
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

    fn new(model: Model, params: Vec<f32>, seed: u64) -> Self {
        let n = model.config().n_agents;
        Learned {
            model,
            params,
            ws: Workspace::new(),
            rng: rng::stream(seed, Stream::Actions),
            adj: vec![0.0; n * n],
            logp: vec![0.0; n],
        }
    }
}

impl Policy for Learned {
    fn act(&mut self, scenario: &Scenario, obs: &[f32], actions: &mut [usize]) {
        scenario.graph().write_adjacency(&mut self.adj);
        let out = self
            .model
            .forward(&self.params, &mut self.ws, obs, &self.adj, 1);
        sample(out.logits, &mut self.rng, actions, &mut self.logp);
    }
}
