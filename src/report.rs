//! `sbppo report DIR`: whatever runs of a sweep exist, summarised the way the paper reads
//! them (§4.3, Figs 4-11), with intervals over seeds and the baselines on the same seeds.
//!
//! Writes into `DIR/report/`:
//! - `summary.md`: per variant the training and held-out evaluation tables (mean ± 95% t
//!   interval over seeds), the robust aggregates rliable recommends for few seeds (interquartile
//!   mean with a 95% stratified bootstrap interval, [`iqm`], [`bootstrap_ci`]), with all six
//!   architectures the paper's three architecture claims as contrasts paired by seed, the
//!   ablation comparison, the gaps (missing, partial, damaged runs) and the wall times;
//! - `<metric>-without-aggregator.svg` / `<metric>-with-aggregator.svg` for reward, coverage,
//!   energy and connectivity (Figs 4-9: the three critic designs as lines, mean over seeds with
//!   the 95% t interval of that mean as a band, moving averages as the paper's, against
//!   iterations or episodes; the two figures of a metric on the same y range), with `hover`
//!   and `heuristic` as reference lines (their held-out evaluation; for a masked sweep the
//!   heuristic held to the mask). Under the shield, which keeps connectivity at 1, the share of
//!   moves it undid (`undone-...svg`) stands for connectivity. Titles name the experiment (the
//!   sweep directory's name) and its regime; a warm start's phases are marked;
//! - `ablations-<metric>.svg` when the sweep has ablations: gcn-shared of each variant, with
//!   each masked variant's masked heuristic;
//! - `scene-before-training.svg` / `scene-after-training.svg` (Figs 10-11).
//!
//! A figure without data, or whose lines hold one value everywhere, is not written.
//!
//! Into each finished run's directory it writes `evaluation.bin`, the run's held-out evaluation
//! ([`RunEvaluation`]), which stands for the run once its checkpoint is gone.
//!
//! # The marl-eval export
//!
//! [`Options::marl_eval`] also writes the results in marl-eval's raw-data JSON layout
//! (`environment -> task -> algorithm -> run -> step_k ... absolute_metrics`), which
//! marl-eval's `data_process_pipeline` and `create_matrices_for_rliable` read:
//!
//! - environment `sbppo`, task `base`: every architecture and baseline of the base setting;
//! - with ablations, environment `sbppo-ablations`: one task per variant (`base` included),
//!   each with `gcn-shared` and the baselines (marl-eval needs the same algorithms in every
//!   task of an environment).
//!
//! A run is a seed (`seed_<s>`), with the same seeds for every algorithm of a task (those
//! every learned algorithm finished). `step_k` is the training curve every 10 iterations:
//! `step_count` counts environment steps (iterations x scenarios x episode length; a step
//! moves every UAV) and each metric is a one-element list, the mean of those 10 iterations.
//! The last member, `absolute_metrics`, is the held-out evaluation of the final policy, one
//! value per episode. Baselines do not learn: their steps hold their held-out evaluation mean.
//! Metrics: `episode_return` (the reward), `coverage`, `energy`, `connectivity`.

use crate::checkpoint;
use crate::env::{ActionMask, Connectivity, EnvConfig, EpisodeMetrics};
use crate::error::{Error, Result};
use crate::experiment::{PLAN_HEADER, plan_path};
use crate::fsutil;
use crate::nn::Arch;
use crate::policy::{Baseline, Heuristic, Masked, Policy, evaluate};
use crate::ppo::{Acting, Checkpoint, ConnectivityCost, Learned, TrainConfig, WarmStart};
use crate::render::{self, Chart, Marker, Reference, Series};
use crate::rng::{self, Stream};
use crate::runs::metrics::{Metric, Table, Timing};
use crate::runs::{RunEvaluation, RunFiles, WayEvaluated};
use crate::trace::record_episode;
use rand::RngExt;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write;
use std::path::{Path, PathBuf};

/// Two-sided 95% Student t quantiles for 1..=30 degrees of freedom.
const T95: [f64; 30] = [
    12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
    2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056,
    2.052, 2.048, 2.045, 2.042,
];

/// Mean and half-width of the 95% confidence interval of the mean (t distribution); the
/// half-width is NaN for fewer than two values.
pub fn mean_ci(xs: &[f64]) -> (f64, f64) {
    let k = xs.len();
    if k == 0 {
        return (f64::NAN, f64::NAN);
    }
    let mean = xs.iter().sum::<f64>() / k as f64;
    if k < 2 {
        return (mean, f64::NAN);
    }
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (k - 1) as f64;
    let t = T95.get(k - 2).copied().unwrap_or(1.96);
    (mean, t * (var / k as f64).sqrt())
}

/// The interquartile mean: the mean of what is left after cutting `floor(n / 4)` values from
/// each end, as rliable computes it (`scipy.stats.trim_mean(x, 0.25)`). With fewer than four
/// values nothing is cut and it is the mean. NaN for no values.
pub fn iqm(xs: &[f64]) -> f64 {
    let mut v = xs.to_vec();
    v.sort_by(f64::total_cmp);
    let cut = v.len() / 4;
    let kept = &v[cut..v.len() - cut];
    if kept.is_empty() {
        return f64::NAN;
    }
    kept.iter().sum::<f64>() / kept.len() as f64
}

/// Bootstrap resamples, as rliable's default.
pub const BOOTSTRAP_REPS: usize = 50_000;

/// The 95% percentile bootstrap interval of `stat` over `xs`: [`BOOTSTRAP_REPS`] resamples of
/// `xs` with replacement from stream [`Stream::Bootstrap`], and their 2.5% and 97.5%
/// percentiles (linear interpolation, as numpy's). This is rliable's stratified bootstrap for a
/// single task (the runs are resampled within it). NaNs for fewer than two values.
pub fn bootstrap_ci(xs: &[f64], stat: fn(&[f64]) -> f64) -> (f64, f64) {
    if xs.len() < 2 {
        return (f64::NAN, f64::NAN);
    }
    let mut rng = rng::stream(0, Stream::Bootstrap);
    let mut sample = vec![0.0; xs.len()];
    let mut stats: Vec<f64> = (0..BOOTSTRAP_REPS)
        .map(|_| {
            for s in sample.iter_mut() {
                *s = xs[rng.random_range(0..xs.len())];
            }
            stat(&sample)
        })
        .collect();
    stats.sort_by(f64::total_cmp);
    percentile_interval(&stats)
}

/// rliable's probability of improvement of `xs` over `ys`: the share of pairs `(x, y)` with
/// `x > y`, ties counting half (the Mann-Whitney U statistic over `|xs| |ys|`). NaN if either
/// is empty.
pub fn probability_of_improvement(xs: &[f64], ys: &[f64]) -> f64 {
    if xs.is_empty() || ys.is_empty() {
        return f64::NAN;
    }
    let mut wins = 0.0;
    for x in xs {
        for y in ys {
            wins += if x > y {
                1.0
            } else if x == y {
                0.5
            } else {
                0.0
            };
        }
    }
    wins / (xs.len() * ys.len()) as f64
}

/// The 95% percentile bootstrap interval of [`probability_of_improvement`], resampling `xs`
/// and `ys` independently ([`BOOTSTRAP_REPS`] times, stream [`Stream::Bootstrap`]). NaNs when
/// either has fewer than two values.
pub fn poi_ci(xs: &[f64], ys: &[f64]) -> (f64, f64) {
    if xs.len() < 2 || ys.len() < 2 {
        return (f64::NAN, f64::NAN);
    }
    let mut rng = rng::stream(1, Stream::Bootstrap);
    let (mut a, mut b) = (vec![0.0; xs.len()], vec![0.0; ys.len()]);
    let mut stats: Vec<f64> = (0..BOOTSTRAP_REPS)
        .map(|_| {
            for s in a.iter_mut() {
                *s = xs[rng.random_range(0..xs.len())];
            }
            for s in b.iter_mut() {
                *s = ys[rng.random_range(0..ys.len())];
            }
            probability_of_improvement(&a, &b)
        })
        .collect();
    stats.sort_by(f64::total_cmp);
    percentile_interval(&stats)
}

/// The 2.5% and 97.5% percentiles of sorted `stats` (linear interpolation, as numpy's).
fn percentile_interval(stats: &[f64]) -> (f64, f64) {
    let at = |q: f64| {
        let pos = q * (stats.len() - 1) as f64;
        let (lo, frac) = (pos.floor() as usize, pos.fract());
        let hi = (lo + 1).min(stats.len() - 1);
        stats[lo] + frac * (stats[hi] - stats[lo])
    };
    (at(0.025), at(0.975))
}

fn fmt_ci((m, h): (f64, f64), digits: usize) -> String {
    if h.is_nan() {
        format!("{m:.digits$}")
    } else {
        format!("{m:.digits$} ± {h:.digits$}")
    }
}

