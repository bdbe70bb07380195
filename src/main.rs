//! The `sbppo` command line. Results are `name: value` lines on stdout (`eval` adds a table to
//! read, its lines behind `--format lines`); progress and notes go to stderr; every failure
//! prints one line naming the problem and exits non-zero (2 for invalid arguments and
//! configuration values, 1 for everything else, 130 after Ctrl-C). A bare command prints its
//! help.
//!
//! Each command has its arguments struct and its function here; `cli/` holds the helpers
//! (value parsers, configuration settings, progress).

mod cli;

/// `println!`, but a closed stdout (`sbppo show DIR | head`) ends the process quietly where
/// `println!` would panic.
macro_rules! out {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        if writeln!(std::io::stdout(), $($arg)*).is_err() {
            std::process::exit(0);
        }
    }};
}

use clap::{Args, Parser, Subcommand};
use cli::parse::{self, List, named, named_list};
use cli::progress::{self, Progress, Shown};
use cli::settings::{self, Given};
use sbppo::checkpoint;
use sbppo::env::{
    ActionMask, Connectivity, EnvConfig, EpisodeMetrics, GroupReward, IndividualReward,
    TerminalLayout,
};
use sbppo::experiment::{self, Ablation, Outcome, Shard};
use sbppo::nn::Arch;
use sbppo::policy::{self, Baseline, Policy};
use sbppo::ppo::{
    Checkpoint, ConnectivityCost, Learned, NUMERICS, Routing, TrainConfig, WarmStart,
};
use sbppo::report::{self, XAxis};
use sbppo::runs::config::Setting;
use sbppo::runs::metrics::{Metric, Table, Warm};
use sbppo::runs::{self, RunFiles, RunStatus};
use sbppo::trace::{Recorder, Trace, TraceMeta};
use sbppo::{Error, Result, render};
use std::cell::RefCell;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "sbppo",
    version,
    about = "Shared Backbone PPO for multi-UAV coverage with connection preservation",
    long_about = "Shared Backbone PPO for multi-UAV communication coverage with connection \
                  preservation (Jiang). Every modelling choice and default is in \
                  docs/scenario.md.",
    arg_required_else_help = true
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Train an architecture with PPO into a run folder (config.json, metrics.csv, timing.csv,
    /// checkpoint.bin, curves.svg), or continue one.
    #[command(
        arg_required_else_help = true,
        after_help = "Example:\n  sbppo train --out runs/quick --iterations 50"
    )]
    Train(Box<TrainArgs>),
    /// Evaluate a checkpoint beside the heuristic, hover and random baselines on the same maps:
    /// in the checkpoint's scenario, actions sampled from the learned policy; mean and
    /// standard deviation over episodes, the share of moves the shield undid, the mask-hit
    /// rate, and paired differences (mean, 95% t interval) against heuristic and hover.
    #[command(
        arg_required_else_help = true,
        after_help = "Example:\n  sbppo eval runs/quick --episodes 20"
    )]
    Eval(EvalArgs),
    /// Run a baseline or learned policy on seeded episodes and print its mean metrics.
    #[command(
        arg_required_else_help = true,
        after_help = "Example:\n  sbppo rollout --policy heuristic --episodes 5 --trace heuristic.csv"
    )]
    Rollout(RolloutArgs),
    /// Print a run's (or a checkpoint's) configuration, progress and last metrics, and whether
    /// a process trains it now.
    #[command(
        arg_required_else_help = true,
        after_help = "Example:\n  sbppo show runs/quick"
    )]
    Show(ShowArgs),
    /// List every configuration key (for --set and --config files) with its default and what
    /// it sets.
    #[command(after_help = "Example:\n  sbppo config | grep ppo.")]
    Config,
    /// Re-simulate a trace and confirm it bit for bit.
    #[command(
        arg_required_else_help = true,
        after_help = "Example:\n  sbppo replay --trace heuristic.csv"
    )]
    Replay(ReplayArgs),
    /// Draw a trace's scene at a step as SVG (like the paper's Figs 10-11), or every step.
    #[command(
        arg_required_else_help = true,
        after_help = "Example:\n  sbppo render --trace heuristic.csv --out scene.svg"
    )]
    Render(RenderArgs),
    /// Train every listed architecture for every seed (and ablations), restartable, shardable.
    #[command(
        arg_required_else_help = true,
        after_help = "Example:\n  sbppo experiment --seeds 3 --iterations 1000 --out sweep"
    )]
    Experiment(ExperimentArgs),
    /// Summarise a sweep directory: figures like the paper's and summary.md.
    #[command(
        arg_required_else_help = true,
        after_help = "Example:\n  sbppo report sweep"
    )]
    Report(ReportArgs),
    /// Write a checkpoint's actor for on-board inference: DIR/actor.bin and DIR/actor.h.
    #[command(
        arg_required_else_help = true,
        after_help = "Example:\n  sbppo export --checkpoint runs/quick --out onboard"
    )]
    Export {
        /// A run folder holding checkpoint.bin, or a checkpoint file.
        #[arg(long, value_name = "RUNDIR|FILE", value_parser = parse::existing)]
        checkpoint: PathBuf,
        /// The output directory (created if needed).
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
    },
    /// Measure throughput.
    #[command(
        arg_required_else_help = true,
        after_help = "Example:\n  sbppo bench env --seconds 2"
    )]
    Bench(BenchArgs),
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum BenchTarget {
    /// Agent-steps per second of the environment at paper size and scaled up.
    Env,
    /// Forward plus backward of gcn-shared on a 1,250-sample minibatch, against faer's matmul.
    Nn,
    /// Seconds per training iteration (rollout and update) of every architecture.
    Train,
    /// Environment and gcn-shared training cost per agent at 10, 100 and 1,000 UAVs
    /// (docs/scenario.md §1.8), and peak memory.
    Scale,
}

/// Scenario options shared by the commands that run episodes (docs/scenario.md §1); unset
/// ones keep the paper's defaults (or the config file's, or a resumed run's).
#[derive(Args, Clone, Default)]
struct EnvArgs {
    /// A swarm of N UAVs at the paper's densities (docs/scenario.md §1.8): 12 N terminals on a
    /// map of side 200 sqrt(N / 10), at most 9 neighbour slots, max(1, 50 / N) scenarios
    /// [default: the paper's 10].
    #[arg(long, value_name = "N", help_heading = "Scenario", value_parser = clap::value_parser!(u64).range(1..=4096))]
    swarm: Option<u64>,
    /// Terminal layout (§1.1) [default: uniform].
    #[arg(long, value_name = "LAYOUT", help_heading = "Scenario", value_parser = named::<TerminalLayout>())]
    terminals: Option<TerminalLayout>,
    /// Individual reward (§1.4): the paper's, or `exclusive` (only terminals no other UAV
    /// covers) [default: paper].
    #[arg(long, value_name = "REWARD", help_heading = "Scenario", value_parser = named::<IndividualReward>())]
    individual_reward: Option<IndividualReward>,
    /// Group reward (§1.4): the paper's formula, or the average over the UAV's connected
    /// component [default: formula].
    #[arg(long, value_name = "REWARD", help_heading = "Scenario", value_parser = named::<GroupReward>())]
    group_reward: Option<GroupReward>,
    /// Connectivity preservation (§1.5): agents outside the largest component are penalised,
    /// the shield undoes disconnecting moves, or none [default: penalty].
    #[arg(long, value_name = "MODE", help_heading = "Connectivity", value_parser = named::<Connectivity>())]
    connectivity: Option<Connectivity>,
    /// Penalty per agent and step outside the largest component, for `--connectivity penalty`
    /// [default: 5].
    #[arg(long, value_name = "W", help_heading = "Connectivity", value_parser = parse::non_negative_f64)]
    penalty_weight: Option<f64>,
    /// Penalty per undone move, for `--connectivity shield` [default: 0].
    #[arg(long, value_name = "P", help_heading = "Connectivity", value_parser = parse::non_negative_f64)]
    undo_penalty: Option<f64>,
    /// The preemptive connectivity mask on the actions (§1.5): off, on (mask v1) or v2
    /// [default: off].
    #[arg(long, value_name = "off|on|v2", help_heading = "Connectivity", value_parser = parse::action_mask)]
    action_mask: Option<ActionMask>,
}

