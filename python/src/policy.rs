//! A trained policy from Python: the actor of a checkpoint, acting on observations and
//! adjacency given as numpy arrays.

use crate::config::{self, repr};
use crate::envs::Env;
use crate::{OrPyErr, seed_value, usage};
use numpy::{PyArray1, PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::exceptions::PyUserWarning;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};
use sbppo::env::{EnvConfig, N_ACTIONS};
use sbppo::policy::Policy as _;
use sbppo::ppo::{Acting, Checkpoint, Learned};
use sbppo::{checkpoint, runs};
use std::path::PathBuf;

/// The actor of a trained network (`sbppo train` writes its checkpoint), sampling from the
/// `Actions` stream of `seed` like `sbppo rollout --checkpoint FILE --seed S`.
#[pyclass(module = "sbppo._sbppo")]
pub struct Policy {
    learned: Learned,
    arch: String,
    iteration: u64,
    env: EnvConfig,
    /// Contiguous copies of inputs that arrive strided.
    obs: Vec<f32>,
    adj: Vec<f32>,
    actions: Vec<usize>,
    logits: Vec<f32>,
    /// Whether `act_in` has warned of an environment whose safety layer differs.
    warned: bool,
}

/// The arrays of one call of `act`: `obs`, `adj`, the number of steps and the output shape
/// without its last axis.
struct Inputs<'py> {
    obs: numpy::PyReadonlyArrayDyn<'py, f32>,
    adj: numpy::PyReadonlyArrayDyn<'py, f32>,
    steps: usize,
    lead: Vec<usize>,
}

/// What keeps a swarm connected in `cfg`, in words, for warnings.
fn safety_layer(cfg: &EnvConfig) -> String {
    format!(
        "connectivity={:?}, action_mask={:?}",
        cfg.connectivity.name(),
        cfg.action_mask.name()
    )
}

/// The float32 values of `v` (an array of shape `shape`) as one C-order slice, copied into
/// `scratch` only when the array is not contiguous.
fn values<'a>(arr: &'a numpy::PyReadonlyArrayDyn<'_, f32>, scratch: &'a mut Vec<f32>) -> &'a [f32] {
    match arr.as_slice() {
        Ok(s) => s,
        Err(_) => {
            scratch.clear();
            scratch.extend(arr.as_array().iter());
            scratch
        }
    }
}

/// `v` as a float32 array whose shape ends with `tail`; `what` names it in errors.
fn f32_array<'py>(
    v: &Bound<'py, PyAny>,
    what: &str,
    tail: [usize; 2],
) -> PyResult<numpy::PyReadonlyArrayDyn<'py, f32>> {
    let wrong = || {
        usage(format!(
            "{what} must be a float32 array of shape (..., {}, {}), got {}",
            tail[0],
            tail[1],
            describe(v)
        ))
    };
    let arr = v.cast::<PyArrayDyn<f32>>().map_err(|_| wrong())?;
    let shape = arr.shape();
    if shape.len() < 2 || shape[shape.len() - 2..] != tail {
        return Err(wrong());
    }
    arr.try_readonly()
        .map_err(|e| usage(format!("{what} cannot be read: {e}")))
}

/// A mask array of `shape` (any integer or bool dtype) as 0/1 bytes in C order.
fn mask_values(v: &Bound<'_, PyAny>, shape: &[usize]) -> PyResult<Vec<u8>> {
    let wrong = || {
        usage(format!(
            "mask must be an integer or bool array of shape {shape:?}, got {}",
            describe(v)
        ))
    };
    let arr = v.cast::<numpy::PyUntypedArray>().map_err(|_| wrong())?;
    if arr.shape() != shape {
        return Err(wrong());
    }
    macro_rules! read_as {
        ($($t:ty),+) => {$(
            if let Ok(a) = v.cast::<PyArrayDyn<$t>>() {
                let a = a
                    .try_readonly()
                    .map_err(|e| usage(format!("mask cannot be read: {e}")))?;
                return Ok(a.as_array().iter().map(|&x| u8::from(x != <$t>::default())).collect());
            }
        )+};
    }
    read_as!(bool, i8, u8, i16, u16, i32, u32, i64, u64);
    Err(wrong())
}

