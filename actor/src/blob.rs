//! The actor blob: what `sbppo export` writes and [`crate::Actor::new`] reads.
//!
//! One little-endian byte string, `header | data | checksum`:
//!
//! | offset | type | field |
//! |---|---|---|
//! | 0 | `[u8; 8]` | magic `SBPPOACT` ([`MAGIC`]) |
//! | 8 | u32 | format version ([`VERSION`]) |
//! | 12 | u32 | header length in bytes = offset of the data (a multiple of 16) |
//! | 16 | u32 | data length in `f32` values |
//! | 20 | u32 | architecture code ([`Arch::code`]) |
//! | 24 | u32 | agents `n` |
//! | 28 | u32 | observation length |
//! | 32 | u32 | actions |
//! | 36 | u32 | dense layers `L` (at most [`MAX_LAYERS`]) |
//! | 40 | u32 | encoder layers `E`: layers `0..E` turn an observation into its encoding `h` |
//! | 44 | u32 | 1 if the encodings are mixed over the adjacency after layer `E - 1`, else 0 |
//! | 48 | f64 | the aggregator's self weight `alpha` |
//! | 56 | u32 x 4 | observation layout: position bits, sensed-terminal slots, neighbour slots, 0 |
//! | 72 | f64 x 6 | map size, `v_max`, sensing radius, comm range, low and high acceleration |
//! | 120 | u32 | connectivity mode the policy was trained with ([`Connectivity::code`]: 0 none, 1 penalty, 2 shield, 3 repair) |
//! | 124 | u32 | action mask it was trained under ([`ActionMask::code`]: 0 off, 1 v1, 2 v2) |
//! | 128 | f64 x 2 | time step `dt`, drag |
//! | 144 | 5 x u32 per layer | inputs, outputs, activation (0 identity, 1 tanh), weight offset, bias offset |
//!
//! The header is zero-padded to its length. The four fields at 120 to 143 name the safety layer
//! the policy expects on board ([`crate::safety`]) and the dynamics constants it needs beyond the
//! observation's; they came with format version 2. A version-1 blob (what earlier exports
//! wrote) has none of them, and its layer table starts at offset 120 ([`FIXED_HEADER_V1`]): it
//! still reads, with [`Header::safety`] `None` (unknown) and `dt` and drag the library's
//! defaults, 1 and 0.8 ([`DEFAULT_DT`], [`DEFAULT_DRAG`]). The data holds every layer's weight, an
//! `outputs x inputs` column-major matrix (entry `(o, i)` at `weight + o + i outputs`), then its
//! bias, layer after layer with no gap; offsets count `f32` values from the start of the data.
//! The last 8 bytes are the 64-bit FNV-1a hash of everything before them: enough to catch
//! accidental corruption, not an authenticity check.
//!
//! The network a blob describes: `y = act(W x + b)` layer after layer; the output of layer
//! `E - 1` is the UAV's encoding `h`; for the graph architectures the encodings of a UAV and its
//! neighbours are mixed, `h'_i = sum_j P_ij h_j` with
//! `P = alpha I + (1 - alpha) D^-1/2 A D^-1/2` (`D_ii` = degree with the self loop), before the
//! remaining layers; the last layer's outputs are the logits.

use crate::obs::{Accel, ObsLayout};
use crate::safety::{ActionMask, Connectivity, Dynamics, Safety};
use core::fmt;

