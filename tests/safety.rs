//! The preemptive connectivity masks (v1 and v2): braking is always allowed, and a random
//! policy that only takes allowed actions keeps the swarm connected at every step, so the shield
//! (counting alongside) never has to undo a move. Run in release mode.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sbppo::env::{
    ActionMask, Connectivity, EnvConfig, MaskScratch, N_ACTIONS, Scenario, TerminalLayout,
};
use sbppo::rng::{Stream, stream};

/// Episodes of a uniformly random policy over each UAV's allowed actions; returns (steps,
/// disconnected steps, shield interventions, share of actions masked).
fn run(cfg: &EnvConfig, seeds: std::ops::Range<u64>) -> (usize, usize, usize, f64) {
    let n = cfg.n_uavs;
    let (mut steps, mut broken, mut undone, mut masked) = (0, 0, 0, 0usize);
    let mut mask = vec![0u8; n * N_ACTIONS];
    let mut scratch = MaskScratch::default();
    let (mut actions, mut rewards) = (vec![0usize; n], vec![0.0; n]);
    for seed in seeds {
        let mut sc = Scenario::new(cfg.clone(), stream(seed, Stream::Scenario(0))).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        sc.reset().unwrap();
        assert!(sc.graph().is_connected(), "seed {seed}: start disconnected");
        loop {
            if cfg.action_mask.is_on() {
                sc.write_action_mask(&mut scratch, &mut mask);
            } else {
                mask.fill(1);
            }
            for (i, a) in actions.iter_mut().enumerate() {
                let row = &mask[i * N_ACTIONS..(i + 1) * N_ACTIONS];
                assert_eq!(row[0], 1, "seed {seed}: braking masked for UAV {i}");
                let allowed: Vec<usize> = (0..N_ACTIONS).filter(|&k| row[k] == 1).collect();
                masked += N_ACTIONS - allowed.len();
                *a = allowed[rng.random_range(0..allowed.len())];
            }
            let info = sc.step(&actions, &mut rewards).unwrap();
            steps += 1;
            broken += usize::from(!info.connected);
            undone += info.interventions;
            if info.truncated {
                break;
            }
        }
    }
    (
        steps,
        broken,
        undone,
        masked as f64 / (steps * n * N_ACTIONS) as f64,
    )
}

/// The property test's scenarios under `mask`: the paper's, clustered terminals, fast UAVs with
/// little drag, and (`walls`) a map small enough that the swarm keeps meeting the walls.
fn scenarios(mask: ActionMask, walls: bool) -> Vec<(&'static str, EnvConfig)> {
    let base = EnvConfig {
        action_mask: mask,
        connectivity: Connectivity::SHIELD,
        ..EnvConfig::default()
    };
    let mut out = vec![
        ("uniform", base.clone()),
        (
            "clustered",
            EnvConfig {
                terminal_layout: TerminalLayout::CLUSTERED,
                ..base.clone()
            },
        ),
        (
            "fast and far",
            EnvConfig {
                accel_high: 2.0,
                v_max: 3.0,
                drag: 0.9,
                ..base.clone()
            },
        ),
    ];
    if walls {
        out.push((
            "small map",
            EnvConfig {
                map_size: 50.0,
                comm_range: 12.0,
                coverage_radius: 6.0,
                sensing_radius: 8.0,
                accel_high: 2.0,
                v_max: 3.0,
                ..base.clone()
            },
        ));
    }
    out
}

#[test]
fn a_random_policy_under_the_mask_never_disconnects_the_swarm() {
    for (name, cfg) in scenarios(ActionMask::On, false) {
        let (steps, broken, undone, hit) = run(&cfg, 0..300);
        println!("{name}: {steps} steps, mask-hit rate {hit:.3}");
        assert_eq!(broken, 0, "{name}: {broken} disconnected steps");
        assert_eq!(undone, 0, "{name}: the shield undid {undone} moves");
        // The mask must leave the swarm room to move, not just brake.
        assert!(
            hit < 0.9,
            "{name}: the mask removes {hit:.3} of the actions"
        );
    }
}

#[test]
fn without_the_mask_the_same_random_policy_disconnects() {
    // The control: the property above is the mask's doing.
    let cfg = EnvConfig {
        connectivity: Connectivity::None,
        ..EnvConfig::default()
    };
    let (steps, broken, _, hit) = run(&cfg, 0..50);
    assert_eq!(hit, 0.0);
    assert!(broken > steps / 4, "{broken} of {steps} steps disconnected");
}

#[test]
fn the_mask_needs_a_swarm_that_can_brake() {
    let cfg = EnvConfig {
        action_mask: ActionMask::On,
        drag: 1.0,
        ..EnvConfig::default()
    };
    let e = cfg.validate().unwrap_err().to_string();
    assert!(e.contains("env.action_mask") && e.contains("drag"), "{e}");
}

