//! Actions from Python, checked and converted into the library's `usize` actions before
//! anything steps: a numpy integer array of the expected shape (any integer dtype), or, for
//! one scenario, a dict keyed by agent name. An invalid action is refused whole, so that no
//! scenario of a batch steps with half of its input.

use crate::config::repr;
use crate::usage;
use numpy::{PyArrayDyn, PyArrayMethods, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyString};
use sbppo::env::N_ACTIONS;

/// An action in `0..17`; `who` names the agent in the error.
fn checked(a: i128, who: impl FnOnce() -> String) -> PyResult<usize> {
    match usize::try_from(a) {
        Ok(a) if a < N_ACTIONS => Ok(a),
        _ => Err(usage(format!(
            "action {a} of {} is not in 0..{N_ACTIONS}",
            who()
        ))),
    }
}

/// Reads `obj`, a numpy integer array of `shape`, into `out` (in C order); `who(k)` names the
/// agent of entry `k` in errors.
pub fn from_array(
    obj: &Bound<'_, PyAny>,
    shape: &[usize],
    out: &mut [usize],
    who: impl Fn(usize) -> String,
) -> PyResult<()> {
    let arr = obj.cast::<PyUntypedArray>().map_err(|_| {
        usage(format!(
            "actions must be a numpy integer array of shape {shape:?}, got {}",
            repr(obj)
        ))
    })?;
    if arr.shape() != shape {
        return Err(usage(format!(
            "actions must have shape {shape:?}, got {:?}",
            arr.shape()
        )));
    }
    macro_rules! read_as {
        ($($t:ty),+) => {$(
            if let Ok(a) = obj.cast::<PyArrayDyn<$t>>() {
                let a = a
                    .try_readonly()
                    .map_err(|e| usage(format!("actions cannot be read: {e}")))?;
                for (k, (&x, o)) in a.as_array().iter().zip(out.iter_mut()).enumerate() {
                    *o = checked(i128::from(x), || who(k))?;
                }
                return Ok(());
            }
        )+};
    }
    read_as!(i64, i32, i16, i8, u64, u32, u16, u8);
    Err(usage(format!(
        "actions must be an integer array, got dtype {}",
        arr.dtype()
    )))
}

/// Reads a dict `{agent name: action}` holding exactly the agents `names` into `out`, in the
/// order of `names`. An action is an `int` or a numpy integer (not a bool, not a float).
pub fn from_dict(d: &Bound<'_, PyDict>, names: &[Py<PyString>], out: &mut [usize]) -> PyResult<()> {
    let py = d.py();
    for (name, o) in names.iter().zip(out.iter_mut()) {
        let name = name.bind(py);
        let v = d
            .get_item(name)?
            .ok_or_else(|| usage(format!("no action for agent {name}")))?;
        let a = match v.extract::<i64>() {
            Ok(a) if !v.is_instance_of::<PyBool>() => a,
            _ => {
                return Err(usage(format!(
                    "the action of {name} must be an integer, got {}",
                    repr(&v)
                )));
            }
        };
        *o = checked(i128::from(a), || name.to_string())?;
    }
    if d.len() != names.len() {
        let known = |k: &Bound<'_, PyAny>| {
            names
                .iter()
                .any(|n| PyAnyMethods::eq(n.bind(py).as_any(), k).unwrap_or(false))
        };
        if let Some(k) = d.keys().iter().find(|k| !known(k)) {
            return Err(usage(format!("an action for unknown agent {}", repr(&k))));
        }
    }
    Ok(())
}
