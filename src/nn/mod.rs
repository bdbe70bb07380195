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
//!
//! # Example: one PPO minibatch on two threads
//! ```
//! use faer::{MatMut, MatRef};
//! use sbppo::nn::*;
//! use sbppo::rng::{Stream, stream};
//!
//! # fn main() -> sbppo::Result<()> {
//! let model = Model::new(ModelConfig::default())?; // gcn-shared, obs 95, 10 agents, alpha 0.5
//! let (n, d, k) = (10, 95, N_ACTIONS);
//! let mut params: Params<f32> = model.init_params(&mut stream(42, Stream::Init));
//! let mut adam = Adam::<f32>::new(model.n_params(), AdamConfig::default());
//! let loss_cfg = LossConfig::default();
//!
//! // A minibatch of whole time steps, as the rollout buffer would hand it out.
//! let steps = 4;
//! let b = steps * n;
//! let obs: Vec<f32> = (0..b * d).map(|i| ((i % 13) as f32 - 6.0) / 6.0).collect();
//! let adj: Vec<f32> = (0..steps * n * n).map(|e| f32::from(u8::from(e % (n + 1) == 0 || e % 7 == 0))).collect();
//! let actions: Vec<usize> = (0..b).map(|j| j % k).collect();
//! let logp_old = vec![-(k as f32).ln(); b];
//! let adv: Vec<f32> = (0..b).map(|j| (j as f32 - 20.0) / 20.0).collect();
//! let ret = vec![0.5f32; b];
//!
//! // Per thread, kept across minibatches: a workspace, two branch buffers, loss gradients.
//! struct Slot { ws: Workspace<f32>, ga: Grads<f32>, gc: Grads<f32>, dl: Vec<f32>, dv: Vec<f32> }
//! let new_slot = || Slot { ws: Workspace::new(), ga: model.zero_grads(), gc: model.zero_grads(),
//!                          dl: vec![0.0; k * b], dv: vec![0.0; b] };
//! let mut slots = [new_slot(), new_slot()];
//!
//! // Each thread takes half of the steps; every mean divides by the full minibatch size `b`.
//! let half = steps / 2;
//! let run = |h: usize, s: &mut Slot| {
//!     let (t0, cols) = (h * half, half * n);
//!     let c0 = t0 * n;
//!     let out = model.forward(&params, &mut s.ws, &obs[c0 * d..(c0 + cols) * d],
//!                             &adj[t0 * n * n..(t0 + half) * n * n], half);
//!     let dl = MatMut::from_column_major_slice_mut(&mut s.dl[..k * cols], k, cols);
//!     let st = policy_loss(out.logits, &actions[c0..c0 + cols], &logp_old[c0..c0 + cols],
//!                          &adv[c0..c0 + cols], b, &loss_cfg, dl);
//!     let vl = value_loss(out.values, &ret[c0..c0 + cols], b, &mut s.dv[..cols]);
//!     let dl = MatRef::from_column_major_slice(&s.dl[..k * cols], k, cols);
//!     model.backward(&params, &mut s.ws, dl, &s.dv[..cols], &mut s.ga, &mut s.gc);
//!     (st, vl)
//! };
//! let [s0, s1] = &mut slots;
//! let ((st0, vl0), (st1, vl1)) = std::thread::scope(|sc| {
//!     let a = sc.spawn(|| run(0, s0));
//!     let b = sc.spawn(|| run(1, s1));
//!     (a.join().unwrap(), b.join().unwrap())
//! });
//! let stats = st0 + st1; // chunk statistics add up to the minibatch's
//! let value_loss_total = vl0 + vl1;
//!
//! // Fixed-order sum (first half + second half), whatever the thread count.
//! let [s0, s1] = &mut slots;
//! s0.ga.add_assign(&s1.ga);
//! s0.gc.add_assign(&s1.gc);
//! // SPEC 3: clip each branch to 0.5 over what it updates, combine per routing, step Adam.
//! let mut g = model.zero_grads::<f32>();
//! let norms = clip_and_combine(model.layout(), Routing::Critic, 0.5, &mut s0.ga, &mut s0.gc, &mut g);
//! adam.step(&mut params, &g);
//! assert!(stats.policy_loss.is_finite() && value_loss_total.is_finite() && norms.actor > 0.0);
//! # Ok(())
//! # }
//! ```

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
