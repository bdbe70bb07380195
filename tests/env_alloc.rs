//! Stepping the environment allocates nothing once its lists have grown to the episode's size:
//! a counting global allocator (counting only on the test's thread) sees zero allocations while
//! a `VecEnv` replays an episode it has stepped once (step, shield, coverage, rewards,
//! observations and adjacency), in every connectivity and reward mode, with the connectivity
//! cost's attribution on and off.

mod common;

use sbppo::env::{
    Connectivity, EnvConfig, GroupReward, IndividualReward, N_ACTIONS, TerminalLayout, VecEnv,
};

#[global_allocator]
static GLOBAL: common::alloc::Counting = common::alloc::Counting;

use common::alloc::counted;

/// Allocations while `env` steps one whole episode from placement stream `seed`.
fn episode_allocations(env: &mut VecEnv, seed: u64) -> usize {
    let mut buf = env.buffers();
    let agents = env.config().n_uavs * env.config().scenarios;
    let actions: Vec<Vec<usize>> = (0..env.config().episode_length)
        .map(|t| (0..agents).map(|k| (t * 7 + k * 5) % N_ACTIONS).collect())
        .collect();
    env.reset(Some(seed), &mut buf).unwrap();
    let (_, count) = counted(|| {
        for a in &actions {
            env.step(a, &mut buf).unwrap();
        }
    });
    assert!(buf.truncated);
    count
}

#[test]
fn replaying_an_episode_allocates_nothing() {
    let base = EnvConfig::default();
    let configs = [
        base.clone(),
        EnvConfig {
            connectivity: Connectivity::Shield { undo_penalty: 0.5 },
            individual_reward: IndividualReward::Exclusive,
            group_reward: GroupReward::ComponentAverage,
            ..base.clone()
        },
        EnvConfig {
            terminal_layout: TerminalLayout::CLUSTERED,
            connectivity: Connectivity::None,
            group_reward: GroupReward::ComponentAverage,
            uav_slots: Some(4),
            ..base
        },
    ];
    let mut charged = 0;
    for cfg in configs {
        for cost in [false, true] {
            let mut env = VecEnv::new(cfg.clone(), 3).unwrap();
            env.set_cost_tracking(cost);
            episode_allocations(&mut env, 3);
            assert_eq!(
                episode_allocations(&mut env, 3),
                0,
                "allocations while replaying an episode of {cfg:?} (cost tracking {cost})"
            );
            charged += env
                .scenarios()
                .iter()
                .map(|s| s.episode_metrics().charged)
                .sum::<usize>();
        }
    }
    // The attribution's rebuilds ran: some replayed step broke the swarm.
    assert!(charged > 0);
}
