//! Connected coverage (docs/scenario.md §1.5, §3.3): every policy a command runs under the
//! action mask is held to it, the `repair` filter, and the residual policy on the heuristic.

mod common;

use sbppo::checkpoint;
use sbppo::env::{
    ActionMask, Connectivity, EnvConfig, GroupReward, IndividualReward, MaskScratch, N_ACTIONS,
    Scenario,
};
use sbppo::nn::Arch;
use sbppo::policy::{Baseline, Heuristic, Policy, Random, evaluate};
use sbppo::ppo::{Acting, Checkpoint, Learned, TrainConfig, Trainer, WarmStart};
use sbppo::trace::Trace;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn sbppo(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_sbppo"))
        .args(args)
        .output()
        .expect("run sbppo")
}

fn tmp(name: &str) -> PathBuf {
    let d = common::tmp_dir("connected", name);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn ok(out: &Output) -> String {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout.clone()).unwrap()
}

/// Whether every action of the trace was allowed by the mask of the state it was taken in.
fn trace_respects_the_mask(trace: &Trace) -> bool {
    let mut sc = Scenario::seeded(trace.config.clone(), 0).unwrap();
    sc.reset_to(
        &trace.terminals,
        &trace.initial_positions,
        &trace.initial_velocities,
    )
    .unwrap();
    let n = trace.config.n_uavs;
    let (mut mask, mut scratch) = (vec![0u8; n * N_ACTIONS], MaskScratch::default());
    let mut rewards = vec![0.0; n];
    trace.steps.iter().all(|step| {
        sc.write_action_mask(&mut scratch, &mut mask);
        let allowed = (0..n).all(|i| mask[i * N_ACTIONS + step.actions[i]] == 1);
        sc.step(&step.actions, &mut rewards).unwrap();
        allowed
    })
}

