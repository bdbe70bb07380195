//! Episode traces: one episode of one [`Scenario`] as a CSV file that pandas or a spreadsheet
//! opens, read back bit-exactly and replayed against the simulator.
//!
//! A [`Recorder`] watches an episode (e.g. through the `on_start` / `on_step` hooks of
//! [`crate::policy::evaluate`], or simply with [`record_episode`]) and yields a [`Trace`]:
//! the full [`EnvConfig`], metadata ([`TraceMeta`]), the terminals, the initial UAV state and,
//! per step, every action and every recorded value. [`Trace::write_csv`] writes it,
//! [`Trace::read_csv`] reads it back (every problem is one [`Error::Trace`] line naming it), and
//! [`Trace::replay`] re-simulates the episode from the recorded initial state and actions
//! (SPEC 4: the environment is plain scalar IEEE arithmetic) and compares every recorded value
//! bit for bit.
//!
//! # File layout (version 1)
//!
//! ```text
//! # sbppo-trace v1
//! # One episode of the sbppo multi-UAV coverage scenario. ...
//! # meta.policy=random
//! # meta.seed=7
//! # meta.episode=0
//! # env.map_size=200
//! # env.n_uavs=10
//! # env.terminal_layout=uniform
//! # env.connectivity=penalty
//! # env.connectivity.weight=5
//! # env.uav_slots=none
//! # ... (every field of EnvConfig)
//! kind,step,id,action,x,y,vx,vy,reward,energy,coverage,covered,connected,interventions
//! terminal,0,0,,12.25,130.5,,,,,,,,
//! ...
//! uav,0,0,,101.5,88.25,0,0,,,,,,
//! ...
//! step,1,,,,,,,,,0.108,13,1,0
//! uav,1,0,7,101.5,87.75,0,-0.5,2.1,0.625,,,,
//! ...
//! ```
//!
//! * The first line is the magic and version line `# sbppo-trace v1`.
//! * Header lines `# key=value` follow: `meta.policy` (the policy name, with `\`, line breaks
//!   and other control characters escaped as `\\`, `\n`, `\r`, `\u{..}`), `meta.seed` (the
//!   evaluation seed), `meta.episode` (the episode index within that evaluation), then one
//!   `env.<field>` line per field of [`EnvConfig`] in declaration order. The enums are written
//!   by name (`env.terminal_layout=uniform|clustered`, `env.connectivity=penalty|shield|none`,
//!   `env.individual_reward=paper|exclusive`, `env.group_reward=formula|component-average`)
//!   with their parameters as sub-keys (`env.terminal_layout.clusters`, `.sigma`,
//!   `.separation`; `env.connectivity.weight` or `env.connectivity.undo_penalty`), and
//!   `env.uav_slots` is `none` or a number. Other `#` lines are free comments.
//! * Then one CSV table with a header row. Every row has the same 14 columns; a column that
//!   does not apply to a row's kind is empty (pandas reads it as NaN):
//!
//! | column | meaning |
//! |---|---|
//! | `kind` | `terminal`, `uav` or `step` |
//! | `step` | 0 for terminals and the initial UAV state; t = 1..episode_length for the state after the t-th action |
//! | `id` | terminal index (terminal rows) or UAV id (uav rows); empty in step rows |
//! | `action` | uav rows of step t >= 1: the action (0..17, SPEC 1.2) the UAV took at step t |
//! | `x`, `y` | terminal position, or UAV position after step t (initial position at step 0) |
//! | `vx`, `vy` | UAV velocity after step t (at rest at step 0) |
//! | `reward` | uav rows, t >= 1: the UAV's reward of step t |
//! | `energy` | uav rows, t >= 1: energy_i of step t (SPEC 1.3) |
//! | `coverage` | step rows: distinct covered terminals / terminals after step t |
//! | `covered` | step rows: distinct covered terminals |
//! | `connected` | step rows: 1 if the communication graph is connected after step t, else 0 |
//! | `interventions` | step rows: moves undone by the shield at step t (SPEC 1.4) |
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
//! let meta = TraceMeta { policy: "hover".into(), seed: 7, episode: 0 };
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

