//! The reward (paper §3.1.3, docs/scenario.md §1.4): reward_i = (individual_i + group_i) /
//! energy_i, plus the connectivity term of docs/scenario.md §1.5 after the division.

use super::GROUP_WEIGHT;
use super::comm_graph::CommGraph;
use super::config::{EnvConfig, GroupReward, IndividualReward};
use super::connectivity::link_term;
use super::coverage::Coverage;
use super::state::Swarm;

/// energy_i = 0.5 + 0.5 |v_i| / v_max: 1 at full speed, 0.5 hovering (§4.3).
fn energy(v: [f64; 2], v_max: f64) -> f64 {
    let [vx, vy] = v;
    0.5 + 0.5 * (vx * vx + vy * vy).sqrt() / v_max
}

/// n_i: the terminals UAV `i` covers (paper), or those only it covers (`exclusive`).
fn credited(mode: IndividualReward, coverage: &Coverage, i: usize) -> usize {
    match mode {
        IndividualReward::Paper => coverage.of_uav(i).len(),
        IndividualReward::Exclusive => coverage.exclusive(i),
    }
}

/// individual_i = n_i, or -1 if UAV `i` is credited with no terminal.
fn individual(n_i: usize) -> f64 {
    if n_i == 0 { -1.0 } else { n_i as f64 }
}

/// group_i = 0.1 (total - n_i) (the paper's formula), or 0.1 (total_c - n_i) / (|c| - 1) over
/// UAV `i`'s component c, 0 when alone (`component-average`).
fn group(mode: GroupReward, coverage: &Coverage, graph: &CommGraph, i: usize, n_i: f64) -> f64 {
    match mode {
        GroupReward::Formula => GROUP_WEIGHT * (coverage.covered() as f64 - n_i),
        GroupReward::ComponentAverage => {
            let c = graph.components()[i] as usize;
            let size = graph.component_sizes()[c];
            if size > 1 {
                GROUP_WEIGHT * (f64::from(coverage.component_total(c)) - n_i) / f64::from(size - 1)
            } else {
                0.0
            }
        }
    }
}

/// The terms of one UAV's reward of one step: `reward = (individual + group) / energy + link`
/// (docs/scenario.md §1.4, §1.5), with energy_i recorded beside it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RewardTerms {
    /// individual_i: n_i, or -1 when the UAV is credited with no terminal.
    pub individual: f64,
    /// group_i (the paper's formula or the component average).
    pub group: f64,
    /// The connectivity term: `-weight` outside the largest component (`penalty`),
    /// `-undo_penalty` for an undone move (`shield`), else 0.
    pub link: f64,
}

/// Writes every UAV's reward, its terms and energy_i for the swarm after its move (and the
/// shield).
pub(super) fn write_rewards(
    cfg: &EnvConfig,
    graph: &CommGraph,
    coverage: &mut Coverage,
    swarm: &Swarm,
    energies: &mut [f64],
    terms: &mut [RewardTerms],
    rewards: &mut [f64],
) {
    if cfg.group_reward == GroupReward::ComponentAverage {
        coverage.count_by_component(graph);
    }
    for (i, ((reward, e), terms)) in rewards.iter_mut().zip(energies).zip(terms).enumerate() {
        let n_i = credited(cfg.individual_reward, coverage, i);
        let group = group(cfg.group_reward, coverage, graph, i, n_i as f64);
        *e = energy(swarm.vel[i], cfg.v_max);
        let link = link_term(cfg.connectivity, graph, swarm, i);
        let individual = individual(n_i);
        *reward = (individual + group) / *e + link;
        *terms = RewardTerms {
            individual,
            group,
            link,
        };
    }
}
