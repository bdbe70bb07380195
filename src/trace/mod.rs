//! Episode traces: one episode of one [`Scenario`] as a CSV file that pandas or a spreadsheet
//! opens, read back bit-exactly and replayed against the simulator.
//!
//! A [`Recorder`] watches an episode (e.g. through the `on_start` / `on_step` hooks of
//! [`crate::policy::evaluate`], or simply with [`record_episode`]) and yields a [`Trace`]:
//! the full [`EnvConfig`], metadata ([`TraceMeta`]), the terminals, the initial UAV state and,
//! per step, every action and every recorded value. [`Trace::write_csv`] writes it,
//! [`Trace::read_csv`] reads it back (every problem is one [`Error::Trace`] line naming it), and
//! [`Trace::replay`] re-derives the episode's start from its seed and config, re-simulates the
//! recorded actions (the environment is plain scalar IEEE arithmetic) and compares every
//! recorded value bit for bit, so a trace that replays follows from (seed, config, actions).
//!
//! An output format: it depends on `env` (and `policy`, to record), never the reverse. The
//! header lines are derived from [`TraceMeta`] and [`EnvConfig`] by serde (`header.rs`), so a
//! new config field needs no edit here; `read.rs` parses the table, naming the line of every
//! problem.
//!
//! # File layout (version 3)
//!
//! ```text
//! # sbppo-trace v3
//! # One episode of the sbppo multi-UAV coverage scenario. ...
//! # meta.policy=random
//! # meta.seed=7
//! # meta.scenario=0
//! # meta.episode=0
//! # env.map_size=200
//! # env.n_uavs=10
//! # env.terminal_layout=uniform
//! # env.connectivity=penalty
//! # env.connectivity.weight=5
//! # env.uav_slots=none
//! # ... (every field of EnvConfig)
//! kind,step,id,action,x,y,vx,vy,reward,energy,coverage,covered,connected,interventions,observations,undone,individual,group,link,component
//! terminal,0,0,,12.25,130.5,,,,,,,,,,,,,,
//! ...
//! uav,0,0,,101.5,88.25,0,0,,,,,,,,,,,,
//! ...
//! step,1,,,,,,,,,0.108,13,1,0,1f0621a8cdcfbac4,,,,,
//! uav,1,0,7,101.5,87.75,0,-0.5,2.1,0.625,,,,,,0,1,0.05,0,0
//! ...
//! # digest=48a562e20310f09d
//! ```
//!
//! * The first line is the magic and version line `# sbppo-trace v3`. Version 2 files (no
//!   per-UAV reward terms) are refused with a one-line error naming both versions; re-record
//!   them with this build.
//! * Header lines `# key=value` follow, derived by serde from [`TraceMeta`] (`meta.policy`,
//!   `meta.seed`, `meta.scenario`, `meta.episode`) and then [`EnvConfig`] (one `env.<field>` line per field, in
//!   declaration order): enums by name with their parameters as sub-keys
//!   (`env.connectivity=penalty`, `env.connectivity.weight=5`), options as `none` or the value,
//!   text escaped (`\\`, `\n`, `\r`, `\u{..}`). Other `#` lines are free comments.
//! * Then one CSV table with a header row. Every row has the same 20 columns; a column that
//!   does not apply to a row's kind is empty (pandas reads it as NaN):
//!
//! | column | meaning |
//! |---|---|
//! | `kind` | `terminal`, `uav` or `step` |
//! | `step` | 0 for terminals and the initial UAV state; t = 1..episode_length for the state after the t-th action |
//! | `id` | terminal index (terminal rows) or UAV id (uav rows); empty in step rows |
//! | `action` | uav rows of step t >= 1: the action (0..17, docs/scenario.md §1.2) the UAV took at step t |
//! | `x`, `y` | terminal position, or UAV position after step t (initial position at step 0) |
//! | `vx`, `vy` | UAV velocity after step t (at rest at step 0) |
//! | `reward` | uav rows, t >= 1: the UAV's reward of step t |
//! | `energy` | uav rows, t >= 1: energy_i of step t (docs/scenario.md §1.4) |
//! | `coverage` | step rows: distinct covered terminals / terminals after step t |
//! | `covered` | step rows: distinct covered terminals |
//! | `connected` | step rows: 1 if the communication graph is connected after step t, else 0 |
//! | `interventions` | step rows: moves undone by the shield at step t (docs/scenario.md §1.5) |
//! | `observations` | step rows: FNV-1a of every UAV's observation the step-t actions were chosen from (f32, little-endian), 16 hex digits |
//! | `undone` | uav rows, t >= 1: 1 if the shield undid the UAV's step-t move, else 0 (docs/scenario.md §1.5) |
//! | `individual` | uav rows, t >= 1: individual_i of step t, n_i or -1 (docs/scenario.md §1.4) |
//! | `group` | uav rows, t >= 1: group_i of step t |
//! | `link` | uav rows, t >= 1: the connectivity term of step t (penalty or undo penalty, else 0) |
//! | `component` | uav rows, t >= 1: the UAV's communication component after step t, numbered in order of their lowest member id |
//!
//! Every reward is explained by its row: `reward = (individual + group) / energy + link`, the
//! very expression the simulator evaluates (so with the same rounding).
//!
//! * The last line, `# digest=` and 16 hex digits, is the FNV-1a digest of every byte before
//!   it: [`Trace::replay`] refuses a file edited after it was written.
//!
//! The writer emits the terminal rows, the step-0 uav rows, then for each step its `step` row
//! followed by its uav rows in id order; the reader accepts the rows in any order, but every row
//! exactly once. Floats are printed with Rust's shortest round-trip formatting (`{}`), so reading
//! them back gives the same bits; `-0` is a negative zero.
//!
//! # Opening a trace in pandas
//!
//! ```python
//! import pandas as pd
//! df = pd.read_csv("trace.csv", comment="#")
//! uav = df[df.kind == "uav"]
//! x = uav.pivot(index="step", columns="id", values="x")        # one column per UAV
//! swarm = df[df.kind == "step"].set_index("step")[["coverage", "connected"]]
//! terminals = df[df.kind == "terminal"][["x", "y"]]
//! header = dict(l[2:].rstrip("\n").split("=", 1) for l in open("trace.csv")
//!               if l.startswith(("# env.", "# meta.")))
//! ```
//!
//! Empty cells make pandas read `id`, `action` and the step-row columns as floats; filter on
//! `kind` first and cast (`uav.astype({"id": int, "action": int})`). Current pandas parses the
//! floats exactly (same bits as Rust); with old versions pass `float_precision="round_trip"`.
//!
//! # Recording
//!
//! [`record_episode`] is the one-call way. With [`evaluate`] directly, both hooks need the
//! recorder (`on_start` creates it, as it must see the state right after the reset; `on_step`
//! feeds it), so keep it in a `RefCell`:
//!
//! ```
//! use sbppo::env::EnvConfig;
//! use sbppo::policy::{Hover, evaluate};
//! use sbppo::trace::{Recorder, TraceMeta};
//! use std::cell::RefCell;
//!
//! let cfg = EnvConfig { episode_length: 10, ..EnvConfig::default() };
//! let rec: RefCell<Option<Recorder>> = RefCell::new(None);
//! let meta = TraceMeta { policy: "hover".into(), seed: 7, scenario: 0, episode: 0 };
//! evaluate(&cfg, 7, 1, &mut Hover,
//!     |_, sc| *rec.borrow_mut() = Some(Recorder::new(sc, meta.clone())),
//!     |view| {
//!         if let Some(r) = rec.borrow_mut().as_mut() {
//!             r.record(&view);
//!         }
//!     },
//! )?;
//! let trace = rec.into_inner().unwrap().finish();
//! assert_eq!(trace.replay()?.steps, 10);
//! # Ok::<(), sbppo::Error>(())
//! ```