impl EnvArgs {
    /// The options as the settings they stand for.
    fn settings(&self) -> Vec<Given> {
        let mut out = Vec::new();
        if let Some(n) = self.swarm {
            let c = EnvConfig::scaled(n as usize);
            out.push(Given::new("--swarm", "env.n_uavs", c.n_uavs));
            out.push(Given::new("--swarm", "env.n_terminals", c.n_terminals));
            out.push(Given::new("--swarm", "env.map_size", c.map_size));
            out.push(Given::new("--swarm", "env.scenarios", c.scenarios));
            let slots = c.uav_slots.map_or("none".to_string(), |k| k.to_string());
            out.push(Given::new("--swarm", "env.uav_slots", slots));
        }
        if let Some(c) = self.connectivity {
            out.push(Given::new("--connectivity", "env.connectivity", c.name()));
        }
        if let Some(w) = self.penalty_weight {
            out.push(Given::new("--penalty-weight", "env.connectivity.weight", w));
        }
        if let Some(p) = self.undo_penalty {
            out.push(Given::new(
                "--undo-penalty",
                "env.connectivity.undo_penalty",
                p,
            ));
        }
        if let Some(t) = self.terminals {
            out.push(Given::new("--terminals", "env.terminal_layout", t.name()));
        }
        if let Some(r) = self.individual_reward {
            out.push(Given::new(
                "--individual-reward",
                "env.individual_reward",
                r,
            ));
        }
        if let Some(r) = self.group_reward {
            out.push(Given::new("--group-reward", "env.group_reward", r));
        }
        if let Some(m) = self.action_mask {
            out.push(Given::new("--action-mask", "env.action_mask", m.name()));
        }
        out
    }

    /// The scenario these options make of the paper's.
    fn config(&self) -> Result<EnvConfig> {
        Ok(settings::resolve(&TrainConfig::default(), &[], &self.settings())?.env)
    }
}

/// The adaptive connectivity cost (docs/scenario.md §1.7): a Lagrangian charge on the moves
/// that break the swarm, for runs with `--connectivity none`.
#[derive(Args, Clone, Default)]
struct CostArgs {
    /// Charge each pivotal mover (the UAV whose move disconnected the swarm) a cost whose
    /// multiplier a PID controller sets every iteration: `pid`, or `off` [default: off].
    #[arg(long, value_name = "MODE", help_heading = "Connectivity", value_parser = named::<ConnectivityCost>())]
    connectivity_cost: Option<ConnectivityCost>,
    /// The cost rate allowed, charged moves per agent step in [0, 1], for
    /// `--connectivity-cost pid` [default: 0.005].
    #[arg(long, help_heading = "Connectivity", value_name = "RATE", value_parser = parse::non_negative_f64)]
    cost_budget: Option<f64>,
    /// The controller's proportional gain [default: 20].
    #[arg(long, help_heading = "Connectivity", value_name = "KP", value_parser = parse::non_negative_f64)]
    cost_kp: Option<f64>,
    /// The controller's integral gain [default: 5].
    #[arg(long, help_heading = "Connectivity", value_name = "KI", value_parser = parse::non_negative_f64)]
    cost_ki: Option<f64>,
    /// The controller's derivative gain, on rises of the rate [default: 20].
    #[arg(long, help_heading = "Connectivity", value_name = "KD", value_parser = parse::non_negative_f64)]
    cost_kd: Option<f64>,
}

impl CostArgs {
    /// The options as the settings they stand for.
    fn settings(&self) -> Vec<Given> {
        let mut out = Vec::new();
        if let Some(c) = self.connectivity_cost {
            out.push(Given::new(
                "--connectivity-cost",
                "ppo.connectivity_cost",
                c.name(),
            ));
        }
        let gains = [
            ("--cost-budget", "budget", self.cost_budget),
            ("--cost-kp", "kp", self.cost_kp),
            ("--cost-ki", "ki", self.cost_ki),
            ("--cost-kd", "kd", self.cost_kd),
        ];
        for (option, key, value) in gains {
            if let Some(v) = value {
                out.push(Given::new(
                    option,
                    &format!("ppo.connectivity_cost.{key}"),
                    v,
                ));
            }
        }
        out
    }
}

/// Where a run's configuration comes from, beyond the options of its command.
#[derive(Args, Clone, Default)]
struct ConfigArgs {
    /// Start from this JSON configuration (a run folder's config.json, whole or in part);
    /// options and --set override it.
    #[arg(long, value_name = "FILE.json", help_heading = "Configuration", value_parser = parse::existing)]
    config: Option<PathBuf>,
    /// Set any configuration field, e.g. `--set ppo.adam.lr=0.001 --set env.n_uavs=6` (keys:
    /// `sbppo config`; docs/scenario.md says more). Repeatable; applied last.
    #[arg(long = "set", value_name = "KEY=VALUE", help_heading = "Configuration", value_parser = parse::parse::<Setting>)]
    sets: Vec<Setting>,
}

impl ConfigArgs {
    fn file(&self) -> Result<Vec<Given>> {
        self.config
            .as_deref()
            .map_or_else(|| Ok(Vec::new()), settings::from_file)
    }
}

#[derive(Args)]
#[group(skip)]
#[command(group(clap::ArgGroup::new("policy_or_checkpoint").required(true).args(["policy", "checkpoint"])))]
struct RolloutArgs {
    /// The baseline to run (or give --checkpoint for a learned policy).
    #[arg(long, help_heading = "Run", value_parser = named::<Baseline>())]
    policy: Option<Baseline>,
    /// Run the learned policy of this run folder or checkpoint instead (its scenario applies;
    /// actions are sampled from its categorical head).
    #[arg(long, value_name = "RUNDIR|FILE", help_heading = "Run", conflicts_with = "policy", value_parser = parse::existing)]
    checkpoint: Option<PathBuf>,
    /// Master seed: maps from its scenario stream, sampled actions from its action stream.
    #[arg(long, help_heading = "Run", default_value_t = 0)]
    seed: u64,
    /// Episodes to run.
    #[arg(long, value_name = "N", help_heading = "Run", default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    episodes: u64,
    /// Record the first episode as a CSV trace (for replay and render).
    #[arg(long, value_name = "FILE.csv", help_heading = "Run")]
    trace: Option<PathBuf>,
    /// Record every episode as a CSV trace, DIR/episode-K.csv for K = 0..episodes (the folder is
    /// created; existing traces of those names are replaced).
    #[arg(
        long,
        value_name = "DIR",
        help_heading = "Run",
        conflicts_with = "trace"
    )]
    trace_all: Option<PathBuf>,
    #[command(flatten)]
    env: EnvArgs,
}

