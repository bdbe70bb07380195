//! `actor.h`: the shapes and offsets of one blob for C or C++ flight code, with the three
//! helpers that make a C forward pass give the library's bits.

use core::fmt::{self, Write};

use crate::Actor;
use crate::blob::{self, Activation, MAGIC, TRAILER, VERSION, field};
use crate::math::TANH_COEFFICIENTS;
use crate::safety::{ActionMask, Connectivity};

const FIELDS: [(&str, usize); 26] = [
    ("VERSION", field::VERSION),
    ("HEADER_LEN", field::HEADER_LEN),
    ("DATA_LEN", field::DATA_LEN),
    ("ARCH", field::ARCH),
    ("N_AGENTS", field::N_AGENTS),
    ("OBS_DIM", field::OBS_DIM),
    ("N_ACTIONS", field::N_ACTIONS),
    ("N_LAYERS", field::N_LAYERS),
    ("ENCODER_LAYERS", field::ENCODER_LAYERS),
    ("GRAPH", field::GRAPH),
    ("ALPHA", field::ALPHA),
    ("POSITION_BITS", field::POSITION_BITS),
    ("SENSED_TERMINALS", field::SENSED_TERMINALS),
    ("UAV_SLOTS", field::UAV_SLOTS),
    ("RESERVED", field::RESERVED),
    ("MAP_SIZE", field::MAP_SIZE),
    ("V_MAX", field::V_MAX),
    ("SENSING_RADIUS", field::SENSING_RADIUS),
    ("COMM_RANGE", field::COMM_RANGE),
    ("ACCEL_LOW", field::ACCEL_LOW),
    ("ACCEL_HIGH", field::ACCEL_HIGH),
    ("CONNECTIVITY", field::CONNECTIVITY),
    ("ACTION_MASK", field::ACTION_MASK),
    ("DT", field::DT),
    ("DRAG", field::DRAG),
    ("LAYERS", field::LAYERS),
];

const PRELUDE: &str = r#"
#ifndef SBPPO_ACTOR_H
#define SBPPO_ACTOR_H

#include <math.h>
#include <stddef.h>
#include <stdint.h>
"#;

const HELPERS: &str = r#"
/* 64-bit FNV-1a of the first SBPPO_ACTOR_CHECKSUM_OFFSET bytes must equal the last 8 bytes. */
static inline uint64_t sbppo_actor_fnv1a(const uint8_t *p, size_t n) {
    uint64_t h = 0xcbf29ce484222325ull;
    for (size_t i = 0; i < n; i++) {
        h ^= p[i];
        h *= 0x100000001b3ull;
    }
    return h;
}

/* The trained model's float tanh (Eigen's rational approximation, in fmaf as on FMA hardware). */
static inline float sbppo_actor_tanh(float x) {
    float c = x < -SBPPO_ACTOR_TANH_CLAMP ? -SBPPO_ACTOR_TANH_CLAMP
            : (x > SBPPO_ACTOR_TANH_CLAMP ? SBPPO_ACTOR_TANH_CLAMP : x);
    float x2 = c * c;
    float p = fmaf(x2, SBPPO_ACTOR_TANH_A13, SBPPO_ACTOR_TANH_A11);
    p = fmaf(x2, p, SBPPO_ACTOR_TANH_A9);
    p = fmaf(x2, p, SBPPO_ACTOR_TANH_A7);
    p = fmaf(x2, p, SBPPO_ACTOR_TANH_A5);
    p = fmaf(x2, p, SBPPO_ACTOR_TANH_A3);
    p = fmaf(x2, p, SBPPO_ACTOR_TANH_A1);
    p *= c;
    float q = fmaf(x2, SBPPO_ACTOR_TANH_B6, SBPPO_ACTOR_TANH_B4);
    q = fmaf(x2, q, SBPPO_ACTOR_TANH_B2);
    q = fmaf(x2, q, SBPPO_ACTOR_TANH_B0);
    return fabsf(x) < 4e-4f ? x : p / q;
}

