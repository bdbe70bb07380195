//! The README's commands run as written: every ```sh block of README.md runs, line by line, in a
//! fresh directory (with the repository's `docs` beside it, for the shipped runs), where
//! `cargo run --release --` is this build's `sbppo`. The example's documented commands run too.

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

#[test]
fn the_readme_commands_run_as_written() {
    let readme = std::fs::read_to_string(repo().join("README.md")).unwrap();
    let lines = sh_blocks(&readme);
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
        "runs/quick/config.json",
        "runs/quick/episode.csv",
        "runs/quick/scene.svg",
    ] {
        assert!(dir.join(f).exists(), "{f}");
    }
    assert!(dir.join("soft-frames/frame-100.svg").exists());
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
