//! The sweep of issue 5 on a tiny configuration: interruption and restart, shards, and reports
//! of partial or damaged sweeps.

mod common;

use sbppo::env::EnvConfig;
use sbppo::experiment::{Ablation, Outcome, Shard, plan, run_sweep, write_plan};
use sbppo::nn::Arch;
use sbppo::ppo::{PpoConfig, TrainConfig};
use sbppo::report::{Options, Written, mean_ci, write_report};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

fn base() -> TrainConfig {
    TrainConfig {
        env: EnvConfig {
            scenarios: 2,
            episode_length: 10,
            ..EnvConfig::default()
        },
        ppo: PpoConfig {
            iterations: 4,
            epochs: 1,
            minibatches: 2,
            ..PpoConfig::default()
        },
        ..TrainConfig::default()
    }
}

fn tmp(name: &str) -> PathBuf {
    common::tmp_dir("exp", name)
}

const ARCHS: [Arch; 2] = [Arch::GcnShared, Arch::MlpIndividual];

/// Every file of a sweep except the wall times, by relative path.
fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                if p.file_name().unwrap() != "report" {
                    stack.push(p);
                }
            } else if p.file_name().unwrap() != "timing.csv" {
                out.push((
                    p.strip_prefix(dir).unwrap().display().to_string(),
                    std::fs::read(&p).unwrap(),
                ));
            }
        }
    }
    out.sort();
    out
}

fn sweep(dir: &Path, workers: usize, stop_after: usize) -> Vec<Outcome> {
    let runs = plan(&base(), &ARCHS, 2, &[]);
    write_plan(dir, &runs).unwrap();
    let seen = AtomicUsize::new(0);
    run_sweep(dir, &runs, workers, 2, &|_, _| {
        seen.fetch_add(1, Ordering::SeqCst) + 1 < stop_after
    })
}

fn report(dir: &Path, episodes: usize) -> Written {
    let options = Options {
        episodes,
        ..Options::default()
    };
    write_report(dir, &options, &mut |_| {}).unwrap()
}

/// The summary without its last section, the wall times, which differ between any two sweeps.
fn summary(dir: &Path) -> String {
    let text = std::fs::read_to_string(report(dir, 2).summary).unwrap();
    text[..text.find("## Wall time").unwrap()].to_string()
}

#[test]
fn an_interrupted_and_restarted_sweep_ends_with_the_files_of_an_uninterrupted_one() {
    let (whole, broken) = (tmp("whole"), tmp("broken"));
    assert!(
        sweep(&whole, 2, usize::MAX)
            .iter()
            .all(|o| *o == Outcome::Trained)
    );
    // Stop after 7 iterations in all (mid-way through the second run), then restart.
    let first = sweep(&broken, 1, 7);
    assert!(first.contains(&Outcome::Stopped), "{first:?}");
    let second = sweep(&broken, 2, usize::MAX);
    assert_eq!(second[0], Outcome::Skipped);
    // The run stopped mid-way resumes; the runs a stop kept from starting train from scratch.
    assert_eq!(second[1], Outcome::Resumed { from: 3 }, "{second:?}");
    assert!(
        second[2..].iter().all(|o| *o == Outcome::Trained),
        "{second:?}"
    );
    assert_eq!(files(&whole), files(&broken));
    // A third pass has nothing left to do.
    assert!(
        sweep(&broken, 2, usize::MAX)
            .iter()
            .all(|o| *o == Outcome::Skipped)
    );
}

#[test]
fn two_shards_then_report_give_the_summary_of_one_process() {
    let (one, sharded) = (tmp("one"), tmp("sharded"));
    sweep(&one, 2, usize::MAX);
    let runs = plan(&base(), &ARCHS, 2, &[]);
    write_plan(&sharded, &runs).unwrap();
    for index in 1..=2 {
        let r = Shard { index, count: 2 }.range(runs.len());
        let out = run_sweep(&sharded, &runs[r], 1, 2, &|_, _| true);
        assert_eq!(out.len(), 2);
    }
    assert_eq!(files(&one), files(&sharded));
    assert_eq!(summary(&one), summary(&sharded));
}

