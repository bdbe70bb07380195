//! Connectivity preservation (docs/scenario.md §1.5; the paper names the goal, §3.1, not the
//! mechanism): the shield undoes moves until the swarm is connected; the penalty and the shield's
//! undo penalty are the connectivity term of the reward.

use super::comm_graph::CommGraph;
use super::config::Connectivity;
use super::state::Swarm;

/// Undoes moves (position back, velocity 0) until `graph` is connected (docs/scenario.md §1.5).
/// Each undo takes, among the UAVs not yet undone, the lowest id outside the largest component
/// of the graph *as it is now*, or the lowest id left if there is none; the graph is rebuilt
/// after every undo. An undo can therefore make another component the largest, and the next
/// undo then comes from outside that one: the order is not fixed from the moved swarm.
/// Returns how many moves were undone (the shield interventions).
pub(super) fn shield(graph: &mut CommGraph, swarm: &mut Swarm) -> usize {
    let n = swarm.pos.len();
    let mut count = 0;
    while !graph.is_connected() {
        let pick = (0..n)
            .find(|&i| !swarm.undone[i] && !graph.in_largest(i))
            .or_else(|| (0..n).find(|&i| !swarm.undone[i]));
        // With every move undone the swarm is back where it was, connected unless the
        // episode started disconnected (a replayed state); then there is nothing left to do.
        let Some(i) = pick else { break };
        swarm.undo(i);
        count += 1;
        graph.rebuild(&swarm.pos);
    }
    count
}

/// The connectivity term added to UAV `i`'s reward: `-weight` outside the largest component
/// under `penalty`, `-undo_penalty` for an undone move under `shield`, else 0.
pub(super) fn link_term(mode: Connectivity, graph: &CommGraph, swarm: &Swarm, i: usize) -> f64 {
    match mode {
        Connectivity::Penalty { weight } if !graph.in_largest(i) => -weight,
        Connectivity::Shield { undo_penalty } if swarm.undone[i] => -undo_penalty,
        _ => 0.0,
    }
}
