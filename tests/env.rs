//! The scenario against docs/scenario.md §1: placement, dynamics, reward, connectivity modes,
//! observations, adjacency, determinism and input validation.

use sbppo::Error;
use sbppo::env::{
    ACTIONS, Connectivity, EnvConfig, GroupReward, IndividualReward, N_ACTIONS, Scenario,
    TerminalLayout, VecEnv,
};
use sbppo::policy::{Policy, Random, evaluate};
use sbppo::rng::{Stream, stream};

fn scenario(cfg: EnvConfig, seed: u64) -> Scenario {
    let mut s = Scenario::new(cfg, stream(seed, Stream::Scenario(0))).unwrap();
    s.reset().unwrap();
    s
}

/// Connectedness by an independent all-pairs flood fill.
fn connected(pos: &[[f64; 2]], range: f64) -> bool {
    let n = pos.len();
    let mut seen = vec![false; n];
    let mut stack = vec![0];
    seen[0] = true;
    while let Some(i) = stack.pop() {
        for j in 0..n {
            let d2 = (pos[i][0] - pos[j][0]).powi(2) + (pos[i][1] - pos[j][1]).powi(2);
            if !seen[j] && d2 <= range * range {
                seen[j] = true;
                stack.push(j);
            }
        }
    }
    seen.iter().all(|&s| s)
}

#[test]
fn start_is_connected_at_rest_on_map_and_separated_for_hundreds_of_seeds() {
    for layout in [TerminalLayout::Uniform, TerminalLayout::CLUSTERED] {
        let cfg = EnvConfig {
            terminal_layout: layout,
            ..EnvConfig::default()
        };
        for seed in 0..300 {
            let s = scenario(cfg.clone(), seed);
            let p = s.positions();
            assert!(
                connected(p, cfg.comm_range),
                "seed {seed} starts disconnected"
            );
            assert!(s.graph().is_connected());
            assert!(s.velocities().iter().all(|v| *v == [0.0, 0.0]));
            let on_map = |q: &[f64; 2]| q.iter().all(|&c| (0.0..=cfg.map_size).contains(&c));
            assert!(p.iter().all(on_map) && s.terminals().iter().all(on_map));
            for i in 0..p.len() {
                for j in 0..i {
                    let d2 = (p[i][0] - p[j][0]).powi(2) + (p[i][1] - p[j][1]).powi(2);
                    assert!(d2 >= 1.0, "seed {seed}: UAVs {i},{j} closer than 1");
                }
            }
        }
    }
}

#[test]
fn clustered_terminals_concentrate_around_three_centres() {
    let cfg = EnvConfig {
        terminal_layout: TerminalLayout::CLUSTERED,
        ..EnvConfig::default()
    };
    let s = scenario(cfg, 3);
    // Terminals k and k+3 share a centre: their distance is that of two N(0, 20^2) points,
    // far below what uniform terminals on a 200 map give (mean about 104).
    let t = s.terminals();
    let mean: f64 = (0..t.len() - 3)
        .map(|k| ((t[k][0] - t[k + 3][0]).powi(2) + (t[k][1] - t[k + 3][1]).powi(2)).sqrt())
        .sum::<f64>()
        / (t.len() - 3) as f64;
    assert!(
        mean < 50.0,
        "same-cluster terminals are {mean} apart on average"
    );
}

/// Cluster centres stay in [0.15, 0.85] of the map (docs/scenario.md §1.1, as the public
/// Soft-DRGN code): few terminals are clipped onto the map edge. With centres anywhere on the
/// map 16.5% of the terminals were, on average over maps (up to 45% on one map); with a centre
/// at least 1.5 sigma from each edge the expected share is about 2% (measured here: 2.0%, worst
/// map 7.5%). Over 200 maps the mean must stay below 3% and no map may exceed 15%.
#[test]
fn clustered_centres_stay_off_the_map_edges() {
    let cfg = EnvConfig {
        terminal_layout: TerminalLayout::CLUSTERED,
        ..EnvConfig::default()
    };
    let map = cfg.map_size;
    let mut s = scenario(cfg.clone(), 0);
    let (mut sum, mut worst) = (0.0, 0.0f64);
    let maps = 200;
    for _ in 0..maps {
        s.reset().unwrap();
        let t = s.terminals();
        let edge = t
            .iter()
            .filter(|p| p.iter().any(|&c| c == 0.0 || c == map))
            .count() as f64
            / t.len() as f64;
        sum += edge;
        worst = worst.max(edge);
    }
    let mean = sum / maps as f64;
    eprintln!("terminals on the edge: mean {mean}, worst map {worst}");
    assert!(mean < 0.03 && worst < 0.15, "mean {mean}, worst {worst}");
}

