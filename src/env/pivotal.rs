//! Who broke the swarm (docs/scenario.md §1.7): the per-UAV connectivity cost of one step,
//! charged to the *pivotal movers*, and the spanning-tree link lengths of a swarm, for the
//! diagnostics of `sbppo eval --diagnose`.
//!
//! # The attribution rule
//! Let `G` be the communication graph after every UAV's move and `G_{-i}` the graph with UAV
//! `i` put back where it was before the step (its move undone, the others' kept, as the shield
//! undoes a move). If `G` is connected nobody is charged. Otherwise:
//!
//! 1. **Pivotal movers.** UAV `i` is charged (`c_i = 1`) iff `G_{-i}` has fewer components
//!    than `G`: its move alone cut a link the swarm needed, whatever the others did. With one
//!    break this is "the swarm would be connected had `i` stayed"; with several independent
//!    breaks in one step each breaker is charged.
//! 2. **Joint breaks.** If no single UAV is pivotal (two UAVs flew apart, and undoing either
//!    move alone leaves them out of range), every UAV that moved and is an end of a *cut link*
//!    (a link of the graph before the step whose ends are now in different components) is
//!    charged: each of them took part in breaking a link the swarm lost.
//!
//! A UAV that did not move (at rest, no thrust) is never charged, and a swarm that stays apart
//! is not charged again for it: the cost counts the moves that break the swarm. It is computed
//! on the moves as sampled, before any shield undo, so under `shield` it names the UAVs the
//! undo *should* blame (see [`crate::env::StepInfo::undone_pivotal`]).

use super::comm_graph::CommGraph;
use super::config::EnvConfig;

/// Caller-kept scratch for [`charge_pivotal`], so that a step allocates nothing.
#[derive(Debug, Clone)]
pub(super) struct PivotScratch {
    pos: Vec<[f64; 2]>,
    graph: CommGraph,
}

impl PivotScratch {
    pub fn new(cfg: &EnvConfig) -> Self {
        PivotScratch {
            pos: vec![[0.0; 2]; cfg.n_uavs],
            graph: CommGraph::new(cfg),
        }
    }
}

/// Writes `cost[i]` in {0, 1} for the step from `prev` to `pos`, whose graph is `after` (see
/// the module docs); returns how many UAVs were charged. O(n) when `after` is connected.
pub(super) fn charge_pivotal(
    prev: &[[f64; 2]],
    pos: &[[f64; 2]],
    after: &CommGraph,
    scratch: &mut PivotScratch,
    cost: &mut [f64],
) -> usize {
    cost.iter_mut().for_each(|c| *c = 0.0);
    if after.is_connected() {
        return 0;
    }
    let components = after.component_sizes().len();
    let comp = after.components();
    let PivotScratch { pos: trial, graph } = scratch;
    trial.copy_from_slice(pos);
    let mut charged = 0;
    for i in 0..pos.len() {
        // Undoing i's move changes only i's links; it can merge components only if i's old
        // position reaches a UAV outside i's component (all the parts i's component would fall
        // into without i are linked to i now). The cheap test spares most rebuilds.
        if prev[i] == pos[i] || !after.links_other_component(pos, prev[i], comp[i]) {
            continue;
        }
        trial[i] = prev[i];
        graph.rebuild(trial);
        if graph.component_sizes().len() < components {
            cost[i] = 1.0;
            charged += 1;
        }
        trial[i] = pos[i];
    }
    if charged > 0 {
        return charged;
    }
    // A joint break: the moved ends of the links of the previous graph that now cross
    // components.
    graph.rebuild(prev);
    for i in 0..pos.len() {
        let cut = graph
            .neighbors(i)
            .iter()
            .any(|&j| comp[j as usize] != comp[i]);
        if cut && prev[i] != pos[i] {
            cost[i] = 1.0;
            charged += 1;
        }
    }
    charged
}