#[derive(Args)]
#[group(skip)]
#[command(group(clap::ArgGroup::new("out_or_resume").required(true).args(["out", "resume"])))]
struct TrainArgs {
    /// The run folder to create (refused if it holds a run).
    #[arg(long, value_name = "RUNDIR", help_heading = "Run")]
    out: Option<PathBuf>,
    /// Continue the run in RUNDIR (or of RUNDIR/checkpoint.bin) from its last checkpoint.
    #[arg(long, value_name = "RUNDIR", help_heading = "Run", conflicts_with_all = ["out", "config"], value_parser = parse::existing)]
    resume: Option<PathBuf>,
    /// Architecture (docs/scenario.md §2.2) [default: gcn-shared, the paper's method].
    #[arg(long, help_heading = "Run", value_parser = named::<Arch>())]
    arch: Option<Arch>,
    /// Master seed of every random stream [default: 0].
    #[arg(long, help_heading = "Run")]
    seed: Option<u64>,
    /// Iterations; each is one episode in each of the 5 parallel scenarios, then an update
    /// [default: 2000]. With --resume: the new end of the run.
    #[arg(long, value_name = "N", help_heading = "Run", value_parser = clap::value_parser!(u64).range(1..=10_000_000))]
    iterations: Option<u64>,
    /// Write a checkpoint every N iterations (and at the end, and on Ctrl-C).
    #[arg(long, value_name = "N", help_heading = "Run", default_value_t = 10, value_parser = parse::checkpoint_every)]
    checkpoint_every: u64,
    /// Without a terminal (nohup, a batch log), print a progress line every N iterations.
    #[arg(long, value_name = "N", help_heading = "Run", default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..))]
    log_every: u64,
    #[command(flatten)]
    env: EnvArgs,
    #[command(flatten)]
    cost: CostArgs,
    /// Which branch's gradient updates the shared backbone (§2.3) [default: critic].
    #[arg(long, value_name = "BRANCH", help_heading = "Learning", value_parser = named::<Routing>())]
    routing: Option<Routing>,
    /// Value normalisation (§3) [default: on].
    #[arg(long, value_name = "on|off", help_heading = "Learning", value_parser = parse::on_off)]
    value_norm: Option<bool>,
    /// Warm start (§3.2): `heuristic` clones the heuristic, then warms up the critic, then
    /// runs PPO with a fading cross-entropy to it (schedule: --set warm_start.bc_iterations=N,
    /// ...; `sbppo config` lists the keys) [default: off].
    #[arg(long, value_name = "MODE", help_heading = "Learning", value_parser = named::<WarmStart>())]
    warm_start: Option<WarmStart>,
    #[command(flatten)]
    config: ConfigArgs,
    /// Threads for the rollout (one scenario each) and the update (one chunk of each minibatch
    /// each, see --chunks); results are identical for any count.
    #[arg(long, value_name = "N", help_heading = "Performance", default_value_t = 2, value_parser = parse::threads)]
    threads: u64,
    /// Chunks of whole time steps each minibatch is split into, summed in chunk order (a
    /// setting of the run, `ppo.chunks`: it changes the bits, the thread count does not; up to
    /// this many threads share the update) [default: 8].
    #[arg(long, value_name = "N", help_heading = "Performance", value_parser = clap::value_parser!(u64).range(1..=sbppo::ppo::MAX_CHUNKS as u64))]
    chunks: Option<u64>,
}

impl TrainArgs {
    /// The run options as the settings they stand for, then --set.
    fn settings(&self) -> Vec<Given> {
        let mut out = Vec::new();
        if let Some(a) = self.arch {
            out.push(Given::new("--arch", "arch", a));
        }
        if let Some(s) = self.seed {
            out.push(Given::new("--seed", "seed", s));
        }
        if let Some(k) = self.iterations {
            out.push(Given::new("--iterations", "ppo.iterations", k));
        }
        if let Some(r) = self.routing {
            out.push(Given::new("--routing", "routing", r));
        }
        if let Some(v) = self.value_norm {
            out.push(Given::new("--value-norm", "ppo.value_norm", v));
        }
        if let Some(w) = self.warm_start {
            out.push(Given::new("--warm-start", "warm_start", w.name()));
        }
        if let Some(k) = self.chunks {
            out.push(Given::new("--chunks", "ppo.chunks", k));
        }
        out.extend(self.env.settings());
        out.extend(self.cost.settings());
        out.extend(settings::from_sets(&self.config.sets));
        out
    }
}

#[derive(Args)]
#[group(skip)]
#[command(group(clap::ArgGroup::new("run_or_checkpoint").required(true).args(["run", "checkpoint"])))]
struct EvalArgs {
    /// The run folder to evaluate (its checkpoint.bin), or a checkpoint file.
    #[arg(value_name = "RUNDIR|FILE", value_parser = parse::existing)]
    run: Option<PathBuf>,
    /// The same, as an option.
    #[arg(long, value_name = "RUNDIR|FILE", conflicts_with = "run", value_parser = parse::existing)]
    checkpoint: Option<PathBuf>,
    /// Episodes per policy.
    #[arg(long, value_name = "N", default_value_t = 20, value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    episodes: u64,
    /// Evaluation seed: every policy meets the same maps, drawn from this seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Take the most probable action instead of sampling one.
    #[arg(long)]
    greedy: bool,
    /// The raw network: no action mask and no shield (connectivity is still measured).
    #[arg(long)]
    no_safety: bool,
    /// Also print, per policy, the lengths of the swarm's minimum-spanning-tree links over
    /// every step (quantiles, and shares near and beyond the comm range), the rate of moves
    /// that break the swarm, and whether each move the shield undid was the breaking move or
    /// one on the cut-off side (docs/scenario.md §1.7).
    #[arg(long)]
    diagnose: bool,
    /// `table`: a policy x metric table to read; `lines`: one `policy.metric: value` line per
    /// number, for scripts.
    #[arg(long, value_name = "FORMAT", default_value = "table", value_parser = ["table", "lines"])]
    format: String,
}

#[derive(Args)]
struct ShowArgs {
    /// A run folder, or a checkpoint file.
    #[arg(value_name = "RUNDIR|FILE", value_parser = parse::existing)]
    path: PathBuf,
}

#[derive(Args)]
struct ReplayArgs {
    /// The trace to check.
    #[arg(long, value_name = "FILE.csv", value_parser = parse::existing)]
    trace: PathBuf,
}

#[derive(Args)]
#[group(skip)]
#[command(group(clap::ArgGroup::new("out_or_frames").required(true).args(["out", "frames"])))]
struct RenderArgs {
    /// The trace to draw.
    #[arg(long, value_name = "FILE.csv", value_parser = parse::existing)]
    trace: PathBuf,
    /// Where to write the picture of one step (its folder is created; an existing file is
    /// kept unless --force).
    #[arg(long, value_name = "FILE.svg")]
    out: Option<PathBuf>,
    /// Replace the --out file if it exists.
    #[arg(long, requires = "out")]
    force: bool,
    /// The step to draw, 0 being the initial state [default: the last].
    #[arg(long, value_name = "T", conflicts_with = "frames")]
    step: Option<usize>,
    /// Draw every step instead, as DIR/frame-000.svg, frame-001.svg, ... (to watch the
    /// episode, or to turn into a video).
    #[arg(long, value_name = "DIR", conflicts_with = "out")]
    frames: Option<PathBuf>,
}

#[derive(Args)]
struct ExperimentArgs {
    /// Seeds per architecture (seeds 0..N).
    #[arg(long, value_name = "N", help_heading = "Run", value_parser = clap::value_parser!(u64).range(1..=1_000))]
    seeds: u64,
    /// Iterations per run [default: the config's, 2000].
    #[arg(long, value_name = "N", help_heading = "Run", value_parser = clap::value_parser!(u64).range(1..=10_000_000))]
    iterations: Option<u64>,
    /// The sweep directory.
    #[arg(long, value_name = "SWEEPDIR", help_heading = "Run")]
    out: PathBuf,
    /// Comma-separated architectures [default: all six].
    #[arg(long, value_name = "LIST", help_heading = "Run", value_parser = named_list::<Arch>())]
    arch: Option<List<Arch>>,
    /// Comma-separated ablations of gcn-shared [default: none].
    #[arg(long, value_name = "LIST", help_heading = "Run", value_parser = named_list::<Ablation>())]
    ablations: Option<List<Ablation>>,
    /// Run only the I-th of K equal slices of the run list (1 <= I <= K).
    #[arg(long, value_name = "I/K", help_heading = "Run", value_parser = parse::parse::<Shard>)]
    shard: Option<Shard>,
    /// Write a checkpoint every N iterations (and at the end, and on Ctrl-C).
    #[arg(long, value_name = "N", help_heading = "Run", default_value_t = 10, value_parser = parse::checkpoint_every)]
    checkpoint_every: u64,
    /// Without a terminal, print a progress line every N iterations (over all runs).
    #[arg(long, value_name = "N", help_heading = "Run", default_value_t = 100, value_parser = clap::value_parser!(u64).range(1..))]
    log_every: u64,
    /// Runs in parallel, one per core, each on one thread [default: the machine's cores].
    #[arg(long, value_name = "N", help_heading = "Performance", value_parser = clap::value_parser!(u64).range(1..=256))]
    workers: Option<u64>,
    #[command(flatten)]
    env: EnvArgs,
    #[command(flatten)]
    config: ConfigArgs,
}

