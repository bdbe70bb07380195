//! [`EnvConfig`] as Python keywords: one keyword per field, named as the field, enums by their
//! command-line names (`connectivity="shield"`), and their parameters as keywords of their own
//! that apply only to that mode, as the command line's options do (`penalty_weight`,
//! `undo_penalty`; `clusters`, `sigma`, `separation` for `terminal_layout="clustered"`).

use crate::{OrPyErr, usage};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyString};
use sbppo::env::{ActionMask, Connectivity, EnvConfig, TerminalLayout};

/// Every keyword, in the order of [`EnvConfig`]'s fields, each enum followed by its parameters.
pub const KEYS: [&str; 28] = [
    "map_size",
    "n_uavs",
    "n_terminals",
    "terminal_layout",
    "clusters",
    "sigma",
    "separation",
    "coverage_radius",
    "sensing_radius",
    "comm_range",
    "episode_length",
    "scenarios",
    "dt",
    "accel_low",
    "accel_high",
    "v_max",
    "drag",
    "connectivity",
    "penalty_weight",
    "undo_penalty",
    "change_penalty",
    "individual_reward",
    "group_reward",
    "sensed_terminals",
    "uav_slots",
    "min_separation",
    "placement_redraws",
    "action_mask",
];

/// A number (an int or a float, not a bool).
fn number(key: &str, v: &Bound<'_, PyAny>) -> PyResult<f64> {
    match v.extract::<f64>() {
        Ok(x) if !v.is_instance_of::<PyBool>() => Ok(x),
        _ => Err(usage(format!("{key} must be a number, got {}", repr(v)))),
    }
}

/// A non-negative integer (not a bool).
fn count(key: &str, v: &Bound<'_, PyAny>) -> PyResult<usize> {
    match v.extract::<usize>() {
        Ok(x) if !v.is_instance_of::<PyBool>() => Ok(x),
        _ => Err(usage(format!(
            "{key} must be a non-negative integer, got {}",
            repr(v)
        ))),
    }
}

/// A name, parsed by the enum's own table (whose error lists the valid names).
fn name<T: std::str::FromStr<Err = sbppo::Error>>(key: &str, v: &Bound<'_, PyAny>) -> PyResult<T> {
    let s = v
        .cast::<PyString>()
        .map_err(|_| usage(format!("{key} must be a string, got {}", repr(v))))?;
    s.to_str()?.parse::<T>().py()
}

/// A short rendering of a Python value for messages.
pub fn repr(v: &Bound<'_, PyAny>) -> String {
    let text = v
        .repr()
        .map(|r| r.to_string())
        .unwrap_or_else(|_| "<unprintable>".into());
    if text.chars().nth(40).is_some() {
        format!("{}...", text.chars().take(40).collect::<String>())
    } else {
        text
    }
}

/// The configuration from keywords (`None`: the defaults), validated. An unknown keyword, a
/// value of the wrong type or a parameter of another mode is a `ValueError` naming it; an
/// invalid value is the library's config error naming the field.
pub fn from_dict(kwargs: Option<&Bound<'_, PyDict>>) -> PyResult<EnvConfig> {
    let mut cfg = EnvConfig::default();
    if let Some(kw) = kwargs {
        // The modes first, so that their parameters apply whatever the keyword order.
        if let Some(v) = kw.get_item("connectivity")? {
            cfg.connectivity = name("connectivity", &v)?;
        }
        if let Some(v) = kw.get_item("terminal_layout")? {
            cfg.terminal_layout = name("terminal_layout", &v)?;
        }
        for (k, v) in kw.iter() {
            let key = k
                .cast::<PyString>()
                .map_err(|_| usage(format!("config keys must be strings, got {}", repr(&k))))?
                .to_str()?
                .to_owned();
            set(&mut cfg, &key, &v)?;
        }
    }
    cfg.validate().py()?;
    Ok(cfg)
}

