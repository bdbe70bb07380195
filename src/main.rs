//! The `sbppo` command line. Every failure prints one line naming the problem and exits
//! non-zero (2 for invalid arguments, 1 for everything else).

use clap::{Args, Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use sbppo::checkpoint;
use sbppo::env::{
    Connectivity, EnvConfig, EpisodeMetrics, GroupReward, IndividualReward, TerminalLayout,
};
use sbppo::experiment::{self, Ablation, Shard};
use sbppo::nn::Arch;
use sbppo::policy::{self, Baseline, Policy};
use sbppo::ppo::{self, Checkpoint, Learned, Routing, TrainConfig};
use sbppo::runs::{self, RunFiles};
use sbppo::trace::{Recorder, Trace, TraceMeta};
use sbppo::{Error, Result, render, report};
use std::cell::RefCell;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "sbppo",
    version,
    about = "Shared Backbone PPO for multi-UAV coverage"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run a baseline or learned policy on seeded episodes and print its mean metrics.
    Rollout(RolloutArgs),
    /// Train an architecture with PPO, writing metrics, curves and checkpoints.
    Train(TrainArgs),
    /// Evaluate a checkpoint beside the heuristic, hover and random baselines.
    Eval(EvalArgs),
    /// Train every listed architecture for every seed (and ablations), restartable, shardable.
    Experiment(ExperimentArgs),
    /// Summarise a sweep directory: figures like the paper's and summary.md.
    Report {
        /// The sweep directory (`experiment --out`).
        dir: PathBuf,
        /// Evaluation episodes per policy and seed.
        #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(1..=100_000))]
        episodes: u64,
    },
    /// Re-simulate a trace and confirm it bit for bit.
    Replay {
        /// The trace to check.
        #[arg(long, value_name = "FILE.csv")]
        trace: PathBuf,
    },
    /// Draw the scene of a trace at a step as SVG (like the paper's Figs 10-11).
    Render {
        /// The trace to draw.
        #[arg(long, value_name = "FILE.csv")]
        trace: PathBuf,
        /// Where to write the picture.
        #[arg(long, value_name = "FILE.svg")]
        out: PathBuf,
        /// The step to draw (default: the last).
        #[arg(long, value_name = "T")]
        step: Option<usize>,
    },
    /// Write a checkpoint's actor for on-board inference: DIR/actor.bin and DIR/actor.h.
    Export {
        /// A checkpoint file, or a run directory holding checkpoint.bin.
        #[arg(long, value_name = "FILE|RUNDIR")]
        checkpoint: PathBuf,
        /// The output directory (created if needed).
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
    },
    /// Measure throughput.
    Bench {
        /// What to measure.
        #[arg(value_enum)]
        what: BenchTarget,
        /// Seconds per measurement (for `train`: per architecture).
        #[arg(long, default_value_t = 2.0, value_parser = positive_f64)]
        seconds: f64,
        /// Update threads for `train`.
        #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u64).range(1..=2))]
        threads: u64,
    },
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum BenchTarget {
    /// Agent-steps per second of the environment at paper size and scaled up.
    Env,
    /// Forward plus backward of gcn-shared on a 1,250-sample minibatch, against faer's matmul.
    Nn,
    /// Seconds per training iteration (rollout and update) of every architecture.
    Train,
}

/// Scenario options shared by the commands that run episodes (SPEC section 1); unset ones
/// keep the paper's defaults (or, when resuming, the run's own values).
#[derive(Args, Clone, Default)]
struct EnvArgs {
    /// Connectivity preservation mode (SPEC 1.4) [default: penalty].
    #[arg(long, value_parser = parse::<Connectivity>)]
    connectivity: Option<Connectivity>,
    /// Penalty weight for `--connectivity penalty` [default: 5].
    #[arg(long, value_name = "W", value_parser = non_negative_f64)]
    penalty_weight: Option<f64>,
    /// Penalty per undone move for `--connectivity shield` [default: 0].
    #[arg(long, value_name = "P", value_parser = non_negative_f64)]
    undo_penalty: Option<f64>,
    /// Terminal layout: uniform or clustered [default: uniform].
    #[arg(long, value_parser = parse::<TerminalLayout>)]
    terminals: Option<TerminalLayout>,
    /// Individual reward form (SPEC 1.3): paper or exclusive [default: paper].
    #[arg(long, value_parser = parse::<IndividualReward>)]
    individual_reward: Option<IndividualReward>,
    /// Group reward form (SPEC 1.3): formula or component-average [default: formula].
    #[arg(long, value_parser = parse::<GroupReward>)]
    group_reward: Option<GroupReward>,
    /// The preemptive connectivity mask on the actions: on or off [default: off].
    #[arg(long, value_parser = on_off)]
    action_mask: Option<bool>,
}

impl EnvArgs {
    fn is_empty(&self) -> bool {
        self.connectivity.is_none()
            && self.penalty_weight.is_none()
            && self.undo_penalty.is_none()
            && self.terminals.is_none()
            && self.individual_reward.is_none()
            && self.group_reward.is_none()
            && self.action_mask.is_none()
    }

    /// `base` with these options applied.
    fn apply(&self, base: &EnvConfig) -> Result<EnvConfig> {
        let mode = self.connectivity.unwrap_or(base.connectivity);
        let connectivity = match (mode, self.penalty_weight, self.undo_penalty) {
            (Connectivity::Penalty { .. }, Some(weight), None) => Connectivity::Penalty { weight },
            (Connectivity::Shield { .. }, None, Some(undo_penalty)) => {
                Connectivity::Shield { undo_penalty }
            }
            (c, None, None) => c,
            (_, Some(_), _) => {
                return Err(Error::Usage(
                    "--penalty-weight needs --connectivity penalty".into(),
                ));
            }
            (_, _, Some(_)) => {
                return Err(Error::Usage(
                    "--undo-penalty needs --connectivity shield".into(),
                ));
            }
        };
        let cfg = EnvConfig {
            connectivity,
            terminal_layout: self.terminals.unwrap_or(base.terminal_layout),
            individual_reward: self.individual_reward.unwrap_or(base.individual_reward),
            group_reward: self.group_reward.unwrap_or(base.group_reward),
            action_mask: self.action_mask.unwrap_or(base.action_mask),
            ..base.clone()
        };
        cfg.validate()?;
        Ok(cfg)
    }

    fn config(&self) -> Result<EnvConfig> {
        self.apply(&EnvConfig::default())
    }
}

#[derive(Args)]
struct RolloutArgs {
    /// The baseline to run (or give --checkpoint for a learned policy).
    #[arg(long, value_parser = parse::<Baseline>, required_unless_present = "checkpoint")]
    policy: Option<Baseline>,
    /// Run the learned policy of this checkpoint instead (its scenario settings apply).
    #[arg(long, value_name = "FILE", conflicts_with = "policy")]
    checkpoint: Option<PathBuf>,
    /// Master seed: placements from its scenario stream, actions from its action stream.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Episodes to run.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    episodes: u64,
    /// Record the first episode as a CSV trace.
    #[arg(long, value_name = "FILE.csv")]
    trace: Option<PathBuf>,
    #[command(flatten)]
    env: EnvArgs,
}

#[derive(Args)]
struct TrainArgs {
    /// Architecture: mlp-individual, mlp-global, mlp-shared, gcn-individual, gcn-global or
    /// gcn-shared (the paper's method) [default: gcn-shared].
    #[arg(long, value_parser = parse::<Arch>)]
    arch: Option<Arch>,
    /// Master seed [default: 0].
    #[arg(long)]
    seed: Option<u64>,
    /// Iterations; each is one episode in each of the 5 scenarios, then an update
    /// [default: 2000]. With --resume: the new end of the run.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=10_000_000))]
    iterations: Option<u64>,
    /// Output directory for metrics.csv, timing.csv, checkpoint.bin and curves.svg.
    #[arg(long, value_name = "DIR", required_unless_present = "resume")]
    out: Option<PathBuf>,
    /// Continue the stopped run in DIR.
    #[arg(long, value_name = "DIR", conflicts_with = "out")]
    resume: Option<PathBuf>,
    /// Which branch's gradient updates the shared backbone: critic, both or actor
    /// [default: critic].
    #[arg(long, value_parser = parse::<Routing>)]
    routing: Option<Routing>,
    /// Value normalisation: on or off [default: on].
    #[arg(long, value_parser = on_off)]
    value_norm: Option<bool>,
    /// Write a checkpoint every K iterations (and at the end).
    #[arg(long, value_name = "K", default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..))]
    checkpoint_every: u64,
    /// Threads for the update (results are identical for 1 and 2).
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u64).range(1..=2))]
    threads: u64,
    #[command(flatten)]
    env: EnvArgs,
}

