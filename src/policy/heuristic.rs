//! The virtual-force deployment with a connectivity tether (docs/scenario.md §5): the classical,
//! non-learning baseline for connected coverage. It answers "is learning worth it here?".
//!
//! Every step, each UAV `i` evaluates three forces at its look-ahead position
//! `q_i = p_i + lookahead * v_i * dt` (with `lookahead` = 0, the tuned default, that is its
//! position; 0.8, the coasting position, lowered coverage here, see
//! [`HeuristicParams`]):
//!
//! 1. **Attraction** toward the terminals it senses (within the sensing radius of its position
//!    `p_i`, all of them, not only the 12 of the observation) that no other UAV covers:
//!    `attract_gain * sum_k (t_k - q_i) / r_s`, its norm capped at `attract_cap` so that a dense
//!    cluster cannot outpull the tether. A terminal is *claimed* by UAV `j != i` when it lies
//!    within the coverage radius of `j`'s position `p_j`, i.e. when `j` covers it in the current
//!    state (with `claim_at_coast`, of `j`'s look-ahead position `q_j` instead). Terminals that
//!    `i` covers itself still attract it, which keeps it centred on them.
//! 2. **Repulsion** from every UAV `j` whose look-ahead position is closer than
//!    `repulse_range * r_cov` (twice the coverage radius by default, so that discs stop
//!    overlapping): `repulse_gain * (1 - d / (repulse_range * r_cov))` along `q_i - q_j`.
//! 3. **Spring** toward each neighbour of a spanning tree once the link is longer than
//!    `spring_start * r_comm`: `spring_gain * (d - spring_start * r_comm) / (spring_scale * r_comm)`
//!    along `q_j - q_i`, applied to both ends. The tree is the minimum spanning tree by
//!    Euclidean distance between the UAVs' current positions (Prim's algorithm from UAV 0, ties
//!    to the lowest id), so it is deterministic. While the communication graph is connected its
//!    minimum spanning tree uses only links within comm range (it minimises the longest edge),
//!    so it is a spanning tree of the current graph; when the graph has split, the tree also
//!    holds the shortest link between the parts, and its spring pulls them back together.
//!
//! The sum, capped at `v_max`, is the desired velocity `v_des`. If its norm is below `force_min`
//! the UAV takes action 0 (or, with `idle_brake`, brakes toward rest: `v_des = 0`). Otherwise it
//! takes the action whose acceleration `a` is nearest (Euclidean, ties to the lowest index) to
//! `(v_des - drag * v) / dt`, the acceleration that gives it `v_des` after the step.
//!
//! Everything is plain f64 scalar arithmetic in a fixed order, so the policy is deterministic;
//! the scratch buffers live in the struct and are only (re)allocated when the swarm or the
//! terminal count grows. The tree costs O(n^2) per step, the rest O(n^2) for the repulsion plus
//! O(terminals near each UAV).

use super::Policy;
use crate::env::{ACTIONS, EnvConfig, Scenario, action_accel};
use serde::{Deserialize, Serialize};

