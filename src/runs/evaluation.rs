//! A finished run's held-out evaluation (`evaluation.bin`), which stands for the run once its
//! checkpoint is gone: `report` writes and reads it, `experiment` skips the runs that hold one,
//! and `train` refuses to start over one.

use super::RunFiles;
use crate::checkpoint;
use crate::env::EpisodeMetrics;
use crate::error::Result;
use crate::ppo::TrainConfig;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// A finished run's held-out evaluation, as `report` computed it from the run's checkpoint,
/// kept in the run's `evaluation.bin` (in the checkpoint container: versioned, checksummed,
/// read with a size limit). A finished run that holds it needs no `checkpoint.bin` for
/// `report` (which then reads the evaluation instead of recomputing it) nor for `experiment`
/// (which skips it), so a sweep can be kept, committed or moved between machines without its
/// checkpoints (a tenth of its size), and still be reported and continued. With its checkpoint
/// present a run is always evaluated afresh and this file rewritten.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunEvaluation {
    /// The run's configuration.
    pub config: TrainConfig,
    /// Iterations the evaluated policy was trained for.
    pub iteration: u64,
    /// Each way of acting evaluated (sampled, greedy, and with a safety layer raw), in the
    /// report's order.
    pub ways: Vec<WayEvaluated>,
}

/// One way of acting of a [`RunEvaluation`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WayEvaluated {
    /// `None` for sampling as trained; `greedy`; `raw` (no mask, no shield).
    pub acting: Option<String>,
    /// Every held-out episode's metrics (maps of seed [`crate::report::EVAL_SEED`] + the run's seed).
    pub episodes: Vec<EpisodeMetrics>,
    /// The mask-hit rate of its decisions ([`crate::ppo::Learned::mask_hit`]), when masked.
    pub mask_hit: Option<f64>,
}

/// The evaluation of the finished run in `dir` when the run is kept without its checkpoint
/// (see [`RunEvaluation`]); `None` when it has a checkpoint or no evaluation.
pub fn archived(dir: &Path) -> Result<Option<RunEvaluation>> {
    let files = RunFiles::new(dir);
    if files.checkpoint().exists() || !files.evaluation().exists() {
        return Ok(None);
    }
    checkpoint::load(&files.evaluation()).map(Some)
}
