//! The paper's comparison as a sweep (§4.3): every listed architecture for every seed, plus
//! optional ablations of the paper's method, one run directory each, restartable at any point
//! and divisible into shards that need no coordination.
//!
//! Layout: `DIR/plan.csv` lists every planned run; base runs live in `DIR/<arch>/seed-<s>/`,
//! ablation variants in `DIR/<variant>/<arch>/seed-<s>/`, each with the files of
//! [`crate::runs::train_in`].

use crate::env::{ActionMask, Connectivity};
use crate::env::{GroupReward, IndividualReward, TerminalLayout};
use crate::error::{Error, Result};
use crate::fsutil;
use crate::nn::Arch;
use crate::ppo::{Checkpoint, ConnectivityCost, IterationLog, Routing, TrainConfig, WarmStart};
use crate::runs::{RunFiles, RunLock, RunStatus, config, run_status, train_locked};
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

/// A family of ablation variants of the paper's method (`gcn-shared`), each compared with the
/// base setting of the sweep.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ablation {
    /// Backbone routing `both` and `actor` (base: `critic`).
    Routing,
    /// `penalty` 20, `shield` with undo_penalty 0 and 1 (base: penalty 5).
    Connectivity,
    /// Value normalisation off (base: on).
    ValueNorm,
    /// The Soft-DRGN reward: `exclusive` individual + `component-average` group (base: paper's).
    Reward,
    /// `clustered` terminals (base: uniform).
    Terminals,
    /// The preemptive connectivity action mask on (base: off; docs/scenario.md §1.5).
    ActionMask,
    /// Mask v2 on (base: off; docs/scenario.md §1.5).
    ActionMaskV2,
    /// The adaptive connectivity cost (docs/scenario.md §1.7): `connectivity none` without
    /// and with the `pid` cost at its defaults (base: the sweep's connectivity mode).
    Cost,
    /// The warm start from the heuristic with its default schedule (base: off;
    /// docs/scenario.md §3.2).
    WarmStart,
    /// The residual policy on the heuristic prior, under the base's connectivity mode and
    /// under `repair` (base: no prior; docs/scenario.md §3.3).
    Residual,
    /// The `repair` filter in place of the base's connectivity mode (docs/scenario.md §1.5).
    Repair,
}

impl Ablation {
    /// The variants: a directory label and the config change.
    pub fn variants(self, base: &TrainConfig) -> Vec<(String, TrainConfig)> {
        let with = |f: &dyn Fn(&mut TrainConfig)| {
            let mut c = base.clone();
            c.arch = Arch::GcnShared;
            f(&mut c);
            c
        };
        match self {
            Ablation::Routing => vec![
                ("routing-both".into(), with(&|c| c.routing = Routing::Both)),
                (
                    "routing-actor".into(),
                    with(&|c| c.routing = Routing::Actor),
                ),
            ],
            Ablation::Connectivity => vec![
                (
                    "penalty-20".into(),
                    with(&|c| c.env.connectivity = Connectivity::Penalty { weight: 20.0 }),
                ),
                (
                    "shield-0".into(),
                    with(&|c| c.env.connectivity = Connectivity::Shield { undo_penalty: 0.0 }),
                ),
                (
                    "shield-1".into(),
                    with(&|c| c.env.connectivity = Connectivity::Shield { undo_penalty: 1.0 }),
                ),
            ],
            Ablation::ValueNorm => {
                vec![("value-norm-off".into(), with(&|c| c.ppo.value_norm = false))]
            }
            Ablation::Reward => vec![(
                "reward-soft-drgn".into(),
                with(&|c| {
                    c.env.individual_reward = IndividualReward::Exclusive;
                    c.env.group_reward = GroupReward::ComponentAverage;
                }),
            )],
            Ablation::Terminals => {
                vec![(
                    "terminals-clustered".into(),
                    with(&|c| c.env.terminal_layout = TerminalLayout::CLUSTERED),
                )]
            }
            Ablation::ActionMask => {
                vec![(
                    "action-mask".into(),
                    with(&|c| c.env.action_mask = ActionMask::On),
                )]
            }
            Ablation::ActionMaskV2 => {
                vec![(
                    "action-mask-v2".into(),
                    with(&|c| c.env.action_mask = ActionMask::V2),
                )]
            }
            Ablation::Cost => {
                let unshielded = |c: &mut TrainConfig| {
                    c.env.connectivity = Connectivity::None;
                    c.env.action_mask = ActionMask::Off;
                };
                vec![
                    ("connectivity-none".into(), with(&unshielded)),
                    (
                        "cost-pid".into(),
                        with(&|c| {
                            unshielded(c);
                            c.ppo.connectivity_cost = ConnectivityCost::PID;
                        }),
                    ),
                ]
            }
            Ablation::WarmStart => vec![(
                "warm-start-heuristic".into(),
                with(&|c| c.warm_start = WarmStart::HEURISTIC),
            )],
            Ablation::Residual => vec![
                (
                    "residual".into(),
                    with(&|c| c.warm_start = WarmStart::RESIDUAL),
                ),
                (
                    "residual-repair".into(),
                    with(&|c| {
                        c.warm_start = WarmStart::RESIDUAL;
                        c.env.connectivity = Connectivity::REPAIR;
                    }),
                ),
            ],
            Ablation::Repair => vec![(
                "repair".into(),
                with(&|c| c.env.connectivity = Connectivity::REPAIR),
            )],
        }
    }
}

