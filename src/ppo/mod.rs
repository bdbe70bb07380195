//! Shared Backbone PPO (paper §3.2.3, Algorithm 1; docs/scenario.md §3 and §4), in the order data
//! flows:
//!
//! - [`rollout`]: one episode in every parallel scenario into a [`RolloutBuffer`];
//! - [`gae()`]: generalised advantage estimation with the time-limit bootstrap;
//!   [`ValueNorm`]: the critic's running return statistics;
//! - [`update`]: epochs of minibatches: [`normalize_advantages`], the clipped surrogate and
//!   value losses of [`loss`] ([`policy_loss`], [`value_loss`]), the backward into two branch
//!   buffers, per-branch clipping and the shared backbone's [`routing`] ([`clip_and_combine`]),
//!   and the Adam step ([`apply_update`]);
//! - [`Trainer`]: the whole training state, one [`Trainer::iterate`] per iteration, and its
//!   [`Checkpoint`] for exact resume; [`Learned`]: a trained actor as a policy;
//! - [`WarmStart`]: the optional warm start from the heuristic (behaviour cloning, DAgger, a
//!   critic warm-up, then PPO with a fading cross-entropy), phases of the trainer's iterations.
//!
//! Run directories (metrics files, curves, resume) are the business of `sbppo::runs`, above
//! this module.
//!
//! # Example: two iterations of a tiny run
//! ```
//! use sbppo::env::EnvConfig;
//! use sbppo::ppo::{PpoConfig, TrainConfig, Trainer};
//!
//! # fn main() -> sbppo::Result<()> {
//! let cfg = TrainConfig {
//!     env: EnvConfig { episode_length: 8, scenarios: 2, ..EnvConfig::default() },
//!     ppo: PpoConfig { iterations: 2, epochs: 2, minibatches: 2, ..PpoConfig::default() },
//!     ..TrainConfig::default() // gcn-shared, critic routing
//! };
//! let mut trainer = Trainer::new(cfg)?;
//! while !trainer.finished() {
//!     let log = trainer.iterate()?;
//!     assert!(log.policy_loss.is_finite() && log.episode.coverage >= 0.0);
//! }
//! assert_eq!(trainer.checkpoint().iteration, 2);
//! # Ok(())
//! # }
//! ```

mod cost;
mod gae;
mod learned;
pub mod loss;
mod memory;
pub mod rollout;
pub mod routing;
mod trainer;
pub mod update;
mod value_norm;
pub mod warm;

pub use cost::{ConnectivityCost, PidLagrangian, shaped};
pub use gae::gae;
pub use learned::{Acting, Learned};
pub use loss::{LossConfig, PolicyStats, cross_entropy, mask_loss, policy_loss, value_loss};
pub use memory::{MAX_RUN_BYTES, Memory};
pub use rollout::RolloutBuffer;
pub use routing::{GradNorms, Routing, clip_and_combine, combine};
pub use trainer::{Checkpoint, IterationLog, NUMERICS, Trainer};
pub use update::{MAX_CHUNKS, Objective, Phases, apply_update, normalize_advantages};
pub use value_norm::ValueNorm;
pub use warm::{Phase, WarmLog, WarmStart};

use crate::env::EnvConfig;
use crate::error::check::{count, implied, non_negative, positive, unit_interval};
use crate::error::{Error, Result};
use crate::nn::{AdamConfig, Arch};
use serde::{Deserialize, Serialize};

/// The largest rollout buffer a configuration may imply (4 GiB; the paper's needs 5 MB).
const MAX_ROLLOUT_BYTES: u128 = 4 << 30;

/// PPO hyper-parameters (docs/scenario.md §3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PpoConfig {
    /// Iterations; one is a full episode in each parallel scenario, then an update (2000).
    pub iterations: usize,
    /// Discount (0.99).
    pub gamma: f64,
    /// GAE lambda (0.95).
    pub lambda: f64,
    /// Passes over the rollout per update (10).
    pub epochs: usize,
    /// Minibatches per epoch, each of whole time steps (4).
    pub minibatches: usize,
    /// Chunks of whole time steps each minibatch is split into (8; ours): their gradients are
    /// summed in chunk order, so the chunks run on any number of threads with the same bits,
    /// and up to this many threads share an update (docs/scenario.md §4).
    pub chunks: usize,
    /// Clip range epsilon (0.2).
    pub clip_eps: f64,
    /// Entropy bonus coefficient (0.01).
    pub entropy_coef: f64,
    /// Global-norm clip of each gradient branch (0.5).
    pub max_grad_norm: f64,
    /// Train the critic on returns standardised by running statistics (on; ours).
    pub value_norm: bool,
    /// Adam hyper-parameters (lr 5e-4, betas 0.9 / 0.999, eps 1e-5).
    pub adam: AdamConfig,
    /// The adaptive connectivity cost (docs/scenario.md §1.7; ours, off by default). A config
    /// without the field (written before it existed) reads as `off`.
    #[serde(default)]
    pub connectivity_cost: ConnectivityCost,
    /// Weight of the auxiliary mask loss `mean(-ln P_allowed)` added to the actor's loss
    /// (docs/scenario.md §3; ours, 0: off; [`mask_loss`]): it teaches the raw network the action
    /// mask. Must be finite and >= 0; above 0 it needs `env.action_mask` on. A configuration or
    /// checkpoint written before it existed reads as 0; `config.json` leaves it out at 0.
    #[serde(
        default,
        deserialize_with = "crate::checkpoint::added_in_4",
        skip_serializing_if = "crate::json::omit_zero"
    )]
    pub mask_loss_coef: f64,
}

