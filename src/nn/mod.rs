//! Hand-written neural networks for Shared Backbone PPO (docs/scenario.md §2 and §3), on faer
//! matrices.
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
//! # Parameters and gradients
//! [`ParamLayout`] names every tensor (`actor.enc.0.weight`, ...) with its shape, offset and
//! [`Owner`] (actor, critic or the shared backbone). Parameters are one flat [`Params`]; a
//! backward pass fills two [`Grads`] of the same layout, one per loss branch, and carries each
//! head's gradient into a shared backbone only where [`SharedReach`] asks for it. What the
//! branches update, and how they are clipped and combined, is PPO's business
//! (`sbppo::ppo::routing`); [`clip_grad_norm`] is the clipping primitive it uses.
//!
//! # Threads and determinism
//! A [`Model`] holds no weights and no batch state; every thread owns a [`Workspace`] and two
//! gradient buffers. Every product is `matmul(.., Par::Seq)`, element-wise passes use only IEEE
//! `+ - * /`, and all sums run in a fixed order, so the result of a chunk does not depend on the
//! number of threads. Summing chunk buffers in a fixed order gives bit-identical updates
//! whatever the thread count.
//!
//! # Allocation
//! Workspaces grow to the largest batch seen and never shrink: after one forward/backward on
//! `B` columns, any forward/backward on at most `B` columns allocates nothing (faer's packing
//! memory is a per-thread buffer allocated on the thread's first large product).
//!
//! # Example: one gradient step on a made-up loss
//! ```
//! use faer::MatRef;
//! use sbppo::nn::*;
//! use sbppo::rng::{Stream, stream};
//!
//! # fn main() -> sbppo::Result<()> {
//! let model = Model::new(ModelConfig::default())?; // gcn-shared, obs 95, 10 agents, alpha 0.5
//! let (n, d, k, steps) = (10, 95, N_ACTIONS, 2);
//! let b = steps * n;
//! let mut params: Params<f32> = model.init_params(&mut stream(42, Stream::Init));
//! let obs: Vec<f32> = (0..b * d).map(|i| ((i % 13) as f32 - 6.0) / 6.0).collect();
//! // Two steps of a ring: each UAV linked to itself and its two neighbours.
//! let adj: Vec<f32> = (0..steps * n * n)
//!     .map(|e| { let (i, j) = ((e / n) % n, e % n); f32::from(u8::from((i + n - j) % n <= 1 || (j + n - i) % n <= 1)) })
//!     .collect();
//! let mut ws = Workspace::new();
//! let out = model.forward(&params, &mut ws, &obs, &adj, steps);
//! assert_eq!((out.logits.nrows(), out.logits.ncols(), out.values.len()), (k, b, b));
//!
//! // Loss = mean logit of action 0 (actor branch) + mean value (critic branch).
//! let dlogits: Vec<f32> = (0..k * b).map(|e| if e % k == 0 { 1.0 / b as f32 } else { 0.0 }).collect();
//! let dvalues = vec![1.0 / b as f32; b];
//! let (mut ga, mut gc) = (model.zero_grads::<f32>(), model.zero_grads::<f32>());
//! model.backward(&params, &mut ws, MatRef::from_column_major_slice(&dlogits, k, b), &dvalues,
//!                SharedReach::BOTH, &mut ga, &mut gc);
//!
//! // Both branches reach the shared aggregator; step Adam on their sum.
//! let mut g = model.zero_grads::<f32>();
//! for ((o, a), c) in g.iter_mut().zip(ga.iter()).zip(gc.iter()) { *o = a + c; }
//! let mut adam = Adam::<f32>::new(model.n_params(), AdamConfig::default());
//! let before = params.values.clone();
//! adam.step(&mut params, &g);
//! assert_ne!(before, params.values);
//! # Ok(())
//! # }
//! ```

pub mod adam;
pub mod global;
pub mod graph;
pub mod heads;
pub mod init;
pub(crate) mod kernels;
pub mod layers;
pub mod model;
pub mod params;
pub mod scalar;

pub use adam::{Adam, AdamConfig};
pub use global::{GlobalEncoder, GlobalLinear, GlobalWs};
pub use graph::{
    Adjacency, AggWs, GraphAggregator, ListMixing, mix_backward, mix_forward, mix_forward_lists,
    mixing_lists, mixing_matrices, transpose_lists,
};
pub use heads::{
    Mask, N_ACTIONS, entropy, greedy, log_prob, log_softmax, logp_entropy_backward,
    logp_entropy_col, logp_entropy_grad_col, masked_mass, sample,
};
pub use init::orthogonal;
pub use kernels::Act;
pub use layers::{Linear, Mlp, MlpWs, Relu, Tanh, one_hot_id};
pub use model::{Arch, HIDDEN, Model, ModelConfig, Outputs, SharedReach, Workspace};
pub use params::{
    Grads, Owner, ParamLayout, Params, TensorInfo, TensorInit, cast_slice, clip_factor,
    clip_grad_norm, grad_norm,
};
pub use scalar::{Scalar, expf};