/* One layer, y = act(W x + b); w and b point at the layer's offsets in the data. */
static inline void sbppo_actor_dense(const float *w, const float *b, const float *x, float *y,
                                     uint32_t inputs, uint32_t outputs, int act) {
    for (uint32_t o = 0; o < outputs; o++) {
        float s = 0.0f;
        for (uint32_t i = 0; i < inputs; i++) s = fmaf(w[o + (size_t)i * outputs], x[i], s);
        s = s + b[o];
        y[o] = act == SBPPO_ACTOR_ACT_TANH ? sbppo_actor_tanh(s) : s;
    }
}

/* P_ij of the aggregator for i == j (same = 1) or a linked pair; d = degree with the self loop. */
static inline float sbppo_actor_mix_weight(int same, uint32_t di, uint32_t dj) {
    double diag = same ? SBPPO_ACTOR_ALPHA : 0.0;
    return (float)(diag + (1.0 - SBPPO_ACTOR_ALPHA) * (1.0 / sqrt((double)di)) * (1.0 / sqrt((double)dj)));
}

#endif /* SBPPO_ACTOR_H */
"#;

/// The safety layer the policy expects, with the codes of both settings and the dynamics
/// constants the layers need beyond the observation's.
fn write_safety<W: Write>(h: &blob::Header, out: &mut W) -> fmt::Result {
    writeln!(
        out,
        "\n/* The safety layer the policy was trained with and expects on board (docs/onboard.md,\n \
         * \"Safety layer\"; sbppo_actor::safety runs it): the connectivity mode and the action mask,\n \
         * two independent settings; -1 where the blob (format version 1) does not say. */"
    )?;
    for c in Connectivity::ALL {
        let name = match c {
            Connectivity::None => "NONE",
            Connectivity::Penalty => "PENALTY",
            Connectivity::Shield => "SHIELD",
            Connectivity::Repair => "REPAIR",
        };
        writeln!(out, "#define SBPPO_ACTOR_CONNECTIVITY_{name} {}", c.code())?;
    }
    for m in ActionMask::ALL {
        let name = match m {
            ActionMask::Off => "OFF",
            ActionMask::V1 => "V1",
            ActionMask::V2 => "V2",
        };
        writeln!(out, "#define SBPPO_ACTOR_ACTION_MASK_{name} {}", m.code())?;
    }
    let (connectivity, mask) = match h.safety {
        Some(s) => (
            i64::from(s.connectivity.code()),
            i64::from(s.action_mask.code()),
        ),
        None => (-1, -1),
    };
    writeln!(out, "#define SBPPO_ACTOR_CONNECTIVITY ({connectivity})")?;
    writeln!(out, "#define SBPPO_ACTOR_ACTION_MASK ({mask})")?;
    match h.safety {
        Some(s) => writeln!(out, "#define SBPPO_ACTOR_SAFETY \"{s}\"")?,
        None => writeln!(out, "#define SBPPO_ACTOR_SAFETY \"unknown\"")?,
    }
    writeln!(out, "#define SBPPO_ACTOR_DT {:e}", h.dt)?;
    writeln!(out, "#define SBPPO_ACTOR_DRAG {:e}", h.drag)
}