#[test]
fn the_plan_is_seed_major_so_a_stopped_sweep_has_the_same_seeds_everywhere() {
    let runs = plan(&base(), &ARCHS, 3, &[Ablation::Routing]);
    let dirs: Vec<String> = runs.iter().map(|r| r.dir.display().to_string()).collect();
    assert_eq!(
        dirs[..4],
        [
            "gcn-shared/seed-0",
            "mlp-individual/seed-0",
            "routing-both/gcn-shared/seed-0",
            "routing-actor/gcn-shared/seed-0"
        ]
    );
    for (k, r) in runs.iter().enumerate() {
        assert_eq!(r.config.seed, k as u64 / 4, "{}", dirs[k]);
    }
}

#[test]
fn a_plan_of_the_same_runs_in_another_order_goes_on_in_this_order() {
    let d = tmp("reordered");
    let runs = plan(&base(), &ARCHS, 2, &[]);
    write_plan(&d, &runs).unwrap();
    let ours = std::fs::read_to_string(d.join("plan.csv")).unwrap();
    // An earlier build planned architecture-major.
    let mut lines: Vec<&str> = ours.lines().collect();
    lines[1..].sort_by_key(|l| l.split(',').nth(1).unwrap().to_string());
    let theirs = lines.join("\n") + "\n";
    assert_ne!(theirs, ours);
    std::fs::write(d.join("plan.csv"), &theirs).unwrap();
    write_plan(&d, &runs).unwrap();
    assert_eq!(std::fs::read_to_string(d.join("plan.csv")).unwrap(), ours);
}

#[test]
fn names_listed_twice_are_planned_once() {
    let runs = plan(
        &base(),
        &[Arch::GcnShared, Arch::GcnShared],
        2,
        &[Ablation::ValueNorm, Ablation::ValueNorm],
    );
    let mut dirs: Vec<_> = runs.iter().map(|r| r.dir.clone()).collect();
    assert_eq!(dirs.len(), 4);
    dirs.dedup();
    assert_eq!(dirs.len(), 4);
}

#[test]
fn shards_cover_the_run_list_exactly_once() {
    for len in [0, 1, 5, 12, 37] {
        for count in 1..=6 {
            let mut seen = vec![0; len];
            for index in 1..=count {
                for k in (Shard { index, count }).range(len) {
                    seen[k] += 1;
                }
            }
            assert!(seen.iter().all(|&s| s == 1), "len {len} count {count}");
        }
    }
    assert!(
        "2/1".parse::<Shard>().is_err()
            && "0/3".parse::<Shard>().is_err()
            && "x".parse::<Shard>().is_err()
    );
}

#[test]
fn a_partial_or_damaged_sweep_is_reported_with_its_gaps() {
    let d = tmp("partial");
    let runs = plan(&base(), &ARCHS, 2, &[Ablation::Routing]);
    assert_eq!(runs.len(), 8);
    assert!(runs[2].dir.starts_with("routing-both"));
    write_plan(&d, &runs).unwrap();
    // Only the first run and one ablation run, and a damaged checkpoint for gcn-shared seed 1.
    run_sweep(&d, &runs[..1], 1, 2, &|_, _| true);
    run_sweep(&d, &runs[2..3], 1, 2, &|_, _| true);
    let second = d.join(&runs[4].dir);
    assert_eq!(second, d.join("gcn-shared/seed-1"));
    std::fs::create_dir_all(&second).unwrap();
    std::fs::write(second.join("checkpoint.bin"), b"not a checkpoint").unwrap();
    let text = std::fs::read_to_string(report(&d, 1).summary).unwrap();
    assert!(text.contains("2 of 8 planned runs finished"), "{text}");
    assert!(text.contains("## Ablations of gcn-shared"), "{text}");
    assert!(text.contains("| routing-both | 1 |"), "{text}");
    assert!(
        text.contains("base/gcn-shared/seed-1: damaged (invalid checkpoint: gcn-shared/seed-1/checkpoint.bin: not an sbppo"),
        "{text}"
    );
    assert!(
        text.contains("base/mlp-individual/seed-0: missing"),
        "{text}"
    );
    assert!(
        text.contains("routing-both/gcn-shared/seed-1: missing"),
        "{text}"
    );
    assert!(text.contains("| gcn-shared | 1 |"), "{text}");
    assert!(d.join("report/coverage-with-aggregator.svg").exists());
    assert!(d.join("report/scene-after-training.svg").exists());
}

