//! `sbppo report DIR`: whatever runs of a sweep exist, summarised the way the paper reads
//! them (§4.3, Figs 4-11), with intervals over seeds and the baselines on the same seeds.
//!
//! Writes into `DIR/report/`: `summary.md`; `reward-`, `coverage-` and `energy-` figures
//! `without-aggregator.svg` / `with-aggregator.svg` (Figs 4-9: the three critic designs as
//! lines, mean over seeds with a min-max band, averaged over 10 iterations); and
//! `scene-before-training.svg` / `scene-after-training.svg` (Figs 10-11).

use crate::checkpoint;
use crate::env::{Connectivity, EnvConfig, EpisodeMetrics};
use crate::error::{Error, Result};
use crate::experiment::{PLAN_HEADER, plan_path};
use crate::fsutil;
use crate::nn::Arch;
use crate::policy::{Baseline, Policy, evaluate};
use crate::ppo::{Checkpoint, Learned, TrainConfig};
use crate::render::{self, Chart, Series};
use crate::runs::RunFiles;
use crate::runs::metrics::{Metric, Table, Timing};
use crate::trace::record_episode;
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

fn fmt_ci((m, h): (f64, f64), digits: usize) -> String {
    if h.is_nan() {
        format!("{m:.digits$}")
    } else {
        format!("{m:.digits$} ± {h:.digits$}")
    }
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
    Partial { done: u64, ck: Box<Checkpoint> },
    Finished { ck: Box<Checkpoint> },
}

