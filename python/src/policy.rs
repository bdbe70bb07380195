//! A trained policy from Python: the actor of a checkpoint, acting on observations and
//! adjacency given as numpy arrays.

use crate::config::{self, repr};
use crate::envs::Env;
use crate::{OrPyErr, usage};
use numpy::{PyArray1, PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use sbppo::env::EnvConfig;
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

/// An array by its dtype and shape, anything else by its repr.
fn describe(v: &Bound<'_, PyAny>) -> String {
    match v.cast::<numpy::PyUntypedArray>() {
        Ok(a) => format!("{} of shape {:?}", a.dtype(), a.shape()),
        Err(_) => repr(v),
    }
}

#[pymethods]
impl Policy {
    /// The policy of a checkpoint file, or of the run directory holding `checkpoint.bin`. A
    /// file that is not a valid sbppo checkpoint raises `ValueError` saying why.
    #[staticmethod]
    #[pyo3(signature = (path, seed=0))]
    fn load(path: PathBuf, seed: u64) -> PyResult<Self> {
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
        })
    }

    /// Actions for observations `obs` of shape `(..., n_agents, obs_dim)` and adjacency `adj`
    /// of shape `(..., n_agents, n_agents)` (float32, the same leading dimensions: none for one
    /// step, e.g. `(scenarios,)` for a `VecEnv`), as an int64 array of shape
    /// `(..., n_agents)`. Samples from the policy's stream, or with `greedy` takes each agent's
    /// most likely action.
    #[pyo3(signature = (obs, adj, greedy=false))]
    fn act<'py>(
        &mut self,
        py: Python<'py>,
        obs: &Bound<'py, PyAny>,
        adj: &Bound<'py, PyAny>,
        greedy: bool,
    ) -> PyResult<Bound<'py, PyArrayDyn<i64>>> {
        let (n, d) = (self.env.n_uavs, self.env.obs_dim());
        let obs = f32_array(obs, "obs", [n, d])?;
        let adj = f32_array(adj, "adj", [n, n])?;
        let lead = &obs.shape()[..obs.ndim() - 2];
        if adj.shape()[..adj.ndim() - 2] != *lead {
            return Err(usage(format!(
                "obs of shape {:?} and adj of shape {:?} differ in their leading dimensions",
                obs.shape(),
                adj.shape()
            )));
        }
        let steps: usize = lead.iter().product();
        let mut shape = lead.to_vec();
        shape.push(n);
        self.actions.resize(steps * n, 0);
        let (o, a) = (values(&obs, &mut self.obs), values(&adj, &mut self.adj));
        self.learned
            .act_on(o, a, steps, greedy, &mut self.actions)
            .py()?;
        PyArray1::from_iter(py, self.actions.iter().map(|&a| a as i64)).reshape(shape)
    }

    /// Actions for the current state of `env` (a `parallel_env`, or the `Env` behind one), as
    /// an int64 array of shape `(n_agents,)`: the policy as `sbppo eval` runs it, under the
    /// environment's action mask when it has one and, for a policy that refines the heuristic
    /// (`warm_start = residual`), with its heuristic prior, which needs the scenario's state
    /// (`act` refuses such a policy). Samples from the policy's stream, or with `greedy` takes
    /// each agent's most likely action.
    #[pyo3(signature = (env, greedy=false))]
    fn act_in<'py>(
        &mut self,
        py: Python<'py>,
        env: &Bound<'py, PyAny>,
        greedy: bool,
    ) -> PyResult<Bound<'py, PyArray1<i64>>> {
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
        self.actions.resize(n, 0);
        self.learned.set_acting(Acting {
            greedy,
            no_mask: false,
        });
        self.learned.act(sc, obs, &mut self.actions);
        Ok(PyArray1::from_iter(
            py,
            self.actions.iter().map(|&a| a as i64),
        ))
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