use crate::env::{EnvConfig, EpisodeMetrics, N_ACTIONS, RewardTerms, Scenario, StepInfo};
use crate::error::{Error, Result};
use crate::flat::{self, show};
use crate::fsutil;
use crate::policy::{Policy, StepView, evaluate};
use crate::rng::{self, Stream};
use serde::{Deserialize, Serialize};
use std::cell::RefCell;
use std::fmt::{Display, Write as _};
use std::path::Path;

/// The first line of every trace file: magic and format version (2: the start is re-derived
/// from `meta.seed`, `meta.scenario` and `meta.episode`, steps carry an observation digest, and
/// the last line is the file's digest; 3: uav rows carry the shield's undo, the reward's terms
/// and the UAV's component).
pub const MAGIC: &str = "# sbppo-trace v3";

/// The column header row of the table.
pub const COLUMNS: &str = "kind,step,id,action,x,y,vx,vy,reward,energy,coverage,covered,connected,interventions,observations,undone,individual,group,link,component";

/// The start of the last line: the FNV-1a digest (16 hex digits) of every byte before it.
pub const DIGEST: &str = "# digest=";

/// Largest trace file [`Trace::read_csv`] reads (512 MiB).
pub const MAX_TRACE_BYTES: u64 = 512 << 20;

/// Prefix of the header keys of [`TraceMeta`].
const META: &str = "meta";
/// Prefix of the header keys of [`EnvConfig`].
const ENV: &str = "env";

