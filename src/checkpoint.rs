//! The checkpoint container: a magic tag, a format version, the payload length, the payload
//! (serde + bincode 2) and an FNV-1a checksum of the payload. Reading is bounded whatever the
//! bytes claim, and every fault gets its own one-line error.
//!
//! Layout (all integers little-endian):
//! `b"SBPPO-CK"` | version: u32 | payload length: u64 | payload | checksum: u64

use crate::error::{Error, Result};
use crate::fsutil;
use serde::Serialize;
use serde::de::DeserializeOwned;
use std::path::Path;

/// Identifies an sbppo checkpoint.
pub const MAGIC: &[u8; 8] = b"SBPPO-CK";
/// The format version this build writes (2: the checkpoint holds the digest of the run's logged
/// rows; 3: one action-sampling stream per scenario, `ppo.chunks`, the connectivity cost with
/// its controller's state, and the warm start; 4: `ppo.mask_loss_coef`; 5: the training
/// arithmetic that wrote it, [`crate::ppo::NUMERICS`]). It reads this one and the versions back
/// to [`OLDEST`], whose payloads lack the fields added since (see [`added_in_4`],
/// [`numerics_of`]).
pub const VERSION: u32 = 5;
/// The oldest format version this build reads.
pub const OLDEST: u32 = 3;

thread_local! {
    /// The format version of the payload being decoded on this thread.
    static READING: std::cell::Cell<u32> = const { std::cell::Cell::new(VERSION) };
}

/// Deserializes a field added in format 4 (`#[serde(default, deserialize_with = ...)]`): in a
/// checkpoint of an older format, which lacks it, its default, without reading a byte; from
/// anything else, the value.
pub fn added_in_4<'de, D, T>(d: D) -> std::result::Result<T, D::Error>
where
    D: serde::Deserializer<'de>,
    T: serde::Deserialize<'de> + Default,
{
    if !d.is_human_readable() && READING.with(std::cell::Cell::get) < 4 {
        return Ok(T::default());
    }
    T::deserialize(d)
}
/// Deserializes the training arithmetic's version, a field of format 5: a checkpoint of an older
/// format, which lacks it, was written by a build of arithmetic 1, the only one before it.
pub fn numerics_of<'de, D>(d: D) -> std::result::Result<u32, D::Error>
where
    D: serde::Deserializer<'de>,
{
    if !d.is_human_readable() && READING.with(std::cell::Cell::get) < 5 {
        return Ok(1);
    }
    serde::Deserialize::deserialize(d)
}

/// Largest checkpoint read or decoded (the paper-size models need a few MiB).
pub const MAX_BYTES: usize = 256 * 1024 * 1024;

const HEADER: usize = 8 + 4 + 8;

fn bincode_config() -> impl bincode::config::Config {
    bincode::config::standard().with_limit::<MAX_BYTES>()
}

/// The FNV-1a digest of no bytes.
pub const FNV_BASIS: u64 = 0xcbf2_9ce4_8422_2325;

/// 64-bit FNV-1a: enough to catch accidental corruption (not an authenticity check).
pub fn fnv1a(bytes: &[u8]) -> u64 {
    fnv1a_extend(FNV_BASIS, bytes)
}

/// The FNV-1a digest of the bytes behind digest `h` followed by `bytes`.
pub fn fnv1a_extend(h: u64, bytes: &[u8]) -> u64 {
    bytes
        .iter()
        .fold(h, |h, &b| (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3))
}

/// Frames `payload` as checkpoint bytes.
pub fn encode<T: Serialize>(payload: &T) -> Result<Vec<u8>> {
    let body = bincode::serde::encode_to_vec(payload, bincode_config())
        .map_err(|e| Error::Checkpoint(format!("cannot encode: {e}")))?;
    let mut out = Vec::with_capacity(HEADER + body.len() + 8);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&VERSION.to_le_bytes());
    out.extend_from_slice(&(body.len() as u64).to_le_bytes());
    out.extend_from_slice(&body);
    out.extend_from_slice(&fnv1a(&body).to_le_bytes());
    Ok(out)
}

/// Checks the frame's header (tag, version, then the payload length against [`MAX_BYTES`]) and
/// returns the whole frame's length in bytes.
fn frame_len(head: &[u8]) -> Result<u64> {
    if head.len() < MAGIC.len() || &head[..MAGIC.len()] != MAGIC {
        return Err(Error::Checkpoint(
            "not an sbppo checkpoint (no SBPPO-CK tag)".into(),
        ));
    }
    if head.len() < HEADER {
        return Err(Error::Checkpoint(format!(
            "truncated: {} bytes, header alone is {HEADER}",
            head.len()
        )));
    }
    let version = u32::from_le_bytes(head[8..12].try_into().expect("4 bytes"));
    if !(OLDEST..=VERSION).contains(&version) {
        return Err(Error::Checkpoint(format!(
            "format version {version}, this build reads versions {OLDEST} to {VERSION}"
        )));
    }
    let len = u64::from_le_bytes(head[12..20].try_into().expect("8 bytes"));
    let want = (HEADER as u64).saturating_add(len).saturating_add(8);
    if want > MAX_BYTES as u64 {
        return Err(Error::Checkpoint(format!(
            "claims {want} bytes, more than the {MAX_BYTES} a checkpoint may have"
        )));
    }
    Ok(want)
}