/// The first 8 bytes of every actor blob.
pub const MAGIC: [u8; 8] = *b"SBPPOACT";
/// The format version this build writes (it reads this one and version 1).
pub const VERSION: u32 = 2;
/// Bytes of the header before the layer table.
pub const FIXED_HEADER: usize = 144;
/// Bytes of the header before the layer table in a version-1 blob.
pub const FIXED_HEADER_V1: usize = 120;
/// The time step a version-1 blob reads with (the library's default; it did not record one).
pub const DEFAULT_DT: f64 = 1.0;
/// The drag a version-1 blob reads with (the library's default; it did not record one).
pub const DEFAULT_DRAG: f64 = 0.8;
/// Bytes per layer-table entry.
pub const LAYER_ENTRY: usize = 20;
/// The header length is rounded up to a multiple of this, so that the data is 16-byte aligned
/// whenever the blob is.
pub const HEADER_ALIGN: usize = 16;
/// Bytes of the trailing checksum.
pub const TRAILER: usize = 8;
/// Most dense layers a blob may hold.
pub const MAX_LAYERS: usize = 8;
/// Most agents a blob may describe (the scenario's own bound).
pub const MAX_AGENTS: usize = 4096;
/// Widest layer a blob may hold (inputs or outputs).
pub const MAX_WIDTH: usize = 16_384;
/// Most actions a blob may hold.
pub const MAX_ACTIONS: usize = 256;
/// Most bits per axis of the position code.
pub const MAX_POSITION_BITS: usize = 32;
/// Most sensed-terminal slots.
pub const MAX_TERMINAL_SLOTS: usize = 4096;

/// Byte offsets of the header fields (see the module table).
pub mod field {
    /// `[u8; 8]` magic.
    pub const MAGIC: usize = 0;
    /// u32 format version.
    pub const VERSION: usize = 8;
    /// u32 header length in bytes.
    pub const HEADER_LEN: usize = 12;
    /// u32 data length in `f32` values.
    pub const DATA_LEN: usize = 16;
    /// u32 architecture code.
    pub const ARCH: usize = 20;
    /// u32 agents.
    pub const N_AGENTS: usize = 24;
    /// u32 observation length.
    pub const OBS_DIM: usize = 28;
    /// u32 actions.
    pub const N_ACTIONS: usize = 32;
    /// u32 dense layers.
    pub const N_LAYERS: usize = 36;
    /// u32 encoder layers.
    pub const ENCODER_LAYERS: usize = 40;
    /// u32 graph mixing flag.
    pub const GRAPH: usize = 44;
    /// f64 alpha.
    pub const ALPHA: usize = 48;
    /// u32 bits per axis of the position code.
    pub const POSITION_BITS: usize = 56;
    /// u32 sensed-terminal slots.
    pub const SENSED_TERMINALS: usize = 60;
    /// u32 neighbour slots.
    pub const UAV_SLOTS: usize = 64;
    /// u32, always 0.
    pub const RESERVED: usize = 68;
    /// f64 map side.
    pub const MAP_SIZE: usize = 72;
    /// f64 speed limit.
    pub const V_MAX: usize = 80;
    /// f64 sensing radius.
    pub const SENSING_RADIUS: usize = 88;
    /// f64 communication range.
    pub const COMM_RANGE: usize = 96;
    /// f64 low acceleration magnitude.
    pub const ACCEL_LOW: usize = 104;
    /// f64 high acceleration magnitude.
    pub const ACCEL_HIGH: usize = 112;
    /// u32 connectivity mode (version 2).
    pub const CONNECTIVITY: usize = 120;
    /// u32 action mask (version 2).
    pub const ACTION_MASK: usize = 124;
    /// f64 time step (version 2).
    pub const DT: usize = 128;
    /// f64 drag (version 2).
    pub const DRAG: usize = 136;
    /// The layer table.
    pub const LAYERS: usize = 144;
    /// The layer table of a version-1 blob.
    pub const LAYERS_V1: usize = 120;
}

/// The six architectures of the training library (`sbppo::nn::Arch`), by the same names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Arch {
    /// Actor `Encoder_a(own obs)`.
    MlpIndividual,
    /// Actor `Encoder_a(own obs)` (the critic, not exported, reads the global state).
    MlpGlobal,
    /// The encoder shared with the critic.
    MlpShared,
    /// Actor `Aggregator_a(obs, A)`.
    GcnIndividual,
    /// Actor `Aggregator_a(obs, A)` (global critic, not exported).
    GcnGlobal,
    /// The aggregator shared with the critic (the paper's method).
    GcnShared,
}