fn set(cfg: &mut EnvConfig, key: &str, v: &Bound<'_, PyAny>) -> PyResult<()> {
    let misplaced = |mode: &str| usage(format!("{key} needs {mode}"));
    match key {
        "map_size" => cfg.map_size = number(key, v)?,
        "n_uavs" => cfg.n_uavs = count(key, v)?,
        "n_terminals" => cfg.n_terminals = count(key, v)?,
        "terminal_layout" | "connectivity" => {} // set first, above
        "clusters" | "sigma" | "separation" => match &mut cfg.terminal_layout {
            TerminalLayout::Clustered {
                clusters,
                sigma,
                separation,
            } => match key {
                "clusters" => *clusters = count(key, v)?,
                "sigma" => *sigma = number(key, v)?,
                _ => *separation = number(key, v)?,
            },
            TerminalLayout::Uniform => return Err(misplaced("terminal_layout='clustered'")),
        },
        "coverage_radius" => cfg.coverage_radius = number(key, v)?,
        "sensing_radius" => cfg.sensing_radius = number(key, v)?,
        "comm_range" => cfg.comm_range = number(key, v)?,
        "episode_length" => cfg.episode_length = count(key, v)?,
        "scenarios" => cfg.scenarios = count(key, v)?,
        "dt" => cfg.dt = number(key, v)?,
        "accel_low" => cfg.accel_low = number(key, v)?,
        "accel_high" => cfg.accel_high = number(key, v)?,
        "v_max" => cfg.v_max = number(key, v)?,
        "drag" => cfg.drag = number(key, v)?,
        "penalty_weight" => match &mut cfg.connectivity {
            Connectivity::Penalty { weight } => *weight = number(key, v)?,
            _ => return Err(misplaced("connectivity='penalty'")),
        },
        "undo_penalty" => match &mut cfg.connectivity {
            Connectivity::Shield { undo_penalty } => *undo_penalty = number(key, v)?,
            _ => return Err(misplaced("connectivity='shield'")),
        },
        "change_penalty" => match &mut cfg.connectivity {
            Connectivity::Repair { change_penalty } => *change_penalty = number(key, v)?,
            _ => return Err(misplaced("connectivity='repair'")),
        },
        "individual_reward" => cfg.individual_reward = name(key, v)?,
        "group_reward" => cfg.group_reward = name(key, v)?,
        "sensed_terminals" => cfg.sensed_terminals = count(key, v)?,
        "uav_slots" => cfg.uav_slots = (!v.is_none()).then(|| count(key, v)).transpose()?,
        "min_separation" => cfg.min_separation = number(key, v)?,
        "placement_redraws" => cfg.placement_redraws = count(key, v)?,
        "action_mask" => {
            cfg.action_mask = match v.extract::<bool>() {
                Ok(true) => ActionMask::On,
                Ok(false) => ActionMask::Off,
                Err(_) => name(key, v).map_err(|_| {
                    usage(format!("`{key}` must be True, False, 'off', 'on' or 'v2'"))
                })?,
            }
        }
        _ => {
            return Err(usage(format!(
                "unknown config key `{key}` (valid: {})",
                KEYS.join(", ")
            )));
        }
    }
    Ok(())
}

/// The keywords that give back `cfg` through [`from_dict`]: every field, and the parameters
/// of its modes.
pub fn to_dict<'py>(py: Python<'py>, cfg: &EnvConfig) -> PyResult<Bound<'py, PyDict>> {
    // No `..`: a new field of EnvConfig stops this build until it has a keyword.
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
        action_mask,
    } = cfg;
    let d = PyDict::new(py);
    d.set_item("map_size", map_size)?;
    d.set_item("n_uavs", n_uavs)?;
    d.set_item("n_terminals", n_terminals)?;
    d.set_item("terminal_layout", terminal_layout.name())?;
    if let TerminalLayout::Clustered {
        clusters,
        sigma,
        separation,
    } = terminal_layout
    {
        d.set_item("clusters", clusters)?;
        d.set_item("sigma", sigma)?;
        d.set_item("separation", separation)?;
    }
    d.set_item("coverage_radius", coverage_radius)?;
    d.set_item("sensing_radius", sensing_radius)?;
    d.set_item("comm_range", comm_range)?;
    d.set_item("episode_length", episode_length)?;
    d.set_item("scenarios", scenarios)?;
    d.set_item("dt", dt)?;
    d.set_item("accel_low", accel_low)?;
    d.set_item("accel_high", accel_high)?;
    d.set_item("v_max", v_max)?;
    d.set_item("drag", drag)?;
    d.set_item("connectivity", connectivity.name())?;
    match connectivity {
        Connectivity::Penalty { weight } => d.set_item("penalty_weight", weight)?,
        Connectivity::Shield { undo_penalty } => d.set_item("undo_penalty", undo_penalty)?,
        Connectivity::Repair { change_penalty } => d.set_item("change_penalty", change_penalty)?,
        Connectivity::None => {}
    }
    d.set_item("individual_reward", individual_reward.name())?;
    d.set_item("group_reward", group_reward.name())?;
    d.set_item("sensed_terminals", sensed_terminals)?;
    d.set_item("uav_slots", uav_slots)?;
    d.set_item("min_separation", min_separation)?;
    d.set_item("placement_redraws", placement_redraws)?;
    // False and True, as before mask v2 existed; v2 by its name.
    match action_mask {
        ActionMask::Off => d.set_item("action_mask", false)?,
        ActionMask::On => d.set_item("action_mask", true)?,
        ActionMask::V2 => d.set_item("action_mask", action_mask.name())?,
    }
    Ok(d)
}