/// Unframes and decodes checkpoint bytes, naming the first fault found.
pub fn decode<T: DeserializeOwned>(bytes: &[u8]) -> Result<T> {
    let want = frame_len(bytes)?;
    let len = want - HEADER as u64 - 8;
    if (bytes.len() as u64) < want {
        return Err(Error::Checkpoint(format!(
            "truncated: {} of {want} bytes",
            bytes.len()
        )));
    }
    if (bytes.len() as u64) > want {
        return Err(Error::Checkpoint(format!(
            "{} trailing bytes after the checkpoint",
            bytes.len() as u64 - want
        )));
    }
    let body = &bytes[HEADER..HEADER + len as usize];
    let sum = u64::from_le_bytes(bytes[HEADER + len as usize..].try_into().expect("8 bytes"));
    if fnv1a(body) != sum {
        return Err(Error::Checkpoint("corrupted: checksum mismatch".into()));
    }
    let version = u32::from_le_bytes(bytes[8..12].try_into().expect("4 bytes"));
    let before = READING.with(|r| r.replace(version));
    let decoded = bincode::serde::decode_from_slice(body, bincode_config());
    READING.with(|r| r.set(before));
    let (value, used): (T, usize) = decoded
        .map_err(|e| Error::Checkpoint(format!("corrupted: undecodable payload ({e:?})")))?;
    if used != body.len() {
        return Err(Error::Checkpoint(
            "corrupted: payload longer than its content".into(),
        ));
    }
    Ok(value)
}

/// A checkpoint error of the file at `path`, named by it (other errors as they are).
pub fn named(path: &Path, e: Error) -> Error {
    match e {
        Error::Checkpoint(m) => Error::Checkpoint(format!("{}: {m}", path.display())),
        other => other,
    }
}

/// Writes a checkpoint atomically.
pub fn save<T: Serialize>(path: &Path, payload: &T) -> Result<()> {
    fsutil::write_atomic(path, &encode(payload)?)
}

/// Reads a checkpoint; errors name the file. Only a regular file is read, its header first,
/// and no more bytes than the header announces (at most [`MAX_BYTES`]), so that a device, a
/// directory or a foreign file is refused before anything large is read.
pub fn load<T: DeserializeOwned>(path: &Path) -> Result<T> {
    use std::io::Read;
    let named = |e: Error| named(path, e);
    let f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let meta = f.metadata().map_err(|e| Error::io(path, e))?;
    if !meta.is_file() {
        return Err(named(Error::Checkpoint("not a regular file".into())));
    }
    let mut bytes = Vec::with_capacity(HEADER);
    let mut f = f;
    f.by_ref()
        .take(HEADER as u64)
        .read_to_end(&mut bytes)
        .map_err(|e| Error::io(path, e))?;
    let want = frame_len(&bytes).map_err(named)?;
    if meta.len() < want {
        return Err(named(Error::Checkpoint(format!(
            "truncated: {} of {want} bytes",
            meta.len()
        ))));
    }
    if meta.len() > want {
        return Err(named(Error::Checkpoint(format!(
            "{} trailing bytes after the checkpoint",
            meta.len() - want
        ))));
    }
    f.take(want - HEADER as u64)
        .read_to_end(&mut bytes)
        .map_err(|e| Error::io(path, e))?;
    decode(&bytes).map_err(named)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, PartialEq, Serialize, Deserialize)]
    struct P {
        name: String,
        w: Vec<f32>,
    }

    fn sample() -> P {
        P {
            name: "gcn-shared".into(),
            w: vec![1.5, -0.0, f32::MIN_POSITIVE],
        }
    }

    #[test]
    fn round_trip_is_exact() {
        let b = encode(&sample()).unwrap();
        assert_eq!(decode::<P>(&b).unwrap(), sample());
    }

    #[test]
    fn every_fault_has_its_own_message() {
        let good = encode(&sample()).unwrap();
        let msg = |b: &[u8]| decode::<P>(b).unwrap_err().to_string();
        assert!(msg(b"hello world, not a checkpoint").contains("not an sbppo checkpoint"));
        assert!(msg(b"").contains("not an sbppo checkpoint"));
        assert!(msg(&good[..good.len() - 3]).contains("truncated"));
        assert!(msg(&good[..10]).contains("truncated"));
        let mut v = good.clone();
        v[8] = 9;
        assert!(msg(&v).contains("format version 9"));
        let mut c = good.clone();
        c[HEADER + 2] ^= 0x40;
        assert!(msg(&c).contains("checksum mismatch"));
        let mut t = good.clone();
        t.push(0);
        assert!(msg(&t).contains("trailing"));
    }

    #[test]
    fn a_hostile_length_prefix_does_not_allocate() {
        // A valid frame whose payload claims a 2^40-byte string: the decode limit refuses it.
        let mut body = Vec::new();
        body.push(253u8); // varint tag for a u64 length
        body.extend_from_slice(&(1u64 << 40).to_le_bytes());
        let mut b = Vec::new();
        b.extend_from_slice(MAGIC);
        b.extend_from_slice(&VERSION.to_le_bytes());
        b.extend_from_slice(&(body.len() as u64).to_le_bytes());
        b.extend_from_slice(&body);
        b.extend_from_slice(&fnv1a(&body).to_le_bytes());
        let e = decode::<P>(&b).unwrap_err().to_string();
        assert!(e.contains("undecodable"), "{e}");
    }
}