/// Writes `actor.h` for the blob of `actor`: the header-field offsets, this blob's sizes,
/// checksum, architecture, observation layout, safety layer and dynamics constants, and
/// per-layer shapes and offsets, and the C
/// helpers `sbppo_actor_fnv1a`, `sbppo_actor_tanh`, `sbppo_actor_dense` and
/// `sbppo_actor_mix_weight`, whose arithmetic (`fmaf` chains, the same tanh, mixing weights in
/// `double`) reproduces the library's bits when compiled without `-ffast-math` and with
/// `-ffp-contract=off`.
///
/// # Errors
/// Only those of `out`.
pub fn write_c_header<W: Write>(actor: &Actor<'_>, out: &mut W) -> fmt::Result {
    let h = actor.header();
    let o = &h.obs;
    let blob_len = h.blob_len();
    writeln!(
        out,
        "/* actor.h: the layout of one actor blob, written by `sbppo export`; do not edit.\n \
         * Architecture {}, {} bytes, checksum 0x{:016x}.\n *",
        h.arch, blob_len, h.checksum
    )?;
    out.write_str(
        " * The blob is little-endian: a header of SBPPO_ACTOR_DATA_OFFSET bytes, the f32 data, then\n \
         * the 64-bit FNV-1a of both. On a little-endian target with the blob 4-byte aligned, the\n \
         * data can be used in place: (const float *)(blob + SBPPO_ACTOR_DATA_OFFSET).\n *\n \
         * Layer l computes y = act(W x + b), W outputs x inputs column-major (W[o + i outputs]).\n \
         * To give the trained model's bits, every sum is a chain of fmaf over the inputs in order,\n \
         * from 0 (sbppo_actor_dense). Layers 0 .. ENCODER_LAYERS-1 give the encoding h of an\n \
         * observation. If GRAPH is 1, UAV i then uses h'_i = sum of P_ij h_j over j = i and its\n \
         * neighbours in increasing id order (again an fmaf chain from 0, P_ij from\n \
         * sbppo_actor_mix_weight with the degrees d = 1 + neighbours), so it needs (id, degree, h)\n \
         * from each neighbour. The remaining layers turn h' (or h) into the logits; the greedy\n \
         * action is the first largest. Compile without -ffast-math and with -ffp-contract=off.\n */\n",
    )?;
    out.write_str(PRELUDE)?;
    writeln!(
        out,
        "\n#define SBPPO_ACTOR_MAGIC \"{}\"",
        core::str::from_utf8(&MAGIC).unwrap_or("")
    )?;
    writeln!(out, "#define SBPPO_ACTOR_VERSION {VERSION}u")?;
    writeln!(out, "#define SBPPO_ACTOR_BLOB_BYTES {blob_len}u")?;
    writeln!(out, "#define SBPPO_ACTOR_DATA_OFFSET {}u", h.header_len)?;
    writeln!(out, "#define SBPPO_ACTOR_DATA_FLOATS {}u", h.data_len)?;
    writeln!(
        out,
        "#define SBPPO_ACTOR_CHECKSUM_OFFSET {}u",
        blob_len - TRAILER
    )?;
    writeln!(out, "#define SBPPO_ACTOR_CHECKSUM 0x{:016x}ull", h.checksum)?;
    writeln!(
        out,
        "\n/* Byte offsets of the header fields: u32, except the doubles ALPHA, MAP_SIZE to ACCEL_HIGH, DT and DRAG. */"
    )?;
    for (name, at) in FIELDS {
        writeln!(out, "#define SBPPO_ACTOR_FIELD_{name} {at}u")?;
    }
    writeln!(
        out,
        "#define SBPPO_ACTOR_LAYER_ENTRY_BYTES {}u",
        blob::LAYER_ENTRY
    )?;
    writeln!(out, "\n/* This blob. */")?;
    writeln!(out, "#define SBPPO_ACTOR_ARCH \"{}\"", h.arch)?;
    writeln!(out, "#define SBPPO_ACTOR_ARCH_CODE {}u", h.arch.code())?;
    writeln!(
        out,
        "#define SBPPO_ACTOR_GRAPH {}",
        u8::from(h.uses_graph())
    )?;
    writeln!(out, "#define SBPPO_ACTOR_ALPHA {:e}", h.alpha)?;
    writeln!(out, "#define SBPPO_ACTOR_N_AGENTS {}u", h.n_agents())?;
    writeln!(out, "#define SBPPO_ACTOR_OBS_DIM {}u", h.obs_dim())?;
    writeln!(out, "#define SBPPO_ACTOR_N_ACTIONS {}u", h.n_actions())?;
    writeln!(out, "#define SBPPO_ACTOR_HIDDEN {}u", h.hidden())?;
    writeln!(out, "#define SBPPO_ACTOR_MAX_WIDTH {}u", h.max_width())?;
    writeln!(out, "#define SBPPO_ACTOR_N_LAYERS {}u", h.layers().len())?;
    writeln!(
        out,
        "#define SBPPO_ACTOR_ENCODER_LAYERS {}u",
        h.encoder_layers
    )?;
    writeln!(
        out,
        "#define SBPPO_ACTOR_SCRATCH_FLOATS {}u",
        actor.scratch_len()
    )?;
    writeln!(
        out,
        "#define SBPPO_ACTOR_SWARM_SCRATCH_FLOATS {}u",
        actor.swarm_scratch_len()
    )?;
    writeln!(
        out,
        "\n/* The observation (docs/scenario.md, section 1.6): its layout and where each part starts. */"
    )?;
    writeln!(
        out,
        "#define SBPPO_ACTOR_POSITION_BITS {}u",
        o.position_bits
    )?;
    writeln!(
        out,
        "#define SBPPO_ACTOR_SENSED_TERMINALS {}u",
        o.sensed_terminals
    )?;
    writeln!(out, "#define SBPPO_ACTOR_UAV_SLOTS {}u", o.uav_slots)?;
    let velocity = o.n_agents + 2 * o.position_bits;
    let starts = [
        ("ID", 0),
        ("POSITION", o.n_agents),
        ("VELOCITY", velocity),
        ("TERMINALS", velocity + 2),
        ("UAVS", velocity + 2 + 3 * o.sensed_terminals),
    ];
    for (name, at) in starts {
        writeln!(out, "#define SBPPO_ACTOR_OBS_{name} {at}u")?;
    }
    let reals = [
        ("MAP_SIZE", o.map_size),
        ("V_MAX", o.v_max),
        ("SENSING_RADIUS", o.sensing_radius),
        ("COMM_RANGE", o.comm_range),
        ("ACCEL_LOW", h.accel.low),
        ("ACCEL_HIGH", h.accel.high),
    ];
    for (name, v) in reals {
        writeln!(out, "#define SBPPO_ACTOR_{name} {v:e}")?;
    }
    write_safety(h, out)?;
    writeln!(
        out,
        "\n/* Layers: shapes, activation, and W and b offsets in floats from the data start. */"
    )?;
    writeln!(
        out,
        "#define SBPPO_ACTOR_ACT_IDENTITY {}",
        Activation::Identity.code()
    )?;
    writeln!(
        out,
        "#define SBPPO_ACTOR_ACT_TANH {}",
        Activation::Tanh.code()
    )?;
    for (l, d) in h.layers().iter().enumerate() {
        let act = match d.shape.activation {
            Activation::Identity => "SBPPO_ACTOR_ACT_IDENTITY",
            Activation::Tanh => "SBPPO_ACTOR_ACT_TANH",
        };
        writeln!(out, "#define SBPPO_ACTOR_L{l}_INPUTS {}u", d.shape.inputs)?;
        writeln!(out, "#define SBPPO_ACTOR_L{l}_OUTPUTS {}u", d.shape.outputs)?;
        writeln!(out, "#define SBPPO_ACTOR_L{l}_ACT {act}")?;
        writeln!(out, "#define SBPPO_ACTOR_L{l}_W {}u", d.weight)?;
        writeln!(out, "#define SBPPO_ACTOR_L{l}_B {}u", d.bias)?;
    }
    writeln!(out, "\n/* Coefficients of sbppo_actor_tanh. */")?;
    for (name, v) in TANH_COEFFICIENTS {
        writeln!(out, "#define SBPPO_ACTOR_TANH_{name} ({v:e}f)")?;
    }
    out.write_str(HELPERS)
}