impl Arch {
    /// Every architecture, in code order.
    pub const ALL: [Arch; 6] = [
        Arch::MlpIndividual,
        Arch::MlpGlobal,
        Arch::MlpShared,
        Arch::GcnIndividual,
        Arch::GcnGlobal,
        Arch::GcnShared,
    ];

    /// The training library's name (`mlp-individual`, ...).
    pub fn name(self) -> &'static str {
        match self {
            Arch::MlpIndividual => "mlp-individual",
            Arch::MlpGlobal => "mlp-global",
            Arch::MlpShared => "mlp-shared",
            Arch::GcnIndividual => "gcn-individual",
            Arch::GcnGlobal => "gcn-global",
            Arch::GcnShared => "gcn-shared",
        }
    }

    /// The architecture called `name`.
    pub fn from_name(name: &str) -> Option<Arch> {
        Arch::ALL.into_iter().find(|a| a.name() == name)
    }

    /// The code stored in a blob (the position in [`Arch::ALL`]).
    pub fn code(self) -> u32 {
        self as u32
    }

    /// The architecture of a stored code.
    pub fn from_code(code: u32) -> Option<Arch> {
        Arch::ALL.get(code as usize).copied()
    }

    /// Whether the actor mixes the encodings of neighbours (the `gcn-*` architectures).
    pub fn uses_graph(self) -> bool {
        matches!(
            self,
            Arch::GcnIndividual | Arch::GcnGlobal | Arch::GcnShared
        )
    }
}

impl fmt::Display for Arch {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The activation after a dense layer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activation {
    /// None (the logits layer).
    Identity,
    /// The training library's `f32` tanh ([`crate::math::tanh`]).
    Tanh,
}

impl Activation {
    /// The code stored in a blob.
    pub fn code(self) -> u32 {
        match self {
            Activation::Identity => 0,
            Activation::Tanh => 1,
        }
    }

    fn from_code(code: u32) -> Option<Activation> {
        match code {
            0 => Some(Activation::Identity),
            1 => Some(Activation::Tanh),
            _ => None,
        }
    }
}

/// The shape of one dense layer `y = act(W x + b)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LayerShape {
    /// Inputs (columns of `W`).
    pub inputs: usize,
    /// Outputs (rows of `W`, length of `b`).
    pub outputs: usize,
    /// The activation.
    pub activation: Activation,
}

impl LayerShape {
    /// `inputs outputs + outputs` values, or `None` on overflow.
    fn values(&self) -> Option<usize> {
        self.inputs
            .checked_mul(self.outputs)?
            .checked_add(self.outputs)
    }
}

/// A dense layer of a validated blob: its shape and where its tensors are in the data.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Dense {
    /// The shape.
    pub shape: LayerShape,
    /// Offset of `W` in the data, in `f32` values.
    pub weight: usize,
    /// Offset of `b` in the data, in `f32` values.
    pub bias: usize,
}

const NO_LAYER: Dense = Dense {
    shape: LayerShape {
        inputs: 0,
        outputs: 0,
        activation: Activation::Identity,
    },
    weight: 0,
    bias: 0,
};

/// Everything a blob describes except the numbers: what [`encode`] writes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spec<'s> {
    /// The architecture.
    pub arch: Arch,
    /// The aggregator's self weight (stored for every architecture, used by `gcn-*`).
    pub alpha: f64,
    /// The observation layout (its `n_agents` is the swarm size).
    pub obs: ObsLayout,
    /// The acceleration magnitudes of the actions.
    pub accel: Accel,
    /// The safety layer the policy was trained with.
    pub safety: Safety,
    /// The time step of the dynamics.
    pub dt: f64,
    /// The drag of the dynamics (`v' = drag v + a dt`).
    pub drag: f64,
    /// Layers `0..encoder_layers` compute the encoding.
    pub encoder_layers: usize,
    /// The dense layers, input first.
    pub layers: &'s [LayerShape],
}