mod read;

/// Where a trace comes from. The replay re-derives the episode's start from it: the placement
/// after `episode + 1` resets of stream `Scenario(scenario)` of `seed`.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct TraceMeta {
    /// The policy's name (e.g. `random`, `heuristic`, a checkpoint path).
    pub policy: String,
    /// The seed whose scenario stream placed the episode.
    pub seed: u64,
    /// Which scenario stream of the seed (0 for [`evaluate`]; `k` for scenario `k` of a
    /// [`crate::env::VecEnv`]).
    pub scenario: u32,
    /// The episode's index in that stream, from 0.
    pub episode: usize,
}

/// The largest `meta.episode` a trace may claim (the replay re-derives the start by that many
/// resets).
pub const MAX_EPISODE: usize = 1_000_000;

/// The digest of a set of observations: FNV-1a of their f32 values' little-endian bytes.
pub fn observation_digest(obs: &[f32]) -> u64 {
    obs.iter().fold(crate::checkpoint::FNV_BASIS, |h, x| {
        crate::checkpoint::fnv1a_extend(h, &x.to_le_bytes())
    })
}

/// What the file a trace was read from says about its own integrity.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FileDigest {
    /// Recorded in memory, not read from a file.
    Recorded,
    /// The file's last line holds the digest of everything before it, and it matches.
    Matches,
    /// The file has no digest line.
    Missing,
    /// The digest line does not match the content: the file was edited after it was written.
    Differs,
}

/// Everything recorded about one step (1-based step t: the state after the t-th action).
#[derive(Debug, Clone, PartialEq)]
pub struct TraceStep {
    /// The action of each UAV, in `0..17`.
    pub actions: Vec<usize>,
    /// UAV positions after the step.
    pub positions: Vec<[f64; 2]>,
    /// UAV velocities after the step.
    pub velocities: Vec<[f64; 2]>,
    /// Each UAV's reward.
    pub rewards: Vec<f64>,
    /// Each UAV's energy_i (docs/scenario.md §1.4).
    pub energy: Vec<f64>,
    /// Distinct covered terminals / terminals.
    pub coverage: f64,
    /// Distinct covered terminals.
    pub covered: usize,
    /// Whether the communication graph is connected after the step.
    pub connected: bool,
    /// Moves undone by the shield at this step.
    pub interventions: usize,
    /// [`observation_digest`] of every UAV's observation the actions were chosen from.
    pub observations: u64,
    /// Whether the shield undid each UAV's move at this step (docs/scenario.md §1.5).
    pub undone: Vec<bool>,
    /// The terms of each UAV's reward: `reward = (individual + group) / energy + link`.
    pub terms: Vec<RewardTerms>,
    /// Each UAV's communication component after the step ([`crate::env::CommGraph::components`]).
    pub components: Vec<u32>,
}

