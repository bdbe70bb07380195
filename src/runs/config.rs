//! A run's configuration outside its binary checkpoint: `config.json` in every run folder
//! ([`to_json`]), and `key=value` settings of any field of [`TrainConfig`] ([`apply`]), which
//! the command line's `--set` and `--config` speak.
//!
//! Keys are the fields' paths (`seed`, `arch`, `env.n_uavs`, `ppo.adam.lr`); enums are set by
//! name (`env.connectivity=shield`), which switches to that variant with its default
//! parameters, and their parameters are sub-keys (`env.connectivity.undo_penalty=1`); an
//! `Option` is `none` or its value. [`keys`] lists every key, [`pairs`] a configuration's
//! values.
//!
//! ```
//! use sbppo::ppo::TrainConfig;
//! use sbppo::runs::config::{Setting, apply};
//!
//! let sets: Vec<Setting> = ["ppo.adam.lr=0.001", "env.connectivity=shield", "env.n_uavs=6"]
//!     .iter()
//!     .map(|s| s.parse())
//!     .collect::<sbppo::Result<_>>()?;
//! let cfg = apply(&TrainConfig::default(), &sets)?;
//! assert_eq!((cfg.ppo.adam.lr, cfg.env.n_uavs), (0.001, 6));
//! cfg.validate()?;
//! # Ok::<(), sbppo::Error>(())
//! ```

use crate::env::{Connectivity, TerminalLayout};
use crate::error::{Error, Result};
use crate::flat::{self, Pairs};
use crate::ppo::{ConnectivityCost, TrainConfig, WarmStart};
use std::str::FromStr;

/// One `key=value` setting.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Setting {
    /// The field's path, e.g. `ppo.adam.lr`.
    pub key: String,
    /// Its value as text, e.g. `0.001`, `shield`, `none`.
    pub value: String,
}

impl Setting {
    /// The setting `key=value`.
    pub fn new(key: impl Into<String>, value: impl Into<String>) -> Setting {
        Setting {
            key: key.into(),
            value: value.into(),
        }
    }
}

impl FromStr for Setting {
    type Err = Error;
    fn from_str(s: &str) -> Result<Setting> {
        match s.split_once('=') {
            Some((k, v)) if !k.trim().is_empty() => Ok(Setting::new(k.trim(), v.trim())),
            _ => Err(Error::Usage(format!(
                "{} is not key=value (e.g. ppo.adam.lr=0.001)",
                flat::show(s)
            ))),
        }
    }
}

impl std::fmt::Display for Setting {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}={}", self.key, self.value)
    }
}

/// Every key of a [`TrainConfig`], over every variant of its enums, in declaration order.
pub fn keys() -> Vec<String> {
    flat::keys::<TrainConfig>("")
}

/// `cfg` as `(key, value)` pairs, in declaration order.
pub fn pairs(cfg: &TrainConfig) -> Vec<(String, String)> {
    flat::lines("", cfg).expect("a TrainConfig flattens")
}

/// The pairs of the enum at `key` switched to the variant named `name`, with its default
/// parameters: `None` if `key` is not an enum with parameters (whose variants another name
/// selects without parameters to fill in).
fn variant_pairs(key: &str, name: &str) -> Option<Result<Vec<(String, String)>>> {
    fn of<T: FromStr<Err = Error> + serde::Serialize>(
        key: &str,
        name: &str,
    ) -> Result<Vec<(String, String)>> {
        let value: T = name.parse()?;
        Ok(flat::lines(key, &value).expect("an enum flattens"))
    }
    match key {
        "env.connectivity" => Some(of::<Connectivity>(key, name)),
        "env.terminal_layout" => Some(of::<TerminalLayout>(key, name)),
        "ppo.connectivity_cost" => Some(of::<ConnectivityCost>(key, name)),
        "warm_start" => Some(of::<WarmStart>(key, name)),
        _ => None,
    }
}

/// The pair keys under the enum key `parent` when it names `variant`.
fn variant_keys(parent: &str, variant: &str) -> Vec<String> {
    match variant_pairs(parent, variant) {
        Some(Ok(p)) => p.into_iter().map(|(k, _)| k).collect(),
        _ => Vec::new(),
    }
}

/// `base` with `settings` applied in order, each naming its key in its error. Not validated:
/// call [`TrainConfig::validate`] on the result (a setting may need the next one to be valid).
pub fn apply(base: &TrainConfig, settings: &[Setting]) -> Result<TrainConfig> {
    let mut current = pairs(base);
    for s in settings {
        set(&mut current, s)?;
    }
    let mut p = Pairs::default();
    for (k, v) in &current {
        p.push(k, v, None).map_err(|e| Error::Usage(e.0))?;
    }
    let cfg: TrainConfig = p.read("").map_err(|e| Error::Usage(e.0))?;
    p.all_used().map_err(|e| Error::Usage(e.0))?;
    Ok(cfg)
}

fn set(current: &mut Vec<(String, String)>, s: &Setting) -> Result<()> {
    let at = current.iter().position(|(k, _)| *k == s.key);
    if let (Some(at), Some(switched)) = (at, variant_pairs(&s.key, &s.value)) {
        if current[at].1 == s.value {
            return Ok(());
        }
        let switched = switched.map_err(|e| match e {
            Error::Config { field, reason } => Error::Usage(format!("{field}: {reason}")),
            other => other,
        })?;
        let sub = format!("{}.", s.key);
        current.retain(|(k, _)| !k.starts_with(&sub));
        current.splice(at..=at, switched);
        return Ok(());
    }
    match at {
        Some(at) => {
            current[at].1 = s.value.clone();
            Ok(())
        }
        None => Err(not_a_key(current, &s.key)),
    }
}