#[test]
fn positions_stay_on_map_and_speeds_within_v_max() {
    let cfg = EnvConfig {
        connectivity: Connectivity::None,
        ..EnvConfig::default()
    };
    let mut s = scenario(cfg.clone(), 11);
    let mut rewards = vec![0.0; cfg.n_uavs];
    // Every UAV pushes hard toward the south-west corner, then the north-east one: walls hit.
    for phase in [14, 10] {
        s.reset().unwrap();
        for _ in 0..cfg.episode_length {
            s.step(&vec![phase; cfg.n_uavs], &mut rewards).unwrap();
            for (p, v) in s.positions().iter().zip(s.velocities()) {
                assert!(p.iter().all(|&c| (0.0..=cfg.map_size).contains(&c)));
                assert!((v[0] * v[0] + v[1] * v[1]).sqrt() <= cfg.v_max * (1.0 + 1e-12));
            }
        }
        // After 100 steps at full thrust every UAV sits in the corner, at rest against the walls.
        let corner = if phase == 14 { 0.0 } else { cfg.map_size };
        for (p, v) in s.positions().iter().zip(s.velocities()) {
            assert_eq!(*p, [corner, corner]);
            assert_eq!(*v, [0.0, 0.0]);
        }
    }
}

#[test]
fn one_step_follows_the_dynamics_of_spec_1_1b() {
    let cfg = EnvConfig {
        connectivity: Connectivity::None,
        n_uavs: 2,
        ..EnvConfig::default()
    };
    let mut s = Scenario::new(cfg.clone(), stream(0, Stream::Scenario(0))).unwrap();
    let terms = vec![[150.0, 150.0]; cfg.n_terminals];
    // UAV 0 moving east at full speed accelerates north-east (high) and is clipped to v_max;
    // UAV 1 hovers next to a wall, drifting into it.
    s.reset_to(
        &terms,
        &[[50.0, 50.0], [0.5, 60.0]],
        &[[2.0, 0.0], [-1.0, 0.5]],
    )
    .unwrap();
    let mut r = vec![0.0; 2];
    s.step(&[10, 0], &mut r).unwrap();
    let d = std::f64::consts::FRAC_1_SQRT_2;
    let (mut vx, mut vy) = (0.8 * 2.0 + 1.0 * d, 1.0 * d);
    assert!((vx * vx + vy * vy).sqrt() > 2.0);
    let speed = (vx * vx + vy * vy).sqrt();
    vx *= 2.0 / speed;
    vy *= 2.0 / speed;
    assert_eq!(s.velocities()[0], [vx, vy]);
    assert_eq!(s.positions()[0], [50.0 + vx, 50.0 + vy]);
    // UAV 1: v' = (-0.8, 0.4); x = 0.5 - 0.8 < 0 is clamped and the x velocity zeroed.
    assert_eq!(s.positions()[1], [0.0, 60.0 + 0.8 * 0.5]);
    assert_eq!(s.velocities()[1], [0.0, 0.8 * 0.5]);
}

#[test]
fn action_table_is_exact() {
    assert_eq!(ACTIONS.len(), N_ACTIONS);
    let d = std::f64::consts::FRAC_1_SQRT_2;
    let dirs = [
        [1.0, 0.0],
        [d, d],
        [0.0, 1.0],
        [-d, d],
        [-1.0, 0.0],
        [-d, -d],
        [0.0, -1.0],
        [d, -d],
    ];
    assert_eq!(ACTIONS[0].1, [0.0, 0.0]);
    for k in 0..8 {
        assert_eq!(ACTIONS[1 + k].1, dirs[k]);
        assert_eq!(ACTIONS[9 + k].1, dirs[k]);
    }
}