/// One recorded episode of one scenario. Two traces are equal when their content is, wherever
/// they come from (`file_digest` aside).
#[derive(Debug, Clone)]
pub struct Trace {
    /// The scenario's configuration.
    pub config: EnvConfig,
    /// Policy, seed and episode index.
    pub meta: TraceMeta,
    /// Terminal positions of the episode.
    pub terminals: Vec<[f64; 2]>,
    /// UAV positions right after the reset.
    pub initial_positions: Vec<[f64; 2]>,
    /// UAV velocities right after the reset (zero after a normal reset).
    pub initial_velocities: Vec<[f64; 2]>,
    /// The steps, `steps[t - 1]` being step t; a complete trace has `episode_length` of them.
    pub steps: Vec<TraceStep>,
    /// Whether the file it was read from is as written.
    pub file_digest: FileDigest,
}

impl PartialEq for Trace {
    fn eq(&self, o: &Self) -> bool {
        self.config == o.config
            && self.meta == o.meta
            && self.terminals == o.terminals
            && self.initial_positions == o.initial_positions
            && self.initial_velocities == o.initial_velocities
            && self.steps == o.steps
    }
}

/// What a successful [`Trace::replay`] checked.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayReport {
    /// Steps re-simulated.
    pub steps: usize,
    /// Recorded values found bit-identical to the re-derivation and re-simulation: 2 per
    /// terminal and 4 per UAV at the start, then per step the observation digest, 11 per UAV
    /// and 4 swarm values.
    pub values: usize,
    /// The re-simulated episode's metrics.
    pub metrics: EpisodeMetrics,
}

impl std::fmt::Display for ReplayReport {
    /// One line, e.g. `100 steps, 6400 values bit-identical (reward 312.5, coverage 0.108)`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} steps, {} values bit-identical (reward {}, coverage {}, connectivity {})",
            self.steps,
            self.values,
            self.metrics.reward,
            self.metrics.coverage,
            self.metrics.connectivity
        )
    }
}

/// Records one episode of a scenario, step by step.
///
/// Create it right after the scenario's reset (it captures the configuration, the terminals
/// and the initial UAV state), feed it every [`StepView`] of the episode, then
/// [`finish`](Recorder::finish) it. Views of episodes other than `meta.episode` are ignored, so
/// one recorder can watch a whole multi-episode [`evaluate`] run.
#[derive(Debug, Clone)]
pub struct Recorder {
    trace: Trace,
}

impl Recorder {
    /// Captures `scenario`'s configuration and current (initial) state.
    pub fn new(scenario: &Scenario, meta: TraceMeta) -> Recorder {
        Recorder {
            trace: Trace {
                config: scenario.config().clone(),
                meta,
                terminals: scenario.terminals().to_vec(),
                initial_positions: scenario.positions().to_vec(),
                initial_velocities: scenario.velocities().to_vec(),
                steps: Vec::with_capacity(scenario.config().episode_length),
                file_digest: FileDigest::Recorded,
            },
        }
    }

    /// Records one step (ignored if `view.episode` is not the recorder's episode).
    pub fn record(&mut self, view: &StepView<'_>) {
        if view.episode != self.trace.meta.episode {
            return;
        }
        let sc = view.scenario;
        self.trace.steps.push(TraceStep {
            actions: view.actions.to_vec(),
            positions: sc.positions().to_vec(),
            velocities: sc.velocities().to_vec(),
            rewards: view.rewards.to_vec(),
            energy: sc.energy().to_vec(),
            coverage: view.info.coverage,
            covered: view.info.covered,
            connected: view.info.connected,
            interventions: view.info.interventions,
            observations: observation_digest(view.observations),
            undone: sc.undone().to_vec(),
            terms: sc.reward_terms().to_vec(),
            components: sc.graph().components().to_vec(),
        });
    }

    /// Steps recorded so far.
    pub fn steps(&self) -> usize {
        self.trace.steps.len()
    }

    /// The recorded trace.
    pub fn finish(self) -> Trace {
        self.trace
    }
}