#[derive(Args)]
struct EvalArgs {
    /// The checkpoint to evaluate.
    #[arg(long, value_name = "FILE")]
    checkpoint: PathBuf,
    /// Episodes per policy.
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    episodes: u64,
    /// Evaluation seed: every policy meets the same maps.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Take the most probable action instead of sampling one.
    #[arg(long)]
    greedy: bool,
    /// The raw network: no action mask and no shield (connectivity is still measured).
    #[arg(long)]
    no_safety: bool,
}

#[derive(Args)]
struct ExperimentArgs {
    /// Seeds per architecture (seeds 0..S).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=1_000))]
    seeds: u64,
    /// Iterations per run.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=10_000_000))]
    iterations: u64,
    /// The sweep directory.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Comma-separated architectures [default: all six].
    #[arg(long, value_name = "LIST", value_parser = parse_list::<Arch>)]
    arch: Option<List<Arch>>,
    /// Comma-separated ablations of gcn-shared: routing, connectivity, value-norm, reward,
    /// terminals [default: none].
    #[arg(long, value_name = "LIST", value_parser = parse_list::<Ablation>)]
    ablations: Option<List<Ablation>>,
    /// Run only the I-th of K equal slices of the run list (1 <= I <= K).
    #[arg(long, value_name = "I/K", value_parser = parse::<Shard>)]
    shard: Option<Shard>,
    /// Runs in parallel, one per core [default: the machine's cores].
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=256))]
    workers: Option<u64>,
    /// Write a checkpoint every K iterations (and at the end).
    #[arg(long, value_name = "K", default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..))]
    checkpoint_every: u64,
    #[command(flatten)]
    env: EnvArgs,
}

