//! The scenario from Python: [`Env`], one map (the core of the PettingZoo environment, seeded
//! like `sbppo rollout`), and [`VecEnv`], the library's parallel scenarios with their step
//! buffers shown to Python as numpy arrays without copies.
//!
//! Both write observations, adjacency and rewards into buffers sized at construction and never
//! reallocated; `obs`, `adj` and `rewards` are numpy views of them, whose base object is the
//! env, so that a view keeps its env alive and every step's values appear in place.

use crate::actions;
use crate::config;
use crate::{OrPyErr, py_err, seed_value, usage};
use numpy::ndarray::{ArrayViewMut, Dimension, ShapeBuilder};
use numpy::{Element, PyArray, PyArray1, PyArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyString};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sbppo::env::{
    EpisodeMetrics, MaskScratch, N_ACTIONS, Scenario, StepInfo, VecStep, nearest_allowed,
};
use sbppo::policy::{Heuristic, Masked, Policy, StepView};
use sbppo::render::scene_svg;
use sbppo::rng::{self, Stream};
use sbppo::trace::{Recorder, TraceMeta};
use std::path::PathBuf;

/// A numpy view of `data` with shape `shape`, whose base object is `owner`.
///
/// # Safety
/// `data` must belong to `owner` and never be reallocated while `owner` lives: the view reads
/// and writes it for as long as it exists, and it keeps `owner` alive.
unsafe fn view<'py, T: Element, D: Dimension>(
    owner: &Bound<'py, PyAny>,
    data: &mut [T],
    shape: impl ShapeBuilder<Dim = D>,
) -> PyResult<Bound<'py, PyArray<T, D>>> {
    let v = ArrayViewMut::from_shape(shape, data)
        .map_err(|e| usage(format!("buffer does not match its shape: {e}")))?;
    // SAFETY: the caller guarantees that `data` outlives the view and stays in place.
    Ok(unsafe { PyArray::borrow_from_array(&v, owner.clone()) })
}

/// `points` as an `(len, 2)` float64 array.
fn points<'py>(
    py: Python<'py>,
    points: &[[f64; 2]],
) -> PyResult<Bound<'py, PyArray<f64, numpy::Ix2>>> {
    let flat: Vec<f64> = points.iter().flatten().copied().collect();
    PyArray1::from_vec(py, flat).reshape([points.len(), 2])
}

/// The error of a call that needs a reset first: a call out of order, a `RuntimeError`.
fn not_reset() -> PyErr {
    py_err(sbppo::Error::Episode(
        "the environment has not been reset yet".into(),
    ))
}

/// The mask's 0/1 bytes as the int8 that PettingZoo and TorchRL read.
fn as_i8(mask: &mut [u8]) -> &mut [i8] {
    // SAFETY: u8 and i8 have the same size and alignment, and every bit pattern is valid for
    // both.
    unsafe { std::slice::from_raw_parts_mut(mask.as_mut_ptr().cast(), mask.len()) }
}

/// A placement stream's position, `(key, stream, word position)`, for a pickle.
type RngState<'py> = (Bound<'py, PyBytes>, u64, u128);

fn rng_state<'py>(py: Python<'py>, r: &ChaCha8Rng) -> RngState<'py> {
    (
        PyBytes::new(py, &r.get_seed()),
        r.get_stream(),
        r.get_word_pos(),
    )
}

fn rng_from(state: &RngState<'_>) -> PyResult<ChaCha8Rng> {
    let key: [u8; 32] = state
        .0
        .as_bytes()
        .try_into()
        .map_err(|_| usage("a pickled placement stream needs a 32-byte key"))?;
    let mut r = ChaCha8Rng::from_seed(key);
    r.set_stream(state.1);
    r.set_word_pos(state.2);
    Ok(r)
}

/// The actions of a pickled episode, `steps` rows of `agents`, checked before anything steps.
fn pickled_actions(bytes: &[u8], agents: usize, max_steps: usize) -> PyResult<Vec<usize>> {
    let steps = bytes.len() / agents.max(1);
    if !bytes.len().is_multiple_of(agents.max(1))
        || steps > max_steps
        || bytes.iter().any(|&a| usize::from(a) >= N_ACTIONS)
    {
        return Err(usage(format!(
            "a pickled episode must hold at most {max_steps} steps of {agents} actions in \
             0..{N_ACTIONS}, got {} bytes",
            bytes.len()
        )));
    }
    Ok(bytes.iter().map(|&a| usize::from(a)).collect())
}

