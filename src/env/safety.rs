//! The preemptive connectivity masks (ours; the paper names connection preservation, §3.1, not
//! the mechanism): the actions a UAV may take so that the swarm stays connected whatever the
//! others do among their own allowed actions. A policy that only samples allowed actions never
//! disconnects the swarm, so no move has to be undone after the fact. `env.action_mask` picks
//! one: `on` (mask v1) or `v2`, which admits far more (the heuristic held to v1 covers 0.152,
//! held to v2 0.191, unmasked 0.194; docs/scenario.md §1.5).
//!
//! Both rest on *braking*, action 0 (no thrust): with drag `d < 1` the velocity decays
//! geometrically, so a UAV that brakes from now on comes to rest at its stopping point
//! `s = clamp(p + v dt d / (1 - d))` (per axis; a wall only stops it earlier on that axis).
//!
//! # Mask v1
//! The UAV's whole braking path, and its next position whatever it does, stay within the ball
//! `B = ball(s, r)` with `r = |v| dt d / (1 - d)` that we keep track of.
//!
//! For a pair of UAVs take the smallest ball containing `B_i` and `B_j`: its centre `c_ij`
//! lies on the line through `s_i` and `s_j`, and its radius `rho_ij` is half the *width*
//! `w_ij = |s_i - s_j| + r_i + r_j` (the largest distance between a point of `B_i` and one of
//! `B_j`), or the larger radius when one ball holds the other. A pair with `rho_ij <= R / 2`
//! (`R` the comm range, less a small margin for rounding) is linked now and along both braking
//! paths.
//!
//! Each step: take a minimum spanning tree (Prim, in id order, by `rho`) of the pairs with
//! `rho_ij <= R / 2`. An action of UAV `i` is allowed iff its new ball (its stopping point and
//! radius after the action, computed with the environment's own dynamics) lies within
//! `ball(c_ij, R / 2)` for each of its tree edges.
//!
//! * **Never empty.** Braking leaves the stopping point where it is and shrinks the radius by
//!   the drag factor, so the new ball lies inside the old one, which lies inside every
//!   `ball(c_ij, rho_ij)` and so inside `ball(c_ij, R / 2)`: braking is always allowed.
//! * **Connected by construction.** If every UAV takes an allowed action, both ends of each
//!   tree edge end inside one ball of radius `R / 2`, so the edge's new `rho` is at most
//!   `R / 2`: the tree survives as a set of linked pairs, and since a UAV's position lies in
//!   its ball, the two UAVs of every tree edge are within `R` of each other: the swarm is
//!   connected at every step. By induction this holds for the
//!   whole episode, given a start whose width graph is connected (a start at rest has width =
//!   distance, so the initial placement, which links every UAV within the comm range, gives
//!   one unless a link is within the rounding margin of the range).
//!
//! v1 is conservative twice over: a ball of radius `r` around the stopping point holds a
//! braking path of length `r` (a diameter of `2 r` for a segment of `r`), and the two balls
//! must be within `R` of each other *whatever the two UAVs' timing*, although under braking
//! both move at once.
//!
//! # Mask v2
//! **The braking path.** Braking `t` steps from position `p` at velocity `v` reaches
//! `x(tau) = clamp(p + tau k v)` at `tau = 1 - d^t`, with `k = dt d / (1 - d)` and the clamp to
//! the map per axis (a wall clamps the position and zeroes the velocity component into it, which
//! is what clamping the unclamped path does; no speed limit binds, since braking only slows).
//! `x` is piecewise linear in `tau`, with a kink where an axis meets a wall (at most two per
//! axis). Braking one step moves a UAV along its own path: the path from the new state is the
//! tail `tau >= 1 - d` of the old one, re-parametrised to [0, 1].
//!
//! **The invariant.** A pair is *v2-linked* when its *synchronised braking distance*
//! `w_ij = max_tau |x_i(tau) - x_j(tau)|` (both UAVs braking from now on, at the same `tau`) is
//! at most `R` (less the margin). `|x_i - x_j|` is convex in `tau` wherever both paths are
//! linear, so the largest value is at `tau` = 0, 1 or a kink of either path: exact, and
//! cheap. The invariant is: *the v2-linked pairs connect the swarm*. Each step, take a minimum
//! spanning tree (Prim, in id order, by `w`) of the v2-linked pairs.
//!
//! **The split.** For a tree edge `(i, j)` let `c_ij(tau)` be the midpoint of the two UAVs'
//! braking paths *from the state one braking step leads to* (the tails above): where the pair's
//! midpoint would be if both braked now. An action of UAV `i` is allowed iff, for each of its
//! tree edges, its braking path after the action, `x_i'(tau)` (from its position and velocity
//! after the action, computed with the environment's own dynamics), stays within `R / 2` of
//! `c_ij(tau)` for every `tau` in [0, 1] (checked at 0, 1 and the kinks of both, exact as
//! above). Each end of a link gets half the range around the link's braking midpoint: the
//! slack `(R - |x_i - x_j|) / 2` of each end, at each `tau`, is its own to use.
//!
//! * **Never empty.** Braking gives the tail of `i`'s current path, and the tail of `j`'s
//!   is its partner in `c_ij`: `|x_i - c_ij| = |x_i - x_j| / 2 <= w_ij / 2 <= R / 2` at every
//!   `tau`. Braking is allowed by this test itself (a unit test checks it up to rounding);
//!   the mask also writes it allowed outright, so that the few ulps by which a recomputed path
//!   can differ never remove it (the margin on `R` covers them in the guarantee).
//! * **Connected by construction.** If every UAV takes an allowed action, both ends of each
//!   tree edge end with braking paths within `R / 2` of the same `c_ij(tau)` at every `tau`,
//!   so the edge's new `w` is at most `R`: the tree's pairs are v2-linked again, and at
//!   `tau = 0` (the new positions) within `R` of each other, so the swarm is connected. By
//!   induction this holds for the whole episode, from the initial placement (at rest, `w` is
//!   the distance, and the placement links every UAV within the comm range).
//!
//! v2 lets a pair translate together at any speed (the centre moves with it), and lets a UAV
//! use its link's slack in any direction, timing included. What it still refuses: a link whose
//! ends brake apart past `R`, and a move of one end into slack that the split gives the other
//! (its half is fixed at `R / 2` around the midpoint, whoever moves). A UAV with no tree edge
//! (a swarm of one) may take every action, as in v1. It allocates nothing per step once its
//! scratch has grown: per UAV, a fixed-size record per tree edge.

