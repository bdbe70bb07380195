//! Connectivity preservation (docs/scenario.md §1.5; the paper names the goal, §3.1, not the
//! mechanism): the shield undoes moves until the swarm is connected; the penalty and the shield's
//! undo penalty are the connectivity term of the reward.

use super::comm_graph::CommGraph;
use super::config::{Connectivity, EnvConfig};
use super::dynamics::move_uav;
use super::pivotal::{PivotScratch, charge_pivotal};
use super::state::Swarm;
use super::{N_ACTIONS, action_accel, dist2};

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
        Connectivity::Repair { change_penalty } if swarm.undone[i] => -change_penalty,
        _ => 0.0,
    }
}

/// Caller-kept scratch for [`repair`], so that a step allocates nothing.
#[derive(Debug, Clone)]
pub(super) struct RepairScratch {
    pivot: PivotScratch,
    /// Per UAV, 1 for a pivotal mover of the proposed move (docs/scenario.md §1.7).
    blame: Vec<f64>,
    /// The UAVs in the order the filter tries them.
    order: Vec<usize>,
    /// Per UAV, whether its action was replaced this step.
    replaced: Vec<bool>,
}

impl RepairScratch {
    pub fn new(cfg: &EnvConfig) -> Self {
        RepairScratch {
            pivot: PivotScratch::new(cfg),
            blame: vec![0.0; cfg.n_uavs],
            order: Vec::with_capacity(cfg.n_uavs),
            replaced: vec![false; cfg.n_uavs],
        }
    }
}

/// The other 16 actions of `action`, nearest acceleration first (Euclidean; ties to the lowest
/// index).
fn alternatives(cfg: &EnvConfig, action: usize) -> [usize; N_ACTIONS - 1] {
    let accel = |a: usize| action_accel(cfg, a);
    let want = accel(action);
    let mut out = [0; N_ACTIONS - 1];
    for (slot, a) in out.iter_mut().zip((0..N_ACTIONS).filter(|&a| a != action)) {
        *slot = a;
    }
    out.sort_by(|&a, &b| {
        dist2(accel(a), want)
            .total_cmp(&dist2(accel(b), want))
            .then(a.cmp(&b))
    });
    out
}

/// The minimal-intervention filter (`connectivity = repair`, docs/scenario.md §1.5), after the
/// proposed `actions` were integrated into `swarm` and `graph` rebuilt from them. While the
/// graph is split it tries the UAVs in a fixed order: the pivotal movers of the proposed move
/// (whose move alone broke a link the swarm needed, or the moved ends of the cut links when no
/// single move did, [`charge_pivotal`]) by id, then the other UAVs that moved, outside the
/// largest component first, each by id. For each it tries its
/// other actions from the nearest acceleration out, moving it again from its state before the
/// step (so its velocity is kept, not zeroed), and keeps the first that leaves fewer
/// components; a UAV with none keeps its move. The UAVs that did not move come last. If the
/// swarm is still split after every UAV was tried, the shield's undo finishes the job
/// ([`shield`], over every UAV, a replaced one too), so the result is connected whenever the
/// swarm was before the step. Every changed UAV is marked in `swarm.undone` and its action
/// in `actions` is the one it executed (an undone UAV keeps the last one it was given). Returns how many
/// UAVs were changed.
pub(super) fn repair(
    cfg: &EnvConfig,
    graph: &mut CommGraph,
    swarm: &mut Swarm,
    actions: &mut [usize],
    scratch: &mut RepairScratch,
) -> usize {
    if graph.is_connected() {
        return 0;
    }
    let RepairScratch {
        pivot,
        blame,
        order,
        replaced,
    } = scratch;
    replaced.fill(false);
    charge_pivotal(&swarm.prev_pos, &swarm.pos, graph, pivot, blame);
    let n = swarm.pos.len();
    let moved = |i: usize| swarm.prev_pos[i] != swarm.pos[i];
    order.clear();
    order.extend((0..n).filter(|&i| blame[i] > 0.0));
    order.extend((0..n).filter(|&i| blame[i] == 0.0 && moved(i) && !graph.in_largest(i)));
    order.extend((0..n).filter(|&i| blame[i] == 0.0 && moved(i) && graph.in_largest(i)));
    order.extend((0..n).filter(|&i| !moved(i)));
    let mut parts = graph.component_sizes().len();
    for &i in order.iter() {
        if parts == 1 {
            break;
        }
        let (pos, vel) = (swarm.pos[i], swarm.vel[i]);
        let mut fixed = false;
        for a in alternatives(cfg, actions[i]) {
            let (p, v) = move_uav(cfg, a, swarm.prev_pos[i], swarm.prev_vel[i]);
            swarm.pos[i] = p;
            graph.rebuild(&swarm.pos);
            let now = graph.component_sizes().len();
            if now < parts {
                (swarm.vel[i], actions[i], replaced[i]) = (v, a, true);
                parts = now;
                fixed = true;
                break;
            }
        }
        if !fixed {
            swarm.pos[i] = pos;
            swarm.vel[i] = vel;
            graph.rebuild(&swarm.pos);
        }
    }
    if parts > 1 {
        // The last resort: the shield's undo (of any UAV, a replaced one too), which reconnects
        // a swarm that was connected before the step.
        shield(graph, swarm);
    }
    for (u, &r) in swarm.undone.iter_mut().zip(replaced.iter()) {
        *u |= r;
    }
    swarm.undone.iter().filter(|&&u| u).count()
}