/// Weights of the heuristic. All of them are ours (docs/scenario.md §5 publishes them); the
/// defaults were tuned with `examples/heuristic_tune.rs` at paper size (default `EnvConfig`,
/// 50 episodes for each of seeds 0-5, uniform and clustered terminals). Lengths are given
/// relative to the configuration's radii, so that the same weights carry over to scaled maps.
/// Weights must be finite, with `spring_scale > 0`.
///
/// | field | default | at paper size | meaning |
/// |---|---|---|---|
/// | `lookahead` | 0.0 | | forces are evaluated at `p + lookahead * v * dt` |
/// | `attract_gain` | 2.0 | | weight of `sum (t - q) / r_s` over unclaimed sensed terminals |
/// | `attract_cap` | 2.0 | | norm cap of the attraction (velocity units) |
/// | `repulse_gain` | 5.0 | | repulsion at distance 0, falling linearly to 0 at the range |
/// | `repulse_range` | 2.0 | 30 | repulsion range, in coverage radii |
/// | `spring_gain` | 3.0 | | spring force per `spring_scale` of stretch |
/// | `spring_start` | 0.8 | 24 | rest length of a tree link, in comm ranges |
/// | `spring_scale` | 0.2 | 6 | stretch that gives `spring_gain`, in comm ranges |
/// | `force_min` | 0.25 | | desired speeds below this give action 0 |
/// | `claim_at_coast` | false | | when on, other UAVs claim terminals from their look-ahead positions |
/// | `idle_brake` | false | | when on, a UAV below `force_min` brakes toward rest instead of taking action 0 |
///
/// That is: attraction `2 sum (t - q)/19` capped at 2, repulsion `5 (1 - d/30)`, spring
/// `3 (d - 24)/6`. What the tuning found (coverage index, connectivity rate; paper size, seeds
/// 0-5, 50 episodes each):
/// - The weights an independent implementation used (look-ahead 0.8, attraction gain and cap
///   1, repulsion 10, spring 10) keep the swarm connected (1.000) but cover only 0.163
///   (uniform) and 0.166 (clustered): the attraction is too weak to hold a UAV on its terminals
///   against the lattice.
/// - Stronger attraction (gain and cap 2-4) is the largest gain (about 0.19 / 0.22); very strong
///   attraction (gain and cap 8) starts to break links (connectivity 0.985).
/// - Look-ahead 0.4 or 0.8 costs 0.002-0.01 coverage and raises the energy index by about 0.03
///   against look-ahead 0 at every setting tried; claims at look-ahead positions change nothing
///   measurable.
/// - Stiff springs (gain 5-10 over 6 units) make linked UAVs oscillate in a two-step cycle (the
///   spring switches on and off every other step), which costs energy and coverage; gain 2
///   loses links (connectivity 0.995 with seeds at 0.979), gain 3 keeps 0.997 or better.
/// - `idle_brake` with `force_min` 0.6 lowers the energy index from 0.63 to 0.58 (reward +45)
///   for about 0.006 less coverage; off by default, because coverage is the metric that says
///   whether coverage was achieved (docs/scenario.md §1.4).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HeuristicParams {
    /// Forces are evaluated at `p + lookahead * v * dt` (in steps; 0.0; 0.8 would be the
    /// coasting position).
    pub lookahead: f64,
    /// Weight of the attraction `sum (t - q) / r_s` over unclaimed sensed terminals (2.0).
    pub attract_gain: f64,
    /// Norm cap of the attraction, in velocity units (2.0).
    pub attract_cap: f64,
    /// Repulsion between UAVs at distance 0; it falls linearly to 0 at the range (5.0).
    pub repulse_gain: f64,
    /// Repulsion range in coverage radii (2.0: 30 at paper size, where discs stop overlapping).
    pub repulse_range: f64,
    /// Spring force along a tree link stretched by `spring_scale` past its rest length (3.0).
    pub spring_gain: f64,
    /// Rest length of a tree link, in comm ranges (0.8: 24 at paper size).
    pub spring_start: f64,
    /// Stretch at which the spring reaches `spring_gain`, in comm ranges (0.2: 6 at paper size).
    pub spring_scale: f64,
    /// Desired speeds (norm of the capped force) below this give action 0 (0.25).
    pub force_min: f64,
    /// Whether another UAV claims a terminal from its look-ahead position (`true`) or from its
    /// position (`false`, the default: the coverage of the current state). The same with
    /// `lookahead` 0.
    pub claim_at_coast: bool,
    /// Below `force_min`, brake toward rest (`v_des = 0`, which is action 0 for a UAV nearly at
    /// rest) instead of taking action 0 (false).
    pub idle_brake: bool,
}

impl Default for HeuristicParams {
    fn default() -> Self {
        HeuristicParams::DEFAULT
    }
}

impl HeuristicParams {
    /// The tuned weights of the table above (a constant, for configuration enums' defaults).
    pub const DEFAULT: HeuristicParams = HeuristicParams {
        lookahead: 0.0,
        attract_gain: 2.0,
        attract_cap: 2.0,
        repulse_gain: 5.0,
        repulse_range: 2.0,
        spring_gain: 3.0,
        spring_start: 0.8,
        spring_scale: 0.2,
        force_min: 0.25,
        claim_at_coast: false,
        idle_brake: false,
    };