#[derive(Args)]
struct ReportArgs {
    /// The sweep directory (`experiment --out`).
    #[arg(value_name = "SWEEPDIR", value_parser = parse::existing)]
    dir: PathBuf,
    /// Evaluation episodes per policy and seed.
    #[arg(long, value_name = "N", default_value_t = 20, value_parser = clap::value_parser!(u64).range(1..=100_000))]
    episodes: u64,
    /// The figures' x axis: iterations, or episodes (the paper's; one iteration is one episode
    /// in each parallel scenario).
    #[arg(long, value_name = "AXIS", default_value = "iterations", value_parser = named::<XAxis>())]
    x_axis: XAxis,
    /// Also write the sweep's results in marl-eval's JSON layout (for rliable / BenchMARL
    /// tools) to this file.
    #[arg(long, value_name = "FILE.json")]
    marl_eval: Option<PathBuf>,
}

#[derive(Args)]
struct BenchArgs {
    /// What to measure.
    #[arg(value_enum)]
    what: BenchTarget,
    /// Seconds per measurement (for `train`: per architecture; for `scale`: per size and part).
    #[arg(long, default_value_t = 2.0, value_parser = parse::positive_f64)]
    seconds: f64,
    /// Threads for `train` (rollout and update; see `train --help`).
    #[arg(long, value_name = "N", default_value_t = 2, value_parser = parse::threads)]
    threads: u64,
}