#[test]
fn a_sweep_refuses_a_directory_planned_otherwise_and_a_run_with_other_settings() {
    let d = tmp("mixed");
    let runs = plan(&base(), &ARCHS, 1, &[]);
    write_plan(&d, &runs).unwrap();
    let other = plan(&base(), &ARCHS, 2, &[]);
    assert!(
        write_plan(&d, &other)
            .unwrap_err()
            .to_string()
            .contains("planned with other settings")
    );
    run_sweep(&d, &runs[..1], 1, 2, &|_, _| false);
    let mut changed = runs.clone();
    changed[0].config.ppo.epochs = 3;
    let out = run_sweep(&d, &changed[..1], 1, 2, &|_, _| true);
    assert!(
        matches!(&out[0], Outcome::Failed(e) if e.contains("other settings")),
        "{out:?}"
    );
}

#[test]
fn confidence_intervals_use_the_t_distribution() {
    let (m, h) = mean_ci(&[1.0, 2.0, 3.0]);
    // sd 1, n 3: 4.303 / sqrt 3.
    assert!((m - 2.0).abs() < 1e-12 && (h - 4.303 / 3f64.sqrt()).abs() < 1e-12);
    assert!(mean_ci(&[5.0]).1.is_nan());
}

#[test]
fn probability_of_improvement_counts_wins_and_half_ties() {
    use sbppo::report::{poi_ci, probability_of_improvement as poi};
    // Against y = 2: 1 loses, 2 ties, 3 wins.
    assert_eq!(poi(&[1.0, 2.0, 3.0], &[2.0]), 0.5);
    assert_eq!(poi(&[3.0, 4.0], &[1.0, 2.0]), 1.0);
    assert_eq!(poi(&[1.0], &[1.0, 0.0, 2.0, 3.0]), 0.375);
    assert!(poi(&[], &[1.0]).is_nan());
    // Complementary: P(X > Y) + P(Y > X) = 1.
    let (x, y) = ([0.3, 0.1, 0.7, 0.2], [0.25, 0.4, 0.1]);
    assert!((poi(&x, &y) + poi(&y, &x) - 1.0).abs() < 1e-15);
    let (lo, hi) = poi_ci(&x, &y);
    assert!(lo <= poi(&x, &y) && poi(&x, &y) <= hi && (0.0..=1.0).contains(&lo) && hi <= 1.0);
    assert!(poi_ci(&[1.0], &y).0.is_nan());
    // Disjoint samples always win: the interval collapses to 1.
    assert_eq!(poi_ci(&[5.0, 6.0], &[1.0, 2.0]), (1.0, 1.0));
}

/// Copies the sweep `from` to `to` without `checkpoint.bin`, except in the directories `keep`.
fn copy_without_checkpoints(from: &Path, to: &Path, keep: &[&str]) {
    common::copy_tree(from, to, &|r| {
        r.file_name().is_some_and(|n| n == "checkpoint.bin")
            && !keep.iter().any(|k| r.parent() == Some(Path::new(k)))
    });
}

#[test]
fn a_sweep_kept_without_its_checkpoints_reports_the_same_and_is_not_retrained() {
    let (whole, kept) = (tmp("with-checkpoints"), tmp("kept"));
    // The action-mask variant evaluates the raw network too and has a mask-hit rate.
    let runs = plan(&base(), &ARCHS, 2, &[Ablation::ActionMask]);
    write_plan(&whole, &runs).unwrap();
    run_sweep(&whole, &runs, 2, 2, &|_, _| true);
    let reference = summary(&whole);
    assert!(reference.contains("gcn-shared raw"), "{reference}");
    for r in &runs {
        assert!(
            whole.join(&r.dir).join("evaluation.bin").is_file(),
            "{:?}",
            r.dir
        );
    }
    // One checkpoint kept for the scenes (Figs 10-11).
    copy_without_checkpoints(&whole, &kept, &["gcn-shared/seed-0"]);
    assert_eq!(summary(&kept), reference);
    assert!(
        run_sweep(&kept, &runs, 2, 2, &|_, _| true)
            .iter()
            .all(|o| *o == Outcome::Skipped)
    );
    assert!(!kept.join("mlp-individual/seed-0/checkpoint.bin").exists());
    // Nor does a fresh run start over a kept result.
    let fresh = sbppo::runs::check_fresh(&kept.join("mlp-individual/seed-0"));
    assert!(
        fresh
            .unwrap_err()
            .to_string()
            .contains("kept without its checkpoint"),
    );
    // Other episode counts cannot be evaluated without the checkpoints.
    let text = std::fs::read_to_string(report(&kept, 3).summary).unwrap();
    assert!(
        text.contains(
            "base/mlp-individual/seed-1: damaged (run: mlp-individual/seed-1/evaluation.bin: 2 \
             held-out episodes per policy, the report asks 3"
        ),
        "{text}"
    );
    // A run planned for more iterations is not continued from an evaluation.
    let longer = plan(
        &TrainConfig {
            ppo: PpoConfig {
                iterations: 6,
                ..base().ppo
            },
            ..base()
        },
        &ARCHS,
        2,
        &[],
    );
    let out = run_sweep(&kept, &longer[1..2], 1, 2, &|_, _| true);
    assert!(
        matches!(&out[0], Outcome::Failed(e) if e.contains("cannot be trained further")),
        "{out:?}"
    );
    // Without any checkpoint: the same tables, no scenes.
    let bare = tmp("bare");
    copy_without_checkpoints(&whole, &bare, &[]);
    let text = summary(&bare);
    assert!(text.contains("No gcn-shared run with a checkpoint: no scenes."));
    let tables = |t: &str| t[..t.find("## Figures").unwrap()].to_string();
    assert_eq!(tables(&text), tables(&reference));
}

