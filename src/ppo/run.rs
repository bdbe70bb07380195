//! A training run in an output directory: `metrics.csv` (one deterministic row per iteration),
//! `timing.csv` (wall seconds), `checkpoint.bin` (atomic), `curves.svg`. A stopped run resumes
//! from its last checkpoint and ends with the same bytes as an uninterrupted one.

use super::{Checkpoint, IterationLog, TrainConfig, Trainer};
use crate::checkpoint;
use crate::error::{Error, Result};
use crate::fsutil;
use crate::render::{Chart, Series, grid_svg, moving_average};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The header of `metrics.csv` (SPEC 3's logged quantities).
pub const METRICS_HEADER: &str = "iteration,agent_steps,episode_reward,coverage,energy,connectivity,\
policy_loss,value_loss,entropy,approx_kl,clip_frac,explained_variance,shield_interventions";
/// The header of `timing.csv`.
pub const TIMING_HEADER: &str = "iteration,rollout_seconds,update_seconds";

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
            return Err(Error::Checkpoint(format!(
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

fn metrics_row(l: &IterationLog) -> String {
    let e = &l.episode;
    format!(
        "{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
        l.iteration,
        l.agent_steps,
        e.reward,
        e.coverage,
        e.energy,
        e.connectivity,
        l.policy_loss,
        l.value_loss,
        l.entropy,
        l.approx_kl,
        l.clip_frac,
        l.explained_variance,
        e.interventions
    )
}

/// Keeps the header and the first `rows` rows of a CSV file (atomically), so that a run killed
/// between two checkpoints resumes with exactly the rows its checkpoint accounts for.
fn truncate_csv(path: &Path, header: &str, rows: u64) -> Result<()> {
    let text = String::from_utf8(fsutil::read_bounded(path, 1 << 30)?)
        .map_err(|_| Error::Io(format!("{}: not UTF-8", path.display())))?;
    let mut lines = text.lines();
    if lines.next() != Some(header) {
        return Err(Error::Io(format!("{}: unexpected header", path.display())));
    }
    let kept: Vec<&str> = lines
        .filter(|l| !l.is_empty())
        .take(rows as usize)
        .collect();
    if (kept.len() as u64) < rows {
        return Err(Error::Io(format!(
            "{}: {} rows, the checkpoint is at iteration {rows}",
            path.display(),
            kept.len()
        )));
    }
    let mut out = String::with_capacity(text.len());
    out.push_str(header);
    out.push('\n');
    for l in kept {
        out.push_str(l);
        out.push('\n');
    }
    fsutil::write_atomic(path, out.as_bytes())
}

fn append(path: &Path, line: &str) -> Result<()> {
    let mut f = std::fs::OpenOptions::new()
        .append(true)
        .create(true)
        .open(path)
        .map_err(|e| Error::io(path, e))?;
    f.write_all(line.as_bytes())
        .and_then(|_| f.flush())
        .map_err(|e| Error::io(path, e))
}

/// Reads `metrics.csv` into columns by header name (for curves and reports).
pub fn read_metrics(path: &Path) -> Result<Vec<(String, Vec<f64>)>> {
    let text = String::from_utf8(fsutil::read_bounded(path, 1 << 30)?)
        .map_err(|_| Error::Io(format!("{}: not UTF-8", path.display())))?;
    let mut lines = text.lines();
    let header = lines
        .next()
        .ok_or_else(|| Error::Io(format!("{}: empty", path.display())))?;
    let mut cols: Vec<(String, Vec<f64>)> = header
        .split(',')
        .map(|h| (h.to_string(), Vec::new()))
        .collect();
    for (k, line) in lines.enumerate() {
        let cells: Vec<&str> = line.split(',').collect();
        if cells.len() != cols.len() {
            // A row cut by a kill: the run's checkpoint does not count it.
            break;
        }
        for (c, cell) in cols.iter_mut().zip(cells) {
            let v = cell.parse::<f64>().map_err(|_| {
                Error::Io(format!(
                    "{}: line {}: `{cell}` is not a number",
                    path.display(),
                    k + 2
                ))
            })?;
            c.1.push(v);
        }
    }
    Ok(cols)
}

/// Writes `curves.svg`: episode reward, coverage and energy against iteration, raw and
/// averaged over 10 iterations as the paper's curves are (§4.3).
pub fn write_curves(files: &RunFiles, title: &str) -> Result<()> {
    let cols = read_metrics(&files.metrics())?;
    let col = |name: &str| {
        cols.iter()
            .find(|c| c.0 == name)
            .map(|c| c.1.clone())
            .unwrap_or_default()
    };
    let x = col("iteration");
    let chart = |key: &str, label: &str| Chart {
        title: format!("{title}: {label}"),
        x_label: "iteration".into(),
        y_label: label.into(),
        series: vec![
            Series {
                name: "per iteration".into(),
                x: x.clone(),
                y: col(key),
                band: None,
            },
            Series {
                name: "10-iteration mean".into(),
                x: x.clone(),
                y: moving_average(&col(key), 10),
                band: None,
            },
        ],
    };
    let charts = [
        chart("episode_reward", "episode reward"),
        chart("coverage", "coverage index"),
        chart("energy", "energy index"),
        chart("connectivity", "connectivity rate"),
    ];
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
            fsutil::write_atomic(&files.metrics(), format!("{METRICS_HEADER}\n").as_bytes())?;
            fsutil::write_atomic(&files.timing(), format!("{TIMING_HEADER}\n").as_bytes())?;
            checkpoint::save(&files.checkpoint(), &t.checkpoint())?;
            t
        }
        (Some(_), RunStatus::Finished { iteration }) => {
            return Err(Error::Usage(format!(
                "{} already holds a finished run ({iteration} iterations); choose another --out or pass --resume",
                dir.display()
            )));
        }
        (Some(_), RunStatus::Stopped { iteration, of }) => {
            return Err(Error::Usage(format!(
                "{} holds a run stopped at iteration {iteration} of {of}; pass --resume to continue it",
                dir.display()
            )));
        }
        (None, RunStatus::Empty) => {
            return Err(Error::Usage(format!(
                "{} holds no run to resume",
                dir.display()
            )));
        }
        (None, _) => {
            let t = Trainer::from_checkpoint(checkpoint::load(&files.checkpoint())?)?;
            truncate_csv(&files.metrics(), METRICS_HEADER, t.iteration())?;
            truncate_csv(&files.timing(), TIMING_HEADER, t.iteration())?;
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
        append(&files.metrics(), &metrics_row(&log))?;
        append(
            &files.timing(),
            &format!(
                "{},{:.6},{:.6}\n",
                log.iteration, log.rollout_seconds, log.update_seconds
            ),
        )?;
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