use crate::env::{Connectivity, EnvConfig, EpisodeMetrics, N_ACTIONS, Scenario, TerminalLayout};
use crate::error::{Error, Result};
use crate::fsutil;
use crate::policy::{Policy, StepView, evaluate};
use crate::rng::{self, Stream};
use std::cell::RefCell;
use std::fmt::Write as _;
use std::path::Path;

/// The first line of every trace file: magic and format version.
pub const MAGIC: &str = "# sbppo-trace v1";

/// The column header row of the table.
pub const COLUMNS: &str =
    "kind,step,id,action,x,y,vx,vy,reward,energy,coverage,covered,connected,interventions";

/// Largest trace file [`Trace::read_csv`] reads (512 MiB).
pub const MAX_TRACE_BYTES: u64 = 512 << 20;

mod read;

/// Where a trace comes from: written into the header, not used by the replay.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct TraceMeta {
    /// The policy's name (e.g. `random`, `heuristic`, a checkpoint path).
    pub policy: String,
    /// The evaluation seed (placements come from its stream `Scenario(0)`).
    pub seed: u64,
    /// The episode's index within the evaluation, from 0.
    pub episode: usize,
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
    /// Each UAV's energy_i (SPEC 1.3).
    pub energy: Vec<f64>,
    /// Distinct covered terminals / terminals.
    pub coverage: f64,
    /// Distinct covered terminals.
    pub covered: usize,
    /// Whether the communication graph is connected after the step.
    pub connected: bool,
    /// Moves undone by the shield at this step.
    pub interventions: usize,
}

/// One recorded episode of one scenario.
#[derive(Debug, Clone, PartialEq)]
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
}

/// What a successful [`Trace::replay`] checked.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayReport {
    /// Steps re-simulated.
    pub steps: usize,
    /// Recorded values found bit-identical to the re-simulation (6 per UAV and 4 per step).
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

/// A short, one-line, quoted rendering of untrusted text for error messages.
fn show(s: &str) -> String {
    const MAX: usize = 40;
    let mut t: String = s.chars().take(MAX).collect();
    if s.chars().nth(MAX).is_some() {
        t.push_str("...");
    }
    format!("{t:?}")
}

fn escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            '\r' => out.push_str("\\r"),
            c if c.is_control() => {
                let _ = write!(out, "\\u{{{:x}}}", c as u32);
            }
            c => out.push(c),
        }
    }
    out
}

fn config_entries(c: &EnvConfig) -> Vec<(&'static str, String)> {
    // Destructured so that a new field of EnvConfig is a compile error here until it is traced.
    let EnvConfig {
        map_size,
        n_uavs,
        n_terminals,
        terminal_layout,
        coverage_radius,
        sensing_radius,
        comm_range,
        episode_length,
        scenarios,
        dt,
        accel_low,
        accel_high,
        v_max,
        drag,
        connectivity,
        individual_reward,
        group_reward,
        sensed_terminals,
        uav_slots,
        min_separation,
        placement_redraws,
    } = c;
    let mut e: Vec<(&'static str, String)> = vec![
        ("env.map_size", map_size.to_string()),
        ("env.n_uavs", n_uavs.to_string()),
        ("env.n_terminals", n_terminals.to_string()),
    ];
    match terminal_layout {
        TerminalLayout::Uniform => e.push(("env.terminal_layout", "uniform".into())),
        TerminalLayout::Clustered {
            clusters,
            sigma,
            separation,
        } => {
            e.push(("env.terminal_layout", "clustered".into()));
            e.push(("env.terminal_layout.clusters", clusters.to_string()));
            e.push(("env.terminal_layout.sigma", sigma.to_string()));
            e.push(("env.terminal_layout.separation", separation.to_string()));
        }
    }
    e.extend([
        ("env.coverage_radius", coverage_radius.to_string()),
        ("env.sensing_radius", sensing_radius.to_string()),
        ("env.comm_range", comm_range.to_string()),
        ("env.episode_length", episode_length.to_string()),
        ("env.scenarios", scenarios.to_string()),
        ("env.dt", dt.to_string()),
        ("env.accel_low", accel_low.to_string()),
        ("env.accel_high", accel_high.to_string()),
        ("env.v_max", v_max.to_string()),
        ("env.drag", drag.to_string()),
    ]);
    match connectivity {
        Connectivity::Penalty { weight } => {
            e.push(("env.connectivity", "penalty".into()));
            e.push(("env.connectivity.weight", weight.to_string()));
        }
        Connectivity::Shield { undo_penalty } => {
            e.push(("env.connectivity", "shield".into()));
            e.push(("env.connectivity.undo_penalty", undo_penalty.to_string()));
        }
        Connectivity::None => e.push(("env.connectivity", "none".into())),
    }
    e.extend([
        ("env.individual_reward", individual_reward.to_string()),
        ("env.group_reward", group_reward.to_string()),
        ("env.sensed_terminals", sensed_terminals.to_string()),
        (
            "env.uav_slots",
            uav_slots.map_or_else(|| "none".to_string(), |k| k.to_string()),
        ),
        ("env.min_separation", min_separation.to_string()),
        ("env.placement_redraws", placement_redraws.to_string()),
    ]);
    e
}

