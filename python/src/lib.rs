//! `sbppo._sbppo`, the native half of the Python package `sbppo`: the scenario of one map
//! (`Env`, under the PettingZoo class of `sbppo/pettingzoo_env.py`), the parallel scenarios
//! of a PPO update with zero-copy numpy buffers (`VecEnv`), the learned policies
//! (`Policy`) and trace replay, all over the `sbppo` library, which does every computation.
//!
//! Inputs from Python are converted and checked here before they reach the library, so that a
//! wrong shape, dtype or value is a Python exception carrying the one-line message of an
//! [`sbppo::Error`], never a panic. (PyO3 would turn a panic into a `PanicException` rather
//! than abort the interpreter; that is the last line of defence, not the plan.)

mod actions;
mod config;
mod envs;
mod policy;

use pyo3::exceptions::{PyOSError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use sbppo::Error;
use sbppo::trace::Trace;
use std::path::PathBuf;

/// The Python exception of a library error, carrying its one-line message: `ValueError` for
/// bad input (configs, arguments, files whose content is invalid, a replay that differs),
/// `OSError` for I/O, `RuntimeError` for calls out of order and failures of a valid request.
pub(crate) fn py_err(e: Error) -> PyErr {
    let msg = e.to_string();
    match e {
        Error::Config { .. }
        | Error::Usage(_)
        | Error::Trace(_)
        | Error::ReplayMismatch { .. }
        | Error::Checkpoint(_) => PyValueError::new_err(msg),
        Error::Io(_) => PyOSError::new_err(msg),
        Error::Episode(_)
        | Error::Placement(_)
        | Error::Run(_)
        | Error::Busy(_)
        | Error::Diverged(_) => PyRuntimeError::new_err(msg),
    }
}

/// A `ValueError` with the library's message for an invalid argument.
pub(crate) fn usage(msg: impl Into<String>) -> PyErr {
    py_err(Error::Usage(msg.into()))
}

/// A seed: a Python or numpy integer in `0..2^64` (not a bool). Anything else is a
/// `ValueError`, where PyO3's own conversion would raise `OverflowError` or `TypeError`.
pub(crate) fn seed_value(v: &Bound<'_, PyAny>) -> PyResult<u64> {
    match v.extract::<u64>() {
        Ok(s) if !v.is_instance_of::<pyo3::types::PyBool>() => Ok(s),
        _ => Err(usage(format!(
            "seed must be an integer in 0..2^64, got {}",
            config::repr(v)
        ))),
    }
}

/// Library results as Python results.
pub(crate) trait OrPyErr<T> {
    fn py(self) -> PyResult<T>;
}

impl<T> OrPyErr<T> for sbppo::Result<T> {
    fn py(self) -> PyResult<T> {
        self.map_err(py_err)
    }
}

/// Re-simulates the trace at `path` (a CSV file written by `sbppo rollout --trace` or by
/// `record`) from its initial state and actions, and checks every recorded value bit for bit.
/// Returns what was checked and the episode's metrics; raises `ValueError` naming the first
/// difference, or the problem of an invalid file.
#[pyfunction]
fn replay<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyDict>> {
    let report = Trace::read_csv(&path).py()?.replay().py()?;
    let d = PyDict::new(py);
    d.set_item("steps", report.steps)?;
    d.set_item("values", report.values)?;
    d.set_item("metrics", envs::metrics_dict(py, &report.metrics)?)?;
    Ok(d)
}

/// The scenario's configuration keywords with their defaults (the paper's scenario).
#[pyfunction]
fn default_config(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
    config::to_dict(py, &sbppo::env::EnvConfig::default())
}

#[pymodule]
fn _sbppo(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<envs::Env>()?;
    m.add_class::<envs::VecEnv>()?;
    m.add_class::<policy::Policy>()?;
    m.add_function(wrap_pyfunction!(replay, m)?)?;
    m.add_function(wrap_pyfunction!(default_config, m)?)?;
    m.add_function(wrap_pyfunction!(envs::_restore_env, m)?)?;
    m.add_function(wrap_pyfunction!(envs::_restore_vec_env, m)?)?;
    m.add("N_ACTIONS", sbppo::env::N_ACTIONS)?;
    m.add("CONFIG_KEYS", config::KEYS.to_vec())?;
    Ok(())
}
