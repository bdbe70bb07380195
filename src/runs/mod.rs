//! A training run in an output directory ([`RunFiles`]): `config.json` (the configuration,
//! readable), `metrics.csv` (one deterministic row per iteration), `timing.csv` (wall seconds),
//! `cost.csv` (with the connectivity cost on: its rate and multiplier per iteration),
//! `mask_loss.csv` (with `ppo.mask_loss_coef` above 0: the auxiliary mask loss per iteration),
//! `warm_start.csv` (only with a warm start: its phase, cross-entropy and agreement per
//! iteration), `checkpoint.bin` (atomic), `curves.svg`. This module sits above [`crate::ppo`]:
//! training knows nothing of files.
//!
//! The checkpoint is the authority. A run starts by writing the checkpoint of iteration 0,
//! then the log headers, so a directory killed at any instant either holds no checkpoint (and
//! so no run: a fresh start overwrites whatever a start left there) or a checkpoint whose logs
//! are cut back to its iteration on resume, ending with the same bytes as an uninterrupted
//! run. `config.json` is written from the checkpoint's configuration right after it (and again
//! when a resume extends the run), so it tells what the checkpoint holds; it is never read
//! back as the run's settings, and `train --resume` and `show` rewrite a copy that differs
//! (edited, damaged or deleted) from the checkpoint, with a note naming the keys. The
//! checkpoint carries a digest of the metrics rows it accounts for, so a checkpoint
//! and a log of different runs are never stitched together. One process at a time trains in a
//! directory: it holds an advisory lock on `.lock`, which the system releases when the process
//! ends, however it ends.

pub mod config;
mod evaluation;
pub mod metrics;

pub use evaluation::{RunEvaluation, WayEvaluated, archived};

use crate::checkpoint;
use crate::error::{Error, Result};
use crate::fsutil;
use crate::ppo::{Checkpoint, IterationLog, TrainConfig, Trainer};
use crate::render::{Chart, Series, grid_svg, moving_average};
use metrics::{CostLog, MaskLoss, Metric, Table, Timing, Warm};
use std::path::{Path, PathBuf};

/// The file name of a run's [`RunEvaluation`] (`report` writes it).
pub const EVALUATION_FILE: &str = "evaluation.bin";

/// The files of a run directory.
#[derive(Debug, Clone)]
pub struct RunFiles {
    /// The directory.
    pub dir: PathBuf,
}

impl RunFiles {
    /// The files of `dir`.
    pub fn new(dir: &Path) -> Self {
        RunFiles {
            dir: dir.to_path_buf(),
        }
    }
    /// `checkpoint.bin`.
    pub fn checkpoint(&self) -> PathBuf {
        self.dir.join(CHECKPOINT)
    }
    /// `config.json`.
    pub fn config(&self) -> PathBuf {
        self.dir.join("config.json")
    }
    /// `metrics.csv`.
    pub fn metrics(&self) -> PathBuf {
        self.dir.join("metrics.csv")
    }
    /// `timing.csv`.
    pub fn timing(&self) -> PathBuf {
        self.dir.join("timing.csv")
    }
    /// `cost.csv` (runs with the connectivity cost on).
    pub fn cost(&self) -> PathBuf {
        self.dir.join("cost.csv")
    }
    /// `warm_start.csv` (written by a warm-started run only).
    pub fn warm_start(&self) -> PathBuf {
        self.dir.join("warm_start.csv")
    }
    /// `mask_loss.csv` (runs with `ppo.mask_loss_coef` above 0).
    pub fn mask_loss(&self) -> PathBuf {
        self.dir.join("mask_loss.csv")
    }
    /// `evaluation.bin`: the held-out evaluation of the finished run, written by `report`
    /// ([`RunEvaluation`]).
    pub fn evaluation(&self) -> PathBuf {
        self.dir.join(EVALUATION_FILE)
    }
    /// `curves.svg`.
    pub fn curves(&self) -> PathBuf {
        self.dir.join("curves.svg")
    }
    /// `.lock`, the advisory lock of the process training here.
    pub fn lock(&self) -> PathBuf {
        self.dir.join(".lock")
    }
}

/// The checkpoint's file name in a run directory.
const CHECKPOINT: &str = "checkpoint.bin";

/// The checkpoint `path` names: `path` itself, or the `checkpoint.bin` of the run directory
/// `path` (so that a run folder can be given wherever a checkpoint is asked for).
pub fn checkpoint_path(path: &Path) -> Result<PathBuf> {
    if !path.is_dir() {
        return Ok(path.to_path_buf());
    }
    let ck = RunFiles::new(path).checkpoint();
    if ck.exists() {
        Ok(ck)
    } else {
        Err(Error::Run(format!(
            "{} is a directory without {CHECKPOINT}: not a run directory, or its run has not \
             written its first checkpoint",
            path.display()
        )))
    }
}

