//! Hand-written neural networks for Shared Backbone PPO (SPEC 2 and 3), on faer matrices.
//!
//! # Scalar type
//! Everything is generic over [`Scalar`], a small trait on top of faer 0.24's
//! [`faer::traits::RealField`] (what `faer::linalg::matmul::matmul` needs), implemented for
//! `f32` and `f64`. Training runs in `f32`; the finite-difference gradient checks run the very
//! same code in `f64`. [`Params::cast`] / [`cast_slice`] convert between the two.
//!
//! # Layout convention
//! Activations are feature-major, column-major `(features x batch)` matrices: column `j` is
//! sample `j`. A batch of `T` time steps of `n` agents has `B = T n` columns ordered
//! step-major (column `t n + i` is agent `i` at step `t`). Observations arrive as a flat
//! sample-major slice, which is exactly a column-major `(obs_dim x B)` matrix; adjacency arrives
//! as `T n n` values, step `t`'s `(i, j)` entry at `t n n + i n + j`. A `Linear(in, out)` weight
//! is stored `(out x in)` column-major inside the flat parameter buffer, so `Y = W X + b`.
//!
//! # Parameters, gradients, routing
//! [`ParamLayout`] names every tensor (`actor.enc.0.weight`, ...) with its shape, offset and
//! [`Owner`]. Parameters are one flat [`Params`]; a backward pass fills two [`Grads`] of the
//! same layout, one per loss branch. [`clip_and_combine`] clips each to its global norm over
//! the parameters it updates under a [`Routing`] and merges them into the optimiser's gradient.
//!
//! # Threads and determinism
//! A [`Model`] holds no weights and no batch state; every thread owns a [`Workspace`] and two
//! gradient buffers. Every product is `matmul(.., Par::Seq)`, element-wise passes use only IEEE
//! `+ - * /`, and all sums run in a fixed order, so the result of a chunk does not depend on the
//! number of threads. Summing chunk buffers in a fixed order (e.g. always two chunks, first +
//! second) gives bit-identical updates whatever the thread count.
//!
//! # Allocation
//! Workspaces grow to the largest batch seen and never shrink: after one forward/backward on
//! `B` columns, any forward/backward on at most `B` columns allocates nothing (faer's packing
//! memory is a per-thread buffer allocated on the thread's first large product).

pub mod adam;
pub mod bench;
pub mod graph;
pub mod heads;
pub mod init;
mod kernels;
pub mod layers;
pub mod loss;
pub mod model;
pub mod params;
pub mod scalar;

pub use adam::{Adam, AdamConfig};
pub use graph::{AggWs, GraphAggregator, mix_backward, mix_forward, mixing_matrices};
pub use heads::{N_ACTIONS, entropy, log_prob, log_softmax, logp_entropy_backward, sample};
pub use init::orthogonal;
pub use layers::{Act, Linear, Mlp, MlpInput, MlpWs, Relu, Tanh};
pub use loss::{LossConfig, PolicyStats, policy_loss, value_loss};
pub use model::{Arch, HIDDEN, Model, ModelConfig, Outputs, Workspace};
pub use params::{
    GradNorms, Grads, Owner, ParamLayout, Params, Routing, TensorInfo, TensorInit, cast_slice,
    clip_and_combine, clip_grad_norm, combine, grad_norm,
};
pub use scalar::Scalar;
