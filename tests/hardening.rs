//! A hostile user's run directory: every state a start can be killed in, two processes on one
//! directory, a process killed at many instants, non-finite checkpoints and divergence, and
//! another run's checkpoint dropped into a run. Run in release mode.

mod common;

use sbppo::Error;
use sbppo::checkpoint;
use sbppo::nn::Arch;
use sbppo::ppo::{Checkpoint, TrainConfig};
use sbppo::runs::{RunFiles, train_in};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn cfg() -> TrainConfig {
    common::tiny_train(3, Arch::GcnShared, 3)
}

/// The files that must come out byte-identical (timing.csv holds wall times).
const SAME: [&str; 3] = ["metrics.csv", "checkpoint.bin", "curves.svg"];

fn train(dir: &Path, start: Option<TrainConfig>) -> sbppo::Result<()> {
    train_in(dir, start, None, 1, 1, |_, _| true).map(|_| ())
}

fn assert_same(dir: &Path, reference: &Path, what: &str) {
    for f in SAME {
        assert_eq!(
            std::fs::read(dir.join(f)).unwrap_or_default(),
            std::fs::read(reference.join(f)).unwrap(),
            "{what}: {f} differs from the uninterrupted run"
        );
    }
}

fn reference(name: &str) -> PathBuf {
    let r = common::tmp_dir("hard", name);
    train(&r, Some(cfg())).unwrap();
    r
}

#[test]
fn every_state_of_a_fresh_start_restarts_or_resumes_to_the_same_bytes() {
    let r = reference("ref-states");
    let files = RunFiles::new(&r);
    let header = std::fs::read_to_string(files.metrics())
        .unwrap()
        .lines()
        .next()
        .unwrap()
        .to_string();
    let ck0 = sbppo::ppo::Trainer::new(cfg()).unwrap().checkpoint();
    type Setup = Box<dyn Fn(&Path)>;
    let write = |name: &'static str, bytes: Vec<u8>| -> Setup {
        Box::new(move |d: &Path| std::fs::write(d.join(name), &bytes).unwrap())
    };
    let states: Vec<(&str, Vec<Setup>, bool)> = vec![
        ("no files", vec![], false),
        (
            "metrics header only",
            vec![write("metrics.csv", format!("{header}\n").into_bytes())],
            false,
        ),
        (
            "metrics rows without checkpoint",
            vec![
                write("metrics.csv", std::fs::read(files.metrics()).unwrap()),
                write("timing.csv", std::fs::read(files.timing()).unwrap()),
            ],
            false,
        ),
        (
            "temp files only",
            vec![
                write(".checkpoint.bin.tmp4194301", b"half a checkpoint".to_vec()),
                write(".metrics.csv.tmp77", b"iteration,agent".to_vec()),
            ],
            false,
        ),
        (
            "first checkpoint without logs",
            vec![write("checkpoint.bin", checkpoint::encode(&ck0).unwrap())],
            true,
        ),
        (
            "first checkpoint, metrics header, half-written timing header",
            vec![
                write("checkpoint.bin", checkpoint::encode(&ck0).unwrap()),
                write("metrics.csv", format!("{header}\n").into_bytes()),
                write(".timing.csv.tmp12", b"iter".to_vec()),
            ],
            true,
        ),
    ];
    for (k, (what, setup, resume)) in states.into_iter().enumerate() {
        let d = common::tmp_dir("hard", &format!("state-{k}"));
        std::fs::create_dir_all(&d).unwrap();
        for s in &setup {
            s(&d);
        }
        if resume {
            train(&d, None).unwrap();
        } else {
            // Nothing to resume, and the message says so; a fresh start takes the directory.
            let e = train(&d, None).unwrap_err().to_string();
            assert!(e.contains("holds no run to resume"), "{what}: {e}");
            train(&d, Some(cfg())).unwrap();
        }
        assert_same(&d, &r, what);
        let leftovers: Vec<String> = std::fs::read_dir(&d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.contains(".tmp"))
            .collect();
        assert!(
            leftovers.is_empty(),
            "{what}: temp files left: {leftovers:?}"
        );
    }
}