/// Rebuilds a pickled [`Env`] (see `Env.__reduce__`): a new env of `config`, then, if it had
/// been reset, the episode replayed from its placement stream and actions.
#[pyfunction]
pub fn _restore_env(
    py: Python<'_>,
    config: &Bound<'_, PyDict>,
    history: bool,
    state: Option<(u64, usize, RngState<'_>, Bound<'_, PyBytes>)>,
) -> PyResult<Env> {
    let mut env = Env::new(py, Some(config), history)?;
    if let Some((seed, episode, rng, actions)) = state {
        let n = env.names.len();
        let actions = pickled_actions(actions.as_bytes(), n, env.sc.config().episode_length)?;
        env.sc.set_rng(rng_from(&rng)?);
        env.seeding = Seeding {
            seed,
            episode,
            started: true,
        };
        env.begin()?;
        for step in actions.chunks_exact(n) {
            env.actions.copy_from_slice(step);
            env.advance()?;
        }
    }
    Ok(env)
}

/// The episode metrics (docs/scenario.md §1.4) as a dict.
pub fn metrics_dict<'py>(py: Python<'py>, m: &EpisodeMetrics) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("reward", m.reward)?;
    d.set_item("coverage", m.coverage)?;
    d.set_item("energy", m.energy)?;
    d.set_item("connectivity", m.connectivity)?;
    d.set_item("interventions", m.interventions)?;
    Ok(d)
}

/// The state of the swarm right after a reset, as a step would report it.
fn start_info(sc: &Scenario) -> StepInfo {
    let covered = sc.coverage().covered();
    StepInfo {
        covered,
        coverage: covered as f64 / sc.terminals().len() as f64,
        connected: sc.graph().is_connected(),
        interventions: 0,
        undone_pivotal: 0,
        undone_cut_off: 0,
        charged: 0,
        truncated: false,
    }
}

/// Which episode of which seed a scenario is in, as `sbppo rollout --seed S` counts them:
/// episode k is the k-th reset after seeding with S.
#[derive(Debug, Clone, Copy, Default)]
struct Seeding {
    seed: u64,
    episode: usize,
    started: bool,
}

impl Seeding {
    fn reset(&mut self, seed: Option<u64>) {
        match seed {
            Some(s) => (self.seed, self.episode) = (s, 0),
            None if self.started => self.episode += 1,
            None => self.episode = 0,
        }
        self.started = true;
    }
}

/// One map with its UAVs and terminals: `sbppo.parallel_env`'s engine.
///
/// Seeding follows `sbppo rollout`: `reset(seed=S)` places the swarm from stream `Scenario(0)`
/// of seed S, and each further `reset()` continues that stream (episodes 1, 2, ... of the same
/// command); the first reset without a seed uses seed 0.
#[pyclass(module = "sbppo._sbppo")]
pub struct Env {
    sc: Scenario,
    names: Vec<Py<PyString>>,
    obs: Vec<f32>,
    adj: Vec<f32>,
    rewards: Vec<f64>,
    actions: Vec<usize>,
    /// What the last step (or the reset) reported.
    last: StepInfo,
    seeding: Seeding,
    /// Held to the action mask when the scenario has it on (a no-op otherwise).
    heuristic: Masked<Heuristic>,
    /// Whether every episode is recorded from its reset, for `render_svg`.
    history: bool,
    /// The episode recorded from its start, if any.
    recorder: Option<Recorder>,
    /// Where to write the recorded episode when it ends, and the policy name for its header.
    pending: Option<(PathBuf, String)>,
    /// The allowed actions of the current state, 17 per agent, with the action mask on
    /// (empty when it is off).
    mask: Vec<u8>,
    mask_scratch: MaskScratch,
    /// Per agent, whether the mask replaced its action in the last step.
    replaced: Vec<bool>,
    /// The placement stream as the episode's reset found it, and the actions executed since:
    /// what a pickle carries to rebuild the episode.
    episode_rng: ChaCha8Rng,
    taken: Vec<usize>,
}

impl Env {
    fn observe(&mut self) {
        self.sc.write_observations(&mut self.obs);
        self.sc.graph().write_adjacency(&mut self.adj);
        if !self.mask.is_empty() {
            self.sc
                .write_action_mask(&mut self.mask_scratch, &mut self.mask);
        }
    }