use super::config::{ActionMask, EnvConfig};
use super::dynamics::move_uav;
use super::{N_ACTIONS, action_accel, dist2};

/// Rounding margin: the width graph uses `comm_range (1 - MARGIN)` so that the few ulps by
/// which a recomputed stopping point can differ never push a link past the comm range.
const MARGIN: f64 = 1e-9;

/// Caller-kept scratch for [`write_action_mask`], so that a step allocates nothing.
#[derive(Debug, Clone, Default)]
pub struct MaskScratch {
    stop: Vec<[f64; 2]>,
    radius: Vec<f64>,
    in_tree: Vec<bool>,
    best: Vec<f64>,
    parent: Vec<usize>,
    /// Per UAV, its tree edges' containing balls: (centre, radius bound R / 2).
    balls: Vec<Vec<[f64; 2]>>,
    /// Mask v2: each UAV's braking path from its current state.
    paths: Vec<Path>,
    /// Mask v2: per UAV, the centre paths of its tree edges.
    centres: Vec<Vec<Centre>>,
}

/// Distance travelled from velocity `v` when braking forever: `dt d / (1 - d)` times `v`.
fn braking_factor(cfg: &EnvConfig) -> f64 {
    cfg.dt * cfg.drag / (1.0 - cfg.drag)
}

/// The stopping point and ball radius of a UAV at `p` moving at `v`.
fn stopping(cfg: &EnvConfig, p: [f64; 2], v: [f64; 2]) -> ([f64; 2], f64) {
    let k = braking_factor(cfg);
    let map = cfg.map_size;
    let s = [
        (p[0] + k * v[0]).clamp(0.0, map),
        (p[1] + k * v[1]).clamp(0.0, map),
    ];
    (s, k * (v[0] * v[0] + v[1] * v[1]).sqrt())
}