/// A two- or three-UAV scenario at a chosen state, stepped once with `actions`.
fn hand_built(
    cfg: EnvConfig,
    terminals: &[[f64; 2]],
    uavs: &[[f64; 2]],
    vel: &[[f64; 2]],
    actions: &[usize],
) -> (Scenario, Vec<f64>) {
    let cfg = EnvConfig {
        n_uavs: uavs.len(),
        n_terminals: terminals.len(),
        ..cfg
    };
    let mut s = Scenario::new(cfg, stream(0, Stream::Scenario(0))).unwrap();
    s.reset_to(terminals, uavs, vel).unwrap();
    let mut r = vec![0.0; uavs.len()];
    s.step(actions, &mut r).unwrap();
    (s, r)
}

#[test]
fn reward_no_uav_covering_is_minus_one_over_energy() {
    let cfg = EnvConfig {
        connectivity: Connectivity::None,
        ..EnvConfig::default()
    };
    let (s, r) = hand_built(
        cfg,
        &[[190.0, 190.0]],
        &[[10.0, 10.0], [30.0, 10.0]],
        &[[0.0; 2]; 2],
        &[0, 0],
    );
    // Hovering: energy 0.5; individual -1; group 0.1 * (0 - 0) = 0.
    assert_eq!(r, vec![-2.0, -2.0]);
    assert_eq!(s.energy(), &[0.5, 0.5]);
    assert_eq!(s.episode_metrics().coverage, 0.0);
}

#[test]
fn reward_overlapping_discs_count_shared_terminals_for_both() {
    // Terminals: 3 under UAV 0 only, 2 under both (overlap), 1 under UAV 1 only, 1 uncovered.
    let t = [
        [10.0, 10.0],
        [5.0, 10.0],
        [10.0, 5.0],
        [18.0, 10.0],
        [20.0, 12.0],
        [33.0, 10.0],
        [100.0, 100.0],
    ];
    let u = [[10.0, 10.0], [28.0, 10.0]];
    let base = EnvConfig {
        connectivity: Connectivity::None,
        ..EnvConfig::default()
    };
    let (s, r) = hand_built(base.clone(), &t, &u, &[[0.0; 2]; 2], &[0, 0]);
    // Paper: n_0 = 5, n_1 = 3, total 6; reward = (n_i + 0.1 (6 - n_i)) / 0.5.
    assert_eq!(r, vec![(5.0 + 0.1 * 1.0) / 0.5, (3.0 + 0.1 * 3.0) / 0.5]);
    assert_eq!(s.coverage().counts(), &[1, 1, 1, 2, 2, 1, 0]);
    // Exclusive + component-average: n_0 = 3, n_1 = 1; one component of 2, total_c = 6.
    let soft = EnvConfig {
        individual_reward: IndividualReward::Exclusive,
        group_reward: GroupReward::ComponentAverage,
        ..base
    };
    let (_, r) = hand_built(soft, &t, &u, &[[0.0; 2]; 2], &[0, 0]);
    assert_eq!(
        r,
        vec![
            (3.0 + 0.1 * (6.0 - 3.0) / 1.0) / 0.5,
            (1.0 + 0.1 * (6.0 - 1.0) / 1.0) / 0.5
        ]
    );
}

#[test]
fn reward_full_speed_divides_by_one_and_hover_by_half() {
    let t = [[50.0, 50.0], [150.0, 150.0]];
    let cfg = EnvConfig {
        connectivity: Connectivity::None,
        ..EnvConfig::default()
    };
    // UAV 0 at full speed east (0.8*2 + 1 = 2.6, clipped to 2), UAV 1 hovering on a terminal.
    let (s, r) = hand_built(
        cfg,
        &t,
        &[[10.0, 150.0], [150.0, 150.0]],
        &[[2.0, 0.0], [0.0, 0.0]],
        &[9, 0],
    );
    assert_eq!(s.energy(), &[1.0, 0.5]);
    assert_eq!(r, vec![(-1.0 + 0.1 * 1.0) / 1.0, (1.0 + 0.0) / 0.5]);
}