/// The x axis of the report's figures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum XAxis {
    /// Training iterations.
    #[default]
    Iterations,
    /// Training episodes, as the paper counts them: an iteration is one episode in each
    /// parallel scenario.
    Episodes,
}

crate::named!(XAxis, "x_axis", "x axis", [
    Iterations => "iterations",
    Episodes => "episodes",
]);

/// What `report` writes besides `summary.md`.
#[derive(Debug, Clone, Default)]
pub struct Options {
    /// Evaluation episodes per policy and seed.
    pub episodes: usize,
    /// The figures' x axis.
    pub x_axis: XAxis,
    /// Where to write the marl-eval JSON, if anywhere.
    pub marl_eval: Option<PathBuf>,
}

/// How many planned runs are in which state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RunCounts {
    /// Runs in `plan.csv`.
    pub planned: usize,
    /// Runs whose checkpoint holds all their iterations.
    pub finished: usize,
    /// Runs with a checkpoint short of their end (shown as they are).
    pub partial: usize,
    /// Runs without a checkpoint.
    pub missing: usize,
    /// Runs whose checkpoint or metrics cannot be read (left out).
    pub damaged: usize,
}

/// What [`write_report`] wrote.
#[derive(Debug, Clone)]
pub struct Written {
    /// `DIR/report/summary.md`.
    pub summary: PathBuf,
    /// Figures written (SVG files, scenes included).
    pub figures: usize,
    /// The sweep's runs by state.
    pub runs: RunCounts,
}

/// One planned run and what its directory holds.
#[derive(Debug, Clone)]
struct Run {
    variant: String,
    arch: Arch,
    seed: u64,
    iterations: u64,
    dir: PathBuf,
    state: RunState,
    /// The `metrics.csv` rows its checkpoint accounts for, read once.
    metrics: Option<Table<Metric>>,
}

#[derive(Debug, Clone)]
enum RunState {
    Missing,
    Damaged(String),
    Partial {
        done: u64,
        ck: Box<Checkpoint>,
    },
    Finished {
        ck: Box<Checkpoint>,
    },
    /// Finished and kept without its checkpoint: its `evaluation.bin` stands for the policy.
    Archived {
        eval: Box<RunEvaluation>,
    },
}

/// The ways a learned policy of configuration `cfg` is evaluated: sampling as trained, greedy,
/// and (with a safety layer) the raw network, in the environment each acts in.
fn ways(cfg: &TrainConfig) -> Vec<(Option<&'static str>, Acting, EnvConfig)> {
    let safety = cfg.env.action_mask.is_on() || cfg.env.connectivity.changes_moves();
    let mut raw_env = cfg.env.clone();
    raw_env.action_mask = ActionMask::Off;
    if raw_env.connectivity.changes_moves() {
        raw_env.connectivity = Connectivity::None;
    }
    let mut ways = vec![
        (None, Acting::default(), cfg.env.clone()),
        (
            Some("greedy"),
            Acting {
                greedy: true,
                no_mask: false,
            },
            cfg.env.clone(),
        ),
    ];
    if safety {
        ways.push((
            Some("raw"),
            Acting {
                greedy: false,
                no_mask: true,
            },
            raw_env,
        ));
    }
    ways
}

/// The state of a run kept without its checkpoint, from its `evaluation.bin`: archived if it
/// is the evaluation of the planned run with `episodes` episodes for each way of acting.
fn archived_state(run: &Run, files: &RunFiles, episodes: usize) -> Result<RunState> {
    let path = files.evaluation();
    let eval: RunEvaluation = checkpoint::load(&path)?;
    let c = &eval.config;
    if c.arch != run.arch || c.seed != run.seed || eval.iteration < run.iterations {
        return Err(Error::Run(format!(
            "{}: the evaluation of another run ({} seed {} after {} iterations)",
            path.display(),
            c.arch,
            c.seed,
            eval.iteration
        )));
    }
    c.validate()
        .map_err(|e| Error::Run(format!("{}: holds an invalid config: {e}", path.display())))?;
    let wanted: Vec<Option<&str>> = ways(c).iter().map(|w| w.0).collect();
    let held: Vec<Option<&str>> = eval.ways.iter().map(|w| w.acting.as_deref()).collect();
    if wanted != held {
        return Err(Error::Run(format!(
            "{}: evaluates other ways of acting than a report does",
            path.display()
        )));
    }
    if let Some(w) = eval.ways.iter().find(|w| w.episodes.len() != episodes) {
        return Err(Error::Run(format!(
            "{}: {} held-out episodes per policy, the report asks {episodes}; without \
             checkpoint.bin no others can be evaluated",
            path.display(),
            w.episodes.len()
        )));
    }
    Ok(RunState::Archived {
        eval: Box::new(eval),
    })
}

fn read_plan(dir: &Path, episodes: usize) -> Result<Vec<Run>> {
    let path = plan_path(dir);
    if !path.exists() {
        return Err(Error::Run(format!(
            "{} holds no sweep (no plan.csv)",
            dir.display()
        )));
    }
    let text = String::from_utf8(fsutil::read_bounded(&path, 64 << 20)?)
        .map_err(|_| Error::Io(format!("{}: not UTF-8", path.display())))?;
    let mut lines = text.lines();
    if lines.next() != Some(PLAN_HEADER) {
        return Err(Error::Io(format!(
            "{}: not a plan (unexpected header)",
            path.display()
        )));
    }
    let mut runs = Vec::new();
    for (k, line) in lines.enumerate() {
        let bad = || Error::Io(format!("{}: line {} is malformed", path.display(), k + 2));
        let c: Vec<&str> = line.split(',').collect();
        if c.len() != 5 {
            return Err(bad());
        }
        let rel = PathBuf::from(c[4]);
        if rel.is_absolute()
            || rel
                .components()
                .any(|p| matches!(p, std::path::Component::ParentDir))
        {
            return Err(bad());
        }
        let mut run = Run {
            variant: c[0].to_string(),
            arch: c[1].parse().map_err(|_| bad())?,
            seed: c[2].parse().map_err(|_| bad())?,
            iterations: c[3].parse().map_err(|_| bad())?,
            dir: dir.join(rel),
            state: RunState::Missing,
            metrics: None,
        };
        let files = RunFiles::new(&run.dir);
        let ckp = files.checkpoint();
        // Paths relative to the sweep, so that the report does not depend on its place.
        let damaged =
            |e: Error| RunState::Damaged(e.to_string().replace(&format!("{}/", dir.display()), ""));
        if ckp.exists() {
            run.state = match checkpoint::load::<Checkpoint>(&ckp)
                .and_then(|ck| ck.model().map(|_| ck))
            {
                Err(e) => damaged(e),
                Ok(ck) if ck.iteration >= run.iterations => RunState::Finished { ck: Box::new(ck) },
                Ok(ck) => RunState::Partial {
                    done: ck.iteration,
                    ck: Box::new(ck),
                },
            };
        } else if files.evaluation().exists() {
            run.state = archived_state(&run, &files, episodes).unwrap_or_else(damaged);
        }
        if let Some(done) = run.done() {
            match Table::<Metric>::read(&files.metrics()) {
                Ok(mut table) if table.column(Metric::Iteration).len() as u64 >= done => {
                    table.truncate(done as usize);
                    run.metrics = Some(table);
                }
                Ok(_) => {
                    run.state = damaged(Error::Run(format!(
                        "{}: fewer rows than the run's {done} iterations",
                        files.metrics().display()
                    )))
                }
                Err(e) => run.state = damaged(e),
            }
        }
        runs.push(run);
    }
    if runs.is_empty() {
        return Err(Error::Run(format!("{} plans no runs", path.display())));
    }
    Ok(runs)
}

impl Run {
    fn checkpoint(&self) -> Option<&Checkpoint> {
        match &self.state {
            RunState::Partial { ck, .. } | RunState::Finished { ck } => Some(ck),
            _ => None,
        }
    }

    /// Its configuration, if the run is usable (partial, finished or archived).
    fn config(&self) -> Option<&TrainConfig> {
        match &self.state {
            RunState::Archived { eval } => Some(&eval.config),
            _ => self.checkpoint().map(|ck| &ck.config),
        }
    }

    /// Iterations done, if the run is usable.
    fn done(&self) -> Option<u64> {
        match &self.state {
            RunState::Archived { eval } => Some(eval.iteration),
            _ => self.checkpoint().map(|ck| ck.iteration),
        }
    }

    fn finished(&self) -> bool {
        matches!(
            self.state,
            RunState::Finished { .. } | RunState::Archived { .. }
        )
    }

    /// A metrics column, empty if the run has none.
    fn column(&self, m: Metric) -> &[f64] {
        self.metrics.as_ref().map_or(&[], |t| t.column(m))
    }
}