/// A comma-separated list (a newtype, so that clap takes it as one value).
#[derive(Clone)]
struct List<T>(Vec<T>);

fn parse_list<T: std::str::FromStr<Err = Error>>(s: &str) -> std::result::Result<List<T>, String> {
    s.split(',')
        .map(|x| parse::<T>(x.trim()))
        .collect::<std::result::Result<_, _>>()
        .map(List)
}

fn parse<T: std::str::FromStr<Err = Error>>(s: &str) -> std::result::Result<T, String> {
    s.parse().map_err(|e: Error| match e {
        Error::Usage(m) | Error::Config { reason: m, .. } => m,
        other => other.to_string(),
    })
}

fn on_off(s: &str) -> std::result::Result<bool, String> {
    match s {
        "on" => Ok(true),
        "off" => Ok(false),
        _ => Err(format!("`{s}` is not on or off")),
    }
}

fn positive_f64(s: &str) -> std::result::Result<f64, String> {
    match s.parse::<f64>() {
        Ok(x) if x.is_finite() && x > 0.0 => Ok(x),
        _ => Err(format!("`{s}` is not a positive number")),
    }
}

fn non_negative_f64(s: &str) -> std::result::Result<f64, String> {
    match s.parse::<f64>() {
        Ok(x) if x.is_finite() && x >= 0.0 => Ok(x),
        _ => Err(format!("`{s}` is not a number >= 0")),
    }
}

fn progress(len: u64, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} {msg} (eta {eta})")
            .expect("static template")
            .progress_chars("=> "),
    );
    bar.set_prefix(what.to_string());
    bar
}

fn print_metrics(prefix: &str, m: &EpisodeMetrics) {
    println!("{prefix}reward: {:.4}", m.reward);
    println!("{prefix}coverage: {:.4}", m.coverage);
    println!("{prefix}energy: {:.4}", m.energy);
    println!("{prefix}connectivity: {:.4}", m.connectivity);
}