#[test]
fn penalty_hits_agents_outside_the_largest_component_with_ties_to_the_lowest_id() {
    let t = [[100.0, 100.0]];
    let cfg = EnvConfig {
        connectivity: Connectivity::Penalty { weight: 5.0 },
        ..EnvConfig::default()
    };
    // Components {0,1} and {2,3}: a tie, so {0,1} (holding id 0) is the largest.
    let u = [[10.0, 10.0], [30.0, 10.0], [150.0, 10.0], [170.0, 10.0]];
    let (s, r) = hand_built(cfg.clone(), &t, &u, &[[0.0; 2]; 4], &[0; 4]);
    assert!(!s.graph().is_connected());
    assert_eq!(r, vec![-2.0, -2.0, -7.0, -7.0]);
    // {0} alone and {1,2,3}: the three are the largest.
    let u = [[10.0, 10.0], [130.0, 10.0], [150.0, 10.0], [170.0, 10.0]];
    let (_, r) = hand_built(cfg, &t, &u, &[[0.0; 2]; 4], &[0; 4]);
    assert_eq!(r, vec![-7.0, -2.0, -2.0, -2.0]);
}

#[test]
fn component_average_group_term_is_zero_when_alone() {
    let t = [[10.0, 10.0], [150.0, 10.0], [170.0, 10.0]];
    let cfg = EnvConfig {
        connectivity: Connectivity::None,
        group_reward: GroupReward::ComponentAverage,
        ..EnvConfig::default()
    };
    let u = [[10.0, 10.0], [150.0, 10.0], [170.0, 10.0]];
    let (_, r) = hand_built(cfg, &t, &u, &[[0.0; 2]; 3], &[0; 3]);
    // UAV 0 alone: 1/0.5. UAVs 1 and 2 share a component covering 2 distinct terminals.
    assert_eq!(
        r,
        vec![
            2.0,
            (1.0 + 0.1 * (2.0 - 1.0) / 1.0) / 0.5,
            (1.0 + 0.1 * (2.0 - 1.0) / 1.0) / 0.5
        ]
    );
}

#[test]
fn shield_undoes_the_breaking_move_and_charges_its_penalty() {
    let t = [[100.0, 100.0]];
    let cfg = EnvConfig {
        connectivity: Connectivity::Shield { undo_penalty: 1.0 },
        ..EnvConfig::default()
    };
    // UAV 1 sits at distance 29.5 and flies away east at full speed: the link would break.
    let (s, r) = hand_built(
        cfg,
        &t,
        &[[10.0, 10.0], [39.5, 10.0]],
        &[[0.0; 2], [2.0, 0.0]],
        &[0, 9],
    );
    assert!(s.graph().is_connected());
    assert_eq!(s.positions()[1], [39.5, 10.0]);
    assert_eq!(s.velocities()[1], [0.0, 0.0]);
    assert_eq!(r, vec![-2.0, -2.0 - 1.0]);
    assert_eq!(s.episode_metrics().interventions, 1);
}

/// The shield's undo order (docs/scenario.md §1.5): the largest component is recomputed after
/// every undo, so a UAV of the current largest component is undone only when no other is left.
/// The scene tells this reading from the other ("the UAVs outside the largest component of the
/// moved swarm first, then by id", an order fixed once): after the move the components are
/// {0, 1, 2} (flown west), {3} (flown north) and {4, 5, 6} (at rest); the first two tie at
/// three and {0, 1, 2} holds the lowest id, so it is the largest. Undoing 3 first (both readings)
/// links it back to 4 and makes {3, 4, 5, 6} the largest; the shield then undoes 0, 1 and 2,
/// which reconnects the swarm: 4 undos. The fixed order would undo 3, 4, 5, 6 before 0, 1, 2: 7.
#[test]
fn shield_recomputes_the_largest_component_after_every_undo() {
    let cfg = EnvConfig {
        connectivity: Connectivity::SHIELD,
        ..EnvConfig::default()
    };
    let y = 100.0;
    let start = [
        [51.0, y],
        [61.0, y],
        [71.0, y],
        [100.0, y],
        [129.99, y],
        [139.99, y],
        [149.99, y],
    ];
    let west = [-2.0, 0.0];
    let vel = [west, west, west, [0.0, 2.0], [0.0; 2], [0.0; 2], [0.0; 2]];
    let (s, _) = hand_built(cfg.clone(), &[[0.0, 0.0]], &start, &vel, &[0; 7]);
    assert!(s.graph().is_connected());
    assert_eq!(s.undone(), [true, true, true, true, false, false, false]);
    assert_eq!(s.episode_metrics().interventions, 4);
    assert_eq!(s.positions(), start);
    // Without the shield the same move leaves {0, 1, 2} as the largest component: the
    // penalty (-5 outside it) falls on 3..6 only, and nothing is undone.
    let with = |connectivity| EnvConfig {
        connectivity,
        ..cfg.clone()
    };
    let (s, penalised) = hand_built(
        with(Connectivity::PENALTY),
        &[[0.0, 0.0]],
        &start,
        &vel,
        &[0; 7],
    );
    let (_, free) = hand_built(
        with(Connectivity::None),
        &[[0.0, 0.0]],
        &start,
        &vel,
        &[0; 7],
    );
    assert!(!s.graph().is_connected());
    assert_eq!(s.undone(), [false; 7]);
    let want = [0.0, 0.0, 0.0, -5.0, -5.0, -5.0, -5.0];
    for ((p, f), w) in penalised.iter().zip(&free).zip(want) {
        assert!((p - f - w).abs() < 1e-12, "{penalised:?} vs {free:?}");
    }
}

