//! The on-board safety layers (`sbppo_actor::safety`) against the library's, on the states of
//! real episodes (fixed seeds, random and heuristic policies, the paper's scenario and a small
//! one with other dynamics constants and close walls): the shield's and the repair filter's
//! positions, velocities, executed actions and changed moves bit for bit as the library's
//! step, and masks v1 and v2, the nearest-allowed rule and the greedy choice under the mask as
//! the library's.

use faer::Mat;
use sbppo::env::{
    ActionMask, Connectivity, EnvConfig, MaskScratch, N_ACTIONS, Scenario, StepInfo,
    nearest_allowed,
};
use sbppo::export::safety_of;
use sbppo::policy::{Heuristic, Masked, Policy, Random};
use sbppo::rng::{Stream, stream};
use sbppo_actor::safety::{self, Dynamics, Outcome, Scratch};
use sbppo_actor::{Accel, Actor};

/// The physics of `cfg` as the on-board layers take it.
fn dynamics(cfg: &EnvConfig) -> Dynamics {
    Dynamics {
        map_size: cfg.map_size,
        comm_range: cfg.comm_range,
        dt: cfg.dt,
        drag: cfg.drag,
        v_max: cfg.v_max,
        accel: Accel {
            low: cfg.accel_low,
            high: cfg.accel_high,
        },
    }
}

/// A small, fast scenario whose walls and short range the swarm meets often, with a time step,
/// drag, speed limit and accelerations other than the defaults.
fn small() -> EnvConfig {
    EnvConfig {
        n_uavs: 6,
        n_terminals: 30,
        map_size: 60.0,
        comm_range: 14.0,
        coverage_radius: 7.0,
        sensing_radius: 9.0,
        episode_length: 60,
        dt: 0.75,
        drag: 0.7,
        v_max: 3.0,
        accel_low: 1.0,
        accel_high: 2.5,
        ..EnvConfig::default()
    }
}

fn same_bits(a: &[[f64; 2]], b: &[[f64; 2]]) -> bool {
    a.len() == b.len()
        && a.iter()
            .zip(b)
            .all(|(x, y)| x[0].to_bits() == y[0].to_bits() && x[1].to_bits() == y[1].to_bits())
}

/// Flies `episodes` episodes of `cfg` from `seed`'s maps with `policy`; `each` sees the state
/// before every step (positions, velocities), the proposed actions, and the scenario after it.
fn fly(
    cfg: &EnvConfig,
    seed: u64,
    episodes: usize,
    policy: &mut dyn Policy,
    mut each: impl FnMut(&[[f64; 2]], &[[f64; 2]], &[usize], &Scenario, &StepInfo),
) {
    let mut sc = Scenario::new(cfg.clone(), stream(seed, Stream::Scenario(0))).unwrap();
    let n = cfg.n_uavs;
    let mut obs = vec![0f32; n * cfg.obs_dim()];
    let (mut actions, mut rewards) = (vec![0usize; n], vec![0f64; n]);
    for _ in 0..episodes {
        sc.reset().unwrap();
        loop {
            sc.write_observations(&mut obs);
            policy.act(&sc, &obs, &mut actions);
            let (pos, vel) = (sc.positions().to_vec(), sc.velocities().to_vec());
            let info = sc.step(&actions, &mut rewards).unwrap();
            each(&pos, &vel, &actions, &sc, &info);
            if info.truncated {
                break;
            }
        }
    }
}

/// What a filter comparison saw.
#[derive(Debug, Default)]
struct Seen {
    steps: usize,
    /// Steps in which the layer changed a move.
    intervened: usize,
    /// Moves changed.
    changed: usize,
    /// Moves replaced by another action (repair).
    replaced: usize,
}