fn on_map(map: f64, p: [f64; 2]) -> bool {
    p.iter().all(|&c| (0.0..=map).contains(&c))
}

fn fmt_point(p: [f64; 2]) -> String {
    format!("({}, {})", p[0], p[1])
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
        if let Some(k) = self.terminals.iter().position(|&p| !on_map(map, p)) {
            return Err(trace_err(format!(
                "terminal {k} at {} is off the map [0, {map}]",
                fmt_point(self.terminals[k])
            )));
        }
        if let Some(i) = self.initial_positions.iter().position(|&p| !on_map(map, p)) {
            return Err(trace_err(format!(
                "step 0: uav {i} at {} is off the map [0, {map}]",
                fmt_point(self.initial_positions[i])
            )));
        }
        if let Some(i) = self
            .initial_velocities
            .iter()
            .position(|v| !v.iter().all(|x| x.is_finite()))
        {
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
            let t = k + 1;
            let lens = [
                s.actions.len(),
                s.positions.len(),
                s.velocities.len(),
                s.rewards.len(),
                s.energy.len(),
            ];
            if lens.iter().any(|&l| l != n) {
                return Err(trace_err(format!(
                    "step {t}: {} actions, {} positions, {} velocities, {} rewards, {} energies \
                     for {n} UAVs",
                    lens[0], lens[1], lens[2], lens[3], lens[4]
                )));
            }
            for i in 0..n {
                if s.actions[i] >= N_ACTIONS {
                    return Err(trace_err(format!(
                        "step {t}: action {} of uav {i} is not in 0..{N_ACTIONS}",
                        s.actions[i]
                    )));
                }
                if !on_map(map, s.positions[i]) {
                    return Err(trace_err(format!(
                        "step {t}: uav {i} at {} is off the map [0, {map}]",
                        fmt_point(s.positions[i])
                    )));
                }
                let v = [
                    s.velocities[i][0],
                    s.velocities[i][1],
                    s.rewards[i],
                    s.energy[i],
                ];
                if let Some(j) = v.iter().position(|x| !x.is_finite()) {
                    let what = ["vx", "vy", "reward", "energy"][j];
                    return Err(trace_err(format!("step {t}: uav {i} {what} is not finite")));
                }
            }
            if !(0.0..=1.0).contains(&s.coverage) {
                return Err(trace_err(format!(
                    "step {t}: coverage {} is not in [0, 1]",
                    s.coverage
                )));
            }
            if s.covered > m {
                return Err(trace_err(format!(
                    "step {t}: {} covered terminals of {m}",
                    s.covered
                )));
            }
            if s.interventions > n {
                return Err(trace_err(format!(
                    "step {t}: {} interventions for {n} UAVs",
                    s.interventions
                )));
            }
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
        let meta = &self.meta;
        let _ = writeln!(s, "# meta.policy={}", escape(&meta.policy));
        let _ = writeln!(s, "# meta.seed={}", meta.seed);
        let _ = writeln!(s, "# meta.episode={}", meta.episode);
        for (k, v) in config_entries(&self.config) {
            let _ = writeln!(s, "# {k}={v}");
        }
        s.push_str(COLUMNS);
        s.push('\n');
        for (k, p) in self.terminals.iter().enumerate() {
            let _ = writeln!(s, "terminal,0,{k},,{},{},,,,,,,,", p[0], p[1]);
        }
        for (i, (p, v)) in self
            .initial_positions
            .iter()
            .zip(&self.initial_velocities)
            .enumerate()
        {
            let _ = writeln!(s, "uav,0,{i},,{},{},{},{},,,,,,", p[0], p[1], v[0], v[1]);
        }
        for (k, st) in self.steps.iter().enumerate() {
            let t = k + 1;
            let _ = writeln!(
                s,
                "step,{t},,,,,,,,,{},{},{},{}",
                st.coverage,
                st.covered,
                u8::from(st.connected),
                st.interventions
            );
            for i in 0..n {
                let (p, v) = (st.positions[i], st.velocities[i]);
                let _ = writeln!(
                    s,
                    "uav,{t},{i},{},{},{},{},{},{},{},,,,",
                    st.actions[i], p[0], p[1], v[0], v[1], st.rewards[i], st.energy[i]
                );
            }
        }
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

    /// Re-simulates the episode from the recorded initial state and actions and compares every
    /// recorded value bit for bit. The first difference is an [`Error::ReplayMismatch`] naming
    /// the step and the value; an invalid trace is an [`Error::Trace`].
    pub fn replay(&self) -> Result<ReplayReport> {
        self.validate()?;
        let cfg = &self.config;
        let n = cfg.n_uavs;
        let mut sc = Scenario::new(
            cfg.clone(),
            rng::stream(self.meta.seed, Stream::Scenario(0)),
        )?;
        sc.reset_to(
            &self.terminals,
            &self.initial_positions,
            &self.initial_velocities,
        )?;
        let mut rewards = vec![0.0; n];
        let mut values = 0;
        for (k, st) in self.steps.iter().enumerate() {
            let t = k + 1;
            let info = sc.step(&st.actions, &mut rewards)?;
            let (pos, vel, energy) = (sc.positions(), sc.velocities(), sc.energy());
            for i in 0..n {
                let pairs = [
                    ("x", st.positions[i][0], pos[i][0]),
                    ("y", st.positions[i][1], pos[i][1]),
                    ("vx", st.velocities[i][0], vel[i][0]),
                    ("vy", st.velocities[i][1], vel[i][1]),
                    ("reward", st.rewards[i], rewards[i]),
                    ("energy", st.energy[i], energy[i]),
                ];
                for (what, rec, sim) in pairs {
                    if rec.to_bits() != sim.to_bits() {
                        return Err(Error::ReplayMismatch {
                            step: t,
                            what: format!("uav {i} {what}: recorded {rec}, simulated {sim}"),
                        });
                    }
                }
                values += pairs.len();
            }
            let mismatch = |what: &str, rec: String, sim: String| Error::ReplayMismatch {
                step: t,
                what: format!("{what}: recorded {rec}, simulated {sim}"),
            };
            if st.coverage.to_bits() != info.coverage.to_bits() {
                return Err(mismatch(
                    "coverage",
                    st.coverage.to_string(),
                    info.coverage.to_string(),
                ));
            }
            if st.covered != info.covered {
                return Err(mismatch(
                    "covered",
                    st.covered.to_string(),
                    info.covered.to_string(),
                ));
            }
            if st.connected != info.connected {
                return Err(mismatch(
                    "connected",
                    st.connected.to_string(),
                    info.connected.to_string(),
                ));
            }
            if st.interventions != info.interventions {
                return Err(mismatch(
                    "interventions",
                    st.interventions.to_string(),
                    info.interventions.to_string(),
                ));
            }
            values += 4;
        }
        Ok(ReplayReport {
            steps: self.steps.len(),
            values,
            metrics: sc.episode_metrics(),
        })
    }
}