#[test]
fn shield_keeps_every_step_connected_under_random_actions() {
    let cfg = EnvConfig {
        connectivity: Connectivity::Shield { undo_penalty: 0.0 },
        ..EnvConfig::default()
    };
    let mut interventions = 0;
    for seed in 0..20 {
        let mut random = Random::new(seed);
        let m = evaluate(
            &cfg,
            seed,
            2,
            &mut random,
            |_, _| {},
            |v| {
                assert!(v.info.connected, "seed {seed}: disconnected at a step");
                assert!(connected(v.scenario.positions(), 30.0));
            },
        )
        .unwrap();
        assert!(m.iter().all(|m| m.connectivity == 1.0));
        interventions += m.iter().map(|m| m.interventions).sum::<usize>();
    }
    assert!(
        interventions > 0,
        "random moves never broke a link: the test shows nothing"
    );
}

#[test]
fn observations_have_95_entries_in_range_with_the_documented_layout() {
    let cfg = EnvConfig::default();
    assert_eq!(cfg.obs_dim(), 95);
    assert_eq!(cfg.global_state_dim(), 95 * 11);
    let mut s = scenario(cfg.clone(), 5);
    let mut obs = vec![0.0f32; 10 * 95];
    let mut rewards = vec![0.0; 10];
    let mut random = Random::new(5);
    let mut actions = vec![0; 10];
    for _ in 0..100 {
        s.write_observations(&mut obs);
        assert!(obs.iter().all(|v| (-1.0..=1.0).contains(v)));
        for i in 0..10 {
            let o = &obs[i * 95..(i + 1) * 95];
            // One-hot id.
            for (j, &v) in o[..10].iter().enumerate() {
                assert_eq!(v, if i == j { 1.0 } else { 0.0 });
            }
            // Binary position, LSB first, x then y.
            let p = s.positions()[i];
            for axis in 0..2 {
                let q = ((p[axis] / 200.0) * 1023.0).floor() as u32;
                let bits: u32 = (0..10).map(|k| (o[10 + axis * 10 + k] as u32) << k).sum();
                assert_eq!(bits, q);
            }
            assert_eq!(o[30], (s.velocities()[i][0] / 2.0) as f32);
            // Terminal slots: nearest first among those within 19, zero-padded.
            let mut want: Vec<(f64, usize)> = s
                .terminals()
                .iter()
                .enumerate()
                .map(|(k, t)| ((t[0] - p[0]).powi(2) + (t[1] - p[1]).powi(2), k))
                .filter(|&(d2, _)| d2 <= 19.0 * 19.0)
                .collect();
            want.sort_by(|a, b| a.partial_cmp(b).unwrap());
            for slot in 0..12 {
                let e = &o[32 + 3 * slot..35 + 3 * slot];
                match want.get(slot) {
                    Some(&(_, k)) => {
                        let t = s.terminals()[k];
                        assert_eq!(
                            e,
                            &[
                                1.0,
                                ((t[0] - p[0]) / 19.0) as f32,
                                ((t[1] - p[1]) / 19.0) as f32
                            ]
                        );
                    }
                    None => assert_eq!(e, &[0.0, 0.0, 0.0]),
                }
            }
            // UAV slots: the linked UAVs, nearest first.
            let mut nb: Vec<(f64, usize)> = (0..10)
                .filter(|&j| j != i)
                .map(|j| {
                    let q = s.positions()[j];
                    ((q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2), j)
                })
                .filter(|&(d2, _)| d2 <= 900.0)
                .collect();
            nb.sort_by(|a, b| a.partial_cmp(b).unwrap());
            for slot in 0..9 {
                let e = &o[68 + 3 * slot..71 + 3 * slot];
                assert_eq!(e[0], if slot < nb.len() { 1.0 } else { 0.0 });
            }
        }
        random.act(&s, &obs, &mut actions);
        s.step(&actions, &mut rewards).unwrap();
    }
}