fn rollout(args: RolloutArgs) -> Result<()> {
    let (cfg, mut policy, name): (EnvConfig, Box<dyn Policy>, String) =
        match (&args.checkpoint, args.policy) {
            (Some(path), _) => {
                if !args.env.is_empty() {
                    return Err(Error::Usage(
                        "scenario options come from the checkpoint; drop them or use --policy"
                            .into(),
                    ));
                }
                let ck: Checkpoint = checkpoint::load(path)?;
                let learned = Learned::from_checkpoint(&ck, args.seed)?;
                let name = format!("{}@{}", ck.config.arch, ck.iteration);
                (ck.config.env, Box::new(learned), name)
            }
            (None, Some(b)) => (args.env.config()?, b.policy(args.seed), b.to_string()),
            (None, None) => return Err(Error::Usage("give --policy or --checkpoint".into())),
        };
    let episodes = args.episodes as usize;
    let bar = progress(args.episodes, &format!("rollout {name}"));
    let meta = TraceMeta {
        policy: name.clone(),
        seed: args.seed,
        scenario: 0,
        episode: 0,
    };
    // Both hooks touch the recorder: the first creates it, the second fills it.
    let recorder: RefCell<Option<Recorder>> = RefCell::new(None);
    let want_trace = args.trace.is_some();
    let metrics = policy::evaluate(
        &cfg,
        args.seed,
        episodes,
        policy.as_mut(),
        |episode, sc| {
            if want_trace && episode == 0 {
                *recorder.borrow_mut() = Some(Recorder::new(sc, meta.clone()));
            }
        },
        |view| {
            if view.episode == 0
                && let Some(r) = recorder.borrow_mut().as_mut()
            {
                r.record(&view);
            }
            if view.info.truncated {
                bar.inc(1);
            }
        },
    )?;
    bar.finish_and_clear();
    if let (Some(path), Some(r)) = (&args.trace, recorder.into_inner()) {
        r.finish().write_csv(path)?;
    }
    let m = EpisodeMetrics::mean(&metrics);
    println!("policy: {name}");
    println!("episodes: {episodes}");
    print_metrics("", &m);
    if let Connectivity::Shield { .. } = cfg.connectivity {
        // The total over all episodes, and the share of moves it is.
        let moves = (episodes * cfg.episode_length * cfg.n_uavs) as f64;
        println!("shield_interventions: {}", m.interventions);
        println!("undone_fraction: {:.4}", m.interventions as f64 / moves);
    }
    Ok(())
}

/// The options of `train` that describe the run, checked against a resumed run's own.
fn resumed_mismatch(args: &TrainArgs, cfg: &TrainConfig) -> Result<()> {
    let differ = |what: &str, asked: String, run: String| {
        Err(Error::Usage(format!(
            "--{what} {asked} differs from the resumed run's {run}"
        )))
    };
    if let Some(a) = args.arch.filter(|a| *a != cfg.arch) {
        return differ("arch", a.to_string(), cfg.arch.to_string());
    }
    if let Some(s) = args.seed.filter(|s| *s != cfg.seed) {
        return differ("seed", s.to_string(), cfg.seed.to_string());
    }
    if let Some(r) = args.routing.filter(|r| *r != cfg.routing) {
        return differ("routing", r.to_string(), cfg.routing.to_string());
    }
    if let Some(v) = args.value_norm.filter(|v| *v != cfg.ppo.value_norm) {
        return differ("value-norm", v.to_string(), cfg.ppo.value_norm.to_string());
    }
    if args.env.apply(&cfg.env)? != cfg.env {
        return Err(Error::Usage(
            "scenario options differ from the resumed run's".into(),
        ));
    }
    Ok(())
}