/// The run directory `path` names: `path` itself, or the directory of the run's checkpoint
/// file `path` (`DIR/checkpoint.bin`).
pub fn run_dir(path: &Path) -> Result<PathBuf> {
    if path.is_dir() {
        return Ok(path.to_path_buf());
    }
    if !path.exists() {
        return Err(Error::Run(format!(
            "{} is not a run directory: it does not exist (train --out starts a run there)",
            path.display()
        )));
    }
    match path.parent() {
        Some(dir) if path.file_name() == Some(CHECKPOINT.as_ref()) => Ok(if dir == Path::new("") {
            PathBuf::from(".")
        } else {
            dir.to_path_buf()
        }),
        _ => Err(Error::Run(format!(
            "{} is a file, not a run directory (a run directory holds {CHECKPOINT}, \
             config.json and metrics.csv)",
            path.display()
        ))),
    }
}

/// The advisory lock of a run directory, held while it lives.
#[derive(Debug)]
pub struct RunLock {
    dir: PathBuf,
    _file: std::fs::File,
}

impl RunLock {
    /// Takes the lock of `dir` (which must exist), or fails with [`Error::Busy`] if another
    /// process holds it. A lock left by a killed process is released by the system, never
    /// stale.
    pub fn acquire(dir: &Path) -> Result<RunLock> {
        let path = RunFiles::new(dir).lock();
        let file = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .map_err(|e| Error::io(&path, e))?;
        match file.try_lock() {
            Ok(()) => {
                // Who trains here, for `show`; the lock, not this text, decides.
                use std::io::Write as _;
                let mut f = &file;
                let _ = f
                    .set_len(0)
                    .and_then(|()| write!(f, "{}", std::process::id()));
                Ok(RunLock {
                    dir: dir.to_path_buf(),
                    _file: file,
                })
            }
            Err(std::fs::TryLockError::WouldBlock) => Err(Error::Busy(format!(
                "{} is being trained by another process{}",
                dir.display(),
                lock_pid(&path).map_or_else(String::new, |p| format!(" (pid {p})"))
            ))),
            Err(std::fs::TryLockError::Error(e)) => Err(Error::io(&path, e)),
        }
    }
}

/// Whether a process trains in `dir` now (holds its lock), and then its process id if it
/// wrote one: `None` when no process trains there.
pub fn trainer(dir: &Path) -> Option<Option<u32>> {
    let path = RunFiles::new(dir).lock();
    // Read-only and without creating it: looking leaves the directory as it is.
    let file = std::fs::File::open(&path).ok()?;
    match file.try_lock_shared() {
        Err(std::fs::TryLockError::WouldBlock) => Some(lock_pid(&path)),
        _ => None,
    }
}

/// The process id the holder of the lock file `path` wrote in it, if any.
fn lock_pid(path: &Path) -> Option<u32> {
    let text = fsutil::read_bounded(path, 32).ok()?;
    String::from_utf8_lossy(&text).trim().parse().ok()
}

/// Why `dir` holds no run to resume, if it holds none.
fn nothing_to_resume(dir: &Path) -> Option<Error> {
    let files = RunFiles::new(dir);
    if !dir.is_dir() {
        Some(match run_dir(dir) {
            Err(e) => e,
            Ok(d) => Error::Run(format!(
                "{} is a checkpoint file: resume its run directory {}",
                dir.display(),
                d.display()
            )),
        })
    } else if !files.checkpoint().exists() {
        let hint = if files.evaluation().exists() {
            " (a finished run kept without its checkpoint: it can be reported, not trained)"
        } else if files.metrics().exists() {
            " (it stopped before its first checkpoint: start it again)"
        } else {
            ""
        };
        Some(Error::Run(format!(
            "{} holds no run to resume{hint}",
            dir.display()
        )))
    } else {
        None
    }
}

/// The checkpoint of the run in `dir`, or an error that says why there is none to resume.
pub fn load_run(dir: &Path) -> Result<Checkpoint> {
    match nothing_to_resume(dir) {
        Some(e) => Err(e),
        None => checkpoint::load(&RunFiles::new(dir).checkpoint()),
    }
}

/// What a directory holds.
#[derive(Debug, Clone, PartialEq)]
pub enum RunStatus {
    /// No run files.
    Empty,
    /// A checkpoint at `iteration` of `of`.
    Stopped {
        /// Iterations done.
        iteration: u64,
        /// Iterations configured.
        of: u64,
    },
    /// A checkpoint whose configured iterations are all done.
    Finished {
        /// Iterations done.
        iteration: u64,
    },
}