/// Per seed, the mean over the final 10% of iterations (at least one) of a column; NaN for an
/// empty one.
fn final_mean(col: &[f64]) -> f64 {
    let k = (col.len() / 10).max(1);
    if col.is_empty() {
        return f64::NAN;
    }
    col[col.len() - k..].iter().sum::<f64>() / k as f64
}

/// A metric the tables and figures show: its training column, its short name (table headers,
/// figure files, marl-eval), its digits, and its value in evaluated episodes.
struct Shown {
    column: Metric,
    name: &'static str,
    digits: usize,
    of: fn(&EpisodeMetrics) -> f64,
}

const SHOWN: [Shown; 4] = [
    Shown {
        column: Metric::EpisodeReward,
        name: "reward",
        digits: 1,
        of: |m| m.reward,
    },
    Shown {
        column: Metric::Coverage,
        name: "coverage",
        digits: 4,
        of: |m| m.coverage,
    },
    Shown {
        column: Metric::Energy,
        name: "energy",
        digits: 3,
        of: |m| m.energy,
    },
    Shown {
        column: Metric::Connectivity,
        name: "connectivity",
        digits: 3,
        of: |m| m.connectivity,
    },
];

/// Evaluation maps come from seed `EVAL_SEED + s` for run seed `s`: held out from training,
/// whose maps come from seed `s`, and the same for every policy.
pub const EVAL_SEED: u64 = 1_000_000;

fn eval_episodes(
    cfg: &EnvConfig,
    seed: u64,
    episodes: usize,
    p: &mut dyn Policy,
) -> Result<Vec<EpisodeMetrics>> {
    evaluate(cfg, EVAL_SEED + seed, episodes, p, |_, _| {}, |_| {})
}

/// The row of the heuristic held to the action mask ([`Masked`]), in a masked sweep's report.
const HEURISTIC_MASKED: &str = "heuristic masked";

/// `DIR/report/`, where the report of the sweep in `dir` goes.
pub fn report_dir(dir: &Path) -> PathBuf {
    dir.join("report")
}

/// One policy's held-out evaluation: per run seed, every episode's metrics.
#[derive(Debug, Clone, Default)]
struct Evaluated {
    name: String,
    /// How a learned policy acted, when not as trained (sampling under its safety layer):
    /// `greedy`, or `raw` (no mask, no shield); `masked` for the heuristic held to the action
    /// mask. Such rows are not training curves.
    acting: Option<&'static str>,
    per_seed: Vec<(u64, Vec<EpisodeMetrics>)>,
    /// Per seed, the mask-hit rate of its decisions ([`Learned::mask_hit`]), when masked.
    mask_hit: Vec<f64>,
}

/// One variant's runs and evaluations.
struct Variant<'a> {
    name: String,
    runs: Vec<&'a Run>,
    /// The configuration its runs share (of the first usable run).
    config: Option<TrainConfig>,
    /// The learned architectures, then the baselines.
    evaluated: Vec<Evaluated>,
}

impl Variant<'_> {
    fn usable(&self) -> impl Iterator<Item = &&Run> {
        self.runs.iter().filter(|r| r.config().is_some())
    }

    fn archs(&self) -> Vec<Arch> {
        let mut archs: Vec<Arch> = Vec::new();
        for r in self.usable() {
            if !archs.contains(&r.arch) {
                archs.push(r.arch);
            }
        }
        archs
    }

    fn of_arch(&self, arch: Arch) -> Vec<&Run> {
        self.usable().copied().filter(|r| r.arch == arch).collect()
    }

    fn evaluated(&self, name: &str) -> Option<&Evaluated> {
        self.evaluated.iter().find(|e| e.name == name)
    }
}

/// Writes `DIR/report/` (see the module docs). `progress` hears what is being evaluated (the
/// evaluations are the slow part). Every file is written atomically, so a killed report leaves
/// whole files, old or new, and the temp files a killed report left (in `DIR/report/`, and
/// those of `evaluation.bin` in the run folders) are removed when the next one starts.
pub fn write_report(
    dir: &Path,
    options: &Options,
    progress: &mut dyn FnMut(&str),
) -> Result<Written> {
    if options.episodes == 0 {
        return Err(Error::Usage(
            "a report evaluates at least one episode per policy and seed".into(),
        ));
    }
    let runs = read_plan(dir, options.episodes)?;
    let out = report_dir(dir);
    std::fs::create_dir_all(&out).map_err(|e| Error::io(&out, e))?;
    // What a killed report left: every temp file of its own folder, and of the runs' folders
    // only those of evaluation.bin (a run may be training there now).
    fsutil::remove_stale_temps(&out, None)?;
    for r in &runs {
        fsutil::remove_stale_temps(&r.dir, Some(&[crate::runs::EVALUATION_FILE]))?;
    }
    let counts = count(&runs);
    let mut md = String::new();
    let _ = writeln!(md, "# sbppo sweep report\n");
    let _ = writeln!(
        md,
        "{} of {} planned runs finished.\n",
        counts.finished, counts.planned
    );
    gaps(&runs, &mut md);
    let mut names: Vec<&str> = Vec::new();
    for r in &runs {
        if !names.contains(&r.variant.as_str()) {
            names.push(&r.variant);
        }
    }
    let mut variants = Vec::new();
    for name in names {
        let v = evaluate_variant(name, &runs, options.episodes, progress)?;
        variants.push(v);
    }
    let mut ablation_rows = Vec::new();
    for v in &variants {
        ablation_rows.extend(variant_tables(v, options.episodes, &mut md));
    }
    if ablation_rows.len() > 1 {
        let _ = writeln!(
            md,
            "## Ablations of gcn-shared\n\nTraining columns: the last 10% of iterations; evaluation: \
held-out episodes as above. Mean ± 95% CI over seeds.\n\n\
| variant | seeds | train reward | train coverage | train energy | train connectivity | eval coverage | \
eval coverage - hover | covers more than hover? |\n|---|---|---|---|---|---|---|---|---|"
        );
        for r in ablation_rows {
            let _ = writeln!(md, "{r}");
        }
        let _ = writeln!(md);
    }
    progress("figures and scenes");
    let _ = writeln!(md, "## Figures\n");
    let mut figures = 0;
    let experiment = experiment_name(dir);
    if let Some(base) = variants.iter().find(|v| v.name == "base") {
        figures += architecture_figures(base, &experiment, options.x_axis, &out, &mut md)?;
    }
    if variants.len() > 1 {
        figures += ablation_figures(&variants, &experiment, options.x_axis, &out, &mut md)?;
    }
    if figures == 0 {
        let _ = writeln!(md, "No run has training rows yet: no figures.");
    }
    let _ = writeln!(md);
    if let Some(base) = variants.iter().find(|v| v.name == "base") {
        figures += scenes(base, &out, &mut md)?;
    }
    if let Some(path) = &options.marl_eval {
        write_marl_eval(&variants, path)?;
        let _ = writeln!(md, "marl-eval JSON: `{}`.\n", path.display());
    }
    wall_times(&runs, &mut md);
    let summary = out.join("summary.md");
    fsutil::write_atomic(&summary, md.as_bytes())?;
    Ok(Written {
        summary,
        figures,
        runs: counts,
    })
}

/// The experiment's name in figure titles: the sweep directory's name.
fn experiment_name(dir: &Path) -> String {
    let named = |d: &Path| d.file_name().map(|n| n.to_string_lossy().into_owned());
    named(dir)
        .or_else(|| dir.canonicalize().ok().as_deref().and_then(named))
        .unwrap_or_else(|| "sweep".into())
}

fn count(runs: &[Run]) -> RunCounts {
    let mut c = RunCounts {
        planned: runs.len(),
        ..RunCounts::default()
    };
    for r in runs {
        match r.state {
            RunState::Missing => c.missing += 1,
            RunState::Damaged(_) => c.damaged += 1,
            RunState::Partial { .. } => c.partial += 1,
            RunState::Finished { .. } | RunState::Archived { .. } => c.finished += 1,
        }
    }
    c
}

fn gaps(runs: &[Run], md: &mut String) {
    let missing: Vec<String> = runs
        .iter()
        .filter_map(|r| {
            let name = format!("{}/{}/seed-{}", r.variant, r.arch, r.seed);
            match &r.state {
                RunState::Missing => Some(format!("- {name}: missing")),
                RunState::Damaged(e) => Some(format!("- {name}: damaged ({e})")),
                RunState::Partial { done, .. } => Some(format!(
                    "- {name}: partial ({done} of {} iterations, shown as is)",
                    r.iterations
                )),
                RunState::Finished { .. } | RunState::Archived { .. } => None,
            }
        })
        .collect();
    if !missing.is_empty() {
        let _ = writeln!(
            md,
            "## Gaps\n\nThese runs are not (fully) there; tables use what exists.\n"
        );
        for m in missing {
            let _ = writeln!(md, "{m}");
        }
        let _ = writeln!(md);
    }
}