/// Per seed the mean of the last 10% of a run's `metrics.csv` column (at least one row).
fn final_mean(run: &Path, column: &str) -> f64 {
    let text = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
    let mut lines = text.lines();
    let k = lines
        .next()
        .unwrap()
        .split(',')
        .position(|c| c == column)
        .unwrap();
    let col: Vec<f64> = lines
        .map(|l| l.split(',').nth(k).unwrap().parse().unwrap())
        .collect();
    let n = (col.len() / 10).max(1);
    col[col.len() - n..].iter().sum::<f64>() / n as f64
}

#[test]
fn the_claims_table_pairs_the_architectures_by_seed() {
    let d = tmp("claims");
    let runs = plan(&base(), &Arch::ALL, 3, &[]);
    write_plan(&d, &runs).unwrap();
    run_sweep(&d, &runs, 2, 2, &|_, _| true);
    let text = std::fs::read_to_string(report(&d, 1).summary).unwrap();
    let table = &text[text.find("### The paper's claims").expect("a claims table")..];
    // gcn-shared - mlp-shared in training coverage, by hand from the runs' files.
    let diffs: Vec<f64> = (0..3)
        .map(|s| {
            final_mean(&d.join(format!("gcn-shared/seed-{s}")), "coverage")
                - final_mean(&d.join(format!("mlp-shared/seed-{s}")), "coverage")
        })
        .collect();
    let (m, h) = mean_ci(&diffs);
    let row = table
        .lines()
        .find(|l| l.starts_with("| gcn-shared - mlp-shared |"))
        .unwrap();
    let cells: Vec<&str> = row.split(" | ").collect();
    assert_eq!(cells[1], "3", "{row}");
    assert!(cells[3].starts_with(&format!("{m:+.4} ± {h:.4}")), "{row}");
    // The interaction of claim 3 is a difference of two such differences; the rows are there.
    for label in ["gain shared - gain individual", "gain shared - gain global"] {
        assert!(table.contains(&format!("| {label} | 3 |")), "{table}");
    }
    // With fewer than six architectures (the other tests' sweeps) there is no claims table.
    let two = tmp("claims-two");
    sweep(&two, 2, usize::MAX);
    assert!(!summary(&two).contains("The paper's claims"));
}

#[test]
fn the_mask_v2_ablation_plans_gcn_shared_under_mask_v2() {
    use sbppo::env::ActionMask;
    let runs = plan(&base(), &ARCHS, 1, &[Ablation::ActionMaskV2]);
    let v2: Vec<_> = runs
        .iter()
        .filter(|r| r.variant == "action-mask-v2")
        .collect();
    assert_eq!(v2.len(), 1, "{runs:?}");
    assert_eq!(v2[0].config.arch, Arch::GcnShared);
    assert_eq!(v2[0].config.env.action_mask, ActionMask::V2);
    assert!(
        runs.iter()
            .filter(|r| r.variant != "action-mask-v2")
            .all(|r| r.config.env.action_mask == ActionMask::Off)
    );
    assert_eq!(
        "action-mask-v2".parse::<Ablation>().unwrap(),
        Ablation::ActionMaskV2
    );
}
