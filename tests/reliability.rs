//! What a run folder promises after hand edits and kills: configurations whose memory cannot
//! be held are refused before anything is written, `config.json` is brought back to the
//! checkpoint with a note, `export` and `report` clean up after a killed predecessor and never
//! leave a mismatched actor pair, and a checkpoint's impossible finite state is refused.

mod common;

use sbppo::checkpoint;
use sbppo::experiment::{plan, run_sweep, write_plan};
use sbppo::nn::Arch;
use sbppo::ppo::{Checkpoint, TrainConfig};
use sbppo::report::{Options, write_report};
use sbppo::runs::{RunFiles, config, train_in};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn sbppo(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_sbppo"))
        .args(args)
        .output()
        .expect("run sbppo")
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn tmp(name: &str) -> PathBuf {
    common::tmp_dir("rel", name)
}

/// A finished tiny run of 2 iterations in `dir`.
fn tiny_run(dir: &Path) -> TrainConfig {
    let cfg = common::tiny_train(1, Arch::GcnShared, 2);
    train_in(dir, Some(cfg.clone()), None, 1, 1, |_, _| true).unwrap();
    cfg
}

#[test]
fn a_config_whose_memory_cannot_be_held_is_refused_in_one_line_with_nothing_written() {
    let d = tmp("memory");
    let out = d.join("x");
    let o = out.to_str().unwrap();
    let res = sbppo(&[
        "train",
        "--out",
        o,
        "--iterations",
        "1",
        "--arch",
        "mlp-global",
        "--set",
        "env.n_uavs=4096",
        "--set",
        "env.scenarios=1",
        "--set",
        "env.episode_length=10",
    ]);
    let err = stderr(&res);
    assert_eq!(res.status.code(), Some(2), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(
        err.contains("invalid config") && err.contains("mlp-global") && err.contains("bytes"),
        "{err}"
    );
    assert!(!out.exists() && !d.exists(), "something was written");
    // The same through an experiment sweep: refused before its folder exists.
    let res = sbppo(&[
        "experiment",
        "--out",
        o,
        "--iterations",
        "1",
        "--arch",
        "mlp-global",
        "--swarm",
        "1000",
    ]);
    assert_eq!(res.status.code(), Some(2), "{}", stderr(&res));
    assert!(!out.exists());
    // The paper's run and a gcn-shared swarm of 1,000 UAVs (`bench scale`) are accepted.
    TrainConfig::default().validate().unwrap();
    let swarm = TrainConfig {
        env: sbppo::env::EnvConfig::scaled(1000),
        ..TrainConfig::default()
    };
    swarm.validate().unwrap();
    let m = swarm.memory().unwrap();
    assert!(m.total < sbppo::ppo::MAX_RUN_BYTES, "{m:?}");
}

/// `train --resume` or `show` (`args`) on the run `dir`: their stderr lines that are notes.
fn notes(args: &[&str]) -> Vec<String> {
    let out = sbppo(args);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    stderr(&out)
        .lines()
        .filter(|l| l.starts_with("note: "))
        .map(String::from)
        .collect()
}

#[test]
fn a_config_json_that_differs_from_the_checkpoint_is_rewritten_with_a_note() {
    let d = tmp("config-json");
    let cfg = tiny_run(&d);
    let files = RunFiles::new(&d);
    let path = files.config();
    let good = std::fs::read_to_string(&path).unwrap();
    assert_eq!(good, config::to_json(&cfg));
    let r = d.to_str().unwrap();
    let resume = ["train", "--resume", r];
    let show = ["show", r];
    // An edited key, on a finished run (which trains nothing) and through show.
    for args in [&resume[..], &show[..]] {
        std::fs::write(&path, good.replace("\"lr\": 0.0005", "\"lr\": 0.1")).unwrap();
        let n = notes(args);
        assert_eq!(n.len(), 1, "{args:?}: {n:?}");
        assert!(
            n[0].contains("ppo.adam.lr (file 0.1, checkpoint 0.0005)")
                && n[0].contains("the checkpoint wins"),
            "{n:?}"
        );
        assert_eq!(std::fs::read_to_string(&path).unwrap(), good, "{args:?}");
    }
    // Garbage, then a deleted file.
    std::fs::write(&path, b"\x00garbage{").unwrap();
    let n = notes(&show);
    assert!(n.len() == 1 && n[0].contains("is unreadable"), "{n:?}");
    assert_eq!(std::fs::read_to_string(&path).unwrap(), good);
    std::fs::remove_file(&path).unwrap();
    let n = notes(&resume);
    assert!(n.len() == 1 && n[0].contains("is missing"), "{n:?}");
    assert_eq!(std::fs::read_to_string(&path).unwrap(), good);
    // In agreement: no note, and a resume that trains keeps the checkpoint's settings.
    assert!(notes(&show).is_empty());
    std::fs::write(&path, good.replace("\"seed\": 1", "\"seed\": 7")).unwrap();
    let n = notes(&["train", "--resume", r, "--iterations", "3"]);
    assert!(
        n.len() == 1 && n[0].contains("seed (file 7, checkpoint 1)"),
        "{n:?}"
    );
    let ck: Checkpoint = checkpoint::load(&files.checkpoint()).unwrap();
    assert_eq!((ck.iteration, ck.config.seed), (3, 1));
    assert_eq!(
        std::fs::read_to_string(&path).unwrap(),
        config::to_json(&ck.config)
    );
    // No temp file is left behind by the rewrites.
    let names: Vec<String> = std::fs::read_dir(&d)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(!names.iter().any(|n| n.contains(".tmp")), "{names:?}");
}

fn names_in(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

#[test]
fn export_removes_a_killed_exports_temp_files_and_writes_a_matching_pair() {
    let d = tmp("export");
    let run = d.join("run");
    tiny_run(&run);
    let out = d.join("onboard");
    std::fs::create_dir_all(&out).unwrap();
    // What a killed export leaves: its temp files, or a blob whose header is not yet renamed
    // (the old header was removed first), or an old pair; and a stranger's file that stays.
    std::fs::write(out.join(".actor.bin.tmp4242"), b"half a blob").unwrap();
    std::fs::write(out.join(".actor.h.tmp4242"), b"half a header").unwrap();
    std::fs::write(out.join(".notes.txt.tmp4242"), b"not ours").unwrap();
    std::fs::write(out.join("actor.h"), b"/* an older header */").unwrap();
    let export = || {
        let res = sbppo(&[
            "export",
            "--checkpoint",
            run.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_eq!(res.status.code(), Some(0), "{}", stderr(&res));
    };
    export();
    assert_eq!(
        names_in(&out),
        [".notes.txt.tmp4242", "actor.bin", "actor.h"]
    );
    let blob = std::fs::read(out.join("actor.bin")).unwrap();
    let sum = sbppo_actor::Actor::new(&blob).unwrap().header().checksum;
    let header = std::fs::read_to_string(out.join("actor.h")).unwrap();
    assert!(header.contains(&format!("SBPPO_ACTOR_CHECKSUM 0x{sum:016x}ull")));
    // The pair writer: the header goes before the blob is replaced, so a kill between the two
    // renames leaves the new blob alone, never beside the old header.
    let (b, h) = (d.join("pair/actor.bin"), d.join("pair/actor.h"));
    std::fs::create_dir_all(d.join("pair")).unwrap();
    std::fs::write(&b, b"old blob").unwrap();
    std::fs::write(&h, b"old header").unwrap();
    sbppo::fsutil::write_pair_atomic((&b, b"new blob"), (&h, b"new header")).unwrap();
    assert_eq!(std::fs::read(&b).unwrap(), b"new blob");
    assert_eq!(std::fs::read(&h).unwrap(), b"new header");
    assert_eq!(names_in(&d.join("pair")), ["actor.bin", "actor.h"]);
    // A pair that cannot be written (the header's place is a folder) leaves no temp file.
    std::fs::remove_file(&h).unwrap();
    std::fs::create_dir_all(h.join("x")).unwrap();
    assert!(sbppo::fsutil::write_pair_atomic((&b, b"blob 3"), (&h, b"header 3")).is_err());
    assert_eq!(names_in(&d.join("pair")), ["actor.bin", "actor.h"]);
}

#[test]
fn report_removes_a_killed_reports_temp_files_and_only_its_own_in_run_folders() {
    let d = tmp("report");
    let mut base = common::tiny_train(0, Arch::GcnShared, 1);
    base.env.episode_length = 6;
    base.ppo.epochs = 1;
    let runs = plan(&base, &[Arch::GcnShared], 1, &[]);
    write_plan(&d, &runs).unwrap();
    run_sweep(&d, &runs, 1, 1, &|_, _| true);
    let run = d.join(&runs[0].dir);
    let report = d.join("report");
    std::fs::create_dir_all(&report).unwrap();
    std::fs::write(report.join(".summary.md.tmp777"), b"cut").unwrap();
    std::fs::write(run.join(".evaluation.bin.tmp777"), b"cut").unwrap();
    // A temp file of a training process: the report must not touch it.
    std::fs::write(run.join(".checkpoint.bin.tmp778"), b"a trainer's").unwrap();
    let options = Options {
        episodes: 1,
        ..Options::default()
    };
    write_report(&d, &options, &mut |_| {}).unwrap();
    assert!(!names_in(&report).iter().any(|n| n.contains(".tmp")));
    let left: Vec<String> = names_in(&run)
        .into_iter()
        .filter(|n| n.contains(".tmp"))
        .collect();
    assert_eq!(left, [".checkpoint.bin.tmp778"]);
    assert!(RunFiles::new(&run).evaluation().exists());
}

/// `ck` saved as a file of `dir`, then `eval` and `train --resume` of it: one line naming
/// `needle`, exit 1.
fn refused(dir: &Path, name: &str, ck: &Checkpoint, needle: &str) {
    let e = ck.model().unwrap_err().to_string();
    assert!(
        e.contains("impossible state") && e.contains(needle),
        "{name}: {e}"
    );
    let run = dir.join(name);
    std::fs::create_dir_all(&run).unwrap();
    let path = RunFiles::new(&run).checkpoint();
    checkpoint::save(&path, ck).unwrap();
    let p = path.to_str().unwrap();
    for args in [
        vec!["eval", "--checkpoint", p, "--episodes", "1"],
        vec!["train", "--resume", run.to_str().unwrap()],
    ] {
        let out = sbppo(&args);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(1), "{name} {args:?}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{err}");
        assert!(err.contains(needle), "{name}: {err}");
    }
}

#[test]
fn a_checkpoint_with_an_impossible_finite_state_is_refused_naming_the_field() {
    let d = tmp("impossible");
    let mut cfg = common::tiny_train(2, Arch::GcnShared, 4);
    cfg.ppo.iterations = 4;
    let src = d.join("src");
    train_in(&src, Some(cfg), None, 1, 1, |_, l| l.iteration < 2).unwrap();
    let good: Checkpoint = checkpoint::load(&RunFiles::new(&src).checkpoint()).unwrap();
    assert_eq!(good.iteration, 2);
    good.model().unwrap();

    let mut bad = good.clone();
    bad.adam.v[7] = -1e-3;
    refused(
        &d,
        "adam-v",
        &bad,
        "negative Adam second moment (adam.v) in",
    );
    let mut bad = good.clone();
    bad.adam.t += 1;
    refused(&d, "adam-t", &bad, "adam.t");
    let mut bad = good.clone();
    bad.adam.config.lr = 0.1;
    refused(&d, "adam-config", &bad, "adam.config");
    // The value normalisation's fields are private: edit them through serde.
    let edit_norm = |f: &dyn Fn(&mut [f64; 3])| {
        let mut bad = good.clone();
        let mut v: [f64; 3] = value_norm_fields(&bad.value_norm);
        f(&mut v);
        bad.value_norm = from_fields(v);
        bad
    };
    refused(
        &d,
        "var",
        // A debiased mean of 10 and mean square of 99: variance -1.
        &edit_norm(&|v| (v[0], v[1]) = (10.0 * v[2], 99.0 * v[2])),
        "value_norm: a negative variance",
    );
    refused(
        &d,
        "mean-sq",
        &edit_norm(&|v| v[1] = -1.0),
        "value_norm.mean_sq",
    );
    refused(
        &d,
        "debias",
        &edit_norm(&|v| v[2] = 0.5),
        "value_norm.debias",
    );
    let mut bad = good.clone();
    bad.cost.prev_rate = Some(0.5);
    refused(&d, "cost-off", &bad, "connectivity cost off");
    // The untouched checkpoint still resumes.
    let out = sbppo(&["train", "--resume", src.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
}

/// The fields of a [`sbppo::ppo::ValueNorm`] (mean, mean_sq, debias), through its serde form.
fn value_norm_fields(v: &sbppo::ppo::ValueNorm) -> [f64; 3] {
    let text = serde_json::to_value(v).unwrap();
    ["mean", "mean_sq", "debias"].map(|k| text[k].as_f64().unwrap())
}

fn from_fields([mean, mean_sq, debias]: [f64; 3]) -> sbppo::ppo::ValueNorm {
    serde_json::from_value(serde_json::json!({
        "mean": mean, "mean_sq": mean_sq, "debias": debias
    }))
    .unwrap()
}