/// Writes, for every UAV `i`, `out[i * 17 + a] = 1` if action `a` is allowed and 0 if not,
/// under the mask `cfg.action_mask` selects (v1 or v2, see the module docs; with the mask off,
/// every action); action 0 is always allowed.
///
/// # Panics
/// If the slices do not match `n_uavs` UAVs, or `cfg.drag >= 1` (checked by
/// [`EnvConfig::validate`] when the mask is on).
pub fn write_action_mask(
    cfg: &EnvConfig,
    pos: &[[f64; 2]],
    vel: &[[f64; 2]],
    scratch: &mut MaskScratch,
    out: &mut [u8],
) {
    let n = pos.len();
    assert!(
        vel.len() == n && out.len() == n * N_ACTIONS,
        "env: mask buffers"
    );
    match cfg.action_mask {
        ActionMask::Off => out.fill(1),
        ActionMask::On => {
            assert!(cfg.drag < 1.0, "env: the action mask needs drag < 1");
            write_mask_v1(cfg, pos, vel, scratch, out);
        }
        ActionMask::V2 => {
            assert!(cfg.drag < 1.0, "env: the action mask needs drag < 1");
            write_mask_v2(cfg, pos, vel, scratch, out);
        }
    }
}

/// Mask v1 (see the module docs).
fn write_mask_v1(
    cfg: &EnvConfig,
    pos: &[[f64; 2]],
    vel: &[[f64; 2]],
    scratch: &mut MaskScratch,
    out: &mut [u8],
) {
    let n = pos.len();
    let r_max = cfg.comm_range * (1.0 - MARGIN);
    let MaskScratch {
        stop,
        radius,
        in_tree,
        best,
        parent,
        balls,
        ..
    } = scratch;
    stop.clear();
    radius.clear();
    for (&p, &v) in pos.iter().zip(vel) {
        let (s, r) = stopping(cfg, p, v);
        stop.push(s);
        radius.push(r);
    }
    let half = r_max / 2.0;
    let ball = |i: usize, j: usize| containing_ball(stop[i], radius[i], stop[j], radius[j]);
    // Prim's minimum spanning forest over the pairs with rho <= R / 2, from UAV 0, in id order.
    balls.resize_with(n, Vec::new);
    balls.iter_mut().for_each(Vec::clear);
    spanning_forest(
        n,
        half,
        (in_tree, best, parent),
        |u, j| ball(u, j).1,
        |u, p| {
            let (c, _) = ball(u, p);
            balls[u].push(c);
            balls[p].push(c);
        },
    );
    for i in 0..n {
        let row = &mut out[i * N_ACTIONS..(i + 1) * N_ACTIONS];
        row[0] = 1;
        for (a, allowed) in row.iter_mut().enumerate().skip(1) {
            let (p, v) = move_uav(cfg, a, pos[i], vel[i]);
            let (s, r) = stopping(cfg, p, v);
            let inside = balls[i].iter().all(|&c| dist2(s, c).sqrt() + r <= half);
            *allowed = u8::from(inside);
        }
    }
}

/// Mask v2 (see the module docs).
fn write_mask_v2(
    cfg: &EnvConfig,
    pos: &[[f64; 2]],
    vel: &[[f64; 2]],
    scratch: &mut MaskScratch,
    out: &mut [u8],
) {
    let n = pos.len();
    let (map, r_max) = (cfg.map_size, cfg.comm_range * (1.0 - MARGIN));
    let half = r_max / 2.0;
    let MaskScratch {
        in_tree,
        best,
        parent,
        paths,
        centres,
        ..
    } = scratch;
    paths.clear();
    paths.extend(pos.iter().zip(vel).map(|(&p, &v)| Path::braking(cfg, p, v)));
    // Prim's minimum spanning forest over the pairs whose synchronised braking keeps them
    // linked, by that largest distance, from UAV 0, in id order.
    centres.resize_with(n, Vec::new);
    centres.iter_mut().for_each(Vec::clear);
    spanning_forest(
        n,
        r_max,
        (in_tree, best, parent),
        |u, j| paths[u].farthest_in_step(&paths[j], map),
        |u, p| {
            let c = Centre::of(cfg, pos, vel, u, p);
            centres[u].push(c);
            centres[p].push(c);
        },
    );
    for i in 0..n {
        let row = &mut out[i * N_ACTIONS..(i + 1) * N_ACTIONS];
        row[0] = 1;
        for (a, allowed) in row.iter_mut().enumerate().skip(1) {
            let (p, v) = move_uav(cfg, a, pos[i], vel[i]);
            let path = Path::braking(cfg, p, v);
            let inside = centres[i]
                .iter()
                .all(|c| path.farthest_from(c, map) <= half);
            *allowed = u8::from(inside);
        }
    }
}

