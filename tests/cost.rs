//! The adaptive connectivity cost (docs/scenario.md §1.7): the pivotal mover is charged on a
//! hand-made scene, a run with the cost on resumes bit for bit with its controller, and every
//! bad combination is a one-line error naming the field.

mod common;

use sbppo::checkpoint;
use sbppo::env::{Connectivity, EnvConfig, GroupReward, IndividualReward, Scenario};
use sbppo::nn::Arch;
use sbppo::ppo::{Checkpoint, ConnectivityCost, TrainConfig, Trainer};
use sbppo::runs::train_in;
use std::path::Path;
use std::process::{Command, Output};

/// Action 13: high thrust west (docs/scenario.md §1.2).
const WEST_HIGH: usize = 13;

/// A chain 0 - 1 - 2 at rest, links 29.5 long, no terminal near: UAV 1 accelerates west, so
/// that the link 1 - 2 breaks (30.5) and UAV 2, which did not move, is cut off.
fn chain(connectivity: Connectivity) -> (Scenario, [usize; 3]) {
    let cfg = EnvConfig {
        n_uavs: 3,
        n_terminals: 1,
        connectivity,
        ..EnvConfig::default()
    };
    let mut sc = Scenario::seeded(cfg, 0).unwrap();
    sc.set_cost_tracking(true);
    let pos = [[100.0, 100.0], [129.5, 100.0], [159.0, 100.0]];
    sc.reset_to(&[[0.0, 0.0]], &pos, &[[0.0; 2]; 3]).unwrap();
    assert!(sc.graph().is_connected());
    (sc, [0, WEST_HIGH, 0])
}

#[test]
fn the_mover_is_charged_not_the_uav_it_cut_off() {
    let (mut sc, actions) = chain(Connectivity::None);
    let mut rewards = [0.0; 3];
    let info = sc.step(&actions, &mut rewards).unwrap();
    assert!(!info.connected);
    assert_eq!(sc.costs(), [0.0, 1.0, 0.0]);
    assert_eq!(info.charged, 1);
    // The penalty blames the cut-off UAV instead (it is outside the largest component).
    let (mut sc, actions) = chain(Connectivity::PENALTY);
    sc.step(&actions, &mut rewards).unwrap();
    assert_eq!(sc.costs(), [0.0, 1.0, 0.0]);
    assert!(rewards[2] < rewards[1] - 4.0, "{rewards:?}");
    // The shield undoes the cut-off UAV first (which changes nothing, it did not move), then
    // UAV 0 by id, and only then the mover; the step counts each kind.
    let (mut sc, actions) = chain(Connectivity::SHIELD);
    let info = sc.step(&actions, &mut rewards).unwrap();
    assert!(info.connected);
    assert_eq!(
        (info.interventions, info.undone_pivotal, info.undone_cut_off),
        (3, 1, 1)
    );
    assert_eq!(sc.costs(), [0.0, 1.0, 0.0], "charged before the undo");
    let m = sc.episode_metrics();
    assert_eq!(
        (m.interventions, m.undone_pivotal, m.undone_cut_off),
        (3, 1, 1)
    );
    // A step that keeps the swarm connected charges nobody.
    let info = sc.step(&[0, 0, 0], &mut rewards).unwrap();
    assert!(info.connected);
    assert_eq!((sc.costs(), info.charged), ([0.0; 3].as_slice(), 0));
    // Without cost tracking the step is the same but charges and sorts nothing.
    let (mut plain, _) = chain(Connectivity::SHIELD);
    plain.set_cost_tracking(false);
    let (mut tracked, _) = chain(Connectivity::SHIELD);
    let mut r2 = [0.0; 3];
    let a = plain.step(&actions, &mut rewards).unwrap();
    let b = tracked.step(&actions, &mut r2).unwrap();
    assert_eq!((rewards, plain.positions()), (r2, tracked.positions()));
    assert_eq!((a.interventions, a.undone_pivotal, a.charged), (3, 0, 0));
    assert_eq!((b.interventions, b.undone_pivotal, b.charged), (3, 1, 1));
    assert_eq!(plain.costs(), [0.0; 3]);
}