// Report order.
crate::named!(Ablation, "ablations", "ablation", [
    Routing => "routing",
    Connectivity => "connectivity",
    ValueNorm => "value-norm",
    Reward => "reward",
    Terminals => "terminals",
    ActionMask => "action-mask",
    ActionMaskV2 => "action-mask-v2",
    Cost => "cost",
    WarmStart => "warm-start",
    Residual => "residual",
    Repair => "repair",
]);

/// `I/K`: the I-th (1-based) of K equal contiguous slices of the run list.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// Which slice, 1..=count.
    pub index: usize,
    /// How many slices.
    pub count: usize,
}

impl FromStr for Shard {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        let bad = || {
            Error::config(
                "shard",
                format!("`{s}` is not I/K with 1 <= I <= K (e.g. 2/4)"),
            )
        };
        let (i, k) = s.split_once('/').ok_or_else(bad)?;
        let (index, count) = (
            i.parse::<usize>().map_err(|_| bad())?,
            k.parse::<usize>().map_err(|_| bad())?,
        );
        if count == 0 || index == 0 || index > count {
            return Err(bad());
        }
        Ok(Shard { index, count })
    }
}

impl Shard {
    /// The slice of `len` runs this shard takes.
    pub fn range(self, len: usize) -> std::ops::Range<usize> {
        (self.index - 1) * len / self.count..self.index * len / self.count
    }
}

/// One planned run.
#[derive(Debug, Clone, PartialEq)]
pub struct RunSpec {
    /// `base` or the ablation variant's label.
    pub variant: String,
    /// The run's directory, relative to the sweep directory.
    pub dir: PathBuf,
    /// Its configuration.
    pub config: TrainConfig,
}

/// The run list, seed-major: for each seed 0..seeds, the base runs (in `archs` order), then
/// each ablation's variants. A sweep stopped at any point has the same seeds finished for every
/// architecture and variant (give or take the runs in flight), so its partial report compares
/// like with like. A name listed twice is planned once.
pub fn plan(
    base: &TrainConfig,
    archs: &[Arch],
    seeds: u64,
    ablations: &[Ablation],
) -> Vec<RunSpec> {
    let mut settings: Vec<(String, TrainConfig)> = Vec::new();
    let mut add = |variant: String, cfg: TrainConfig| {
        // Two workers must never share a run directory.
        if !settings
            .iter()
            .any(|(v, c)| *v == variant && c.arch == cfg.arch)
        {
            settings.push((variant, cfg));
        }
    };
    for &arch in archs {
        add(
            "base".into(),
            TrainConfig {
                arch,
                ..base.clone()
            },
        );
    }
    for a in ablations {
        for (label, cfg) in a.variants(base) {
            add(label, cfg);
        }
    }
    let mut runs = Vec::new();
    for seed in 0..seeds {
        for (variant, cfg) in &settings {
            let config = TrainConfig {
                seed,
                ..cfg.clone()
            };
            let mut dir = PathBuf::new();
            if variant != "base" {
                dir.push(variant);
            }
            dir.push(config.arch.to_string());
            dir.push(format!("seed-{seed}"));
            runs.push(RunSpec {
                variant: variant.clone(),
                dir,
                config,
            });
        }
    }
    runs
}