/// Flies `cfg` under `mode` with a random and a heuristic policy, running the on-board
/// `filter` on each state and asserting the library's result.
fn compare_filter(mode: Connectivity, filter: safety::Filter) -> Seen {
    let mut seen = Seen::default();
    for (base, episodes) in [(EnvConfig::default(), 12), (small(), 30)] {
        let cfg = EnvConfig {
            connectivity: mode,
            ..base
        };
        let (d, n) = (dynamics(&cfg), cfg.n_uavs);
        let (mut ints, mut reals) = (
            vec![0u32; safety::int_scratch_len(n)],
            vec![0f64; safety::real_scratch_len(n)],
        );
        let (mut pos, mut vel) = (vec![[0.0; 2]; n], vec![[0.0; 2]; n]);
        let (mut executed, mut changed) = (vec![0usize; n], vec![false; n]);
        let policies: [(Box<dyn Policy>, usize); 2] = [
            (Box::new(Random::new(3)), episodes),
            (Box::new(Heuristic::default()), episodes / 3),
        ];
        for (mut policy, k) in policies {
            fly(&cfg, 5, k, policy.as_mut(), |p0, v0, proposed, sc, info| {
                let mut out = Outcome {
                    pos: &mut pos,
                    vel: &mut vel,
                    actions: &mut executed,
                    changed: &mut changed,
                };
                let mut scratch = Scratch {
                    ints: &mut ints,
                    reals: &mut reals,
                };
                let count = filter(&d, p0, v0, proposed, &mut out, &mut scratch).unwrap();
                let t = sc.steps();
                assert!(
                    same_bits(&pos, sc.positions()),
                    "{mode} step {t}: positions"
                );
                assert!(
                    same_bits(&vel, sc.velocities()),
                    "{mode} step {t}: velocities"
                );
                assert_eq!(changed, sc.undone(), "{mode} step {t}: changed moves");
                assert_eq!(executed, sc.executed_actions(), "{mode} step {t}: actions");
                assert_eq!(count, info.interventions, "{mode} step {t}: count");
                seen.steps += 1;
                seen.intervened += usize::from(count > 0);
                seen.changed += count;
                seen.replaced += executed
                    .iter()
                    .zip(proposed)
                    .filter(|(a, b)| a != b)
                    .count();
            });
        }
    }
    eprintln!("{mode}: {seen:?}");
    seen
}

#[test]
fn the_on_board_shield_is_the_library_s() {
    let seen = compare_filter(Connectivity::SHIELD, safety::shield);
    assert_eq!(seen.steps, 12 * 100 + 4 * 100 + 30 * 60 + 10 * 60);
    assert!(seen.intervened > 300, "{seen:?}");
    assert_eq!(seen.replaced, 0);
}

#[test]
fn the_on_board_repair_filter_is_the_library_s() {
    let seen = compare_filter(Connectivity::REPAIR, safety::repair);
    assert!(seen.intervened > 300, "{seen:?}");
    // Most changes replace the action; some are the last resort's undo.
    assert!(
        seen.replaced > 300 && seen.changed > seen.replaced,
        "{seen:?}"
    );
}