/// The runs of variant `name` with every policy's held-out evaluation: each usable run of the
/// learned architectures, and the baselines on the same seeds.
fn evaluate_variant<'a>(
    name: &str,
    runs: &'a [Run],
    episodes: usize,
    progress: &mut dyn FnMut(&str),
) -> Result<Variant<'a>> {
    let mut v = Variant {
        name: name.to_string(),
        runs: runs.iter().filter(|r| r.variant == name).collect(),
        config: None,
        evaluated: Vec::new(),
    };
    let Some(first) = v.usable().next() else {
        return Ok(v);
    };
    let cfg = first.config().expect("usable").clone();
    // What each finished run with a checkpoint will keep in its evaluation.bin.
    let mut kept: BTreeMap<PathBuf, Vec<WayEvaluated>> = BTreeMap::new();
    for arch in v.archs() {
        for (acting, how, env) in ways(&cfg) {
            let mut row = Evaluated {
                name: acting.map_or(arch.to_string(), |a| format!("{arch} {a}")),
                acting,
                ..Evaluated::default()
            };
            for r in v.of_arch(arch) {
                let way = match (&r.state, r.checkpoint()) {
                    // Another way than its own config's only in a sweep of mixed settings.
                    (RunState::Archived { eval }, _) => eval
                        .ways
                        .iter()
                        .find(|w| w.acting.as_deref() == acting)
                        .cloned()
                        .ok_or_else(|| {
                            Error::Run(format!(
                                "{}: no `{}` evaluation, which the other runs of variant \
                                 {name} have",
                                RunFiles::new(&r.dir).evaluation().display(),
                                acting.unwrap_or("sampled")
                            ))
                        })?,
                    (_, ck) => {
                        progress(&format!("{name}: evaluating {} seed {}", row.name, r.seed));
                        let ck = ck.expect("usable");
                        let mut p = Learned::from_checkpoint(ck, EVAL_SEED + r.seed)?.with(how);
                        let way = WayEvaluated {
                            acting: acting.map(String::from),
                            episodes: eval_episodes(&env, r.seed, episodes, &mut p)?,
                            mask_hit: p.mask_hit(),
                        };
                        if r.finished() {
                            kept.entry(r.dir.clone()).or_default().push(way.clone());
                        }
                        way
                    }
                };
                row.per_seed.push((r.seed, way.episodes));
                row.mask_hit.extend(way.mask_hit);
            }
            v.evaluated.push(row);
        }
    }
    for r in v.usable() {
        if let (Some(ways), Some(ck)) = (kept.remove(&r.dir), r.checkpoint()) {
            let eval = RunEvaluation {
                config: ck.config.clone(),
                iteration: ck.iteration,
                ways,
            };
            checkpoint::save(&RunFiles::new(&r.dir).evaluation(), &eval)?;
        }
    }
    let mut seeds: Vec<u64> = v.usable().map(|r| r.seed).collect();
    seeds.sort();
    seeds.dedup();
    for b in Baseline::ALL {
        progress(&format!("{name}: evaluating {b}"));
        let mut row = Evaluated {
            name: b.to_string(),
            ..Evaluated::default()
        };
        for &s in &seeds {
            let mut p = b.policy(EVAL_SEED + s);
            row.per_seed
                .push((s, eval_episodes(&cfg.env, s, episodes, p.as_mut())?));
        }
        v.evaluated.push(row);
    }
    if cfg.env.action_mask.is_on() {
        // The heuristic under the same mask as the learned policies: what the mask leaves of it.
        progress(&format!("{name}: evaluating heuristic masked"));
        let mut row = Evaluated {
            name: HEURISTIC_MASKED.to_string(),
            acting: Some("masked"),
            ..Evaluated::default()
        };
        for &s in &seeds {
            let mut p = Masked::new(Heuristic::default());
            row.per_seed
                .push((s, eval_episodes(&cfg.env, s, episodes, &mut p)?));
            row.mask_hit.extend(p.mask_hit());
        }
        v.evaluated.push(row);
    }
    v.config = Some(cfg);
    Ok(v)
}

/// The tables of one variant: its scenario, training, shield share, evaluation and robust
/// aggregates. Returns the paper's method's row of the table that compares the variants.
fn variant_tables(v: &Variant, episodes: usize, md: &mut String) -> Option<String> {
    let name = &v.name;
    let Some(cfg) = &v.config else {
        let _ = writeln!(md, "## Variant `{name}`\n\nNo usable run.\n");
        return None;
    };
    let planned = v.runs.first().map_or(0, |r| r.iterations);
    let _ = writeln!(
        md,
        "## Variant `{name}`\n\n{}; {planned} iterations planned.\n",
        scenario_line(cfg),
    );
    let archs = v.archs();
    let train_cells = training_table(v, &archs, md);
    if cfg.env.connectivity.changes_moves() {
        shield_share(&cfg.env, v, &archs, md);
    }
    let _ = writeln!(
        md,
        "\n### Evaluation ({episodes} held-out episodes per run seed s, maps of seed {EVAL_SEED} + s; mean ± 95% CI over seeds)\n\n\
`greedy`: the most probable action; `raw`: the network alone (no action mask, no shield); \
`heuristic masked` (with the action mask on): the heuristic held to the same mask, each removed \
action replaced by the nearest allowed one. Undone: share of moves the shield undid; mask hit: probability mass the action mask removed \
(greedy and heuristic masked: share of decisions whose unmasked choice it removed). Paired columns: per seed the \
difference on the same maps.\n\n\
| policy | seeds | reward | coverage | energy | connectivity | undone | mask hit | coverage - hover (paired) | more than hover? | coverage - heuristic (paired) | more than heuristic? |\n\
|---|---|---|---|---|---|---|---|---|---|---|---|"
    );
    let moves = (cfg.env.episode_length * cfg.env.n_uavs) as f64;
    let reference = |name: &str| -> BTreeMap<u64, f64> {
        v.evaluated(name)
            .map(|r| r.by_seed(|m| m.coverage))
            .unwrap_or_default()
    };
    let (hover, heuristic) = (
        reference(Baseline::Hover.name()),
        reference(Baseline::Heuristic.name()),
    );
    let mut variant_row = None;
    for row in &v.evaluated {
        let _ = writeln!(md, "{}", row.table_row(&hover, &heuristic, moves));
        if row.name == Arch::GcnShared.name() && !train_cells.is_empty() {
            let (diff, verdict) = row.against(&hover);
            variant_row = Some(format!(
                "| {name} | {} | {} | {} | {} | {verdict} |",
                row.per_seed.len(),
                train_cells.join(" | "),
                fmt_ci(mean_ci(&row.seed_means(|m| m.coverage)), 4),
                fmt_ci(diff, 4)
            ));
        }
    }
    if v.evaluated(HEURISTIC_MASKED).is_some() {
        // Under the mask, the fair reference is the heuristic held to the same mask.
        let reference = reference(HEURISTIC_MASKED);
        let _ = writeln!(
            md,
            "\nCoverage against the heuristic held to the same mask (paired, mean ± 95% CI over \
             seeds): {}.",
            v.evaluated
                .iter()
                .filter(|r| matches!(r.acting, None | Some("greedy"))
                    && !Baseline::ALL.iter().any(|b| b.name() == r.name))
                .map(|r| {
                    let (diff, verdict) = r.against(&reference);
                    format!("{} {} ({verdict})", r.name, fmt_ci(diff, 4))
                })
                .collect::<Vec<_>>()
                .join("; ")
        );
    }
    let _ = writeln!(
        md,
        "\n### Robust aggregates (rliable): interquartile mean over seeds [95% stratified \
         bootstrap interval, {BOOTSTRAP_REPS} resamples]\n\n\
         Beside the t intervals above, as Agarwal et al. (2021) recommend for few seeds; with \
         fewer than 4 seeds nothing is trimmed and the IQM is the mean. P(coverage > \
         heuristic): rliable's probability of improvement over seeds, P(X > Y) + P(X = Y) / 2 \
         for a seed X of the policy and a seed Y of the heuristic, with a bootstrap interval \
         resampling both.\n\n\
         | policy | seeds | reward | coverage | energy | connectivity | P(coverage > heuristic) |\n\
         |---|---|---|---|---|---|---|"
    );
    let heuristic_seeds: Vec<f64> = v
        .evaluated(Baseline::Heuristic.name())
        .map(|r| r.seed_means(|m| m.coverage))
        .unwrap_or_default();
    for row in &v.evaluated {
        let cells: Vec<String> = SHOWN
            .iter()
            .map(|m| {
                let xs = row.seed_means(m.of);
                let (lo, hi) = bootstrap_ci(&xs, iqm);
                let d = m.digits;
                if lo.is_nan() {
                    format!("{:.d$}", iqm(&xs))
                } else {
                    format!("{:.d$} [{lo:.d$}, {hi:.d$}]", iqm(&xs))
                }
            })
            .collect();
        let poi = if row.name == Baseline::Heuristic.name() {
            "-".to_string()
        } else {
            let xs = row.seed_means(|m| m.coverage);
            let p = probability_of_improvement(&xs, &heuristic_seeds);
            match poi_ci(&xs, &heuristic_seeds) {
                (lo, hi) if !lo.is_nan() => format!("{p:.2} [{lo:.2}, {hi:.2}]"),
                _ => format!("{p:.2}"),
            }
        };
        let _ = writeln!(
            md,
            "| {} | {} | {} | {poi} |",
            row.name,
            row.per_seed.len(),
            cells.join(" | ")
        );
    }
    let _ = writeln!(md);
    claims_table(v, md);
    variant_row
}

