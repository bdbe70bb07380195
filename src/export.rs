//! The actor of a trained network for on-board inference (`sbppo export`): the tensors the
//! greedy policy needs, the encoder or graph aggregator and the actor head (no critic, no
//! optimiser state), as an [`sbppo_actor`] blob (`actor.bin`) and its C header (`actor.h`).
//!
//! The blob is written and validated by `sbppo-actor` itself, so the exporter and the on-board
//! reader cannot disagree on the format.

use std::path::{Path, PathBuf};

use sbppo_actor as onboard;
use sbppo_actor::safety::{self as onboard_safety, Safety};
use sbppo_actor::{Accel, Activation, LayerShape, ObsLayout, Spec};

use crate::env::{ActionMask, Connectivity, EnvConfig, POSITION_BITS};
use crate::error::{Error, Result};
use crate::nn::Model;
use crate::ppo::Checkpoint;
use crate::runs::RunFiles;
use crate::{checkpoint, fsutil};

/// The blob's file name in an export directory.
pub const BLOB_FILE: &str = "actor.bin";
/// The C header's file name in an export directory.
pub const HEADER_FILE: &str = "actor.h";

/// The actor's dense layers in running order: the prefix of each `Linear` in the model's
/// parameter table and its activation (docs/scenario.md §2.1: Encoder
/// `Linear(obs,128)-tanh-Linear(128,128)-tanh`, actor head `Linear(128,128)-tanh-Linear(128,17)`).
/// The trunk is named as `Model::new` names it: `actor` or `shared` (shared backbones), then
/// `.agg` for the graph aggregator, then `.enc`. The first two layers are the encoder.
fn actor_layers(model: &Model) -> [(String, Activation); 4] {
    let arch = model.arch();
    let owner = if arch.is_shared() { "shared" } else { "actor" };
    let trunk = if arch.uses_graph() {
        format!("{owner}.agg.enc")
    } else {
        format!("{owner}.enc")
    };
    [
        (format!("{trunk}.0"), Activation::Tanh),
        (format!("{trunk}.1"), Activation::Tanh),
        ("actor.head.0".to_string(), Activation::Tanh),
        ("actor.head.1".to_string(), Activation::Identity),
    ]
}

/// The safety layer a policy trained in scenario `env` expects on board: its connectivity mode
/// and action mask (docs/onboard.md, "Safety layer").
pub fn safety_of(env: &EnvConfig) -> Safety {
    Safety {
        connectivity: match env.connectivity {
            Connectivity::None => onboard_safety::Connectivity::None,
            Connectivity::Penalty { .. } => onboard_safety::Connectivity::Penalty,
            Connectivity::Shield { .. } => onboard_safety::Connectivity::Shield,
            Connectivity::Repair { .. } => onboard_safety::Connectivity::Repair,
        },
        action_mask: match env.action_mask {
            ActionMask::Off => onboard_safety::ActionMask::Off,
            ActionMask::On => onboard_safety::ActionMask::V1,
            ActionMask::V2 => onboard_safety::ActionMask::V2,
        },
    }
}

/// The blob of the actor of `model` with parameters `params`, acting in scenario `env` (whose
/// observation layout, action magnitudes, dynamics constants and safety layer the blob
/// records).
///
/// # Errors
/// [`Error::Checkpoint`] if the parameters do not fit the model, a tensor is missing, a value
/// is not finite, or the model does not match the scenario's observation.
pub fn actor_blob(model: &Model, params: &[f32], env: &EnvConfig) -> Result<Vec<u8>> {
    let refuse = |what: String| Error::Checkpoint(format!("cannot export the actor: {what}"));
    if params.len() != model.n_params() {
        return Err(refuse(format!(
            "{} parameters for a model of {}",
            params.len(),
            model.n_params()
        )));
    }
    let layout = model.layout();
    let mut shapes = Vec::new();
    let mut values = Vec::new();
    for (prefix, activation) in actor_layers(model) {
        let tensor = |suffix: &str| {
            layout
                .find(&format!("{prefix}.{suffix}"))
                .ok_or_else(|| refuse(format!("the model has no tensor {prefix}.{suffix}")))
        };
        let (w, b) = (tensor("weight")?, tensor("bias")?);
        shapes.push(LayerShape {
            inputs: w.cols,
            outputs: w.rows,
            activation,
        });
        values.extend_from_slice(&params[w.range()]);
        values.extend_from_slice(&params[b.range()]);
    }
    let arch = model.arch();
    let spec = Spec {
        arch: onboard::Arch::from_name(arch.name())
            .ok_or_else(|| refuse(format!("no on-board architecture `{arch}`")))?,
        alpha: model.config().alpha,
        obs: ObsLayout {
            n_agents: env.n_uavs,
            position_bits: POSITION_BITS,
            sensed_terminals: env.sensed_terminals,
            uav_slots: env.uav_slot_count(),
            map_size: env.map_size,
            v_max: env.v_max,
            sensing_radius: env.sensing_radius,
            comm_range: env.comm_range,
        },
        accel: Accel {
            low: env.accel_low,
            high: env.accel_high,
        },
        safety: safety_of(env),
        dt: env.dt,
        drag: env.drag,
        encoder_layers: 2,
        layers: &shapes,
    };
    let mut blob = vec![0u8; onboard::encoded_len(&spec).map_err(|e| refuse(e.to_string()))?];
    onboard::encode(&spec, &values, &mut blob).map_err(|e| refuse(e.to_string()))?;
    Ok(blob)
}