/// A blob's header, validated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Header {
    /// The architecture.
    pub arch: Arch,
    /// The aggregator's self weight.
    pub alpha: f64,
    /// The observation layout.
    pub obs: ObsLayout,
    /// The acceleration magnitudes of the actions.
    pub accel: Accel,
    /// The format version read (1 or [`VERSION`]).
    pub version: u32,
    /// The safety layer the policy was trained with, and expects on board; `None` for a
    /// version-1 blob, which did not record it.
    pub safety: Option<Safety>,
    /// The time step of the dynamics ([`DEFAULT_DT`] for a version-1 blob).
    pub dt: f64,
    /// The drag of the dynamics ([`DEFAULT_DRAG`] for a version-1 blob).
    pub drag: f64,
    /// Layers `0..encoder_layers` compute the encoding.
    pub encoder_layers: usize,
    /// Bytes before the data.
    pub header_len: usize,
    /// `f32` values in the data.
    pub data_len: usize,
    /// The stored checksum (64-bit FNV-1a of header and data).
    pub checksum: u64,
    layers: [Dense; MAX_LAYERS],
    n_layers: usize,
}

impl Header {
    /// The dense layers, input first.
    pub fn layers(&self) -> &[Dense] {
        &self.layers[..self.n_layers]
    }

    /// Agents in the swarm.
    pub fn n_agents(&self) -> usize {
        self.obs.n_agents
    }

    /// Length of one observation (the first layer's inputs).
    pub fn obs_dim(&self) -> usize {
        self.layers[0].shape.inputs
    }

    /// Actions (the last layer's outputs).
    pub fn n_actions(&self) -> usize {
        self.layers[self.n_layers - 1].shape.outputs
    }

    /// Length of an encoding `h`, what a UAV sends its neighbours (graph architectures).
    pub fn hidden(&self) -> usize {
        self.layers[self.encoder_layers - 1].shape.outputs
    }

    /// The widest layer output.
    pub fn max_width(&self) -> usize {
        self.layers()
            .iter()
            .map(|l| l.shape.outputs)
            .max()
            .unwrap_or(0)
    }

    /// Whether encodings are mixed over the adjacency.
    pub fn uses_graph(&self) -> bool {
        self.arch.uses_graph()
    }

    /// Length of the whole blob in bytes.
    pub fn blob_len(&self) -> usize {
        self.header_len + 4 * self.data_len + TRAILER
    }

    /// The physics the safety layers need ([`crate::safety`]): the map, comm range, speed
    /// limit and accelerations of the observation layout, with the blob's `dt` and drag.
    pub fn dynamics(&self) -> Dynamics {
        Dynamics {
            map_size: self.obs.map_size,
            comm_range: self.obs.comm_range,
            dt: self.dt,
            drag: self.drag,
            v_max: self.obs.v_max,
            accel: self.accel,
        }
    }
}

/// Why a blob (or a [`Spec`] to encode) is refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BlobError {
    /// The bytes do not start with [`MAGIC`]: not an actor blob.
    NotABlob,
    /// A format version this build does not read.
    Version {
        /// The stored version.
        found: u32,
    },
    /// Fewer bytes than the header says the blob has.
    Truncated {
        /// Bytes present.
        len: usize,
        /// Bytes needed.
        need: u64,
    },
    /// Bytes after the checksum.
    TrailingBytes {
        /// How many.
        extra: u64,
    },
    /// The checksum does not match the content.
    Checksum,
    /// A header field holds an impossible value.
    Field {
        /// The field's name.
        name: &'static str,
    },
    /// A layer-table entry holds an impossible value.
    Layer {
        /// The layer's index.
        index: usize,
        /// What is wrong.
        what: &'static str,
    },
    /// A weight or bias is NaN or infinite.
    NonFinite {
        /// Its index in the data.
        index: usize,
    },
    /// [`encode`] was given a different number of values than the layers need.
    DataLength {
        /// Values the layers need.
        expected: usize,
        /// Values given.
        found: usize,
    },
    /// [`encode`] was given a buffer shorter than the blob.
    BufferTooSmall {
        /// Bytes needed.
        need: usize,
    },
}