    /// The weights by name, in declaration order (the booleans aside), for validation.
    pub fn weights(&self) -> [(&'static str, f64); 9] {
        [
            ("lookahead", self.lookahead),
            ("attract_gain", self.attract_gain),
            ("attract_cap", self.attract_cap),
            ("repulse_gain", self.repulse_gain),
            ("repulse_range", self.repulse_range),
            ("spring_gain", self.spring_gain),
            ("spring_start", self.spring_start),
            ("spring_scale", self.spring_scale),
            ("force_min", self.force_min),
        ]
    }
}

/// Virtual forces: attraction to unclaimed sensed terminals, repulsion between close UAVs,
/// a spring along a spanning tree of the communication graph (see the module docs).
#[derive(Debug, Clone, Default)]
pub struct Heuristic {
    /// The weights.
    pub params: HeuristicParams,
    /// Look-ahead positions `p + lookahead * v * dt`.
    coast: Vec<[f64; 2]>,
    /// Summed force per UAV.
    force: Vec<[f64; 2]>,
    /// Spanning-tree parent per UAV (`u32::MAX` for the root).
    parent: Vec<u32>,
    /// Prim's state: whether a UAV is in the tree, and its distance^2 to the tree.
    in_tree: Vec<bool>,
    best: Vec<f64>,
    /// Per terminal, how many UAVs claim it.
    claims: Vec<u32>,
    /// Per UAV, the acceleration it wants (`None`: idle, action 0).
    want: Vec<Option<[f64; 2]>>,
}

fn dist2(a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    dx * dx + dy * dy
}

/// Scales `v` down to norm `cap` if it is longer.
fn cap(v: [f64; 2], cap: f64) -> [f64; 2] {
    let norm = (v[0] * v[0] + v[1] * v[1]).sqrt();
    if norm > cap && norm > 0.0 {
        let s = cap / norm;
        [v[0] * s, v[1] * s]
    } else {
        v
    }
}

impl Heuristic {
    /// The heuristic with the given weights.
    pub fn new(params: HeuristicParams) -> Self {
        Heuristic {
            params,
            ..Heuristic::default()
        }
    }

    /// Sizes the scratch buffers; allocates only when `n` or `m` grows.
    fn prepare(&mut self, n: usize, m: usize) {
        self.coast.resize(n, [0.0; 2]);
        self.force.resize(n, [0.0; 2]);
        self.parent.resize(n, u32::MAX);
        self.in_tree.resize(n, false);
        self.best.resize(n, f64::INFINITY);
        self.claims.resize(m, 0);
        self.want.resize(n, None);
    }

    /// Prim's minimum spanning tree over all pairs by distance between `pts`, rooted at 0,
    /// into `self.parent`. Ties go to the lowest id.
    fn spanning_tree(&mut self, pts: &[[f64; 2]]) {
        let n = pts.len();
        self.in_tree.iter_mut().for_each(|t| *t = false);
        self.best.iter_mut().for_each(|b| *b = f64::INFINITY);
        self.parent.iter_mut().for_each(|p| *p = u32::MAX);
        if n == 0 {
            return;
        }
        let mut next = 0;
        for _ in 0..n {
            let u = next;
            self.in_tree[u] = true;
            let mut pick = usize::MAX;
            let mut pick_d = f64::INFINITY;
            for v in 0..n {
                if self.in_tree[v] {
                    continue;
                }
                let d = dist2(pts[u], pts[v]);
                if d < self.best[v] {
                    self.best[v] = d;
                    self.parent[v] = u as u32;
                }
                if pick == usize::MAX || self.best[v] < pick_d {
                    pick = v;
                    pick_d = self.best[v];
                }
            }
            if pick == usize::MAX {
                break;
            }
            next = pick;
        }
    }

