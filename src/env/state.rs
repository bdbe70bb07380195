//! The state a scenario steps: the swarm's kinematics and the terminals with their spatial index.

use super::Grid;
use super::config::EnvConfig;

/// The UAVs: positions and velocities, and what this step's shield needs to undo a move.
#[derive(Debug, Clone)]
pub(super) struct Swarm {
    pub pos: Vec<[f64; 2]>,
    pub vel: Vec<[f64; 2]>,
    /// Positions before this step's move.
    pub prev_pos: Vec<[f64; 2]>,
    /// Velocities before this step's move (the `repair` filter moves a UAV again from them).
    pub prev_vel: Vec<[f64; 2]>,
    /// Whether the safety layer changed the UAV's move this step: undone by the shield, or
    /// replaced (or, as a last resort, undone) by the `repair` filter.
    pub undone: Vec<bool>,
}

impl Swarm {
    pub fn new(n: usize) -> Self {
        Swarm {
            pos: vec![[0.0; 2]; n],
            vel: vec![[0.0; 2]; n],
            prev_pos: vec![[0.0; 2]; n],
            prev_vel: vec![[0.0; 2]; n],
            undone: vec![false; n],
        }
    }

    /// Puts UAV `i` back where it was before this step's move, at rest (docs/scenario.md §1.5).
    pub fn undo(&mut self, i: usize) {
        self.pos[i] = self.prev_pos[i];
        self.vel[i] = [0.0; 2];
        self.undone[i] = true;
    }
}

/// The terminals of the episode, indexed for radius queries up to the larger of the sensing
/// and coverage radii.
#[derive(Debug, Clone)]
pub(super) struct Terminals {
    pub pos: Vec<[f64; 2]>,
    pub grid: Grid,
}

impl Terminals {
    pub fn new(cfg: &EnvConfig) -> Self {
        Terminals {
            pos: vec![[0.0; 2]; cfg.n_terminals],
            grid: Grid::new(cfg.map_size, cfg.sensing_radius.max(cfg.coverage_radius)),
        }
    }

    /// Re-indexes the terminals after they moved (at each reset).
    pub fn reindex(&mut self) {
        self.grid.rebuild(&self.pos);
    }
}
