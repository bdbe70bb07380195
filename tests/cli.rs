//! The command line as a user meets it: `name: value` output, and bad input that ends in one
//! line on stderr, a non-zero exit and nothing overwritten.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn sbppo(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_sbppo"))
        .args(args)
        .output()
        .expect("run sbppo")
}

fn tmp(name: &str) -> PathBuf {
    let d = common::tmp_dir("cli", name);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Asserts a failure with exit `code` and a single stderr line containing `needle`.
fn fails(out: &Output, code: i32, needle: &str) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(code), "stderr: {err}");
    assert_eq!(err.trim_end().lines().count(), 1, "not one line: {err}");
    assert!(err.contains(needle), "`{needle}` not in: {err}");
    assert!(!err.contains("panicked"), "{err}");
}

fn stdout(out: &Output) -> String {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout.clone()).unwrap()
}

fn value(text: &str, name: &str) -> f64 {
    text.lines()
        .find_map(|l| l.strip_prefix(&format!("{name}: ")))
        .unwrap_or_else(|| panic!("no `{name}` in {text}"))
        .parse()
        .unwrap()
}

#[test]
fn rollout_prints_one_metric_per_line_and_its_trace_replays_and_renders() {
    let d = tmp("rollout");
    let trace = d.join("t.csv");
    let out = stdout(&sbppo(&[
        "rollout",
        "--policy",
        "heuristic",
        "--seed",
        "3",
        "--episodes",
        "2",
        "--trace",
        trace.to_str().unwrap(),
    ]));
    for name in ["reward", "coverage", "energy", "connectivity"] {
        value(&out, name);
    }
    assert!(value(&out, "connectivity") >= 0.95);
    let r = stdout(&sbppo(&["replay", "--trace", trace.to_str().unwrap()]));
    assert!(r.starts_with("replay matches: 100 steps"), "{r}");
    let svg = d.join("s.svg");
    stdout(&sbppo(&[
        "render",
        "--trace",
        trace.to_str().unwrap(),
        "--out",
        svg.to_str().unwrap(),
        "--step",
        "40",
    ]));
    assert!(std::fs::read_to_string(&svg).unwrap().starts_with("<svg"));
    let out = stdout(&sbppo(&[
        "rollout",
        "--policy",
        "random",
        "--connectivity",
        "shield",
        "--episodes",
        "1",
    ]));
    assert_eq!(value(&out, "connectivity"), 1.0);
    assert!(value(&out, "shield_interventions") > 0.0);
}

#[test]
fn bad_arguments_are_one_line_with_exit_2() {
    let exp = |extra: &'static [&'static str]| {
        let mut v = vec![
            "experiment",
            "--seeds",
            "1",
            "--iterations",
            "1",
            "--out",
            "x",
        ];
        v.extend_from_slice(extra);
        v
    };
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec!["rollout", "--policy", "greedy"],
            "valid: heuristic, hover, random",
        ),
        (
            vec!["rollout", "--policy", "random", "--episodes", "0"],
            "0 is not in 1..",
        ),
        (
            vec!["rollout", "--policy", "random", "--seed", "-1"],
            "'-1'",
        ),
        (
            vec!["rollout", "--policy", "random", "--connectivity", "tether"],
            "valid: penalty, shield, none",
        ),
        (
            vec!["rollout", "--policy", "random", "--terminals", "grid"],
            "valid: uniform, clustered",
        ),
        (
            vec!["rollout", "--policy", "random", "--undo-penalty", "1"],
            "needs --connectivity shield",
        ),
        (
            vec!["rollout", "--policy", "random", "--penalty-weight=-3"],
            "--penalty-weight",
        ),
        (vec!["rollout"], "--policy"),
        (vec!["frobnicate"], "frobnicate"),
        (
            vec!["train", "--arch", "gcn", "--out", "x"],
            "valid: mlp-individual, mlp-global, mlp-shared, gcn-individual, gcn-global, gcn-shared",
        ),
        (
            vec!["train", "--routing", "sideways", "--out", "x"],
            "valid: critic, both, actor",
        ),
        (
            vec!["train", "--iterations", "0", "--out", "x"],
            "--iterations",
        ),
        (
            vec!["train", "--iterations=-4", "--out", "x"],
            "--iterations",
        ),
        (
            vec!["train", "--value-norm", "maybe", "--out", "x"],
            "not on or off",
        ),
        (vec!["train"], "--out"),
        (
            vec!["eval", "--checkpoint", "x", "--episodes", "0"],
            "--episodes",
        ),
        (
            vec![
                "experiment",
                "--seeds",
                "0",
                "--iterations",
                "1",
                "--out",
                "x",
            ],
            "--seeds",
        ),
        (exp(&["--shard", "3/2"]), "I/K"),
        (exp(&["--shard", "0/2"]), "I/K"),
        (exp(&["--shard", "one/two"]), "I/K"),
        (
            exp(&["--arch", "gcn-shared,cnn"]),
            "unknown architecture `cnn`",
        ),
        (exp(&["--ablations", "dropout"]), "unknown ablation"),
        (vec!["bench", "gpu"], "gpu"),
    ];
    for (args, needle) in cases {
        fails(&sbppo(&args), 2, needle);
    }
    assert!(
        !Path::new("x").exists(),
        "a refused command wrote its output"
    );
}