    /// Starts an episode from the scenario's placement stream as it stands.
    fn begin(&mut self) -> PyResult<()> {
        self.episode_rng = self.sc.rng().clone();
        self.sc.reset().py()?;
        self.taken.clear();
        self.replaced.fill(false);
        self.last = start_info(&self.sc);
        self.rewards.iter_mut().for_each(|r| *r = 0.0);
        self.observe();
        self.recorder = (self.history || self.pending.is_some())
            .then(|| Recorder::new(&self.sc, self.meta("")));
        Ok(())
    }

    /// Steps with `self.actions`, each held to the action mask when it is on: an action the
    /// mask removes becomes the allowed action nearest to it, as `sbppo eval` holds the
    /// baselines to it.
    fn advance(&mut self) -> PyResult<bool> {
        if !self.mask.is_empty() {
            let cfg = self.sc.config();
            let rows = self.mask.chunks_exact(N_ACTIONS);
            for ((a, m), r) in self.actions.iter_mut().zip(rows).zip(&mut self.replaced) {
                let allowed = nearest_allowed(cfg, *a, m);
                *r = allowed != *a;
                *a = allowed;
            }
        }
        self.last = self.sc.step(&self.actions, &mut self.rewards).py()?;
        self.taken.extend_from_slice(&self.actions);
        // Recorded before the new observations overwrite the ones the actions came from.
        if let Some(r) = &mut self.recorder {
            r.record(&StepView {
                episode: self.seeding.episode,
                scenario: &self.sc,
                observations: &self.obs,
                actions: &self.actions,
                rewards: &self.rewards,
                info: &self.last,
            });
        }
        self.observe();
        if self.last.truncated {
            self.write_pending()?;
        }
        Ok(self.last.truncated)
    }

    fn meta(&self, policy: &str) -> TraceMeta {
        TraceMeta {
            policy: policy.to_string(),
            seed: self.seeding.seed,
            scenario: 0,
            episode: self.seeding.episode,
        }
    }

    /// Writes the recorded episode to the pending path, once it is complete.
    fn write_pending(&mut self) -> PyResult<()> {
        let complete = self.recorder.as_ref().map(Recorder::steps) == Some(self.sc.steps());
        if !complete {
            return Ok(());
        }
        let Some((path, policy)) = self.pending.take() else {
            return Ok(());
        };
        let recorder = if self.history {
            self.recorder.clone()
        } else {
            self.recorder.take()
        };
        if let Some(r) = recorder {
            let mut trace = r.finish();
            trace.meta = self.meta(&policy);
            trace.write_csv(&path).py()?;
        }
        Ok(())
    }

    /// The scenario and its current observations, once reset.
    pub(crate) fn state(&self) -> PyResult<(&Scenario, &[f32])> {
        self.ensure_started()?;
        Ok((&self.sc, &self.obs))
    }

    fn ensure_started(&self) -> PyResult<()> {
        if self.seeding.started {
            Ok(())
        } else {
            Err(not_reset())
        }
    }
}

#[pymethods]
impl Env {
    /// An environment of the configuration given by keywords (see `sbppo.default_config()`);
    /// with `history`, every episode is kept from its reset so that `render_svg` can draw it.
    #[new]
    #[pyo3(signature = (config=None, history=false))]
    fn new(py: Python<'_>, config: Option<&Bound<'_, PyDict>>, history: bool) -> PyResult<Self> {
        let cfg = config::from_dict(config)?;
        let (n, d) = (cfg.n_uavs, cfg.obs_dim());
        let names = (0..n)
            .map(|i| PyString::intern(py, &format!("uav_{i}")).unbind())
            .collect();
        let mask = if cfg.action_mask.is_on() {
            vec![1; n * N_ACTIONS]
        } else {
            Vec::new()
        };
        let start = rng::stream(0, Stream::Scenario(0));
        Ok(Env {
            sc: Scenario::new(cfg, start.clone()).py()?,
            names,
            obs: vec![0.0; n * d],
            adj: vec![0.0; n * n],
            rewards: vec![0.0; n],
            actions: vec![0; n],
            last: StepInfo::default(),
            seeding: Seeding::default(),
            heuristic: Masked::new(Heuristic::default()),
            history,
            recorder: None,
            pending: None,
            mask,
            mask_scratch: MaskScratch::default(),
            replaced: vec![false; n],
            episode_rng: start,
            taken: Vec::new(),
        })
    }