/// Reads what `dir` holds; a damaged checkpoint is an error naming it, and so is a finished run
/// kept without its checkpoint (its `evaluation.bin` only). Otherwise, without a checkpoint a
/// directory holds no run, whatever a start that never checkpointed left in it.
pub fn run_status(dir: &Path) -> Result<RunStatus> {
    let f = RunFiles::new(dir);
    if !f.checkpoint().exists() {
        if f.evaluation().exists() {
            // Never start afresh over a kept result (RunEvaluation).
            return Err(Error::Run(format!(
                "{} holds a finished run kept without its checkpoint (evaluation.bin): it can \
                 be reported, not trained; choose another directory",
                dir.display()
            )));
        }
        return Ok(RunStatus::Empty);
    }
    let ck: Checkpoint = checkpoint::load(&f.checkpoint())?;
    let of = ck.config.ppo.iterations as u64;
    Ok(if ck.iteration >= of {
        RunStatus::Finished {
            iteration: ck.iteration,
        }
    } else {
        RunStatus::Stopped {
            iteration: ck.iteration,
            of,
        }
    })
}

/// Why a run cannot start in `dir`, which holds `status`.
fn occupied(dir: &Path, status: &RunStatus) -> Error {
    let d = dir.display();
    Error::Run(match status {
        RunStatus::Finished { iteration } => format!(
            "{d} already holds a finished run ({iteration} iterations); choose another \
             directory, or extend it with --resume {d} --iterations N"
        ),
        RunStatus::Stopped { iteration, of } => format!(
            "{d} holds a run stopped at iteration {iteration} of {of}; continue it with \
             --resume {d}"
        ),
        RunStatus::Empty => format!("{d} holds no run"),
    })
}

/// Fails with [`Error::Busy`] if another process trains in `dir` now (a check before the
/// fact: [`train_in`] takes the lock for good).
pub fn check_free(dir: &Path) -> Result<()> {
    if dir.is_dir() {
        RunLock::acquire(dir)?;
    }
    Ok(())
}

/// Checks that a fresh run may start in `dir` (which [`train_in`] checks again under the run's
/// lock): it does not exist, or holds no run and no process trains there.
pub fn check_fresh(dir: &Path) -> Result<()> {
    if dir.is_file() {
        return Err(Error::Run(format!(
            "{} is a file, not a directory for a run",
            dir.display()
        )));
    }
    check_free(dir)?;
    match run_status(dir)? {
        RunStatus::Empty => Ok(()),
        status => Err(occupied(dir, &status)),
    }
}

/// The columns `curves.svg` draws, as the paper's curves (§4.3).
const CURVES: [Metric; 4] = [
    Metric::EpisodeReward,
    Metric::Coverage,
    Metric::Energy,
    Metric::Connectivity,
];

/// Writes `curves.svg`: episode reward, coverage, energy and connectivity against iteration,
/// raw and averaged over 10 iterations as the paper's curves are (§4.3).
pub fn write_curves(files: &RunFiles, title: &str) -> Result<()> {
    let table = Table::<Metric>::read(&files.metrics())?;
    let x = table.column(Metric::Iteration).to_vec();
    let charts: Vec<Chart> = CURVES
        .iter()
        .map(|&m| {
            let y = table.column(m).to_vec();
            Chart {
                title: format!("{title}: {}", m.label()),
                x_label: "iteration".into(),
                y_label: m.label().into(),
                series: vec![
                    Series::new("per iteration", x.clone(), y.clone()),
                    Series::new("10-iteration mean", x.clone(), moving_average(&y, 10)),
                ],
                ..Chart::default()
            }
        })
        .collect();
    fsutil::write_atomic(&files.curves(), grid_svg(&charts, 2).as_bytes())
}

/// Trains in `dir`: a fresh run from `start`, or (`None`) the run the directory holds, to
/// `iterations` if given. Refuses to start over a run already in `dir`; resuming a finished run
/// that `iterations` does not extend changes nothing. Checkpoints every `checkpoint_every`
/// iterations, at the end, and when `observe` (which sees each iteration) returns false to
/// stop: the next resume continues from there.
pub fn train_in(
    dir: &Path,
    start: Option<TrainConfig>,
    iterations: Option<usize>,
    checkpoint_every: usize,
    threads: usize,
    observe: impl FnMut(&Trainer, &IterationLog) -> bool,
) -> Result<Trainer> {
    if start.is_some() {
        check_fresh(dir)?;
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    } else if let Some(e) = nothing_to_resume(dir) {
        return Err(e);
    }
    let lock = RunLock::acquire(dir)?;
    train_locked(&lock, start, iterations, checkpoint_every, threads, observe)
}

