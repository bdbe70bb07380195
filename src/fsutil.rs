//! File writes that matter are atomic: a temp file beside the target, synced, then renamed, so
//! a crash or an error leaves either the old file or the new one, never half of one.

use crate::error::{Error, Result};
use std::io::Write;
use std::path::{Path, PathBuf};

/// What a temp file's name carries before the writer's process id.
const TEMP_TAG: &str = ".tmp";

/// The target of a temp file of [`write_atomic`] (`NAME` of `.NAME.tmpPID`), if `name` is one.
fn temp_target(name: &str) -> Option<&str> {
    let (head, pid) = name.strip_prefix('.')?.rsplit_once(TEMP_TAG)?;
    let is_pid = !pid.is_empty() && pid.bytes().all(|b| b.is_ascii_digit());
    (!head.is_empty() && is_pid).then_some(head)
}

/// Removes the temp files that [`write_atomic`] left in `dir` when its process died: those of
/// the file names in `targets`, or with `None` every one. Call it only where no other process
/// is writing those files (a run folder under its lock, the folder a command owns), since a
/// live writer's temp file looks the same; a missing `dir` holds none.
pub fn remove_stale_temps(dir: &Path, targets: Option<&[&str]>) -> Result<()> {
    let entries = match std::fs::read_dir(dir) {
        Ok(entries) => entries,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(Error::io(dir, e)),
    };
    for entry in entries.flatten() {
        let name = entry.file_name();
        let stale = temp_target(&name.to_string_lossy())
            .is_some_and(|t| targets.is_none_or(|names| names.contains(&t)));
        if stale {
            let path = entry.path();
            std::fs::remove_file(&path).map_err(|e| Error::io(&path, e))?;
        }
    }
    Ok(())
}

/// The temp file of `path` for this process, written and synced.
fn write_temp(path: &Path, bytes: &[u8]) -> Result<PathBuf> {
    let name = path
        .file_name()
        .ok_or_else(|| Error::Io(format!("{}: not a file path", path.display())))?;
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(name);
    tmp_name.push(format!("{TEMP_TAG}{}", std::process::id()));
    let tmp = path.with_file_name(tmp_name);
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(Error::io(path, e));
    }
    Ok(tmp)
}

/// Renames `tmp` to `path`, removing `tmp` if that fails.
fn commit(tmp: &Path, path: &Path) -> Result<()> {
    std::fs::rename(tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(tmp);
        Error::io(path, e)
    })
}

/// Writes `bytes` to `path` atomically.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = write_temp(path, bytes)?;
    commit(&tmp, path)
}

/// Writes two files that only make sense together (a blob and the header describing it) so
/// that no crash leaves one beside the other's older version: both go to temp files first, then
/// the old `second` is removed, then `first` and `second` are renamed into place. After a kill
/// the folder holds the old pair, the old `first` alone, the new `first` alone or the new pair
/// (and perhaps temp files, see [`remove_stale_temps`]); never a mismatched pair.
pub fn write_pair_atomic(first: (&Path, &[u8]), second: (&Path, &[u8])) -> Result<()> {
    let tmp_first = write_temp(first.0, first.1)?;
    let tmp_second = match write_temp(second.0, second.1) {
        Ok(t) => t,
        Err(e) => {
            let _ = std::fs::remove_file(&tmp_first);
            return Err(e);
        }
    };
    let result = match std::fs::remove_file(second.0) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(Error::io(second.0, e)),
        _ => commit(&tmp_first, first.0),
    };
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp_first);
        let _ = std::fs::remove_file(&tmp_second);
        return Err(e);
    }
    commit(&tmp_second, second.0)
}

/// Reads a whole file of at most `limit` bytes, so that a hostile or mistaken path (a device, a
/// huge file) cannot make us allocate without bound.
pub fn read_bounded(path: &Path, limit: u64) -> Result<Vec<u8>> {
    use std::io::Read;
    let f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut bytes = Vec::new();
    f.take(limit + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| Error::io(path, e))?;
    if bytes.len() as u64 > limit {
        return Err(Error::Io(format!(
            "{}: larger than {limit} bytes",
            path.display()
        )));
    }
    Ok(bytes)
}
