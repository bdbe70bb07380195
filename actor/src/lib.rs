//! # sbppo-actor: fly a trained sbppo policy on the UAV's own flight computer
//!
//! `#![no_std]`, no dependencies, no allocation: the smallest runtime for the policies that the
//! [sbppo](../sbppo/index.html) library trains. `sbppo export` writes a trained checkpoint's
//! actor (the encoder or graph aggregator and the actor head; no critic, no optimiser state) as
//! a flat little-endian blob ([`blob`] describes the format) plus a C header
//! ([`write_c_header`]). This crate:
//!
//! - validates a blob ([`Actor::new`]): every length and offset is checked, and a truncated,
//!   foreign or corrupted blob is a [`BlobError`], never a panic or an out-of-bounds read;
//! - computes the observation from the UAV's own sensor data ([`ObsLayout::write`]), as the
//!   simulator does;
//! - computes logits and the greedy action, for one UAV ([`Actor::encode`], then
//!   [`Actor::act`]) or for a whole swarm step ([`Actor::swarm_step`]), into caller buffers;
//! - runs the connectivity safety layer the policy was trained with ([`safety`]: the shield,
//!   the repair filter, the action masks v1 and v2), which the blob names
//!   ([`Header::safety`]), as a swarm-level function, with the library's bits.
//!
//! # Same bits as the training library
//! The training library computes its layers with faer's matrix products, which for these sizes
//! (every inner dimension at most 256) evaluate each output as one chain of hardware fused
//! multiply-adds over the inputs in order, its tanh in fused multiply-adds too, and its mixing
//! weights with plain IEEE arithmetic. This crate does exactly the same operations in the same
//! order (a software FMA where the CPU has none, see [`math::fma`]), so on the same inputs its
//! logits are identical to the library's forward pass, not merely close: the `sbppo` test
//! suite checks it on thousands of recorded states for all six architectures. A plain
//! `a * b + c` loop would round twice per term and differ in the last bits (in about three
//! quarters of the logits, by up to 5e-7 relative). On a CPU without FMA it is the library's
//! products that round twice, and the two agree to about that much instead.
//!
//! # One UAV, with its neighbours over the radio
//! For `mlp-*` a UAV acts from its own observation alone. For `gcn-*` the actor mixes the
//! encodings of the UAV and its neighbours, so one step takes two radio exchanges:
//! 1. every UAV broadcasts its id, position (and velocity, for the ground station); each one
//!    then knows its neighbours (those within comm range), hence its degree `1 + neighbours`,
//!    and writes its observation ([`ObsLayout::write`]) and encoding `h` ([`Actor::encode`]);
//! 2. every UAV broadcasts `(id, degree, h)` ([`Neighbour`], [`Header::hidden`] floats: 512
//!    bytes at paper size); each one then calls [`Actor::act`] with the messages it heard.
//!
//! ```
//! use sbppo_actor::{Accel, Activation, Actor, Arch, LayerShape, Neighbour, ObsLayout, Own, Peer, Spec};
//! use sbppo_actor::safety::{ActionMask, Connectivity, Safety};
//!
//! // A tiny gcn-shared actor (the real ones come from `sbppo export`).
//! let obs = ObsLayout { n_agents: 3, position_bits: 4, sensed_terminals: 2, uav_slots: 2,
//!                       map_size: 100.0, v_max: 2.0, sensing_radius: 19.0, comm_range: 30.0 };
//! let d = obs.obs_dim();
//! let layers = [
//!     LayerShape { inputs: d, outputs: 8, activation: Activation::Tanh },
//!     LayerShape { inputs: 8, outputs: 17, activation: Activation::Identity },
//! ];
//! let safety = Safety { connectivity: Connectivity::Shield, action_mask: ActionMask::Off };
//! let spec = Spec { arch: Arch::GcnShared, alpha: 0.5, obs, accel: Accel { low: 0.5, high: 1.0 },
//!                   safety, dt: 1.0, drag: 0.8, encoder_layers: 1, layers: &layers };
//! let values: Vec<f32> = (0..d * 8 + 8 + 8 * 17 + 17).map(|k| ((k * 37 % 101) as f32 - 50.0) / 500.0).collect();
//! let mut blob = vec![0u8; sbppo_actor::encoded_len(&spec).unwrap()];
//! sbppo_actor::encode(&spec, &values, &mut blob).unwrap();
//!
//! // On board: validate once, then act every step without allocating.
//! let actor = Actor::new(&blob).unwrap();
//! let layout = actor.header().obs;
//! let me = Own { id: 1, pos: [40.0, 50.0], vel: [0.5, 0.0] };
//! let terminals = [[45.0, 52.0], [70.0, 70.0]];
//! let heard = [Peer { id: 0, pos: [20.0, 50.0] }];
//! let mut o = vec![0f32; d];
//! layout.write(&me, &terminals, &heard, &mut o).unwrap();
//! let mut scratch = vec![0f32; actor.scratch_len()];
//! let mut h = vec![0f32; actor.header().hidden()];
//! actor.encode(&o, &mut h, &mut scratch).unwrap();
//! // ... broadcast (1, degree 2, h); hear UAV 0's message:
//! let h0 = vec![0.1f32; actor.header().hidden()];
//! let mut logits = [0f32; 17];
//! let action = actor
//!     .act(1, &h, &[Neighbour { id: 0, degree: 2, h: &h0 }], &mut scratch, &mut logits)
//!     .unwrap();
//! let [ax, ay] = actor.acceleration(action).unwrap(); // to the autopilot
//! assert!(action < 17 && ax.abs() <= 1.0 && ay.abs() <= 1.0);
//! ```

#![no_std]
#![deny(missing_docs, unsafe_op_in_unsafe_fn)]

#[cfg(test)]
extern crate std;

mod actor;
pub mod blob;
mod c_header;
pub mod kernel;
pub mod math;
pub mod obs;
pub mod safety;

pub use actor::{ActError, Actor, Neighbour};
pub use blob::{Activation, Arch, BlobError, Dense, Header, LayerShape, Spec, encode, encoded_len};
pub use c_header::write_c_header;
pub use kernel::Kernel;
pub use obs::{Accel, ObsError, ObsLayout, Own, Peer};
pub use safety::{Dynamics, Safety, SafetyError};
