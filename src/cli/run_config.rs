//! A run folder's `config.json` against its checkpoint, for `train --resume` and `show`.
//!
//! The checkpoint is the authority: a resumed run trains with the configuration it holds, and
//! `config.json` is only its readable copy. A copy that says something else (edited by hand,
//! damaged, deleted) is rewritten from the checkpoint, atomically, with a one-line note naming
//! the keys that differed; it is never read as settings for the run. Refusing instead would
//! make a finished run unreadable over a stray edit, and the edit cannot take effect anyway
//! (to train other settings, start a new run with `--config DIR/config.json --set ...`).

use crate::cli::settings;
use sbppo::ppo::TrainConfig;
use sbppo::runs::{self, RunFiles, RunLock, config};
use sbppo::{Error, Result};
use std::path::Path;

/// Keys a note lists before it says how many more differ.
const SHOWN_KEYS: usize = 4;

/// Compares `dir`'s `config.json` with `held`, the configuration of its checkpoint, and
/// rewrites the file from `held` where it differs (byte differences that change no value are
/// fixed silently). Returns the note to show when a value differed or the file was missing or
/// unreadable. Another process training in `dir` owns its files, and a folder may be read-only:
/// then the file is left as it is and the note says so.
pub fn sync(dir: &Path, held: &TrainConfig) -> Option<String> {
    let files = RunFiles::new(dir);
    let path = files.config();
    if std::fs::read(&path).is_ok_and(|text| text == config::to_json(held).as_bytes()) {
        return None;
    }
    let what = if !path.exists() {
        Some("is missing".to_string())
    } else {
        match read(&path) {
            Err(Error::Usage(e)) => Some(format!("is unreadable ({e})")),
            Err(e) => Some(format!("is unreadable ({e})")),
            Ok(file) => {
                let differ = config::diff(&file, held);
                (!differ.is_empty()).then(|| differs(&differ))
            }
        }
    };
    let shown = path.display();
    let written = RunLock::acquire(dir).and_then(|_lock| runs::write_config(&files, held));
    what.map(|w| match written {
        Ok(()) => format!("{shown} {w}; the checkpoint wins: rewritten from checkpoint.bin"),
        Err(Error::Busy(_)) => format!(
            "{shown} {w}; the checkpoint wins (left as is while another process trains there)"
        ),
        // A read-only copy of a run is still shown; the next resume (which must write) says why.
        Err(e) => format!("{shown} {w}; the checkpoint wins (not rewritten: {e})"),
    })
}

/// The configuration `config.json` describes (keys it lacks at their defaults).
fn read(path: &Path) -> Result<TrainConfig> {
    let given = settings::from_json_file(path, "config.json")?;
    let sets: Vec<config::Setting> = given.into_iter().map(|g| g.setting).collect();
    config::apply(&TrainConfig::default(), &sets)
}

/// "differs from the checkpoint at KEY (file A, checkpoint B), ..." for the keys of `differ`.
fn differs(differ: &[(String, String, String)]) -> String {
    let mut shown: Vec<String> = differ
        .iter()
        .take(SHOWN_KEYS)
        .map(|(k, file, held)| format!("{k} (file {file}, checkpoint {held})"))
        .collect();
    if differ.len() > SHOWN_KEYS {
        shown.push(format!("{} more keys", differ.len() - SHOWN_KEYS));
    }
    format!("differs from the checkpoint at {}", shown.join(", "))
}
