//! # sbppo: Shared Backbone PPO for multi-UAV coverage with connection preservation
//!
//! A from-scratch, dependency-light implementation of the paper "Shared Backbone PPO for
//! Multi-UAV Communication Coverage with Connection Preservation" (Jiang). One module per
//! concept, in layers that only call downwards (no module calls one above it):
//!
//! | layer | modules | what |
//! |---|---|---|
//! | front end | `main.rs` and `cli/` (the `sbppo` binary, behind the `cli` feature) | the command line |
//! | studies | [`experiment`], [`report`], [`bench`](mod@bench), [`export`] | the paper's sweep over seeds, shards and ablations; its summary and figures; throughput; a trained actor as a blob for the on-board runtime `sbppo-actor` |
//! | training | [`ppo`] | rollout buffer -> GAE -> clipped surrogate and value losses -> two gradient branches -> routing -> Adam (§3.2.3, Algorithm 1) |
//! | models, policies, formats | [`nn`], [`policy`], [`trace`], [`render`], [`checkpoint`] | layers with manual backprop and the six architectures of §3.2.2; the baselines; CSV traces and replay; SVG scenes and charts; checkpoint files |
//! | scenario | [`env`](mod@env) | the coverage scenario of §3.1 and §4.2 (placement, dynamics, reward, connectivity, observations, adjacency) |
//! | base | [`rng`], [`error`], [`names`], [`fsutil`], [`json`], `flat` | random streams, the error type, named enums, atomic writes, JSON text, config structs as `key=value` pairs |
//!
//! Where the paper's equations live: dynamics, reward and the connectivity shield in
//! [`env`](mod@env); the graph aggregator `h = alpha x + (1 - alpha) D^-1/2 A D^-1/2 x` (§3.2.1) in
//! [`nn::graph`]; the architectures in [`nn::model`]; GAE in [`ppo::gae()`]; the clipped
//! surrogate and value losses in [`ppo::loss`]; the shared backbone's gradient routing in
//! [`ppo::routing`]; the update in [`ppo::update`].
//!
//! Every random stream derives from one master seed ([`rng`]); the same seed, config and
//! binary give the same bits whatever the thread count.
//!
//! # Example: a scenario, a baseline, and two training iterations
//! ```
//! use sbppo::env::{EnvConfig, Scenario};
//! use sbppo::policy::{Heuristic, Policy};
//! use sbppo::ppo::{PpoConfig, TrainConfig, Trainer};
//!
//! # fn main() -> sbppo::Result<()> {
//! // One episode of the paper's scenario (10 UAVs, 120 terminals) under the heuristic.
//! let cfg = EnvConfig::default();
//! let mut scenario = Scenario::seeded(cfg.clone(), 7)?;
//! scenario.reset()?;
//! let (n, mut heuristic) = (cfg.n_uavs, Heuristic::default());
//! let (mut obs, mut actions, mut rewards) = (vec![0.0; n * cfg.obs_dim()], vec![0; n], vec![0.0; n]);
//! loop {
//!     scenario.write_observations(&mut obs);
//!     heuristic.act(&scenario, &obs, &mut actions);
//!     if scenario.step(&actions, &mut rewards)?.truncated {
//!         break;
//!     }
//! }
//! assert!(scenario.episode_metrics().coverage > 0.0);
//!
//! // Two iterations of the paper's method on a small version of it.
//! let mut trainer = Trainer::new(TrainConfig {
//!     env: EnvConfig { episode_length: 10, scenarios: 2, ..cfg },
//!     ppo: PpoConfig { iterations: 2, epochs: 2, minibatches: 2, ..PpoConfig::default() },
//!     ..TrainConfig::default()
//! })?;
//! while !trainer.finished() {
//!     let log = trainer.iterate()?;
//!     println!("iteration {}: reward {:.1}", log.iteration, log.episode.reward);
//! }
//! # Ok(())
//! # }
//! ```

pub mod bench;
pub mod checkpoint;
pub mod env;
pub mod error;
pub mod experiment;
pub mod export;
mod flat;
pub mod fsutil;
pub mod json;
pub mod names;
pub mod nn;
pub mod policy;
pub mod ppo;
pub mod render;
pub mod report;
pub mod rng;
pub mod runs;
pub mod trace;

pub use error::{Error, Result};