/// A tiny run without the shield, the Soft-DRGN reward and the cost on with a zero budget and
/// strong gains, so that the multiplier rises at once.
fn costly(iterations: usize, cost: ConnectivityCost) -> TrainConfig {
    let mut c = common::tiny_train(9, Arch::GcnShared, iterations);
    c.env.connectivity = Connectivity::None;
    c.env.individual_reward = IndividualReward::Exclusive;
    c.env.group_reward = GroupReward::ComponentAverage;
    c.ppo.connectivity_cost = cost;
    c
}

const STRONG: ConnectivityCost = ConnectivityCost::Pid {
    budget: 0.0,
    kp: 20.0,
    ki: 5.0,
    kd: 20.0,
};

fn train(dir: &Path, cfg: Option<TrainConfig>, iterations: Option<usize>, threads: usize) {
    train_in(dir, cfg, iterations, 2, threads, |_, _| true).unwrap();
}

fn bytes(dir: &Path, file: &str) -> Vec<u8> {
    std::fs::read(dir.join(file)).unwrap()
}

#[test]
fn a_cost_run_resumes_bit_exactly_with_its_controller_and_logs_it() {
    let (whole, split, off) = (
        common::tmp_dir("cost", "whole"),
        common::tmp_dir("cost", "split"),
        common::tmp_dir("cost", "off"),
    );
    // Split and on another thread count: the same bytes.
    train(&whole, Some(costly(4, STRONG)), None, 2);
    train(&split, Some(costly(3, STRONG)), None, 1);
    train(&split, None, Some(4), 2);
    for f in ["checkpoint.bin", "metrics.csv", "cost.csv", "curves.svg"] {
        assert_eq!(
            bytes(&whole, f),
            bytes(&split, f),
            "{f} differs after resume"
        );
    }
    let log = String::from_utf8(bytes(&whole, "cost.csv")).unwrap();
    let rows: Vec<Vec<f64>> = log
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|c| c.parse().unwrap()).collect())
        .collect();
    assert!(log.starts_with("iteration,cost_rate,lambda\n"), "{log}");
    assert_eq!(rows.len(), 4);
    // A random start breaks the swarm now and then: with a zero budget lambda is positive.
    assert!(rows.iter().any(|r| r[1] > 0.0 && r[2] > 0.0), "{log}");
    let ck: Checkpoint = checkpoint::load(&whole.join("checkpoint.bin")).unwrap();
    assert_eq!(ck.cost.lambda, rows[3][2]);
    assert_eq!(ck.cost.prev_rate, Some(rows[3][1]));
    // The shaped rewards change training; a run with the cost off writes no cost.csv.
    train(&off, Some(costly(4, ConnectivityCost::Off)), None, 2);
    assert!(!off.join("cost.csv").exists());
    assert_ne!(
        bytes(&whole, "checkpoint.bin"),
        bytes(&off, "checkpoint.bin")
    );
    // The first rollout is the same (lambda shapes the rewards of its own rollout's update,
    // and the environment's episode metrics are never shaped).
    let first = |d: &Path| {
        let log = String::from_utf8(bytes(d, "metrics.csv")).unwrap();
        let row = log.lines().nth(1).unwrap().to_string();
        row.split(',').take(6).collect::<Vec<_>>().join(",")
    };
    assert_eq!(first(&whole), first(&off));
}

#[test]
fn a_tampered_controller_state_is_refused() {
    let mut trainer = Trainer::new(costly(2, STRONG)).unwrap();
    trainer.iterate().unwrap();
    let mut ck = trainer.checkpoint();
    ck.cost.lambda = -1.0;
    let e = Trainer::from_checkpoint(ck.clone())
        .unwrap_err()
        .to_string();
    assert!(e.contains("connectivity-cost controller"), "{e}");
    ck.cost.lambda = 0.0;
    ck.cost.prev_rate = Some(f64::NAN);
    assert!(Trainer::from_checkpoint(ck).is_err());
}

