//! The command line as a user meets it: `name: value` output, and bad input that ends in one
//! line on stderr, a non-zero exit and nothing overwritten.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The binary under test, as the tests invoke it (and so as its hints name it).
const BIN: &str = env!("CARGO_BIN_EXE_sbppo");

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
    // The shield's undone moves, as eval names them: their share, and their count.
    assert!(value(&out, "undone_moves") > 0.0);
    let share = value(&out, "undone");
    assert!(share > 0.0 && share < 1.0, "{out}");
}

/// `rollout --trace-all DIR` records every episode as `DIR/episode-K.csv`, each the trace of
/// that episode (`meta.episode=K`, its own map), each replaying; the first is the file
/// `--trace` writes. `--trace` and `--trace-all` together are refused.
#[test]
fn rollout_trace_all_records_every_episode() {
    let d = tmp("trace-all");
    let dir = d.join("traces");
    let args = [
        "rollout",
        "--policy",
        "random",
        "--seed",
        "4",
        "--episodes",
        "3",
    ];
    let out = stdout(&sbppo(
        &[&args[..], &["--trace-all", dir.to_str().unwrap()]].concat(),
    ));
    assert!(out.contains("traces: "), "{out}");
    let first = d.join("first.csv");
    stdout(&sbppo(
        &[&args[..], &["--trace", first.to_str().unwrap()]].concat(),
    ));
    let mut files: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    files.sort();
    assert_eq!(files, ["episode-0.csv", "episode-1.csv", "episode-2.csv"]);
    let mut terminals = Vec::new();
    for (k, f) in files.iter().enumerate() {
        let path = dir.join(f);
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.contains(&format!("\n# meta.episode={k}\n")), "{f}");
        let r = stdout(&sbppo(&["replay", "--trace", path.to_str().unwrap()]));
        assert!(r.starts_with("replay matches: 100 steps"), "{f}: {r}");
        terminals.push(
            text.lines()
                .find(|l| l.starts_with("terminal,0,0,"))
                .map(String::from),
        );
    }
    assert!(terminals[0] != terminals[1] && terminals[1] != terminals[2]);
    assert_eq!(
        std::fs::read(dir.join("episode-0.csv")).unwrap(),
        std::fs::read(&first).unwrap()
    );
    let both = [
        &args[..],
        &[
            "--trace",
            first.to_str().unwrap(),
            "--trace-all",
            dir.to_str().unwrap(),
        ],
    ]
    .concat();
    let out = sbppo(&both);
    assert_eq!(out.status.code(), Some(2));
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
            "valid: penalty, shield, repair, none",
        ),
        (
            vec!["rollout", "--policy", "random", "--terminals", "grid"],
            "valid: uniform, clustered",
        ),
        (
            vec!["rollout", "--policy", "random", "--undo-penalty", "1"],
            "--undo-penalty 1: env.connectivity.undo_penalty needs env.connectivity=shield",
        ),
        (
            vec!["rollout", "--policy", "random", "--penalty-weight=-3"],
            "--penalty-weight",
        ),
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
            "is not on/off (or true/false)",
        ),
        (
            vec!["eval", "--checkpoint", ".", "--episodes", "0"],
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
    fails(
        &replay(&d.join("missing.csv")),
        2,
        "missing.csv does not exist",
    );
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
        "--terminals clustered differs from the resumed run's uniform",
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
        "--format",
        "lines",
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
        2,
        "nope.bin does not exist",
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
        "--connectivity",
        "shield",
        "--action-mask",
        "v2",
        "--out",
        r,
    ]));
    let out = d.join("onboard");
    let o = out.to_str().unwrap();
    let text = stdout(&sbppo(&["export", "--checkpoint", r, "--out", o]));
    assert!(text.contains("arch: gcn-individual"), "{text}");
    assert!(
        text.contains("\nsafety_layer: mask v2 + shield\n"),
        "{text}"
    );
    let blob = std::fs::read(out.join("actor.bin")).unwrap();
    assert_eq!(value(&text, "blob_bytes"), blob.len() as f64);
    let actor = sbppo_actor::Actor::new(&blob).unwrap();
    let header = std::fs::read_to_string(out.join("actor.h")).unwrap();
    let sum = format!("0x{:016x}", actor.header().checksum);
    assert!(text.contains(&format!("checksum: {sum}")), "{text}");
    assert!(header.contains(&format!("SBPPO_ACTOR_CHECKSUM {sum}ull")));
    let safety = actor.header().safety.unwrap();
    assert_eq!(safety.to_string(), "mask v2 + shield");
    assert!(
        header.contains("#define SBPPO_ACTOR_CONNECTIVITY (2)"),
        "{header}"
    );
    assert!(
        header.contains("#define SBPPO_ACTOR_ACTION_MASK (2)"),
        "{header}"
    );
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
    fails(
        &export(&d.join("nope.bin"), &fresh),
        2,
        "nope.bin does not exist",
    );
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

/// The options that make a run tiny: 2 scenarios of 10 steps, one epoch of 2 minibatches.
const TINY: [&str; 8] = [
    "--set",
    "env.episode_length=10",
    "--set",
    "env.scenarios=2",
    "--set",
    "ppo.epochs=1",
    "--set",
    "ppo.minibatches=2",
];