#[test]
fn the_heuristic_held_to_the_mask_takes_only_allowed_actions_and_the_nearest_one() {
    use sbppo::env::nearest_allowed;
    use sbppo::policy::{Heuristic, Masked, Policy};
    let cfg = EnvConfig {
        action_mask: ActionMask::On,
        connectivity: Connectivity::SHIELD,
        ..EnvConfig::default()
    };
    let n = cfg.n_uavs;
    let (mut mask, mut scratch) = (vec![0u8; n * N_ACTIONS], MaskScratch::default());
    let mut obs = vec![0.0f32; n * cfg.obs_dim()];
    let (mut plain, mut held) = (vec![0usize; n], vec![0usize; n]);
    let mut rewards = vec![0.0; n];
    let mut masked = Masked::new(Heuristic::default());
    let (mut removed, mut decisions) = (0usize, 0usize);
    for seed in 0..20 {
        let mut sc = Scenario::new(cfg.clone(), stream(seed, Stream::Scenario(0))).unwrap();
        sc.reset().unwrap();
        loop {
            sc.write_observations(&mut obs);
            sc.write_action_mask(&mut scratch, &mut mask);
            Heuristic::default().act(&sc, &obs, &mut plain);
            masked.act(&sc, &obs, &mut held);
            for i in 0..n {
                let row = &mask[i * N_ACTIONS..(i + 1) * N_ACTIONS];
                assert_eq!(row[held[i]], 1, "seed {seed}: UAV {i} took a masked action");
                assert_eq!(held[i], nearest_allowed(&cfg, plain[i], row));
                removed += usize::from(held[i] != plain[i]);
                decisions += 1;
            }
            let info = sc.step(&held, &mut rewards).unwrap();
            assert!(info.connected && info.interventions == 0, "seed {seed}");
            if info.truncated {
                break;
            }
        }
    }
    // The mask does bind on the heuristic (its links sit near the comm range), and the
    // wrapper's rate counts exactly the replaced decisions.
    assert!(removed > 0, "the mask never removed a heuristic action");
    assert_eq!(masked.mask_hit(), Some(removed as f64 / decisions as f64));
    // With the mask off it is the heuristic itself.
    let free = EnvConfig {
        action_mask: ActionMask::Off,
        ..cfg.clone()
    };
    let mut sc = Scenario::new(free, stream(0, Stream::Scenario(0))).unwrap();
    sc.reset().unwrap();
    sc.write_observations(&mut obs);
    let mut masked = Masked::new(Heuristic::default());
    Heuristic::default().act(&sc, &obs, &mut plain);
    masked.act(&sc, &obs, &mut held);
    assert_eq!(plain, held);
    assert_eq!(masked.mask_hit(), None);
}

#[test]
fn a_random_policy_under_mask_v2_never_disconnects_the_swarm() {
    // 300 episodes of 100 steps in each scenario: 120,000 steps, braking allowed in every one
    // (`run` asserts it), connected in every one, no move for the shield to undo.
    for (name, cfg) in scenarios(ActionMask::V2, true) {
        let (steps, broken, undone, hit) = run(&cfg, 0..300);
        println!("{name}: {steps} steps, mask-hit rate {hit:.3}");
        assert_eq!(steps, 30_000);
        assert_eq!(broken, 0, "{name}: {broken} disconnected steps");
        assert_eq!(undone, 0, "{name}: the shield undid {undone} moves");
        assert!(
            hit < 0.75,
            "{name}: mask v2 removes {hit:.3} of the actions"
        );
    }
}

#[test]
fn mask_v2_allows_more_actions_than_v1_on_the_same_states() {
    // Not a superset state by state (the two build different trees and different regions), but
    // on the states a random policy under v1 visits, v2 allows more actions on average, and
    // every action v1 allows in most of them.
    let v1 = EnvConfig {
        action_mask: ActionMask::On,
        ..EnvConfig::default()
    };
    let v2 = EnvConfig {
        action_mask: ActionMask::V2,
        ..v1.clone()
    };
    let n = v1.n_uavs;
    let (mut m1, mut m2) = (vec![0u8; n * N_ACTIONS], vec![0u8; n * N_ACTIONS]);
    let mut scratch = MaskScratch::default();
    let (mut actions, mut rewards) = (vec![0usize; n], vec![0.0; n]);
    let (mut allowed1, mut allowed2, mut rows, mut at_least) = (0usize, 0usize, 0usize, 0usize);
    for seed in 0..30 {
        let mut sc = Scenario::new(v1.clone(), stream(seed, Stream::Scenario(0))).unwrap();
        let mut twin = Scenario::new(v2.clone(), stream(seed, Stream::Scenario(0))).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        sc.reset().unwrap();
        twin.reset().unwrap();
        loop {
            sc.write_action_mask(&mut scratch, &mut m1);
            twin.write_action_mask(&mut scratch, &mut m2);
            for (i, a) in actions.iter_mut().enumerate() {
                let (r1, r2) = (
                    &m1[i * N_ACTIONS..(i + 1) * N_ACTIONS],
                    &m2[i * N_ACTIONS..(i + 1) * N_ACTIONS],
                );
                let (c1, c2) = (
                    r1.iter().filter(|&&x| x == 1).count(),
                    r2.iter().filter(|&&x| x == 1).count(),
                );
                allowed1 += c1;
                allowed2 += c2;
                rows += 1;
                at_least += usize::from(r1.iter().zip(r2).all(|(&x, &y)| y >= x));
                let ok: Vec<usize> = (0..N_ACTIONS).filter(|&k| r1[k] == 1).collect();
                *a = ok[rng.random_range(0..ok.len())];
            }
            sc.step(&actions, &mut rewards).unwrap();
            let info = twin.step(&actions, &mut rewards).unwrap();
            if info.truncated {
                break;
            }
        }
    }
    let (a1, a2) = (allowed1 as f64 / rows as f64, allowed2 as f64 / rows as f64);
    let share = at_least as f64 / rows as f64;
    println!("allowed per UAV: v1 {a1:.2}, v2 {a2:.2}; v2 holds v1 in {share:.4} of the rows");
    assert!(a2 > a1 + 2.0, "v1 {a1:.2}, v2 {a2:.2}");
    assert!(
        share > 0.99,
        "v2 holds v1's actions in only {share:.4} of the rows"
    );
}

