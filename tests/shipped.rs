//! The trained runs shipped in `docs/results/runs/` (the best gcn-shared seed of each reward
//! regime of docs/results.md): whole run folders that `show`, `eval`, `rollout --trace`,
//! `replay` and `render` use as they are, and learned policies (the soft regime's covers more
//! than `hover`).

mod common;

use sbppo::checkpoint;
use sbppo::ppo::Checkpoint;
use sbppo::runs::{RunFiles, config};
use std::path::PathBuf;
use std::process::{Command, Output};

fn sbppo(args: &[&str]) -> String {
    let out: Output = Command::new(env!("CARGO_BIN_EXE_sbppo"))
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

fn value(text: &str, name: &str) -> f64 {
    text.lines()
        .find_map(|l| l.strip_prefix(&format!("{name}: ")))
        .unwrap_or_else(|| panic!("no `{name}` in {text}"))
        .parse()
        .unwrap()
}

/// The shipped runs: (folder, `--individual-reward` of its regime).
fn shipped() -> Vec<(PathBuf, &'static str)> {
    let runs = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("docs/results/runs");
    vec![
        (runs.join("faithful-gcn-shared-seed-2"), "paper"),
        (runs.join("soft-gcn-shared-seed-2"), "exclusive"),
    ]
}

#[test]
fn shipped_runs_are_whole_run_folders_of_1000_iterations() {
    for (dir, reward) in shipped() {
        let files = RunFiles::new(&dir);
        let ck: Checkpoint = checkpoint::load(&files.checkpoint()).unwrap();
        ck.model().unwrap();
        assert_eq!(ck.iteration, 1000, "{}", dir.display());
        assert_eq!(ck.config.env.individual_reward.name(), reward);
        // config.json is the checkpoint's configuration.
        let json = std::fs::read_to_string(files.config()).unwrap();
        assert_eq!(json, config::to_json(&ck.config), "{}", dir.display());
        let shown = sbppo(&["show", dir.to_str().unwrap()]);
        assert!(
            shown.contains("iteration: 1000 of 1000 (finished)"),
            "{shown}"
        );
        assert_eq!(value(&shown, "last.iteration"), 1000.0);
    }
}

#[test]
fn shipped_policies_evaluate_roll_out_replay_and_render() {
    let d = common::tmp_dir("shipped", "use");
    std::fs::create_dir_all(&d).unwrap();
    for (dir, reward) in shipped() {
        let run = dir.to_str().unwrap();
        let out = sbppo(&[
            "eval",
            "--checkpoint",
            run,
            "--episodes",
            "3",
            "--seed",
            "7",
            "--format",
            "lines",
        ]);
        assert_eq!(value(&out, "iteration"), 1000.0);
        if reward == "exclusive" {
            // Under the Soft-DRGN reward, the learned swarm covers far more than hover.
            assert!(
                value(&out, "learned.coverage") > 1.5 * value(&out, "hover.coverage"),
                "{out}"
            );
        }
        let trace = d.join(format!("{reward}.csv"));
        let t = trace.to_str().unwrap();
        sbppo(&[
            "rollout",
            "--checkpoint",
            run,
            "--episodes",
            "1",
            "--trace",
            t,
        ]);
        assert!(sbppo(&["replay", "--trace", t]).starts_with("replay matches: 100 steps"));
        let svg = d.join(format!("{reward}.svg"));
        sbppo(&["render", "--trace", t, "--out", svg.to_str().unwrap()]);
        assert!(
            std::fs::read_to_string(&svg)
                .unwrap()
                .contains("gcn-shared@1000")
        );
    }
}

/// The sweeps of docs/results.md kept in `docs/results/sweeps/` (finished runs without their
/// checkpoints, see `runs::RunEvaluation`): each committed `report/summary.md` regenerates,
/// byte for byte, from the committed runs.
#[test]
fn kept_sweeps_regenerate_their_committed_summaries() {
    use sbppo::report::{Options, write_report};
    let sweeps = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("docs/results/sweeps");
    let mut seen = 0;
    for e in std::fs::read_dir(&sweeps).unwrap() {
        let kept = e.unwrap().path();
        let name = kept.file_name().unwrap().to_str().unwrap().to_string();
        let committed = std::fs::read_to_string(kept.join("report/summary.md")).unwrap();
        let d = common::tmp_dir("kept-sweep", &name);
        common::copy_tree(&kept, &d, &|r| r == std::path::Path::new("report"));
        let options = Options {
            episodes: 20,
            ..Options::default()
        };
        let w = write_report(&d, &options, &mut |_| {}).unwrap();
        assert_eq!(w.runs.damaged, 0, "{name}");
        assert_eq!(
            std::fs::read_to_string(&w.summary).unwrap(),
            committed,
            "{name}"
        );
        seen += 1;
    }
    assert!(seen > 0);
}