/// Runs [`evaluate`] for episodes `0..=episode` of `seed` with `policy` and returns the trace of
/// the last one, with `policy_name` in its metadata.
pub fn record_episode(
    cfg: &EnvConfig,
    seed: u64,
    episode: usize,
    policy: &mut dyn Policy,
    policy_name: &str,
) -> Result<Trace> {
    let recorder: RefCell<Option<Recorder>> = RefCell::new(None);
    let meta = TraceMeta {
        policy: policy_name.to_string(),
        seed,
        scenario: 0,
        episode,
    };
    evaluate(
        cfg,
        seed,
        episode + 1,
        policy,
        |ep, sc| {
            if ep == episode {
                *recorder.borrow_mut() = Some(Recorder::new(sc, meta.clone()));
            }
        },
        |view| {
            if let Some(r) = recorder.borrow_mut().as_mut() {
                r.record(&view);
            }
        },
    )?;
    let trace = recorder.into_inner().map(Recorder::finish);
    trace.ok_or_else(|| Error::Episode(format!("episode {episode} was not run")))
}

fn trace_err(msg: impl Into<String>) -> Error {
    Error::Trace(msg.into())
}

/// `None` if `p` lies on the `map` square, else `(x, y) is off the map [0, map]`.
fn off_map(map: f64, p: [f64; 2]) -> Option<String> {
    let on = p.iter().all(|&c| (0.0..=map).contains(&c));
    (!on).then(|| format!("({}, {}) is off the map [0, {map}]", p[0], p[1]))
}

/// The first of `points` off the map, with its index.
fn first_off_map(map: f64, points: &[[f64; 2]]) -> Option<(usize, String)> {
    points
        .iter()
        .enumerate()
        .find_map(|(k, &p)| off_map(map, p).map(|m| (k, m)))
}

impl Trace {
    /// Checks that the trace is complete and consistent: a valid config, `episode_length` steps,
    /// one entry per UAV and terminal everywhere, positions on the map, finite values, actions
    /// in range. Every problem is an [`Error::Trace`].
    pub fn validate(&self) -> Result<()> {
        self.check(true)
    }

    /// As [`Trace::validate`]; a trace with fewer steps than the episode passes if `complete` is
    /// false (for rendering).
    pub(crate) fn check(&self, complete: bool) -> Result<()> {
        let c = &self.config;
        c.validate()
            .map_err(|e| trace_err(format!("config: {e}")))?;
        if self.meta.episode > MAX_EPISODE {
            return Err(trace_err(format!(
                "meta.episode {} is beyond {MAX_EPISODE}",
                self.meta.episode
            )));
        }
        let (n, m, map) = (c.n_uavs, c.n_terminals, c.map_size);
        if self.terminals.len() != m {
            return Err(trace_err(format!(
                "{} terminals, config says {m}",
                self.terminals.len()
            )));
        }
        if self.initial_positions.len() != n || self.initial_velocities.len() != n {
            return Err(trace_err(format!(
                "initial state has {} positions and {} velocities for {n} UAVs",
                self.initial_positions.len(),
                self.initial_velocities.len()
            )));
        }
        if let Some((k, off)) = first_off_map(map, &self.terminals) {
            return Err(trace_err(format!("terminal {k} at {off}")));
        }
        if let Some((i, off)) = first_off_map(map, &self.initial_positions) {
            return Err(trace_err(format!("step 0: uav {i} at {off}")));
        }
        let finite = |v: &[f64; 2]| v.iter().all(|x| x.is_finite());
        if let Some(i) = self.initial_velocities.iter().position(|v| !finite(v)) {
            return Err(trace_err(format!("step 0: uav {i} velocity is not finite")));
        }
        let len = c.episode_length;
        if self.steps.len() > len || (complete && self.steps.len() < len) {
            return Err(trace_err(format!(
                "{} steps recorded, the episode has {len}",
                self.steps.len()
            )));
        }
        for (k, s) in self.steps.iter().enumerate() {
            s.check(c)
                .map_err(|e| trace_err(format!("step {}: {e}", k + 1)))?;
        }
        Ok(())
    }

