//! The warm start from the heuristic (docs/scenario.md §3.2): its phases, exact resume from a
//! checkpoint of any phase, what each phase trains, its log, and its configuration errors.
//! Small configurations; run in release mode.

mod common;

use sbppo::env::{ActionMask, EpisodeMetrics, VecEnv};
use sbppo::experiment::Ablation;
use sbppo::nn::{Arch, Owner};
use sbppo::policy::{Heuristic, HeuristicParams, Policy};
use sbppo::ppo::{Phase, TrainConfig, Trainer, WarmStart};
use sbppo::runs::config::{Setting, apply};
use sbppo::runs::train_in;
use std::path::{Path, PathBuf};
use std::process::Command;

fn tmp(name: &str) -> PathBuf {
    common::tmp_dir("warm", name)
}

fn bytes(dir: &Path, file: &str) -> Vec<u8> {
    std::fs::read(dir.join(file)).unwrap()
}

/// Two iterations of each phase, then PPO with the cross-entropy fading over 2 iterations.
fn schedule() -> WarmStart {
    WarmStart::Heuristic {
        bc_iterations: 2,
        bc_epochs: 3,
        dagger_iterations: 2,
        critic_warmup_iterations: 2,
        ce_weight: 0.5,
        ce_fade_iterations: 2,
        teacher: HeuristicParams::DEFAULT,
    }
}

fn warm(seed: u64, iterations: usize, masked: bool) -> TrainConfig {
    let mut c = common::tiny_train(seed, Arch::GcnShared, iterations);
    c.warm_start = schedule();
    c.env.action_mask = if masked {
        ActionMask::On
    } else {
        ActionMask::Off
    };
    c
}

#[test]
fn a_warm_started_run_resumes_bit_exactly_from_a_checkpoint_of_every_phase() {
    let whole = tmp("whole");
    train_in(&whole, Some(warm(3, 9, true)), None, 1, 2, |_, _| true).unwrap();
    let log = String::from_utf8(bytes(&whole, "warm_start.csv")).unwrap();
    let phases: Vec<&str> = log
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(1).unwrap())
        .collect();
    assert_eq!(phases, ["0", "0", "1", "1", "2", "2", "3", "3", "3"]);
    assert!(log.starts_with("iteration,phase,ce_weight,ce_loss,agreement\n"));
    // Stopped after k iterations (in every phase, and at each phase's boundary), resumed to 9.
    for k in 1..9 {
        let split = tmp(&format!("split-{k}"));
        train_in(&split, Some(warm(3, k, true)), None, 1, 1, |_, _| true).unwrap();
        train_in(&split, None, Some(9), 1, 2, |_, _| true).unwrap();
        for f in [
            "checkpoint.bin",
            "metrics.csv",
            "warm_start.csv",
            "curves.svg",
        ] {
            assert_eq!(
                bytes(&whole, f),
                bytes(&split, f),
                "{f} differs after a resume at {k}"
            );
        }
        let _ = std::fs::remove_dir_all(&split);
    }
    // The mask is on: no masked swarm disconnects, however the phases act.
    let metrics = String::from_utf8(bytes(&whole, "metrics.csv")).unwrap();
    for row in metrics.lines().skip(1) {
        assert_eq!(row.split(',').nth(5), Some("1"), "{row}");
    }
}

#[test]
fn a_default_run_writes_no_warm_start_log() {
    let d = tmp("default");
    train_in(
        &d,
        Some(common::tiny_train(1, Arch::GcnShared, 1)),
        None,
        1,
        1,
        |_, _| true,
    )
    .unwrap();
    assert!(!d.join("warm_start.csv").exists());
    assert!(d.join("metrics.csv").exists());
}

/// The episode metrics of the heuristic itself in the scenarios of `cfg`'s first iteration.
fn heuristic_episodes(cfg: &TrainConfig) -> Vec<EpisodeMetrics> {
    let mut env = VecEnv::new(cfg.env.clone(), cfg.seed).unwrap();
    let mut step = env.buffers();
    let n = cfg.env.n_uavs;
    let dim = cfg.env.obs_dim();
    let mut h = Heuristic::default();
    let mut actions = vec![0; n * cfg.env.scenarios];
    env.reset(None, &mut step).unwrap();
    while !step.truncated {
        for (s, sc) in env.scenarios().iter().enumerate() {
            h.act(
                sc,
                &step.obs[s * n * dim..(s + 1) * n * dim],
                &mut actions[s * n..(s + 1) * n],
            );
        }
        env.step(&actions, &mut step).unwrap();
    }
    env.scenarios()
        .iter()
        .map(|s| s.episode_metrics())
        .collect()
}

