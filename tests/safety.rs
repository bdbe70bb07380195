//! The preemptive connectivity mask: braking is always allowed, and a random policy that only
//! takes allowed actions keeps the swarm connected at every step, so the shield (counting
//! alongside) never has to undo a move. Run in release mode.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sbppo::env::{Connectivity, EnvConfig, MaskScratch, N_ACTIONS, Scenario, TerminalLayout};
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
            if cfg.action_mask {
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

#[test]
fn a_random_policy_under_the_mask_never_disconnects_the_swarm() {
    let base = EnvConfig {
        action_mask: true,
        connectivity: Connectivity::SHIELD,
        ..EnvConfig::default()
    };
    for (name, cfg) in [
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
    ] {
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
        action_mask: true,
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
        action_mask: true,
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
        action_mask: false,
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