/// The lengths of the links of a Euclidean minimum spanning tree of `pos` (Prim's, from UAV 0,
/// in id order; `n - 1` lengths, whatever the comm range), appended to `out`. A connected swarm
/// with coverage discs that do not overlap has every one of them near the comm range; a length
/// above it is a link the swarm lacks.
pub fn spanning_tree_lengths(pos: &[[f64; 2]], out: &mut Vec<f64>) {
    let n = pos.len();
    if n < 2 {
        return;
    }
    let mut best = vec![f64::INFINITY; n];
    let mut in_tree = vec![false; n];
    let mut u = 0;
    for _ in 1..n {
        in_tree[u] = true;
        let mut next = usize::MAX;
        for j in 0..n {
            if in_tree[j] {
                continue;
            }
            best[j] = best[j].min(super::dist2(pos[u], pos[j]));
            if next == usize::MAX || best[j] < best[next] {
                next = j;
            }
        }
        out.push(best[next].sqrt());
        u = next;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(n: usize) -> EnvConfig {
        EnvConfig {
            n_uavs: n,
            ..EnvConfig::default()
        }
    }

    fn charge(prev: &[[f64; 2]], pos: &[[f64; 2]]) -> Vec<f64> {
        let c = cfg(pos.len());
        let after = CommGraph::of(&c, pos);
        let mut s = PivotScratch::new(&c);
        let mut cost = vec![9.0; pos.len()];
        let k = charge_pivotal(prev, pos, &after, &mut s, &mut cost);
        assert_eq!(k, cost.iter().filter(|&&x| x == 1.0).count());
        cost
    }

    #[test]
    fn the_mover_is_blamed_not_the_uav_it_cut_off() {
        // A chain 0 - 1 - 2 at 29 apart. UAV 1 moves 2 towards 0: the link 1 - 2 breaks and UAV
        // 2, which stayed where it was, is cut off. The shield's order (outside the largest
        // component first) would undo UAV 2; the cost blames UAV 1.
        let prev = [[100.0, 100.0], [129.0, 100.0], [158.0, 100.0]];
        let pos = [[100.0, 100.0], [127.0, 100.0], [158.0, 100.0]];
        assert_eq!(charge(&prev, &pos), [0.0, 1.0, 0.0]);
        // The same break with UAV 2 drifting too (but not away): still only UAV 1.
        let pos = [[100.0, 100.0], [127.0, 100.0], [157.5, 100.0]];
        assert_eq!(charge(&prev, &pos), [0.0, 1.0, 0.0]);
        // UAV 2 flies off on its own: UAV 2 is the mover.
        let pos = [[100.0, 100.0], [129.0, 100.0], [160.0, 100.0]];
        assert_eq!(charge(&prev, &pos), [0.0, 0.0, 1.0]);
    }

    #[test]
    fn a_joint_break_charges_both_ends_and_independent_breaks_each_breaker() {
        // 1 and 2 both fly 1.5 apart from 29: undoing either move alone leaves 30.5 > 30.
        let prev = [[100.0, 100.0], [129.0, 100.0], [158.0, 100.0]];
        let pos = [[100.0, 100.0], [127.5, 100.0], [159.5, 100.0]];
        assert_eq!(charge(&prev, &pos), [0.0, 1.0, 1.0]);
        // A chain 0 - 1 - 2 - 3 whose two ends fly off: 0 leaves 1 and 3 leaves 2.
        let prev = [[40.0, 100.0], [69.0, 100.0], [98.0, 100.0], [127.0, 100.0]];
        let pos = [[38.0, 100.0], [69.0, 100.0], [98.0, 100.0], [129.0, 100.0]];
        assert_eq!(charge(&prev, &pos), [1.0, 0.0, 0.0, 1.0]);
    }

    #[test]
    fn no_charge_when_connected_or_when_the_swarm_was_already_apart() {
        let prev = [[100.0, 100.0], [129.0, 100.0]];
        assert_eq!(charge(&prev, &[[101.0, 100.0], [129.0, 100.0]]), [0.0, 0.0]);
        // Apart before and after, no link lost this step: nobody breaks anything.
        let prev = [[10.0, 10.0], [100.0, 100.0]];
        assert_eq!(charge(&prev, &[[11.0, 10.0], [101.0, 100.0]]), [0.0, 0.0]);
        // UAV 0, at the other end of the cut link, did not move: only UAV 1 is charged.
        let prev = [[100.0, 100.0], [129.0, 100.0]];
        assert_eq!(charge(&prev, &[[100.0, 100.0], [131.0, 100.0]]), [0.0, 1.0]);
    }

    /// Rule 1 without the neighbourhood test: one rebuild per moved UAV.
    fn pivotal_by_brute_force(cfg: &EnvConfig, prev: &[[f64; 2]], pos: &[[f64; 2]]) -> Vec<f64> {
        let k = CommGraph::of(cfg, pos).component_sizes().len();
        (0..pos.len())
            .map(|i| {
                let mut trial = pos.to_vec();
                trial[i] = prev[i];
                let fewer = CommGraph::of(cfg, &trial).component_sizes().len() < k;
                f64::from(u8::from(prev[i] != pos[i] && fewer))
            })
            .collect()
    }

    #[test]
    fn the_neighbourhood_test_skips_only_uavs_that_cannot_be_pivotal() {
        use rand::RngExt;
        let c = EnvConfig {
            n_uavs: 12,
            map_size: 90.0,
            ..EnvConfig::default()
        };
        let mut rng = crate::rng::stream(5, crate::rng::Stream::Actions);
        let mut s = PivotScratch::new(&c);
        let (mut cost, mut pivotal_steps) = (vec![0.0; c.n_uavs], 0);
        for _ in 0..3000 {
            let prev: Vec<[f64; 2]> = (0..c.n_uavs)
                .map(|_| [rng.random_range(0.0..90.0), rng.random_range(0.0..90.0)])
                .collect();
            let pos: Vec<[f64; 2]> = prev
                .iter()
                .map(|p| {
                    let moved = rng.random_range(0..4) > 0;
                    let d = if moved { 6.0 } else { 0.0 };
                    [
                        p[0] + rng.random_range(-d..=d),
                        p[1] + rng.random_range(-d..=d),
                    ]
                })
                .collect();
            let after = CommGraph::of(&c, &pos);
            charge_pivotal(&prev, &pos, &after, &mut s, &mut cost);
            let want = pivotal_by_brute_force(&c, &prev, &pos);
            if want.iter().any(|&x| x > 0.0) {
                pivotal_steps += 1;
                assert_eq!(cost, want, "{prev:?} -> {pos:?}");
            }
        }
        assert!(
            pivotal_steps > 100,
            "only {pivotal_steps} scenes had a pivotal mover"
        );
    }

    #[test]
    fn the_spanning_tree_of_a_chain_is_its_links() {
        let mut out = Vec::new();
        spanning_tree_lengths(
            &[[0.0, 0.0], [30.0, 0.0], [30.0, 40.0], [3.0, 4.0]],
            &mut out,
        );
        out.sort_by(f64::total_cmp);
        assert_eq!(out, [5.0, 27.0f64.hypot(4.0), 40.0]);
        out.clear();
        spanning_tree_lengths(&[[1.0, 1.0]], &mut out);
        assert!(out.is_empty());
    }
}
