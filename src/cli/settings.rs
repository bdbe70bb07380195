//! Where a run's configuration comes from on the command line: the defaults, then a
//! `--config FILE` (JSON, e.g. a run folder's `config.json`, whole or in part), then the run
//! options (`--arch`, `--connectivity`, ...), then `--set key=value` in the order given. Each
//! option is a [`Setting`] of the key it stands for, with where it came from, so that errors
//! and the checks of a resume name the option the user typed.

use sbppo::ppo::TrainConfig;
use sbppo::runs::config::{self, Setting};
use sbppo::{Error, Result};
use std::path::Path;

/// A setting and the option it came from (`--arch`, `--set`, `--config FILE`).
#[derive(Debug, Clone)]
pub struct Given {
    /// The option, as the user wrote it.
    pub origin: String,
    /// What it sets.
    pub setting: Setting,
}

impl Given {
    /// The setting `key=value` of option `origin`.
    pub fn new(origin: &str, key: &str, value: impl ToString) -> Given {
        Given {
            origin: origin.to_string(),
            setting: Setting::new(key, value.to_string()),
        }
    }

    /// How a message names it: `--arch mlp-global`, `--set arch=mlp-global`, or the file.
    pub fn shown(&self) -> String {
        match self.origin.as_str() {
            "--set" => format!("--set {}", self.setting),
            o if o.starts_with("--config") => format!("{}: {}", o, self.setting),
            o => format!("{o} {}", self.setting.value),
        }
    }
}

/// The largest config file read.
const MAX_CONFIG_BYTES: u64 = 1 << 20;

/// The settings of a JSON config file, as keys of [`config::keys`]. An enum is a variant name
/// (`"shield"`) or an object naming the variant with its parameters (`{"shield":
/// {"undo_penalty": 1.0}}`), as `config.json` writes it, so that a variant is always set before
/// its parameters (the order of other keys does not matter: each sets its own field).
pub fn from_file(path: &Path) -> Result<Vec<Given>> {
    from_json_file(path, &format!("--config {}", path.display()))
}

/// [`from_file`] with errors and settings naming `origin`.
pub fn from_json_file(path: &Path, origin: &str) -> Result<Vec<Given>> {
    let bytes = sbppo::fsutil::read_bounded(path, MAX_CONFIG_BYTES)?;
    let value: serde_json::Value = serde_json::from_slice(&bytes)
        .map_err(|e| Error::Usage(format!("{origin}: not JSON: {e}")))?;
    let keys = config::keys();
    let mut out = Vec::new();
    walk(&value, "", &keys, origin, true, &mut out)?;
    Ok(out)
}

/// The settings of `v` at key `at`; `{"variant": {...}}` names an enum's variant there unless
/// `v` is already the parameters of one (`variant` false).
fn walk(
    v: &serde_json::Value,
    at: &str,
    keys: &[String],
    origin: &str,
    variant: bool,
    out: &mut Vec<Given>,
) -> Result<()> {
    use serde_json::Value;
    let join = |k: &str| {
        if at.is_empty() {
            k.to_string()
        } else {
            format!("{at}.{k}")
        }
    };
    match v {
        Value::Object(map) => {
            // `{"variant": {params}}` at an enum's key (a key of its own, unlike a struct's):
            // the variant, then its parameters.
            if let [(name, params)] = map.iter().collect::<Vec<_>>()[..]
                && variant
                && keys.iter().any(|k| k == at)
            {
                out.push(Given::new(origin, at, name));
                return walk(params, at, keys, origin, false, out);
            }
            for (k, v) in map {
                walk(v, &join(k), keys, origin, true, out)?;
            }
            Ok(())
        }
        _ if at.is_empty() => Err(Error::Usage(format!(
            "{origin}: a config file holds a JSON object of settings"
        ))),
        Value::Null => {
            out.push(Given::new(origin, at, "none"));
            Ok(())
        }
        Value::Bool(b) => {
            out.push(Given::new(origin, at, b));
            Ok(())
        }
        Value::Number(n) => {
            out.push(Given::new(origin, at, n));
            Ok(())
        }
        Value::String(s) => {
            out.push(Given::new(origin, at, s));
            Ok(())
        }
        Value::Array(_) => Err(Error::Usage(format!(
            "{origin}: {at}: a configuration value is a number, text, true/false or null, not a \
             list"
        ))),
    }
}

/// The settings of `--set key=value` options.
pub fn from_sets(sets: &[Setting]) -> Vec<Given> {
    sets.iter()
        .map(|s| Given {
            origin: "--set".into(),
            setting: s.clone(),
        })
        .collect()
}