#[test]
fn adjacency_is_symmetric_with_unit_diagonal_and_normalises_as_the_formula_says() {
    let cfg = EnvConfig {
        connectivity: Connectivity::None,
        ..EnvConfig::default()
    };
    let mut s = scenario(cfg, 9);
    let mut random = Random::new(9);
    let (mut actions, mut rewards) = (vec![0; 10], vec![0.0; 10]);
    let mut obs = vec![0.0f32; 950];
    let (mut a, mut norm) = (vec![0.0f32; 100], vec![0.0f64; 100]);
    for _ in 0..50 {
        s.graph().write_adjacency(&mut a);
        s.graph().write_normalized_adjacency(&mut norm);
        let p = s.positions();
        for i in 0..10 {
            assert_eq!(a[i * 10 + i], 1.0);
            let deg = |i: usize| (0..10).map(|j| f64::from(a[i * 10 + j])).sum::<f64>();
            for j in 0..10 {
                assert_eq!(a[i * 10 + j], a[j * 10 + i]);
                let d2 = (p[i][0] - p[j][0]).powi(2) + (p[i][1] - p[j][1]).powi(2);
                assert_eq!(a[i * 10 + j] == 1.0, d2 <= 900.0);
                let want = f64::from(a[i * 10 + j]) / (deg(i) * deg(j)).sqrt();
                assert!((norm[i * 10 + j] - want).abs() <= 1e-15);
            }
        }
        s.write_observations(&mut obs);
        random.act(&s, &obs, &mut actions);
        s.step(&actions, &mut rewards).unwrap();
    }
}

#[test]
fn same_seed_gives_the_same_bits_and_different_seeds_differ() {
    let cfg = EnvConfig::default();
    let run = |seed: u64| {
        let mut env = VecEnv::new(cfg.clone(), seed).unwrap();
        let mut buf = env.buffers();
        env.reset(None, &mut buf).unwrap();
        let mut random = Random::new(seed);
        let mut bits: Vec<u64> = Vec::new();
        let mut actions = vec![0; 50];
        while !buf.truncated {
            for (k, s) in env.scenarios().iter().enumerate() {
                random.act(
                    s,
                    &buf.obs[k * 950..(k + 1) * 950],
                    &mut actions[k * 10..(k + 1) * 10],
                );
            }
            env.step(&actions, &mut buf).unwrap();
            bits.extend(buf.rewards.iter().map(|r| r.to_bits()));
            bits.extend(buf.obs.iter().map(|o| u64::from(o.to_bits())));
        }
        bits
    };
    let a = run(42);
    assert_eq!(a.len(), 100 * (50 + 50 * 95));
    assert_eq!(a, run(42));
    assert_ne!(a, run(43));
}

#[test]
fn vec_env_truncates_at_the_time_limit_and_refuses_to_step_past_it() {
    let mut env = VecEnv::new(EnvConfig::default(), 1).unwrap();
    let mut buf = env.buffers();
    env.reset(Some(1), &mut buf).unwrap();
    for t in 1..=100 {
        env.step(&[0; 50], &mut buf).unwrap();
        assert_eq!(buf.truncated, t == 100);
    }
    assert!(matches!(
        env.step(&[0; 50], &mut buf),
        Err(Error::Episode(_))
    ));
    assert!(matches!(
        env.step(&[0; 49], &mut buf),
        Err(Error::Episode(_))
    ));
    env.reset(None, &mut buf).unwrap();
    let e = env.step(&[17; 50], &mut buf).unwrap_err();
    assert_eq!(e.to_string(), "episode: action 17 of UAV 0 is not in 0..17");
}