impl fmt::Display for BlobError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            BlobError::NotABlob => write!(f, "not an sbppo actor blob (no SBPPOACT tag)"),
            BlobError::Version { found } => write!(
                f,
                "format version {found}, this build reads versions 1 to {VERSION}"
            ),
            BlobError::Truncated { len, need } => write!(f, "truncated: {len} of {need} bytes"),
            BlobError::TrailingBytes { extra } => {
                write!(f, "{extra} trailing bytes after the checksum")
            }
            BlobError::Checksum => write!(f, "corrupted: checksum mismatch"),
            BlobError::Field { name } => write!(f, "invalid header field `{name}`"),
            BlobError::Layer { index, what } => write!(f, "layer {index}: {what}"),
            BlobError::NonFinite { index } => write!(f, "value {index} of the data is not finite"),
            BlobError::DataLength { expected, found } => {
                write!(f, "the layers need {expected} values, {found} given")
            }
            BlobError::BufferTooSmall { need } => {
                write!(f, "the output buffer must hold {need} bytes")
            }
        }
    }
}

impl core::error::Error for BlobError {}

/// 64-bit FNV-1a of `bytes` (the blob checksum).
pub fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

/// The header length of a blob with `n_layers` layers whose table starts at `fixed`.
fn header_len(fixed: usize, n_layers: usize) -> Option<usize> {
    let raw = n_layers.checked_mul(LAYER_ENTRY)?.checked_add(fixed)?;
    raw.checked_next_multiple_of(HEADER_ALIGN)
}

/// `f32` values of the data of `layers`.
fn data_len(layers: &[LayerShape]) -> Option<usize> {
    layers
        .iter()
        .try_fold(0usize, |acc, l| acc.checked_add(l.values()?))
}

/// `(header bytes, data values, blob bytes)` of a blob with these layers.
fn sizes(layers: &[LayerShape]) -> Result<(usize, usize, usize), BlobError> {
    let too_big = BlobError::Field { name: "n_layers" };
    if layers.len() > MAX_LAYERS {
        return Err(too_big);
    }
    let head = header_len(FIXED_HEADER, layers.len()).ok_or(too_big)?;
    let values = data_len(layers).ok_or(too_big)?;
    let total = values
        .checked_mul(4)
        .and_then(|b| b.checked_add(head))
        .and_then(|b| b.checked_add(TRAILER))
        .ok_or(too_big)?;
    Ok((head, values, total))
}

/// The blob length [`encode`] writes for `spec`.
///
/// # Errors
/// [`BlobError::Field`] if the sizes overflow or there are more than [`MAX_LAYERS`] layers.
pub fn encoded_len(spec: &Spec<'_>) -> Result<usize, BlobError> {
    sizes(spec.layers).map(|s| s.2)
}