/// An array by its dtype and shape, anything else by its repr.
fn describe(v: &Bound<'_, PyAny>) -> String {
    match v.cast::<numpy::PyUntypedArray>() {
        Ok(a) => format!("{} of shape {:?}", a.dtype(), a.shape()),
        Err(_) => repr(v),
    }
}

impl Policy {
    /// `obs` and `adj` checked against the policy's shapes and each other.
    fn inputs<'py>(
        &self,
        obs: &Bound<'py, PyAny>,
        adj: &Bound<'py, PyAny>,
    ) -> PyResult<Inputs<'py>> {
        let (n, d) = (self.env.n_uavs, self.env.obs_dim());
        let obs = f32_array(obs, "obs", [n, d])?;
        let adj = f32_array(adj, "adj", [n, n])?;
        let lead = obs.shape()[..obs.ndim() - 2].to_vec();
        if adj.shape()[..adj.ndim() - 2] != *lead {
            return Err(usage(format!(
                "obs of shape {:?} and adj of shape {:?} differ in their leading dimensions",
                obs.shape(),
                adj.shape()
            )));
        }
        let steps = lead.iter().product();
        Ok(Inputs {
            obs,
            adj,
            steps,
            lead,
        })
    }

    /// The actions of the last call, shaped `(*lead, n_agents)`, with the logits beside them
    /// if asked for.
    fn output<'py>(
        &self,
        py: Python<'py>,
        lead: &[usize],
        with_logits: bool,
    ) -> PyResult<Bound<'py, PyAny>> {
        let n = self.env.n_uavs;
        let mut shape = lead.to_vec();
        shape.push(n);
        let actions = PyArray1::from_iter(py, self.actions.iter().map(|&a| a as i64))
            .reshape(shape.clone())?
            .into_any();
        if !with_logits {
            return Ok(actions);
        }
        shape.push(N_ACTIONS);
        let logits = PyArray1::from_slice(py, &self.logits).reshape(shape)?;
        Ok(PyTuple::new(py, [actions, logits.into_any()])?.into_any())
    }

    /// The training scenario's keywords with `overrides` on top.
    fn keywords<'py>(
        &self,
        py: Python<'py>,
        overrides: Option<&Bound<'py, PyDict>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let kw = config::to_dict(py, &self.env)?;
        if let Some(o) = overrides {
            // A new mode drops the old mode's parameters, which would not apply to it.
            for (mode, params) in [
                (
                    "connectivity",
                    &["penalty_weight", "undo_penalty", "change_penalty"][..],
                ),
                ("terminal_layout", &["clusters", "sigma", "separation"][..]),
            ] {
                if o.contains(mode)? {
                    for p in params {
                        if kw.contains(p)? {
                            kw.del_item(p)?;
                        }
                    }
                }
            }
            kw.update(o.as_mapping())?;
        }
        Ok(kw)
    }
}

#[pymethods]
impl Policy {
    /// The policy of a checkpoint file, or of the run directory holding `checkpoint.bin`. A
    /// file that is not a valid sbppo checkpoint raises `ValueError` saying why.
    #[staticmethod]
    #[pyo3(signature = (path, seed=None))]
    fn load(path: PathBuf, seed: Option<&Bound<'_, PyAny>>) -> PyResult<Self> {
        let seed = seed.map(seed_value).transpose()?.unwrap_or(0);
        let ck: Checkpoint = if path.is_dir() {
            runs::load_run(&path)
        } else {
            checkpoint::load(&path)
        }
        .py()?;
        Ok(Policy {
            learned: Learned::from_checkpoint(&ck, seed).py()?,
            arch: ck.config.arch.to_string(),
            iteration: ck.iteration,
            env: ck.config.env,
            obs: Vec::new(),
            adj: Vec::new(),
            actions: Vec::new(),
            logits: Vec::new(),
            warned: false,
        })
    }

