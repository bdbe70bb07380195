//! The observation of agent i (paper §3.1.2, docs/scenario.md §1.6), fixed length, every value in
//! [-1, 1]: id one-hot (n), binary position (2 x 10 bits), velocity / v_max (2), the nearest sensed
//! terminals (3 per slot) and the nearest linked UAVs (3 per slot).

use super::comm_graph::CommGraph;
use super::config::{EnvConfig, POSITION_BITS};
use super::coverage::Coverage;
use super::dist2;
use super::grid::make_room;
use super::state::Swarm;

/// Writes observations; holds the scratch of the nearest-first selection.
#[derive(Debug, Clone)]
pub(super) struct ObservationWriter {
    /// The linked UAVs of one agent as [`key`]s (scratch: only a prefix is live).
    keys: Vec<u128>,
    /// The selection scratch of a crowded block (see [`write_nearest`]).
    crowded: Vec<u128>,
}

impl ObservationWriter {
    pub fn new(cfg: &EnvConfig) -> Self {
        ObservationWriter {
            keys: vec![0; cfg.n_uavs],
            crowded: Vec::new(),
        }
    }

    /// Writes every agent's observation, agent-major: agent i's `obs_dim` values at
    /// `[i * obs_dim ..]`. `coverage` must be of the swarm's current positions (a scenario
    /// updates it after every move): its pass recorded the sensed terminals.
    pub fn write(
        &mut self,
        cfg: &EnvConfig,
        swarm: &Swarm,
        terminals: &[[f64; 2]],
        graph: &CommGraph,
        coverage: &Coverage,
        out: &mut [f32],
    ) {
        let (n, dim) = (cfg.n_uavs, cfg.obs_dim());
        assert_eq!(
            out.len(),
            n * dim,
            "observation buffer must hold n * obs_dim values"
        );
        // Every zero at once (the one-hot, the empty slots): one large fill is cheaper than
        // a small one per block; below, only the other values are written.
        out.fill(0.0);
        let kt = cfg.sensed_terminals;
        for (i, o) in out.chunks_exact_mut(dim).enumerate() {
            let p = swarm.pos[i];
            let (id, rest) = o.split_at_mut(n);
            id[i] = 1.0;
            let (bits, rest) = rest.split_at_mut(2 * POSITION_BITS);
            write_position_bits(bits, p, cfg.map_size);
            let (vel, rest) = rest.split_at_mut(2);
            vel[0] = (swarm.vel[i][0] / cfg.v_max).clamp(-1.0, 1.0) as f32;
            vel[1] = (swarm.vel[i][1] / cfg.v_max).clamp(-1.0, 1.0) as f32;
            let (terms, uavs) = rest.split_at_mut(3 * kt);
            // The sensed terminals, found by the coverage's pass over the same positions.
            let sensed = coverage.sensed_by(i);
            write_nearest(
                terms,
                sensed,
                &mut self.crowded,
                terminals,
                p,
                cfg.sensing_radius,
            );
            // The linked UAVs.
            let nbrs = graph.neighbors(i);
            make_room(&mut self.keys, nbrs.len());
            for (k, &j) in self.keys.iter_mut().zip(nbrs) {
                *k = key(dist2(p, swarm.pos[j as usize]), j as usize);
            }
            let len = nbrs.len();
            let keys = &self.keys[..len];
            write_nearest(uavs, keys, &mut self.crowded, &swarm.pos, p, cfg.comm_range);
        }
    }
}

/// Each axis quantised to floor((x / map) * 1023), 10 bits LSB first, x then y (the paper's
/// "20-unit encoding").
fn write_position_bits(out: &mut [f32], p: [f64; 2], map: f64) {
    let levels = ((1usize << POSITION_BITS) - 1) as f64;
    for (axis, b) in out.chunks_exact_mut(POSITION_BITS).enumerate() {
        // The paper's floor; `as u32` truncates, which is the same for every input (floor and
        // truncation agree on x >= 0, and `as u32` saturates any negative value to 0 either
        // way), without a libm call.
        let q = ((p[axis] / map) * levels) as u32 as usize;
        // Two table rows of half the bits each instead of a conversion per bit.
        let (lo, hi) = b.split_at_mut(HALF);
        lo.copy_from_slice(&HALF_BITS[q & HALF_MASK]);
        hi.copy_from_slice(&HALF_BITS[(q >> HALF) & HALF_MASK]);
    }
}

