//! The observation of docs/scenario.md §1.6, computed on board from the UAV's own sensor data,
//! with the same `f64` arithmetic in the same order as the simulator's writer (`sbppo::env`), so
//! that the policy sees in flight exactly the numbers it was trained on.
//!
//! Agent `i`'s observation, every value in `[-1, 1]`:
//! 1. its id one-hot (`n` entries);
//! 2. its position, each axis quantised to `floor(x / map (2^bits - 1))` and written as `bits`
//!    0/1 entries, least significant bit first, x then y;
//! 3. its velocity over `v_max`, clamped (2);
//! 4. the nearest sensed terminals within the sensing radius, nearest first:
//!    `(1, dx / r_s, dy / r_s)` each with `d = terminal - self`, zero-padded (`3 k_t`);
//! 5. the nearest other UAVs within communication range, the same way with `r_c` (`3 k_u`).
//!
//! Distances are compared squared (`dx dx + dy dy`, never a square root) and ties go to the
//! lower index, as in the simulator.

use core::fmt;

/// What the observation writer needs of the scenario (stored in the blob header).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObsLayout {
    /// Agents `n` (the id one-hot length).
    pub n_agents: usize,
    /// Bits per axis of the position code (10).
    pub position_bits: usize,
    /// Sensed-terminal slots `k_t` (12).
    pub sensed_terminals: usize,
    /// Neighbour slots `k_u` (`n - 1`).
    pub uav_slots: usize,
    /// Side of the square map, origin at a corner (200).
    pub map_size: f64,
    /// Speed limit (2).
    pub v_max: f64,
    /// Terminals within this distance are sensed (19).
    pub sensing_radius: f64,
    /// Two UAVs are linked iff their distance is at most this (30).
    pub comm_range: f64,
}

/// The UAV writing its observation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Own {
    /// Its id, `0..n`.
    pub id: usize,
    /// Its position on the map.
    pub pos: [f64; 2],
    /// Its velocity.
    pub vel: [f64; 2],
}

/// Another UAV the radio hears, with the position it reported.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Peer {
    /// Its id, `0..n`.
    pub id: usize,
    /// Its position on the map.
    pub pos: [f64; 2],
}

/// Why an observation or adjacency was not written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ObsError {
    /// The output slice has the wrong length.
    Length {
        /// Values needed.
        expected: usize,
        /// Values given.
        found: usize,
    },
    /// The UAV's own id is not below `n`.
    Id {
        /// The id.
        id: usize,
    },
    /// A peer's id is not below `n`, is the UAV's own, or appears twice.
    Peer {
        /// The id.
        id: usize,
    },
}

impl fmt::Display for ObsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            ObsError::Length { expected, found } => {
                write!(f, "output holds {found} values, needs {expected}")
            }
            ObsError::Id { id } => write!(f, "own id {id} is not below the agent count"),
            ObsError::Peer { id } => write!(
                f,
                "peer id {id} is out of range, the UAV's own, or repeated"
            ),
        }
    }
}

impl core::error::Error for ObsError {}

/// Squared distance `|b - a|^2`, computed as the simulator does.
#[inline]
pub(crate) fn dist2(a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    dx * dx + dy * dy
}

/// Writes `(1, dx / r, dy / r)` for the nearest `out.len() / 3` points of `points` with
/// `d2 <= r2`, nearest first, ties to the lower key, zero-padding the rest. Selection is by
/// repeated minimum, which needs no buffer: `O(slots points)`.
fn write_nearest<P: Copy>(
    out: &mut [f32],
    points: &[P],
    key: impl Fn(usize, P) -> usize,
    pos: impl Fn(P) -> [f64; 2],
    p: [f64; 2],
    r: f64,
) {
    let r2 = r * r;
    let mut last: Option<(f64, usize)> = None;
    for slot in out.chunks_exact_mut(3) {
        let mut best: Option<(f64, usize, [f64; 2])> = None;
        for (k, &q) in points.iter().enumerate() {
            let (qp, id) = (pos(q), key(k, q));
            let d2 = dist2(p, qp);
            let after_last = last.is_none_or(|(ld, lk)| d2 > ld || (d2 == ld && id > lk));
            let before_best = best.is_none_or(|(bd, bk, _)| d2 < bd || (d2 == bd && id < bk));
            if d2 <= r2 && after_last && before_best {
                best = Some((d2, id, qp));
            }
        }
        match best {
            Some((d2, id, q)) => {
                slot[0] = 1.0;
                slot[1] = ((q[0] - p[0]) / r).clamp(-1.0, 1.0) as f32;
                slot[2] = ((q[1] - p[1]) / r).clamp(-1.0, 1.0) as f32;
                last = Some((d2, id));
            }
            None => slot.fill(0.0),
        }
    }
}

impl ObsLayout {
    /// Length of one observation: `n + 2 bits + 2 + 3 k_t + 3 k_u` (95 at paper size);
    /// saturates instead of overflowing.
    pub fn obs_dim(&self) -> usize {
        self.n_agents
            .saturating_add(self.position_bits.saturating_mul(2))
            .saturating_add(2)
            .saturating_add(self.sensed_terminals.saturating_mul(3))
            .saturating_add(self.uav_slots.saturating_mul(3))
    }

    /// Whether UAVs at `a` and `b` are linked (distance at most the comm range,
    /// docs/scenario.md §1.6).
    pub fn linked(&self, a: [f64; 2], b: [f64; 2]) -> bool {
        dist2(a, b) <= self.comm_range * self.comm_range
    }