#[test]
fn incompatible_settings_name_the_field() {
    let field = |f: fn(&mut TrainConfig)| {
        let mut c = costly(1, ConnectivityCost::PID);
        f(&mut c);
        match Trainer::new(c) {
            Err(sbppo::Error::Config { field, .. }) => field,
            Err(e) => panic!("unexpected {e}"),
            Ok(_) => panic!("accepted"),
        }
    };
    let conn = "ppo.connectivity_cost";
    assert_eq!(field(|c| c.env.connectivity = Connectivity::SHIELD), conn);
    assert_eq!(field(|c| c.env.connectivity = Connectivity::PENALTY), conn);
    assert_eq!(
        field(|c| c.env.action_mask = sbppo::env::ActionMask::On),
        conn
    );
    fn budget(b: f64) -> ConnectivityCost {
        ConnectivityCost::Pid {
            budget: b,
            kp: 1.0,
            ki: 1.0,
            kd: 1.0,
        }
    }
    assert_eq!(
        field(|c| c.ppo.connectivity_cost = budget(1.5)),
        "ppo.connectivity_cost.budget"
    );
    assert_eq!(
        field(|c| c.ppo.connectivity_cost = budget(-0.1)),
        "ppo.connectivity_cost.budget"
    );
}

fn sbppo(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_sbppo"))
        .args(args)
        .output()
        .expect("run sbppo")
}

/// Exits 1 for an invalid configuration, 2 for an invalid command line; one line either way.
fn fails(out: &Output, needle: &str) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(matches!(out.status.code(), Some(1 | 2)), "stderr: {err}");
    assert_eq!(err.trim_end().lines().count(), 1, "not one line: {err}");
    assert!(err.contains(needle), "`{needle}` not in: {err}");
}

#[test]
fn the_command_line_refuses_bad_cost_options_in_one_line() {
    let d = common::tmp_dir("cost", "cli");
    let out = d.join("run");
    let o = out.to_str().unwrap();
    fails(
        &sbppo(&["train", "--out", o, "--connectivity-cost", "pid"]),
        "needs env.connectivity=none",
    );
    fails(
        &sbppo(&["train", "--out", o, "--cost-budget", "0.1"]),
        "needs ppo.connectivity_cost=pid",
    );
    fails(
        &sbppo(&[
            "train",
            "--out",
            o,
            "--connectivity",
            "none",
            "--connectivity-cost",
            "pid",
            "--cost-budget",
            "2",
        ]),
        "ppo.connectivity_cost.budget",
    );
    fails(
        &sbppo(&[
            "train",
            "--out",
            o,
            "--connectivity",
            "none",
            "--action-mask",
            "on",
            "--set",
            "ppo.connectivity_cost=pid",
        ]),
        "env.action_mask=false",
    );
    fails(
        &sbppo(&["train", "--out", o, "--connectivity-cost", "lagrange"]),
        "valid: off, pid",
    );
    assert!(!out.exists(), "a refused run left a folder");
}

#[test]
fn the_cost_is_set_by_key_and_is_an_ablation_of_the_sweep() {
    use sbppo::experiment::Ablation;
    use sbppo::runs::config::{Setting, apply};
    let sets: Vec<Setting> = [
        "env.connectivity=none",
        "ppo.connectivity_cost=pid",
        "ppo.connectivity_cost.budget=0.02",
        "ppo.connectivity_cost.kd=0",
    ]
    .iter()
    .map(|s| s.parse().unwrap())
    .collect();
    let c = apply(&TrainConfig::default(), &sets).unwrap();
    c.validate().unwrap();
    assert_eq!(
        c.ppo.connectivity_cost,
        ConnectivityCost::Pid {
            budget: 0.02,
            kp: 20.0,
            ki: 5.0,
            kd: 0.0
        }
    );
    // The JSON of config.json names the variant with its parameters and reads back.
    let json = sbppo::runs::config::to_json(&c);
    assert!(
        json.contains("\"connectivity_cost\": {\n      \"pid\": {"),
        "{json}"
    );
    let variants = Ablation::Cost.variants(&TrainConfig::default());
    let labels: Vec<&str> = variants.iter().map(|(l, _)| l.as_str()).collect();
    assert_eq!(labels, ["connectivity-none", "cost-pid"]);
    for (label, cfg) in &variants {
        cfg.validate().unwrap_or_else(|e| panic!("{label}: {e}"));
        assert_eq!(cfg.env.connectivity, Connectivity::None);
    }
    assert!(variants[1].1.ppo.connectivity_cost.is_on());
    assert!(!variants[0].1.ppo.connectivity_cost.is_on());
}
