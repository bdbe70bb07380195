//! A training run in an output directory ([`RunFiles`]): `metrics.csv` (one deterministic row
//! per iteration), `timing.csv` (wall seconds), `checkpoint.bin` (atomic), `curves.svg`. A
//! stopped run resumes from its last checkpoint and ends with the same bytes as an
//! uninterrupted one. This module sits above [`crate::ppo`]: training knows nothing of files.

pub mod metrics;

use crate::checkpoint;
use crate::error::{Error, Result};
use crate::fsutil;
use crate::ppo::{Checkpoint, IterationLog, TrainConfig, Trainer};
use crate::render::{Chart, Series, grid_svg, moving_average};
use metrics::{Metric, Table, Timing};
use std::path::{Path, PathBuf};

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
        self.dir.join("checkpoint.bin")
    }
    /// `metrics.csv`.
    pub fn metrics(&self) -> PathBuf {
        self.dir.join("metrics.csv")
    }
    /// `timing.csv`.
    pub fn timing(&self) -> PathBuf {
        self.dir.join("timing.csv")
    }
    /// `curves.svg`.
    pub fn curves(&self) -> PathBuf {
        self.dir.join("curves.svg")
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

/// Reads what `dir` holds; a damaged checkpoint is an error naming it.
pub fn run_status(dir: &Path) -> Result<RunStatus> {
    let f = RunFiles::new(dir);
    if !f.checkpoint().exists() {
        if f.metrics().exists() {
            return Err(Error::Run(format!(
                "{} has metrics.csv but no checkpoint.bin to resume from",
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
            }
        })
        .collect();
    fsutil::write_atomic(&files.curves(), grid_svg(&charts, 2).as_bytes())
}

/// Trains in `dir`: a fresh run from `start`, or (`None`) the run the directory holds, to
/// `iterations` if given. Refuses to start over a run already in `dir`. Checkpoints every
/// `checkpoint_every` iterations and at the end. `observe` sees each iteration and returns
/// whether to go on: stopping early is like a kill, the next resume redoes what the last
/// checkpoint does not hold.
pub fn train_in(
    dir: &Path,
    start: Option<TrainConfig>,
    iterations: Option<usize>,
    checkpoint_every: usize,
    threads: usize,
    mut observe: impl FnMut(&Trainer, &IterationLog) -> bool,
) -> Result<Trainer> {
    let files = RunFiles::new(dir);
    let status = run_status(dir)?;
    let mut trainer = match (start, status) {
        (Some(cfg), RunStatus::Empty) => {
            std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
            let t = Trainer::new(cfg)?;
            metrics::create::<Metric>(&files.metrics())?;
            metrics::create::<Timing>(&files.timing())?;
            checkpoint::save(&files.checkpoint(), &t.checkpoint())?;
            t
        }
        (Some(_), RunStatus::Finished { iteration }) => {
            return Err(Error::Run(format!(
                "{} already holds a finished run ({iteration} iterations); choose another directory or resume it",
                dir.display()
            )));
        }
        (Some(_), RunStatus::Stopped { iteration, of }) => {
            return Err(Error::Run(format!(
                "{} holds a run stopped at iteration {iteration} of {of}; resume it to continue",
                dir.display()
            )));
        }
        (None, RunStatus::Empty) => {
            return Err(Error::Run(format!(
                "{} holds no run to resume",
                dir.display()
            )));
        }
        (None, _) => {
            let t = Trainer::from_checkpoint(checkpoint::load(&files.checkpoint())?)?;
            metrics::truncate::<Metric>(&files.metrics(), t.iteration())?;
            metrics::truncate::<Timing>(&files.timing(), t.iteration())?;
            t
        }
    };
    if let Some(k) = iterations {
        trainer.set_iterations(k)?;
    }
    trainer.set_threads(threads);
    let every = checkpoint_every.max(1) as u64;
    let title = trainer.config().arch.to_string();
    while !trainer.finished() {
        let log = trainer.iterate()?;
        metrics::append::<Metric>(&files.metrics(), &log)?;
        metrics::append::<Timing>(&files.timing(), &log)?;
        if log.iteration % every == 0 || trainer.finished() {
            checkpoint::save(&files.checkpoint(), &trainer.checkpoint())?;
            write_curves(&files, &title)?;
        }
        if !observe(&trainer, &log) {
            return Ok(trainer);
        }
    }
    // Resuming a finished run rewrites the same bytes: its files are whole either way.
    checkpoint::save(&files.checkpoint(), &trainer.checkpoint())?;
    write_curves(&files, &title)?;
    Ok(trainer)
}