    /// UAV positions at `step` (0: the initial state), if the trace has that step.
    pub fn positions_at(&self, step: usize) -> Option<&[[f64; 2]]> {
        match step {
            0 => Some(&self.initial_positions),
            t => self.steps.get(t - 1).map(|s| s.positions.as_slice()),
        }
    }

    /// The trace as CSV text (see the module docs); the trace must [`validate`](Trace::validate).
    pub fn to_csv(&self) -> Result<String> {
        self.validate()?;
        let n = self.config.n_uavs;
        let mut s =
            String::with_capacity(64 * (self.terminals.len() + (n + 1) * (self.steps.len() + 1)));
        s.push_str(MAGIC);
        s.push('\n');
        s.push_str(
            "# One episode of the sbppo multi-UAV coverage scenario; see the docs of sbppo::trace.\n\
             # Read it with pandas.read_csv(path, comment=\"#\") and filter on the kind column.\n\
             # step 0 is the initial state; uav rows of step t hold the action taken at step t\n\
             # and the state, reward and energy after it; step rows hold the swarm's values.\n",
        );
        for lines in [
            flat::lines(META, &self.meta),
            flat::lines(ENV, &self.config),
        ] {
            for (k, v) in lines.map_err(|e| trace_err(e.0))? {
                let _ = writeln!(s, "# {k}={v}");
            }
        }
        s.push_str(COLUMNS);
        s.push('\n');
        for (k, p) in self.terminals.iter().enumerate() {
            let _ = writeln!(s, "terminal,0,{k},,{},{},,,,,,,,,,,,,,", p[0], p[1]);
        }
        for (i, (p, v)) in self
            .initial_positions
            .iter()
            .zip(&self.initial_velocities)
            .enumerate()
        {
            let _ = writeln!(
                s,
                "uav,0,{i},,{},{},{},{},,,,,,,,,,,,",
                p[0], p[1], v[0], v[1]
            );
        }
        for (k, st) in self.steps.iter().enumerate() {
            let t = k + 1;
            let _ = writeln!(
                s,
                "step,{t},,,,,,,,,{},{},{},{},{:016x},,,,,",
                st.coverage,
                st.covered,
                u8::from(st.connected),
                st.interventions,
                st.observations
            );
            for i in 0..n {
                let (p, v, r) = (st.positions[i], st.velocities[i], st.terms[i]);
                let _ = writeln!(
                    s,
                    "uav,{t},{i},{},{},{},{},{},{},{},,,,,,{},{},{},{},{}",
                    st.actions[i],
                    p[0],
                    p[1],
                    v[0],
                    v[1],
                    st.rewards[i],
                    st.energy[i],
                    u8::from(st.undone[i]),
                    r.individual,
                    r.group,
                    r.link,
                    st.components[i]
                );
            }
        }
        let _ = writeln!(s, "{DIGEST}{:016x}", crate::checkpoint::fnv1a(s.as_bytes()));
        Ok(s)
    }

    /// Writes the trace as CSV to `path`, atomically.
    pub fn write_csv(&self, path: &Path) -> Result<()> {
        let text = self.to_csv()?;
        fsutil::write_atomic(path, text.as_bytes())
    }

    /// Reads a trace written by [`Trace::write_csv`] (at most [`MAX_TRACE_BYTES`]). A missing or
    /// unreadable file is an [`Error::Io`]; every problem of the content is an [`Error::Trace`]
    /// naming the file, the line where it applies, and what is wrong.
    pub fn read_csv(path: &Path) -> Result<Trace> {
        let bytes = fsutil::read_bounded(path, MAX_TRACE_BYTES)?;
        read::parse(&bytes).map_err(|m| trace_err(format!("{}: {m}", path.display())))
    }

    /// Parses trace CSV text (the content of a file written by [`Trace::write_csv`]).
    pub fn from_csv(bytes: &[u8]) -> Result<Trace> {
        read::parse(bytes).map_err(trace_err)
    }