#[test]
fn another_runs_checkpoint_is_not_resumed_into_this_log() {
    let a = common::tmp_dir("hard", "mix-a");
    let b = common::tmp_dir("hard", "mix-b");
    let mut other = cfg();
    other.seed = 4;
    train_in(&a, Some(cfg()), Some(3), 2, 1, |_, l| l.iteration < 2).unwrap();
    train_in(&b, Some(other), Some(3), 2, 1, |_, l| l.iteration < 2).unwrap();
    std::fs::copy(
        RunFiles::new(&b).checkpoint(),
        RunFiles::new(&a).checkpoint(),
    )
    .unwrap();
    let before = std::fs::read(RunFiles::new(&a).metrics()).unwrap();
    let e = train(&a, None).unwrap_err().to_string();
    assert!(e.contains("not the log of checkpoint.bin"), "{e}");
    assert_eq!(std::fs::read(RunFiles::new(&a).metrics()).unwrap(), before);
}

/// A run directory stopped at iteration 2 of 4, with its checkpoint.
fn stopped_at_2_of_4(name: &str) -> (PathBuf, Checkpoint) {
    let d = common::tmp_dir("hard", name);
    let mut c = cfg();
    c.ppo.iterations = 4;
    train_in(&d, Some(c), None, 2, 1, |_, l| l.iteration < 2).unwrap();
    let ck = checkpoint::load(&RunFiles::new(&d).checkpoint()).unwrap();
    (d, ck)
}

#[test]
fn non_finite_checkpoints_are_refused_and_divergence_keeps_the_last_checkpoint() {
    let (d, good) = stopped_at_2_of_4("nan");
    let files = RunFiles::new(&d);
    assert_eq!(good.iteration, 2);
    let model = good.model().unwrap();
    let tensor = |name: &str| model.layout().find(name).unwrap().range();

    // NaN anywhere in the state is refused when the checkpoint is used.
    let mut bad = good.clone();
    bad.params[tensor("critic.head.0.weight").start + 5] = f32::NAN;
    let e = bad.model().unwrap_err().to_string();
    assert!(
        e.contains("non-finite parameters in critic.head.0.weight"),
        "{e}"
    );
    let mut bad = good.clone();
    bad.adam.v[3] = f32::INFINITY;
    assert!(bad.model().unwrap_err().to_string().contains("Adam second"));
    let path = d.join("nan.bin");
    checkpoint::save(&path, &bad).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_sbppo"))
        .args([
            "eval",
            "--checkpoint",
            path.to_str().unwrap(),
            "--episodes",
            "1",
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("non-finite"));

    // Finite but extreme logits: the entropy of a probability that underflows to 0 is NaN at
    // the first update. The run stops, naming the first tensor with a non-finite gradient,
    // and the checkpoint of iteration 2 and its two metrics rows stay as they were.
    let mut extreme = good.clone();
    let bias = tensor("actor.head.1.bias");
    extreme.params[bias.start] = f32::MAX;
    extreme.params[bias.start + 1] = -f32::MAX;
    checkpoint::save(&files.checkpoint(), &extreme).unwrap();
    let saved = std::fs::read(files.checkpoint()).unwrap();
    let e = train(&d, None).unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, Error::Diverged(_)), "{msg}");
    assert!(
        msg.contains("iteration 3") && msg.contains("non-finite gradient of the actor loss"),
        "{msg}"
    );
    assert!(
        model
            .layout()
            .tensors()
            .iter()
            .any(|t| msg.contains(&t.name)),
        "no tensor named: {msg}"
    );
    assert_eq!(std::fs::read(files.checkpoint()).unwrap(), saved);
    let rows = std::fs::read_to_string(files.metrics())
        .unwrap()
        .lines()
        .count()
        - 1;
    assert!(rows <= 2, "{rows} metrics rows after a failed iteration 3");
}

fn sbppo() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_sbppo"));
    c.stdout(Stdio::null()).stderr(Stdio::piped());
    c
}

