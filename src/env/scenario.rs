//! One scenario: placement (SPEC 1.1), one step (1.1b), reward (1.3), connectivity (1.4),
//! observations and adjacency (1.5), and per-episode metrics.

use super::config::{Connectivity, EnvConfig, GroupReward, IndividualReward, TerminalLayout};
use super::{ACTIONS, GROUP_WEIGHT, Grid, N_ACTIONS, POSITION_BITS, Thrust};
use crate::error::{Error, Result};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;

/// What one step reports besides the rewards.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepInfo {
    /// Distinct terminals covered by any UAV after the move.
    pub covered: usize,
    /// `covered / terminals`.
    pub coverage: f64,
    /// Whether the communication graph after the step is connected.
    pub connected: bool,
    /// Moves undone by the shield this step (SPEC 1.4; 0 in other modes).
    pub interventions: usize,
    /// The episode reached its time limit with this step (a truncation, not a terminal state).
    pub truncated: bool,
}

/// Per-episode metrics (SPEC 1.3).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EpisodeMetrics {
    /// Sum over steps of the reward, averaged over agents.
    pub reward: f64,
    /// Mean over steps of covered / terminals.
    pub coverage: f64,
    /// Mean over agents and steps of energy_i.
    pub energy: f64,
    /// Fraction of steps whose communication graph is connected.
    pub connectivity: f64,
    /// Shield interventions in the episode.
    pub interventions: usize,
}

#[derive(Debug, Clone, Default)]
struct Accumulator {
    reward: f64,
    coverage: f64,
    energy: f64,
    connected: usize,
    interventions: usize,
}

/// One map with its UAVs and terminals.
#[derive(Debug, Clone)]
pub struct Scenario {
    cfg: EnvConfig,
    rng: ChaCha8Rng,
    ready: bool,
    t: usize,
    pos: Vec<[f64; 2]>,
    vel: Vec<[f64; 2]>,
    prev_pos: Vec<[f64; 2]>,
    terminals: Vec<[f64; 2]>,
    terminal_grid: Grid,
    uav_grid: Grid,
    // The communication graph (without self loops) in compressed rows, and its components,
    // numbered in order of their lowest member id.
    nbr_start: Vec<u32>,
    nbrs: Vec<u32>,
    comp: Vec<u32>,
    comp_size: Vec<u32>,
    largest: u32,
    // Coverage of the last step: per terminal the number of covering UAVs, per UAV its list.
    cover_count: Vec<u32>,
    cov_start: Vec<u32>,
    cov_list: Vec<u32>,
    n_cov: Vec<u32>,
    energy: Vec<f64>,
    undone: Vec<bool>,
    // Scratch for component-average rewards and nearest-first selection.
    stamp: Vec<u32>,
    by_comp: Vec<u32>,
    comp_total: Vec<u32>,
    nearest: Vec<(f64, u32)>,
    acc: Accumulator,
}

fn dist2(a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    dx * dx + dy * dy
}

/// Keeps `buf` as the `k` smallest `(d2, index)` seen so far, in increasing order.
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

