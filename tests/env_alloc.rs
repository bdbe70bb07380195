//! Stepping the environment allocates nothing once its lists have grown to the episode's size:
//! a counting global allocator (counting only on the test's thread) sees zero allocations while
//! a `VecEnv` replays an episode it has stepped once (step, shield, coverage, rewards,
//! observations and adjacency), in every connectivity and reward mode.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use sbppo::env::{
    Connectivity, EnvConfig, GroupReward, IndividualReward, N_ACTIONS, TerminalLayout, VecEnv,
};

struct Counting;

thread_local! {
    static ON: Cell<bool> = const { Cell::new(false) };
    static COUNT: Cell<usize> = const { Cell::new(0) };
}

fn note() {
    let _ = ON.try_with(|on| {
        if on.get() {
            let _ = COUNT.try_with(|c| c.set(c.get() + 1));
        }
    });
}

// SAFETY: forwards every call to the system allocator unchanged.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn counted<R>(f: impl FnOnce() -> R) -> (R, usize) {
    COUNT.with(|c| c.set(0));
    ON.with(|o| o.set(true));
    let r = f();
    ON.with(|o| o.set(false));
    (r, COUNT.with(Cell::get))
}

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
    for cfg in configs {
        let mut env = VecEnv::new(cfg.clone(), 3).unwrap();
        episode_allocations(&mut env, 3);
        assert_eq!(
            episode_allocations(&mut env, 3),
            0,
            "allocations while replaying an episode of {cfg:?}"
        );
    }
}