#[test]
fn each_phase_trains_what_it_should() {
    let mut cfg = warm(5, 9, false);
    // Enough cloning steps to see the cross-entropy fall (20 epochs x 2 minibatches).
    if let WarmStart::Heuristic { bc_epochs, .. } = &mut cfg.warm_start {
        *bc_epochs = 20;
    }
    let heuristic = EpisodeMetrics::mean(&heuristic_episodes(&cfg));
    let mut t = Trainer::new(cfg).unwrap();
    let layout = t.model().layout().clone();
    let of = |values: &[f32], owner: Owner| -> Vec<f32> {
        layout
            .tensors()
            .iter()
            .filter(|x| x.owner == owner)
            .flat_map(|x| values[x.range()].to_vec())
            .collect()
    };
    let mut ce = Vec::new();
    for k in 0..9 {
        let before = t.params().values.clone();
        let log = t.iterate().unwrap();
        let after = t.params().values.clone();
        let w = log.warm.expect("a warm-started run logs its phase");
        ce.push(w.ce_loss);
        let moved = |owner| of(&before, owner) != of(&after, owner);
        match k {
            // The heuristic acts: the first rollout is its episodes; only the actor learns
            // (critic routing: the shared backbone is the critic's).
            0 | 1 => {
                assert_eq!(w.phase, Phase::Clone);
                if k == 0 {
                    assert_eq!(log.episode, heuristic);
                }
                assert!(moved(Owner::Actor));
                assert!(!moved(Owner::Critic) && !moved(Owner::Shared), "{k}");
                assert_eq!(w.ce_weight, 1.0);
            }
            2 | 3 => {
                assert_eq!(w.phase, Phase::Dagger);
                assert!(moved(Owner::Actor));
                assert!(!moved(Owner::Critic) && !moved(Owner::Shared), "{k}");
            }
            // The actor is frozen, Adam's momentum from cloning notwithstanding.
            4 | 5 => {
                assert_eq!(w.phase, Phase::CriticWarmup);
                assert!(!moved(Owner::Actor), "{k}: the frozen actor moved");
                assert!(moved(Owner::Critic) && moved(Owner::Shared));
                assert_eq!(w.ce_weight, 0.0);
            }
            _ => {
                assert_eq!(w.phase, Phase::Ppo);
                assert_eq!(w.ce_weight, [0.5, 0.25, 0.0][k - 6]);
                assert!(moved(Owner::Actor) && moved(Owner::Critic));
            }
        }
        assert!((0.0..=1.0).contains(&w.agreement) && w.ce_loss.is_finite());
    }
    // Cloning lowers the cross-entropy to the heuristic from the uniform policy's ln 17.
    assert!(ce[0] > 2.5, "{ce:?}");
    assert!(ce[3] < ce[0] - 0.3, "{ce:?}");
}

fn sets(s: &[&str]) -> Vec<Setting> {
    s.iter().map(|x| x.parse().unwrap()).collect()
}