/// At most this many kinks in (0, 1) per path: each axis meets at most two walls.
const KINKS: usize = 4;

/// A braking path: `tau -> clamp(a + tau b)` for `tau` in [0, 1], clamped to the map per axis.
/// Braking `t` steps from position `p` at velocity `v` reaches `tau = 1 - drag^t` of the path
/// with `a = p`, `b = v dt d / (1 - d)`: the velocity decays geometrically, and a wall stops the
/// axis that meets it (the position is clamped and that velocity component zeroed), which is
/// the clamp. The path is piecewise linear in `tau`, with a kink where an axis meets a wall.
#[derive(Debug, Clone, Copy, Default)]
struct Path {
    a: [f64; 2],
    b: [f64; 2],
}

impl Path {
    /// The braking path of a UAV at `p` moving at `v`.
    fn braking(cfg: &EnvConfig, p: [f64; 2], v: [f64; 2]) -> Path {
        let k = braking_factor(cfg);
        Path {
            a: p,
            b: [k * v[0], k * v[1]],
        }
    }

    /// The point at `tau`.
    fn at(&self, tau: f64, map: f64) -> [f64; 2] {
        [
            (self.a[0] + tau * self.b[0]).clamp(0.0, map),
            (self.a[1] + tau * self.b[1]).clamp(0.0, map),
        ]
    }

    /// The kinks in (0, 1) into `out`; returns how many.
    fn kinks(&self, map: f64, out: &mut [f64; KINKS]) -> usize {
        let mut k = 0;
        for axis in 0..2 {
            let (a, b) = (self.a[axis], self.b[axis]);
            if b != 0.0 {
                for wall in [0.0, map] {
                    let t = (wall - a) / b;
                    if t > 0.0 && t < 1.0 {
                        out[k] = t;
                        k += 1;
                    }
                }
            }
        }
        k
    }

    /// The largest distance between this path and `other` at the same `tau`: the distance is
    /// convex on each piece where both are linear, so its largest value is at 0, 1 or a kink.
    fn farthest_in_step(&self, other: &Path, map: f64) -> f64 {
        let (mut ka, mut kb) = ([0.0; KINKS], [0.0; KINKS]);
        let (na, nb) = (self.kinks(map, &mut ka), other.kinks(map, &mut kb));
        [0.0, 1.0]
            .iter()
            .chain(&ka[..na])
            .chain(&kb[..nb])
            .map(|&t| dist2(self.at(t, map), other.at(t, map)).sqrt())
            .fold(0.0, f64::max)
    }

    /// The largest distance between this path and the centre path `c` at the same `tau`.
    fn farthest_from(&self, c: &Centre, map: f64) -> f64 {
        let mut ka = [0.0; KINKS];
        let na = self.kinks(map, &mut ka);
        [0.0, 1.0]
            .iter()
            .chain(&ka[..na])
            .chain(&c.kinks[..c.n_kinks])
            .map(|&t| dist2(self.at(t, map), c.at(t, map)).sqrt())
            .fold(0.0, f64::max)
    }
}

/// The centre path of a tree edge `(i, j)` in mask v2: at each `tau`, the midpoint of the two
/// UAVs' braking paths from the state one more braking step leads to (`p + v dt d`, velocity
/// `d v`, before any wall: the clamp of the paths takes the walls). That is the tail of each
/// UAV's current braking path from `tau = 1 - d` on, re-parametrised to [0, 1].
#[derive(Debug, Clone, Copy)]
struct Centre {
    u: Path,
    w: Path,
    kinks: [f64; 2 * KINKS],
    n_kinks: usize,
}