/// A comparison of architectures the paper's claims make (§4.3): per seed, the sum of
/// `coefficient x value of the architecture`.
type Contrast = (&'static str, &'static [(f64, Arch)]);

use Arch::{GcnGlobal, GcnIndividual, GcnShared, MlpGlobal, MlpIndividual, MlpShared};

/// The paper's three claims about its architectures, each as the paired contrasts that test it.
const CLAIMS: [(&str, &[Contrast]); 3] = [
    (
        "1. Shared Backbone PPO with the aggregator (`gcn-shared`) performs best",
        &[
            (
                "gcn-shared - mlp-individual",
                &[(1.0, GcnShared), (-1.0, MlpIndividual)],
            ),
            (
                "gcn-shared - mlp-global",
                &[(1.0, GcnShared), (-1.0, MlpGlobal)],
            ),
            (
                "gcn-shared - mlp-shared",
                &[(1.0, GcnShared), (-1.0, MlpShared)],
            ),
            (
                "gcn-shared - gcn-individual",
                &[(1.0, GcnShared), (-1.0, GcnIndividual)],
            ),
            (
                "gcn-shared - gcn-global",
                &[(1.0, GcnShared), (-1.0, GcnGlobal)],
            ),
        ],
    ),
    (
        "2. A global critic is better than an individual one",
        &[
            (
                "mlp-global - mlp-individual",
                &[(1.0, MlpGlobal), (-1.0, MlpIndividual)],
            ),
            (
                "gcn-global - gcn-individual",
                &[(1.0, GcnGlobal), (-1.0, GcnIndividual)],
            ),
        ],
    ),
    (
        "3. The aggregator helps most under the shared backbone",
        &[
            (
                "gain, individual critic: gcn-individual - mlp-individual",
                &[(1.0, GcnIndividual), (-1.0, MlpIndividual)],
            ),
            (
                "gain, global critic: gcn-global - mlp-global",
                &[(1.0, GcnGlobal), (-1.0, MlpGlobal)],
            ),
            (
                "gain, shared backbone: gcn-shared - mlp-shared",
                &[(1.0, GcnShared), (-1.0, MlpShared)],
            ),
            (
                "gain shared - gain individual",
                &[
                    (1.0, GcnShared),
                    (-1.0, MlpShared),
                    (-1.0, GcnIndividual),
                    (1.0, MlpIndividual),
                ],
            ),
            (
                "gain shared - gain global",
                &[
                    (1.0, GcnShared),
                    (-1.0, MlpShared),
                    (-1.0, GcnGlobal),
                    (1.0, MlpGlobal),
                ],
            ),
        ],
    ),
];

/// The paper's claims as paired contrasts over seeds: for each, the per-seed contrast of the
/// training means (last 10% of iterations) and of the held-out evaluation (sampled actions,
/// the same maps for every architecture of a seed), mean ± 95% t interval over the seeds every
/// architecture of the contrast finished. Written when the variant has two seeds of all six
/// architectures.
fn claims_table(v: &Variant, md: &mut String) {
    // Per architecture and metric, seed -> value; metrics: reward, coverage and connectivity
    // in training, then the same in evaluation.
    let of = |arch: Arch| -> [BTreeMap<u64, f64>; 6] {
        let train = |m: Metric| -> BTreeMap<u64, f64> {
            v.of_arch(arch)
                .iter()
                .map(|r| (r.seed, final_mean(r.column(m))))
                .collect()
        };
        let eval = |f: fn(&EpisodeMetrics) -> f64| -> BTreeMap<u64, f64> {
            v.evaluated(arch.name())
                .map(|row| row.by_seed(f))
                .unwrap_or_default()
        };
        [
            train(Metric::EpisodeReward),
            train(Metric::Coverage),
            train(Metric::Connectivity),
            eval(|m| m.reward),
            eval(|m| m.coverage),
            eval(|m| m.connectivity),
        ]
    };
    // Indexed by `Arch as usize`, the order of `Arch::ALL`.
    debug_assert!(Arch::ALL.iter().enumerate().all(|(i, &a)| a as usize == i));
    let values: Vec<[BTreeMap<u64, f64>; 6]> = Arch::ALL.into_iter().map(of).collect();
    if values.iter().any(|m| m[4].len() < 2) {
        return;
    }
    let _ = writeln!(
        md,
        "### The paper's claims, paired over seeds\n\n\
         Per seed the contrast between architectures (a seed gives every architecture the same \
         training maps and the same held-out maps), then mean ± 95% t interval over the seeds; \
         `*`: the interval excludes 0. Training: the last 10% of iterations; evaluation: sampled \
         actions. Each interval is for its own comparison, not adjusted for the number of \
         comparisons.\n\n\
         | comparison | seeds | train reward | train coverage | train connectivity | eval reward \
         | eval coverage | eval connectivity |\n\
         |---|---|---|---|---|---|---|---|"
    );
    for (claim, contrasts) in CLAIMS {
        let _ = writeln!(md, "| **{claim}** | | | | | | | |");
        for (label, terms) in contrasts {
            let mut cells = Vec::new();
            let mut seeds = 0;
            for (k, digits) in [1, 4, 3, 1, 4, 3].into_iter().enumerate() {
                let first = &values[terms[0].1 as usize][k];
                let d: Vec<f64> = first
                    .keys()
                    .filter_map(|s| {
                        terms
                            .iter()
                            .map(|(c, a)| values[*a as usize][k].get(s).map(|x| c * x))
                            .sum::<Option<f64>>()
                    })
                    .collect();
                seeds = seeds.max(d.len());
                let (m, h) = mean_ci(&d);
                cells.push(if h.is_nan() {
                    "-".to_string()
                } else {
                    let mark = if m - h > 0.0 || m + h < 0.0 { " *" } else { "" };
                    format!("{m:+.digits$} ± {h:.digits$}{mark}")
                });
            }
            let _ = writeln!(md, "| {label} | {seeds} | {} |", cells.join(" | "));
        }
    }
    let _ = writeln!(md);
}

/// The settings a variant's runs share; the action mask, the warm start and the
/// connectivity cost only when they are on (the paper's method has none of them).
fn scenario_line(cfg: &TrainConfig) -> String {
    let env = &cfg.env;
    let mut line = format!(
        "Scenario: connectivity {}, terminals {}, reward {} + {}; routing {} (shared archs), value norm {}",
        env.connectivity,
        env.terminal_layout,
        env.individual_reward,
        env.group_reward,
        cfg.routing,
        if cfg.ppo.value_norm { "on" } else { "off" },
    );
    if env.action_mask.is_on() {
        line.push_str("; action mask on");
    }
    if let WarmStart::Heuristic {
        bc_iterations,
        dagger_iterations,
        critic_warmup_iterations,
        ce_weight,
        ce_fade_iterations,
        ..
    } = cfg.warm_start
    {
        let _ = write!(
            line,
            "; warm start from the heuristic ({bc_iterations} cloning, {dagger_iterations} \
             DAgger, {critic_warmup_iterations} critic warm-up iterations, cross-entropy weight \
             {ce_weight} fading over {ce_fade_iterations})"
        );
    }
    if cfg.ppo.connectivity_cost != ConnectivityCost::Off {
        let _ = write!(line, "; connectivity cost {}", cfg.ppo.connectivity_cost);
    }
    line
}