fn wait_for(path: &Path, limit: Duration) {
    let t = Instant::now();
    while !path.exists() {
        assert!(t.elapsed() < limit, "{} never appeared", path.display());
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn a_second_process_on_a_run_directory_is_refused_and_a_killed_ones_lock_does_not_block() {
    let d = common::tmp_dir("hard", "lock");
    let ds = d.to_str().unwrap();
    let mut first = sbppo()
        .args(["train", "--out", ds, "--iterations", "12", "--threads", "1"])
        .spawn()
        .unwrap();
    wait_for(&RunFiles::new(&d).checkpoint(), Duration::from_secs(30));
    let mut refused = 0;
    for args in [
        vec!["train", "--resume", ds, "--iterations", "12"],
        vec!["train", "--out", ds, "--iterations", "12"],
    ] {
        let out = sbppo().args(&args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        if first.try_wait().unwrap().is_none() {
            assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
            assert!(err.contains("being trained by another process"), "{err}");
            refused += 1;
        }
    }
    assert!(
        refused > 0,
        "the first run ended before a second process tried"
    );
    first.kill().unwrap();
    first.wait().unwrap();
    // The killed process's lock is gone with it: the run resumes and ends whole.
    let out = sbppo()
        .args(["train", "--resume", ds, "--iterations", "12"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(RunFiles::new(&d).metrics()).unwrap();
    let iterations: Vec<&str> = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap())
        .collect();
    let want: Vec<String> = (1..=12).map(|i| i.to_string()).collect();
    assert_eq!(iterations, want, "each iteration exactly once");
}

#[test]
fn two_identical_sweeps_at_once_train_each_run_once() {
    let d = common::tmp_dir("hard", "sweeps");
    let args = [
        "experiment",
        "--seeds",
        "2",
        "--iterations",
        "3",
        "--arch",
        "gcn-shared",
        "--workers",
        "1",
        "--out",
        d.to_str().unwrap(),
    ];
    let a = sbppo().args(args).stdout(Stdio::piped()).spawn().unwrap();
    let b = sbppo().args(args).stdout(Stdio::piped()).spawn().unwrap();
    for p in [a, b] {
        let out = p.wait_with_output().unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    for seed in 0..2 {
        let m = d.join(format!("gcn-shared/seed-{seed}/metrics.csv"));
        let rows = std::fs::read_to_string(&m).unwrap().lines().count() - 1;
        assert_eq!(rows, 3, "{}", m.display());
    }
    // A rerun finds both finished.
    let out = sbppo().args(args).stdout(Stdio::piped()).output().unwrap();
    assert!(String::from_utf8_lossy(&out.stdout).contains("skipped: 2"));
}

#[test]
fn a_run_killed_at_any_instant_resumes_to_the_uninterrupted_bytes() {
    let args = |dir: &str, how: &str| {
        vec![
            "train".to_string(),
            how.to_string(),
            dir.to_string(),
            "--iterations".into(),
            "4".into(),
            "--checkpoint-every".into(),
            "1".into(),
            "--threads".into(),
            "1".into(),
            "--seed".into(),
            "5".into(),
        ]
    };
    let r = common::tmp_dir("hard", "kill-ref");
    let rs = r.to_str().unwrap();
    assert!(sbppo().args(args(rs, "--out")).status().unwrap().success());
    let d = common::tmp_dir("hard", "kill");
    let ds = d.to_str().unwrap().to_string();
    // Kills early and late in a fresh start, then while resuming (each cycle continues the
    // same directory): start-up, first checkpoint, first logs, mid-iteration.
    let delays_ms = [
        0, 2, 5, 10, 20, 30, 45, 60, 80, 100, 130, 160, 200, 260, 330, 420,
    ];
    let mut kills = 0;
    for ms in delays_ms {
        let how = if RunFiles::new(&d).checkpoint().exists() {
            "--resume"
        } else {
            "--out"
        };
        let mut child = sbppo().args(args(&ds, how)).spawn().unwrap();
        std::thread::sleep(Duration::from_millis(ms));
        if child.try_wait().unwrap().is_none() {
            child.kill().unwrap();
            kills += 1;
        }
        child.wait().unwrap();
    }
    assert!(kills >= 8, "only {kills} kills landed");
    let how = if RunFiles::new(&d).checkpoint().exists() {
        "--resume"
    } else {
        "--out"
    };
    let out = sbppo().args(args(&ds, how)).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_same(&d, &r, "after the kills");
}

#[test]
fn resuming_what_is_not_a_run_says_so_in_one_line() {
    let empty = common::tmp_dir("hard", "empty");
    std::fs::create_dir_all(&empty).unwrap();
    let missing = common::tmp_dir("hard", "missing");
    // A missing path is invalid input (exit 2), named before anything runs.
    let gone = format!("{} does not exist", missing.display());
    for (dir, code, needle) in [
        (&empty, 1, "holds no run to resume"),
        (&missing, 2, gone.as_str()),
    ] {
        let out = sbppo()
            .args(["train", "--resume", dir.to_str().unwrap()])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(code), "{err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{err}");
        assert!(err.contains(needle) && !err.contains("os error"), "{err}");
    }
}

#[test]
fn a_crafted_config_that_implies_huge_buffers_is_refused_in_one_line() {
    let mut c = cfg();
    c.env.episode_length = 1_000_000;
    let e = c.validate().unwrap_err().to_string();
    assert!(e.contains("bytes of rollout buffer"), "{e}");
    let mut c = cfg();
    c.env.n_terminals = 10_000_000;
    let e = c.validate().unwrap_err().to_string();
    assert!(e.contains("terminal"), "{e}");
    let mut c = cfg();
    c.env.n_uavs = 4_000;
    c.env.scenarios = 100;
    c.env.min_separation = 0.01;
    let e = c.validate().unwrap_err().to_string();
    assert!(e.contains("values per step"), "{e}");
    // The same through a checkpoint from elsewhere: refused before anything is allocated.
    let d = common::tmp_dir("hard", "crafted");
    train_in(&d, Some(cfg()), None, 1, 1, |_, l| l.iteration < 1).unwrap();
    let path = RunFiles::new(&d).checkpoint();
    let mut ck: Checkpoint = checkpoint::load(&path).unwrap();
    ck.config.env.episode_length = 1_000_000;
    checkpoint::save(&path, &ck).unwrap();
    for args in [
        vec!["train", "--resume", d.to_str().unwrap()],
        vec![
            "eval",
            "--checkpoint",
            path.to_str().unwrap(),
            "--episodes",
            "1",
        ],
    ] {
        let out = sbppo().args(&args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{err}");
        assert!(err.contains("rollout buffer"), "{err}");
    }
}

/// The golden fixture with `edit` applied to its text, re-read and replayed; with `fix` the
/// digest line is recomputed, as a deliberate tamperer would.
fn tampered(edit: impl Fn(&str) -> String, fix: bool) -> sbppo::Result<sbppo::trace::ReplayReport> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/golden_trace.csv");
    let text = std::fs::read_to_string(path).unwrap();
    let mut t = edit(&text);
    assert_ne!(t, text, "the edit changed nothing");
    if fix {
        let body_end = t.trim_end().rfind('\n').unwrap() + 1;
        let body = t[..body_end].to_string();
        t = format!(
            "{body}{}{:016x}\n",
            sbppo::trace::DIGEST,
            checkpoint::fnv1a(body.as_bytes())
        );
    }
    sbppo::trace::Trace::from_csv(t.as_bytes()).and_then(|t| t.replay())
}

#[test]
fn replay_refuses_every_tampering_and_names_the_value() {
    let header = |key: &'static str, value: &'static str| {
        move |t: &str| {
            t.lines()
                .map(|l| match l.strip_prefix(&format!("# {key}=")) {
                    Some(_) => format!("# {key}={value}\n"),
                    None => format!("{l}\n"),
                })
                .collect::<String>()
        }
    };
    // A terminal moved by a hair (terminal 7 lies in a corner no UAV of the fixture reaches).
    let moved = |t: &str| {
        t.replacen(
            "terminal,0,7,,190.37634152974442",
            "terminal,0,7,,190.375",
            1,
        )
    };
    type Edit = Box<dyn Fn(&str) -> String>;
    let cases: Vec<(&str, Edit, &str)> = vec![
        (
            "moved terminal",
            Box::new(moved),
            "terminal 7 x is 190.375 in the trace",
        ),
        (
            "meta.seed",
            Box::new(header("meta.seed", "8")),
            "re-derived from seed 8",
        ),
        (
            "env.min_separation",
            Box::new(header("env.min_separation", "5")),
            "step 0",
        ),
        (
            "env.sensed_terminals",
            Box::new(header("env.sensed_terminals", "11")),
            "observations' digest",
        ),
        (
            "env.uav_slots",
            Box::new(header("env.uav_slots", "8")),
            "observations' digest",
        ),
        (
            "env.scenarios",
            Box::new(header("env.scenarios", "6")),
            "edited after it was written",
        ),
    ];
    for (what, edit, needle) in &cases {
        for fix in [false, true] {
            let result = tampered(edit, fix);
            // With the digest recomputed, an edit that changes nothing in the episode (the
            // number of parallel scenarios of a training run) is the one thing left
            // undetectable: the episode does follow from the edited header too.
            if fix && *what == "env.scenarios" {
                assert!(result.is_ok());
                continue;
            }
            let e = result.unwrap_err();
            let msg = e.to_string();
            assert!(
                matches!(e, Error::ReplayMismatch { .. }) && msg.contains(needle),
                "{what} (digest fixed: {fix}): {msg}"
            );
        }
    }
}

#[test]
fn a_failed_sweep_run_is_a_run_failure_not_an_argument_error() {
    // A run directory that cannot be created (a file is in its way), like a full disk: exit
    // 1 with an honest label, and the other runs of the sweep still train.
    let d = common::tmp_dir("hard", "sweep-fail");
    std::fs::create_dir_all(d.join("gcn-shared")).unwrap();
    std::fs::write(d.join("gcn-shared/seed-0"), b"in the way").unwrap();
    let out = sbppo()
        .args([
            "experiment",
            "--seeds",
            "2",
            "--iterations",
            "1",
            "--arch",
            "gcn-shared",
            "--workers",
            "1",
            "--out",
            d.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("run: 1 run(s) failed") && !err.contains("invalid argument"),
        "{err}"
    );
    assert!(
        RunFiles::new(&d.join("gcn-shared/seed-1"))
            .checkpoint()
            .exists()
    );
}

/// `ck`'s file as the format-4 build wrote it: the same payload without its last field, the
/// training arithmetic (one varint byte), under version 4.
fn as_format_4(ck: &Checkpoint) -> Vec<u8> {
    let v5 = checkpoint::encode(ck).unwrap();
    let header = 8 + 4 + 8;
    let payload = &v5[header..v5.len() - 8];
    assert_eq!(*payload.last().unwrap() as u32, ck.numerics);
    let payload = &payload[..payload.len() - 1];
    let mut b = Vec::new();
    b.extend_from_slice(checkpoint::MAGIC);
    b.extend_from_slice(&4u32.to_le_bytes());
    b.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    b.extend_from_slice(payload);
    b.extend_from_slice(&checkpoint::fnv1a(payload).to_le_bytes());
    b
}

#[test]
fn a_run_of_other_training_arithmetic_is_read_but_not_resumed() {
    let (d, now) = stopped_at_2_of_4("numerics");
    let files = RunFiles::new(&d);
    assert_eq!(now.numerics, sbppo::ppo::NUMERICS);
    // A checkpoint of format 4 (every build before the arithmetic was recorded) reads as
    // arithmetic 1, every other field as it was.
    std::fs::write(files.checkpoint(), as_format_4(&now)).unwrap();
    let old: Checkpoint = checkpoint::load(&files.checkpoint()).unwrap();
    assert_eq!(old.numerics, 1);
    assert_eq!(
        Checkpoint {
            numerics: now.numerics,
            ..old.clone()
        },
        now
    );
    old.model().unwrap();
    let (ck_before, log_before) = (
        std::fs::read(files.checkpoint()).unwrap(),
        std::fs::read(files.metrics()).unwrap(),
    );
    // Resuming it is refused in one line naming both arithmetics, through the library and the
    // CLI, and nothing is written.
    let e = train(&d, None).unwrap_err().to_string();
    assert!(
        e.contains("training arithmetic 1") && e.contains("checkpoint.bin"),
        "{e}"
    );
    let out = sbppo()
        .args([
            "train",
            "--resume",
            d.to_str().unwrap(),
            "--iterations",
            "4",
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    let this = format!("this build's is {}", sbppo::ppo::NUMERICS);
    assert!(
        err.contains("training arithmetic 1") && err.contains(&this),
        "{err}"
    );
    assert_eq!(std::fs::read(files.checkpoint()).unwrap(), ck_before);
    assert_eq!(std::fs::read(files.metrics()).unwrap(), log_before);
    // `show` says which arithmetic trained it, and offers no resume.
    let out = Command::new(env!("CARGO_BIN_EXE_sbppo"))
        .args(["show", d.to_str().unwrap()])
        .output()
        .unwrap();
    let shown = String::from_utf8_lossy(&out.stdout);
    assert!(
        shown.contains("training arithmetic: 1 (this build's is"),
        "{shown}"
    );
    assert!(!shown.contains("continue:"), "{shown}");
    // Evaluating it is not training it: eval reads it as it is.
    let out = Command::new(env!("CARGO_BIN_EXE_sbppo"))
        .args([
            "eval",
            "--checkpoint",
            files.checkpoint().to_str().unwrap(),
            "--episodes",
            "1",
        ])
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