#[test]
fn mask_v2_needs_a_swarm_that_can_brake() {
    let cfg = EnvConfig {
        action_mask: ActionMask::V2,
        drag: 1.0,
        ..EnvConfig::default()
    };
    let e = cfg.validate().unwrap_err().to_string();
    assert!(e.contains("env.action_mask") && e.contains("drag"), "{e}");
}

#[test]
fn the_heuristic_held_to_mask_v2_keeps_most_of_its_moves() {
    use sbppo::policy::{Heuristic, Masked, evaluate};
    let cfg = EnvConfig {
        action_mask: ActionMask::V2,
        ..EnvConfig::default()
    };
    let mut p = Masked::new(Heuristic::default());
    let all = evaluate(&cfg, 1_000_000, 4, &mut p, |_, _| {}, |_| {}).unwrap();
    assert!(all.iter().all(|m| m.connectivity == 1.0));
    let hit = p.mask_hit().unwrap();
    // Mask v1 replaces about 0.74 of the heuristic's decisions (examples/mask_compare).
    assert!(
        hit > 0.0 && hit < 0.35,
        "mask v2 replaced {hit:.3} of the decisions"
    );
}

#[test]
fn the_mask_setting_reads_what_every_version_wrote() {
    use sbppo::ppo::TrainConfig;
    use sbppo::runs::config::{Setting, apply, keys, pairs};
    let set = |v: &str| {
        let s = Setting::new("env.action_mask", v);
        apply(&TrainConfig::default(), &[s]).map(|c| c.env.action_mask)
    };
    // `false` and `true`, what config.json and the metrics header have always held, beside
    // the command line's names.
    for (text, mask) in [
        ("false", ActionMask::Off),
        ("true", ActionMask::On),
        ("off", ActionMask::Off),
        ("on", ActionMask::On),
        ("v2", ActionMask::V2),
    ] {
        assert_eq!(set(text).unwrap(), mask, "{text}");
    }
    let e = set("v3").unwrap_err().to_string();
    assert!(e.contains("env.action_mask") && e.contains("v2"), "{e}");
    // Off and on are written as the booleans they were; v2 by name; each reads back.
    let mut cfg = TrainConfig::default();
    for (mask, text) in [
        (ActionMask::Off, "false"),
        (ActionMask::On, "true"),
        (ActionMask::V2, "v2"),
    ] {
        cfg.env.action_mask = mask;
        let p = pairs(&cfg);
        let (_, v) = p.iter().find(|(k, _)| k == "env.action_mask").unwrap();
        assert_eq!(v, text);
        assert_eq!(set(v).unwrap(), mask);
        let json = sbppo::runs::config::to_json(&cfg);
        let quoted = if mask == ActionMask::V2 {
            "\"v2\""
        } else {
            text
        };
        assert!(
            json.contains(&format!("\"action_mask\": {quoted}\n")),
            "{json}"
        );
    }
    // The key walk goes on past the mask.
    let all = keys();
    let at = all.iter().position(|k| k == "env.action_mask").unwrap();
    assert!(all[at + 1..].iter().any(|k| k == "ppo.adam.lr"));
    // In a checkpoint, off and on are the bytes of the booleans they were.
    let bc = bincode::config::standard();
    for (mask, old) in [(ActionMask::Off, false), (ActionMask::On, true)] {
        let bytes = bincode::serde::encode_to_vec(mask, bc).unwrap();
        assert_eq!(bytes, bincode::serde::encode_to_vec(old, bc).unwrap());
        let (back, _): (ActionMask, usize) = bincode::serde::decode_from_slice(&bytes, bc).unwrap();
        assert_eq!(back, mask);
    }
    let bytes = bincode::serde::encode_to_vec(ActionMask::V2, bc).unwrap();
    let (back, _): (ActionMask, usize) = bincode::serde::decode_from_slice(&bytes, bc).unwrap();
    assert_eq!((bytes, back), (vec![2], ActionMask::V2));
    assert!(bincode::serde::decode_from_slice::<ActionMask, _>(&[3], bc).is_err());
}