#[test]
fn scenarios_of_one_vec_env_differ() {
    let env = {
        let mut e = VecEnv::new(EnvConfig::default(), 3).unwrap();
        let mut b = e.buffers();
        e.reset(None, &mut b).unwrap();
        e
    };
    let s = env.scenarios();
    assert_ne!(s[0].terminals(), s[1].terminals());
}

#[test]
fn grid_queries_match_all_pairs_on_a_large_swarm() {
    // 1,000 UAVs on a map scaled to keep the paper's density.
    let cfg = EnvConfig {
        n_uavs: 1000,
        n_terminals: 12_000,
        map_size: 200.0 * 10.0,
        connectivity: Connectivity::None,
        uav_slots: Some(9),
        ..EnvConfig::default()
    };
    let mut s = scenario(cfg.clone(), 2);
    let mut r = vec![0.0; 1000];
    let actions: Vec<usize> = (0..1000).map(|i| i % 17).collect();
    for _ in 0..3 {
        s.step(&actions, &mut r).unwrap();
    }
    let (p, t) = (s.positions(), s.terminals());
    let mut counts = vec![0u32; t.len()];
    for q in p {
        for (k, x) in t.iter().enumerate() {
            if (x[0] - q[0]).powi(2) + (x[1] - q[1]).powi(2) <= 225.0 {
                counts[k] += 1;
            }
        }
    }
    assert_eq!(s.coverage().counts(), &counts[..]);
    for i in (0..1000).step_by(37) {
        let mut want: Vec<u32> = (0..1000u32)
            .filter(|&j| {
                let q = p[j as usize];
                j as usize != i && (q[0] - p[i][0]).powi(2) + (q[1] - p[i][1]).powi(2) <= 900.0
            })
            .collect();
        let mut got = s.graph().neighbors(i).to_vec();
        got.sort();
        want.sort();
        assert_eq!(got, want);
    }
}

#[test]
fn neighbour_lists_are_the_adjacency_and_replace_it_above_the_dense_limit() {
    // Paper size: the lists of VecStep are the off-diagonal ones of the dense matrices. Above
    // DENSE_MAX_UAVS the dense buffer is empty (not written) and the lists are the graph's.
    for (cfg, dense) in [
        (EnvConfig::default(), true),
        (EnvConfig::scaled(100), false),
    ] {
        let n = cfg.n_uavs;
        let mut env = VecEnv::new(cfg.clone(), 8).unwrap();
        let mut buf = env.buffers();
        assert_eq!(buf.adj.is_empty(), !dense);
        env.reset(None, &mut buf).unwrap();
        let actions: Vec<usize> = (0..n * cfg.scenarios).map(|i| (i * 5) % 17).collect();
        for _ in 0..3 {
            env.step(&actions, &mut buf).unwrap();
            assert_eq!(buf.nbrs.rows(), n * cfg.scenarios);
            for r in 0..n * cfg.scenarios {
                let (k, i) = (r / n, r % n);
                let row =
                    &buf.nbrs.nbrs[buf.nbrs.start[r] as usize..buf.nbrs.start[r + 1] as usize];
                assert_eq!(row, env.scenarios()[k].graph().neighbors(i));
                if dense {
                    let a = &buf.adj[k * n * n + i * n..k * n * n + (i + 1) * n];
                    let mut from_dense: Vec<u32> = (0..n as u32)
                        .filter(|&j| j as usize != i && a[j as usize] == 1.0)
                        .collect();
                    let mut got = row.to_vec();
                    from_dense.sort();
                    got.sort();
                    assert_eq!(got, from_dense);
                }
            }
        }
    }
}