    /// Re-derives the episode's start from the recorded seed, scenario stream, episode and
    /// config, re-simulates every recorded action, and compares every recorded value bit for
    /// bit: terminals and the initial UAV state, then per step the observations the actions
    /// were chosen from (their digest), the state, rewards and swarm values; last, that the
    /// file is as it was written (its digest line), which catches edits of header values that
    /// do not change the episode. So a trace that replays follows from (seed, config, actions)
    /// alone. The first difference is an [`Error::ReplayMismatch`] naming the step (0: the
    /// start) and the value; an invalid trace is an [`Error::Trace`].
    pub fn replay(&self) -> Result<ReplayReport> {
        self.validate()?;
        let cfg = &self.config;
        let m = &self.meta;
        let mut sc = Scenario::new(
            cfg.clone(),
            rng::stream(m.seed, Stream::Scenario(m.scenario)),
        )?;
        for _ in 0..=m.episode {
            sc.reset()?;
        }
        let start = |what: String| Error::ReplayMismatch { step: 0, what };
        let from = format!(
            "re-derived from seed {}, scenario {}, episode {}",
            m.seed, m.scenario, m.episode
        );
        let mut values = 0;
        for (name, recorded, derived) in [
            ("terminal", &self.terminals, sc.terminals()),
            ("uav position", &self.initial_positions, sc.positions()),
            ("uav velocity", &self.initial_velocities, sc.velocities()),
        ] {
            for (k, (a, b)) in recorded.iter().zip(derived).enumerate() {
                for axis in 0..2 {
                    if a[axis].to_bits() != b[axis].to_bits() {
                        return Err(start(format!(
                            "{name} {k} {} is {} in the trace, {} {from}",
                            ["x", "y"][axis],
                            a[axis],
                            b[axis]
                        )));
                    }
                }
                values += 2;
            }
        }
        let mut rewards = vec![0.0; cfg.n_uavs];
        let mut obs = vec![0.0f32; cfg.n_uavs * cfg.obs_dim()];
        for (k, st) in self.steps.iter().enumerate() {
            sc.write_observations(&mut obs);
            let digest = observation_digest(&obs);
            if digest != st.observations {
                return Err(Error::ReplayMismatch {
                    step: k + 1,
                    what: format!(
                        "the observations' digest is {:016x} in the trace, {digest:016x} re-simulated",
                        st.observations
                    ),
                });
            }
            let info = sc.step(&st.actions, &mut rewards)?;
            values += 1 + st
                .compare(&sc, &rewards, &info)
                .map_err(|what| Error::ReplayMismatch { step: k + 1, what })?;
        }
        let edited = match self.file_digest {
            FileDigest::Recorded | FileDigest::Matches => None,
            FileDigest::Missing => {
                Some("the file has no digest line, so its header cannot be checked")
            }
            FileDigest::Differs => Some(
                "the episode replays, but the file differs from its digest line: it was edited after it was written",
            ),
        };
        if let Some(what) = edited {
            return Err(start(what.into()));
        }
        Ok(ReplayReport {
            steps: self.steps.len(),
            values,
            metrics: sc.episode_metrics(),
        })
    }
}

/// The swarm values of a step: coverage in [0, 1], at most every terminal covered, at most
/// every move undone.
fn check_swarm(
    c: &EnvConfig,
    coverage: f64,
    covered: usize,
    interventions: usize,
) -> std::result::Result<(), String> {
    if !(0.0..=1.0).contains(&coverage) {
        return Err(format!("coverage {coverage} is not in [0, 1]"));
    }
    if covered > c.n_terminals {
        return Err(format!("{covered} covered terminals of {}", c.n_terminals));
    }
    if interventions > c.n_uavs {
        return Err(format!(
            "{interventions} interventions for {} UAVs",
            c.n_uavs
        ));
    }
    Ok(())
}