/// A metric's name and its value in an episode.
type Field = (&'static str, fn(&EpisodeMetrics) -> f64);

/// The metrics `eval` and `rollout` print.
const EPISODE_METRICS: [Field; 4] = [
    ("reward", |m| m.reward),
    ("coverage", |m| m.coverage),
    ("energy", |m| m.energy),
    ("connectivity", |m| m.connectivity),
];

/// A number `eval` and `rollout` print: a mean, with its spread when there is one (the sample
/// standard deviation over episodes, or the half-width of a 95% interval).
#[derive(Clone, Copy)]
struct Stat {
    name: &'static str,
    mean: f64,
    spread: Option<f64>,
}

/// Mean and (over more than one episode) sample standard deviation of each metric.
fn episode_stats(all: &[EpisodeMetrics]) -> Vec<Stat> {
    EPISODE_METRICS
        .iter()
        .map(|&(name, of)| {
            let xs: Vec<f64> = all.iter().map(of).collect();
            let k = xs.len() as f64;
            let mean = xs.iter().sum::<f64>() / k;
            let spread = (xs.len() > 1)
                .then(|| (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (k - 1.0)).sqrt());
            Stat { name, mean, spread }
        })
        .collect()
}

/// `stats` as `prefix.name: mean` lines, each followed by `prefix.name.SUFFIX: spread` when
/// it has one (`sd`, or `ci95` for `paired`, whose means are signed).
fn print_stats(prefix: &str, stats: &[Stat], paired: bool) {
    for st in stats {
        let (name, mean) = (st.name, st.mean);
        if paired {
            out!("{prefix}{name}: {mean:+.4}");
        } else {
            out!("{prefix}{name}: {mean:.4}");
        }
        if let Some(x) = st.spread {
            out!(
                "{prefix}{name}.{}: {x:.4}",
                if paired { "ci95" } else { "sd" }
            );
        }
    }
}

/// A table cell: the mean to 4 significant digits, then `± spread` to 2; blank for NaN (a
/// number the policy does not have, as a baseline's mask-hit rate).
fn cell(st: &Stat, signed: bool) -> String {
    if st.mean.is_nan() {
        return String::new();
    }
    let mean = cli::table::sig4(st.mean, signed);
    match st.spread {
        Some(x) if x.is_finite() => format!("{mean} ± {}", cli::table::digits(x, 2, false)),
        _ => mean,
    }
}

/// Rows of policies (their name first) by columns of metrics, under a header row.
fn print_table(first: &str, rows: &[(String, Vec<Stat>)], signed: bool) {
    let Some((_, head)) = rows.first() else {
        return;
    };
    let mut cells = vec![
        std::iter::once(first.to_string())
            .chain(head.iter().map(|st| st.name.to_string()))
            .collect::<Vec<_>>(),
    ];
    for (name, stats) in rows {
        cells.push(
            std::iter::once(name.clone())
                .chain(stats.iter().map(|st| cell(st, signed)))
                .collect(),
        );
    }
    for line in cli::table::render(&cells, 1) {
        out!("{line}");
    }
}

/// The scenario's settings that differ between the reward regimes, in one line.
fn scenario_line(env: &EnvConfig) -> String {
    format!(
        "connectivity {}, terminals {}, reward {} + {}",
        env.connectivity, env.terminal_layout, env.individual_reward, env.group_reward
    )
}

fn rollout(args: RolloutArgs) -> Result<()> {
    let (cfg, mut policy, name): (EnvConfig, Box<dyn Policy>, String) =
        match (&args.checkpoint, args.policy) {
            (Some(path), _) => {
                if !args.env.settings().is_empty() {
                    return Err(Error::Usage(
                        "scenario options come from the checkpoint; drop them or use --policy"
                            .into(),
                    ));
                }
                let path = runs::checkpoint_path(path)?;
                let ck: Checkpoint = checkpoint::load(&path)?;
                note_if_training(&path, ck.iteration);
                let learned = Learned::from_checkpoint(&ck, args.seed)?;
                let name = format!(
                    "{}@{} (training seed {})",
                    ck.config.arch, ck.iteration, ck.config.seed
                );
                (ck.config.env, Box::new(learned), name)
            }
            (None, Some(b)) => {
                let cfg = args.env.config()?;
                let p = b.policy_in(&cfg, args.seed);
                (cfg, p, b.to_string())
            }
            (None, None) => return Err(Error::Usage("give --policy or --checkpoint".into())),
        };
    let episodes = args.episodes as usize;
    let samples = (cfg.episode_length * cfg.n_uavs) as u64;
    let bar = Progress::new("episode", 0, args.episodes, samples, None);
    let meta = TraceMeta {
        policy: name.clone(),
        seed: args.seed,
        scenario: 0,
        episode: 0,
    };
    // Both hooks touch the recorder: the first creates it, the second fills it (and, with
    // --trace-all, writes each episode's trace as it ends, so one is held at a time).
    let recorder: RefCell<Option<Recorder>> = RefCell::new(None);
    let write_error: RefCell<Option<Error>> = RefCell::new(None);
    if let Some(dir) = &args.trace_all {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    let episode_path = |dir: &Path, episode: usize| dir.join(format!("episode-{episode}.csv"));
    let want_trace = args.trace.is_some();
    let metrics = policy::evaluate(
        &cfg,
        args.seed,
        episodes,
        policy.as_mut(),
        |episode, sc| {
            if (want_trace && episode == 0) || args.trace_all.is_some() {
                let meta = TraceMeta {
                    episode,
                    ..meta.clone()
                };
                *recorder.borrow_mut() = Some(Recorder::new(sc, meta));
            }
        },
        |view| {
            if let Some(r) = recorder.borrow_mut().as_mut() {
                r.record(&view);
            }
            if let (Some(dir), true) = (&args.trace_all, view.info.truncated)
                && let Some(r) = recorder.borrow_mut().take()
                && let Err(e) = r.finish().write_csv(&episode_path(dir, view.episode))
            {
                write_error.borrow_mut().get_or_insert(e);
            }
            if view.info.truncated {
                let m = view.scenario.episode_metrics();
                bar.advance(
                    1,
                    Shown {
                        reward: m.reward,
                        coverage: m.coverage,
                        connectivity: m.connectivity,
                    },
                );
            }
        },
    )?;
    bar.finish();
    if let Some(e) = write_error.into_inner() {
        return Err(e);
    }
    if let (Some(path), Some(r)) = (&args.trace, recorder.into_inner()) {
        r.finish().write_csv(path)?;
    }
    out!("policy: {name}");
    out!("episodes: {episodes}");
    print_stats("", &episode_stats(&metrics), false);
    if cfg.connectivity.changes_moves() {
        // The total over all episodes, and the share of moves it is (as `eval` says it).
        let undone: usize = metrics.iter().map(|m| m.interventions).sum();
        out!("undone_moves: {undone}");
        out!(
            "undone: {:.4}",
            undone_share(&metrics, cfg.episode_length * cfg.n_uavs)
        );
    }
    if let Some(path) = &args.trace {
        out!("trace: {}", path.display());
    }
    if let Some(dir) = &args.trace_all {
        out!(
            "traces: {} ({episodes} episodes)",
            episode_path(dir, 0)
                .with_file_name("episode-K.csv")
                .display()
        );
    }
    Ok(())
}

/// What `train` trains: a fresh run (`start`) or the resumed one, in `dir`, from iteration
/// `from`, with configuration `cfg` (a resumed run's with its new end).
struct Start {
    dir: PathBuf,
    start: Option<TrainConfig>,
    from: u64,
    cfg: TrainConfig,
}

/// What `train` trains; `None` when there is nothing to train (a finished run, not extended).
fn train_start(args: &TrainArgs) -> Result<Option<Start>> {
    let line = args.settings();
    let (Some(resume), None) = (&args.resume, &args.out) else {
        let out = args.out.clone().expect("clap requires --out or --resume");
        if out.is_file() {
            return Err(Error::Usage(format!(
                "--out {} is a file; give a directory for the run (it is created)",
                out.display()
            )));
        }
        runs::check_fresh(&out)?;
        let cfg = settings::resolve(&TrainConfig::default(), &args.config.file()?, &line)?;
        return Ok(Some(Start {
            dir: out,
            start: Some(cfg.clone()),
            from: 0,
            cfg,
        }));
    };
    let dir = runs::run_dir(resume)?;
    runs::check_free(&dir)?;
    let ck = runs::load_run(&dir)?;
    // A checkpoint that cannot be trained is refused before anything is printed.
    ck.model()?;
    ck.resumable()
        .map_err(|e| checkpoint::named(&runs::RunFiles::new(&dir).checkpoint(), e))?;
    let wanted = settings::resumed_iterations(&ck.config, &line)? as u64;
    let planned = ck.config.ppo.iterations as u64;
    if wanted < ck.iteration {
        return Err(Error::Usage(format!(
            "--iterations {wanted} is below the {} iterations the run has done",
            ck.iteration
        )));
    }
    note_config(&dir, &ck.config);
    if ck.iteration >= planned && wanted == ck.iteration {
        let d = dir.display();
        out!("run: {d}");
        out!(
            "status: finished ({} of {planned} iterations)",
            ck.iteration
        );
        out!(
            "extend: {} train --resume {d} --iterations {}",
            cli::bin(),
            2 * ck.iteration
        );
        return Ok(None);
    }
    let mut cfg = ck.config;
    cfg.ppo.iterations = wanted as usize;
    Ok(Some(Start {
        dir,
        start: None,
        from: ck.iteration,
        cfg,
    }))
}

/// Brings `dir`'s `config.json` back to `held`, the checkpoint's configuration, saying on
/// stderr what differed ([`cli::run_config::sync`]).
fn note_config(dir: &Path, held: &TrainConfig) {
    if let Some(note) = cli::run_config::sync(dir, held) {
        eprintln!("note: {note}");
    }
}

/// The phases of a warm start as iteration ranges, for the start of a run: two lines, each
/// within 80 columns.
fn warm_plan(w: &WarmStart) -> Option<[String; 2]> {
    let WarmStart::Heuristic {
        bc_iterations,
        dagger_iterations,
        critic_warmup_iterations,
        ce_fade_iterations,
        ..
    } = *w
    else {
        return None;
    };
    let mut parts = Vec::new();
    let mut at = 0;
    for (name, k) in [
        ("clone", bc_iterations),
        ("dagger", dagger_iterations),
        ("critic-warmup", critic_warmup_iterations),
    ] {
        if k > 0 {
            parts.push(format!("{name} {}-{}", at + 1, at + k));
            at += k;
        }
    }
    Some([
        format!("warm start (heuristic): {}", parts.join(", ")),
        format!(
            "then ppo, with a cross-entropy to the heuristic fading over {ce_fade_iterations} \
             iterations"
        ),
    ])
}

fn train(args: TrainArgs) -> Result<()> {
    let Some(Start {
        dir,
        start,
        from,
        cfg,
    }) = train_start(&args)?
    else {
        return Ok(());
    };
    let total = cfg.ppo.iterations as u64;
    let e = &cfg.env;
    let samples = (e.scenarios * e.episode_length * e.n_uavs) as u64;
    let bar = Progress::new("iteration", from, total, samples, Some(args.log_every));
    if start.is_some() {
        bar.println(&format!(
            "training {} (seed {}) in {}: {total} iterations",
            cfg.arch,
            cfg.seed,
            dir.display(),
        ));
        bar.println(&format!("scenario: {}", scenario_line(e)));
    } else {
        bar.println(&format!(
            "resumed {} at iteration {from} of {total}",
            dir.display()
        ));
    }
    for line in warm_plan(&cfg.warm_start).into_iter().flatten() {
        bar.println(&line);
    }
    progress::catch_interrupts();
    let resumed_to = start.is_none().then_some(cfg.ppo.iterations);
    let t = runs::train_in(
        &dir,
        start,
        resumed_to,
        args.checkpoint_every as usize,
        args.threads as usize,
        |_, log| {
            let e = &log.episode;
            bar.advance(
                1,
                Shown {
                    reward: e.reward,
                    coverage: e.coverage,
                    connectivity: e.connectivity,
                },
            );
            !progress::interrupted()
        },
    )?;
    bar.finish();
    let files = RunFiles::new(&dir);
    if !t.finished() {
        progress::exit_interrupted(&format!(
            "interrupted at iteration {} of {total}: checkpoint written; continue with: {} \
             train --resume {}",
            t.iteration(),
            cli::bin(),
            dir.display()
        ));
    }
    out!("arch: {}", t.config().arch);
    out!("iterations: {}", t.iteration());
    out!("wall_seconds: {:.1}", bar.elapsed().as_secs_f64());
    let table = Table::<Metric>::read(&files.metrics())?;
    // The window of report's training columns: the last 10% of the iterations, at least one.
    let last = table.rows().div_ceil(10).max(1).min(table.rows());
    out!(
        "last10%: iterations {}-{}",
        table.rows() - last + 1,
        table.rows()
    );
    for (name, m) in [
        ("reward", Metric::EpisodeReward),
        ("coverage", Metric::Coverage),
        ("energy", Metric::Energy),
        ("connectivity", Metric::Connectivity),
    ] {
        let col = table.column(m);
        let tail = &col[col.len() - last..];
        out!(
            "last10%.{name}: {:.4}",
            tail.iter().sum::<f64>() / last.max(1) as f64
        );
    }
    if t.config().warm_start.is_on() {
        let warm = Table::<Warm>::read(&files.warm_start())?;
        if warm.rows() > 0 {
            let at = warm.rows() - 1;
            let phase = warm.column(Warm::Phase)[at] as usize;
            out!(
                "last.phase: {}",
                sbppo::ppo::Phase::ALL.get(phase).map_or("?", |p| p.name())
            );
            out!("last.ce_loss: {:.4}", warm.column(Warm::CeLoss)[at]);
            out!("last.agreement: {:.4}", warm.column(Warm::Agreement)[at]);
        }
    }
    out!("config: {}", files.config().display());
    out!("metrics: {}", files.metrics().display());
    if t.config().warm_start.is_on() {
        out!("warm_start: {}", files.warm_start().display());
    }
    out!("curves: {}", files.curves().display());
    out!("checkpoint: {}", files.checkpoint().display());
    out!("next: {} eval {}", cli::bin(), dir.display());
    Ok(())
}

/// A policy's episodes in `eval`, and with `--diagnose` the lengths of its spanning-tree links
/// over every step.
type Evaluated = (Vec<EpisodeMetrics>, Vec<f64>);

/// On stderr, when the run of the checkpoint file `checkpoint` is being trained now: that this
/// reads its last checkpoint, of `iteration`.
fn note_if_training(checkpoint: &Path, iteration: u64) {
    let Ok(dir) = runs::run_dir(checkpoint) else {
        return;
    };
    if let Some(pid) = runs::trainer(&dir) {
        eprintln!(
            "note: {} is being trained ({}); this reads its last checkpoint, of iteration \
             {iteration}",
            dir.display(),
            trainer_name(pid)
        );
    }
}

/// The process that trains a run, as a message names it.
fn trainer_name(pid: Option<u32>) -> String {
    pid.map_or_else(|| "by another process".into(), |p| format!("pid {p}"))
}

fn eval(args: EvalArgs) -> Result<()> {
    let Some(given) = args.run.as_ref().or(args.checkpoint.as_ref()) else {
        return Err(Error::Usage(
            "give RUNDIR or --checkpoint RUNDIR|FILE".into(),
        ));
    };
    let path = runs::checkpoint_path(given)?;
    let ck: Checkpoint = checkpoint::load(&path)?;
    note_if_training(&path, ck.iteration);
    let mut learned = Learned::from_checkpoint(&ck, args.seed)?.with(sbppo::ppo::Acting {
        greedy: args.greedy,
        no_mask: args.no_safety,
    });
    let mut safe_cfg = ck.config.env.clone();
    if args.no_safety {
        safe_cfg.action_mask = ActionMask::Off;
        if safe_cfg.connectivity.changes_moves() {
            safe_cfg.connectivity = Connectivity::None;
        }
    }
    let cfg = &safe_cfg;
    let episodes = args.episodes as usize;
    let samples = (cfg.episode_length * cfg.n_uavs) as u64;
    let bar = Progress::new("episode", 0, 4 * args.episodes, samples, None);
    let run = |p: &mut dyn Policy| -> Result<Evaluated> {
        let mut links = Vec::new();
        let mut sc = sbppo::env::Scenario::seeded(cfg.clone(), args.seed)?;
        sc.set_cost_tracking(args.diagnose);
        let metrics = policy::evaluate_in(
            &mut sc,
            episodes,
            p,
            |_, _| {},
            |v| {
                if args.diagnose {
                    sbppo::env::spanning_tree_lengths(v.scenario.positions(), &mut links);
                }
                if v.info.truncated {
                    let m = v.scenario.episode_metrics();
                    bar.advance(
                        1,
                        Shown {
                            reward: m.reward,
                            coverage: m.coverage,
                            connectivity: m.connectivity,
                        },
                    );
                }
            },
        )?;
        Ok((metrics, links))
    };
    let mine = run(&mut learned)?;
    let baselines: Vec<(Baseline, Evaluated)> = Baseline::ALL
        .iter()
        .map(|&b| Ok((b, run(b.policy_in(cfg, args.seed).as_mut())?)))
        .collect::<Result<_>>()?;
    bar.finish();
    out!("checkpoint: {}", path.display());
    out!("arch: {}", ck.config.arch);
    out!("iteration: {}", ck.iteration);
    out!("scenario: the checkpoint's ({})", scenario_line(cfg));
    out!(
        "actions: {}, {}",
        if args.greedy {
            "the most probable of the learned categorical head"
        } else {
            "sampled from the learned categorical head (action stream of --seed)"
        },
        if args.no_safety {
            "no safety layer (no mask, no shield)"
        } else {
            "with the safety layer it was trained with"
        }
    );
    out!("episodes: {episodes}");
    out!("maps: seed {}, the same for every policy", args.seed);
    let moves = cfg.episode_length * cfg.n_uavs;
    let mask_hit = learned.mask_hit();
    let mut policies: Vec<(String, Vec<Stat>)> = Vec::new();
    for (name, m) in std::iter::once(("learned".to_string(), &mine.0))
        .chain(baselines.iter().map(|(b, (m, _))| (b.to_string(), m)))
    {
        let mut stats = episode_stats(m);
        stats.push(Stat {
            name: "undone",
            mean: undone_share(m, moves),
            spread: None,
        });
        if let Some(hit) = mask_hit {
            // Only the learned policy meets the mask's probabilities.
            let mean = if name == "learned" { hit } else { f64::NAN };
            stats.push(Stat {
                name: "mask_hit",
                mean,
                spread: None,
            });
        }
        policies.push((name, stats));
    }
    let paired: Vec<(String, Vec<Stat>)> = baselines
        .iter()
        .filter(|(b, _)| matches!(b, Baseline::Heuristic | Baseline::Hover))
        .map(|(b, (m, _))| (format!("learned-{b}"), paired_stats(&mine.0, m)))
        .collect();
    let diagnostics: Vec<(String, Vec<Diagnostic>)> = if args.diagnose {
        std::iter::once(("learned".to_string(), diagnostics(cfg, &mine.0, mine.1)))
            .chain(
                baselines
                    .into_iter()
                    .map(|(b, (m, links))| (b.to_string(), diagnostics(cfg, &m, links))),
            )
            .collect()
    } else {
        Vec::new()
    };
    if args.format == "lines" {
        for (name, stats) in &policies {
            // The learned policy alone has a mask-hit rate.
            let stats: Vec<Stat> = stats
                .iter()
                .copied()
                .filter(|s| s.mean.is_finite())
                .collect();
            print_stats(&format!("{name}."), &stats, false);
        }
        for (name, stats) in &paired {
            print_stats(&format!("{name}."), stats, true);
        }
        for (name, lines) in &diagnostics {
            for (metric, value, decimals) in lines {
                out!("{name}.{metric}: {value:.decimals$}");
            }
        }
        return Ok(());
    }
    out!("");
    let spread = if episodes > 1 {
        format!("mean ± sd over {episodes} episodes")
    } else {
        "one episode".to_string()
    };
    out!("per policy ({spread}; undone: share of moves the shield undid):");
    print_table("policy", &policies, false);
    if episodes > 1 {
        out!("");
        out!("learned minus baseline on the same maps (mean ± 95% CI half-width):");
        print_table("difference", &paired, true);
    }
    if !diagnostics.is_empty() {
        out!("");
        out!("diagnostics (docs/scenario.md §1.7):");
        let mut rows = vec![
            std::iter::once("metric".to_string())
                .chain(diagnostics.iter().map(|(p, _)| p.clone()))
                .collect::<Vec<_>>(),
        ];
        for (k, (metric, _, _)) in diagnostics[0].1.iter().enumerate() {
            rows.push(
                std::iter::once(metric.to_string())
                    .chain(
                        diagnostics
                            .iter()
                            .map(|(_, l)| cli::table::sig4(l[k].1, false)),
                    )
                    .collect(),
            );
        }
        for line in cli::table::render(&rows, 1) {
            out!("{line}");
        }
    }
    Ok(())
}

/// A number of `eval --diagnose`: its name, its value, and the decimals of its line.
type Diagnostic = (&'static str, f64, usize);

/// The numbers of `eval --diagnose` for one policy (docs/scenario.md §1.7), each with the
/// decimals of its `name: value` line: its spanning-tree link lengths over every step, its
/// rate of breaking moves, and the shield's undos by side.
fn diagnostics(cfg: &EnvConfig, all: &[EpisodeMetrics], mut links: Vec<f64>) -> Vec<Diagnostic> {
    links.sort_by(f64::total_cmp);
    let at = |q: f64| {
        let k = ((q * links.len() as f64).ceil() as usize).clamp(1, links.len().max(1));
        links.get(k - 1).copied().unwrap_or(f64::NAN)
    };
    let share = |f: &dyn Fn(f64) -> bool| {
        links.iter().filter(|&&l| f(l)).count() as f64 / links.len().max(1) as f64
    };
    let range = cfg.comm_range;
    let mut out = vec![
        ("tree_link.p10", at(0.1), 3),
        ("tree_link.p50", at(0.5), 3),
        ("tree_link.p90", at(0.9), 3),
        ("tree_link.max", at(1.0), 3),
        (
            "tree_link.near_range",
            share(&|l| l > 0.9 * range && l <= range),
            4,
        ),
        ("tree_link.beyond_range", share(&|l| l > range), 4),
    ];
    let moves = (all.len() * cfg.episode_length * cfg.n_uavs).max(1) as f64;
    let total = |f: fn(&EpisodeMetrics) -> usize| all.iter().map(f).sum::<usize>();
    out.push((
        "breaking_moves.rate",
        total(|m| m.charged) as f64 / moves,
        5,
    ));
    let (undone, pivotal, cut_off) = (
        total(|m| m.interventions),
        total(|m| m.undone_pivotal),
        total(|m| m.undone_cut_off),
    );
    // As shares of the undone moves (`undone` is their share of all moves).
    let of_undone = |k: usize| k as f64 / undone.max(1) as f64;
    out.push(("undone.mover", of_undone(pivotal), 4));
    out.push(("undone.cut_off", of_undone(cut_off), 4));
    out.push(("undone.other", of_undone(undone - pivotal - cut_off), 4));
    out
}

/// The share of moves the shield undid over all episodes.
fn undone_share(all: &[EpisodeMetrics], moves_per_episode: usize) -> f64 {
    let undone = all.iter().map(|m| m.interventions).sum::<usize>();
    undone as f64 / (moves_per_episode * all.len()).max(1) as f64
}

/// Paired differences on the same maps (episode `e` of both lists met the same map): the mean
/// difference of each metric and, over more than one episode, the half-width of its 95% t
/// interval.
fn paired_stats(mine: &[EpisodeMetrics], theirs: &[EpisodeMetrics]) -> Vec<Stat> {
    EPISODE_METRICS
        .iter()
        .map(|&(name, of)| {
            let d: Vec<f64> = mine
                .iter()
                .zip(theirs)
                .map(|(a, b)| of(a) - of(b))
                .collect();
            let (mean, half) = report::mean_ci(&d);
            Stat {
                name,
                mean,
                spread: half.is_finite().then_some(half),
            }
        })
        .collect()
}

fn show(args: ShowArgs) -> Result<()> {
    let (dir, ck_path) = if args.path.is_dir() {
        (Some(args.path.clone()), runs::checkpoint_path(&args.path)?)
    } else {
        let dir = runs::run_dir(&args.path).ok();
        (dir, args.path.clone())
    };
    let ck: Checkpoint = checkpoint::load(&ck_path)?;
    ck.model()?;
    let planned = ck.config.ppo.iterations as u64;
    if let Some(d) = &dir {
        out!("run: {}", d.display());
    }
    out!("checkpoint: {}", ck_path.display());
    out!("arch: {}", ck.config.arch);
    let resumable = ck.resumable().is_ok();
    out!(
        "training arithmetic: {}{}",
        ck.numerics,
        if resumable {
            String::new()
        } else {
            format!(" (this build's is {NUMERICS}: it evaluates the run, it does not resume it)")
        }
    );
    // Only a run folder has a lock; a lone checkpoint file is not trained.
    let trainer = dir.as_deref().and_then(runs::trainer);
    let status = match trainer {
        Some(pid) => format!("training, {}", trainer_name(pid)),
        None if ck.iteration >= planned => "finished".into(),
        None => "stopped".into(),
    };
    out!("iteration: {} of {planned} ({status})", ck.iteration);
    for (k, v) in runs::config::pairs(&ck.config) {
        out!("config.{k}: {v}");
    }
    let Some(dir) = dir else { return Ok(()) };
    note_config(&dir, &ck.config);
    let table = match Table::<Metric>::read(&RunFiles::new(&dir).metrics()) {
        Ok(mut t) => {
            t.truncate(ck.iteration as usize);
            t
        }
        Err(_) => return Ok(()),
    };
    if table.rows() > 0 {
        for m in Metric::ALL {
            let v = table.column(m)[table.rows() - 1];
            out!("last.{}: {v}", m.name());
        }
    }
    if trainer.is_some() {
        out!(
            "training: the iteration and last.* are the last checkpoint's; metrics.csv runs \
             ahead"
        );
    } else if ck.iteration < planned && resumable {
        out!("continue: {} train --resume {}", cli::bin(), dir.display());
    }
    Ok(())
}

fn experiment(args: ExperimentArgs) -> Result<()> {
    let mut line = args.env.settings();
    if let Some(k) = args.iterations {
        line.push(Given::new("--iterations", "ppo.iterations", k));
    }
    let sets = settings::from_sets(&args.config.sets);
    if let Some(g) = sets
        .iter()
        .find(|g| matches!(g.setting.key.as_str(), "arch" | "seed"))
    {
        return Err(Error::Usage(format!(
            "{}: a sweep plans the architecture and the seed of each run (use --arch and --seeds)",
            g.shown()
        )));
    }
    line.extend(sets);
    // A config file's architecture and seed give way to the sweep's plan.
    let file: Vec<Given> = args
        .config
        .file()?
        .into_iter()
        .filter(|g| !matches!(g.setting.key.as_str(), "arch" | "seed"))
        .collect();
    let base = settings::resolve(&TrainConfig::default(), &file, &line)?;
    let archs = args.arch.map_or_else(|| Arch::ALL.to_vec(), |l| l.0);
    let all = experiment::plan(
        &base,
        &archs,
        args.seeds,
        &args.ablations.map_or_else(Vec::new, |l| l.0),
    );
    experiment::write_plan(&args.out, &all)?;
    let range = args.shard.map_or(0..all.len(), |s| s.range(all.len()));
    let shard = &all[range.clone()];
    let workers = args.workers.map_or_else(
        || std::thread::available_parallelism().map_or(1, |n| n.get()),
        |w| w as usize,
    );
    // Iterations already done count as done from the start, so the bar and the time left are
    // right after a restart.
    let done: u64 = shard
        .iter()
        .map(|r| {
            let dir = args.out.join(&r.dir);
            let done = match runs::run_status(&dir) {
                Ok(RunStatus::Stopped { iteration, .. } | RunStatus::Finished { iteration }) => {
                    iteration
                }
                _ => sbppo::runs::archived(&dir)
                    .ok()
                    .flatten()
                    .map_or(0, |e| e.iteration),
            };
            done.min(r.config.ppo.iterations as u64)
        })
        .sum();
    let total: u64 = shard.iter().map(|r| r.config.ppo.iterations as u64).sum();
    let e = &base.env;
    let samples = (e.scenarios * e.episode_length * e.n_uavs) as u64;
    let bar = Progress::new("iteration", done, total, samples, Some(args.log_every));
    bar.println(&format!(
        "experiment in {}: {} runs (of {} planned), {done}/{total} iterations done, {workers} \
         workers",
        args.out.display(),
        shard.len(),
        all.len(),
    ));
    bar.println(&format!("scenario: {}", scenario_line(e)));
    progress::catch_interrupts();
    let outcomes = experiment::run_sweep(
        &args.out,
        shard,
        workers,
        args.checkpoint_every as usize,
        &|_, log| {
            let e = &log.episode;
            bar.advance(
                1,
                Shown {
                    reward: e.reward,
                    coverage: e.coverage,
                    connectivity: e.connectivity,
                },
            );
            !progress::interrupted()
        },
    );
    bar.finish();
    let count = |f: fn(&Outcome) -> bool| outcomes.iter().filter(|o| f(o)).count();
    out!(
        "runs: {} (of {} planned, slice {}..{})",
        shard.len(),
        all.len(),
        range.start + 1,
        range.end
    );
    out!("trained: {}", count(|o| matches!(o, Outcome::Trained)));
    out!(
        "resumed: {}",
        count(|o| matches!(o, Outcome::Resumed { .. }))
    );
    out!("skipped: {}", count(|o| matches!(o, Outcome::Skipped)));
    out!("busy: {}", count(|o| matches!(o, Outcome::Busy)));
    out!("stopped: {}", count(|o| matches!(o, Outcome::Stopped)));
    let failed: Vec<&String> = outcomes
        .iter()
        .filter_map(|o| match o {
            Outcome::Failed(e) => Some(e),
            _ => None,
        })
        .collect();
    out!("failed: {}", failed.len());
    out!("wall_seconds: {:.1}", bar.elapsed().as_secs_f64());
    if let Some(first) = failed.first() {
        return Err(Error::Run(format!(
            "{} run(s) failed; first: {first}",
            failed.len()
        )));
    }
    if progress::interrupted() {
        progress::exit_interrupted(&format!(
            "interrupted: {} of {total} iterations done, checkpoints written; continue with the \
             same command",
            bar.position()
        ));
    }
    out!("next: {} report {}", cli::bin(), args.out.display());
    Ok(())
}

fn report(args: ReportArgs) -> Result<()> {
    let options = report::Options {
        episodes: args.episodes as usize,
        x_axis: args.x_axis,
        marl_eval: args.marl_eval.clone(),
    };
    let written =
        report::write_report(&args.dir, &options, &mut |what| eprintln!("report: {what}"))?;
    let s = &written.runs;
    out!("planned: {}", s.planned);
    out!("finished: {}", s.finished);
    out!("partial: {}", s.partial);
    out!("missing: {}", s.missing);
    out!("damaged: {}", s.damaged);
    if s.finished < s.planned {
        eprintln!(
            "{} of {} planned runs are not finished (see the Gaps section of summary.md)",
            s.planned - s.finished,
            s.planned
        );
    }
    out!("figures: {}", written.figures);
    if let Some(p) = &args.marl_eval {
        out!("marl_eval: {}", p.display());
    }
    out!("summary: {}", written.summary.display());
    Ok(())
}

fn render(args: RenderArgs) -> Result<()> {
    let trace = Trace::read_csv(&args.trace)?;
    match (&args.frames, &args.out) {
        (Some(dir), _) => {
            let n = render::write_frames(&trace, dir)?;
            out!("frames: {n}");
            out!("dir: {}", dir.display());
        }
        (None, Some(out)) => {
            if out.exists() && !args.force {
                return Err(Error::Run(format!(
                    "{} exists; give --force to replace it",
                    out.display()
                )));
            }
            let svg = render::scene_svg(&trace, args.step)?;
            if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
            }
            render::write_svg(out, &svg)?;
            out!("wrote: {}", out.display());
        }
        (None, None) => return Err(Error::Usage("give --out FILE.svg or --frames DIR".into())),
    }
    Ok(())
}

fn bench(args: BenchArgs) -> Result<()> {
    let mut line = |l: String| out!("{l}");
    match args.what {
        BenchTarget::Env => sbppo::bench::env_report(args.seconds, &mut line),
        BenchTarget::Nn => {
            out!(
                "{}",
                sbppo::bench::nn::measure(&sbppo::bench::nn::NnBenchConfig::default())
            );
            Ok(())
        }
        BenchTarget::Train => {
            sbppo::bench::train_report(args.seconds, args.threads as usize, &mut line)
        }
        BenchTarget::Scale => sbppo::bench::scale_report(
            &[10, 100, 1000],
            args.seconds,
            args.threads as usize,
            &mut line,
        ),
    }
}

/// `sbppo config`: every configuration key with its default and what it sets; the parameters
/// of a variant other than the default under the setting that selects it.
fn config_keys() {
    let mut rows = vec![vec![
        "key=default".to_string(),
        "what it sets (--set KEY=VALUE)".to_string(),
    ]];
    let mut variant = None;
    for d in runs::config::reference() {
        if d.variant != variant {
            if let Some(v) = &d.variant {
                rows.push(vec![format!("with {v}:")]);
            }
            variant = d.variant.clone();
        }
        let indent = if variant.is_some() { "  " } else { "" };
        rows.push(vec![
            format!("{indent}{}={}", d.key, d.default),
            d.meaning.to_string(),
        ]);
    }
    for line in cli::table::render(&rows, 2) {
        out!("{line}");
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Rollout(args) => rollout(args),
        Command::Train(args) => train(*args),
        Command::Eval(args) => eval(args),
        Command::Show(args) => show(args),
        Command::Experiment(args) => experiment(args),
        Command::Report(args) => report(args),
        Command::Replay(args) => {
            let report = Trace::read_csv(&args.trace)?.replay()?;
            out!("replay matches: {report}");
            Ok(())
        }
        Command::Config => {
            config_keys();
            Ok(())
        }
        Command::Export { checkpoint, out } => {
            let e = sbppo::export::export(&checkpoint, &out)?;
            note_if_training(&e.checkpoint, e.iteration);
            out!("arch: {}", e.arch);
            out!("iteration: {}", e.iteration);
            out!("blob: {}", e.blob.display());
            out!("header: {}", e.header.display());
            out!("blob_bytes: {}", e.bytes);
            out!("values: {}", e.values);
            out!("checksum: 0x{:016x}", e.checksum);
            out!("safety_layer: {}", e.safety);
            Ok(())
        }
        Command::Render(args) => render(args),
        Command::Bench(args) => bench(args),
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
        Err(e) if e.kind() == clap::error::ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand => {
            // A bare command: its help.
            let _ = e.print();
            return ExitCode::from(2);
        }
        Err(e) => {
            eprintln!("{}", parse::one_line(&e.render().to_string()));
            return ExitCode::from(2);
        }
    };
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            // A configuration value is invalid input too, from an option or a file.
            let invalid = matches!(e, Error::Usage(_) | Error::Config { .. });
            ExitCode::from(if invalid { 2 } else { 1 })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_command_line_is_consistent() {
        use clap::CommandFactory;
        Cli::command().debug_assert();
    }

    #[test]
    fn a_path_is_never_a_run_folder_and_its_checkpoint_at_once() {
        // The two resolvers agree on a run folder and its checkpoint file.
        let d = std::env::temp_dir().join(format!("sbppo-main-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join("checkpoint.bin"), b"x").unwrap();
        assert_eq!(runs::checkpoint_path(&d).unwrap(), d.join("checkpoint.bin"));
        assert_eq!(runs::run_dir(&d.join("checkpoint.bin")).unwrap(), d);
        let _ = std::fs::remove_dir_all(&d);
    }
}