    /// Starts an episode: new terminals and a connected swarm at rest. With `seed`, the
    /// placements restart from that seed first.
    #[pyo3(signature = (seed=None))]
    fn reset(&mut self, seed: Option<&Bound<'_, PyAny>>) -> PyResult<()> {
        let seed = seed.map(seed_value).transpose()?;
        if let Some(s) = seed {
            self.sc.set_rng(rng::stream(s, Stream::Scenario(0)));
        }
        self.seeding.reset(seed);
        self.begin()
    }

    /// One step with one action per agent: a dict `{agent name: action}` or an integer array
    /// of shape `(n_agents,)`, every action in `0..17`; with the action mask on, an action it
    /// removes is replaced by the allowed action nearest to it (`replaced` says whose).
    /// Returns whether the episode reached its time limit. Nothing steps if an action is
    /// invalid.
    fn step(&mut self, actions: &Bound<'_, PyAny>) -> PyResult<bool> {
        self.sc.can_step().py()?;
        match actions.cast::<PyDict>() {
            Ok(d) => actions::from_dict(d, &self.names, &mut self.actions)?,
            Err(_) => {
                let n = self.names.len();
                let names = &self.names;
                let py = actions.py();
                actions::from_array(actions, &[n], &mut self.actions, |i| {
                    names[i].bind(py).to_string()
                })?
            }
        }
        self.advance()
    }

    /// Writes the episode in progress to `path` (a CSV trace, as `sbppo rollout --trace`
    /// writes) when it ends, if it is recorded from its start (it has taken no step yet, or
    /// the env keeps its history); otherwise the next episode. `policy` goes into the header.
    #[pyo3(signature = (path, policy="python"))]
    fn record(&mut self, path: PathBuf, policy: &str) -> PyResult<()> {
        let dir = match path.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        if !dir.is_dir() {
            return Err(usage(format!(
                "cannot record to {}: {} is not a directory",
                path.display(),
                dir.display()
            )));
        }
        self.pending = Some((path, policy.to_string()));
        let at_start = self.seeding.started && self.sc.steps() == 0;
        if self.recorder.is_none() && at_start {
            self.recorder = Some(Recorder::new(&self.sc, self.meta("")));
        }
        Ok(())
    }

    /// The scene as SVG: terminals (filled when covered), coverage discs, links, the paths
    /// since the reset and a caption, like `sbppo render`. Needs `history`.
    fn render_svg(&self) -> PyResult<String> {
        let r = self
            .recorder
            .as_ref()
            .filter(|_| self.history)
            .ok_or_else(|| {
                usage("rendering needs render_mode='svg' when the env is made, and a reset")
            })?;
        let mut trace = r.clone().finish();
        trace.meta = self.meta("python");
        scene_svg(&trace, None).py()
    }

    /// The heuristic baseline's action for every agent in the current state (docs/scenario.md
    /// §5), as an int64 array of shape `(n_agents,)`; with the action mask on, each action the
    /// mask removes is replaced by the nearest allowed one, as `sbppo eval` does.
    fn heuristic_actions<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<i64>>> {
        self.ensure_started()?;
        self.heuristic.act(&self.sc, &self.obs, &mut self.actions);
        Ok(PyArray1::from_iter(
            py,
            self.actions.iter().map(|&a| a as i64),
        ))
    }

    /// Observations, `(n_agents, obs_dim)` float32, rewritten in place by every reset and step.
    #[getter]
    fn obs<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyArray<f32, numpy::Ix2>>> {
        let mut this = slf.borrow_mut();
        let (n, d) = (this.names.len(), this.sc.config().obs_dim());
        // SAFETY: `obs` is sized at construction and only ever written through slices.
        unsafe { view(slf.as_any(), &mut this.obs, (n, d)) }
    }

    /// Adjacency, `(n_agents, n_agents)` float32 (1 within comm range, and on the diagonal),
    /// rewritten in place.
    #[getter]
    fn adj<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyArray<f32, numpy::Ix2>>> {
        let mut this = slf.borrow_mut();
        let n = this.names.len();
        // SAFETY: as for `obs`.
        unsafe { view(slf.as_any(), &mut this.adj, (n, n)) }
    }

    /// Rewards of the last step, `(n_agents,)` float64 (0 after a reset), rewritten in place.
    #[getter]
    fn rewards<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyArray<f64, numpy::Ix1>>> {
        let mut this = slf.borrow_mut();
        let n = this.names.len();
        // SAFETY: as for `obs`.
        unsafe { view(slf.as_any(), &mut this.rewards, n) }
    }