/// The header of `plan.csv`.
pub const PLAN_HEADER: &str = "variant,arch,seed,iterations,dir";

/// `DIR/plan.csv`, the run list of the sweep in `dir`.
pub fn plan_path(dir: &Path) -> PathBuf {
    dir.join("plan.csv")
}

/// Writes `DIR/plan.csv` (the same bytes from every shard of one sweep).
pub fn write_plan(dir: &Path, runs: &[RunSpec]) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let mut s = format!("{PLAN_HEADER}\n");
    for r in runs {
        s.push_str(&format!(
            "{},{},{},{},{}\n",
            r.variant,
            r.config.arch,
            r.config.seed,
            r.config.ppo.iterations,
            r.dir.display()
        ));
    }
    let path = plan_path(dir);
    // Shards of one sweep write identical plans; other runs mean mixed sweeps. The same runs in
    // another order are a sweep planned by an earlier build (architecture-major): it goes on
    // in this order, its finished runs kept.
    let sorted = |t: &str| {
        let mut l: Vec<String> = t.lines().map(String::from).collect();
        l.sort();
        l
    };
    if let Ok(old) = std::fs::read_to_string(&path)
        && sorted(&old) != sorted(&s)
    {
        return Err(Error::Run(format!(
            "{} was planned with other settings ({}); repeat the planned settings or use \
             another sweep directory",
            path.display(),
            plan_difference(&old, &s)
        )));
    }
    fsutil::write_atomic(&path, s.as_bytes())
}

/// What differs between two plans' texts, named by the `experiment` option that makes it.
fn plan_difference(old: &str, new: &str) -> String {
    let rows = |text: &str| -> Vec<Vec<String>> {
        text.lines()
            .skip(1)
            .map(|l| l.split(',').map(String::from).collect())
            .collect()
    };
    let (old, new) = (rows(old), rows(new));
    // Column values in first-seen order, joined.
    let values = |rows: &[Vec<String>], c: usize| {
        let mut seen: Vec<&str> = Vec::new();
        for r in rows {
            if let Some(v) = r.get(c)
                && !seen.contains(&v.as_str())
            {
                seen.push(v);
            }
        }
        seen.join(",")
    };
    let seeds = |rows: &[Vec<String>]| {
        let max = rows
            .iter()
            .filter_map(|r| r.get(2)?.parse::<u64>().ok())
            .max();
        max.map_or_else(|| "0".to_string(), |m| (m + 1).to_string())
    };
    let named = [
        ("--iterations", values(&old, 3), values(&new, 3)),
        ("--seeds", seeds(&old), seeds(&new)),
        ("--arch", values(&old, 1), values(&new, 1)),
        ("--ablations (variants)", values(&old, 0), values(&new, 0)),
    ];
    match named.iter().find(|(_, a, b)| a != b) {
        Some((option, a, b)) => format!("{option}: planned {a}, asked {b}"),
        None => "the runs' directories".into(),
    }
}

/// What happened to one run.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    /// Already finished: skipped.
    Skipped,
    /// Another process is training it: skipped.
    Busy,
    /// Trained from scratch to its end.
    Trained,
    /// Resumed from the checkpoint at iteration `from` and trained to its end.
    Resumed {
        /// The iteration it resumed at.
        from: u64,
    },
    /// Stopped on request before its end, or not started after a stop.
    Stopped,
    /// Failed with this error.
    Failed(String),
}