/// Fails if two command-line options set one key to different values (a config file's values
/// are meant to be overridden, so only `file` may be set again).
fn no_conflicts(given: &[Given]) -> Result<()> {
    for (k, a) in given.iter().enumerate() {
        if let Some(b) = given[k + 1..]
            .iter()
            .find(|b| b.setting.key == a.setting.key && b.setting.value != a.setting.value)
        {
            return Err(Error::Usage(format!(
                "{} is set twice: {} and {}",
                a.setting.key,
                a.shown(),
                b.shown()
            )));
        }
    }
    Ok(())
}

/// `base` with the file's settings, then the command line's (which may not contradict each
/// other), validated.
pub fn resolve(base: &TrainConfig, file: &[Given], line: &[Given]) -> Result<TrainConfig> {
    no_conflicts(line)?;
    let given: Vec<&Given> = file.iter().chain(line).collect();
    let all: Vec<Setting> = given.iter().map(|g| g.setting.clone()).collect();
    let cfg = config::apply(base, &all).map_err(|e| named_by_option(base, &given, e))?;
    cfg.validate()?;
    Ok(cfg)
}

/// `e`, the error of applying `given` to `base`, prefixed with the option that caused it.
fn named_by_option(base: &TrainConfig, given: &[&Given], e: Error) -> Error {
    let settings: Vec<Setting> = given.iter().map(|g| g.setting.clone()).collect();
    let culprit = (1..=settings.len()).find(|&k| config::apply(base, &settings[..k]).is_err());
    match (culprit, e) {
        (Some(k), Error::Usage(m)) => Error::Usage(format!("{}: {m}", given[k - 1].shown())),
        (_, e) => e,
    }
}

/// The number of iterations the options given with `--resume` ask of the run `run`, after
/// checking that they leave it as it is otherwise; the error names the first option that
/// differs.
pub fn resumed_iterations(run: &TrainConfig, line: &[Given]) -> Result<usize> {
    no_conflicts(line)?;
    let all: Vec<Setting> = line.iter().map(|g| g.setting.clone()).collect();
    let asked = config::apply(run, &all).map_err(|e| {
        let given: Vec<&Given> = line.iter().collect();
        named_by_option(run, &given, e)
    })?;
    let differ = config::diff(run, &asked);
    let Some((key, was, _)) = differ.iter().find(|(k, _, _)| k != "ppo.iterations") else {
        return Ok(asked.ppo.iterations);
    };
    // The option that set the key, or the enum whose variant it changed.
    let g = line
        .iter()
        .rev()
        .find(|g| *key == g.setting.key || key.starts_with(&format!("{}.", g.setting.key)));
    let what = g.map_or_else(|| key.clone(), Given::shown);
    Err(Error::Usage(format!(
        "{what} differs from the resumed run's {was} ({key}); a resumed run keeps its \
         settings, only --iterations extends it"
    )))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_config_file_is_read_as_settings() {
        let cfg = TrainConfig::default();
        let dir = std::env::temp_dir().join(format!("sbppo-cli-settings-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let full = dir.join("full.json");
        std::fs::write(&full, config::to_json(&cfg)).unwrap();
        let given = from_file(&full).unwrap();
        assert_eq!(resolve(&cfg, &given, &[]).unwrap(), cfg);
        let part = dir.join("part.json");
        std::fs::write(
            &part,
            r#"{"ppo": {"adam": {"lr": 0.001}}, "env": {"connectivity": {"shield": {"undo_penalty": 1}}, "uav_slots": 4}}"#,
        )
        .unwrap();
        let c = resolve(&cfg, &from_file(&part).unwrap(), &[]).unwrap();
        assert_eq!(c.ppo.adam.lr, 0.001);
        assert_eq!(
            c.env.connectivity,
            sbppo::env::Connectivity::Shield { undo_penalty: 1.0 }
        );
        assert_eq!(c.env.uav_slots, Some(4));
        let bad = dir.join("bad.json");
        std::fs::write(&bad, r#"{"env": {"n_uav": 3}}"#).unwrap();
        let e = resolve(&cfg, &from_file(&bad).unwrap(), &[])
            .unwrap_err()
            .to_string();
        assert!(e.contains("did you mean env.n_uavs?"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn the_command_line_may_not_contradict_itself() {
        let line = [
            Given::new("--arch", "arch", "mlp-global"),
            Given::new("--set", "arch", "gcn-shared"),
        ];
        let e = resolve(&TrainConfig::default(), &[], &line)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("arch is set twice: --arch mlp-global and --set arch=gcn-shared"),
            "{e}"
        );
    }
}