    /// With the action mask on (`action_mask` of the config), the actions it allows in the
    /// current state: `(n_agents, 17)` int8, 1 where allowed, rewritten in place by every
    /// reset and step; `None` with the mask off.
    #[getter]
    fn action_mask<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<Option<Bound<'py, PyArray<i8, numpy::Ix2>>>> {
        let mut this = slf.borrow_mut();
        if this.mask.is_empty() {
            return Ok(None);
        }
        let n = this.names.len();
        // SAFETY: as for `obs`; 0 and 1 read the same as u8 and i8.
        unsafe { view(slf.as_any(), as_i8(&mut this.mask), (n, N_ACTIONS)).map(Some) }
    }

    /// Per agent, whether the action mask replaced its action in the last step (all `False`
    /// after a reset or with the mask off), a copy.
    fn replaced<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<bool>> {
        PyArray1::from_slice(py, &self.replaced)
    }

    /// Pickling (and `copy.deepcopy`): the configuration, the seeding, the placement stream as
    /// the episode's reset found it and the actions since, from which `_restore_env` rebuilds
    /// the same state bit for bit. A pending `record` is not carried over.
    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyAny>> {
        let py = slf.py();
        let this = slf.borrow();
        let state = this.seeding.started.then(|| {
            let actions: Vec<u8> = this.taken.iter().map(|&a| a as u8).collect();
            (
                this.seeding.seed,
                this.seeding.episode,
                rng_state(py, &this.episode_rng),
                pyo3::types::PyBytes::new(py, &actions),
            )
        });
        let restore = py.import("sbppo._sbppo")?.getattr("_restore_env")?;
        let args = (config::to_dict(py, this.sc.config())?, this.history, state);
        (restore, args).into_pyobject(py).map(|t| t.into_any())
    }

    /// The agent names, `uav_0` ... `uav_{n-1}`.
    #[getter]
    fn agents(&self, py: Python<'_>) -> Vec<Py<PyString>> {
        self.names.iter().map(|n| n.clone_ref(py)).collect()
    }

    /// Length of one observation.
    #[getter]
    fn obs_dim(&self) -> usize {
        self.sc.config().obs_dim()
    }

    /// Steps per episode.
    #[getter]
    fn episode_length(&self) -> usize {
        self.sc.config().episode_length
    }

    /// Steps taken in this episode.
    #[getter]
    fn steps(&self) -> usize {
        self.sc.steps()
    }

    /// Whether the last step reached the time limit.
    #[getter]
    fn truncated(&self) -> bool {
        self.last.truncated
    }

    /// The configuration as keywords.
    #[getter]
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        config::to_dict(py, self.sc.config())
    }

    /// What the last step reported (after a reset: the initial state): `coverage`,
    /// `covered`, `connected`, `interventions`.
    fn info<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        d.set_item("coverage", self.last.coverage)?;
        d.set_item("covered", self.last.covered)?;
        d.set_item("connected", self.last.connected)?;
        d.set_item("interventions", self.last.interventions)?;
        Ok(d)
    }

    /// The metrics of the episode so far (docs/scenario.md §1.4).
    fn metrics<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        metrics_dict(py, &self.sc.episode_metrics())
    }

    /// UAV positions, `(n_agents, 2)` float64 (a copy).
    fn positions<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray<f64, numpy::Ix2>>> {
        points(py, self.sc.positions())
    }

    /// UAV velocities, `(n_agents, 2)` float64 (a copy).
    fn velocities<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray<f64, numpy::Ix2>>> {
        points(py, self.sc.velocities())
    }

    /// Terminal positions of the episode, `(n_terminals, 2)` float64 (a copy).
    fn terminals<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray<f64, numpy::Ix2>>> {
        points(py, self.sc.terminals())
    }

    /// energy_i of the last step per agent (docs/scenario.md §1.4; 0.5 after a reset), a copy.
    fn energy<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, self.sc.energy())
    }
}

/// The parallel scenarios of one PPO update (`scenarios` of them), stepped together with the
/// library's `VecEnv`: the same seeding (scenario k from stream `Scenario(k)` of the seed) and
/// the same bits.
#[pyclass(module = "sbppo._sbppo")]
pub struct VecEnv {
    env: sbppo::env::VecEnv,
    buf: VecStep,
    actions: Vec<usize>,
    /// Held to the action mask when the scenario has it on (a no-op otherwise).
    heuristic: Masked<Heuristic>,
    started: bool,
    /// Per agent, whether the action mask replaced its action in the last step.
    replaced: Vec<bool>,
    /// The placement streams as the episodes' reset found them, and the actions executed
    /// since: what a pickle carries.
    episode_rngs: Vec<ChaCha8Rng>,
    taken: Vec<usize>,
}