impl Centre {
    fn of(cfg: &EnvConfig, pos: &[[f64; 2]], vel: &[[f64; 2]], i: usize, j: usize) -> Centre {
        let next = |k: usize| {
            let (p, v, d) = (pos[k], vel[k], cfg.drag);
            Path::braking(
                cfg,
                [p[0] + v[0] * cfg.dt * d, p[1] + v[1] * cfg.dt * d],
                [d * v[0], d * v[1]],
            )
        };
        let (u, w) = (next(i), next(j));
        let mut kinks = [0.0; 2 * KINKS];
        let (mut ku, mut kw) = ([0.0; KINKS], [0.0; KINKS]);
        let (nu, nw) = (
            u.kinks(cfg.map_size, &mut ku),
            w.kinks(cfg.map_size, &mut kw),
        );
        kinks[..nu].copy_from_slice(&ku[..nu]);
        kinks[nu..nu + nw].copy_from_slice(&kw[..nw]);
        Centre {
            u,
            w,
            kinks,
            n_kinks: nu + nw,
        }
    }

    fn at(&self, tau: f64, map: f64) -> [f64; 2] {
        let (a, b) = (self.u.at(tau, map), self.w.at(tau, map));
        [(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0]
    }
}

/// Prim's minimum spanning forest of `n` UAVs over the pairs whose `weight` is at most `limit`,
/// from UAV 0 in id order: each next UAV is the one closest to the tree (the first of equals),
/// or a new root when none is within `limit`; `edge(u, p)` is called as UAV `u` joins the tree
/// under `p`. The scratch vectors (in the tree, best weight, parent) are reset here.
fn spanning_forest(
    n: usize,
    limit: f64,
    (in_tree, best, parent): (&mut Vec<bool>, &mut Vec<f64>, &mut Vec<usize>),
    weight: impl Fn(usize, usize) -> f64,
    mut edge: impl FnMut(usize, usize),
) {
    in_tree.clear();
    in_tree.resize(n, false);
    best.clear();
    best.resize(n, f64::INFINITY);
    parent.clear();
    parent.resize(n, usize::MAX);
    for _ in 0..n {
        let Some(u) = (0..n)
            .filter(|&i| !in_tree[i])
            .min_by(|&a, &b| best[a].total_cmp(&best[b]))
        else {
            break;
        };
        in_tree[u] = true;
        if parent[u] != usize::MAX {
            edge(u, parent[u]);
        }
        for j in 0..n {
            if !in_tree[j] {
                let w = weight(u, j);
                if w <= limit && w < best[j] {
                    best[j] = w;
                    parent[j] = u;
                }
            }
        }
    }
}

/// The centre and radius of the smallest ball containing `ball(a, ra)` and `ball(b, rb)`.
fn containing_ball(a: [f64; 2], ra: f64, b: [f64; 2], rb: f64) -> ([f64; 2], f64) {
    let d = dist2(a, b).sqrt();
    if ra >= d + rb {
        return (a, ra);
    }
    if rb >= d + ra {
        return (b, rb);
    }
    // The two balls span the segment from a - ra u to b + rb u (u = (b - a) / d); its
    // midpoint lies at distance (d + rb - ra) / 2 from a along u.
    let t = (d + rb - ra) / (2.0 * d);
    (
        [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])],
        (d + ra + rb) / 2.0,
    )
}