/// [`train_in`] in the directory whose lock the caller holds (so that it can decide what to
/// do from the directory's state with no other process changing it meanwhile).
pub fn train_locked(
    lock: &RunLock,
    start: Option<TrainConfig>,
    iterations: Option<usize>,
    checkpoint_every: usize,
    threads: usize,
    mut observe: impl FnMut(&Trainer, &IterationLog) -> bool,
) -> Result<Trainer> {
    let dir = lock.dir.as_path();
    let files = RunFiles::new(dir);
    // Under the run's lock: every temp file here is a dead writer's.
    fsutil::remove_stale_temps(dir, None)?;
    let status = run_status(dir)?;
    let mut trainer = match (start, status) {
        (Some(cfg), RunStatus::Empty) => {
            let t = Trainer::new(cfg)?;
            // The checkpoint first: once it exists, the run resumes from any later instant.
            checkpoint::save(&files.checkpoint(), &t.checkpoint())?;
            write_config(&files, t.config())?;
            metrics::create::<Metric>(&files.metrics())?;
            metrics::create::<Timing>(&files.timing())?;
            if t.config().ppo.connectivity_cost.is_on() {
                metrics::create::<CostLog>(&files.cost())?;
            }
            if t.config().warm_start.is_on() {
                metrics::create::<Warm>(&files.warm_start())?;
            }
            if t.config().ppo.mask_loss_coef > 0.0 {
                metrics::create::<MaskLoss>(&files.mask_loss())?;
            }
            t
        }
        (Some(_), status) => return Err(occupied(dir, &status)),
        (None, RunStatus::Empty) => {
            return Err(Error::Run(format!(
                "{} holds no run to resume",
                dir.display()
            )));
        }
        (None, status) => {
            let path = files.checkpoint();
            // Trainer::from_checkpoint's refusals (another arithmetic, an inconsistent state)
            // name the file, as the load's do.
            let mut t = Trainer::from_checkpoint(checkpoint::load(&path)?)
                .map_err(|e| checkpoint::named(&path, e))?;
            if let RunStatus::Finished { iteration } = status
                && iterations.is_none_or(|k| k as u64 <= iteration)
            {
                // Nothing to train: leave every file as it is (a lower target still errs).
                if let Some(k) = iterations {
                    t.set_iterations(k)?;
                }
                return Ok(t);
            }
            let digest = metrics::truncate::<Metric>(&files.metrics(), t.iteration())?;
            if digest != t.log_digest() {
                return Err(Error::Run(format!(
                    "{}: metrics.csv is not the log of checkpoint.bin (another run's checkpoint or an edited log); refusing to mix two runs",
                    dir.display()
                )));
            }
            metrics::truncate::<Timing>(&files.timing(), t.iteration())?;
            if t.config().ppo.connectivity_cost.is_on() {
                metrics::truncate::<CostLog>(&files.cost(), t.iteration())?;
            }
            if t.config().warm_start.is_on() {
                metrics::truncate::<Warm>(&files.warm_start(), t.iteration())?;
            }
            if t.config().ppo.mask_loss_coef > 0.0 {
                metrics::truncate::<MaskLoss>(&files.mask_loss(), t.iteration())?;
            }
            t
        }
    };
    if let Some(k) = iterations {
        trainer.set_iterations(k)?;
    }
    // Rewritten on a resume too: a new end of the run changes `ppo.iterations`.
    write_config(&files, trainer.config())?;
    trainer.set_threads(threads);
    let every = checkpoint_every.max(1) as u64;
    let title = trainer.config().arch.to_string();
    while !trainer.finished() {
        let log = trainer.iterate()?;
        let digest = metrics::append::<Metric>(&files.metrics(), &log, trainer.log_digest())?;
        trainer.set_log_digest(digest);
        metrics::append::<Timing>(&files.timing(), &log, 0)?;
        if trainer.config().ppo.connectivity_cost.is_on() {
            metrics::append::<CostLog>(&files.cost(), &log, 0)?;
        }
        if log.warm.is_some() {
            metrics::append::<Warm>(&files.warm_start(), &log, 0)?;
        }
        if trainer.config().ppo.mask_loss_coef > 0.0 {
            metrics::append::<MaskLoss>(&files.mask_loss(), &log, 0)?;
        }
        let saved = log.iteration % every == 0 || trainer.finished();
        if saved {
            checkpoint::save(&files.checkpoint(), &trainer.checkpoint())?;
            write_curves(&files, &title)?;
        }
        if !observe(&trainer, &log) {
            if !saved {
                checkpoint::save(&files.checkpoint(), &trainer.checkpoint())?;
                write_curves(&files, &title)?;
            }
            return Ok(trainer);
        }
    }
    Ok(trainer)
}

/// Writes `config.json` of `cfg` (atomically) unless it already holds that text.
pub fn write_config(files: &RunFiles, cfg: &TrainConfig) -> Result<()> {
    let text = config::to_json(cfg);
    if std::fs::read(files.config()).is_ok_and(|old| old == text.as_bytes()) {
        return Ok(());
    }
    fsutil::write_atomic(&files.config(), text.as_bytes())
}
