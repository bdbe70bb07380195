//! The multi-UAV coverage scenario (paper §3.1 and §4.2; docs/scenario.md §1).
//!
//! A [`Scenario`] is one map with `n` UAVs and static terminals; [`VecEnv`] steps the parallel
//! scenarios of one PPO update together (§4.3), in the spirit of PettingZoo's parallel API,
//! writing into caller-provided buffers. One file per concept:
//!
//! | file | concept |
//! |---|---|
//! | `config.rs` | [`EnvConfig`]: every field of docs/scenario.md §1, defaults from §4.2 |
//! | `state.rs` | the swarm (positions, velocities, the moves of this step) and the terminals |
//! | `placement.rs` | initial placement: terminal layouts, a connected swarm at rest (docs/scenario.md §1.1) |
//! | `dynamics.rs` | one step of the UAV dynamics (§3.1.2, docs/scenario.md §1.3) |
//! | `comm_graph.rs` | [`CommGraph`]: links within comm range, components, A and D^-1/2 A D^-1/2 (§3.2.1) |
//! | `connectivity.rs` | connectivity preservation: the shield and the penalty term (docs/scenario.md §1.5) |
//! | `pivotal.rs` | the connectivity cost of the pivotal movers, spanning-tree link lengths (docs/scenario.md §1.7) |
//! | `coverage.rs` | [`Coverage`]: which UAVs cover which terminals (§3.1.3) |
//! | `reward.rs` | individual, group and energy terms of the reward (§3.1.3, §4.3) |
//! | `observation.rs` | the observation of each agent (§3.1.2, docs/scenario.md §1.6) |
//! | `scenario.rs` | [`Scenario`]: reset, step (integrate, shield, cover, reward) and metrics |
//! | `grid.rs` | a uniform grid: radius queries in O(points nearby) |
//!
//! [`CommGraph::of`] and [`Coverage::of`] compute the graph and the coverage of any set of
//! positions, so that output formats (e.g. the scenes of `render`) take the physics from here. All
//! arithmetic is plain scalar IEEE f64, so an episode is fully determined by its initial state and
//! its actions (docs/scenario.md §4). This module depends only on `rng`, `error` and `names`.

mod comm_graph;
mod config;
mod connectivity;
mod coverage;
mod dynamics;
mod grid;
mod observation;
mod pivotal;
mod placement;
mod reward;
mod safety;
mod scenario;
mod state;
mod vec_env;

pub use comm_graph::{CommGraph, Neighbors};
pub use config::{
    ActionMask, Connectivity, EnvConfig, GroupReward, IndividualReward, POSITION_BITS,
    TerminalLayout,
};
pub use coverage::Coverage;
use grid::Grid;
pub use pivotal::spanning_tree_lengths;
pub use reward::RewardTerms;
pub use safety::{MaskScratch, nearest_allowed, write_action_mask};
pub use scenario::{EpisodeMetrics, Scenario, StepInfo};
pub use vec_env::{DENSE_MAX_UAVS, VecEnv, VecStep};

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

/// The 17 actions (docs/scenario.md §1.2): (magnitude class, unit direction). Directions are k * 45
/// degrees counter-clockwise from east (E, NE, N, NW, W, SW, S, SE); diagonals are exactly (±1/sqrt
/// 2, ±1/sqrt 2), axes exactly 0 and ±1.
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

/// Squared distance; every radius test of the scenario compares it with a squared radius
/// (inclusive, docs/scenario.md §1.3), so that all of them round alike.
/// The acceleration of action `a` (docs/scenario.md §1.2): its thrust's magnitude (0,
/// `accel_low` or `accel_high`) along its direction.
pub fn action_accel(cfg: &EnvConfig, a: usize) -> [f64; 2] {
    let (thrust, dir) = ACTIONS[a];
    let mag = match thrust {
        Thrust::Zero => 0.0,
        Thrust::Low => cfg.accel_low,
        Thrust::High => cfg.accel_high,
    };
    [mag * dir[0], mag * dir[1]]
}

fn dist2(a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    dx * dx + dy * dy
}