/// Training curves: per seed the mean of the final 10% of iterations, then mean and CI over
/// seeds. Returns the paper's method's cells, for the table that compares the variants.
fn training_table(v: &Variant, archs: &[Arch], md: &mut String) -> Vec<String> {
    let _ = writeln!(
        md,
        "### Training (mean ± 95% CI over seeds of the last 10% of iterations)\n\n\
| arch | seeds | reward | coverage | energy | connectivity |\n|---|---|---|---|---|---|"
    );
    let mut train_cells = Vec::new();
    for &arch in archs {
        let rs = v.of_arch(arch);
        let cells: Vec<String> = SHOWN
            .iter()
            .map(|m| {
                let per_seed: Vec<f64> =
                    rs.iter().map(|r| final_mean(r.column(m.column))).collect();
                fmt_ci(mean_ci(&per_seed), m.digits)
            })
            .collect();
        let _ = writeln!(md, "| {arch} | {} | {} |", rs.len(), cells.join(" | "));
        if arch == Arch::GcnShared {
            train_cells = cells;
        }
    }
    train_cells
}

/// The shield keeps every step connected; how much of that is undone moves matters.
fn shield_share(env: &EnvConfig, v: &Variant, archs: &[Arch], md: &mut String) {
    let moves = (env.scenarios * env.episode_length * env.n_uavs) as f64;
    let parts: Vec<String> = archs
        .iter()
        .map(|&arch| {
            let per_seed: Vec<f64> = v
                .of_arch(arch)
                .iter()
                .map(|r| final_mean(r.column(Metric::ShieldInterventions)) / moves)
                .collect();
            format!("{arch} {}", fmt_ci(mean_ci(&per_seed), 3))
        })
        .collect();
    let by = match env.connectivity {
        Connectivity::Repair { .. } => "changed by the repair filter",
        _ => "undone by the shield",
    };
    let _ = writeln!(
        md,
        "\nShare of moves {by} (last 10% of iterations): {}.",
        parts.join("; ")
    );
}

impl Evaluated {
    /// Per seed, the mean over its episodes of `of`.
    fn seed_means(&self, of: fn(&EpisodeMetrics) -> f64) -> Vec<f64> {
        self.per_seed
            .iter()
            .map(|(_, e)| e.iter().map(of).sum::<f64>() / e.len().max(1) as f64)
            .collect()
    }

    /// Seed -> the mean over its episodes of `of`.
    fn by_seed(&self, of: fn(&EpisodeMetrics) -> f64) -> BTreeMap<u64, f64> {
        self.per_seed
            .iter()
            .map(|(s, _)| *s)
            .zip(self.seed_means(of))
            .collect()
    }

    /// The mean over seeds of `of`.
    fn mean(&self, of: fn(&EpisodeMetrics) -> f64) -> f64 {
        mean_ci(&self.seed_means(of)).0
    }

    /// The paired coverage difference to a reference policy's per-seed coverage on the same
    /// seeds, and its verdict.
    fn against(&self, reference: &BTreeMap<u64, f64>) -> ((f64, f64), &'static str) {
        let d: Vec<f64> = self
            .per_seed
            .iter()
            .filter_map(|(s, e)| Some(EpisodeMetrics::mean(e).coverage - reference.get(s)?))
            .collect();
        let (m, h) = mean_ci(&d);
        let verdict = if h.is_nan() {
            "one seed: no interval"
        } else if m - h > 0.0 {
            "yes"
        } else if m + h < 0.0 {
            "no, fewer"
        } else {
            "not distinguishable"
        };
        ((m, h), verdict)
    }

    fn table_row(
        &self,
        hover: &BTreeMap<u64, f64>,
        heuristic: &BTreeMap<u64, f64>,
        moves_per_episode: f64,
    ) -> String {
        let mut row = format!("| {} | {} |", self.name, self.per_seed.len());
        for m in &SHOWN {
            let _ = write!(
                row,
                " {} |",
                fmt_ci(mean_ci(&self.seed_means(m.of)), m.digits)
            );
        }
        let undone = self.seed_means(|m| m.interventions as f64);
        let undone: Vec<f64> = undone.iter().map(|u| u / moves_per_episode).collect();
        let _ = write!(row, " {} |", fmt_ci(mean_ci(&undone), 3));
        if self.mask_hit.is_empty() {
            row.push_str(" - |");
        } else {
            let _ = write!(row, " {} |", fmt_ci(mean_ci(&self.mask_hit), 3));
        }
        for (name, reference) in [
            (Baseline::Hover.name(), hover),
            (Baseline::Heuristic.name(), heuristic),
        ] {
            if self.name == name {
                row.push_str(" - | - |");
            } else {
                let (diff, verdict) = self.against(reference);
                let _ = write!(row, " {} | {verdict} |", fmt_ci(diff, 4));
            }
        }
        row
    }
}

/// The moving-average window (in iterations) and the words for the x axis: 10 iterations, as
/// 10 episodes are the paper's (§4.3) when its x axis counts episodes.
fn axis(x: XAxis, cfg: &TrainConfig) -> (usize, String, String, f64) {
    let per = cfg.env.scenarios.max(1);
    match x {
        XAxis::Iterations => (10, "iteration".into(), "10-iteration mean".into(), 1.0),
        XAxis::Episodes => (
            10usize.div_ceil(per),
            format!("episode ({per} per iteration)"),
            format!("{}-episode mean", 10usize.div_ceil(per) * per),
            per as f64,
        ),
    }
}

/// A line of `label`: the mean over `runs` of their smoothed `column` (times `scale`), with
/// the 95% t interval of that mean over the runs as its band (none for one run); `None` if
/// they have no rows.
fn seed_band(
    runs: &[&Run],
    panel: &Panel,
    window: usize,
    x_per_iteration: f64,
    label: &str,
) -> Option<Series> {
    let curves: Vec<&[f64]> = runs.iter().map(|r| r.column(panel.column)).collect();
    let len = curves.iter().map(|c| c.len()).min().unwrap_or(0);
    if len == 0 {
        return None;
    }
    let smooth: Vec<Vec<f64>> = curves
        .iter()
        .map(|c| {
            let scaled: Vec<f64> = c[..len].iter().map(|y| y * panel.scale).collect();
            render::moving_average(&scaled, window)
        })
        .collect();
    let (mut mean, mut lo, mut hi) = (Vec::new(), Vec::new(), Vec::new());
    for i in 0..len {
        let at: Vec<f64> = smooth.iter().map(|c| c[i]).collect();
        let (m, h) = mean_ci(&at);
        mean.push(m);
        lo.push(m - h);
        hi.push(m + h);
    }
    let x: Vec<f64> = (1..=len).map(|i| i as f64 * x_per_iteration).collect();
    let seeds = if curves.len() == 1 { "seed" } else { "seeds" };
    Some(Series::new(format!("{label} ({} {seeds})", curves.len()), x, mean).with_band(lo, hi))
}

/// What one figure plots: a training column (times `scale`) and the same quantity in
/// held-out episodes, for the references.
struct Panel {
    /// The file name's stem.
    name: &'static str,
    /// What it shows, in titles and the y label.
    what: &'static str,
    column: Metric,
    scale: f64,
    of: fn(&EpisodeMetrics) -> f64,
    /// Per evaluated episode, `of` is divided by this.
    per_episode: f64,
    lower_is_better: bool,
}

/// The figures' panels for configuration `cfg`: reward, coverage, energy and connectivity;
/// under the shield, which keeps connectivity at 1 by construction, the share of moves it
/// undid instead of connectivity.
fn panels(cfg: &TrainConfig) -> Vec<Panel> {
    let env = &cfg.env;
    let mut panels: Vec<Panel> = SHOWN
        .iter()
        .map(|m| Panel {
            name: m.name,
            what: m.name,
            column: m.column,
            scale: 1.0,
            of: m.of,
            per_episode: 1.0,
            lower_is_better: m.column == Metric::Energy,
        })
        .collect();
    if let Connectivity::Shield { .. } = env.connectivity {
        let last = panels.last_mut().expect("four panels");
        *last = Panel {
            name: "undone",
            what: "share of moves undone",
            column: Metric::ShieldInterventions,
            scale: 1.0 / (env.scenarios * env.episode_length * env.n_uavs).max(1) as f64,
            of: |m| m.interventions as f64,
            per_episode: (env.episode_length * env.n_uavs).max(1) as f64,
            lower_is_better: false,
        };
    }
    panels
}

/// The y label of a panel.
fn y_label(panel: &Panel, smoothing: &str) -> String {
    let what = panel.what;
    if panel.lower_is_better {
        format!("{what} ({smoothing}; lower is better)")
    } else {
        format!("{what} ({smoothing})")
    }
}

/// The held-out evaluation of `hover` and `heuristic` as reference lines (of the heuristic
/// held to the action mask instead of the plain one, when the variant is masked), named
/// `<policy> (what)`.
fn references(v: &Variant, panel: &Panel, what: &str) -> Vec<Reference> {
    let heuristic = if v.evaluated(HEURISTIC_MASKED).is_some() {
        HEURISTIC_MASKED
    } else {
        Baseline::Heuristic.name()
    };
    [Baseline::Hover.name(), heuristic]
        .iter()
        .filter_map(|name| {
            let e = v.evaluated(name)?;
            let y = e.mean(panel.of) / panel.per_episode;
            Some(Reference::new(format!("{name} ({what})"), y))
        })
        .collect()
}