fn train(args: TrainArgs) -> Result<()> {
    let (dir, start) = match (&args.resume, &args.out) {
        (Some(dir), _) => {
            resumed_mismatch(&args, &runs::load_run(dir)?.config)?;
            (dir.clone(), None)
        }
        (None, Some(out)) => {
            let mut cfg = TrainConfig {
                seed: args.seed.unwrap_or(0),
                env: args.env.config()?,
                arch: args.arch.unwrap_or_default(),
                routing: args.routing.unwrap_or_default(),
                ..TrainConfig::default()
            };
            if let Some(k) = args.iterations {
                cfg.ppo.iterations = k as usize;
            }
            if let Some(v) = args.value_norm {
                cfg.ppo.value_norm = v;
            }
            cfg.validate()?;
            (out.clone(), Some(cfg))
        }
        (None, None) => return Err(Error::Usage("give --out DIR or --resume DIR".into())),
    };
    let bar = progress(0, "train");
    let t = runs::train_in(
        &dir,
        start,
        args.iterations.map(|k| k as usize),
        args.checkpoint_every as usize,
        args.threads as usize,
        |trainer, log| {
            if bar.length() == Some(0) {
                bar.set_length(trainer.config().ppo.iterations as u64);
                bar.set_prefix(format!("train {}", trainer.config().arch));
            }
            bar.set_position(log.iteration);
            bar.set_message(format!(
                "reward {:.1} coverage {:.3} energy {:.3}",
                log.episode.reward, log.episode.coverage, log.episode.energy
            ));
            true
        },
    )?;
    bar.finish_and_clear();
    let files = RunFiles::new(&dir);
    println!("arch: {}", t.config().arch);
    println!("iterations: {}", t.iteration());
    println!("metrics: {}", files.metrics().display());
    println!("curves: {}", files.curves().display());
    println!("checkpoint: {}", files.checkpoint().display());
    Ok(())
}

fn eval(args: EvalArgs) -> Result<()> {
    let ck: Checkpoint = checkpoint::load(&args.checkpoint)?;
    let mut learned = Learned::from_checkpoint(&ck, args.seed)?.with(ppo::Acting {
        greedy: args.greedy,
        no_mask: args.no_safety,
    });
    let mut safe_cfg = ck.config.env.clone();
    if args.no_safety {
        safe_cfg.action_mask = false;
        if let Connectivity::Shield { .. } = safe_cfg.connectivity {
            safe_cfg.connectivity = Connectivity::None;
        }
    }
    let cfg = &safe_cfg;
    let episodes = args.episodes as usize;
    let bar = progress(4 * args.episodes, "eval");
    let run = |p: &mut dyn Policy| -> Result<EpisodeMetrics> {
        let m = policy::evaluate(
            cfg,
            args.seed,
            episodes,
            p,
            |_, _| {},
            |v| {
                if v.info.truncated {
                    bar.inc(1);
                }
            },
        )?;
        Ok(EpisodeMetrics::mean(&m))
    };
    let mine = run(&mut learned)?;
    let baselines: Vec<(Baseline, EpisodeMetrics)> = Baseline::ALL
        .iter()
        .map(|&b| Ok((b, run(b.policy(args.seed).as_mut())?)))
        .collect::<Result<_>>()?;
    bar.finish_and_clear();
    println!("arch: {}", ck.config.arch);
    println!("iteration: {}", ck.iteration);
    println!("episodes: {episodes}");
    println!(
        "acting: {}, {}",
        if args.greedy { "greedy" } else { "sampled" },
        if args.no_safety {
            "no safety layer"
        } else {
            "safety layer as trained"
        }
    );
    print_metrics("learned.", &mine);
    for (b, m) in &baselines {
        print_metrics(&format!("{b}."), m);
    }
    Ok(())
}

