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
            current[at].1 = if s.key == "env.action_mask" {
                // Off and on are written as booleans, v2 by name.
                match s.value.as_str() {
                    "v2" => "v2".into(),
                    _ => boolean(&s.key, &s.value).map_err(|_| {
                        Error::Usage(format!(
                            "env.action_mask: {} is not off, on or v2 (or false/true)",
                            flat::show(&s.value)
                        ))
                    })?,
                }
            } else if matches!(current[at].1.as_str(), "true" | "false") {
                boolean(&s.key, &s.value)?
            } else {
                s.value.clone()
            };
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
    let hint = match suggestion(key) {
        Some(k) => format!(" (did you mean {k}?)"),
        None => String::new(),
    };
    Error::Usage(format!(
        "{} is not a configuration key{hint}; `sbppo config` lists every key",
        flat::show(key)
    ))
}

/// The key a mistyped `key` most likely meant: one whose last segment is `key`'s last segment
/// (`ppo.lr` is `ppo.adam.lr`, `entropy_coef` is `ppo.entropy_coef`; of several, the closest
/// in full), else the nearest key within 3 edits.
fn suggestion(key: &str) -> Option<String> {
    let all = keys();
    let last = |k: &str| k.rsplit('.').next().unwrap_or(k).to_string();
    let nearest = |among: &mut dyn Iterator<Item = &String>| {
        among
            .map(|k| (edit_distance(k, key), k))
            .min()
            .map(|(d, k)| (d, k.clone()))
    };
    let tail = last(key);
    if let Some((_, k)) = nearest(&mut all.iter().filter(|k| last(k) == tail)) {
        return Some(k);
    }
    if let Some((_, k)) = nearest(&mut all.iter()).filter(|(d, _)| *d <= 3) {
        return Some(k);
    }
    // A typo in the last segment of a key given without its parents (`entropy_coeff`).
    nearest(&mut all.iter().filter(|k| edit_distance(&last(k), &tail) <= 2))
        .filter(|_| tail.len() > 3)
        .map(|(_, k)| k)
}

/// A boolean setting's value as the configuration writes it: `on` and `true` are `true`,
/// `off` and `false` are `false` (the command line's flags take either spelling).
fn boolean(key: &str, value: &str) -> Result<String> {
    match value {
        "on" | "true" => Ok("true".into()),
        "off" | "false" => Ok("false".into()),
        v => Err(Error::Usage(format!(
            "{key}: {} is not on/off (or true/false)",
            flat::show(v)
        ))),
    }
}

/// One configuration key as `sbppo config` lists it.
#[derive(Debug, Clone, PartialEq)]
pub struct KeyDoc {
    /// The key, e.g. `ppo.adam.lr`.
    pub key: String,
    /// Its default value, e.g. `0.0005`.
    pub default: String,
    /// For a parameter of an enum's variant other than the default one, the setting that
    /// selects it (`env.connectivity=shield`).
    pub variant: Option<String>,
    /// What it sets, in a line.
    pub meaning: &'static str,
}

/// Every key of [`keys`] with its default and its meaning (docs/scenario.md says more).
pub fn reference() -> Vec<KeyDoc> {
    let defaults = pairs(&TrainConfig::default());
    keys()
        .into_iter()
        .map(|key| {
            let (default, variant) = match defaults.iter().find(|(k, _)| *k == key) {
                Some((_, v)) => (v.clone(), None),
                None => variant_default(&key).map_or(("-".into(), None), |(v, w)| (v, Some(w))),
            };
            let meaning = MEANINGS
                .iter()
                .find(|(k, _)| *k == key)
                .map_or("", |(_, m)| m);
            KeyDoc {
                key,
                default,
                variant,
                meaning,
            }
        })
        .collect()
}

/// The default of a parameter of an enum's non-default variant, and the setting that selects
/// the variant.
fn variant_default(key: &str) -> Option<(String, String)> {
    let parents = key.match_indices('.').map(|(at, _)| &key[..at]).rev();
    for parent in parents {
        for v in variant_names(parent) {
            if let Some(Ok(p)) = variant_pairs(parent, v)
                && let Some((_, value)) = p.iter().find(|(k, _)| k == key)
            {
                return Some((value.clone(), format!("{parent}={v}")));
            }
        }
    }
    None
}