    /// Actions for observations `obs` of shape `(..., n_agents, obs_dim)` and adjacency `adj`
    /// of shape `(..., n_agents, n_agents)` (float32, the same leading dimensions: none for one
    /// step, e.g. `(scenarios,)` for a `VecEnv`), as an int64 array of shape
    /// `(..., n_agents)`. Samples from the policy's stream, or with `greedy` takes each agent's
    /// most likely action. With `mask` (an integer or bool array `(..., n_agents, 17)`,
    /// nonzero where allowed, e.g. a `VecEnv`'s `action_mask`) it acts on the masked
    /// distribution, as the policy acts in training under the action mask. With
    /// `return_logits`, returns `(actions, logits)`, the logits `(..., n_agents, 17)` float32
    /// that the actions were drawn from (their softmax; `-inf` where the mask removes).
    #[pyo3(signature = (obs, adj, greedy=false, return_logits=false, mask=None))]
    fn act<'py>(
        &mut self,
        py: Python<'py>,
        obs: &Bound<'py, PyAny>,
        adj: &Bound<'py, PyAny>,
        greedy: bool,
        return_logits: bool,
        mask: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let inputs = self.inputs(obs, adj)?;
        let n = self.env.n_uavs;
        let mask = match mask {
            Some(m) => {
                let mut shape = inputs.lead.clone();
                shape.extend([n, N_ACTIONS]);
                Some(mask_values(m, &shape)?)
            }
            None => None,
        };
        self.actions.resize(inputs.steps * n, 0);
        let (o, a) = (
            values(&inputs.obs, &mut self.obs),
            values(&inputs.adj, &mut self.adj),
        );
        self.learned
            .act_on(
                o,
                a,
                inputs.steps,
                mask.as_deref(),
                greedy,
                &mut self.actions,
            )
            .py()?;
        if return_logits {
            self.logits.resize(inputs.steps * n * N_ACTIONS, 0.0);
            self.learned
                .logits_on(o, a, inputs.steps, &mut self.logits)
                .py()?;
            for (l, &m) in self.logits.iter_mut().zip(mask.iter().flatten()) {
                if m == 0 {
                    *l = f32::NEG_INFINITY;
                }
            }
        }
        self.output(py, &inputs.lead, return_logits)
    }

    /// The network's logits for observations and adjacency given as for `act`: float32 of
    /// shape `(..., n_agents, 17)`, whose softmax is the distribution `act` samples. Draws
    /// nothing.
    fn logits<'py>(
        &mut self,
        py: Python<'py>,
        obs: &Bound<'py, PyAny>,
        adj: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let inputs = self.inputs(obs, adj)?;
        self.logits
            .resize(inputs.steps * self.env.n_uavs * N_ACTIONS, 0.0);
        let (o, a) = (
            values(&inputs.obs, &mut self.obs),
            values(&inputs.adj, &mut self.adj),
        );
        self.learned
            .logits_on(o, a, inputs.steps, &mut self.logits)
            .py()?;
        let mut shape = inputs.lead.clone();
        shape.extend([self.env.n_uavs, N_ACTIONS]);
        Ok(PyArray1::from_slice(py, &self.logits)
            .reshape(shape)?
            .into_any())
    }

    /// Actions for the current state of `env` (a `parallel_env`, or the `Env` behind one), as
    /// an int64 array of shape `(n_agents,)`: the policy as `sbppo eval` runs it, under the
    /// environment's action mask when it has one and, for a policy that refines the heuristic
    /// (`warm_start = residual`), with its heuristic prior, which needs the scenario's state
    /// (`act` refuses such a policy). Samples from the policy's stream, or with `greedy` takes
    /// each agent's most likely action. With `return_logits`, returns `(actions, logits)`:
    /// the `(n_agents, 17)` float32 logits the actions were drawn from, prior included and
    /// `-inf` where the mask removes an action. Warns (`UserWarning`, once) when the
    /// environment's safety layer (`connectivity`, `action_mask`) is not the one the policy
    /// was trained with: a policy trained under a shield or a mask does not keep the swarm
    /// connected without it (`make_env` gives the training scenario).
    #[pyo3(signature = (env, greedy=false, return_logits=false))]
    fn act_in<'py>(
        &mut self,
        py: Python<'py>,
        env: &Bound<'py, PyAny>,
        greedy: bool,
        return_logits: bool,
    ) -> PyResult<Bound<'py, PyAny>> {
        let core = match env.cast::<Env>() {
            Ok(e) => e.clone(),
            Err(_) => env
                .getattr("_core")
                .ok()
                .and_then(|c| c.cast_into::<Env>().ok())
                .ok_or_else(|| {
                    usage(format!(
                        "act_in needs an sbppo environment, got {}",
                        repr(env)
                    ))
                })?,
        };
        let core = core.borrow();
        let (sc, obs) = core.state()?;
        let (n, d) = (sc.config().n_uavs, sc.config().obs_dim());
        if (n, d) != (self.env.n_uavs, self.env.obs_dim()) {
            return Err(usage(format!(
                "the environment has {n} agents with {d} observation values, the policy was \
                 trained on {} with {}",
                self.env.n_uavs,
                self.env.obs_dim()
            )));
        }
        let (here, trained) = (sc.config(), &self.env);
        let differs = here.connectivity.name() != trained.connectivity.name()
            || here.action_mask != trained.action_mask;
        if differs && !self.warned {
            self.warned = true;
            let msg = format!(
                "the environment's safety layer ({}) is not the one this policy was trained \
                 with ({}): its connectivity may differ from training; Policy.make_env() \
                 gives the training scenario",
                safety_layer(here),
                safety_layer(trained)
            );
            PyErr::warn(
                py,
                &py.get_type::<PyUserWarning>(),
                &std::ffi::CString::new(msg)?,
                1,
            )?;
        }
        self.actions.resize(n, 0);
        self.learned.set_acting(Acting {
            greedy,
            no_mask: false,
        });
        if return_logits {
            self.logits.resize(n * N_ACTIONS, 0.0);
            self.learned.write_logits(sc, obs, &mut self.logits).py()?;
        }
        self.learned.act(sc, obs, &mut self.actions);
        self.output(py, &[], return_logits)
    }

    /// A `parallel_env` of the scenario the policy was trained in (`env_config`), with
    /// `overrides` applied on top (e.g. `render_mode="svg"`, or another `connectivity` to test
    /// the policy outside its training scenario).
    #[pyo3(signature = (**overrides))]
    fn make_env<'py>(
        &self,
        py: Python<'py>,
        overrides: Option<&Bound<'py, PyDict>>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let make = py.import("sbppo")?.getattr("parallel_env")?;
        make.call((), Some(&self.keywords(py, overrides)?))
    }

    /// A `VecEnv` of the scenario the policy was trained in, seeded with `seed` (0 if none), with
    /// `overrides` applied on top.
    #[pyo3(signature = (seed=None, **overrides))]
    fn make_vec_env<'py>(
        &self,
        py: Python<'py>,
        seed: Option<&Bound<'py, PyAny>>,
        overrides: Option<&Bound<'py, PyDict>>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let seed = seed.map(seed_value).transpose()?.unwrap_or(0);
        let make = py.import("sbppo")?.getattr("VecEnv")?;
        make.call((seed,), Some(&self.keywords(py, overrides)?))
    }

    /// The architecture (e.g. `gcn-shared`).
    #[getter]
    fn arch(&self) -> &str {
        &self.arch
    }

    /// Training iterations behind the checkpoint.
    #[getter]
    fn iteration(&self) -> u64 {
        self.iteration
    }

    /// The scenario it was trained on, as keywords for `sbppo.parallel_env` or `sbppo.VecEnv`.
    #[getter]
    fn env_config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        config::to_dict(py, &self.env)
    }

    /// Agents per step.
    #[getter]
    fn n_agents(&self) -> usize {
        self.env.n_uavs
    }

    /// Length of one observation.
    #[getter]
    fn obs_dim(&self) -> usize {
        self.env.obs_dim()
    }
}