impl VecEnv {
    fn dims(&self) -> (usize, usize, usize) {
        let c = self.env.config();
        (c.scenarios, c.n_uavs, c.obs_dim())
    }

    /// `scenarios` scenarios of `config`, placed from the streams of `seed`.
    fn build(seed: u64, config: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        let env = sbppo::env::VecEnv::new(config::from_dict(config)?, seed).py()?;
        let mut buf = env.buffers();
        let agents = env.config().scenarios * env.config().n_uavs;
        // `adj` is a numpy view of (scenarios, n, n): keep it dense at every swarm size (the
        // core leaves it empty above DENSE_MAX_UAVS and writes it whenever it has room).
        buf.adj.resize(agents * env.config().n_uavs, 0.0);
        let episode_rngs = env.rngs();
        Ok(VecEnv {
            env,
            buf,
            actions: vec![0; agents],
            heuristic: Masked::new(Heuristic::default()),
            started: false,
            replaced: vec![false; agents],
            episode_rngs,
            taken: Vec::new(),
        })
    }

    /// Starts new episodes from the placement streams as they stand.
    fn begin(&mut self) -> PyResult<()> {
        self.episode_rngs = self.env.rngs();
        self.env.reset(None, &mut self.buf).py()?;
        self.taken.clear();
        self.replaced.fill(false);
        self.started = true;
        Ok(())
    }

    /// Steps with `self.actions`, held to the action mask when it is on (as [`Env`] does).
    fn advance(&mut self) -> PyResult<bool> {
        if !self.buf.mask.is_empty() {
            let cfg = self.env.config();
            let rows = self.buf.mask.chunks_exact(N_ACTIONS);
            for ((a, m), r) in self.actions.iter_mut().zip(rows).zip(&mut self.replaced) {
                let allowed = nearest_allowed(cfg, *a, m);
                *r = allowed != *a;
                *a = allowed;
            }
        }
        self.env.step(&self.actions, &mut self.buf).py()?;
        self.taken.extend_from_slice(&self.actions);
        Ok(self.buf.truncated)
    }

    /// One value per scenario as a numpy array.
    fn per_scenario<'py, T: Element>(
        &self,
        py: Python<'py>,
        f: impl Fn(&Scenario, &StepInfo) -> T,
    ) -> Bound<'py, PyArray1<T>> {
        let values = self.env.scenarios().iter().zip(&self.buf.infos);
        PyArray1::from_iter(py, values.map(|(s, i)| f(s, i)))
    }

    /// Per scenario, `(n_agents, 2)` points: an `(scenarios, len, 2)` array.
    fn stacked<'py>(
        &self,
        py: Python<'py>,
        f: impl Fn(&Scenario) -> &[[f64; 2]],
    ) -> PyResult<Bound<'py, PyArray<f64, numpy::Ix3>>> {
        let s = self.env.scenarios();
        let len = s.first().map_or(0, |s| f(s).len());
        let flat: Vec<f64> = s.iter().flat_map(f).flatten().copied().collect();
        PyArray1::from_vec(py, flat).reshape([s.len(), len, 2])
    }
}

#[pymethods]
impl VecEnv {
    /// `scenarios` scenarios of the configuration given by keywords; scenario k draws its
    /// placements from stream `Scenario(k)` of `seed`.
    #[new]
    #[pyo3(signature = (seed=None, config=None))]
    fn new(seed: Option<&Bound<'_, PyAny>>, config: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        let seed = seed.map(seed_value).transpose()?.unwrap_or(0);
        VecEnv::build(seed, config)
    }

    /// Starts new episodes everywhere; with `seed`, the placement streams restart from it.
    #[pyo3(signature = (seed=None))]
    fn reset(&mut self, seed: Option<&Bound<'_, PyAny>>) -> PyResult<()> {
        if let Some(s) = seed.map(seed_value).transpose()? {
            let k = self.env.config().scenarios as u32;
            let streams = (0..k)
                .map(|k| rng::stream(s, Stream::Scenario(k)))
                .collect();
            self.env.set_rngs(streams).py()?;
        }
        self.begin()
    }

