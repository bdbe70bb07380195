//! The CSV files a run writes, each from one column table: `metrics.csv` (one deterministic
//! row per iteration, [`Metric`]), `timing.csv` (wall seconds, [`Timing`]), and only when the
//! run has them, so that the other runs' files keep their columns: `cost.csv` (the connectivity
//! cost's rate and multiplier, [`CostLog`]), `warm_start.csv` (the warm start's phase,
//! cross-entropy and agreement, [`Warm`]) and `mask_loss.csv` (the auxiliary mask loss,
//! [`MaskLoss`]).
//! The header, the row writer, the reader, the curves and the report all take their columns
//! from these tables.

use crate::checkpoint;
use crate::error::{Error, Result};
use crate::fsutil;
use crate::ppo::IterationLog;
use std::fmt;
use std::path::Path;

/// The columns of `metrics.csv` (docs/scenario.md §3's logged quantities), in file order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Metric {
    /// Iterations completed, from 1.
    Iteration,
    /// Agent steps collected so far.
    AgentSteps,
    /// Mean episode reward over the parallel scenarios (§3.1.3).
    EpisodeReward,
    /// Mean coverage index (§4.1).
    Coverage,
    /// Mean energy index (§4.1).
    Energy,
    /// Mean share of connected steps.
    Connectivity,
    /// Mean clipped-surrogate loss over the minibatch updates.
    PolicyLoss,
    /// Mean value loss.
    ValueLoss,
    /// Mean policy entropy.
    Entropy,
    /// Mean approximate KL divergence.
    ApproxKl,
    /// Mean fraction of clipped ratios.
    ClipFrac,
    /// Explained variance of the rollout's values.
    ExplainedVariance,
    /// Moves undone by the shield, total over the iteration's episodes.
    ShieldInterventions,
    /// Mean probability mass the action mask removed from the rollout policy (0 without it).
    MaskHit,
}

crate::named!(Metric, "metrics.csv", "metrics column", [
    Iteration => "iteration",
    AgentSteps => "agent_steps",
    EpisodeReward => "episode_reward",
    Coverage => "coverage",
    Energy => "energy",
    Connectivity => "connectivity",
    PolicyLoss => "policy_loss",
    ValueLoss => "value_loss",
    Entropy => "entropy",
    ApproxKl => "approx_kl",
    ClipFrac => "clip_frac",
    ExplainedVariance => "explained_variance",
    ShieldInterventions => "shield_interventions",
    MaskHit => "mask_hit",
]);

/// The columns of `timing.csv`, in file order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Timing {
    /// Iterations completed, from 1.
    Iteration,
    /// Wall seconds of the rollout.
    RolloutSeconds,
    /// Wall seconds of the update.
    UpdateSeconds,
}

crate::named!(Timing, "timing.csv", "timing column", [
    Iteration => "iteration",
    RolloutSeconds => "rollout_seconds",
    UpdateSeconds => "update_seconds",
]);

/// The columns of `cost.csv`, written only by runs with the connectivity cost on
/// (docs/scenario.md §1.7), so that other runs' files stay as they were.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum CostLog {
    /// Iterations completed, from 1.
    Iteration,
    /// Moves charged per agent step of the rollout.
    CostRate,
    /// The multiplier the rollout's rewards were shaped with.
    Lambda,
}

crate::named!(CostLog, "cost.csv", "cost column", [
    Iteration => "iteration",
    CostRate => "cost_rate",
    Lambda => "lambda",
]);

/// The columns of `mask_loss.csv`, written only by runs with `ppo.mask_loss_coef` above 0
/// (docs/scenario.md §3), so that other runs' files stay as they were.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum MaskLoss {
    /// Iterations completed, from 1.
    Iteration,
    /// Mean `-ln P_allowed` over the update's minibatches (unweighted).
    MaskLoss,
}

crate::named!(MaskLoss, "mask_loss.csv", "mask-loss column", [
    Iteration => "iteration",
    MaskLoss => "mask_loss",
]);

/// The columns of `warm_start.csv` (docs/scenario.md §3.2), written by a warm-started run only,
/// in file order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Warm {
    /// Iterations completed, from 1.
    Iteration,
    /// The iteration's phase: 0 clone, 1 dagger, 2 critic-warmup, 3 ppo.
    Phase,
    /// The weight of the cross-entropy to the heuristic in the iteration's update.
    CeWeight,
    /// Mean `-log pi(a_heur | o)` over the rollout, under the rollout policy.
    CeLoss,
    /// Share of the rollout's samples whose greedy action is the heuristic's.
    Agreement,
}

crate::named!(Warm, "warm_start.csv", "warm-start column", [
    Iteration => "iteration",
    Phase => "phase",
    CeWeight => "ce_weight",
    CeLoss => "ce_loss",
    Agreement => "agreement",
]);

