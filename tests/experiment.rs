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
    assert!(runs[4].dir.starts_with("routing-both"));
    write_plan(&d, &runs).unwrap();
    // Only the first run and one ablation run, and a damaged checkpoint for the second.
    run_sweep(&d, &runs[..1], 1, 2, &|_, _| true);
    run_sweep(&d, &runs[4..5], 1, 2, &|_, _| true);
    let second = d.join(&runs[1].dir);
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