impl TraceStep {
    /// Checks one entry per UAV, actions in range, positions on the map, finite values and
    /// swarm values in range; the error says what is wrong (the caller names the step).
    fn check(&self, c: &EnvConfig) -> std::result::Result<(), String> {
        let n = c.n_uavs;
        let lens = [
            self.actions.len(),
            self.positions.len(),
            self.velocities.len(),
            self.rewards.len(),
            self.energy.len(),
            self.undone.len(),
            self.terms.len(),
            self.components.len(),
        ];
        if lens.iter().any(|&l| l != n) {
            return Err(format!(
                "{} actions, {} positions, {} velocities, {} rewards, {} energies, {} undone \
                 flags, {} reward terms, {} components for {n} UAVs",
                lens[0], lens[1], lens[2], lens[3], lens[4], lens[5], lens[6], lens[7]
            ));
        }
        for i in 0..n {
            if self.actions[i] >= N_ACTIONS {
                return Err(format!(
                    "action {} of uav {i} is not in 0..{N_ACTIONS}",
                    self.actions[i]
                ));
            }
            if let Some(off) = off_map(c.map_size, self.positions[i]) {
                return Err(format!("uav {i} at {off}"));
            }
            let [vx, vy] = self.velocities[i];
            let r = self.terms[i];
            let values = [
                vx,
                vy,
                self.rewards[i],
                self.energy[i],
                r.individual,
                r.group,
                r.link,
            ];
            if let Some(j) = values.iter().position(|x| !x.is_finite()) {
                let what = [
                    "vx",
                    "vy",
                    "reward",
                    "energy",
                    "individual",
                    "group",
                    "link",
                ][j];
                return Err(format!("uav {i} {what} is not finite"));
            }
            if self.components[i] as usize >= n {
                return Err(format!(
                    "uav {i} component {} is not in 0..{n}",
                    self.components[i]
                ));
            }
        }
        check_swarm(c, self.coverage, self.covered, self.interventions)
    }

    /// Compares the recorded step with the scenario right after re-simulating it, bit for bit;
    /// returns the number of values compared, or the first difference.
    fn compare(
        &self,
        sc: &Scenario,
        rewards: &[f64],
        info: &StepInfo,
    ) -> std::result::Result<usize, String> {
        let differ = |what: &str, rec: &dyn Display, sim: &dyn Display| {
            Err(format!("{what}: recorded {rec}, simulated {sim}"))
        };
        let (pos, vel, energy) = (sc.positions(), sc.velocities(), sc.energy());
        let (terms, undone, comp) = (sc.reward_terms(), sc.undone(), sc.graph().components());
        for i in 0..pos.len() {
            let (r, s) = (self.terms[i], terms[i]);
            let uav = [
                ("x", self.positions[i][0], pos[i][0]),
                ("y", self.positions[i][1], pos[i][1]),
                ("vx", self.velocities[i][0], vel[i][0]),
                ("vy", self.velocities[i][1], vel[i][1]),
                ("reward", self.rewards[i], rewards[i]),
                ("energy", self.energy[i], energy[i]),
                ("individual", r.individual, s.individual),
                ("group", r.group, s.group),
                ("link", r.link, s.link),
            ];
            if let Some((what, rec, sim)) = uav.iter().find(|v| v.1.to_bits() != v.2.to_bits()) {
                return differ(&format!("uav {i} {what}"), rec, sim);
            }
            if self.undone[i] != undone[i] {
                return differ(&format!("uav {i} undone"), &self.undone[i], &undone[i]);
            }
            if self.components[i] != comp[i] {
                return differ(&format!("uav {i} component"), &self.components[i], &comp[i]);
            }
        }
        // Display is the shortest text that reads back to the same bits, so equal text is
        // equal bits.
        let t = |x: &dyn Display| x.to_string();
        let swarm = [
            ("coverage", t(&self.coverage), t(&info.coverage)),
            ("covered", t(&self.covered), t(&info.covered)),
            ("connected", t(&self.connected), t(&info.connected)),
            (
                "interventions",
                t(&self.interventions),
                t(&info.interventions),
            ),
        ];
        if let Some((what, rec, sim)) = swarm.iter().find(|v| v.1 != v.2) {
            return differ(what, rec, sim);
        }
        Ok(11 * pos.len() + swarm.len())
    }
}