/// One cell of a row, formatted as the file stores it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Cell {
    /// A count, as an integer.
    Count(u64),
    /// A real number, shortest round-trip form.
    Real(f64),
    /// Wall seconds, to the microsecond.
    Seconds(f64),
}

impl fmt::Display for Cell {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Cell::Count(k) => write!(f, "{k}"),
            Cell::Real(x) => write!(f, "{x}"),
            Cell::Seconds(s) => write!(f, "{s:.6}"),
        }
    }
}

impl Metric {
    /// What a chart calls it.
    pub fn label(self) -> &'static str {
        match self {
            Metric::EpisodeReward => "episode reward",
            Metric::Coverage => "coverage index",
            Metric::Energy => "energy index",
            Metric::Connectivity => "connectivity rate",
            other => other.name(),
        }
    }
}

/// A CSV file of one column table.
pub trait Schema: Copy + Eq + 'static {
    /// Every column, in file order.
    const COLUMNS: &'static [Self];
    /// The column's header name.
    fn column_name(self) -> &'static str;
    /// The column's cell in an iteration's row.
    fn cell(self, l: &IterationLog) -> Cell;

    /// The header line (without newline).
    fn header() -> String {
        let names: Vec<&str> = Self::COLUMNS.iter().map(|c| c.column_name()).collect();
        names.join(",")
    }

    /// The row of an iteration, with its newline.
    fn row(l: &IterationLog) -> String {
        let cells: Vec<String> = Self::COLUMNS
            .iter()
            .map(|c| c.cell(l).to_string())
            .collect();
        format!("{}\n", cells.join(","))
    }
}

impl Schema for Metric {
    const COLUMNS: &'static [Self] = &Metric::ALL;
    fn column_name(self) -> &'static str {
        self.name()
    }
    fn cell(self, l: &IterationLog) -> Cell {
        let e = &l.episode;
        match self {
            Metric::Iteration => Cell::Count(l.iteration),
            Metric::AgentSteps => Cell::Count(l.agent_steps),
            Metric::EpisodeReward => Cell::Real(e.reward),
            Metric::Coverage => Cell::Real(e.coverage),
            Metric::Energy => Cell::Real(e.energy),
            Metric::Connectivity => Cell::Real(e.connectivity),
            Metric::PolicyLoss => Cell::Real(l.policy_loss),
            Metric::ValueLoss => Cell::Real(l.value_loss),
            Metric::Entropy => Cell::Real(l.entropy),
            Metric::ApproxKl => Cell::Real(l.approx_kl),
            Metric::ClipFrac => Cell::Real(l.clip_frac),
            Metric::ExplainedVariance => Cell::Real(l.explained_variance),
            Metric::ShieldInterventions => Cell::Count(e.interventions as u64),
            Metric::MaskHit => Cell::Real(l.mask_hit),
        }
    }
}

impl Schema for Warm {
    const COLUMNS: &'static [Self] = &Warm::ALL;
    fn column_name(self) -> &'static str {
        self.name()
    }
    fn cell(self, l: &IterationLog) -> Cell {
        let w = l.warm.unwrap_or_default();
        match self {
            Warm::Iteration => Cell::Count(l.iteration),
            Warm::Phase => Cell::Count(w.phase.index()),
            Warm::CeWeight => Cell::Real(w.ce_weight),
            Warm::CeLoss => Cell::Real(w.ce_loss),
            Warm::Agreement => Cell::Real(w.agreement),
        }
    }
}

impl Schema for Timing {
    const COLUMNS: &'static [Self] = &Timing::ALL;
    fn column_name(self) -> &'static str {
        self.name()
    }
    fn cell(self, l: &IterationLog) -> Cell {
        match self {
            Timing::Iteration => Cell::Count(l.iteration),
            Timing::RolloutSeconds => Cell::Seconds(l.rollout_seconds),
            Timing::UpdateSeconds => Cell::Seconds(l.update_seconds),
        }
    }
}

impl Schema for MaskLoss {
    const COLUMNS: &'static [Self] = &MaskLoss::ALL;
    fn column_name(self) -> &'static str {
        self.name()
    }
    fn cell(self, l: &IterationLog) -> Cell {
        match self {
            MaskLoss::Iteration => Cell::Count(l.iteration),
            MaskLoss::MaskLoss => Cell::Real(l.mask_loss),
        }
    }
}

impl Schema for CostLog {
    const COLUMNS: &'static [Self] = &CostLog::ALL;
    fn column_name(self) -> &'static str {
        self.name()
    }
    fn cell(self, l: &IterationLog) -> Cell {
        match self {
            CostLog::Iteration => Cell::Count(l.iteration),
            CostLog::CostRate => Cell::Real(l.cost_rate),
            CostLog::Lambda => Cell::Real(l.lambda),
        }
    }
}