/// Every panel name [`panels`] may give: the figures a report of another configuration may
/// have left.
const PANEL_NAMES: [&str; 5] = ["reward", "coverage", "energy", "connectivity", "undone"];

/// Removes the figures `file(name)` of the panels `panels` does not draw, left by a report of
/// another configuration in `out`.
fn remove_other_panels(panels: &[Panel], out: &Path, file: impl Fn(&str) -> String) -> Result<()> {
    for name in PANEL_NAMES {
        let path = out.join(file(name));
        if !panels.iter().any(|p| p.name == name) && path.exists() {
            std::fs::remove_file(&path).map_err(|e| Error::io(&path, e))?;
        }
    }
    Ok(())
}

/// Writes `chart` as `file` if it has a line whose values vary (a chart of reference lines
/// alone, or of one value everywhere, says nothing); returns whether it did. A stale file of
/// that name from an earlier report is removed.
fn write_figure(chart: &Chart, out: &Path, file: &str, md: &mut String) -> Result<bool> {
    let path = out.join(file);
    if chart.series.is_empty() || !chart.varies() {
        if path.exists() {
            std::fs::remove_file(&path).map_err(|e| Error::io(&path, e))?;
        }
        if !chart.series.is_empty() {
            let _ = writeln!(
                md,
                "- {file}: not drawn, its lines hold one value everywhere"
            );
        }
        return Ok(false);
    }
    let mut chart = chart.clone();
    let tolerance = chart.y_extent().map_or(0.0, |[lo, hi]| 0.005 * (hi - lo));
    chart.references = merge_references(std::mem::take(&mut chart.references), tolerance);
    render::write_svg(&path, &chart.to_svg())?;
    let _ = writeln!(md, "- [{file}]({file})");
    Ok(true)
}

/// Reference lines within `tolerance` of each other as one line named `a = b` (or `a ≈ b`):
/// drawn one over the other, only the last would show.
fn merge_references(refs: Vec<Reference>, tolerance: f64) -> Vec<Reference> {
    let mut merged: Vec<Reference> = Vec::new();
    for r in refs {
        match merged.iter_mut().find(|m| (m.y - r.y).abs() <= tolerance) {
            Some(m) => {
                m.name.push_str(if m.y == r.y { " = " } else { " ≈ " });
                m.name.push_str(&r.name);
            }
            None => merged.push(r),
        }
    }
    merged
}

/// The note under a figure's title: what its lines and bands are.
const BANDS: &str =
    "lines: mean over seeds; shaded: its 95% t interval over seeds; dashed: held-out evaluation";

/// The legend entry of the bands.
const BAND_NOTE: &str = "shaded: 95% CI of the mean (t, over seeds)";

/// The settings of `cfg` in a few words, for figure titles: connectivity, reward, and what
/// differs from the paper's method (action mask, warm start, connectivity cost).
fn regime(cfg: &TrainConfig) -> String {
    let env = &cfg.env;
    let mut parts = vec![
        env.connectivity.to_string(),
        format!("{} + {} reward", env.individual_reward, env.group_reward),
    ];
    if env.action_mask.is_on() {
        parts.push("action mask".into());
    }
    if cfg.warm_start.is_on() {
        parts.push(format!("{} warm start", cfg.warm_start.name()));
    }
    if cfg.ppo.connectivity_cost != ConnectivityCost::Off {
        parts.push(format!("{} cost", cfg.ppo.connectivity_cost.name()));
    }
    parts.join(", ")
}

/// The warm start's phase changes as markers (in x units: `per` per iteration), each where
/// a phase begins, labelled `previous → next` for the first and `→ next` after, `prefix`
/// before each label. Phases of no iterations are left out.
fn warm_markers(cfg: &TrainConfig, per: f64, prefix: &str) -> Vec<Marker> {
    let WarmStart::Heuristic {
        bc_iterations,
        dagger_iterations,
        critic_warmup_iterations,
        ..
    } = cfg.warm_start
    else {
        return Vec::new();
    };
    let phases = [
        ("clone", bc_iterations),
        ("dagger", dagger_iterations),
        ("critic warm-up", critic_warmup_iterations),
        ("PPO", 1),
    ];
    let phases: Vec<(&str, usize)> = phases.into_iter().filter(|p| p.1 > 0).collect();
    let mut markers = Vec::new();
    let mut at = phases[0].1;
    for pair in phases.windows(2) {
        let label = if markers.is_empty() {
            format!("{prefix}{} → {}", pair[0].0, pair[1].0)
        } else {
            format!("{prefix}→ {}", pair[1].0)
        };
        markers.push(Marker::new(label, at as f64 * per));
        at += pair[1].1;
    }
    markers
}

/// Gives each chart of a group that is compared side by side the same y range.
fn share_y_range(charts: &mut [Chart]) {
    let extents: Vec<[f64; 2]> = charts.iter().filter_map(Chart::y_extent).collect();
    if extents.is_empty() {
        return;
    }
    let lo = extents.iter().map(|e| e[0]).fold(f64::INFINITY, f64::min);
    let hi = extents
        .iter()
        .map(|e| e[1])
        .fold(f64::NEG_INFINITY, f64::max);
    for c in charts {
        c.y_range = Some([lo, hi]);
    }
}

/// Figs 4-9: per metric, one figure without and one with the graph aggregator (on the same y
/// range); the three critic designs as lines, `hover` and the (masked) `heuristic` as
/// reference lines. Titles name the experiment and its regime.
fn architecture_figures(
    base: &Variant,
    experiment: &str,
    x: XAxis,
    out: &Path,
    md: &mut String,
) -> Result<usize> {
    let Some(cfg) = &base.config else {
        return Ok(0);
    };
    let (window, x_label, smoothing, per) = axis(x, cfg);
    let groups: [(&str, [Arch; 3]); 2] = [
        (
            "without-aggregator",
            [Arch::MlpIndividual, Arch::MlpGlobal, Arch::MlpShared],
        ),
        (
            "with-aggregator",
            [Arch::GcnIndividual, Arch::GcnGlobal, Arch::GcnShared],
        ),
    ];
    let regime = regime(cfg);
    let panels = panels(cfg);
    for (group, _) in &groups {
        remove_other_panels(&panels, out, |name| format!("{name}-{group}.svg"))?;
    }
    let mut written = 0;
    for panel in panels {
        let mut charts: Vec<Chart> = groups
            .iter()
            .map(|(name, archs)| {
                let mut chart = Chart::new(
                    format!(
                        "{experiment} ({regime}): {}, {}",
                        panel.what,
                        name.replace('-', " ")
                    ),
                    x_label.clone(),
                    y_label(&panel, &smoothing),
                );
                chart.subtitle = BANDS.into();
                chart.band_note = BAND_NOTE.into();
                chart.series = archs
                    .iter()
                    .filter_map(|&a| seed_band(&base.of_arch(a), &panel, window, per, a.name()))
                    .collect();
                chart.references = references(base, &panel, "evaluation");
                chart.markers = warm_markers(cfg, per, "");
                chart
            })
            .collect();
        share_y_range(&mut charts);
        for ((name, _), chart) in groups.iter().zip(&charts) {
            let file = format!("{}-{name}.svg", panel.name);
            written += usize::from(write_figure(chart, out, &file, md)?);
        }
    }
    Ok(written)
}

