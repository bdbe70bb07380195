//! # sbppo: Shared Backbone PPO for multi-UAV coverage with connection preservation
//!
//! A from-scratch, dependency-light implementation of the paper "Shared Backbone PPO for
//! Multi-UAV Communication Coverage with Connection Preservation" (Jiang). Data flows one way,
//! one module per concept:
//!
//! - [`env`](mod@env): the coverage scenario of §3.1 and §4.2 (placement, dynamics, reward,
//!   connectivity preservation, observations, adjacency), stepped in parallel by
//!   [`env::VecEnv`];
//! - [`policy`]: the [`policy::Policy`] trait and the `random`, `hover` and `heuristic`
//!   baselines; [`trace`] and [`render`]: episodes as CSV traces, replay, SVG scenes and charts;
//! - [`nn`]: hand-written layers with manual backprop on faer matrices, the six architectures
//!   of §3.2.2, losses, gradient buffers and Adam;
//! - [`ppo`]: rollout buffer -> GAE -> losses -> two gradient branches -> routing -> Adam
//!   (Algorithm 1), checkpoints ([`checkpoint`]) and exact resume;
//! - [`experiment`] and [`report`]: the paper's comparison over seeds, shards and ablations;
//! - [`export`]: a trained actor as a blob for the on-board runtime `sbppo-actor`.
//!
//! Every random stream derives from one master seed ([`rng`]); the same seed, config and
//! binary give the same bits whatever the thread count.

pub mod bench;
pub mod checkpoint;
pub mod env;
pub mod error;
pub mod experiment;
pub mod export;
pub mod fsutil;
pub mod nn;
pub mod policy;
pub mod ppo;
pub mod render;
pub mod report;
pub mod rng;
pub mod trace;

pub use error::{Error, Result};