/// Half the bits of an axis, and the mask of a value of that many bits.
const HALF: usize = POSITION_BITS / 2;
const HALF_MASK: usize = (1 << HALF) - 1;
const _: () = assert!(
    POSITION_BITS.is_multiple_of(2),
    "the bits are written in two halves"
);

/// `HALF_BITS[v]`: the `HALF` bits of `v` as 0.0 / 1.0, LSB first.
const HALF_BITS: [[f32; HALF]; 1 << HALF] = {
    let mut t = [[0.0; HALF]; 1 << HALF];
    let mut v = 0;
    while v < 1 << HALF {
        let mut k = 0;
        while k < HALF {
            t[v][k] = ((v >> k) & 1) as f32;
            k += 1;
        }
        v += 1;
    }
    t
};

/// The selection's order, "nearer": by squared distance, ties by index, as one integer. A
/// squared distance is a sum of squares, never NaN or -0, and the bits of a non-negative f64
/// order like its value; the index in the low bits breaks ties. Keys are distinct, so the `k`
/// nearest and their order do not depend on how they are found.
#[inline]
pub(super) fn key(d2: f64, index: usize) -> u128 {
    (u128::from(d2.to_bits()) << 32) | index as u128
}

/// The index of a [`key`].
#[inline]
fn index_of(key: u128) -> usize {
    key as u32 as usize
}

/// Up to this many candidates, [`write_nearest`] ranks them by counting; above, it sorts.
const RANK_MAX: usize = 32;

/// Writes the slots of `out` (`out.len() / 3` of them, all zero) for the nearest of the
/// candidates `keys` ([`key`]s of points of `pts`), nearest first; the remaining slots stay
/// zero.
///
/// A block holds a handful of candidates (at paper size about 3 sensed terminals and 6 linked
/// UAVs), so instead of sorting them, each one's slot is its rank, the number of candidates
/// nearer than it: branch-free integer comparisons, and every value is written straight to
/// its slot. A crowded block (more than [`RANK_MAX`]) is partially selected and sorted instead.
fn write_nearest(
    out: &mut [f32],
    keys: &[u128],
    crowded: &mut Vec<u128>,
    pts: &[[f64; 2]],
    p: [f64; 2],
    r: f64,
) {
    let k = out.len() / 3;
    if keys.len() <= RANK_MAX {
        // Each pair compared once: the farther of the two moves one slot back.
        let mut rank = [0usize; RANK_MAX];
        for (a, &ka) in keys.iter().enumerate() {
            // In a register: `rank[a] +=` in the loop would wait on its own store each time.
            let mut nearer = 0;
            for (b, &kb) in keys.iter().enumerate().skip(a + 1) {
                let b_nearer = kb < ka;
                nearer += usize::from(b_nearer);
                rank[b] += usize::from(!b_nearer);
            }
            rank[a] += nearer;
        }
        for (&a, &rank) in keys.iter().zip(&rank) {
            if rank < k {
                write_slot(&mut out[3 * rank..3 * rank + 3], pts[index_of(a)], p, r);
            }
        }
    } else {
        // Selected in a copy: `keys` belongs to the coverage or to the UAV block.
        make_room(crowded, keys.len());
        let all = &mut crowded[..keys.len()];
        all.copy_from_slice(keys);
        let kept = k.min(all.len());
        if k < all.len() {
            all.select_nth_unstable(k);
        }
        let nearest = &mut all[..kept];
        nearest.sort_unstable();
        for (o, &a) in out.chunks_exact_mut(3).zip(nearest.iter()) {
            write_slot(o, pts[index_of(a)], p, r);
        }
    }
}

/// Writes (present, dx/r, dy/r) with d = q - p.
#[inline]
fn write_slot(o: &mut [f32], q: [f64; 2], p: [f64; 2], r: f64) {
    o[0] = 1.0;
    o[1] = ((q[0] - p[0]) / r).clamp(-1.0, 1.0) as f32;
    o[2] = ((q[1] - p[1]) / r).clamp(-1.0, 1.0) as f32;
}