/// A CSV file of schema `S`, read into columns.
#[derive(Debug, Clone, PartialEq)]
pub struct Table<S> {
    columns: Vec<Vec<f64>>,
    _schema: std::marker::PhantomData<S>,
}

/// The largest metrics or timing file read (a run of 10 M iterations is about 2 GB; one of the
/// paper's 2,000 iterations about 400 KB).
const MAX_BYTES: u64 = 1 << 30;

impl<S: Schema> Table<S> {
    /// Reads `path`; its header must be `S`'s. A last row cut short (a kill during a write) is
    /// dropped: the run's checkpoint does not count it.
    pub fn read(path: &Path) -> Result<Self> {
        let text = read_text(path)?;
        let mut lines = text.lines();
        check_header::<S>(path, lines.next())?;
        let mut columns = vec![Vec::new(); S::COLUMNS.len()];
        for (k, line) in lines.enumerate() {
            let cells: Vec<&str> = line.split(',').collect();
            if cells.len() != columns.len() {
                break;
            }
            for (c, cell) in columns.iter_mut().zip(cells) {
                let v = cell.parse::<f64>().map_err(|_| {
                    Error::Io(format!(
                        "{}: line {}: `{cell}` is not a number",
                        path.display(),
                        k + 2
                    ))
                })?;
                c.push(v);
            }
        }
        Ok(Table {
            columns,
            _schema: std::marker::PhantomData,
        })
    }

    /// The values of `column`, one per row.
    pub fn column(&self, column: S) -> &[f64] {
        let k = S::COLUMNS
            .iter()
            .position(|c| *c == column)
            .expect("a column of the schema");
        &self.columns[k]
    }

    /// Rows read.
    pub fn rows(&self) -> usize {
        self.columns.first().map_or(0, Vec::len)
    }

    /// Keeps the first `rows` rows.
    pub fn truncate(&mut self, rows: usize) {
        for c in &mut self.columns {
            c.truncate(rows);
        }
    }
}

fn read_text(path: &Path) -> Result<String> {
    String::from_utf8(fsutil::read_bounded(path, MAX_BYTES)?)
        .map_err(|_| Error::Io(format!("{}: not UTF-8", path.display())))
}

fn check_header<S: Schema>(path: &Path, line: Option<&str>) -> Result<()> {
    match line {
        Some(h) if h == S::header() => Ok(()),
        Some(_) => Err(Error::Io(format!("{}: unexpected header", path.display()))),
        None => Err(Error::Io(format!("{}: empty", path.display()))),
    }
}

/// Writes a file of schema `S` holding its header alone (atomically).
pub fn create<S: Schema>(path: &Path) -> Result<()> {
    fsutil::write_atomic(path, format!("{}\n", S::header()).as_bytes())
}

/// Appends the row of `l` to a file of schema `S`; returns `digest` extended by the row (the
/// digest of a log is that of its rows' bytes, [`crate::checkpoint::fnv1a`]).
pub fn append<S: Schema>(path: &Path, l: &IterationLog, digest: u64) -> Result<u64> {
    use std::io::Write;
    let row = S::row(l);
    let mut f = std::fs::OpenOptions::new()
        .append(true)
        .create(true)
        .open(path)
        .map_err(|e| Error::io(path, e))?;
    f.write_all(row.as_bytes())
        .and_then(|_| f.flush())
        .map_err(|e| Error::io(path, e))?;
    Ok(checkpoint::fnv1a_extend(digest, row.as_bytes()))
}

/// Keeps the header and the first `rows` rows of a file of schema `S` (atomically), so that a
/// run killed between two checkpoints resumes with exactly the rows its checkpoint accounts
/// for; returns the digest of those rows. A missing file is written with its header when no
/// row is needed (a run killed between its first checkpoint and its logs).
pub fn truncate<S: Schema>(path: &Path, rows: u64) -> Result<u64> {
    if rows == 0 && !path.exists() {
        create::<S>(path)?;
        return Ok(checkpoint::FNV_BASIS);
    }
    let text = read_text(path)?;
    let mut lines = text.lines();
    check_header::<S>(path, lines.next())?;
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
    out.push_str(&S::header());
    out.push('\n');
    let mut digest = checkpoint::FNV_BASIS;
    for l in kept {
        let at = out.len();
        out.push_str(l);
        out.push('\n');
        digest = checkpoint::fnv1a_extend(digest, &out.as_bytes()[at..]);
    }
    fsutil::write_atomic(path, out.as_bytes())?;
    Ok(digest)
}