#[test]
fn bad_traces_are_one_line_with_exit_1() {
    let d = tmp("traces");
    let good = d.join("good.csv");
    stdout(&sbppo(&[
        "rollout",
        "--policy",
        "random",
        "--episodes",
        "1",
        "--trace",
        good.to_str().unwrap(),
    ]));
    let text = std::fs::read_to_string(&good).unwrap();
    let write = |name: &str, body: &str| {
        let p = d.join(name);
        std::fs::write(&p, body).unwrap();
        p
    };
    let replay = |p: &Path| sbppo(&["replay", "--trace", p.to_str().unwrap()]);
    fails(&replay(&d.join("missing.csv")), 1, "missing.csv");
    fails(&replay(&write("empty.csv", "")), 1, "empty");
    fails(
        &replay(&write("cut.csv", &text[..text.len() * 2 / 3])),
        1,
        "truncated",
    );
    // Edit one UAV's x at a step in the middle: replay names that step.
    let lines: Vec<&str> = text.lines().collect();
    let at = lines
        .iter()
        .position(|l| l.starts_with("uav,50,3,"))
        .unwrap();
    let mut cells: Vec<String> = lines[at].split(',').map(String::from).collect();
    let x: f64 = cells[4].parse().unwrap();
    cells[4] = format!("{}", (x + 0.5).min(199.0));
    let mut edited: Vec<String> = lines.iter().map(|l| l.to_string()).collect();
    edited[at] = cells.join(",");
    let p = write("edited.csv", &(edited.join("\n") + "\n"));
    fails(&replay(&p), 1, "step 50");
    fails(
        &replay(&write("junk.csv", "\u{0}\u{1}garbage,,,\n")),
        1,
        "trace",
    );
    let svg = d.join("out.svg");
    fails(
        &sbppo(&[
            "render",
            "--trace",
            good.to_str().unwrap(),
            "--out",
            svg.to_str().unwrap(),
            "--step",
            "101",
        ]),
        2,
        "valid steps",
    );
    assert!(!svg.exists());
}

#[test]
fn train_eval_resume_and_checkpoint_faults() {
    let d = tmp("train");
    let run = d.join("run");
    let r = run.to_str().unwrap();
    let out = stdout(&sbppo(&[
        "train",
        "--arch",
        "gcn-shared",
        "--seed",
        "1",
        "--iterations",
        "2",
        "--out",
        r,
    ]));
    assert!(out.contains("iterations: 2"), "{out}");
    for f in ["metrics.csv", "timing.csv", "checkpoint.bin", "curves.svg"] {
        assert!(run.join(f).exists(), "{f}");
    }
    let ck = run.join("checkpoint.bin");
    let before = std::fs::read(&ck).unwrap();
    // A finished run is never overwritten without --resume.
    fails(
        &sbppo(&["train", "--iterations", "2", "--out", r]),
        1,
        "already holds a finished run",
    );
    assert_eq!(std::fs::read(&ck).unwrap(), before);
    // Resuming cannot change what the run is.
    fails(
        &sbppo(&[
            "train",
            "--resume",
            r,
            "--arch",
            "mlp-global",
            "--iterations",
            "3",
        ]),
        2,
        "--arch mlp-global differs from the resumed run's gcn-shared",
    );
    fails(
        &sbppo(&[
            "train",
            "--resume",
            r,
            "--terminals",
            "clustered",
            "--iterations",
            "3",
        ]),
        2,
        "scenario options differ",
    );
    assert_eq!(std::fs::read(&ck).unwrap(), before);
    let out = stdout(&sbppo(&[
        "eval",
        "--checkpoint",
        ck.to_str().unwrap(),
        "--episodes",
        "2",
        "--seed",
        "4",
    ]));
    for p in ["learned", "heuristic", "hover", "random"] {
        for m in ["reward", "coverage", "energy", "connectivity"] {
            value(&out, &format!("{p}.{m}"));
        }
    }
    // Checkpoint faults, each named.
    let bad = |name: &str, bytes: &[u8]| {
        let p = d.join(name);
        std::fs::write(&p, bytes).unwrap();
        sbppo(&[
            "eval",
            "--checkpoint",
            p.to_str().unwrap(),
            "--episodes",
            "1",
        ])
    };
    fails(
        &bad("text.bin", b"just some text"),
        1,
        "not an sbppo checkpoint",
    );
    fails(&bad("cut.bin", &before[..before.len() / 2]), 1, "truncated");
    let mut flipped = before.clone();
    flipped[before.len() / 2] ^= 0x10;
    fails(&bad("flip.bin", &flipped), 1, "checksum mismatch");
    let mut v9 = before.clone();
    v9[8] = 9;
    fails(&bad("v9.bin", &v9), 1, "format version 9");
    fails(
        &sbppo(&["eval", "--checkpoint", "/dev/zero", "--episodes", "1"]),
        1,
        "not a regular file",
    );
    fails(
        &sbppo(&["eval", "--checkpoint", d.join("nope.bin").to_str().unwrap()]),
        1,
        "nope.bin",
    );
    // Resume to 3 and roll the learned policy out into a trace that replays.
    let out = stdout(&sbppo(&["train", "--resume", r, "--iterations", "3"]));
    assert!(out.contains("iterations: 3"), "{out}");
    let trace = d.join("learned.csv");
    stdout(&sbppo(&[
        "rollout",
        "--checkpoint",
        ck.to_str().unwrap(),
        "--episodes",
        "1",
        "--trace",
        trace.to_str().unwrap(),
    ]));
    stdout(&sbppo(&["replay", "--trace", trace.to_str().unwrap()]));
    fails(
        &sbppo(&[
            "rollout",
            "--checkpoint",
            ck.to_str().unwrap(),
            "--terminals",
            "clustered",
        ]),
        2,
        "come from the checkpoint",
    );
}

