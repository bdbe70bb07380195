//! The multi-UAV coverage scenario (paper §3.1 and §4.2; SPEC section 1).
//!
//! A [`Scenario`] is one map with `n` UAVs and static terminals; [`VecEnv`] steps the parallel
//! scenarios of one PPO update together, in the spirit of PettingZoo's parallel API, writing
//! into caller-provided buffers. All arithmetic is plain scalar IEEE f64, so an episode is fully
//! determined by its initial state and its actions.

mod config;
mod grid;
mod scenario;
mod vec_env;

pub use config::{
    Connectivity, EnvConfig, GroupReward, IndividualReward, POSITION_BITS, TerminalLayout,
};
pub use grid::Grid;
pub use scenario::{EpisodeMetrics, Scenario, StepInfo};
pub use vec_env::{VecEnv, VecStep};

/// Number of discrete actions (§3.1.2): hover, then 8 directions at two magnitudes.
pub const N_ACTIONS: usize = 17;

/// Acceleration magnitude class of an action.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Thrust {
    /// No acceleration (action 0).
    Zero,
    /// `accel_low` (actions 1-8).
    Low,
    /// `accel_high` (actions 9-16).
    High,
}

const D: f64 = std::f64::consts::FRAC_1_SQRT_2;

/// The 17 actions (SPEC 1.2): (magnitude class, unit direction). Directions are k * 45 degrees
/// counter-clockwise from east (E, NE, N, NW, W, SW, S, SE); diagonals are exactly
/// (±1/sqrt 2, ±1/sqrt 2), axes exactly 0 and ±1.
pub const ACTIONS: [(Thrust, [f64; 2]); N_ACTIONS] = [
    (Thrust::Zero, [0.0, 0.0]),
    (Thrust::Low, [1.0, 0.0]),
    (Thrust::Low, [D, D]),
    (Thrust::Low, [0.0, 1.0]),
    (Thrust::Low, [-D, D]),
    (Thrust::Low, [-1.0, 0.0]),
    (Thrust::Low, [-D, -D]),
    (Thrust::Low, [0.0, -1.0]),
    (Thrust::Low, [D, -D]),
    (Thrust::High, [1.0, 0.0]),
    (Thrust::High, [D, D]),
    (Thrust::High, [0.0, 1.0]),
    (Thrust::High, [-D, D]),
    (Thrust::High, [-1.0, 0.0]),
    (Thrust::High, [-D, -D]),
    (Thrust::High, [0.0, -1.0]),
    (Thrust::High, [D, -D]),
];

/// Weight of the group reward (§3.1.3: 0.1).
pub const GROUP_WEIGHT: f64 = 0.1;