impl PpoConfig {
    /// The loss hyper-parameters.
    pub fn loss(&self) -> LossConfig {
        LossConfig {
            clip_eps: self.clip_eps,
            entropy_coef: self.entropy_coef,
        }
    }
}

impl Default for PpoConfig {
    fn default() -> Self {
        PpoConfig {
            iterations: 2000,
            gamma: 0.99,
            lambda: 0.95,
            epochs: 10,
            minibatches: 4,
            chunks: 8,
            clip_eps: 0.2,
            entropy_coef: 0.01,
            max_grad_norm: 0.5,
            value_norm: true,
            adam: AdamConfig::default(),
            connectivity_cost: ConnectivityCost::Off,
            mask_loss_coef: 0.0,
        }
    }
}

/// The whole experiment of one training run in one place: the scenario, the network and PPO.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    /// The master seed of every random stream (docs/scenario.md §4).
    pub seed: u64,
    /// The scenario (docs/scenario.md §1).
    pub env: EnvConfig,
    /// The architecture (docs/scenario.md §2.2; the paper's method `gcn-shared` by default).
    pub arch: Arch,
    /// Which branch's gradient updates the shared backbone (docs/scenario.md §2.3; `critic`, the
    /// paper's).
    pub routing: Routing,
    /// The aggregator's self weight alpha (0.5, §3.2.1).
    pub alpha: f64,
    /// PPO (docs/scenario.md §3).
    pub ppo: PpoConfig,
    /// The warm start from the heuristic (docs/scenario.md §3.2; `off`, the paper's method, by
    /// default).
    pub warm_start: WarmStart,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            seed: 0,
            env: EnvConfig::default(),
            arch: Arch::default(),
            routing: Routing::default(),
            alpha: 0.5,
            ppo: PpoConfig::default(),
            warm_start: WarmStart::Off,
        }
    }
}

impl TrainConfig {
    /// Checks every field, then what they imply together: the rollout buffer, the checkpoint's
    /// size and the run's memory ([`TrainConfig::memory`], at most [`MAX_RUN_BYTES`]); the
    /// error names the first invalid one.
    pub fn validate(&self) -> Result<()> {
        self.env.validate()?;
        unit_interval("alpha", self.alpha)?;
        let p = &self.ppo;
        count("ppo.iterations", p.iterations, 1, 10_000_000)?;
        unit_interval("ppo.gamma", p.gamma)?;
        unit_interval("ppo.lambda", p.lambda)?;
        count("ppo.epochs", p.epochs, 1, 1_000)?;
        // A minibatch holds at least one whole time step of one scenario.
        count(
            "ppo.minibatches",
            p.minibatches,
            1,
            self.env.episode_length * self.env.scenarios,
        )?;
        count("ppo.chunks", p.chunks, 1, MAX_CHUNKS)?;
        positive("ppo.clip_eps", p.clip_eps)?;
        non_negative("ppo.entropy_coef", p.entropy_coef)?;
        positive("ppo.max_grad_norm", p.max_grad_norm)?;
        positive("ppo.adam.lr", p.adam.lr)?;
        positive("ppo.adam.eps", p.adam.eps)?;
        for (f, b) in [
            ("ppo.adam.beta1", p.adam.beta1),
            ("ppo.adam.beta2", p.adam.beta2),
        ] {
            if !(0.0..1.0).contains(&b) {
                return Err(Error::config(f, format!("must be in [0, 1), got {b}")));
            }
        }
        p.connectivity_cost.validate(&self.env)?;
        non_negative("ppo.mask_loss_coef", p.mask_loss_coef)?;
        if p.mask_loss_coef > 0.0 && !self.env.action_mask.is_on() {
            return Err(Error::config(
                "ppo.mask_loss_coef",
                format!(
                    "needs env.action_mask on or v2 (the loss teaches the mask), got {} with \
                     the mask off",
                    p.mask_loss_coef
                ),
            ));
        }
        // The rollout buffer holds every step of every scenario: observations, adjacency and
        // eight per-sample values (action, log-prob, value, reward, cost, advantage, return,
        // target).
        let e = &self.env;
        let samples = (e.episode_length * e.scenarios) as u128 * e.n_uavs as u128;
        let bytes = samples * (4 * (e.obs_dim() + e.n_uavs) as u128 + 56);
        implied(
            "env.episode_length",
            "bytes of rollout buffer (episode_length x scenarios x n_uavs samples)",
            bytes,
            MAX_ROLLOUT_BYTES,
        )?;
        if self.warm_start.prior().is_some() && self.env.accel_high <= 0.0 {
            return Err(Error::config(
                "warm_start",
                "residual needs env.accel_high > 0 (the prior's temperature is in its units)",
            ));
        }
        self.warm_start.validate()?;
        self.validate_memory()
    }
}