    /// One step of every scenario with an integer array of actions of shape
    /// `(scenarios, n_agents)`, every action in `0..17`; with the action mask on, an action it
    /// removes is replaced by the allowed action nearest to it (`replaced` says whose).
    /// Returns whether the episodes reached their time limit. Nothing steps if an action is
    /// invalid or an episode is over.
    fn step(&mut self, actions: &Bound<'_, PyAny>) -> PyResult<bool> {
        for s in self.env.scenarios() {
            s.can_step().py()?;
        }
        let (s, n, _) = self.dims();
        actions::from_array(actions, &[s, n], &mut self.actions, |k| {
            format!("uav {} of scenario {}", k % n, k / n)
        })?;
        self.advance()
    }

    /// With the action mask on, the actions it allows in the current states:
    /// `(scenarios, n_agents, 17)` int8, 1 where allowed, rewritten in place by every reset
    /// and step; `None` with the mask off.
    #[getter]
    fn action_mask<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<Option<Bound<'py, PyArray<i8, numpy::Ix3>>>> {
        let mut this = slf.borrow_mut();
        if this.buf.mask.is_empty() {
            return Ok(None);
        }
        let (s, n, _) = this.dims();
        // SAFETY: as for `obs`; 0 and 1 read the same as u8 and i8.
        unsafe { view(slf.as_any(), as_i8(&mut this.buf.mask), (s, n, N_ACTIONS)).map(Some) }
    }

    /// Per agent, whether the action mask replaced its action in the last step,
    /// `(scenarios, n_agents)` bool (all `False` after a reset or with the mask off), a copy.
    fn replaced<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray<bool, numpy::Ix2>>> {
        let (s, n, _) = self.dims();
        PyArray1::from_slice(py, &self.replaced).reshape([s, n])
    }

    /// Pickling (and `copy.deepcopy`): the configuration, the placement streams as the
    /// episodes' reset found them (or as they stand, before the first reset) and the actions
    /// since, from which `_restore_vec_env` rebuilds the same state bit for bit.
    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyAny>> {
        let py = slf.py();
        let this = slf.borrow();
        let rngs = if this.started {
            this.episode_rngs.clone()
        } else {
            this.env.rngs()
        };
        let rngs: Vec<RngState<'py>> = rngs.iter().map(|r| rng_state(py, r)).collect();
        let actions: Vec<u8> = this.taken.iter().map(|&a| a as u8).collect();
        let restore = py.import("sbppo._sbppo")?.getattr("_restore_vec_env")?;
        let args = (
            config::to_dict(py, this.env.config())?,
            this.started,
            rngs,
            PyBytes::new(py, &actions),
        );
        (restore, args).into_pyobject(py).map(|t| t.into_any())
    }

    /// The heuristic baseline's actions in the current states (docs/scenario.md §5), an int64
    /// array of shape `(scenarios, n_agents)`; held to the action mask when it is on.
    fn heuristic_actions<'py>(
        &mut self,
        py: Python<'py>,
    ) -> PyResult<Bound<'py, PyArray<i64, numpy::Ix2>>> {
        if !self.started {
            return Err(not_reset());
        }
        let (s, n, d) = self.dims();
        for (k, sc) in self.env.scenarios().iter().enumerate() {
            let obs = &self.buf.obs[k * n * d..(k + 1) * n * d];
            self.heuristic
                .act(sc, obs, &mut self.actions[k * n..(k + 1) * n]);
        }
        PyArray1::from_iter(py, self.actions.iter().map(|&a| a as i64)).reshape([s, n])
    }

    /// Observations, `(scenarios, n_agents, obs_dim)` float32, rewritten in place.
    #[getter]
    fn obs<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyArray<f32, numpy::Ix3>>> {
        let mut this = slf.borrow_mut();
        let dims = this.dims();
        // SAFETY: `VecStep` buffers are sized once by `VecEnv::buffers` and only written
        // through slices; `this.buf` is never replaced.
        unsafe { view(slf.as_any(), &mut this.buf.obs, dims) }
    }

    /// Adjacency, `(scenarios, n_agents, n_agents)` float32, rewritten in place.
    #[getter]
    fn adj<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyArray<f32, numpy::Ix3>>> {
        let mut this = slf.borrow_mut();
        let (s, n, _) = this.dims();
        // SAFETY: as for `obs`.
        unsafe { view(slf.as_any(), &mut this.buf.adj, (s, n, n)) }
    }

    /// Rewards of the last step, `(scenarios, n_agents)` float64, rewritten in place.
    #[getter]
    fn rewards<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyArray<f64, numpy::Ix2>>> {
        let mut this = slf.borrow_mut();
        let (s, n, _) = this.dims();
        // SAFETY: as for `obs`.
        unsafe { view(slf.as_any(), &mut this.buf.rewards, (s, n)) }
    }

    /// Whether the last step reached the time limit (all episodes have the same length).
    #[getter]
    fn truncated(&self) -> bool {
        self.buf.truncated
    }

    /// Number of parallel scenarios.
    #[getter]
    fn num_scenarios(&self) -> usize {
        self.dims().0
    }

    /// Agents per scenario.
    #[getter]
    fn n_agents(&self) -> usize {
        self.dims().1
    }

    /// Length of one observation.
    #[getter]
    fn obs_dim(&self) -> usize {
        self.dims().2
    }

    /// Steps per episode.
    #[getter]
    fn episode_length(&self) -> usize {
        self.env.config().episode_length
    }

    /// Steps taken in the current episodes.
    #[getter]
    fn steps(&self) -> usize {
        self.env.scenarios().first().map_or(0, Scenario::steps)
    }

    /// The configuration as keywords.
    #[getter]
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        config::to_dict(py, self.env.config())
    }

    /// What the last step reported, one value per scenario: `coverage`, `covered`,
    /// `connected`, `interventions` (zeros before the first step).
    fn info<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        d.set_item("coverage", self.per_scenario(py, |_, i| i.coverage))?;
        d.set_item("covered", self.per_scenario(py, |_, i| i.covered as i64))?;
        d.set_item("connected", self.per_scenario(py, |_, i| i.connected))?;
        d.set_item(
            "interventions",
            self.per_scenario(py, |_, i| i.interventions as i64),
        )?;
        Ok(d)
    }

    /// The metrics of the episodes so far (docs/scenario.md §1.4), one value per scenario.
    fn metrics<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let m = |s: &Scenario| s.episode_metrics();
        let d = PyDict::new(py);
        d.set_item("reward", self.per_scenario(py, |s, _| m(s).reward))?;
        d.set_item("coverage", self.per_scenario(py, |s, _| m(s).coverage))?;
        d.set_item("energy", self.per_scenario(py, |s, _| m(s).energy))?;
        d.set_item(
            "connectivity",
            self.per_scenario(py, |s, _| m(s).connectivity),
        )?;
        d.set_item(
            "interventions",
            self.per_scenario(py, |s, _| m(s).interventions as i64),
        )?;
        Ok(d)
    }

    /// UAV positions, `(scenarios, n_agents, 2)` float64 (a copy).
    fn positions<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray<f64, numpy::Ix3>>> {
        self.stacked(py, Scenario::positions)
    }

    /// UAV velocities, `(scenarios, n_agents, 2)` float64 (a copy).
    fn velocities<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray<f64, numpy::Ix3>>> {
        self.stacked(py, Scenario::velocities)
    }

    /// Terminal positions, `(scenarios, n_terminals, 2)` float64 (a copy).
    fn terminals<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray<f64, numpy::Ix3>>> {
        self.stacked(py, Scenario::terminals)
    }

    /// energy_i of the last step, `(scenarios, n_agents)` float64 (a copy).
    fn energy<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray<f64, numpy::Ix2>>> {
        let (s, n, _) = self.dims();
        let e = self
            .env
            .scenarios()
            .iter()
            .flat_map(|s| s.energy().iter().copied());
        PyArray1::from_iter(py, e).reshape([s, n])
    }
}

/// Rebuilds a pickled [`VecEnv`] (see `VecEnv.__reduce__`).
#[pyfunction]
pub fn _restore_vec_env(
    config: &Bound<'_, PyDict>,
    started: bool,
    rngs: Vec<RngState<'_>>,
    actions: Bound<'_, PyBytes>,
) -> PyResult<VecEnv> {
    let mut env = VecEnv::build(0, Some(config))?;
    let (s, n, _) = env.dims();
    let actions = pickled_actions(actions.as_bytes(), s * n, env.env.config().episode_length)?;
    if !started && !actions.is_empty() {
        return Err(usage(
            "a pickled VecEnv that was never reset holds no actions",
        ));
    }
    let rngs = rngs.iter().map(rng_from).collect::<PyResult<Vec<_>>>()?;
    env.env.set_rngs(rngs).py()?;
    if started {
        env.begin()?;
        for step in actions.chunks_exact(s * n) {
            env.actions.copy_from_slice(step);
            env.advance()?;
        }
    }
    Ok(env)
}