/// `action` if the mask column `m` allows it, else the allowed action whose acceleration is
/// nearest to `action`'s (Euclidean; ties to the lowest index). Braking (action 0) is always
/// allowed (docs/scenario.md §1.5), so there is one.
pub fn nearest_allowed(cfg: &EnvConfig, action: usize, m: &[u8]) -> usize {
    if m[action] != 0 {
        return action;
    }
    let accel = |a: usize| action_accel(cfg, a);
    let want = accel(action);
    let mut best = (f64::INFINITY, 0);
    for c in (0..N_ACTIONS).filter(|&c| m[c] != 0) {
        let a = accel(c);
        let d = (a[0] - want[0]).powi(2) + (a[1] - want[1]).powi(2);
        if d < best.0 {
            best = (d, c);
        }
    }
    best.1
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_masked_label_becomes_the_nearest_allowed_action() {
        let cfg = EnvConfig::default();
        let mut m = [0u8; N_ACTIONS];
        m[0] = 1;
        // Only braking allowed: every label becomes 0.
        assert_eq!(nearest_allowed(&cfg, 9, &m), 0);
        // Action 9 (high east) masked, 1 (low east) allowed: the low thrust the same way.
        m[1] = 1;
        assert_eq!(nearest_allowed(&cfg, 9, &m), 1);
        m[9] = 1;
        assert_eq!(nearest_allowed(&cfg, 9, &m), 9);
    }

    #[test]
    fn braking_follows_its_path_to_the_walls() {
        // The proof of mask v2 rests on this: braking t steps from (p, v) reaches tau = 1 - d^t
        // of the clamped path, walls included.
        let cfg = EnvConfig::default();
        let map = cfg.map_size;
        let mut walls = 0;
        for (p, v) in [
            ([1.0, 199.0], [-2.0, 1.5]),
            ([195.0, 3.0], [1.9, -0.5]),
            ([100.0, 100.0], [1.2, -1.6]),
            ([0.0, 50.0], [0.0, 2.0]),
            ([198.0, 197.5], [1.4, 1.4]),
        ] {
            let path = Path::braking(&cfg, p, v);
            walls += path.kinks(map, &mut [0.0; KINKS]);
            let (mut q, mut w) = (p, v);
            for t in 1..80 {
                (q, w) = move_uav(&cfg, 0, q, w);
                let at = path.at(1.0 - cfg.drag.powi(t), map);
                assert!(
                    dist2(q, at).sqrt() < 1e-9,
                    "{p:?} {v:?} step {t}: {q:?} vs {at:?}"
                );
            }
        }
        assert!(walls >= 4, "the cases meet the walls {walls} times");
    }

    #[test]
    fn braking_passes_mask_v2_by_its_own_test() {
        // Braking is allowed by construction, not only because the mask writes it so: its
        // path lies within half the comm range of every tree edge's centre path (up to the
        // rounding the margin absorbs), in the states of random walks over allowed actions,
        // on a map small enough for the walls to matter.
        use crate::env::Scenario;
        use crate::rng::{Stream, stream};
        use rand::{RngExt, SeedableRng};
        let cfg = EnvConfig {
            action_mask: ActionMask::V2,
            map_size: 50.0,
            comm_range: 12.0,
            coverage_radius: 6.0,
            sensing_radius: 8.0,
            accel_high: 2.0,
            v_max: 3.0,
            ..EnvConfig::default()
        };
        let n = cfg.n_uavs;
        let half = cfg.comm_range * (1.0 - MARGIN) / 2.0;
        let (mut mask, mut scratch) = (vec![0u8; n * N_ACTIONS], MaskScratch::default());
        let (mut actions, mut rewards) = (vec![0usize; n], vec![0.0; n]);
        let (mut worst, mut edges) = (f64::NEG_INFINITY, 0usize);
        for seed in 0..20 {
            let mut sc = Scenario::new(cfg.clone(), stream(seed, Stream::Scenario(0))).unwrap();
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            sc.reset().unwrap();
            loop {
                sc.write_action_mask(&mut scratch, &mut mask);
                let (pos, vel) = (sc.positions(), sc.velocities());
                for (i, a) in actions.iter_mut().enumerate() {
                    let (p, v) = move_uav(&cfg, 0, pos[i], vel[i]);
                    let path = Path::braking(&cfg, p, v);
                    for c in &scratch.centres[i] {
                        worst = worst.max(path.farthest_from(c, cfg.map_size) - half);
                        edges += 1;
                    }
                    let row = &mask[i * N_ACTIONS..(i + 1) * N_ACTIONS];
                    let ok: Vec<usize> = (0..N_ACTIONS).filter(|&k| row[k] == 1).collect();
                    *a = ok[rng.random_range(0..ok.len())];
                }
                if sc.step(&actions, &mut rewards).unwrap().truncated {
                    break;
                }
            }
        }
        // Every UAV has a tree edge (n - 1 edges, two ends each, per step).
        assert_eq!(edges, 20 * cfg.episode_length * 2 * (n - 1));
        assert!(worst <= 1e-12, "braking leaves its share by {worst:e}");
    }
}