#[test]
fn invalid_configs_name_the_field() {
    let bad = |f: fn(&mut EnvConfig)| {
        let mut c = EnvConfig::default();
        f(&mut c);
        match Scenario::new(c, stream(0, Stream::Scenario(0))) {
            Err(Error::Config { field, .. }) => field,
            other => panic!("expected a config error, got {other:?}"),
        }
    };
    assert_eq!(bad(|c| c.n_uavs = 0), "env.n_uavs");
    assert_eq!(bad(|c| c.n_terminals = 0), "env.n_terminals");
    assert_eq!(bad(|c| c.map_size = -1.0), "env.map_size");
    assert_eq!(bad(|c| c.map_size = f64::NAN), "env.map_size");
    assert_eq!(bad(|c| c.coverage_radius = 0.0), "env.coverage_radius");
    assert_eq!(
        bad(|c| c.sensing_radius = f64::INFINITY),
        "env.sensing_radius"
    );
    assert_eq!(bad(|c| c.comm_range = 0.0), "env.comm_range");
    assert_eq!(bad(|c| c.episode_length = 0), "env.episode_length");
    assert_eq!(bad(|c| c.v_max = 0.0), "env.v_max");
    assert_eq!(bad(|c| c.drag = 1.5), "env.drag");
    assert_eq!(bad(|c| c.uav_slots = Some(10)), "env.uav_slots");
    assert_eq!(
        bad(|c| c.connectivity = Connectivity::Penalty { weight: -1.0 }),
        "env.connectivity.weight"
    );
    assert_eq!(bad(|c| c.min_separation = 30.0), "env.min_separation");
    assert_eq!(
        bad(|c| {
            c.n_uavs = 500;
            c.map_size = 5.0
        }),
        "env.n_uavs"
    );
    assert_eq!(bad(|c| c.n_uavs = 1_000_000), "env.n_uavs");
    let e = Scenario::new(
        EnvConfig {
            drag: 2.0,
            ..EnvConfig::default()
        },
        stream(0, Stream::Init),
    )
    .unwrap_err();
    assert_eq!(
        e.to_string(),
        "invalid config: env.drag: must be in [0, 1], got 2"
    );
}

#[test]
fn a_swarm_that_cannot_be_placed_is_an_error_not_a_hang() {
    // 120 UAVs at least 1 apart on a 10 x 10 map pass validation (an 11 x 11 lattice fits),
    // but random sequential placement cannot pack them: the redraw bound must end it.
    let cfg = EnvConfig {
        n_uavs: 120,
        map_size: 10.0,
        placement_redraws: 200,
        ..EnvConfig::default()
    };
    let mut s = Scenario::new(cfg, stream(0, Stream::Scenario(0))).unwrap();
    assert!(matches!(s.reset(), Err(Error::Placement(_))));
}

#[test]
fn step_before_reset_is_an_error() {
    let mut s = Scenario::new(EnvConfig::default(), stream(0, Stream::Scenario(0))).unwrap();
    assert!(matches!(
        s.step(&[0; 10], &mut [0.0; 10]),
        Err(Error::Episode(_))
    ));
}

#[test]
fn can_step_gives_the_error_step_would_give() {
    let cfg = EnvConfig {
        episode_length: 2,
        ..EnvConfig::default()
    };
    let mut s = Scenario::new(cfg, stream(0, Stream::Scenario(0))).unwrap();
    let (actions, mut rewards) = ([0; 10], [0.0; 10]);
    let before_reset = s.can_step().unwrap_err();
    assert_eq!(s.step(&actions, &mut rewards).unwrap_err(), before_reset);
    s.reset().unwrap();
    for _ in 0..2 {
        s.can_step().unwrap();
        s.step(&actions, &mut rewards).unwrap();
    }
    let ended = s.can_step().unwrap_err();
    assert!(ended.to_string().contains("ended after 2 steps"), "{ended}");
    assert_eq!(s.step(&actions, &mut rewards).unwrap_err(), ended);
}

#[test]
fn episode_metrics_average_as_spec_1_3_says() {
    let cfg = EnvConfig::default();
    let mut sums = (0.0, 0.0, 0.0, 0usize);
    let m = evaluate(
        &cfg,
        4,
        1,
        &mut Random::new(4),
        |_, _| {},
        |v| {
            sums.0 += v.rewards.iter().sum::<f64>();
            sums.1 += v.info.coverage;
            sums.2 += v.scenario.energy().iter().sum::<f64>();
            sums.3 += usize::from(v.info.connected);
        },
    )
    .unwrap()[0];
    assert_eq!(m.reward, sums.0 / 10.0);
    assert_eq!(m.coverage, sums.1 / 100.0);
    assert_eq!(m.energy, sums.2 / 1000.0);
    assert_eq!(m.connectivity, sums.3 as f64 / 100.0);
    assert!(m.energy > 0.5 && m.energy <= 1.0);
}