#[test]
fn the_on_board_masks_and_the_choice_under_them_are_the_library_s() {
    for mask in [ActionMask::On, ActionMask::V2] {
        let (mut states, mut removed) = (0usize, 0usize);
        for (base, episodes) in [(EnvConfig::default(), 6), (small(), 15)] {
            let cfg = EnvConfig {
                action_mask: mask,
                ..base
            };
            let (d, n) = (dynamics(&cfg), cfg.n_uavs);
            let on_board = safety_of(&cfg).action_mask;
            let (mut ints, mut reals) = (
                vec![0u32; safety::int_scratch_len(n)],
                vec![0f64; safety::real_scratch_len(n)],
            );
            let (mut lib, mut ours) = (vec![0u8; n * N_ACTIONS], vec![0u8; n * N_ACTIONS]);
            let mut lib_scratch = MaskScratch::default();
            let mut logit_rng = stream(17, Stream::Actions);
            // Held to the mask (connected swarms, as a masked policy flies) and raw (split
            // swarms too, whose masks are spanning forests).
            let policies: [Box<dyn Policy>; 4] = [
                Box::new(Masked::new(Random::new(4))),
                Box::new(Masked::new(Heuristic::default())),
                Box::new(Random::new(6)),
                Box::new(Heuristic::default()),
            ];
            for mut policy in policies {
                let mut check = |sc: &Scenario| {
                    sc.write_action_mask(&mut lib_scratch, &mut lib);
                    let mut scratch = Scratch {
                        ints: &mut ints,
                        reals: &mut reals,
                    };
                    let (p, v) = (sc.positions(), sc.velocities());
                    safety::write_mask(&d, on_board, p, v, &mut ours, &mut scratch).unwrap();
                    assert_eq!(lib, ours, "{mask:?}: mask at step {}", sc.steps());
                    for row in lib.chunks_exact(N_ACTIONS) {
                        for a in 0..N_ACTIONS {
                            let held = safety::nearest_allowed(&d.accel, a, row).unwrap();
                            assert_eq!(held, nearest_allowed(&cfg, a, row));
                            removed += usize::from(held != a);
                        }
                    }
                    // The greedy choice under the mask, on logits with many near-equal values.
                    let logits = Mat::<f32>::from_fn(N_ACTIONS, n, |_, _| {
                        (rand::RngExt::random_range(&mut logit_rng, 0..8) as f32) / 4.0
                    });
                    let mut greedy = vec![0usize; n];
                    sbppo::nn::greedy(logits.as_ref(), Some(&lib), &mut greedy);
                    for (j, row) in lib.chunks_exact(N_ACTIONS).enumerate() {
                        let col: Vec<f32> = (0..N_ACTIONS).map(|r| logits[(r, j)]).collect();
                        assert_eq!(safety::masked_argmax(&col, row), Some(greedy[j]));
                    }
                    states += 1;
                };
                fly(&cfg, 8, episodes, policy.as_mut(), |_, _, _, sc, _| {
                    check(sc)
                });
            }
        }
        eprintln!("{mask:?}: {states} states, {removed} of the 17 actions per UAV removed");
        assert_eq!(states, 4 * (6 * 100 + 15 * 60));
        assert!(removed > 1000, "{mask:?}: the mask removed only {removed}");
    }
}

#[test]
fn export_records_the_safety_layer_and_dynamics_of_the_training_config() {
    use sbppo::ppo::{TrainConfig, Trainer};
    for (connectivity, mask, name) in [
        (
            Connectivity::PENALTY,
            ActionMask::Off,
            "none (penalty only)",
        ),
        (Connectivity::SHIELD, ActionMask::Off, "shield"),
        (Connectivity::REPAIR, ActionMask::V2, "mask v2 + repair"),
        (Connectivity::None, ActionMask::On, "mask v1"),
    ] {
        let cfg = TrainConfig {
            env: EnvConfig {
                connectivity,
                action_mask: mask,
                ..small()
            },
            ..TrainConfig::default()
        };
        let blob =
            sbppo::export::checkpoint_blob(&Trainer::new(cfg).unwrap().checkpoint()).unwrap();
        let actor = Actor::new(&blob).unwrap();
        let h = actor.header();
        assert_eq!(h.safety.map(|s| s.to_string()).as_deref(), Some(name));
        assert_eq!(h.dynamics(), dynamics(&small()));
        let text = sbppo::export::c_header(&blob).unwrap();
        assert!(
            text.contains(&format!("#define SBPPO_ACTOR_SAFETY \"{name}\"")),
            "{text}"
        );
        assert!(text.contains("#define SBPPO_ACTOR_DT 7.5e-1"), "{text}");
        assert!(text.contains("#define SBPPO_ACTOR_DRAG 7e-1"), "{text}");
    }
}