#[test]
fn report_of_an_empty_or_foreign_directory_is_one_line() {
    let d = tmp("report");
    fails(
        &sbppo(&["report", d.to_str().unwrap()]),
        1,
        "holds no sweep",
    );
    std::fs::write(d.join("plan.csv"), "something else\n").unwrap();
    fails(&sbppo(&["report", d.to_str().unwrap()]), 1, "not a plan");
}

#[test]
fn export_writes_the_actor_and_refuses_bad_input_whole() {
    let d = tmp("export");
    let run = d.join("run");
    let r = run.to_str().unwrap();
    stdout(&sbppo(&[
        "train",
        "--arch",
        "gcn-individual",
        "--seed",
        "2",
        "--iterations",
        "1",
        "--out",
        r,
    ]));
    let out = d.join("onboard");
    let o = out.to_str().unwrap();
    let text = stdout(&sbppo(&["export", "--checkpoint", r, "--out", o]));
    assert!(text.contains("arch: gcn-individual"), "{text}");
    let blob = std::fs::read(out.join("actor.bin")).unwrap();
    assert_eq!(value(&text, "blob_bytes"), blob.len() as f64);
    let actor = sbppo_actor::Actor::new(&blob).unwrap();
    let header = std::fs::read_to_string(out.join("actor.h")).unwrap();
    let sum = format!("0x{:016x}", actor.header().checksum);
    assert!(text.contains(&format!("checksum: {sum}")), "{text}");
    assert!(header.contains(&format!("SBPPO_ACTOR_CHECKSUM {sum}ull")));
    // The checkpoint file itself gives the same blob.
    let again = d.join("again");
    let ck = run.join("checkpoint.bin");
    stdout(&sbppo(&[
        "export",
        "--checkpoint",
        ck.to_str().unwrap(),
        "--out",
        again.to_str().unwrap(),
    ]));
    assert_eq!(std::fs::read(again.join("actor.bin")).unwrap(), blob);
    // Bad input: one line, and neither a new directory nor a changed file.
    let export = |from: &Path, to: &Path| {
        sbppo(&[
            "export",
            "--checkpoint",
            from.to_str().unwrap(),
            "--out",
            to.to_str().unwrap(),
        ])
    };
    let fresh = d.join("fresh");
    fails(&export(&d.join("nope.bin"), &fresh), 1, "nope.bin");
    let mut flipped = std::fs::read(&ck).unwrap();
    let mid = flipped.len() / 2;
    flipped[mid] ^= 0x08;
    let bad = d.join("flipped.bin");
    std::fs::write(&bad, &flipped).unwrap();
    fails(&export(&bad, &fresh), 1, "checksum mismatch");
    fails(&export(&bad, &out), 1, "checksum mismatch");
    assert!(!fresh.exists());
    assert_eq!(std::fs::read(out.join("actor.bin")).unwrap(), blob);
    let file = d.join("a-file");
    std::fs::write(&file, b"keep").unwrap();
    fails(&export(&ck, &file), 1, "a-file");
    assert_eq!(std::fs::read(&file).unwrap(), b"keep");
    fails(&sbppo(&["export", "--checkpoint", r]), 2, "--out");
}
