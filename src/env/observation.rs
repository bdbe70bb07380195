//! The observation of agent i (paper §3.1.2, docs/scenario.md §1.6), fixed length, every value in
//! [-1, 1]: id one-hot (n), binary position (2 x 10 bits), velocity / v_max (2), the nearest sensed
//! terminals (3 per slot) and the nearest linked UAVs (3 per slot).

use super::comm_graph::CommGraph;
use super::config::{EnvConfig, POSITION_BITS};
use super::dist2;
use super::state::{Swarm, Terminals};

/// Writes observations; holds the scratch of the nearest-first selection.
#[derive(Debug, Clone)]
pub(super) struct ObservationWriter {
    nearest: Vec<(f64, u32)>,
}

impl ObservationWriter {
    pub fn new(cfg: &EnvConfig) -> Self {
        ObservationWriter {
            nearest: Vec::with_capacity(cfg.sensed_terminals.max(cfg.n_uavs)),
        }
    }

    /// Writes every agent's observation, agent-major: agent i's `obs_dim` values at
    /// `[i * obs_dim ..]`.
    pub fn write(
        &mut self,
        cfg: &EnvConfig,
        swarm: &Swarm,
        terminals: &Terminals,
        graph: &CommGraph,
        out: &mut [f32],
    ) {
        let (n, dim) = (cfg.n_uavs, cfg.obs_dim());
        assert_eq!(
            out.len(),
            n * dim,
            "observation buffer must hold n * obs_dim values"
        );
        let (kt, ku) = (cfg.sensed_terminals, cfg.uav_slot_count());
        for (i, o) in out.chunks_exact_mut(dim).enumerate() {
            let p = swarm.pos[i];
            let (id, rest) = o.split_at_mut(n);
            write_one_hot(id, i);
            let (bits, rest) = rest.split_at_mut(2 * POSITION_BITS);
            write_position_bits(bits, p, cfg.map_size);
            let (vel, rest) = rest.split_at_mut(2);
            vel[0] = (swarm.vel[i][0] / cfg.v_max).clamp(-1.0, 1.0) as f32;
            vel[1] = (swarm.vel[i][1] / cfg.v_max).clamp(-1.0, 1.0) as f32;
            let (terms, uavs) = rest.split_at_mut(3 * kt);
            self.sensed_terminals(cfg, terminals, p, kt);
            write_slots(terms, &self.nearest, &terminals.pos, p, cfg.sensing_radius);
            self.linked_uavs(graph, &swarm.pos, i, ku);
            write_slots(uavs, &self.nearest, &swarm.pos, p, cfg.comm_range);
        }
    }

    /// Selects the `k` nearest terminals within the sensing radius of `p`.
    fn sensed_terminals(&mut self, cfg: &EnvConfig, terminals: &Terminals, p: [f64; 2], k: usize) {
        let rs2 = cfg.sensing_radius * cfg.sensing_radius;
        self.nearest.clear();
        let (tp, nearest) = (&terminals.pos, &mut self.nearest);
        terminals.grid.for_each_near(p, |t| {
            let d2 = dist2(p, tp[t]);
            if d2 <= rs2 {
                insert_nearest(nearest, k, (d2, t as u32));
            }
        });
    }

    /// Selects the `k` nearest UAVs linked to UAV `i`.
    fn linked_uavs(&mut self, graph: &CommGraph, pos: &[[f64; 2]], i: usize, k: usize) {
        self.nearest.clear();
        for &j in graph.neighbors(i) {
            insert_nearest(&mut self.nearest, k, (dist2(pos[i], pos[j as usize]), j));
        }
    }
}

fn write_one_hot(out: &mut [f32], i: usize) {
    out.iter_mut().for_each(|v| *v = 0.0);
    out[i] = 1.0;
}

/// Each axis quantised to floor((x / map) * 1023), 10 bits LSB first, x then y (the paper's
/// "20-unit encoding").
fn write_position_bits(out: &mut [f32], p: [f64; 2], map: f64) {
    let levels = ((1usize << POSITION_BITS) - 1) as f64;
    for (axis, b) in out.chunks_exact_mut(POSITION_BITS).enumerate() {
        let q = ((p[axis] / map) * levels).floor() as u32;
        for (k, v) in b.iter_mut().enumerate() {
            *v = ((q >> k) & 1) as f32;
        }
    }
}

/// Keeps `buf` as the `k` smallest `(d2, index)` seen so far, in increasing order (ties by
/// index).
#[inline]
fn insert_nearest(buf: &mut Vec<(f64, u32)>, k: usize, item: (f64, u32)) {
    let less = |a: &(f64, u32), b: &(f64, u32)| a.0 < b.0 || (a.0 == b.0 && a.1 < b.1);
    if buf.len() < k {
        buf.push(item);
    } else if k > 0 && less(&item, &buf[k - 1]) {
        buf[k - 1] = item;
    } else {
        return;
    }
    let mut p = buf.len() - 1;
    while p > 0 && less(&buf[p], &buf[p - 1]) {
        buf.swap(p, p - 1);
        p -= 1;
    }
}

/// Writes (present, dx/r, dy/r) with d = other - self for the selected points, zero-padding
/// the remaining slots.
fn write_slots(out: &mut [f32], sel: &[(f64, u32)], pts: &[[f64; 2]], p: [f64; 2], r: f64) {
    for (slot, o) in out.chunks_exact_mut(3).enumerate() {
        if let Some(&(_, k)) = sel.get(slot) {
            let q = pts[k as usize];
            o[0] = 1.0;
            o[1] = ((q[0] - p[0]) / r).clamp(-1.0, 1.0) as f32;
            o[2] = ((q[1] - p[1]) / r).clamp(-1.0, 1.0) as f32;
        } else {
            o.iter_mut().for_each(|v| *v = 0.0);
        }
    }
}