/// Writes the blob of `spec` with the layers' values `data` (each layer's weight then bias, in
/// layer order) into the start of `out`, and returns its length. The written bytes are then read
/// back with the same checks as [`crate::Actor::new`], so `encode` never produces a blob that
/// the reader refuses.
///
/// # Errors
/// [`BlobError::DataLength`] or [`BlobError::BufferTooSmall`] for mismatched slices, and any
/// error the reader raises on the result (an invalid spec or a non-finite value).
pub fn encode(spec: &Spec<'_>, data: &[f32], out: &mut [u8]) -> Result<usize, BlobError> {
    let (head, expected, len) = sizes(spec.layers)?;
    if data.len() != expected {
        return Err(BlobError::DataLength {
            expected,
            found: data.len(),
        });
    }
    if out.len() < len {
        return Err(BlobError::BufferTooSmall { need: len });
    }
    let out = &mut out[..len];
    out[..head].fill(0);
    let u32_of =
        |name: &'static str, v: usize| u32::try_from(v).map_err(|_| BlobError::Field { name });
    let last = spec.layers.last().map_or(0, |l| l.outputs);
    out[field::MAGIC..field::MAGIC + 8].copy_from_slice(&MAGIC);
    let words: [(usize, u32); 16] = [
        (field::VERSION, VERSION),
        (field::HEADER_LEN, u32_of("header_len", head)?),
        (field::DATA_LEN, u32_of("data_len", data.len())?),
        (field::ARCH, spec.arch.code()),
        (field::N_AGENTS, u32_of("n_agents", spec.obs.n_agents)?),
        (field::OBS_DIM, u32_of("obs_dim", spec.obs.obs_dim())?),
        (field::N_ACTIONS, u32_of("n_actions", last)?),
        (field::N_LAYERS, u32_of("n_layers", spec.layers.len())?),
        (
            field::ENCODER_LAYERS,
            u32_of("encoder_layers", spec.encoder_layers)?,
        ),
        (field::GRAPH, u32::from(spec.arch.uses_graph())),
        (
            field::POSITION_BITS,
            u32_of("position_bits", spec.obs.position_bits)?,
        ),
        (
            field::SENSED_TERMINALS,
            u32_of("sensed_terminals", spec.obs.sensed_terminals)?,
        ),
        (field::UAV_SLOTS, u32_of("uav_slots", spec.obs.uav_slots)?),
        (field::RESERVED, 0),
        (field::CONNECTIVITY, spec.safety.connectivity.code()),
        (field::ACTION_MASK, spec.safety.action_mask.code()),
    ];
    for (at, v) in words {
        out[at..at + 4].copy_from_slice(&v.to_le_bytes());
    }
    let floats = [
        (field::ALPHA, spec.alpha),
        (field::MAP_SIZE, spec.obs.map_size),
        (field::V_MAX, spec.obs.v_max),
        (field::SENSING_RADIUS, spec.obs.sensing_radius),
        (field::COMM_RANGE, spec.obs.comm_range),
        (field::ACCEL_LOW, spec.accel.low),
        (field::ACCEL_HIGH, spec.accel.high),
        (field::DT, spec.dt),
        (field::DRAG, spec.drag),
    ];
    for (at, v) in floats {
        out[at..at + 8].copy_from_slice(&v.to_le_bytes());
    }
    let mut offset = 0usize;
    for (l, shape) in spec.layers.iter().enumerate() {
        let at = field::LAYERS + l * LAYER_ENTRY;
        // No overflow: `sizes` added these up with checks.
        let weight = offset;
        let bias = weight + shape.inputs * shape.outputs;
        offset = bias + shape.outputs;
        let entry = [
            u32_of("layers", shape.inputs)?,
            u32_of("layers", shape.outputs)?,
            shape.activation.code(),
            u32_of("layers", weight)?,
            u32_of("layers", bias)?,
        ];
        for (k, v) in entry.iter().enumerate() {
            out[at + 4 * k..at + 4 * k + 4].copy_from_slice(&v.to_le_bytes());
        }
    }
    for (dst, v) in out[head..len - TRAILER].chunks_exact_mut(4).zip(data) {
        dst.copy_from_slice(&v.to_le_bytes());
    }
    let sum = fnv1a(&out[..len - TRAILER]);
    out[len - TRAILER..].copy_from_slice(&sum.to_le_bytes());
    parse(out)?;
    Ok(len)
}

/// The `N` bytes at `at`.
fn bytes_at<const N: usize>(b: &[u8], at: usize) -> Result<[u8; N], BlobError> {
    b.get(at..at + N)
        .and_then(|s| s.try_into().ok())
        .ok_or(BlobError::Truncated {
            len: b.len(),
            need: (at + N) as u64,
        })
}

fn u32_at(b: &[u8], at: usize) -> Result<u32, BlobError> {
    bytes_at(b, at).map(u32::from_le_bytes)
}

fn f64_at(b: &[u8], at: usize) -> Result<f64, BlobError> {
    bytes_at(b, at).map(f64::from_le_bytes)
}

/// A count field in `lo..=hi`.
fn count(
    b: &[u8],
    at: usize,
    name: &'static str,
    lo: usize,
    hi: usize,
) -> Result<usize, BlobError> {
    let v = u32_at(b, at)? as usize;
    if (lo..=hi).contains(&v) {
        Ok(v)
    } else {
        Err(BlobError::Field { name })
    }
}