    /// Writes the observation of `own` into `out` (`obs_dim` values) from what it senses:
    /// `terminals`, the terminal positions its ground sensor reports (any superset of those
    /// within the sensing radius; ties in distance go to the earlier one, so pass them in the
    /// simulator's index order to match it bit for bit), and `peers`, the other UAVs the
    /// radio hears with the positions they report (any superset of those within range; ties go
    /// to the lower id). Cost `O(k_t terminals + k_u peers + peers^2)`; no allocation.
    ///
    /// # Errors
    /// [`ObsError::Length`] if `out` does not hold `obs_dim` values, [`ObsError::Id`] for an
    /// own id not below `n`, [`ObsError::Peer`] for a peer id that is out of range, equal to
    /// the own id, or repeated.
    pub fn write(
        &self,
        own: &Own,
        terminals: &[[f64; 2]],
        peers: &[Peer],
        out: &mut [f32],
    ) -> Result<(), ObsError> {
        let n = self.n_agents;
        let expected = self.obs_dim();
        if out.len() != expected {
            return Err(ObsError::Length {
                expected,
                found: out.len(),
            });
        }
        if own.id >= n {
            return Err(ObsError::Id { id: own.id });
        }
        for (k, peer) in peers.iter().enumerate() {
            if peer.id >= n || peer.id == own.id || peers[..k].iter().any(|q| q.id == peer.id) {
                return Err(ObsError::Peer { id: peer.id });
            }
        }
        let p = own.pos;
        let (id, rest) = out.split_at_mut(n);
        id.fill(0.0);
        id[own.id] = 1.0;
        let bits = self.position_bits;
        let (code, rest) = rest.split_at_mut(2 * bits);
        let levels = (1u64.checked_shl(bits as u32).unwrap_or(0).wrapping_sub(1)) as f64;
        for (axis, b) in code.chunks_exact_mut(bits.max(1)).enumerate() {
            // `as u32` of a float truncates toward zero and saturates (0 for negatives and
            // NaN), which for these arguments is exactly the simulator's `floor() as u32`.
            let q = ((p[axis] / self.map_size) * levels) as u32;
            for (k, v) in b.iter_mut().enumerate() {
                *v = (q.checked_shr(k as u32).unwrap_or(0) & 1) as f32;
            }
        }
        let (vel, rest) = rest.split_at_mut(2);
        vel[0] = (own.vel[0] / self.v_max).clamp(-1.0, 1.0) as f32;
        vel[1] = (own.vel[1] / self.v_max).clamp(-1.0, 1.0) as f32;
        let (terms, uavs) = rest.split_at_mut(3 * self.sensed_terminals);
        write_nearest(terms, terminals, |k, _| k, |t| t, p, self.sensing_radius);
        write_nearest(uavs, peers, |_, q| q.id, |q| q.pos, p, self.comm_range);
        Ok(())
    }

    /// Writes the adjacency matrix of the swarm at `positions` (UAV `i` at `positions[i]`) into
    /// `out` (`n x n`, row-major): 1 where two UAVs are [`linked`](Self::linked) and on the
    /// diagonal, 0 elsewhere.
    ///
    /// # Errors
    /// [`ObsError::Length`] unless there are `n` positions and `n n` outputs.
    pub fn write_adjacency(&self, positions: &[[f64; 2]], out: &mut [f32]) -> Result<(), ObsError> {
        let n = self.n_agents;
        if positions.len() != n {
            return Err(ObsError::Length {
                expected: n,
                found: positions.len(),
            });
        }
        if out.len() != n * n {
            return Err(ObsError::Length {
                expected: n * n,
                found: out.len(),
            });
        }
        for (i, row) in out.chunks_exact_mut(n).enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = f32::from(u8::from(i == j || self.linked(positions[i], positions[j])));
            }
        }
        Ok(())
    }
}

/// The acceleration magnitudes of the actions (stored in the blob header).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Accel {
    /// Actions 1-8 (0.5).
    pub low: f64,
    /// Actions 9-16 (1.0).
    pub high: f64,
}

/// Number of actions (docs/scenario.md §1.2).
pub const N_ACTIONS: usize = 17;

const D: f64 = core::f64::consts::FRAC_1_SQRT_2;

/// The unit direction of each action (docs/scenario.md §1.2): index 0 none, then E, NE, N, NW,
/// W, SW, S, SE at the low magnitude (1-8) and again at the high one (9-16); diagonals exactly
/// `(+-1/sqrt 2, +-1/sqrt 2)`, axes exactly 0 and +-1. The same table as `sbppo::env::ACTIONS`.
pub const DIRECTIONS: [[f64; 2]; N_ACTIONS] = [
    [0.0, 0.0],
    [1.0, 0.0],
    [D, D],
    [0.0, 1.0],
    [-D, D],
    [-1.0, 0.0],
    [-D, -D],
    [0.0, -1.0],
    [D, -D],
    [1.0, 0.0],
    [D, D],
    [0.0, 1.0],
    [-D, D],
    [-1.0, 0.0],
    [-D, -D],
    [0.0, -1.0],
    [D, -D],
];

impl Accel {
    /// The acceleration vector action `a` commands (magnitude times direction), `None` for an
    /// action outside `0..17`.
    pub fn of(&self, a: usize) -> Option<[f64; 2]> {
        let dir = DIRECTIONS.get(a)?;
        let mag = match a {
            0 => 0.0,
            1..=8 => self.low,
            _ => self.high,
        };
        Some([mag * dir[0], mag * dir[1]])
    }
}