/// The blob of a checkpoint's actor.
///
/// # Errors
/// As [`Checkpoint::model`] and [`actor_blob`]; a residual policy (docs/scenario.md §3.3) is
/// refused, since its logits need the heuristic prior, which the on-board actor does not
/// compute.
pub fn checkpoint_blob(ck: &Checkpoint) -> Result<Vec<u8>> {
    if ck.config.warm_start.prior().is_some() {
        return Err(Error::Checkpoint(
            "cannot export the actor: it refines the heuristic (warm_start = residual), whose \
             prior needs the swarm's state, and the on-board actor computes the network alone"
                .into(),
        ));
    }
    actor_blob(&ck.model()?, &ck.params, &ck.config.env)
}

/// The C header (`actor.h`) of a blob.
///
/// # Errors
/// [`Error::Checkpoint`] if the blob is not valid.
pub fn c_header(blob: &[u8]) -> Result<String> {
    Ok(header_text(&read(blob)?))
}

fn read(blob: &[u8]) -> Result<onboard::Actor<'_>> {
    onboard::Actor::new(blob).map_err(|e| Error::Checkpoint(format!("invalid actor blob: {e}")))
}

fn header_text(actor: &onboard::Actor<'_>) -> String {
    let mut text = String::new();
    onboard::write_c_header(actor, &mut text).expect("writing to a String cannot fail");
    text
}

/// What [`export`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct Exported {
    /// The checkpoint read.
    pub checkpoint: PathBuf,
    /// Its architecture's name.
    pub arch: String,
    /// Its iteration.
    pub iteration: u64,
    /// The blob written.
    pub blob: PathBuf,
    /// The C header written.
    pub header: PathBuf,
    /// Bytes of the blob.
    pub bytes: usize,
    /// Weights and biases in the blob.
    pub values: usize,
    /// The blob's checksum.
    pub checksum: u64,
    /// The safety layer the policy expects on board (recorded in the blob).
    pub safety: Safety,
}

/// Reads the checkpoint at `source` (a `checkpoint.bin`, or a run directory holding one) and
/// writes its actor as `out/actor.bin` and `out/actor.h`, creating `out` if needed.
///
/// After a kill at any instant, `out` holds the old pair, `actor.bin` alone (old or new) or
/// the new pair, never a blob beside another blob's header: both files are built in memory and
/// checked, then written with [`fsutil::write_pair_atomic`] (temp files, the old header
/// removed, then the renames). The temp files a killed export left in `out` are removed first
/// (one export at a time writes a folder). The header also names the blob's size and checksum
/// (`SBPPO_ACTOR_BLOB_BYTES`, `SBPPO_ACTOR_CHECKSUM`), which flight code can compare with the
/// blob it loads.
///
/// # Errors
/// The checkpoint's read or validation error, an export error (see [`actor_blob`]), or the I/O
/// error of `out`.
pub fn export(source: &Path, out: &Path) -> Result<Exported> {
    let path = if source.is_dir() {
        RunFiles::new(source).checkpoint()
    } else {
        source.to_path_buf()
    };
    let ck: Checkpoint = checkpoint::load(&path)?;
    let blob = checkpoint_blob(&ck)?;
    let actor = read(&blob)?;
    let header = header_text(&actor);
    let (values, checksum) = (actor.header().data_len, actor.header().checksum);
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    fsutil::remove_stale_temps(out, Some(&[BLOB_FILE, HEADER_FILE]))?;
    let (blob_path, header_path) = (out.join(BLOB_FILE), out.join(HEADER_FILE));
    fsutil::write_pair_atomic((&blob_path, &blob), (&header_path, header.as_bytes()))?;
    Ok(Exported {
        checkpoint: path,
        arch: ck.config.arch.to_string(),
        iteration: ck.iteration,
        blob: blob_path,
        header: header_path,
        bytes: blob.len(),
        values,
        checksum,
        safety: safety_of(&ck.config.env),
    })
}
