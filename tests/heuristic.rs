//! The `heuristic` baseline (docs/scenario.md §5) against `hover` and `random` at paper size, its
//! determinism, and its action for a UAV that feels no force. Run in release:
//! `cargo test --release --test heuristic`.

use sbppo::env::{EnvConfig, EpisodeMetrics, Scenario, TerminalLayout};
use sbppo::policy::{Heuristic, HeuristicParams, Hover, Policy, Random, evaluate};
use sbppo::rng::{self, Stream};

const SEEDS: [u64; 2] = [7, 8];
const EPISODES: usize = 20;

fn run(cfg: &EnvConfig, seed: u64, policy: &mut dyn Policy) -> Vec<EpisodeMetrics> {
    evaluate(cfg, seed, EPISODES, policy, |_, _| {}, |_| {}).expect("evaluation")
}

fn compare(cfg: &EnvConfig, seed: u64) -> [EpisodeMetrics; 3] {
    [
        EpisodeMetrics::mean(&run(cfg, seed, &mut Heuristic::default())),
        EpisodeMetrics::mean(&run(cfg, seed, &mut Hover)),
        EpisodeMetrics::mean(&run(cfg, seed, &mut Random::new(seed))),
    ]
}

#[test]
fn heuristic_beats_hover_and_random_on_uniform_terminals() {
    let cfg = EnvConfig::default();
    for seed in SEEDS {
        let [h, o, r] = compare(&cfg, seed);
        eprintln!("uniform seed {seed}: heuristic {h:?}\n  hover {o:?}\n  random {r:?}");
        assert!(
            h.coverage >= 1.5 * o.coverage,
            "seed {seed}: {} vs hover {}",
            h.coverage,
            o.coverage
        );
        assert!(
            h.coverage > r.coverage,
            "seed {seed}: {} vs random {}",
            h.coverage,
            r.coverage
        );
        assert!(
            h.connectivity >= 0.95,
            "seed {seed}: connectivity {}",
            h.connectivity
        );
        // With the paper's reward hover is a strong optimum; the heuristic still beats it.
        assert!(
            h.reward > o.reward,
            "seed {seed}: reward {} vs hover {}",
            h.reward,
            o.reward
        );
    }
}

#[test]
fn heuristic_beats_hover_and_random_on_clustered_terminals() {
    let cfg = EnvConfig {
        terminal_layout: TerminalLayout::CLUSTERED,
        ..EnvConfig::default()
    };
    for seed in SEEDS {
        let [h, o, r] = compare(&cfg, seed);
        eprintln!("clustered seed {seed}: heuristic {h:?}\n  hover {o:?}\n  random {r:?}");
        assert!(
            h.coverage >= 1.5 * o.coverage,
            "seed {seed}: {} vs hover {}",
            h.coverage,
            o.coverage
        );
        assert!(
            h.coverage > 1.2 * r.coverage,
            "seed {seed}: {} vs random {}",
            h.coverage,
            r.coverage
        );
        assert!(
            h.connectivity >= 0.9,
            "seed {seed}: connectivity {}",
            h.connectivity
        );
    }
}

fn bits(m: &EpisodeMetrics) -> [u64; 5] {
    [
        m.reward.to_bits(),
        m.coverage.to_bits(),
        m.energy.to_bits(),
        m.connectivity.to_bits(),
        m.interventions as u64,
    ]
}

#[test]
fn heuristic_is_deterministic() {
    let cfg = EnvConfig {
        terminal_layout: TerminalLayout::CLUSTERED,
        ..EnvConfig::default()
    };
    let a = run(&cfg, 3, &mut Heuristic::default());
    // A fresh policy and a reused one (its scratch already sized) give the same bits.
    let mut reused = Heuristic::default();
    run(&EnvConfig::default(), 4, &mut reused);
    let b = run(&cfg, 3, &mut reused);
    let c = run(&cfg, 3, &mut Heuristic::new(HeuristicParams::default()));
    assert_eq!(
        a.iter().map(bits).collect::<Vec<_>>(),
        b.iter().map(bits).collect::<Vec<_>>()
    );
    assert_eq!(
        a.iter().map(bits).collect::<Vec<_>>(),
        c.iter().map(bits).collect::<Vec<_>>()
    );
}

/// One UAV on a map whose terminals are all far away: nothing attracts, repels or pulls it.
fn lone_uav(terminal: [f64; 2], pos: [f64; 2], vel: [f64; 2]) -> usize {
    let cfg = EnvConfig {
        n_uavs: 1,
        n_terminals: 1,
        ..EnvConfig::default()
    };
    let mut sc = Scenario::new(cfg.clone(), rng::stream(0, Stream::Scenario(0))).unwrap();
    sc.reset_to(&[terminal], &[pos], &[vel]).unwrap();
    let mut obs = vec![0.0f32; cfg.obs_dim()];
    sc.write_observations(&mut obs);
    let mut actions = [usize::MAX];
    Heuristic::default().act(&sc, &obs, &mut actions);
    actions[0]
}

#[test]
fn uav_without_forces_takes_action_0() {
    assert_eq!(lone_uav([190.0, 190.0], [20.0, 20.0], [0.0, 0.0]), 0);
    // A coasting UAV with no force does not thrust either (drag slows it).
    assert_eq!(lone_uav([190.0, 190.0], [20.0, 20.0], [1.5, -1.0]), 0);
    // A terminal just sensed, straight east: the UAV accelerates east (action 1 or 9).
    let a = lone_uav([118.0, 100.0], [100.0, 100.0], [0.0, 0.0]);
    assert!(a == 1 || a == 9, "action {a}");
}

#[test]
fn swarm_at_rest_with_balanced_forces_hovers() {
    // Two UAVs whose repulsion and spring cancel exactly cannot exist with the default weights
    // (they balance at no distance), so switch the repulsion off and put them at the spring's
    // rest length: no force, action 0 for both.
    let cfg = EnvConfig {
        n_uavs: 2,
        n_terminals: 1,
        ..EnvConfig::default()
    };
    let mut sc = Scenario::new(cfg.clone(), rng::stream(0, Stream::Scenario(0))).unwrap();
    sc.reset_to(
        &[[190.0, 190.0]],
        &[[20.0, 20.0], [44.0, 20.0]],
        &[[0.0; 2]; 2],
    )
    .unwrap();
    let mut obs = vec![0.0f32; 2 * cfg.obs_dim()];
    sc.write_observations(&mut obs);
    let params = HeuristicParams {
        repulse_gain: 0.0,
        ..HeuristicParams::default()
    };
    let mut actions = [usize::MAX; 2];
    Heuristic::new(params).act(&sc, &obs, &mut actions);
    assert_eq!(actions, [0, 0]);
    // Stretched beyond the rest length, the spring pulls them together: 0 moves east, 1 west.
    sc.reset_to(
        &[[190.0, 190.0]],
        &[[20.0, 20.0], [50.0, 20.0]],
        &[[0.0; 2]; 2],
    )
    .unwrap();
    sc.write_observations(&mut obs);
    Heuristic::new(params).act(&sc, &obs, &mut actions);
    assert!(matches!(actions[0], 1 | 9), "UAV 0: action {}", actions[0]);
    assert!(matches!(actions[1], 5 | 13), "UAV 1: action {}", actions[1]);
}