impl Scenario {
    /// A scenario drawing its placements from `rng`. Validates `cfg`; call [`Scenario::reset`]
    /// before stepping.
    pub fn new(cfg: EnvConfig, rng: ChaCha8Rng) -> Result<Self> {
        cfg.validate()?;
        let (n, m) = (cfg.n_uavs, cfg.n_terminals);
        Ok(Scenario {
            terminal_grid: Grid::new(cfg.map_size, cfg.sensing_radius.max(cfg.coverage_radius)),
            uav_grid: Grid::new(cfg.map_size, cfg.comm_range),
            rng,
            ready: false,
            t: 0,
            pos: vec![[0.0; 2]; n],
            vel: vec![[0.0; 2]; n],
            prev_pos: vec![[0.0; 2]; n],
            terminals: vec![[0.0; 2]; m],
            nbr_start: vec![0; n + 1],
            nbrs: Vec::with_capacity(8 * n),
            comp: vec![0; n],
            comp_size: Vec::with_capacity(n),
            largest: 0,
            cover_count: vec![0; m],
            cov_start: vec![0; n + 1],
            cov_list: Vec::with_capacity(8 * n),
            n_cov: vec![0; n],
            energy: vec![0.5; n],
            undone: vec![false; n],
            stamp: vec![u32::MAX; m],
            by_comp: vec![0; n],
            comp_total: Vec::with_capacity(n),
            nearest: Vec::with_capacity(cfg.sensed_terminals.max(n)),
            acc: Accumulator::default(),
            cfg,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &EnvConfig {
        &self.cfg
    }

    /// The placement stream (for checkpoints: restoring it restores all future episodes).
    pub fn rng(&self) -> &ChaCha8Rng {
        &self.rng
    }

    /// Replaces the placement stream.
    pub fn set_rng(&mut self, rng: ChaCha8Rng) {
        self.rng = rng;
    }

    /// Starts a new episode: new terminals, a connected swarm at rest (SPEC 1.1).
    pub fn reset(&mut self) -> Result<()> {
        self.ready = false;
        self.place_terminals()?;
        self.place_uavs()?;
        self.vel.iter_mut().for_each(|v| *v = [0.0; 2]);
        self.start_episode();
        Ok(())
    }

    /// Starts an episode from a given state (used by trace replay). Positions must lie on the map.
    pub fn reset_to(
        &mut self,
        terminals: &[[f64; 2]],
        positions: &[[f64; 2]],
        velocities: &[[f64; 2]],
    ) -> Result<()> {
        let (n, m, map) = (self.cfg.n_uavs, self.cfg.n_terminals, self.cfg.map_size);
        if terminals.len() != m || positions.len() != n || velocities.len() != n {
            return Err(Error::Episode(format!(
                "state has {} terminals and {} UAVs, config says {m} and {n}",
                terminals.len(),
                positions.len()
            )));
        }
        let on_map = |p: &[f64; 2]| p.iter().all(|&c| (0.0..=map).contains(&c));
        if !terminals.iter().chain(positions).all(on_map) {
            return Err(Error::Episode("a position lies off the map".into()));
        }
        if !velocities.iter().flatten().all(|v| v.is_finite()) {
            return Err(Error::Episode("a velocity is not finite".into()));
        }
        self.ready = false;
        self.terminals.copy_from_slice(terminals);
        self.pos.copy_from_slice(positions);
        self.vel.copy_from_slice(velocities);
        self.start_episode();
        Ok(())
    }

    fn start_episode(&mut self) {
        self.terminal_grid.rebuild(&self.terminals);
        self.rebuild_graph();
        self.energy.iter_mut().for_each(|e| *e = 0.5);
        self.t = 0;
        self.acc = Accumulator::default();
        self.ready = true;
    }

    fn place_terminals(&mut self) -> Result<()> {
        let map = self.cfg.map_size;
        match self.cfg.terminal_layout {
            TerminalLayout::Uniform => {
                for p in self.terminals.iter_mut() {
                    let x = self.rng.random::<f64>() * map;
                    let y = self.rng.random::<f64>() * map;
                    *p = [x, y];
                }
            }
            TerminalLayout::Clustered {
                clusters,
                sigma,
                separation,
            } => {
                let min_d2 = (separation * map).powi(2);
                let mut centres: Vec<[f64; 2]> = Vec::with_capacity(clusters);
                for c in 0..clusters {
                    let mut placed = false;
                    for _ in 0..self.cfg.placement_redraws {
                        let p = [
                            self.rng.random::<f64>() * map,
                            self.rng.random::<f64>() * map,
                        ];
                        if centres.iter().all(|&q| dist2(p, q) >= min_d2) {
                            centres.push(p);
                            placed = true;
                            break;
                        }
                    }
                    if !placed {
                        return Err(Error::Placement(format!(
                            "cluster centre {c} could not be placed after {} redraws",
                            self.cfg.placement_redraws
                        )));
                    }
                }
                let s = sigma * map;
                for (k, p) in self.terminals.iter_mut().enumerate() {
                    // Box-Muller: two independent standard normals from two uniforms.
                    let (u1, u2) = (self.rng.random::<f64>(), self.rng.random::<f64>());
                    let r = (-2.0 * (1.0 - u1).ln()).sqrt();
                    let th = std::f64::consts::TAU * u2;
                    let c = centres[k % clusters];
                    *p = [
                        (c[0] + s * r * th.cos()).clamp(0.0, map),
                        (c[1] + s * r * th.sin()).clamp(0.0, map),
                    ];
                }
            }
        }
        Ok(())
    }

    fn place_uavs(&mut self) -> Result<()> {
        let (map, range) = (self.cfg.map_size, self.cfg.comm_range);
        let (min2, range2) = (self.cfg.min_separation.powi(2), range * range);
        self.pos[0] = [
            self.rng.random::<f64>() * map,
            self.rng.random::<f64>() * map,
        ];
        for k in 1..self.cfg.n_uavs {
            let mut placed = false;
            for _ in 0..self.cfg.placement_redraws {
                let anchor = self.pos[self.rng.random_range(0..k)];
                let r = range * self.rng.random::<f64>().sqrt();
                let th = std::f64::consts::TAU * self.rng.random::<f64>();
                let p = [anchor[0] + r * th.cos(), anchor[1] + r * th.sin()];
                let on_map = (0.0..=map).contains(&p[0]) && (0.0..=map).contains(&p[1]);
                // The link test uses the same squared distance as the graph, so rounding can
                // never make a placed UAV unlinked from its anchor.
                if on_map
                    && dist2(anchor, p) <= range2
                    && self.pos[..k].iter().all(|&q| dist2(p, q) >= min2)
                {
                    self.pos[k] = p;
                    placed = true;
                    break;
                }
            }
            if !placed {
                return Err(Error::Placement(format!(
                    "UAV {k} could not be placed after {} redraws (map {map}, min_separation {})",
                    self.cfg.placement_redraws, self.cfg.min_separation
                )));
            }
        }
        Ok(())
    }

    /// Rebuilds the communication graph and its components from the current positions.
    fn rebuild_graph(&mut self) {
        let n = self.cfg.n_uavs;
        let r2 = self.cfg.comm_range * self.cfg.comm_range;
        self.uav_grid.rebuild(&self.pos);
        self.nbrs.clear();
        for i in 0..n {
            self.nbr_start[i] = self.nbrs.len() as u32;
            let p = self.pos[i];
            let (pos, nbrs) = (&self.pos, &mut self.nbrs);
            self.uav_grid.for_each_near(p, |j| {
                if j != i && dist2(p, pos[j]) <= r2 {
                    nbrs.push(j as u32);
                }
            });
        }
        self.nbr_start[n] = self.nbrs.len() as u32;
        // Components by breadth-first search from the lowest unvisited id; `by_comp` is the queue
        // and ends up listing the UAVs grouped by component.
        self.comp.iter_mut().for_each(|c| *c = u32::MAX);
        self.comp_size.clear();
        let mut filled = 0;
        for root in 0..n {
            if self.comp[root] != u32::MAX {
                continue;
            }
            let c = self.comp_size.len() as u32;
            let first = filled;
            self.comp[root] = c;
            self.by_comp[filled] = root as u32;
            filled += 1;
            let mut next = first;
            while next < filled {
                let i = self.by_comp[next] as usize;
                next += 1;
                for &j in &self.nbrs[self.nbr_start[i] as usize..self.nbr_start[i + 1] as usize] {
                    if self.comp[j as usize] == u32::MAX {
                        self.comp[j as usize] = c;
                        self.by_comp[filled] = j;
                        filled += 1;
                    }
                }
            }
            self.comp_size.push((filled - first) as u32);
        }
        // Largest component; ties go to the lowest component number, i.e. the lowest id.
        let mut best = 0;
        for (c, &s) in self.comp_size.iter().enumerate() {
            if s > self.comp_size[best] {
                best = c;
            }
        }
        self.largest = best as u32;
    }

    /// Advances one step (SPEC 1.1b) with one action per UAV, writing each UAV's reward.
    pub fn step(&mut self, actions: &[usize], rewards: &mut [f64]) -> Result<StepInfo> {
        let n = self.cfg.n_uavs;
        if !self.ready {
            return Err(Error::Episode("step before reset".into()));
        }
        if self.t >= self.cfg.episode_length {
            return Err(Error::Episode(format!(
                "the episode ended after {} steps; reset first",
                self.cfg.episode_length
            )));
        }
        if actions.len() != n || rewards.len() != n {
            return Err(Error::Episode(format!(
                "{} actions and {} reward slots for {n} UAVs",
                actions.len(),
                rewards.len()
            )));
        }
        if let Some(i) = actions.iter().position(|&a| a >= N_ACTIONS) {
            return Err(Error::Episode(format!(
                "action {} of UAV {i} is not in 0..{N_ACTIONS}",
                actions[i]
            )));
        }
        let c = &self.cfg;
        let (dt, map, vmax) = (c.dt, c.map_size, c.v_max);
        self.prev_pos.copy_from_slice(&self.pos);
        for (i, &a) in actions.iter().enumerate() {
            let (thrust, dir) = ACTIONS[a];
            let mag = match thrust {
                Thrust::Zero => 0.0,
                Thrust::Low => c.accel_low,
                Thrust::High => c.accel_high,
            };
            let [mut vx, mut vy] = self.vel[i];
            vx = c.drag * vx + mag * dir[0] * dt;
            vy = c.drag * vy + mag * dir[1] * dt;
            let speed = (vx * vx + vy * vy).sqrt();
            if speed > vmax {
                let s = vmax / speed;
                vx *= s;
                vy *= s;
            }
            let [mut x, mut y] = self.pos[i];
            x += vx * dt;
            y += vy * dt;
            if x < 0.0 {
                x = 0.0;
                vx = vx.max(0.0);
            } else if x > map {
                x = map;
                vx = vx.min(0.0);
            }
            if y < 0.0 {
                y = 0.0;
                vy = vy.max(0.0);
            } else if y > map {
                y = map;
                vy = vy.min(0.0);
            }
            self.pos[i] = [x, y];
            self.vel[i] = [vx, vy];
        }
        self.rebuild_graph();
        self.undone.iter_mut().for_each(|u| *u = false);
        let interventions = match self.cfg.connectivity {
            Connectivity::Shield { .. } => self.shield(),
            _ => 0,
        };
        let covered = self.cover();
        self.write_rewards(covered, rewards);
        let connected = self.comp_size.len() == 1;
        let coverage = covered as f64 / self.cfg.n_terminals as f64;
        self.acc.reward += rewards.iter().sum::<f64>();
        self.acc.coverage += coverage;
        self.acc.energy += self.energy.iter().sum::<f64>();
        self.acc.connected += usize::from(connected);
        self.acc.interventions += interventions;
        self.t += 1;
        Ok(StepInfo {
            covered,
            coverage,
            connected,
            interventions,
            truncated: self.t == self.cfg.episode_length,
        })
    }

    /// Undoes moves (position back, velocity 0) until the swarm is connected: UAVs outside the
    /// largest component first, then by id (SPEC 1.4). Returns how many were undone.
    fn shield(&mut self) -> usize {
        let n = self.cfg.n_uavs;
        let mut count = 0;
        while self.comp_size.len() > 1 {
            let largest = self.largest;
            let pick = (0..n)
                .find(|&i| !self.undone[i] && self.comp[i] != largest)
                .or_else(|| (0..n).find(|&i| !self.undone[i]));
            // With every move undone the swarm is back where it was, connected unless the
            // episode started disconnected (a replayed state); then there is nothing left to do.
            let Some(i) = pick else { break };
            self.pos[i] = self.prev_pos[i];
            self.vel[i] = [0.0; 2];
            self.undone[i] = true;
            count += 1;
            self.rebuild_graph();
        }
        count
    }

    /// Counts coverage after the move; returns the distinct terminals covered.
    fn cover(&mut self) -> usize {
        let n = self.cfg.n_uavs;
        let r2 = self.cfg.coverage_radius * self.cfg.coverage_radius;
        self.cover_count.iter_mut().for_each(|c| *c = 0);
        self.cov_list.clear();
        let mut total = 0;
        for i in 0..n {
            self.cov_start[i] = self.cov_list.len() as u32;
            let p = self.pos[i];
            let (terms, counts, list) =
                (&self.terminals, &mut self.cover_count, &mut self.cov_list);
            self.terminal_grid.for_each_near(p, |k| {
                if dist2(p, terms[k]) <= r2 {
                    list.push(k as u32);
                    total += usize::from(counts[k] == 0);
                    counts[k] += 1;
                }
            });
        }
        self.cov_start[n] = self.cov_list.len() as u32;
        for i in 0..n {
            let own = &self.cov_list[self.cov_start[i] as usize..self.cov_start[i + 1] as usize];
            self.n_cov[i] = match self.cfg.individual_reward {
                IndividualReward::Paper => own.len() as u32,
                IndividualReward::Exclusive => own
                    .iter()
                    .filter(|&&k| self.cover_count[k as usize] == 1)
                    .count() as u32,
            };
        }
        total
    }

    /// Reward of SPEC 1.3 plus the connectivity term of 1.4; also sets each UAV's energy.
    fn write_rewards(&mut self, total: usize, rewards: &mut [f64]) {
        let n = self.cfg.n_uavs;
        if self.cfg.group_reward == GroupReward::ComponentAverage {
            // Distinct terminals covered per component: UAVs are grouped by component in
            // `by_comp`, so a stamp per terminal counts each one once per component.
            self.comp_total.clear();
            self.stamp.iter_mut().for_each(|s| *s = u32::MAX);
            let mut at = 0;
            for (c, &size) in self.comp_size.iter().enumerate() {
                let mut t = 0;
                for &i in &self.by_comp[at..at + size as usize] {
                    let i = i as usize;
                    for &k in
                        &self.cov_list[self.cov_start[i] as usize..self.cov_start[i + 1] as usize]
                    {
                        if self.stamp[k as usize] != c as u32 {
                            self.stamp[k as usize] = c as u32;
                            t += 1;
                        }
                    }
                }
                self.comp_total.push(t);
                at += size as usize;
            }
        }
        for (i, reward) in rewards.iter_mut().enumerate().take(n) {
            let ni = f64::from(self.n_cov[i]);
            let individual = if self.n_cov[i] == 0 { -1.0 } else { ni };
            let group = match self.cfg.group_reward {
                GroupReward::Formula => GROUP_WEIGHT * (total as f64 - ni),
                GroupReward::ComponentAverage => {
                    let c = self.comp[i] as usize;
                    let size = self.comp_size[c];
                    if size > 1 {
                        GROUP_WEIGHT * (f64::from(self.comp_total[c]) - ni) / f64::from(size - 1)
                    } else {
                        0.0
                    }
                }
            };
            let [vx, vy] = self.vel[i];
            let energy = 0.5 + 0.5 * (vx * vx + vy * vy).sqrt() / self.cfg.v_max;
            self.energy[i] = energy;
            let link = match self.cfg.connectivity {
                Connectivity::Penalty { weight } if self.comp[i] != self.largest => -weight,
                Connectivity::Shield { undo_penalty } if self.undone[i] => -undo_penalty,
                _ => 0.0,
            };
            *reward = (individual + group) / energy + link;
        }
    }

    /// Writes the observations of all UAVs (SPEC 1.5), agent-major: agent i's `obs_dim` values
    /// at `[i * obs_dim ..]`, every value in [-1, 1].
    pub fn write_observations(&mut self, out: &mut [f32]) {
        let c = &self.cfg;
        let (n, dim) = (c.n_uavs, c.obs_dim());
        assert_eq!(
            out.len(),
            n * dim,
            "observation buffer must hold n * obs_dim values"
        );
        let (kt, ku) = (c.sensed_terminals, c.uav_slot_count());
        let (rs, rc, map, vmax) = (c.sensing_radius, c.comm_range, c.map_size, c.v_max);
        let rs2 = rs * rs;
        let levels = ((1usize << POSITION_BITS) - 1) as f64;
        for (i, o) in out.chunks_exact_mut(dim).enumerate() {
            let p = self.pos[i];
            let (id, rest) = o.split_at_mut(n);
            id.iter_mut().for_each(|v| *v = 0.0);
            id[i] = 1.0;
            let (bits, rest) = rest.split_at_mut(2 * POSITION_BITS);
            for (axis, b) in bits.chunks_exact_mut(POSITION_BITS).enumerate() {
                let q = ((p[axis] / map) * levels).floor() as u32;
                for (k, v) in b.iter_mut().enumerate() {
                    *v = ((q >> k) & 1) as f32;
                }
            }
            let (vel, rest) = rest.split_at_mut(2);
            vel[0] = (self.vel[i][0] / vmax).clamp(-1.0, 1.0) as f32;
            vel[1] = (self.vel[i][1] / vmax).clamp(-1.0, 1.0) as f32;
            let (terms, uavs) = rest.split_at_mut(3 * kt);
            self.nearest.clear();
            let (tp, nearest) = (&self.terminals, &mut self.nearest);
            self.terminal_grid.for_each_near(p, |k| {
                let d2 = dist2(p, tp[k]);
                if d2 <= rs2 {
                    insert_nearest(nearest, kt, (d2, k as u32));
                }
            });
            write_slots(terms, &self.nearest, &self.terminals, p, rs);
            self.nearest.clear();
            for &j in &self.nbrs[self.nbr_start[i] as usize..self.nbr_start[i + 1] as usize] {
                insert_nearest(&mut self.nearest, ku, (dist2(p, self.pos[j as usize]), j));
            }
            write_slots(uavs, &self.nearest, &self.pos, p, rc);
        }
    }

    /// Writes the adjacency matrix A (n x n, row-major): A_ij = 1 iff distance <= comm range,
    /// A_ii = 1 (§3.2.1).
    pub fn write_adjacency(&self, out: &mut [f32]) {
        let n = self.cfg.n_uavs;
        assert_eq!(out.len(), n * n, "adjacency buffer must hold n * n values");
        out.iter_mut().for_each(|v| *v = 0.0);
        for i in 0..n {
            out[i * n + i] = 1.0;
            for &j in self.neighbors(i) {
                out[i * n + j as usize] = 1.0;
            }
        }
    }

    /// Writes D^-1/2 A D^-1/2 (n x n, row-major), D_ii = sum_j A_ij with the self loop (§3.2.1).
    pub fn write_normalized_adjacency(&self, out: &mut [f64]) {
        let n = self.cfg.n_uavs;
        assert_eq!(out.len(), n * n, "adjacency buffer must hold n * n values");
        let inv_sqrt_deg = |i: usize| 1.0 / ((self.neighbors(i).len() + 1) as f64).sqrt();
        out.iter_mut().for_each(|v| *v = 0.0);
        for i in 0..n {
            let di = inv_sqrt_deg(i);
            out[i * n + i] = di * di;
            for &j in self.neighbors(i) {
                out[i * n + j as usize] = di * inv_sqrt_deg(j as usize);
            }
        }
    }

    /// UAVs linked to UAV `i` (excluding itself), in a fixed order.
    pub fn neighbors(&self, i: usize) -> &[u32] {
        &self.nbrs[self.nbr_start[i] as usize..self.nbr_start[i + 1] as usize]
    }

    /// UAV positions.
    pub fn positions(&self) -> &[[f64; 2]] {
        &self.pos
    }

    /// UAV velocities.
    pub fn velocities(&self) -> &[[f64; 2]] {
        &self.vel
    }

    /// Terminal positions of this episode.
    pub fn terminals(&self) -> &[[f64; 2]] {
        &self.terminals
    }

    /// Terminals close to `p` (a superset of those within the sensing radius): for policies.
    pub fn terminals_near(&self, p: [f64; 2], f: impl FnMut(usize)) {
        self.terminal_grid.for_each_near(p, f)
    }

    /// Per terminal, how many UAVs covered it after the last step.
    pub fn cover_counts(&self) -> &[u32] {
        &self.cover_count
    }

    /// Per UAV, energy_i of the last step (0.5 before the first).
    pub fn energy(&self) -> &[f64] {
        &self.energy
    }

    /// Connected component of each UAV, numbered in order of their lowest member id.
    pub fn components(&self) -> &[u32] {
        &self.comp
    }

    /// Whether the communication graph is connected now.
    pub fn is_connected(&self) -> bool {
        self.comp_size.len() == 1
    }

    /// Steps taken in this episode.
    pub fn steps(&self) -> usize {
        self.t
    }

    /// Metrics of the episode so far (SPEC 1.3); all zero before the first step.
    pub fn episode_metrics(&self) -> EpisodeMetrics {
        let steps = self.t.max(1) as f64;
        EpisodeMetrics {
            reward: self.acc.reward / self.cfg.n_uavs as f64,
            coverage: self.acc.coverage / steps,
            energy: self.acc.energy / (steps * self.cfg.n_uavs as f64),
            connectivity: self.acc.connected as f64 / steps,
            interventions: self.acc.interventions,
        }
    }
}

/// Writes (present, dx/r, dy/r) for the selected points, zero-padding the remaining slots.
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