/// A positive finite `f64` field.
fn positive(b: &[u8], at: usize, name: &'static str) -> Result<f64, BlobError> {
    let v = f64_at(b, at)?;
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(BlobError::Field { name })
    }
}

/// A finite `f64` field in `[0, hi]`.
fn bounded(b: &[u8], at: usize, name: &'static str, hi: f64) -> Result<f64, BlobError> {
    let v = f64_at(b, at)?;
    if (0.0..=hi).contains(&v) {
        Ok(v)
    } else {
        Err(BlobError::Field { name })
    }
}

/// The safety layer, `dt` and drag of a version-2 header; a mask needs a drag below 1, as in
/// the library.
fn safety_fields(b: &[u8]) -> Result<(Option<Safety>, f64, f64), BlobError> {
    let connectivity =
        Connectivity::from_code(u32_at(b, field::CONNECTIVITY)?).ok_or(BlobError::Field {
            name: "connectivity",
        })?;
    let action_mask =
        ActionMask::from_code(u32_at(b, field::ACTION_MASK)?).ok_or(BlobError::Field {
            name: "action_mask",
        })?;
    let dt = positive(b, field::DT, "dt")?;
    let drag = bounded(b, field::DRAG, "drag", 1.0)?;
    if action_mask != ActionMask::Off && drag >= 1.0 {
        return Err(BlobError::Field { name: "drag" });
    }
    let safety = Safety {
        connectivity,
        action_mask,
    };
    Ok((Some(safety), dt, drag))
}

