//! The README's commands run as written: every ```sh block of README.md runs, line by line, in a
//! fresh directory (with the repository's `docs` beside it, for the shipped runs), where
//! `cargo run --release --` is this build's `sbppo`. The README's picture is what its quick start
//! draws, its set-up commands are the ones CI runs, and it stays a one-page product page. The
//! example's documented commands run too. (Links and cited files of every page: `tests/docs.rs`.)

use std::path::{Path, PathBuf};
use std::process::Command;

mod common;

/// The lines of every ```sh block of `text`.
fn sh_blocks(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut inside = false;
    for line in text.lines() {
        match (inside, line.trim()) {
            (false, "```sh") => inside = true,
            (true, "```") => inside = false,
            (true, l) if !l.is_empty() && !l.starts_with('#') => out.push(l.to_string()),
            _ => {}
        }
    }
    out
}

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn readme() -> String {
    std::fs::read_to_string(repo().join("README.md")).unwrap()
}

/// The committed picture of the README, which its quick start's first two commands draw.
const PICTURE: &str = "docs/img/scene.svg";

#[test]
fn the_readme_commands_run_as_written() {
    let lines = sh_blocks(&readme());
    assert!(lines.len() >= 8, "{lines:?}");
    let dir = common::tmp_dir("readme", "clone");
    std::fs::create_dir_all(&dir).unwrap();
    std::os::unix::fs::symlink(repo().join("docs"), dir.join("docs")).unwrap();
    for line in &lines {
        let args = line
            .strip_prefix("cargo run --release -- ")
            .unwrap_or_else(|| {
                panic!("a README command that is not `cargo run --release --`: {line}")
            });
        let out = Command::new(env!("CARGO_BIN_EXE_sbppo"))
            .args(args.split_whitespace())
            .current_dir(&dir)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "`{line}` failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    // What the quick start says it leaves.
    for f in [
        "soft.svg",
        "soft-frames/frame-000.svg",
        "soft-frames/frame-100.svg",
        "runs/quick/config.json",
        "runs/quick/episode.csv",
        "runs/quick/scene.svg",
    ] {
        assert!(dir.join(f).exists(), "{f}");
    }
    // The README says its picture is the shipped swarm the quick start draws first.
    let drawn = std::fs::read(dir.join("soft.svg")).unwrap();
    let committed = std::fs::read(repo().join(PICTURE)).unwrap();
    assert!(
        drawn == committed,
        "{PICTURE} is not what the README's quick start draws: regenerate it with the command of \
         the README's caption (`sbppo rollout --checkpoint docs/results/runs/soft-gcn-shared-seed-2 \
         --episodes 1 --trace soft.csv`, then `sbppo render --trace soft.csv --out {PICTURE}`)"
    );
}

#[test]
fn the_readme_is_a_product_page_with_its_set_up_commands() {
    let readme = readme();
    let lines = readme.lines().count();
    assert!(
        lines <= 200,
        "README.md has {lines} lines; details belong in docs/"
    );
    assert!(
        readme.contains(&format!("src=\"{PICTURE}\"")),
        "the picture"
    );
    // Prose may wrap anywhere.
    let prose = readme.split_whitespace().collect::<Vec<_>>().join(" ");
    // The caption names the commands that made the picture.
    for command in [
        "`sbppo rollout --checkpoint docs/results/runs/soft-gcn-shared-seed-2 --episodes 1 --trace soft.csv`",
        &format!("`sbppo render --trace soft.csv --out {PICTURE}`"),
    ] {
        assert!(prose.contains(command), "the caption's {command}");
    }
    // The two set-up commands: the build with the paper's full run, and the tests.
    assert!(prose.contains("`cargo run --release -- train --out runs/gcn-shared`"));
    let test_command = "cargo test --release";
    assert!(prose.contains(&format!("`{test_command}` runs the test suite")));
    // CI runs exactly the README's test command.
    let ci = std::fs::read_to_string(repo().join(".ci/run")).unwrap();
    assert!(
        ci.lines().any(|l| l.trim() == test_command),
        ".ci/run does not run `{test_command}`"
    );
    for section in ["## Install", "## Quick start", "## Citing", "## License"] {
        assert!(readme.contains(section), "{section}");
    }
}

/// The example binary, which `cargo test` builds beside the test binaries.
fn example(name: &str) -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let target = exe.parent().and_then(Path::parent).unwrap();
    target.join("examples").join(name)
}

#[test]
fn the_example_runs_as_documented() {
    let exe = example("heuristic_tune");
    assert!(exe.exists(), "{} not built", exe.display());
    let doc = std::fs::read_to_string(repo().join("examples/heuristic_tune.rs")).unwrap();
    assert!(doc.contains("//! cargo run --release --example heuristic_tune -- --episodes 20"));
    // The documented sweep, made small.
    let out = Command::new(&exe)
        .args(["--episodes", "1", "--seeds", "0", "attract_cap=1,2"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("attract_cap"));
}