/// Runs `runs` inside `dir` on `workers` threads (one run per worker, each single-threaded,
/// so results equal a sequential sweep's bits), skipping finished runs and resuming stopped
/// ones. `observe(run index, log)` sees every iteration and returns whether to go on: once it
/// says stop, each running run checkpoints and stops, and no other run starts.
pub fn run_sweep(
    dir: &Path,
    runs: &[RunSpec],
    workers: usize,
    checkpoint_every: usize,
    observe: &(dyn Fn(usize, &IterationLog) -> bool + Sync),
) -> Vec<Outcome> {
    let next = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    let outcomes = Mutex::new(vec![Outcome::Stopped; runs.len()]);
    let work = || {
        while !stop.load(Ordering::SeqCst) {
            let k = next.fetch_add(1, Ordering::SeqCst);
            let Some(run) = runs.get(k) else { break };
            let out = match one_run(&dir.join(&run.dir), run, checkpoint_every, &|log| {
                let go = !stop.load(Ordering::SeqCst) && observe(k, log);
                if !go {
                    stop.store(true, Ordering::SeqCst);
                }
                go
            }) {
                Ok(o) => o,
                Err(e) => Outcome::Failed(format!("{}: {e}", run.dir.display())),
            };
            outcomes.lock().unwrap_or_else(|p| p.into_inner())[k] = out;
        }
    };
    std::thread::scope(|s| {
        for _ in 1..workers.max(1) {
            s.spawn(work);
        }
        work();
    });
    outcomes.into_inner().unwrap_or_else(|p| p.into_inner())
}

/// A run of other settings is never skipped nor continued as this sweep's.
fn check_same(dir: &Path, theirs: &TrainConfig, run: &RunSpec) -> Result<()> {
    let mut theirs = theirs.clone();
    theirs.ppo.iterations = run.config.ppo.iterations;
    match config::diff(&theirs, &run.config).first() {
        Some((key, was, asked)) => Err(Error::Run(format!(
            "{} holds a run with other settings than this sweep's ({key}: the run has {was}, \
             the sweep asks {asked})",
            dir.display()
        ))),
        None => Ok(()),
    }
}

fn one_run(
    dir: &Path,
    run: &RunSpec,
    checkpoint_every: usize,
    observe: &dyn Fn(&IterationLog) -> bool,
) -> Result<Outcome> {
    let target = run.config.ppo.iterations;
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let lock = match RunLock::acquire(dir) {
        Ok(lock) => lock,
        Err(Error::Busy(_)) => return Ok(Outcome::Busy),
        Err(e) => return Err(e),
    };
    if let Some(eval) = crate::runs::archived(dir)? {
        // Kept without its checkpoint (runs::RunEvaluation): finished, or nothing to go on.
        check_same(dir, &eval.config, run)?;
        if eval.iteration >= target as u64 {
            return Ok(Outcome::Skipped);
        }
        return Err(Error::Run(format!(
            "{} holds a run kept without its checkpoint after {} of {target} iterations \
             (evaluation.bin only); it cannot be trained further",
            dir.display(),
            eval.iteration
        )));
    }
    let (start, from) = match run_status(dir)? {
        RunStatus::Empty => (Some(run.config.clone()), None),
        status => {
            let ck: Checkpoint = crate::checkpoint::load(&RunFiles::new(dir).checkpoint())?;
            check_same(dir, &ck.config, run)?;
            if matches!(status, RunStatus::Finished { iteration } if iteration >= target as u64) {
                return Ok(Outcome::Skipped);
            }
            (None, Some(ck.iteration))
        }
    };
    let mut stopped = false;
    let t = train_locked(&lock, start, Some(target), checkpoint_every, 1, |_, log| {
        let go = observe(log);
        stopped = !go;
        go
    })?;
    Ok(match from {
        _ if stopped && !t.finished() => Outcome::Stopped,
        Some(from) => Outcome::Resumed { from },
        None => Outcome::Trained,
    })
}