/// `sbppo train` of a tiny run in `dir` with `extra` options.
fn train_tiny(dir: &Path, extra: &[&str]) -> Output {
    let mut args = vec!["train", "--out", dir.to_str().unwrap()];
    args.extend_from_slice(extra);
    args.extend_from_slice(&TINY);
    sbppo(&args)
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn a_bare_command_prints_its_help_and_typos_keep_clap_tip() {
    let out = sbppo(&[]);
    assert_eq!(out.status.code(), Some(2));
    let help = stderr(&out);
    for word in [
        "Usage: sbppo <COMMAND>",
        "train",
        "eval",
        "show",
        "experiment",
        "report",
    ] {
        assert!(help.contains(word), "{word} not in {help}");
    }
    for cmd in [
        "train",
        "eval",
        "rollout",
        "render",
        "show",
        "experiment",
        "report",
    ] {
        let out = sbppo(&[cmd]);
        assert_eq!(out.status.code(), Some(2), "{cmd}");
        assert!(
            stderr(&out).contains(&format!("Usage: sbppo {cmd}")),
            "{cmd}: {}",
            stderr(&out)
        );
    }
    fails(
        &sbppo(&["trian"]),
        2,
        "tip: a similar subcommand exists: 'train'",
    );
    fails(
        &sbppo(&["train", "--iteration", "3", "--out", "x"]),
        2,
        "tip: a similar argument exists: '--iterations' (see `sbppo train --help`)",
    );
    assert!(!Path::new("x").exists());
}

#[test]
fn help_lists_the_values_and_says_why() {
    // Wrapped to the terminal's width: compared with its lines joined.
    let help = |cmd: &str| {
        stdout(&sbppo(&[cmd, "--help"]))
            .split_whitespace()
            .collect::<Vec<_>>()
            .join(" ")
    };
    let train = help("train");
    for text in [
        "[possible values: penalty, shield, repair, none]",
        "[possible values: mlp-individual, mlp-global, mlp-shared, gcn-individual, gcn-global, gcn-shared]",
        "[possible values: critic, both, actor]",
        "[possible values: uniform, clustered]",
        "[possible values: paper, exclusive]",
        "[possible values: formula, component-average]",
        "results are identical for any count",
        "Chunks of whole time steps each minibatch is split into",
        "--set <KEY=VALUE>",
        "--config <FILE.json>",
        "docs/scenario.md",
    ] {
        assert!(train.contains(text), "`{text}` not in train --help");
    }
    assert!(help("rollout").contains("[possible values: heuristic, hover, random]"));
    let eval = help("eval");
    assert!(
        eval.contains("actions sampled") && eval.contains("checkpoint's scenario"),
        "{eval}"
    );
    assert!(help("experiment").contains("[possible values: routing, connectivity, value-norm"));
    assert!(help("report").contains("[possible values: iterations, episodes]"));
}

#[test]
fn option_errors_say_what_is_wanted() {
    fails(
        &sbppo(&["train", "--checkpoint-every", "0", "--out", "x"]),
        2,
        "a checkpoint every N iterations",
    );
    fails(
        &sbppo(&["train", "--threads", "0", "--out", "x"]),
        2,
        "not a number of threads in 1..=1024",
    );
    fails(
        &sbppo(&["train", "--chunks", "0", "--out", "x"]),
        2,
        "--chunks",
    );
    fails(
        &sbppo(&["train", "--set", "ppo.adam.lrr=1", "--out", "x"]),
        2,
        "did you mean ppo.adam.lr?",
    );
    fails(
        &sbppo(&["train", "--set", "nonsense", "--out", "x"]),
        2,
        "is not key=value",
    );
    fails(
        &sbppo(&[
            "train",
            "--arch",
            "mlp-global",
            "--set",
            "arch=gcn-shared",
            "--out",
            "x",
        ]),
        2,
        "arch is set twice: --arch mlp-global and --set arch=gcn-shared",
    );
    fails(
        &sbppo(&["train", "--set", "env.n_uavs=0", "--out", "x"]),
        2,
        "env.n_uavs",
    );
    assert!(!Path::new("x").exists());
}

#[test]
fn paths_are_read_as_meant_and_wrong_ones_get_a_hint() {
    let d = tmp("paths");
    let run = d.join("run");
    let r = run.to_str().unwrap();
    stdout(&train_tiny(&run, &["--iterations", "2"]));
    // A run folder where a checkpoint is asked for, and the checkpoint where a run is.
    let out = stdout(&sbppo(&["eval", "--checkpoint", r, "--episodes", "1"]));
    assert!(out.contains("iteration: 2"), "{out}");
    // The run folder as eval's positional argument reads the same checkpoint.
    let out = stdout(&sbppo(&["eval", r, "--episodes", "1"]));
    assert!(out.contains("iteration: 2"), "{out}");
    let ck = run.join("checkpoint.bin");
    let out = stdout(&sbppo(&[
        "train",
        "--resume",
        ck.to_str().unwrap(),
        "--iterations",
        "3",
    ]));
    assert!(out.contains("iterations: 3"), "{out}");
    stdout(&sbppo(&["rollout", "--checkpoint", r, "--episodes", "1"]));
    let nowhere = d.join("nowhere");
    fails(
        &sbppo(&["train", "--resume", nowhere.to_str().unwrap()]),
        2,
        &format!("{} does not exist", nowhere.display()),
    );
    let file = d.join("file.txt");
    std::fs::write(&file, "x").unwrap();
    fails(
        &sbppo(&["train", "--out", file.to_str().unwrap()]),
        2,
        "is a file; give a directory for the run",
    );
    fails(
        &sbppo(&["train", "--resume", file.to_str().unwrap()]),
        1,
        "is a file, not a run directory",
    );
    let empty = d.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    fails(
        &sbppo(&["eval", "--checkpoint", empty.to_str().unwrap()]),
        1,
        "is a directory without checkpoint.bin",
    );
    fails(
        &sbppo(&["train", "--resume", r, "--iterations", "1"]),
        2,
        "--iterations 1 is below the 3 iterations the run has done",
    );
}

#[test]
fn resuming_a_finished_run_says_so_and_changes_nothing() {
    let d = tmp("finished");
    let run = d.join("run");
    stdout(&train_tiny(&run, &["--iterations", "2"]));
    let files = [
        "checkpoint.bin",
        "config.json",
        "metrics.csv",
        "timing.csv",
        "curves.svg",
    ];
    let read = || -> Vec<(Vec<u8>, std::time::SystemTime)> {
        files
            .iter()
            .map(|f| {
                let p = run.join(f);
                (
                    std::fs::read(&p).unwrap(),
                    p.metadata().unwrap().modified().unwrap(),
                )
            })
            .collect()
    };
    let before = read();
    let r = run.to_str().unwrap();
    let out = stdout(&sbppo(&["train", "--resume", r]));
    assert!(
        out.contains("status: finished (2 of 2 iterations)"),
        "{out}"
    );
    assert!(
        out.contains(&format!("extend: {BIN} train --resume {r} --iterations 4")),
        "{out}"
    );
    assert_eq!(read(), before, "a finished run's files were rewritten");
}

#[test]
fn without_a_terminal_progress_is_a_line_every_n_iterations() {
    let d = tmp("progress");
    let run = d.join("run");
    let out = train_tiny(&run, &["--iterations", "4", "--log-every", "2"]);
    let err = stderr(&out);
    stdout(&out);
    let lines: Vec<&str> = err.lines().collect();
    assert!(
        lines[0].starts_with("training gcn-shared (seed 0) in "),
        "{err}"
    );
    // The header, in 80 columns: what trains where, then the scenario.
    assert!(
        lines[1].starts_with("scenario: connectivity penalty(5)"),
        "{err}"
    );
    for l in &lines[..2] {
        assert!(l.len() <= 80, "{} columns: {l}", l.len());
    }
    let progress: Vec<&&str> = lines
        .iter()
        .filter(|l| l.starts_with(|c: char| c.is_ascii_digit()))
        .collect();
    assert_eq!(progress.len(), 2, "{err}");
    // Plain lines say their units and the time elapsed.
    for (l, at) in progress
        .iter()
        .zip(["2/4 iterations, ", "4/4 iterations, "])
    {
        assert!(l.starts_with(at), "{l}");
        for word in [
            "s elapsed: ",
            "reward ",
            "coverage ",
            "connectivity ",
            " samples/s",
            "eta ",
        ] {
            assert!(l.contains(word), "{word} not in {l}");
        }
    }
    // A resume says where it starts; the closing summary names the next command.
    let out = sbppo(&[
        "train",
        "--resume",
        run.to_str().unwrap(),
        "--iterations",
        "6",
        "--log-every",
        "1",
    ]);
    let (err, text) = (stderr(&out), stdout(&out));
    assert!(
        err.starts_with(&format!(
            "resumed {} at iteration 4 of 6\n5/6 iterations, ",
            run.display()
        )),
        "{err}"
    );
    // The summary's window is report's: the last 10% of the iterations (at least one).
    assert!(text.contains("last10%: iterations 6-6"), "{text}");
    let reward = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
    let last_row = reward.lines().last().unwrap().split(',').nth(2).unwrap();
    let want: f64 = last_row.parse().unwrap();
    assert!(
        (value(&text, "last10%.reward") - want).abs() < 1e-4,
        "{text}"
    );
    for name in [
        "wall_seconds",
        "last10%.coverage",
        "last10%.energy",
        "last10%.connectivity",
    ] {
        value(&text, name);
    }
    assert!(text.contains(&format!("next: {BIN} eval {}", run.display())));
}

#[test]
fn ctrl_c_checkpoints_and_says_how_to_continue() {
    let d = tmp("ctrl-c");
    let run = d.join("run");
    let mut args: Vec<&str> = vec!["train", "--out", run.to_str().unwrap(), "--log-every", "1"];
    args.extend_from_slice(&["--iterations", "100000"]);
    args.extend_from_slice(&TINY);
    let child = Command::new(env!("CARGO_BIN_EXE_sbppo"))
        .args(&args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Wait for a few iterations, then interrupt.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    while std::fs::read_to_string(run.join("metrics.csv")).map_or(0, |t| t.lines().count()) < 4 {
        assert!(std::time::Instant::now() < deadline, "no iteration in 60 s");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let killed = Command::new("kill")
        .args(["-s", "INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    let out = child.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(130), "{}", stderr(&out));
    let err = stderr(&out);
    let last = err.lines().last().unwrap();
    assert!(
        last.starts_with("interrupted at iteration ")
            && last.ends_with(&format!(
                "of 100000: checkpoint written; continue with: {BIN} train --resume {}",
                run.display()
            )),
        "{err}"
    );
    // The checkpoint holds the iteration it stopped at.
    let at: u64 = last["interrupted at iteration ".len()..]
        .split(' ')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    let shown = stdout(&sbppo(&["show", run.to_str().unwrap()]));
    assert!(
        shown.contains(&format!("iteration: {at} of 100000 (stopped)")),
        "{shown}"
    );
}

#[test]
fn a_config_file_or_settings_train_the_bytes_of_the_flags() {
    let d = tmp("config");
    let (flags, file, sets) = (d.join("flags"), d.join("file"), d.join("sets"));
    let cli_flags = [
        "--arch",
        "mlp-shared",
        "--seed",
        "3",
        "--connectivity",
        "shield",
        "--undo-penalty",
        "0.5",
        "--iterations",
        "2",
    ];
    stdout(&train_tiny(&flags, &cli_flags));
    // The run folder's config.json, read back.
    let config = flags.join("config.json");
    let text = std::fs::read_to_string(&config).unwrap();
    let json: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(json["arch"], "mlp-shared");
    assert_eq!(json["env"]["connectivity"]["shield"]["undo_penalty"], 0.5);
    assert_eq!(json["ppo"]["adam"]["lr"], 0.0005);
    stdout(&sbppo(&[
        "train",
        "--config",
        config.to_str().unwrap(),
        "--out",
        file.to_str().unwrap(),
    ]));
    // A partial file plus settings and flags.
    let part = d.join("part.json");
    std::fs::write(
        &part,
        r#"{"arch": "mlp-shared", "env": {"episode_length": 10, "connectivity": "shield"}}"#,
    )
    .unwrap();
    stdout(&sbppo(&[
        "train",
        "--config",
        part.to_str().unwrap(),
        "--out",
        sets.to_str().unwrap(),
        "--seed",
        "3",
        "--iterations",
        "2",
        "--set",
        "env.scenarios=2",
        "--set",
        "ppo.epochs=1",
        "--set",
        "ppo.minibatches=2",
        "--set",
        "env.connectivity.undo_penalty=0.5",
    ]));
    for f in ["config.json", "metrics.csv", "checkpoint.bin"] {
        let want = std::fs::read(flags.join(f)).unwrap();
        assert_eq!(
            std::fs::read(file.join(f)).unwrap(),
            want,
            "{f} from the file"
        );
        assert_eq!(
            std::fs::read(sets.join(f)).unwrap(),
            want,
            "{f} from settings"
        );
    }
    // Resuming keeps the run's settings; naming them again is fine, changing them is not.
    let f = flags.to_str().unwrap();
    stdout(&sbppo(&["train", "--resume", f, "--arch", "mlp-shared"]));
    fails(
        &sbppo(&[
            "train",
            "--resume",
            f,
            "--set",
            "ppo.adam.lr=0.1",
            "--iterations",
            "3",
        ]),
        2,
        "--set ppo.adam.lr=0.1 differs from the resumed run's 0.0005 (ppo.adam.lr)",
    );
    let out = stdout(&sbppo(&[
        "train",
        "--resume",
        f,
        "--set",
        "ppo.iterations=3",
    ]));
    assert!(out.contains("iterations: 3"), "{out}");
    // Bad files are one line naming the problem.
    let bad = d.join("bad.json");
    std::fs::write(&bad, "{not json").unwrap();
    fails(
        &sbppo(&["train", "--config", bad.to_str().unwrap(), "--out", "x"]),
        2,
        "not JSON",
    );
    std::fs::write(&bad, r#"{"env": {"n_uav": 3}}"#).unwrap();
    fails(
        &sbppo(&["train", "--config", bad.to_str().unwrap(), "--out", "x"]),
        2,
        "did you mean env.n_uavs?",
    );
    assert!(!Path::new("x").exists());
}

#[test]
fn show_prints_a_runs_config_progress_and_last_metrics() {
    let d = tmp("show");
    let run = d.join("run");
    stdout(&train_tiny(&run, &["--iterations", "2"]));
    for path in [run.clone(), run.join("checkpoint.bin")] {
        let out = stdout(&sbppo(&["show", path.to_str().unwrap()]));
        assert!(out.contains("iteration: 2 of 2 (finished)"), "{out}");
        assert!(out.contains("config.env.episode_length: 10"), "{out}");
        assert!(out.contains("config.ppo.adam.lr: 0.0005"), "{out}");
        value(&out, "last.coverage");
    }
    // Output into a pipe closed early (`sbppo show DIR | head -1`) ends quietly.
    let mut child = Command::new(env!("CARGO_BIN_EXE_sbppo"))
        .args(["show", run.to_str().unwrap()])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert!(out.stderr.is_empty(), "{}", stderr(&out));
}

#[test]
fn eval_says_how_it_evaluates_and_prints_a_spread() {
    let d = tmp("eval");
    let run = d.join("run");
    stdout(&train_tiny(
        &run,
        &["--iterations", "1", "--connectivity", "shield"],
    ));
    let out = stdout(&sbppo(&[
        "eval",
        "--checkpoint",
        run.to_str().unwrap(),
        "--episodes",
        "3",
        "--format",
        "lines",
    ]));
    assert!(
        out.contains("scenario: the checkpoint's (connectivity shield(0)"),
        "{out}"
    );
    assert!(out.contains("actions: sampled"), "{out}");
    assert!(value(&out, "random.coverage.sd") > 0.0);
    value(&out, "learned.reward.sd");
    // The shield's share of undone moves, per policy; no mask, so no mask-hit rate.
    for p in ["learned", "heuristic", "hover", "random"] {
        let u = value(&out, &format!("{p}.undone"));
        assert!((0.0..=1.0).contains(&u), "{p}: {u}");
    }
    assert_eq!(value(&out, "hover.undone"), 0.0);
    assert!(!out.contains("learned.mask_hit"), "{out}");
    // Paired differences on the same maps: their mean is the difference of the means.
    for b in ["heuristic", "hover"] {
        for m in ["reward", "coverage", "connectivity"] {
            let d = value(&out, &format!("learned-{b}.{m}"));
            let want = value(&out, &format!("learned.{m}")) - value(&out, &format!("{b}.{m}"));
            assert!(
                (d - want).abs() <= 2e-4 * want.abs().max(1.0),
                "{b}.{m}: {d} vs {want}"
            );
            assert!(value(&out, &format!("learned-{b}.{m}.ci95")) >= 0.0);
        }
    }
    // Under the action mask: nothing undone, and the mass the mask removed.
    let masked = d.join("masked");
    stdout(&train_tiny(
        &masked,
        &[
            "--iterations",
            "1",
            "--connectivity",
            "shield",
            "--action-mask",
            "on",
        ],
    ));
    for greedy in [false, true] {
        let mut args = vec![
            "eval",
            "--checkpoint",
            masked.to_str().unwrap(),
            "--episodes",
            "2",
            "--format",
            "lines",
        ];
        if greedy {
            args.push("--greedy");
        }
        let out = stdout(&sbppo(&args));
        assert_eq!(value(&out, "learned.undone"), 0.0, "{out}");
        let hit = value(&out, "learned.mask_hit");
        assert!(hit > 0.0 && hit < 1.0, "greedy {greedy}: {hit}");
    }
}

#[test]
fn experiment_counts_resumed_runs_and_names_a_changed_setting() {
    let d = tmp("sweep");
    let s = d.to_str().unwrap();
    let sweep = |extra: &[&str]| {
        let mut args = vec![
            "experiment",
            "--seeds",
            "1",
            "--arch",
            "gcn-shared,mlp-shared",
        ];
        args.extend_from_slice(&["--out", s]);
        args.extend_from_slice(extra);
        args.extend_from_slice(&TINY);
        sbppo(&args)
    };
    // One run started by hand with the sweep's settings and fewer iterations: the sweep
    // resumes it.
    stdout(&train_tiny(
        &d.join("gcn-shared/seed-0"),
        &["--iterations", "1"],
    ));
    let out = stdout(&sweep(&["--iterations", "2"]));
    assert_eq!(value(&out, "trained"), 1.0, "{out}");
    assert_eq!(value(&out, "resumed"), 1.0, "{out}");
    let out = stdout(&sweep(&["--iterations", "2"]));
    assert_eq!(value(&out, "skipped"), 2.0, "{out}");
    fails(
        &sweep(&["--iterations", "3"]),
        1,
        "was planned with other settings (--iterations: planned 2, asked 3)",
    );
    let out = sweep(&["--iterations", "2", "--set", "ppo.clip_eps=0.3"]);
    let err = stderr(&out);
    assert!(
        err.contains("ppo.clip_eps: the run has 0.2, the sweep asks 0.3"),
        "{err}"
    );
    fails(
        &sweep(&["--iterations", "2", "--set", "seed=4"]),
        2,
        "a sweep plans the architecture and the seed",
    );
    // The report says what is there.
    let out = stdout(&sbppo(&["report", s, "--episodes", "1"]));
    assert_eq!(value(&out, "planned"), 2.0);
    assert_eq!(value(&out, "finished"), 2.0);
    assert_eq!(value(&out, "missing"), 0.0);
}

#[test]
fn swarm_scales_the_scenario_and_refuses_a_second_value_of_its_keys() {
    // --swarm 40: 480 terminals on a 200 sqrt(4) map, 9 neighbour slots, max(1, 50 / 40) = 1
    // scenario. A key it sets given again with --set is the usual "set twice" error.
    let d = tmp("swarm");
    let s = d.to_str().unwrap();
    let tiny = [
        "--set",
        "env.episode_length=4",
        "--set",
        "ppo.epochs=1",
        "--set",
        "ppo.minibatches=2",
    ];
    let mut args = vec!["train", "--out", s, "--swarm", "40", "--iterations", "1"];
    args.extend_from_slice(&tiny);
    stdout(&sbppo(&args));
    let text = std::fs::read_to_string(d.join("config.json")).unwrap();
    let json: serde_json::Value = serde_json::from_str(&text).unwrap();
    let env = &json["env"];
    assert_eq!(env["n_uavs"], 40);
    assert_eq!(env["n_terminals"], 480);
    assert_eq!(env["map_size"], 400.0);
    assert_eq!(env["uav_slots"], 9);
    assert_eq!(env["scenarios"], 1);
    let twice = stderr(&train_tiny(&d.join("again"), &["--swarm", "40"]));
    assert!(
        twice.contains("env.scenarios is set twice: --swarm"),
        "{twice}"
    );
    let err = stderr(&sbppo(&["train", "--swarm", "0", "--out", "x"]));
    assert!(err.contains("--swarm"), "{err}");
}

/// Waits for the run in `dir`, trained by `child`, to hold a checkpoint past iteration 0 and
/// `rows` metrics rows.
fn wait_for_rows(dir: &Path, rows: usize) {
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(120);
    while std::fs::read_to_string(dir.join("metrics.csv")).map_or(0, |t| t.lines().count())
        < rows + 1
    {
        assert!(
            std::time::Instant::now() < deadline,
            "no iteration in 120 s"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

/// `show` of a run a process trains says so and names the process; eval, rollout and export
/// of it say which checkpoint iteration they read; a second `train --resume` names the pid.
/// Once the process is gone the run reads as stopped again.
#[test]
fn a_run_in_training_is_shown_as_such_with_its_pid() {
    let d = tmp("training");
    let run = d.join("run");
    let r = run.to_str().unwrap();
    let mut args: Vec<&str> = vec!["train", "--out", r, "--checkpoint-every", "1"];
    args.extend_from_slice(&["--iterations", "100000"]);
    args.extend_from_slice(&TINY);
    let mut child = Command::new(BIN)
        .args(&args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    wait_for_rows(&run, 2);
    let pid = child.id();
    let shown = stdout(&sbppo(&["show", r]));
    assert!(
        shown.contains(&format!("of 100000 (training, pid {pid})")),
        "{shown}"
    );
    assert!(shown.contains("training: the iteration"), "{shown}");
    assert!(!shown.contains("continue:"), "{shown}");
    let note = format!(
        "note: {r} is being trained (pid {pid}); this reads its last checkpoint, of iteration "
    );
    let eval = sbppo(&["eval", r, "--episodes", "1"]);
    stdout(&eval);
    assert!(stderr(&eval).contains(&note), "{}", stderr(&eval));
    let rollout = sbppo(&["rollout", "--checkpoint", r, "--episodes", "1"]);
    stdout(&rollout);
    assert!(stderr(&rollout).contains(&note), "{}", stderr(&rollout));
    let to = d.join("onboard");
    let export = sbppo(&["export", "--checkpoint", r, "--out", to.to_str().unwrap()]);
    stdout(&export);
    assert!(stderr(&export).contains(&note), "{}", stderr(&export));
    fails(
        &sbppo(&["train", "--resume", r]),
        1,
        &format!("{r} is being trained by another process (pid {pid})"),
    );
    child.kill().unwrap();
    child.wait().unwrap();
    let shown = stdout(&sbppo(&["show", r]));
    assert!(shown.contains("of 100000 (stopped)"), "{shown}");
    assert!(
        shown.contains(&format!("continue: {BIN} train --resume {r}")),
        "{shown}"
    );
    let eval = sbppo(&["eval", r, "--episodes", "1"]);
    stdout(&eval);
    assert!(!stderr(&eval).contains("note:"), "{}", stderr(&eval));
}

/// Every command that reads a path names a missing one, exit 2, and writes nothing.
#[test]
fn a_missing_path_is_named_by_every_command() {
    let d = tmp("missing");
    let gone = d.join("gone");
    let g = gone.to_str().unwrap();
    let out = d.join("out");
    let o = out.to_str().unwrap();
    let cases: Vec<Vec<&str>> = vec![
        vec!["train", "--resume", g],
        vec!["train", "--out", o, "--config", g],
        vec!["experiment", "--seeds", "1", "--out", o, "--config", g],
        vec!["eval", g],
        vec!["eval", "--checkpoint", g],
        vec!["rollout", "--checkpoint", g],
        vec!["show", g],
        vec!["replay", "--trace", g],
        vec!["render", "--trace", g, "--out", o],
        vec!["export", "--checkpoint", g, "--out", o],
        vec!["report", g],
    ];
    for args in cases {
        fails(&sbppo(&args), 2, &format!("{g} does not exist"));
        assert!(!out.exists(), "{args:?} wrote its output");
    }
}

/// Either/or requirements are named in usage and in the error; eval takes its run as a
/// positional argument or as --checkpoint, not both.
#[test]
fn either_or_requirements_are_named() {
    let cases: [(&[&str], &str); 4] = [
        (
            &["eval", "--episodes", "2"],
            "<RUNDIR|FILE|--checkpoint <RUNDIR|FILE>>",
        ),
        (
            &["rollout", "--seed", "2"],
            "<--policy <POLICY>|--checkpoint <RUNDIR|FILE>>",
        ),
        (
            &["render", "--trace", "Cargo.toml"],
            "<--out <FILE.svg>|--frames <DIR>>",
        ),
        (
            &["train", "--seed", "2"],
            "<--out <RUNDIR>|--resume <RUNDIR>>",
        ),
    ];
    for (args, group) in cases {
        fails(
            &sbppo(args),
            2,
            &format!("the following required arguments were not provided: {group}"),
        );
        let help = stdout(&sbppo(&[args[0], "--help"]));
        assert!(help.contains(group), "{group} not in the usage of {help}");
    }
    fails(
        &sbppo(&["eval", ".", "--checkpoint", "."]),
        2,
        "cannot be used with",
    );
}

/// A key given without its parents, or with a typo, is found by its last segment.
#[test]
fn set_suggests_the_key_meant() {
    for (given, meant) in [
        ("ppo.lr", "ppo.adam.lr"),
        ("entropy_coef", "ppo.entropy_coef"),
        ("lr", "ppo.adam.lr"),
        ("env.n_uav", "env.n_uavs"),
    ] {
        fails(
            &sbppo(&["train", "--set", &format!("{given}=1"), "--out", "x"]),
            2,
            &format!(
                "\"{given}\" is not a configuration key (did you mean {meant}?); `sbppo config` \
                 lists every key"
            ),
        );
    }
    assert!(!Path::new("x").exists());
}

/// `sbppo config` lists every key once, with its default and what it sets, before any run.
#[test]
fn config_lists_every_key_with_its_default_and_meaning() {
    let text = stdout(&sbppo(&["config"]));
    for line in [
        "ppo.adam.lr=0.0005",
        "ppo.entropy_coef=0.01",
        "env.connectivity=penalty",
        "env.action_mask=false",
        "with env.connectivity=shield:",
        "  env.connectivity.undo_penalty=0",
        "with warm_start=heuristic:",
    ] {
        assert!(
            text.lines().any(|l| l.starts_with(line)),
            "`{line}` not in {text}"
        );
    }
    let lr = text
        .lines()
        .find(|l| l.starts_with("ppo.adam.lr="))
        .unwrap();
    assert!(lr.ends_with("Adam learning rate"), "{lr}");
    // Every key line has a meaning, and every key of a run's config is listed.
    let keys: Vec<&str> = text
        .lines()
        .skip(1)
        .filter(|l| !l.starts_with("with "))
        .map(|l| l.split_whitespace().next().unwrap())
        .collect();
    for l in text.lines().skip(1).filter(|l| !l.starts_with("with ")) {
        assert!(l.split_whitespace().count() > 1, "no meaning: {l}");
    }
    let d = tmp("config-keys");
    let run = d.join("run");
    stdout(&train_tiny(&run, &["--iterations", "1"]));
    let shown = stdout(&sbppo(&["show", run.to_str().unwrap()]));
    for l in shown.lines().filter_map(|l| l.strip_prefix("config.")) {
        let key = l.split(": ").next().unwrap();
        assert!(
            keys.iter().any(|k| k.split('=').next() == Some(key)),
            "{key} not in sbppo config"
        );
    }
}

/// Booleans are on/off or true/false alike, in flags and in --set; other words exit 2.
#[test]
fn booleans_are_one_vocabulary() {
    let d = tmp("booleans");
    let configs: Vec<String> = [
        vec!["--action-mask", "on", "--value-norm", "off"],
        vec!["--action-mask", "true", "--value-norm", "false"],
        vec!["--set", "env.action_mask=on", "--set", "ppo.value_norm=off"],
        vec![
            "--set",
            "env.action_mask=true",
            "--set",
            "ppo.value_norm=false",
        ],
    ]
    .iter()
    .enumerate()
    .map(|(k, extra)| {
        let run = d.join(format!("run{k}"));
        let mut args = vec!["--iterations", "1", "--connectivity", "shield"];
        args.extend_from_slice(extra);
        stdout(&train_tiny(&run, &args));
        std::fs::read_to_string(run.join("config.json")).unwrap()
    })
    .collect();
    assert!(
        configs[0].contains("\"action_mask\": true"),
        "{}",
        configs[0]
    );
    assert!(
        configs[0].contains("\"value_norm\": false"),
        "{}",
        configs[0]
    );
    for c in &configs[1..] {
        assert_eq!(c, &configs[0]);
    }
    fails(
        &sbppo(&["train", "--action-mask", "yes", "--out", "x"]),
        2,
        "`yes` is not off, on or v2 (or false/true)",
    );
    fails(
        &sbppo(&["train", "--set", "env.action_mask=yes", "--out", "x"]),
        2,
        "--set env.action_mask=yes: env.action_mask: \"yes\" is not off, on or v2 (or false/true)",
    );
    assert!(!Path::new("x").exists());
}

/// `render --out` creates the file's folder, keeps an existing file unless --force, and says
/// how to replace it.
#[test]
fn render_keeps_an_existing_picture_unless_forced() {
    let d = tmp("render-out");
    let trace = d.join("t.csv");
    let t = trace.to_str().unwrap();
    stdout(&sbppo(&[
        "rollout",
        "--policy",
        "hover",
        "--episodes",
        "1",
        "--trace",
        t,
    ]));
    let svg = d.join("new/folder/scene.svg");
    let s = svg.to_str().unwrap();
    stdout(&sbppo(&["render", "--trace", t, "--out", s, "--step", "3"]));
    let first = std::fs::read(&svg).unwrap();
    assert!(first.starts_with(b"<svg"));
    fails(
        &sbppo(&["render", "--trace", t, "--out", s, "--step", "5"]),
        1,
        &format!("{s} exists; give --force to replace it"),
    );
    assert_eq!(std::fs::read(&svg).unwrap(), first);
    stdout(&sbppo(&[
        "render", "--trace", t, "--out", s, "--step", "5", "--force",
    ]));
    assert_ne!(std::fs::read(&svg).unwrap(), first);
}

/// `--help` groups the options under headings, ends with an example, names values alike, and
/// is wrapped (to 100 columns without a terminal).
#[test]
fn help_is_grouped_wrapped_and_has_an_example() {
    let train = stdout(&sbppo(&["train", "--help"]));
    let headings: Vec<usize> = [
        "\nRun:\n",
        "\nScenario:\n",
        "\nConnectivity:\n",
        "\nLearning:\n",
        "\nConfiguration:\n",
        "\nPerformance:\n",
    ]
    .iter()
    .map(|h| {
        train
            .find(h)
            .unwrap_or_else(|| panic!("{h:?} not in {train}"))
    })
    .collect();
    assert!(headings.windows(2).all(|w| w[0] < w[1]), "{train}");
    for cmd in [
        "train",
        "eval",
        "rollout",
        "show",
        "config",
        "replay",
        "render",
        "experiment",
        "report",
        "export",
        "bench",
    ] {
        let help = stdout(&sbppo(&[cmd, "--help"]));
        let example = help
            .split("\nExample:\n  ")
            .nth(1)
            .unwrap_or_else(|| panic!("no example in {cmd} --help"));
        assert!(
            example.starts_with(&format!("sbppo {cmd} ")),
            "{cmd}: {example}"
        );
        for l in help.lines() {
            assert!(l.chars().count() <= 100, "{cmd} --help: {l}");
        }
        // Value names: what the value is, never a field name in capitals.
        for bad in [
            "<TERMINALS>",
            "<INDIVIDUAL_REWARD>",
            "<CONNECTIVITY_COST>",
            "<FILE|DIR>",
        ] {
            assert!(!help.contains(bad), "{cmd} --help: {bad}");
        }
    }
}

/// eval prints a table people read: one row per policy, a column per metric, 4 significant
/// digits, `± sd` only over more than one episode; the lines for scripts have no `.sd` for one
/// episode either.
#[test]
fn eval_prints_a_policy_by_metric_table() {
    let d = tmp("eval-table");
    let run = d.join("run");
    let r = run.to_str().unwrap();
    stdout(&train_tiny(&run, &["--iterations", "1"]));
    let out = stdout(&sbppo(&["eval", r, "--episodes", "3"]));
    let lines: Vec<&str> = out.lines().collect();
    let head = lines
        .iter()
        .position(|l| l.starts_with("policy "))
        .unwrap_or_else(|| panic!("no table in {out}"));
    assert!(
        lines[head - 1].starts_with("per policy (mean ± sd over 3 episodes;"),
        "{out}"
    );
    let columns: Vec<&str> = lines[head].split_whitespace().collect();
    assert_eq!(
        columns,
        [
            "policy",
            "reward",
            "coverage",
            "energy",
            "connectivity",
            "undone"
        ]
    );
    for (row, policy) in
        lines[head + 1..head + 5]
            .iter()
            .zip(["learned", "heuristic", "hover", "random"])
    {
        assert!(row.starts_with(policy), "{row}");
        // `mean ± sd` in each metric column, the means to 4 significant digits.
        let cells: Vec<&str> = row[policy.len()..]
            .split("  ")
            .map(str::trim)
            .filter(|c| !c.is_empty())
            .collect();
        assert_eq!(cells.len(), 5, "{row}");
        for c in &cells[..4] {
            let mean = c.split(" ± ").next().unwrap();
            let digits = mean.trim_start_matches(['-', '0', '.']).replace('.', "");
            assert!(
                c.contains(" ± ") && (digits.len() == 4 || mean.parse::<f64>().unwrap() == 0.0),
                "{c} in {row}"
            );
        }
    }
    assert!(
        out.contains("learned minus baseline on the same maps"),
        "{out}"
    );
    assert!(out.contains("\nlearned-heuristic "), "{out}");
    // One episode: no spread anywhere.
    let one = stdout(&sbppo(&["eval", r, "--episodes", "1"]));
    assert!(one.contains("per policy (one episode;"), "{one}");
    assert!(!one.contains('±'), "{one}");
    let lines = stdout(&sbppo(&["eval", r, "--episodes", "1", "--format", "lines"]));
    value(&lines, "learned.reward");
    value(&lines, "random.undone");
    assert!(
        !lines.contains(".sd:") && !lines.contains(".ci95:"),
        "{lines}"
    );
}

/// The hints name the binary as the user invoked it.
#[test]
fn hints_name_the_binary_as_invoked() {
    use std::os::unix::process::CommandExt;
    let d = tmp("argv0");
    let run = d.join("run");
    let r = run.to_str().unwrap();
    let mut args = vec!["train", "--out", r, "--iterations", "1"];
    args.extend_from_slice(&TINY);
    let out = Command::new(BIN)
        .arg0("./my-sbppo")
        .args(&args)
        .output()
        .unwrap();
    let text = stdout(&out);
    assert!(
        text.contains(&format!("next: ./my-sbppo eval {r}")),
        "{text}"
    );
    // And the hint runs as written.
    let next = text
        .lines()
        .find_map(|l| l.strip_prefix("next: ./my-sbppo "))
        .unwrap();
    let args: Vec<&str> = next.split(' ').chain(["--episodes", "1"]).collect();
    stdout(&sbppo(&args));
}

/// On a terminal the bar shows its extent from the start: brackets around the empty bar, and
/// what it waits for in the command's unit. (`script` gives the command a terminal; without
/// util-linux's `script` the test has no terminal to draw on and says so.)
#[test]
fn the_bar_is_visible_at_zero() {
    let Ok(out) = Command::new("script")
        .args([
            "-qec",
            &format!("{BIN} rollout --policy random --episodes 3"),
            "/dev/null",
        ])
        .output()
    else {
        eprintln!("no `script` command: the bar is not drawn without a terminal");
        return;
    };
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}");
    assert!(
        text.contains("[          ] 0/3 waiting for the first episode"),
        "{text:?}"
    );
}

#[test]
fn mask_v2_trains_reads_back_and_refuses_a_swarm_that_cannot_brake() {
    let d = tmp("mask-v2");
    let run = d.join("run");
    stdout(&train_tiny(
        &run,
        &["--iterations", "1", "--action-mask", "v2"],
    ));
    let text = std::fs::read_to_string(run.join("config.json")).unwrap();
    assert!(text.contains("\"action_mask\": \"v2\""), "{text}");
    let out = stdout(&sbppo(&[
        "eval",
        "--checkpoint",
        run.to_str().unwrap(),
        "--episodes",
        "1",
        "--format",
        "lines",
    ]));
    assert_eq!(value(&out, "learned.connectivity"), 1.0, "{out}");
    // A config.json from before mask v2, with the boolean, still reads.
    let old = d.join("old.json");
    std::fs::write(&old, r#"{"env": {"action_mask": true}}"#).unwrap();
    let from_old = d.join("from-old");
    let mut args = vec!["train", "--config", old.to_str().unwrap()];
    args.extend(["--out", from_old.to_str().unwrap(), "--iterations", "1"]);
    args.extend_from_slice(&TINY);
    stdout(&sbppo(&args));
    let text = std::fs::read_to_string(from_old.join("config.json")).unwrap();
    assert!(text.contains("\"action_mask\": true"), "{text}");
    // Bad input: one line, exit 2 (invalid input, an argument or a configuration), nothing
    // written.
    let bad = d.join("bad");
    fails(
        &train_tiny(&bad, &["--action-mask", "v2", "--set", "env.drag=1"]),
        2,
        "env.action_mask: needs drag below 1",
    );
    fails(
        &train_tiny(&bad, &["--action-mask", "v3"]),
        2,
        "is not off, on or v2",
    );
    assert!(!bad.exists());
}

#[test]
fn the_mask_loss_trains_logs_its_own_file_and_resumes_bit_exact() {
    let d = tmp("mask-loss");
    let on = ["--action-mask", "v2", "--set", "ppo.mask_loss_coef=0.1"];
    let whole = d.join("whole");
    let mut args = vec!["--iterations", "2"];
    args.extend_from_slice(&on);
    stdout(&train_tiny(&whole, &args));
    let log = std::fs::read_to_string(whole.join("mask_loss.csv")).unwrap();
    let rows: Vec<&str> = log.lines().collect();
    assert_eq!(rows[0], "iteration,mask_loss");
    assert_eq!(rows.len(), 3, "{log}");
    for r in &rows[1..] {
        let v: f64 = r.split(',').nth(1).unwrap().parse().unwrap();
        assert!(v > 0.0 && v.is_finite(), "{log}");
    }
    // One iteration, then a resume to two: the same bits.
    let split = d.join("split");
    let mut args = vec!["--iterations", "1"];
    args.extend_from_slice(&on);
    stdout(&train_tiny(&split, &args));
    let s = split.to_str().unwrap();
    stdout(&sbppo(&["train", "--resume", s, "--iterations", "2"]));
    for f in ["metrics.csv", "mask_loss.csv", "checkpoint.bin"] {
        assert_eq!(
            std::fs::read(whole.join(f)).unwrap(),
            std::fs::read(split.join(f)).unwrap(),
            "{f}"
        );
    }
    // Without the loss, no file; bad weights: one line each, nothing written.
    let off = d.join("off");
    stdout(&train_tiny(
        &off,
        &["--iterations", "1", "--action-mask", "on"],
    ));
    assert!(!off.join("mask_loss.csv").exists());
    let bad = d.join("bad");
    for (value, mask, needle) in [
        (
            "-1",
            "on",
            "ppo.mask_loss_coef: must be a finite number >= 0",
        ),
        ("NaN", "on", "ppo.mask_loss_coef"),
        (
            "0.1",
            "off",
            "ppo.mask_loss_coef: needs env.action_mask on or v2",
        ),
    ] {
        let set = format!("ppo.mask_loss_coef={value}");
        let out = train_tiny(&bad, &["--action-mask", mask, "--set", &set]);
        assert!(!out.status.success());
        let err = stderr(&out);
        assert_eq!(err.trim_end().lines().count(), 1, "{err}");
        assert!(err.contains(needle), "{value}: {err}");
    }
    assert!(!bad.exists());
}