fn experiment(args: ExperimentArgs) -> Result<()> {
    let base = TrainConfig {
        env: args.env.config()?,
        ppo: ppo::PpoConfig {
            iterations: args.iterations as usize,
            ..ppo::PpoConfig::default()
        },
        ..TrainConfig::default()
    };
    base.validate()?;
    let archs = args.arch.map_or_else(|| Arch::ALL.to_vec(), |l| l.0);
    let all = experiment::plan(
        &base,
        &archs,
        args.seeds,
        &args.ablations.map_or_else(Vec::new, |l| l.0),
    );
    experiment::write_plan(&args.out, &all)?;
    let range = args.shard.map_or(0..all.len(), |s| s.range(all.len()));
    let runs = &all[range.clone()];
    let workers = args.workers.map_or_else(
        || std::thread::available_parallelism().map_or(1, |n| n.get()),
        |w| w as usize,
    );
    let total: u64 = runs.iter().map(|r| r.config.ppo.iterations as u64).sum();
    let bar = progress(total, &format!("experiment: {} runs", runs.len()));
    let outcomes = experiment::run_sweep(
        &args.out,
        runs,
        workers,
        args.checkpoint_every as usize,
        &|_, _| {
            bar.inc(1);
            true
        },
    );
    bar.finish_and_clear();
    let count = |f: fn(&experiment::Outcome) -> bool| outcomes.iter().filter(|o| f(o)).count();
    println!(
        "runs: {} (of {} planned, slice {}..{})",
        runs.len(),
        all.len(),
        range.start + 1,
        range.end
    );
    println!(
        "trained: {}",
        count(|o| matches!(o, experiment::Outcome::Trained))
    );
    println!(
        "skipped: {}",
        count(|o| matches!(o, experiment::Outcome::Skipped))
    );
    println!(
        "busy: {}",
        count(|o| matches!(o, experiment::Outcome::Busy))
    );
    let failed: Vec<&String> = outcomes
        .iter()
        .filter_map(|o| {
            if let experiment::Outcome::Failed(e) = o {
                Some(e)
            } else {
                None
            }
        })
        .collect();
    println!("failed: {}", failed.len());
    match failed.first() {
        Some(first) => Err(Error::Run(format!(
            "{} run(s) failed; first: {first}",
            failed.len()
        ))),
        None => Ok(()),
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Rollout(args) => rollout(args),
        Command::Train(args) => train(args),
        Command::Eval(args) => eval(args),
        Command::Experiment(args) => experiment(args),
        Command::Report { dir, episodes } => {
            let spinner = ProgressBar::new_spinner();
            spinner.enable_steady_tick(std::time::Duration::from_millis(200));
            let summary = report::write_report(&dir, episodes as usize, &mut |what| {
                spinner.set_message(format!("report: {what}"))
            })?;
            spinner.finish_and_clear();
            println!("wrote {}", summary.display());
            Ok(())
        }
        Command::Replay { trace } => {
            let report = Trace::read_csv(&trace)?.replay()?;
            println!("replay matches: {report}");
            Ok(())
        }
        Command::Render { trace, out, step } => {
            let svg = render::scene_svg(&Trace::read_csv(&trace)?, step)?;
            render::write_svg(&out, &svg)?;
            println!("wrote {}", out.display());
            Ok(())
        }
        Command::Export { checkpoint, out } => {
            let e = sbppo::export::export(&checkpoint, &out)?;
            println!("arch: {}", e.arch);
            println!("iteration: {}", e.iteration);
            println!("blob: {}", e.blob.display());
            println!("header: {}", e.header.display());
            println!("blob_bytes: {}", e.bytes);
            println!("values: {}", e.values);
            println!("checksum: 0x{:016x}", e.checksum);
            Ok(())
        }
        Command::Bench {
            what,
            seconds,
            threads,
        } => {
            let mut line = |l: String| println!("{l}");
            match what {
                BenchTarget::Env => sbppo::bench::env_report(seconds, &mut line)?,
                BenchTarget::Nn => {
                    println!(
                        "{}",
                        sbppo::bench::nn::measure(&sbppo::bench::nn::NnBenchConfig::default())
                    )
                }
                BenchTarget::Train => {
                    sbppo::bench::train_report(seconds, threads as usize, &mut line)?
                }
            }
            Ok(())
        }
    }
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) if !e.use_stderr() => {
            // --help and --version.
            let _ = e.print();
            return ExitCode::SUCCESS;
        }
        Err(e) => {
            // One line: clap's message up to its usage block, e.g. the missing argument names.
            let text = e.render().to_string();
            let head: Vec<&str> = text
                .lines()
                .take_while(|l| !l.trim().is_empty())
                .map(str::trim)
                .collect();
            eprintln!("{}", head.join(" "));
            return ExitCode::from(2);
        }
    };
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(if matches!(e, Error::Usage(_)) { 2 } else { 1 })
        }
    }
}