    /// The summed, not yet capped, force of every UAV into `self.force`.
    fn forces(&mut self, sc: &Scenario) {
        let cfg = sc.config();
        let p = self.params;
        let (pos, vel, terms) = (sc.positions(), sc.velocities(), sc.terminals());
        let n = pos.len();
        for ((q, x), v) in self.coast.iter_mut().zip(pos).zip(vel) {
            *q = [
                x[0] + p.lookahead * v[0] * cfg.dt,
                x[1] + p.lookahead * v[1] * cfg.dt,
            ];
        }
        let rc2 = cfg.coverage_radius * cfg.coverage_radius;
        let rs = cfg.sensing_radius;
        let rs2 = rs * rs;
        // Claims: per terminal, the UAVs covering it (from positions or look-ahead positions).
        let claim_pts: &[[f64; 2]] = if p.claim_at_coast { &self.coast } else { pos };
        for &c in claim_pts {
            mark(sc, &mut self.claims, c, rc2, true);
        }
        for (i, (&x, &q)) in pos.iter().zip(&self.coast).enumerate() {
            let own = claim_pts[i];
            // (a) attraction toward sensed terminals no other UAV claims.
            let mut a = [0.0; 2];
            let claims = &self.claims;
            sc.terminals_near(x, |k| {
                let t = terms[k];
                if dist2(x, t) > rs2 {
                    return;
                }
                let mine = u32::from(dist2(own, t) <= rc2);
                if claims[k] > mine {
                    return;
                }
                a[0] += (t[0] - q[0]) / rs;
                a[1] += (t[1] - q[1]) / rs;
            });
            self.force[i] = cap(
                [a[0] * p.attract_gain, a[1] * p.attract_gain],
                p.attract_cap,
            );
        }
        for &c in claim_pts {
            mark(sc, &mut self.claims, c, rc2, false);
        }
        // (b) repulsion between UAVs closer than the repulsion range.
        let rr = p.repulse_range * cfg.coverage_radius;
        if rr > 0.0 {
            for i in 0..n {
                for j in 0..n {
                    if i == j {
                        continue;
                    }
                    let (qi, qj) = (self.coast[i], self.coast[j]);
                    let d = dist2(qi, qj).sqrt();
                    if d >= rr {
                        continue;
                    }
                    let mag = p.repulse_gain * (1.0 - d / rr);
                    // Coincident UAVs push apart along a fixed, id-ordered direction.
                    let (ux, uy) = if d > 0.0 {
                        ((qi[0] - qj[0]) / d, (qi[1] - qj[1]) / d)
                    } else if i < j {
                        (-1.0, 0.0)
                    } else {
                        (1.0, 0.0)
                    };
                    self.force[i][0] += mag * ux;
                    self.force[i][1] += mag * uy;
                }
            }
        }
        // (c) spring along the spanning tree of the current positions.
        self.spanning_tree(pos);
        let rest = p.spring_start * cfg.comm_range;
        let scale = p.spring_scale * cfg.comm_range;
        for v in 0..n {
            let u = self.parent[v];
            if u == u32::MAX {
                continue;
            }
            let u = u as usize;
            let (qu, qv) = (self.coast[u], self.coast[v]);
            let d = dist2(qu, qv).sqrt();
            if d <= rest || d == 0.0 {
                continue;
            }
            let mag = p.spring_gain * (d - rest) / scale;
            let (ux, uy) = ((qu[0] - qv[0]) / d, (qu[1] - qv[1]) / d);
            self.force[v][0] += mag * ux;
            self.force[v][1] += mag * uy;
            self.force[u][0] -= mag * ux;
            self.force[u][1] -= mag * uy;
        }
    }
}

/// Adds (`add`) or removes one claim on every terminal within `r2` of `p`.
fn mark(sc: &Scenario, claims: &mut [u32], p: [f64; 2], r2: f64, add: bool) {
    let terms = sc.terminals();
    sc.terminals_near(p, |k| {
        if dist2(p, terms[k]) <= r2 {
            if add {
                claims[k] += 1;
            } else {
                claims[k] -= 1;
            }
        }
    });
}

/// The action whose acceleration is nearest to `want` (ties to the lowest index).
fn nearest_action(want: [f64; 2], cfg: &EnvConfig) -> usize {
    let mut best = 0;
    let mut best_d = f64::INFINITY;
    for k in 0..ACTIONS.len() {
        let d = dist2(want, action_accel(cfg, k));
        if d < best_d {
            best = k;
            best_d = d;
        }
    }
    best
}

impl Heuristic {
    /// Each UAV's wanted acceleration into `self.want` (see the module docs).
    fn plan(&mut self, sc: &Scenario) {
        let cfg = sc.config();
        let n = sc.positions().len();
        self.prepare(n, sc.terminals().len());
        self.forces(sc);
        let vel = sc.velocities();
        for ((want, &force), v) in self.want.iter_mut().zip(&self.force).zip(vel).take(n) {
            let v_des = cap(force, cfg.v_max);
            let speed = (v_des[0] * v_des[0] + v_des[1] * v_des[1]).sqrt();
            let idle = speed < self.params.force_min;
            *want = if idle && !self.params.idle_brake {
                None
            } else {
                let v_des = if idle { [0.0; 2] } else { v_des };
                Some([
                    (v_des[0] - cfg.drag * v[0]) / cfg.dt,
                    (v_des[1] - cfg.drag * v[1]) / cfg.dt,
                ])
            };
        }
    }
}

impl Policy for Heuristic {
    fn act(&mut self, sc: &Scenario, _: &[f32], actions: &mut [usize]) {
        let cfg = sc.config();
        assert_eq!(
            actions.len(),
            sc.positions().len(),
            "one action slot per UAV"
        );
        self.plan(sc);
        for (a, want) in actions.iter_mut().zip(&self.want) {
            *a = want.map_or(0, |w| nearest_action(w, cfg));
        }
    }
}

/// The heuristic softened into a distribution over the 17 actions, the prior of a residual
/// policy (`warm_start = residual`, docs/scenario.md §3.3):
/// `log pi_h(a | s) = -(|acc(a) - w|^2 - |acc(a*) - w|^2) / (tau accel_high^2) + const`, where
/// `w` is the acceleration the heuristic wants (0 for an idle UAV) and `a*` the action it
/// takes, the one nearest to `w`. [`HeuristicPrior::write`] writes `beta` times the bracket, so
/// the heuristic's action scores exactly 0 and every other action less (or 0 for an exact tie,
/// which the heuristic breaks to the lowest index like [`crate::nn::greedy`]): the most
/// probable action of `z + beta log pi_h` with `z = 0` is the heuristic's, bit for bit.
///
/// The prior uses what the heuristic uses: every terminal within each UAV's sensing radius,
/// which terminals other UAVs cover, and every UAV's position (for the spanning tree and the
/// repulsion), so a swarm that flies a residual policy must share that information.
#[derive(Debug, Clone)]
pub struct HeuristicPrior {
    heuristic: Heuristic,
    beta: f64,
    temperature: f64,
}

impl HeuristicPrior {
    /// The prior of the heuristic with weights `params`, weighted by `beta`, softened by
    /// `temperature` (in units of `accel_high^2`).
    pub fn new(params: HeuristicParams, beta: f64, temperature: f64) -> Self {
        HeuristicPrior {
            heuristic: Heuristic::new(params),
            beta,
            temperature,
        }
    }

    /// Writes `beta log pi_h(. | s)` (up to a constant per UAV, see the type's docs) of every
    /// UAV of `sc`'s current state: 17 values per UAV, UAV-major (the layout of the logits'
    /// columns).
    ///
    /// # Panics
    /// If `out` does not hold 17 values per UAV.
    pub fn write(&mut self, sc: &Scenario, out: &mut [f32]) {
        let cfg = sc.config();
        let k = ACTIONS.len();
        assert_eq!(
            out.len(),
            sc.positions().len() * k,
            "17 prior values per UAV"
        );
        self.heuristic.plan(sc);
        let scale = self.beta / (self.temperature * cfg.accel_high * cfg.accel_high);
        for (row, want) in out.chunks_exact_mut(k).zip(&self.heuristic.want) {
            let w = want.unwrap_or([0.0; 2]);
            let best = dist2(
                w,
                action_accel(cfg, want.map_or(0, |w| nearest_action(w, cfg))),
            );
            for (a, v) in row.iter_mut().enumerate() {
                *v = (-(dist2(w, action_accel(cfg, a)) - best) * scale) as f32;
            }
        }
    }
}