/// What each key sets (see docs/scenario.md for the model; a test checks that every key has
/// a line).
const MEANINGS: &[(&str, &str)] = &[
    ("seed", "master seed of every random stream"),
    ("env.map_size", "side of the square map"),
    ("env.n_uavs", "number of UAVs"),
    ("env.n_terminals", "ground terminals, new each episode"),
    (
        "env.terminal_layout",
        "terminal layout: uniform or clustered",
    ),
    ("env.terminal_layout.clusters", "number of cluster centres"),
    (
        "env.terminal_layout.sigma",
        "cluster standard deviation, fraction of the map side",
    ),
    (
        "env.terminal_layout.separation",
        "minimum centre distance, fraction of the map side",
    ),
    (
        "env.coverage_radius",
        "a UAV covers terminals within this distance",
    ),
    (
        "env.sensing_radius",
        "a UAV observes terminals within this distance",
    ),
    (
        "env.comm_range",
        "two UAVs are linked iff at most this far apart",
    ),
    ("env.episode_length", "steps per episode (a time limit)"),
    ("env.scenarios", "parallel scenarios per PPO update"),
    ("env.dt", "time step"),
    ("env.accel_low", "low acceleration magnitude"),
    ("env.accel_high", "high acceleration magnitude"),
    ("env.v_max", "speed limit"),
    ("env.drag", "velocity retained per step"),
    (
        "env.connectivity",
        "connectivity preservation: penalty, shield, repair or none",
    ),
    (
        "env.connectivity.weight",
        "penalty per agent and step outside the largest component",
    ),
    (
        "env.connectivity.undo_penalty",
        "penalty per move the shield undoes",
    ),
    (
        "env.connectivity.change_penalty",
        "penalty per move the repair filter changes",
    ),
    (
        "env.individual_reward",
        "individual reward: paper or exclusive",
    ),
    (
        "env.group_reward",
        "group reward: formula or component-average",
    ),
    (
        "env.sensed_terminals",
        "sensed terminal slots in the observation",
    ),
    (
        "env.uav_slots",
        "neighbour slots in the observation (none: n - 1)",
    ),
    (
        "env.min_separation",
        "minimum distance between UAVs at placement",
    ),
    (
        "env.placement_redraws",
        "redraws per UAV before placement fails",
    ),
    (
        "env.action_mask",
        "offer only the actions that keep the swarm connected: off, on (v1) or v2",
    ),
    ("arch", "architecture"),
    (
        "routing",
        "which branch's gradient updates the shared backbone",
    ),
    ("alpha", "the aggregator's self weight"),
    (
        "ppo.iterations",
        "iterations (an episode per scenario, then an update)",
    ),
    ("ppo.gamma", "discount"),
    ("ppo.lambda", "GAE lambda"),
    ("ppo.epochs", "passes over the rollout per update"),
    (
        "ppo.minibatches",
        "minibatches per epoch, of whole time steps",
    ),
    (
        "ppo.chunks",
        "chunks per minibatch, summed in order (changes the bits)",
    ),
    ("ppo.clip_eps", "PPO clip range"),
    ("ppo.entropy_coef", "entropy bonus coefficient"),
    (
        "ppo.mask_loss_coef",
        "weight of the loss teaching the raw network the mask",
    ),
    (
        "ppo.max_grad_norm",
        "global-norm clip of each gradient branch",
    ),
    ("ppo.value_norm", "train the critic on standardised returns"),
    ("ppo.adam.lr", "Adam learning rate"),
    ("ppo.adam.beta1", "Adam first-moment decay"),
    ("ppo.adam.beta2", "Adam second-moment decay"),
    ("ppo.adam.eps", "Adam epsilon"),
    (
        "ppo.connectivity_cost",
        "adaptive connectivity cost: off or pid",
    ),
    (
        "ppo.connectivity_cost.budget",
        "cost rate allowed, charged moves per agent step",
    ),
    (
        "ppo.connectivity_cost.kp",
        "the cost controller's proportional gain",
    ),
    (
        "ppo.connectivity_cost.ki",
        "the cost controller's integral gain",
    ),
    (
        "ppo.connectivity_cost.kd",
        "the cost controller's derivative gain",
    ),
    ("warm_start", "warm start: off or heuristic"),
    (
        "warm_start.bc_iterations",
        "iterations cloning the heuristic's episodes",
    ),
    (
        "warm_start.bc_epochs",
        "passes over the rollout per cloning update",
    ),
    (
        "warm_start.dagger_iterations",
        "iterations cloning on the learner's states",
    ),
    (
        "warm_start.critic_warmup_iterations",
        "iterations training only the critic",
    ),
    (
        "warm_start.ce_weight",
        "cross-entropy weight at the first PPO iteration",
    ),
    (
        "warm_start.ce_fade_iterations",
        "PPO iterations the weight fades to 0 over",
    ),
    (
        "warm_start.beta",
        "residual: weight of the heuristic prior in the logits",
    ),
    (
        "warm_start.temperature",
        "residual: softening of the prior, in accel_high^2",
    ),
    (
        "warm_start.teacher.lookahead",
        "teacher: steps of look-ahead of the forces",
    ),
    (
        "warm_start.teacher.attract_gain",
        "teacher: attraction to unclaimed terminals",
    ),
    (
        "warm_start.teacher.attract_cap",
        "teacher: norm cap of the attraction",
    ),
    (
        "warm_start.teacher.repulse_gain",
        "teacher: repulsion between UAVs at distance 0",
    ),
    (
        "warm_start.teacher.repulse_range",
        "teacher: repulsion range, in coverage radii",
    ),
    (
        "warm_start.teacher.spring_gain",
        "teacher: spring force along a stretched tree link",
    ),
    (
        "warm_start.teacher.spring_start",
        "teacher: rest length of a tree link, in comm ranges",
    ),
    (
        "warm_start.teacher.spring_scale",
        "teacher: stretch of full spring force, in comm ranges",
    ),
    (
        "warm_start.teacher.force_min",
        "teacher: desired speeds below this give action 0",
    ),
    (
        "warm_start.teacher.claim_at_coast",
        "teacher: claim terminals from look-ahead positions",
    ),
    (
        "warm_start.teacher.idle_brake",
        "teacher: below force_min, brake instead of action 0",
    ),
];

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
        assert!(err(&["env.connectivity=tether"]).contains("valid: penalty, shield, repair, none"));
        assert!(err(&["arch=cnn"]).contains("arch"));
        assert!("novalue".parse::<Setting>().is_err());
    }

    #[test]
    fn a_key_given_without_its_parents_is_found() {
        assert_eq!(suggestion("ppo.lr").as_deref(), Some("ppo.adam.lr"));
        assert_eq!(
            suggestion("entropy_coef").as_deref(),
            Some("ppo.entropy_coef")
        );
        assert_eq!(
            suggestion("entropy_coeff").as_deref(),
            Some("ppo.entropy_coef")
        );
        assert_eq!(suggestion("env.n_uav").as_deref(), Some("env.n_uavs"));
        assert_eq!(suggestion("zzzzzz"), None);
    }

    #[test]
    fn booleans_are_on_off_or_true_false() {
        let base = TrainConfig::default();
        for (v, want) in [
            ("on", true),
            ("true", true),
            ("off", false),
            ("false", false),
        ] {
            let c = apply(&base, &sets(&[&format!("ppo.value_norm={v}")])).unwrap();
            assert_eq!(c.ppo.value_norm, want, "{v}");
        }
        let e = apply(&base, &sets(&["env.action_mask=yes"])).unwrap_err();
        assert!(matches!(e, Error::Usage(_)), "{e}");
        assert!(
            e.to_string().contains("not off, on or v2 (or false/true)"),
            "{e}"
        );
        let e = apply(&base, &sets(&["ppo.value_norm=yes"])).unwrap_err();
        assert!(e.to_string().contains("not on/off (or true/false)"), "{e}");
    }

    #[test]
    fn every_key_has_a_default_and_a_meaning() {
        let all = reference();
        assert_eq!(all.len(), keys().len());
        for d in &all {
            assert!(!d.meaning.is_empty(), "{} has no meaning", d.key);
            assert_ne!(d.default, "-", "{} has no default", d.key);
        }
        for (k, _) in MEANINGS {
            assert!(all.iter().any(|d| d.key == *k), "{k} is not a key");
        }
        let undo = all
            .iter()
            .find(|d| d.key == "env.connectivity.undo_penalty")
            .unwrap();
        assert_eq!(undo.default, "0");
        assert_eq!(undo.variant.as_deref(), Some("env.connectivity=shield"));
    }
}