#[test]
fn warm_start_settings_switch_validate_and_name_their_key() {
    let base = TrainConfig::default();
    let c = apply(
        &base,
        &sets(&[
            "warm_start=heuristic",
            "warm_start.bc_iterations=7",
            "warm_start.teacher.attract_gain=3",
        ]),
    )
    .unwrap();
    c.validate().unwrap();
    match c.warm_start {
        WarmStart::Heuristic {
            bc_iterations,
            teacher,
            ..
        } => assert_eq!((bc_iterations, teacher.attract_gain), (7, 3.0)),
        other => panic!("not switched on: {other:?}"),
    }
    let err = |s: &[&str]| apply(&base, &sets(s)).unwrap_err().to_string();
    // A heuristic setting without the warm start, one not of the heuristic, an unknown mode.
    let e = err(&["warm_start.teacher.attract_gain=3"]);
    assert!(e.contains("needs warm_start=heuristic (it is off)"), "{e}");
    let e = err(&["warm_start=heuristic", "warm_start.teacher.atract_gain=3"]);
    assert!(
        e.contains("did you mean warm_start.teacher.attract_gain?"),
        "{e}"
    );
    let e = err(&["warm_start=teacher"]);
    assert!(e.contains("valid: off, heuristic"), "{e}");
    let e = err(&["warm_start=heuristic", "warm_start.ce_weight=abc"]);
    assert!(e.contains("warm_start.ce_weight"), "{e}");
    // Values that parse but are invalid.
    let field = |s: &[&str]| match apply(&base, &sets(s)).unwrap().validate() {
        Err(sbppo::Error::Config { field, .. }) => field,
        other => panic!("{s:?}: {other:?}"),
    };
    let on = "warm_start=heuristic";
    assert_eq!(
        field(&[on, "warm_start.teacher.spring_scale=0"]),
        "warm_start.teacher.spring_scale"
    );
    // The text form refuses a non-finite number itself; a config built in code is checked.
    let mut nan = schedule();
    if let WarmStart::Heuristic { teacher, .. } = &mut nan {
        teacher.repulse_gain = f64::NAN;
    }
    match nan.validate() {
        Err(sbppo::Error::Config { field, .. }) => {
            assert_eq!(field, "warm_start.teacher.repulse_gain")
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(
        field(&[on, "warm_start.bc_epochs=0"]),
        "warm_start.bc_epochs"
    );
    assert_eq!(
        field(&[on, "warm_start.ce_weight=-1"]),
        "warm_start.ce_weight"
    );
    for e in [e, err(&["warm_start.teacher.attract_gain=3"])] {
        assert_eq!(e.lines().count(), 1, "{e}");
    }
}

#[test]
fn the_warm_start_ablation_is_one_variant_with_the_default_schedule() {
    let v = Ablation::WarmStart.variants(&TrainConfig::default());
    assert_eq!(v.len(), 1);
    assert_eq!(v[0].0, "warm-start-heuristic");
    assert_eq!(v[0].1.warm_start, WarmStart::HEURISTIC);
    v[0].1.validate().unwrap();
    assert_eq!(
        "warm-start".parse::<Ablation>().unwrap(),
        Ablation::WarmStart
    );
}

fn sbppo(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_sbppo"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn the_command_line_starts_checks_and_resumes_a_warm_start() {
    let d = tmp("cli");
    let dir = d.to_str().unwrap();
    let small = [
        "--set",
        "env.episode_length=8",
        "--set",
        "env.scenarios=2",
        "--set",
        "ppo.epochs=1",
        "--set",
        "warm_start.bc_iterations=1",
        "--set",
        "warm_start.bc_epochs=1",
    ];
    let mut args = vec![
        "train",
        "--out",
        dir,
        "--iterations",
        "2",
        "--warm-start",
        "heuristic",
    ];
    args.extend(small);
    let (ok, _, err) = sbppo(&args);
    assert!(ok, "{err}");
    assert!(d.join("warm_start.csv").exists());
    let json = std::fs::read_to_string(d.join("config.json")).unwrap();
    assert!(
        json.contains("\"warm_start\": {\n    \"heuristic\": {"),
        "{json}"
    );
    // A resume keeps the warm start it was started with.
    let (ok, _, err) = sbppo(&["train", "--resume", dir, "--warm-start", "off"]);
    assert!(!ok);
    assert!(
        err.contains("--warm-start off differs from the resumed run's heuristic"),
        "{err}"
    );
    let (ok, _, err) = sbppo(&["train", "--resume", dir, "--iterations", "3"]);
    assert!(ok, "{err}");
    // A config file with a foreign heuristic setting: one line naming the key.
    let bad = d.join("bad.json");
    std::fs::write(
        &bad,
        r#"{"warm_start": {"heuristic": {"teacher": {"spring": 1}}}}"#,
    )
    .unwrap();
    let other = tmp("cli-bad");
    let (ok, _, err) = sbppo(&[
        "train",
        "--out",
        other.to_str().unwrap(),
        "--config",
        bad.to_str().unwrap(),
    ]);
    assert!(!ok);
    assert!(err.contains("warm_start.teacher.spring"), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    // A heuristic setting without the warm start.
    let (ok, _, err) = sbppo(&[
        "train",
        "--out",
        other.to_str().unwrap(),
        "--set",
        "warm_start.teacher.force_min=0.5",
    ]);
    assert!(!ok);
    assert!(err.contains("needs warm_start=heuristic"), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
}