fn rollout_trace(dir: &Path, name: &str, policy: &str, extra: &[&str]) -> Trace {
    let path = dir.join(format!("{name}.csv"));
    let mut args = vec![
        "rollout",
        "--policy",
        policy,
        "--seed",
        "1",
        "--episodes",
        "1",
        "--trace",
        path.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    ok(&sbppo(&args));
    Trace::read_csv(&path).unwrap()
}

/// `rollout --action-mask on` holds every baseline to the mask: each recorded action was
/// allowed, the swarm is connected in every step, and the random policy's episode differs
/// from its unmasked one (where it takes disallowed actions and breaks the swarm).
#[test]
fn rollout_holds_every_baseline_to_the_mask() {
    let d = tmp("rollout-mask");
    for policy in ["random", "heuristic", "hover"] {
        let masked = rollout_trace(
            &d,
            &format!("{policy}-on"),
            policy,
            &["--action-mask", "on"],
        );
        assert!(masked.config.action_mask.is_on());
        assert!(trace_respects_the_mask(&masked), "{policy}");
        assert!(masked.steps.iter().all(|s| s.connected), "{policy}");
    }
    let on = rollout_trace(&d, "random-on", "random", &["--action-mask", "on"]);
    let off = rollout_trace(&d, "random-off", "random", &[]);
    assert!(!trace_respects_the_mask(&Trace {
        config: EnvConfig {
            action_mask: ActionMask::On,
            ..off.config.clone()
        },
        ..off.clone()
    }));
    assert!(off.steps.iter().any(|s| !s.connected));
    assert_ne!(
        on.steps
            .iter()
            .map(|s| s.actions.clone())
            .collect::<Vec<_>>(),
        off.steps
            .iter()
            .map(|s| s.actions.clone())
            .collect::<Vec<_>>()
    );
}

/// `eval` of a masked checkpoint runs the baselines under the mask too: the random policy,
/// which breaks the swarm in most steps without it, is connected in every step.
#[test]
fn eval_of_a_masked_checkpoint_holds_the_baselines_to_the_mask() {
    let d = tmp("eval-mask");
    let run = d.join("run");
    ok(&sbppo(&[
        "train",
        "--out",
        run.to_str().unwrap(),
        "--iterations",
        "1",
        "--action-mask",
        "on",
        "--set",
        "env.scenarios=2",
        "--set",
        "env.episode_length=12",
    ]));
    let out = ok(&sbppo(&[
        "eval",
        "--checkpoint",
        run.to_str().unwrap(),
        "--episodes",
        "2",
        "--seed",
        "3",
        "--format",
        "lines",
    ]));
    for p in ["learned", "heuristic", "hover", "random"] {
        let line = format!("{p}.connectivity: ");
        let v: f64 = out
            .lines()
            .find_map(|l| l.strip_prefix(&line))
            .unwrap_or_else(|| panic!("no {line} in {out}"))
            .parse()
            .unwrap();
        assert_eq!(v, 1.0, "{p}: {out}");
    }
}

/// The library's rule behind both commands: [`Baseline::policy_in`] is the baseline itself
/// with the mask off and held to the mask with it on.
#[test]
fn a_baseline_in_a_masked_scenario_takes_only_allowed_actions() {
    for b in Baseline::ALL {
        for mask in [ActionMask::Off, ActionMask::On, ActionMask::V2] {
            let masked = mask.is_on();
            let cfg = EnvConfig {
                action_mask: mask,
                ..EnvConfig::default()
            };
            let (mut plain, mut held) = (b.policy(9), b.policy_in(&cfg, 9));
            let mut sc = Scenario::seeded(cfg.clone(), 4).unwrap();
            sc.reset().unwrap();
            let n = cfg.n_uavs;
            let mut obs = vec![0.0f32; n * cfg.obs_dim()];
            let (mut a, mut h, mut r) = (vec![0; n], vec![0; n], vec![0.0; n]);
            let (mut mask, mut scratch) = (vec![0u8; n * N_ACTIONS], MaskScratch::default());
            let mut differ = false;
            for _ in 0..cfg.episode_length {
                sc.write_observations(&mut obs);
                plain.act(&sc, &obs, &mut a);
                held.act(&sc, &obs, &mut h);
                sc.write_action_mask(&mut scratch, &mut mask);
                for i in 0..n {
                    assert!(!masked || mask[i * N_ACTIONS + h[i]] == 1, "{b}");
                }
                if !masked {
                    assert_eq!(a, h, "{b}");
                }
                differ |= a != h;
                sc.step(&h, &mut r).unwrap();
            }
            // Hover brakes, which the mask always allows; the others meet the mask.
            assert_eq!(
                differ,
                masked && b != Baseline::Hover,
                "{b} masked {masked}"
            );
        }
    }
}

fn soft_regime(connectivity: Connectivity) -> EnvConfig {
    EnvConfig {
        connectivity,
        individual_reward: IndividualReward::Exclusive,
        group_reward: GroupReward::ComponentAverage,
        ..EnvConfig::default()
    }
}

/// Runs `episodes` of `policy` on the maps of `seed`; returns (steps connected, steps, moves
/// changed), checking on the way what every repaired step must satisfy: the executed actions
/// differ from the proposed ones only at changed UAVs, and a changed UAV that was not undone
/// moved from its old position with the velocity its new action gives (kept, not zeroed).
fn run_under(
    cfg: &EnvConfig,
    seed: u64,
    episodes: usize,
    policy: &mut dyn Policy,
) -> (usize, usize, usize) {
    let mut sc = Scenario::seeded(cfg.clone(), seed).unwrap();
    let n = cfg.n_uavs;
    let mut obs = vec![0.0f32; n * cfg.obs_dim()];
    let (mut a, mut r) = (vec![0; n], vec![0.0; n]);
    let (mut connected, mut steps, mut changed, mut kept_velocity) = (0, 0, 0, 0);
    for _ in 0..episodes {
        sc.reset().unwrap();
        loop {
            sc.write_observations(&mut obs);
            policy.act(&sc, &obs, &mut a);
            let info = sc.step(&a, &mut r).unwrap();
            let undone = sc.undone();
            assert_eq!(undone.iter().filter(|&&u| u).count(), info.interventions);
            for (i, (&proposed, &executed)) in a.iter().zip(sc.executed_actions()).enumerate() {
                assert!(
                    proposed == executed || undone[i],
                    "UAV {i} changed unmarked"
                );
                if proposed != executed && sc.velocities()[i] != [0.0; 2] {
                    kept_velocity += 1;
                }
            }
            connected += usize::from(info.connected);
            changed += info.interventions;
            steps += 1;
            if info.truncated {
                break;
            }
        }
    }
    if changed > 0 && matches!(cfg.connectivity, Connectivity::Repair { .. }) {
        assert!(kept_velocity > 0, "no repaired UAV kept a velocity");
    }
    (connected, steps, changed)
}

/// The heuristic, which keeps its swarm connected by itself, is never changed by `repair`: its
/// episodes are those without a safety layer, bit for bit.
#[test]
fn repair_never_changes_the_heuristic() {
    let repair = soft_regime(Connectivity::REPAIR);
    let (connected, steps, changed) = run_under(&repair, 1_000_000, 20, &mut Heuristic::default());
    assert_eq!((connected, changed), (steps, 0));
    let none = soft_regime(Connectivity::None);
    let metrics = |cfg: &EnvConfig| {
        evaluate(
            cfg,
            1_000_000,
            5,
            &mut Heuristic::default(),
            |_, _| {},
            |_| {},
        )
        .unwrap()
    };
    assert_eq!(metrics(&repair), metrics(&none));
}

/// A random policy under `repair` is connected in every one of 30,000 steps, and the filter
/// changes fewer than two thirds of the moves the shield undoes on the same maps (measured:
/// about half).
#[test]
fn repair_keeps_a_random_swarm_connected_changing_fewer_moves_than_the_shield() {
    let (c, s, repaired) = run_under(
        &soft_regime(Connectivity::REPAIR),
        7,
        300,
        &mut Random::new(7),
    );
    assert_eq!(c, s, "{} of {s} steps disconnected", s - c);
    let (c, s, undone) = run_under(
        &soft_regime(Connectivity::SHIELD),
        7,
        300,
        &mut Random::new(7),
    );
    assert_eq!(c, s);
    assert!(
        repaired > 0 && 3 * repaired < 2 * undone,
        "repaired {repaired}, undone {undone}"
    );
}

/// A repaired episode's trace replays bit for bit (replay re-runs the filter from the proposed
/// actions the trace holds) and says how many moves were changed.
#[test]
fn a_repaired_episode_replays() {
    let d = tmp("repair-replay");
    let trace = rollout_trace(&d, "random-repair", "random", &["--connectivity", "repair"]);
    assert!(trace.steps.iter().all(|s| s.connected));
    assert!(trace.steps.iter().map(|s| s.interventions).sum::<usize>() > 0);
    let out = ok(&sbppo(&[
        "replay",
        "--trace",
        d.join("random-repair.csv").to_str().unwrap(),
    ]));
    assert!(out.starts_with("replay matches"), "{out}");
}

/// `train --out run ARGS` fails with exit 2 (invalid input) in one line naming `key`, and
/// writes nothing.
fn refused_whole(run: &Path, args: &[&str], key: &str) {
    let mut all = vec!["train", "--out", run.to_str().unwrap()];
    all.extend_from_slice(args);
    let out = sbppo(&all);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(err.contains(key), "{args:?}: {err}");
    assert!(!run.exists(), "{args:?}");
}

/// Bad repair settings are one line naming the key, exit 2 (invalid input), nothing written.
#[test]
fn a_bad_change_penalty_is_refused_whole() {
    let d = tmp("repair-bad");
    let run = d.join("run");
    for bad in ["-1", "nan", "inf"] {
        let set = format!("env.connectivity.change_penalty={bad}");
        refused_whole(
            &run,
            &["--connectivity", "repair", "--set", &set],
            "env.connectivity.change_penalty",
        );
    }
}

fn residual(connectivity: Connectivity) -> TrainConfig {
    TrainConfig {
        env: soft_regime(connectivity),
        warm_start: WarmStart::RESIDUAL,
        ..TrainConfig::default()
    }
}

/// At iteration 0 a residual policy's learned part is 0 (the actor's output layer is zero), so
/// its greedy policy is the heuristic, action for action, over whole episodes; sampled, it is
/// the softened heuristic, which mostly agrees with it.
#[test]
fn a_fresh_residual_policy_is_the_heuristic_when_greedy() {
    for arch in [Arch::GcnShared, Arch::MlpShared, Arch::MlpGlobal] {
        let cfg = TrainConfig {
            arch,
            ..residual(Connectivity::None)
        };
        let mut greedy = Learned::initial(&cfg, 5).unwrap().with(Acting {
            greedy: true,
            no_mask: false,
        });
        let mut sampled = Learned::initial(&cfg, 5).unwrap();
        let mut heuristic = Heuristic::default();
        let mut sc = Scenario::seeded(cfg.env.clone(), 11).unwrap();
        let n = cfg.env.n_uavs;
        let mut obs = vec![0.0f32; n * cfg.env.obs_dim()];
        let (mut g, mut s, mut h, mut r) = (vec![0; n], vec![0; n], vec![0; n], vec![0.0; n]);
        let (mut agree, mut decisions) = (0, 0);
        for _ in 0..3 {
            sc.reset().unwrap();
            for _ in 0..cfg.env.episode_length {
                sc.write_observations(&mut obs);
                greedy.act(&sc, &obs, &mut g);
                sampled.act(&sc, &obs, &mut s);
                heuristic.act(&sc, &obs, &mut h);
                assert_eq!(g, h, "{arch}");
                agree += s.iter().zip(&h).filter(|(a, b)| a == b).count();
                decisions += n;
                sc.step(&h, &mut r).unwrap();
            }
        }
        let share = agree as f64 / decisions as f64;
        assert!(
            (0.6..1.0).contains(&share),
            "{arch}: sampled agrees {share}"
        );
    }
}

/// The rollout stores the prior's term per sample, and it is what the heuristic prior writes
/// in the state of that sample (replayed from the rollout's own actions).
#[test]
fn the_rollout_stores_the_prior_the_update_adds() {
    let mut cfg = residual(Connectivity::REPAIR);
    cfg.env.scenarios = 1;
    cfg.env.episode_length = 8;
    cfg.ppo.iterations = 1;
    let mut t = Trainer::new(cfg.clone()).unwrap();
    t.iterate().unwrap();
    let r = t.rollout();
    let n = cfg.env.n_uavs;
    assert_eq!(r.prior.len(), 8 * n * N_ACTIONS);
    let mut sc = Scenario::new(
        cfg.env.clone(),
        sbppo::rng::stream(cfg.seed, sbppo::rng::Stream::Scenario(0)),
    )
    .unwrap();
    sc.reset().unwrap();
    let mut prior = cfg.warm_start.prior().unwrap();
    let (mut want, mut rewards) = (vec![0.0f32; n * N_ACTIONS], vec![0.0; n]);
    for t in 0..8 {
        prior.write(&sc, &mut want);
        assert_eq!(
            &r.prior[t * n * N_ACTIONS..(t + 1) * n * N_ACTIONS],
            &want[..]
        );
        sc.step(&r.actions[t * n..(t + 1) * n], &mut rewards)
            .unwrap();
    }
}

/// A residual run under `repair`, and one under mask v2 with the mask loss on, resume bit for
/// bit and give the same bits on 1 and 2 threads.
#[test]
fn residual_runs_under_repair_and_under_the_mask_resume_and_ignore_the_thread_count() {
    let mut masked = residual(Connectivity::SHIELD);
    masked.env.action_mask = ActionMask::V2;
    masked.ppo.mask_loss_coef = 0.5;
    for mut cfg in [residual(Connectivity::REPAIR), masked] {
        cfg.env.scenarios = 2;
        cfg.env.episode_length = 12;
        cfg.ppo.iterations = 4;
        cfg.ppo.epochs = 2;
        cfg.ppo.minibatches = 2;
        same_bits_on_resume_and_threads(&cfg);
    }
}

fn same_bits_on_resume_and_threads(cfg: &TrainConfig) {
    let run = |threads: usize, split: bool| {
        let mut t = Trainer::new(cfg.clone()).unwrap();
        t.set_threads(threads);
        let mut logs = Vec::new();
        for i in 0..4 {
            if split && i == 2 {
                let ck =
                    checkpoint::decode::<Checkpoint>(&checkpoint::encode(&t.checkpoint()).unwrap())
                        .unwrap();
                t = Trainer::from_checkpoint(ck).unwrap();
                t.set_threads(threads);
            }
            let log = t.iterate().unwrap();
            let losses = (log.policy_loss, log.value_loss, log.entropy, log.mask_loss);
            logs.push((log.episode, losses, log.mask_hit));
        }
        (logs, t.params().values.clone())
    };
    let one = run(1, false);
    if cfg.ppo.mask_loss_coef > 0.0 {
        assert!(
            one.0.iter().all(|(_, l, _)| l.3 > 0.0),
            "the mask loss is on"
        );
    }
    assert_eq!(one, run(2, false), "thread count");
    assert_eq!(one, run(2, true), "resume");
}

/// Bad residual settings are one line naming the key, exit 2 (invalid input), nothing written.
#[test]
fn bad_residual_settings_are_refused_whole() {
    let d = tmp("residual-bad");
    let run = d.join("run");
    for (set, key) in [
        ("warm_start.beta=0", "warm_start.beta"),
        ("warm_start.beta=nan", "warm_start.beta"),
        ("warm_start.temperature=-1", "warm_start.temperature"),
        ("warm_start.temperature=inf", "warm_start.temperature"),
        (
            "warm_start.teacher.spring_scale=0",
            "warm_start.teacher.spring_scale",
        ),
        ("env.accel_high=0", "warm_start"),
    ] {
        refused_whole(&run, &["--warm-start", "residual", "--set", set], key);
    }
}

/// `export` refuses a residual policy in one line (its prior needs the swarm's state, which the
/// on-board actor does not compute) and writes nothing.
#[test]
fn export_refuses_a_residual_policy_whole() {
    let d = tmp("residual-export");
    let (run, out) = (d.join("run"), d.join("actor"));
    ok(&sbppo(&[
        "train",
        "--out",
        run.to_str().unwrap(),
        "--iterations",
        "1",
        "--warm-start",
        "residual",
        "--set",
        "env.scenarios=2",
        "--set",
        "env.episode_length=12",
    ]));
    let o = sbppo(&[
        "export",
        "--checkpoint",
        run.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(err.contains("refines the heuristic"), "{err}");
    assert!(!out.exists());
}