/// Per metric, gcn-shared in each variant of the sweep: the ablations side by side, with the
/// base scenario's `hover` and `heuristic` as reference lines, and each masked variant's
/// masked heuristic.
fn ablation_figures(
    variants: &[Variant],
    experiment: &str,
    x: XAxis,
    out: &Path,
    md: &mut String,
) -> Result<usize> {
    let base = variants.iter().find(|v| v.name == "base");
    let Some(cfg) = base
        .and_then(|b| b.config.as_ref())
        .or_else(|| variants.iter().find_map(|v| v.config.as_ref()))
    else {
        return Ok(0);
    };
    let (window, x_label, smoothing, per) = axis(x, cfg);
    let regime = regime(cfg);
    let panels = panels(cfg);
    remove_other_panels(&panels, out, |name| format!("ablations-{name}.svg"))?;
    let mut written = 0;
    for panel in panels {
        let mut chart = Chart::new(
            format!(
                "{experiment} ({regime}): {}, gcn-shared ablations",
                panel.what
            ),
            x_label.clone(),
            y_label(&panel, &smoothing),
        );
        chart.subtitle = BANDS.into();
        chart.band_note = BAND_NOTE.into();
        chart.series = variants
            .iter()
            .filter_map(|v| seed_band(&v.of_arch(Arch::GcnShared), &panel, window, per, &v.name))
            .collect();
        if let Some(b) = base {
            chart.references = [Baseline::Hover.name(), Baseline::Heuristic.name()]
                .iter()
                .filter_map(|name| {
                    let e = b.evaluated(name)?;
                    let y = e.mean(panel.of) / panel.per_episode;
                    Some(Reference::new(format!("{name} (base)"), y))
                })
                .collect();
        }
        for v in variants.iter().filter(|v| v.name != "base") {
            if let Some(e) = v.evaluated(HEURISTIC_MASKED) {
                let y = e.mean(panel.of) / panel.per_episode;
                chart.references.push(Reference::new(
                    format!("{HEURISTIC_MASKED} ({})", v.name),
                    y,
                ));
            }
            if let Some(c) = &v.config {
                chart
                    .markers
                    .extend(warm_markers(c, per, &format!("{}: ", v.name)));
            }
        }
        written += usize::from(write_figure(
            &chart,
            out,
            &format!("ablations-{}.svg", panel.name),
            md,
        )?);
    }
    Ok(written)
}

/// Figs 10-11: one evaluation episode of the paper's method before and after training.
/// Returns the scenes written.
fn scenes(base: &Variant, out: &Path, md: &mut String) -> Result<usize> {
    let Some(run) = base
        .of_arch(Arch::GcnShared)
        .into_iter()
        .find(|r| r.checkpoint().is_some())
    else {
        let _ = writeln!(md, "No gcn-shared run with a checkpoint: no scenes.\n");
        return Ok(0);
    };
    let ck = run.checkpoint().expect("usable");
    let cfg = &ck.config;
    let mut before = Learned::initial(cfg, run.seed)?;
    let mut after = Learned::from_checkpoint(ck, run.seed)?;
    for (file, p, what) in [
        (
            "scene-before-training.svg",
            &mut before as &mut dyn Policy,
            "untrained",
        ),
        ("scene-after-training.svg", &mut after, "trained"),
    ] {
        let name = format!("gcn-shared {what} (training seed {})", cfg.seed);
        let trace = record_episode(&cfg.env, run.seed, 0, p, &name)?;
        render::write_svg(&out.join(file), &render::scene_svg(&trace, None)?)?;
        let _ = writeln!(
            md,
            "- [{file}]({file}): gcn-shared seed {}, {what}, evaluation episode 0",
            run.seed
        );
    }
    let _ = writeln!(md);
    Ok(2)
}

/// A JSON object whose members keep the order given: marl-eval reads a run's steps in file
/// order and takes its last member for the absolute metrics.
struct Ordered<V>(Vec<(String, V)>);

impl<V: Serialize> Serialize for Ordered<V> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        let mut m = s.serialize_map(Some(self.0.len()))?;
        for (k, v) in &self.0 {
            m.serialize_entry(k, v)?;
        }
        m.end()
    }
}

/// A member of a marl-eval step: the step count, or a metric's values.
#[derive(Serialize)]
#[serde(untagged)]
enum MarlCell {
    Count(u64),
    Values(Vec<f64>),
}

/// One run (seed) in marl-eval's layout: `step_0`.. then `absolute_metrics`.
type MarlRun = Ordered<Ordered<MarlCell>>;

/// The name of each metric in the marl-eval file (`episode_return`, as marl-eval's examples
/// call the reward).
fn marl_name(m: &Shown) -> &'static str {
    match m.column {
        Metric::EpisodeReward => "episode_return",
        _ => m.name,
    }
}

/// The interval of a marl-eval step, in iterations (the paper's curves average 10).
const MARL_EVERY: usize = 10;

/// One variant as a marl-eval task, with the algorithms `names` (learned architectures and
/// baselines): the seeds every learned one of them finished, cut to the shortest run's steps.
fn marl_task(v: &Variant, names: &[&str]) -> Option<Ordered<Ordered<MarlRun>>> {
    let cfg = v.config.as_ref()?;
    let per = (cfg.env.scenarios * cfg.env.episode_length) as u64;
    let finished = |arch: &str| -> Vec<&Run> {
        v.usable()
            .copied()
            .filter(|r| r.arch.name() == arch && r.finished())
            .collect()
    };
    let learned: Vec<&str> = names
        .iter()
        .copied()
        .filter(|n| !Baseline::ALL.iter().any(|b| b.name() == *n))
        .collect();
    // marl-eval needs the same runs for every algorithm of a task.
    let mut seeds: Vec<u64> = v.usable().map(|r| r.seed).collect();
    seeds.sort();
    seeds.dedup();
    seeds.retain(|s| {
        learned
            .iter()
            .all(|a| finished(a).iter().any(|r| r.seed == *s))
    });
    let steps = learned
        .iter()
        .flat_map(|a| finished(a))
        .map(|r| r.column(Metric::Iteration).len() / MARL_EVERY)
        .min()
        .unwrap_or(0);
    if seeds.is_empty() || (!learned.is_empty() && steps == 0) {
        return None;
    }
    let mut algorithms = Vec::new();
    for &name in names {
        let e = v.evaluated(name)?;
        let mut runs = Vec::new();
        for &seed in &seeds {
            let episodes = &e.per_seed.iter().find(|(s, _)| *s == seed)?.1;
            let run = finished(name).into_iter().find(|r| r.seed == seed);
            let evaluation = EpisodeMetrics::mean(episodes);
            let mut members = Vec::new();
            for k in 0..steps {
                let mut step = vec![(
                    "step_count".to_string(),
                    MarlCell::Count((MARL_EVERY * (k + 1)) as u64 * per),
                )];
                for m in &SHOWN {
                    let value = match run {
                        Some(r) => {
                            let col = &r.column(m.column)[MARL_EVERY * k..MARL_EVERY * (k + 1)];
                            col.iter().sum::<f64>() / MARL_EVERY as f64
                        }
                        None => (m.of)(&evaluation),
                    };
                    step.push((marl_name(m).into(), MarlCell::Values(vec![value])));
                }
                members.push((format!("step_{k}"), Ordered(step)));
            }
            let absolute = SHOWN
                .iter()
                .map(|m| {
                    let values = episodes.iter().map(m.of).collect();
                    (marl_name(m).to_string(), MarlCell::Values(values))
                })
                .collect();
            members.push(("absolute_metrics".into(), Ordered(absolute)));
            runs.push((format!("seed_{seed}"), Ordered(members)));
        }
        algorithms.push((name.to_string(), Ordered(runs)));
    }
    Some(Ordered(algorithms))
}

/// Writes the sweep's results in marl-eval's layout (see the module docs).
fn write_marl_eval(variants: &[Variant], path: &Path) -> Result<()> {
    let mut envs = Vec::new();
    if let Some(base) = variants.iter().find(|v| v.name == "base") {
        let names: Vec<&str> = base
            .evaluated
            .iter()
            .filter(|e| e.acting.is_none())
            .map(|e| e.name.as_str())
            .collect();
        if let Some(task) = marl_task(base, &names) {
            envs.push((
                "sbppo".to_string(),
                Ordered(vec![("base".to_string(), task)]),
            ));
        }
    }
    if variants.len() > 1 {
        let mut names = vec![Arch::GcnShared.name()];
        names.extend(Baseline::ALL.iter().map(|b| b.name()));
        let tasks: Vec<_> = variants
            .iter()
            .filter_map(|v| Some((v.name.clone(), marl_task(v, &names)?)))
            .collect();
        if !tasks.is_empty() {
            envs.push(("sbppo-ablations".to_string(), Ordered(tasks)));
        }
    }
    fsutil::write_atomic(path, crate::json::to_string(&Ordered(envs))?.as_bytes())
}

/// Wall time of each run from its `timing.csv` (kept last: it is the one part that differs
/// between two otherwise identical sweeps).
fn wall_times(runs: &[Run], md: &mut String) {
    let _ = writeln!(
        md,
        "## Wall time\n\n| run | iterations | seconds |\n|---|---|---|"
    );
    for r in runs.iter().filter(|r| r.config().is_some()) {
        let secs = Table::<Timing>::read(&RunFiles::new(&r.dir).timing())
            .ok()
            .map(|t| {
                [Timing::RolloutSeconds, Timing::UpdateSeconds]
                    .iter()
                    .map(|&c| t.column(c).iter().sum::<f64>())
                    .sum::<f64>()
            });
        let done = r.done().unwrap_or(0);
        let _ = writeln!(
            md,
            "| {}/{}/seed-{} | {done} | {} |",
            r.variant,
            r.arch,
            r.seed,
            secs.map_or("unknown".into(), |s| format!("{s:.1}"))
        );
    }
}