fn read_plan(dir: &Path) -> Result<Vec<Run>> {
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
        if ckp.exists() {
            run.state = match checkpoint::load::<Checkpoint>(&ckp)
                .and_then(|ck| ck.model().map(|_| ck))
            {
                // Paths relative to the sweep, so that the report does not depend on its place.
                Err(e) => {
                    RunState::Damaged(e.to_string().replace(&format!("{}/", dir.display()), ""))
                }
                Ok(ck) if ck.iteration >= run.iterations => RunState::Finished { ck: Box::new(ck) },
                Ok(ck) => RunState::Partial {
                    done: ck.iteration,
                    ck: Box::new(ck),
                },
            };
            if let Some(done) = run.checkpoint().map(|c| c.iteration as usize) {
                match Table::<Metric>::read(&files.metrics()) {
                    Ok(mut table) => {
                        table.truncate(done);
                        run.metrics = Some(table);
                    }
                    Err(e) => {
                        let e = e.to_string().replace(&format!("{}/", dir.display()), "");
                        run.state = RunState::Damaged(e);
                    }
                }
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

/// A metric the tables show: its training column, its short name (table headers, figure
/// files), its digits, and its value in evaluated episodes.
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

fn eval_mean(
    cfg: &EnvConfig,
    seed: u64,
    episodes: usize,
    p: &mut dyn Policy,
) -> Result<EpisodeMetrics> {
    let m = evaluate(cfg, EVAL_SEED + seed, episodes, p, |_, _| {}, |_| {})?;
    Ok(EpisodeMetrics::mean(&m))
}

/// `DIR/report/`, where the report of the sweep in `dir` goes.
pub fn report_dir(dir: &Path) -> PathBuf {
    dir.join("report")
}

/// Writes `DIR/report/` and returns the path of its `summary.md`; `episodes` evaluation
/// episodes per policy and seed. `progress` hears what is being evaluated (the evaluations are
/// the slow part).
pub fn write_report(
    dir: &Path,
    episodes: usize,
    progress: &mut dyn FnMut(&str),
) -> Result<PathBuf> {
    let runs = read_plan(dir)?;
    let out = report_dir(dir);
    std::fs::create_dir_all(&out).map_err(|e| Error::io(&out, e))?;
    let mut md = String::new();
    let _ = writeln!(md, "# sbppo sweep report\n");
    let finished = runs
        .iter()
        .filter(|r| matches!(r.state, RunState::Finished { .. }))
        .count();
    let _ = writeln!(md, "{finished} of {} planned runs finished.\n", runs.len());
    gaps(&runs, &mut md);
    let mut variants: Vec<&str> = Vec::new();
    for r in &runs {
        if !variants.contains(&r.variant.as_str()) {
            variants.push(&r.variant);
        }
    }
    let mut ablation_rows = Vec::new();
    for v in &variants {
        let group: Vec<&Run> = runs.iter().filter(|r| r.variant == *v).collect();
        ablation_rows.extend(variant_tables(v, &group, episodes, &mut md, progress)?);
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
    let base: Vec<&Run> = runs.iter().filter(|r| r.variant == "base").collect();
    progress("figures and scenes");
    figures(&base, &out, &mut md)?;
    scenes(&base, &out, &mut md)?;
    wall_times(&runs, &mut md);
    let summary = out.join("summary.md");
    fsutil::write_atomic(&summary, md.as_bytes())?;
    Ok(summary)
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
                RunState::Finished { .. } => None,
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

/// The tables of one variant: its scenario, training, shield share and evaluation. Returns the
/// paper's method's row of the table that compares the variants.
fn variant_tables(
    variant: &str,
    group: &[&Run],
    episodes: usize,
    md: &mut String,
    progress: &mut dyn FnMut(&str),
) -> Result<Option<String>> {
    let usable: Vec<&Run> = group
        .iter()
        .copied()
        .filter(|r| r.checkpoint().is_some())
        .collect();
    let Some(first) = usable.first() else {
        let _ = writeln!(md, "## Variant `{variant}`\n\nNo usable run.\n");
        return Ok(None);
    };
    let cfg: TrainConfig = first.checkpoint().expect("usable").config.clone();
    let _ = writeln!(
        md,
        "## Variant `{variant}`\n\n{}; {} iterations planned.\n",
        scenario_line(&cfg),
        first.iterations
    );
    let mut archs: Vec<Arch> = Vec::new();
    for r in &usable {
        if !archs.contains(&r.arch) {
            archs.push(r.arch);
        }
    }
    let by_arch =
        |arch: Arch| -> Vec<&Run> { usable.iter().copied().filter(|r| r.arch == arch).collect() };
    let train_cells = training_table(&archs, &by_arch, md);
    if let Connectivity::Shield { .. } = cfg.env.connectivity {
        shield_share(&cfg.env, &archs, &by_arch, md);
    }
    let mut seeds: Vec<u64> = usable.iter().map(|r| r.seed).collect();
    seeds.sort();
    seeds.dedup();
    let _ = writeln!(
        md,
        "\n### Evaluation ({episodes} held-out episodes per run seed s, maps of seed {EVAL_SEED} + s; mean ± 95% CI over seeds)\n\n\
| policy | seeds | reward | coverage | energy | connectivity | coverage - hover (paired) | covers more than hover? |\n\
|---|---|---|---|---|---|---|---|"
    );
    let mut rows = Vec::new();
    for &arch in &archs {
        let mut row = Evaluated {
            name: arch.to_string(),
            ..Evaluated::default()
        };
        for r in by_arch(arch) {
            progress(&format!("{variant}: evaluating {arch} seed {}", r.seed));
            let ck = r.checkpoint().expect("usable");
            let mut p = Learned::from_checkpoint(ck, EVAL_SEED + r.seed)?;
            row.per_seed
                .push((r.seed, eval_mean(&cfg.env, r.seed, episodes, &mut p)?));
        }
        rows.push(row);
    }
    for b in Baseline::ALL {
        progress(&format!("{variant}: evaluating {b}"));
        let mut row = Evaluated {
            name: b.to_string(),
            ..Evaluated::default()
        };
        for &s in &seeds {
            let mut p = b.policy(EVAL_SEED + s);
            row.per_seed
                .push((s, eval_mean(&cfg.env, s, episodes, p.as_mut())?));
        }
        rows.push(row);
    }
    let hover: BTreeMap<u64, f64> = rows
        .iter()
        .find(|r| r.name == Baseline::Hover.name())
        .map(|r| r.per_seed.iter().map(|(s, m)| (*s, m.coverage)).collect())
        .unwrap_or_default();
    let mut variant_row = None;
    for row in &rows {
        let _ = writeln!(md, "{}", row.table_row(&hover));
        if row.name == Arch::GcnShared.name() && !train_cells.is_empty() {
            let (diff, verdict) = row.against_hover(&hover);
            let cov: Vec<f64> = row.per_seed.iter().map(|(_, m)| m.coverage).collect();
            variant_row = Some(format!(
                "| {variant} | {} | {} | {} | {} | {verdict} |",
                row.per_seed.len(),
                train_cells.join(" | "),
                fmt_ci(mean_ci(&cov), 4),
                fmt_ci(diff, 4)
            ));
        }
    }
    let _ = writeln!(md);
    Ok(variant_row)
}

/// The settings a variant's runs share.
fn scenario_line(cfg: &TrainConfig) -> String {
    let env = &cfg.env;
    format!(
        "Scenario: connectivity {}, terminals {}, reward {} + {}; routing {} (shared archs), value norm {}",
        env.connectivity,
        env.terminal_layout,
        env.individual_reward,
        env.group_reward,
        cfg.routing,
        if cfg.ppo.value_norm { "on" } else { "off" },
    )
}

/// Training curves: per seed the mean of the final 10% of iterations, then mean and CI over
/// seeds. Returns the paper's method's cells, for the table that compares the variants.
fn training_table<'a>(
    archs: &[Arch],
    by_arch: &dyn Fn(Arch) -> Vec<&'a Run>,
    md: &mut String,
) -> Vec<String> {
    let _ = writeln!(
        md,
        "### Training (mean ± 95% CI over seeds of the last 10% of iterations)\n\n\
| arch | seeds | reward | coverage | energy | connectivity |\n|---|---|---|---|---|---|"
    );
    let mut train_cells = Vec::new();
    for &arch in archs {
        let rs = by_arch(arch);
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
fn shield_share<'a>(
    env: &EnvConfig,
    archs: &[Arch],
    by_arch: &dyn Fn(Arch) -> Vec<&'a Run>,
    md: &mut String,
) {
    let moves = (env.scenarios * env.episode_length * env.n_uavs) as f64;
    let parts: Vec<String> = archs
        .iter()
        .map(|&arch| {
            let per_seed: Vec<f64> = by_arch(arch)
                .iter()
                .map(|r| final_mean(r.column(Metric::ShieldInterventions)) / moves)
                .collect();
            format!("{arch} {}", fmt_ci(mean_ci(&per_seed), 3))
        })
        .collect();
    let _ = writeln!(
        md,
        "\nShare of moves undone by the shield (last 10% of iterations): {}.",
        parts.join("; ")
    );
}

/// One policy's held-out evaluation, per run seed.
#[derive(Debug, Clone, Default)]
struct Evaluated {
    name: String,
    per_seed: Vec<(u64, EpisodeMetrics)>,
}

impl Evaluated {
    /// The paired coverage difference to hover on the same seeds, and its verdict.
    fn against_hover(&self, hover: &BTreeMap<u64, f64>) -> ((f64, f64), &'static str) {
        let d: Vec<f64> = self
            .per_seed
            .iter()
            .map(|(s, e)| e.coverage - hover[s])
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

    fn table_row(&self, hover: &BTreeMap<u64, f64>) -> String {
        let mut row = format!("| {} | {} |", self.name, self.per_seed.len());
        for m in &SHOWN {
            let xs: Vec<f64> = self.per_seed.iter().map(|(_, e)| (m.of)(e)).collect();
            let _ = write!(row, " {} |", fmt_ci(mean_ci(&xs), m.digits));
        }
        if self.name == Baseline::Hover.name() {
            row.push_str(" - | - |");
        } else {
            let (diff, verdict) = self.against_hover(hover);
            let _ = write!(row, " {} | {verdict} |", fmt_ci(diff, 4));
        }
        row
    }
}

/// Figs 4-9: per metric, one figure without and one with the graph aggregator; the three
/// critic designs as lines, mean over seeds with a min-max band, 10-iteration moving average.
fn figures(base: &[&Run], out: &Path, md: &mut String) -> Result<()> {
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
    let _ = writeln!(md, "## Figures\n");
    for shown in &SHOWN[..3] {
        let label = shown.name;
        for (name, archs) in &groups {
            let mut chart = Chart::new(
                format!("{label} {}", name.replace('-', " ")),
                "iteration",
                format!("{label} (10-iteration mean)"),
            );
            for arch in archs {
                let curves: Vec<Vec<f64>> = base
                    .iter()
                    .filter(|r| r.arch == *arch && r.checkpoint().is_some())
                    .map(|r| r.column(shown.column).to_vec())
                    .collect();
                let len = curves.iter().map(Vec::len).min().unwrap_or(0);
                if len == 0 {
                    continue;
                }
                let smooth: Vec<Vec<f64>> = curves
                    .iter()
                    .map(|c| render::moving_average(&c[..len], 10))
                    .collect();
                let at = |f: fn(f64, f64) -> f64, init: f64| -> Vec<f64> {
                    (0..len)
                        .map(|i| smooth.iter().map(|c| c[i]).fold(init, f))
                        .collect()
                };
                let mean: Vec<f64> = (0..len)
                    .map(|i| smooth.iter().map(|c| c[i]).sum::<f64>() / smooth.len() as f64)
                    .collect();
                let x: Vec<f64> = (1..=len).map(|i| i as f64).collect();
                chart.series.push(
                    Series::new(format!("{arch} ({} seeds)", curves.len()), x, mean)
                        .with_band(at(f64::min, f64::INFINITY), at(f64::max, f64::NEG_INFINITY)),
                );
            }
            let file = format!("{label}-{name}.svg");
            render::write_svg(&out.join(&file), &chart.to_svg())?;
            let _ = writeln!(md, "- [{file}]({file})");
        }
    }
    let _ = writeln!(md);
    Ok(())
}

/// Figs 10-11: one evaluation episode of the paper's method before and after training.
fn scenes(base: &[&Run], out: &Path, md: &mut String) -> Result<()> {
    let Some(run) = base
        .iter()
        .find(|r| r.arch == Arch::GcnShared && r.checkpoint().is_some())
    else {
        let _ = writeln!(md, "No gcn-shared run: no scenes.\n");
        return Ok(());
    };
    let ck = run.checkpoint().expect("checked");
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
        let trace = record_episode(&cfg.env, run.seed, 0, p, &format!("gcn-shared {what}"))?;
        render::write_svg(&out.join(file), &render::scene_svg(&trace, None)?)?;
        let _ = writeln!(
            md,
            "- [{file}]({file}): gcn-shared seed {}, {what}, evaluation episode 0",
            run.seed
        );
    }
    let _ = writeln!(md);
    Ok(())
}

/// Wall time of each run from its `timing.csv` (kept last: it is the one part that differs
/// between two otherwise identical sweeps).
fn wall_times(runs: &[Run], md: &mut String) {
    let _ = writeln!(
        md,
        "## Wall time\n\n| run | iterations | seconds |\n|---|---|---|"
    );
    for r in runs.iter().filter(|r| r.checkpoint().is_some()) {
        let secs = Table::<Timing>::read(&RunFiles::new(&r.dir).timing())
            .ok()
            .map(|t| {
                [Timing::RolloutSeconds, Timing::UpdateSeconds]
                    .iter()
                    .map(|&c| t.column(c).iter().sum::<f64>())
                    .sum::<f64>()
            });
        let done = r.checkpoint().map_or(0, |c| c.iteration);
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