/// Validates a whole blob: framing (magic, version, every length), checksum, then every
/// header field, the layer chain and offsets, and the finiteness of every value. Reads nothing
/// outside `blob`, whatever its bytes claim.
pub(crate) fn parse(blob: &[u8]) -> Result<Header, BlobError> {
    let tag = &blob[..blob.len().min(MAGIC.len())];
    if tag != &MAGIC[..tag.len()] {
        return Err(BlobError::NotABlob);
    }
    if blob.len() < FIXED_HEADER_V1 {
        return Err(BlobError::Truncated {
            len: blob.len(),
            need: FIXED_HEADER_V1 as u64,
        });
    }
    let version = u32_at(blob, field::VERSION)?;
    let layers_at = match version {
        1 => field::LAYERS_V1,
        VERSION => field::LAYERS,
        found => return Err(BlobError::Version { found }),
    };
    if blob.len() < layers_at {
        return Err(BlobError::Truncated {
            len: blob.len(),
            need: layers_at as u64,
        });
    }
    let n_layers = count(blob, field::N_LAYERS, "n_layers", 2, MAX_LAYERS)?;
    let head = u32_at(blob, field::HEADER_LEN)? as usize;
    if Some(head) != header_len(layers_at, n_layers) {
        return Err(BlobError::Field { name: "header_len" });
    }
    let data_len = u32_at(blob, field::DATA_LEN)? as usize;
    let total = head as u64 + 4 * data_len as u64 + TRAILER as u64;
    let len = blob.len() as u64;
    if len < total {
        return Err(BlobError::Truncated {
            len: blob.len(),
            need: total,
        });
    }
    if len > total {
        return Err(BlobError::TrailingBytes { extra: len - total });
    }
    let body = blob.len() - TRAILER;
    let checksum = u64::from_le_bytes(bytes_at(blob, body)?);
    if fnv1a(&blob[..body]) != checksum {
        return Err(BlobError::Checksum);
    }

    let arch =
        Arch::from_code(u32_at(blob, field::ARCH)?).ok_or(BlobError::Field { name: "arch" })?;
    if u32_at(blob, field::GRAPH)? != u32::from(arch.uses_graph()) {
        return Err(BlobError::Field { name: "graph" });
    }
    let n_agents = count(blob, field::N_AGENTS, "n_agents", 1, MAX_AGENTS)?;
    let obs = ObsLayout {
        n_agents,
        position_bits: count(
            blob,
            field::POSITION_BITS,
            "position_bits",
            0,
            MAX_POSITION_BITS,
        )?,
        sensed_terminals: count(
            blob,
            field::SENSED_TERMINALS,
            "sensed_terminals",
            0,
            MAX_TERMINAL_SLOTS,
        )?,
        uav_slots: count(blob, field::UAV_SLOTS, "uav_slots", 0, n_agents - 1)?,
        map_size: positive(blob, field::MAP_SIZE, "map_size")?,
        v_max: positive(blob, field::V_MAX, "v_max")?,
        sensing_radius: positive(blob, field::SENSING_RADIUS, "sensing_radius")?,
        comm_range: positive(blob, field::COMM_RANGE, "comm_range")?,
    };
    if u32_at(blob, field::RESERVED)? != 0 {
        return Err(BlobError::Field { name: "reserved" });
    }
    let accel = Accel {
        low: bounded(blob, field::ACCEL_LOW, "accel_low", f64::MAX)?,
        high: bounded(blob, field::ACCEL_HIGH, "accel_high", f64::MAX)?,
    };
    let alpha = bounded(blob, field::ALPHA, "alpha", 1.0)?;
    let (safety, dt, drag) = if version == 1 {
        (None, DEFAULT_DT, DEFAULT_DRAG)
    } else {
        safety_fields(blob)?
    };
    let encoder_layers = count(
        blob,
        field::ENCODER_LAYERS,
        "encoder_layers",
        1,
        n_layers - 1,
    )?;
    let obs_dim = count(blob, field::OBS_DIM, "obs_dim", 1, MAX_WIDTH)?;
    if obs_dim != obs.obs_dim() {
        return Err(BlobError::Field { name: "obs_dim" });
    }
    let n_actions = count(blob, field::N_ACTIONS, "n_actions", 1, MAX_ACTIONS)?;
    if blob[layers_at + n_layers * LAYER_ENTRY..head]
        .iter()
        .any(|&b| b != 0)
    {
        return Err(BlobError::Field { name: "padding" });
    }

    let mut layers = [NO_LAYER; MAX_LAYERS];
    let (mut offset, mut inputs) = (0usize, obs_dim);
    for (index, slot) in layers.iter_mut().enumerate().take(n_layers) {
        let at = layers_at + index * LAYER_ENTRY;
        let word = |k: usize| u32_at(blob, at + 4 * k).map(|v| v as usize);
        let bad = |what| BlobError::Layer { index, what };
        let shape = LayerShape {
            inputs: word(0)?,
            outputs: word(1)?,
            activation: Activation::from_code(word(2)? as u32).ok_or(bad("unknown activation"))?,
        };
        if shape.inputs != inputs {
            return Err(bad("inputs differ from the previous layer's outputs"));
        }
        if !(1..=MAX_WIDTH).contains(&shape.outputs) {
            return Err(bad("outputs out of range"));
        }
        let (weight, bias) = (word(3)?, word(4)?);
        // Both widths are at most MAX_WIDTH, so the product cannot overflow.
        let end = weight
            .checked_add(shape.inputs * shape.outputs)
            .and_then(|b| b.checked_add(shape.outputs));
        match end {
            Some(e) if weight == offset && bias.checked_add(shape.outputs) == Some(e) => offset = e,
            _ => return Err(bad("tensors not where the previous ones end")),
        }
        if offset > data_len {
            return Err(bad("tensors run past the data"));
        }
        inputs = shape.outputs;
        *slot = Dense {
            shape,
            weight,
            bias,
        };
    }
    if inputs != n_actions {
        return Err(BlobError::Field { name: "n_actions" });
    }
    if offset != data_len {
        return Err(BlobError::Field { name: "data_len" });
    }
    let data = &blob[head..body];
    if let Some(index) = data
        .as_chunks::<4>()
        .0
        .iter()
        .position(|c| !f32::from_le_bytes(*c).is_finite())
    {
        return Err(BlobError::NonFinite { index });
    }
    Ok(Header {
        arch,
        alpha,
        obs,
        accel,
        version,
        safety,
        dt,
        drag,
        encoder_layers,
        header_len: head,
        data_len,
        checksum,
        layers,
        n_layers,
    })
}