/// Why `key` cannot be set: a parameter of another variant than the current one, or no key.
fn not_a_key(current: &[(String, String)], key: &str) -> Error {
    // The enum whose variant would have the key: its nearest ancestor that names variants
    // (`warm_start` for `warm_start.teacher.force_min`).
    let ancestors = key.match_indices('.').map(|(at, _)| &key[..at]).rev();
    for parent in ancestors {
        if let Some((_, now)) = current.iter().find(|(k, _)| k == parent)
            && let Some(v) = variant_names(parent)
                .iter()
                .find(|v| variant_keys(parent, v).iter().any(|k| k == key))
        {
            return Error::Usage(format!(
                "{key} needs {parent}={v} (it is {now}); set {parent}={v} first"
            ));
        }
    }
    let all = keys();
    let near = all
        .iter()
        .map(|k| (edit_distance(k, key), k))
        .min()
        .filter(|(d, _)| *d <= 3);
    let hint = match near {
        Some((_, k)) => format!(" (did you mean {k}?)"),
        None => String::new(),
    };
    Error::Usage(format!(
        "{} is not a configuration key{hint}; `sbppo show DIR` lists a run's keys",
        flat::show(key)
    ))
}

/// The variant names of the enum at `key`.
fn variant_names(key: &str) -> Vec<&'static str> {
    match key {
        "env.connectivity" => Connectivity::ALL.iter().map(|c| c.name()).collect(),
        "env.terminal_layout" => TerminalLayout::ALL.iter().map(|t| t.name()).collect(),
        "ppo.connectivity_cost" => ConnectivityCost::ALL.iter().map(|c| c.name()).collect(),
        "warm_start" => WarmStart::ALL.iter().map(|w| w.name()).collect(),
        _ => Vec::new(),
    }
}

/// Levenshtein distance, for suggesting the key a typo meant.
fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut row: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut prev = row[0];
        row[0] = i + 1;
        for (j, &cb) in b.iter().enumerate() {
            let next = (prev + usize::from(ca != cb))
                .min(row[j] + 1)
                .min(row[j + 1] + 1);
            prev = row[j + 1];
            row[j + 1] = next;
        }
    }
    row[b.len()]
}

/// The keys whose values differ between `a` and `b`, with `a`'s and `b`'s values (`-` where a
/// key exists on one side only, as when an enum's variants differ).
pub fn diff(a: &TrainConfig, b: &TrainConfig) -> Vec<(String, String, String)> {
    let (pa, pb) = (pairs(a), pairs(b));
    let value = |p: &[(String, String)], key: &str| {
        p.iter()
            .find(|(k, _)| k == key)
            .map_or_else(|| "-".to_string(), |(_, v)| v.clone())
    };
    let mut out: Vec<(String, String, String)> = Vec::new();
    for (k, _) in pa.iter().chain(&pb) {
        let (va, vb) = (value(&pa, k), value(&pb, k));
        if va != vb && !out.iter().any(|(seen, _, _)| seen == k) {
            out.push((k.clone(), va, vb));
        }
    }
    out
}

/// `cfg` as the pretty JSON of `config.json` (serde's layout; see [`crate::json`]).
pub fn to_json(cfg: &TrainConfig) -> String {
    crate::json::to_string(cfg).expect("a TrainConfig has no maps")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sets(s: &[&str]) -> Vec<Setting> {
        s.iter().map(|x| x.parse().unwrap()).collect()
    }

    #[test]
    fn every_key_round_trips_and_every_enum_with_parameters_switches() {
        let base = TrainConfig::default();
        assert_eq!(apply(&base, &[]).unwrap(), base);
        let all = keys();
        for k in &all {
            // A key with sub-keys is an enum with parameters: `set` must know how to switch it.
            if all.iter().any(|s| s.starts_with(&format!("{k}."))) {
                assert!(
                    variant_pairs(k, "?").is_some(),
                    "{k} cannot switch variants"
                );
                assert!(!variant_names(k).is_empty(), "{k}");
            }
        }
        let c = apply(
            &base,
            &sets(&[
                "env.connectivity=shield",
                "env.connectivity.undo_penalty=2",
                "env.terminal_layout=clustered",
                "env.terminal_layout.clusters=4",
                "env.uav_slots=3",
                "ppo.value_norm=false",
                "arch=mlp-global",
            ]),
        )
        .unwrap();
        assert_eq!(
            c.env.connectivity,
            Connectivity::Shield { undo_penalty: 2.0 }
        );
        assert!(matches!(
            c.env.terminal_layout,
            TerminalLayout::Clustered { clusters: 4, .. }
        ));
        assert_eq!(c.env.uav_slots, Some(3));
        // Naming the current variant keeps its parameters.
        let same = apply(&c, &sets(&["env.connectivity=shield"])).unwrap();
        assert_eq!(same, c);
        let d = diff(&base, &c);
        assert_eq!(d[0].0, "env.terminal_layout");
        assert!(
            d.iter()
                .any(|(k, a, b)| k == "env.connectivity.weight" && a == "5" && b == "-")
        );
    }

    #[test]
    fn errors_name_the_key() {
        let base = TrainConfig::default();
        let err = |s: &[&str]| apply(&base, &sets(s)).unwrap_err().to_string();
        assert!(err(&["env.n_uavs=abc"]).contains("env.n_uavs"));
        assert!(err(&["ppo.adam.lrr=1"]).contains("did you mean ppo.adam.lr?"));
        assert!(
            err(&["env.connectivity.undo_penalty=1"])
                .contains("needs env.connectivity=shield (it is penalty)")
        );
        assert!(err(&["env.connectivity=tether"]).contains("valid: penalty, shield, none"));
        assert!(err(&["arch=cnn"]).contains("arch"));
        assert!("novalue".parse::<Setting>().is_err());
    }
}
