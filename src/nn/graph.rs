//! The graph aggregator of docs/scenario.md §2 (§3.2.1): `x = Enc(obs)`, then for every time step
//! `y = D^-1/2 A D^-1/2 x` with that step's adjacency and `h = alpha x + (1 - alpha) y`.
//!
//! Per step `t` this is `h_i = sum_j P_ij x_j` with the mixing matrix
//! `P = alpha I + (1 - alpha) D^-1/2 A D^-1/2` (`D_ii = sum_j A_ij`, self loop included). In the
//! feature-major layout the `n` columns of step `t` form `X_t` (`hidden x n`), and
//! `H_t = X_t P^T`, one faer product per step; the backward pass is the transpose product
//! `dX_t = dH_t P`. `P^T` is stored per step in the workspace: its column `i` is row `i` of `P`,
//! so it has the same index pattern as the adjacency slice (`i n + j`).

use faer::linalg::matmul::matmul;
use faer::prelude::ReborrowMut;
use faer::{Accum, MatMut, MatRef, Par};
use serde::{Deserialize, Serialize};

use super::layers::{Buf, Mlp, MlpWs};
use super::params::{Owner, ParamLayout};
use super::scalar::Scalar;

/// Writes `P^T` of every step into `out` (`steps * n * n` entries, step `t` at `t n n`, entry
/// `P_ij` at `t n n + i n + j`). `adj` is laid out the same way (docs/scenario.md §1.6: symmetric
/// 0/1, unit diagonal). A row with zero degree (no self loop) gets zero normalised weights. The
/// normalisation is computed in f64, then rounded to `T`.
///
/// ```
/// use faer::mat;
/// use sbppo::nn::{mix_forward, mixing_matrices};
///
/// // Two linked UAVs (degree 2 each, self loops included), alpha 0.5:
/// // P = 0.5 I + 0.5 [[1/2, 1/2], [1/2, 1/2]] = [[0.75, 0.25], [0.25, 0.75]].
/// let mut p = [0.0f64; 4];
/// mixing_matrices(&[1.0, 1.0, 1.0, 1.0], 2, 1, 0.5, &mut p);
/// let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
/// assert!(close(p[0], 0.75) && close(p[1], 0.25) && close(p[2], 0.25) && close(p[3], 0.75));
/// // h_i = sum_j P_ij x_j, one feature row, the two agents as columns.
/// let (x, mut h) = (mat![[4.0, 8.0]], mat![[0.0, 0.0]]);
/// mix_forward(&p, x.as_ref(), 2, h.as_mut());
/// assert!(close(h[(0, 0)], 5.0) && close(h[(0, 1)], 7.0));
/// ```
pub fn mixing_matrices<T: Scalar>(adj: &[T], n: usize, steps: usize, alpha: f64, out: &mut [T]) {
    let nn = n * n;
    assert!(adj.len() >= steps * nn, "nn: adjacency slice too short");
    assert!(out.len() >= steps * nn, "nn: mixing buffer too short");
    let mut inv_sqrt = [0.0f64; 64];
    let mut heap;
    let inv: &mut [f64] = if n <= 64 {
        &mut inv_sqrt[..n]
    } else {
        heap = vec![0.0f64; n];
        &mut heap
    };
    for t in 0..steps {
        let a = &adj[t * nn..(t + 1) * nn];
        for i in 0..n {
            let d: f64 = a[i * n..(i + 1) * n].iter().map(|v| v.to_f64()).sum();
            inv[i] = if d > 0.0 { 1.0 / d.sqrt() } else { 0.0 };
        }
        let o = &mut out[t * nn..(t + 1) * nn];
        for i in 0..n {
            for j in 0..n {
                let diag = if i == j { alpha } else { 0.0 };
                let v = diag + (1.0 - alpha) * a[i * n + j].to_f64() * inv[i] * inv[j];
                o[i * n + j] = T::from_f64(v);
            }
        }
    }
}

/// `H_t = X_t P_t^T` for every step: `x` and `h` are `(hidden x steps n)`, `mix` as written by
/// [`mixing_matrices`].
pub fn mix_forward<T: Scalar>(mix: &[T], x: MatRef<'_, T>, n: usize, mut h: MatMut<'_, T>) {
    let steps = x.ncols() / n;
    assert_eq!(x.ncols(), steps * n, "nn: batch is not whole time steps");
    let nn = n * n;
    for t in 0..steps {
        let pt = MatRef::from_column_major_slice(&mix[t * nn..(t + 1) * nn], n, n);
        matmul(
            h.rb_mut().subcols_mut(t * n, n),
            Accum::Replace,
            x.subcols(t * n, n),
            pt,
            T::ONE,
            Par::Seq,
        );
    }
}

/// The transpose product `dX_t = dH_t P_t` for every step.
pub fn mix_backward<T: Scalar>(mix: &[T], dh: MatRef<'_, T>, n: usize, mut dx: MatMut<'_, T>) {
    let steps = dh.ncols() / n;
    assert_eq!(dh.ncols(), steps * n, "nn: batch is not whole time steps");
    let nn = n * n;
    for t in 0..steps {
        let pt = MatRef::from_column_major_slice(&mix[t * nn..(t + 1) * nn], n, n);
        matmul(
            dx.rb_mut().subcols_mut(t * n, n),
            Accum::Replace,
            dh.subcols(t * n, n),
            pt.transpose(),
            T::ONE,
            Par::Seq,
        );
    }
}

/// Encoder plus normalised-adjacency mixing (§3.2.1). Its only parameters are the encoder's.
///
/// ```
/// use faer::Mat;
/// use sbppo::nn::{AggWs, GraphAggregator, Owner, ParamLayout, Params};
/// use sbppo::rng::{Stream, stream};
///
/// let (d, h, n, steps) = (4, 8, 3, 2);
/// let mut layout = ParamLayout::new();
/// let agg = GraphAggregator::new(&mut layout, "agg", d, h, n, 0.5, Owner::Shared);
/// let p: Params<f64> = Params::init(&layout, &mut stream(0, Stream::Init));
/// let obs = Mat::<f64>::from_fn(d, n * steps, |i, j| (i + 2 * j) as f64 / 10.0);
/// let adj: Vec<f64> = (0..steps * n * n).map(|e| f64::from(u8::from(e % (n + 1) == 0))).collect();
/// let mut ws = AggWs::new();
/// agg.forward(&p, obs.as_ref(), &adj, &mut ws); // no links: h = x, the encoder's output
/// assert_eq!(agg.output(&ws).shape(), (h, n * steps));
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GraphAggregator {
    /// The encoder `Linear(obs,h)-tanh-Linear(h,h)-tanh`.
    pub encoder: Mlp,
    /// The self weight `alpha` (0.5 in the paper).
    pub alpha: f64,
    /// Agents per time step.
    pub n_agents: usize,
}

/// The per-thread cache of a [`GraphAggregator`] (also used for a plain encoder trunk).
#[derive(Debug, Clone, Default)]
pub struct AggWs<T> {
    pub(crate) enc: MlpWs<T>,
    mix: Buf<T>,
    h: Buf<T>,
    dx: Buf<T>,
    cols: usize,
}

impl<T: Scalar> AggWs<T> {
    /// An empty workspace.
    pub fn new() -> Self {
        AggWs {
            enc: MlpWs::new(),
            mix: Buf::default(),
            h: Buf::default(),
            dx: Buf::default(),
            cols: 0,
        }
    }
    pub(crate) fn footprint(&self, out: &mut Vec<(usize, usize)>) {
        self.enc.footprint(out);
        out.push(self.mix.footprint());
        out.push(self.h.footprint());
        out.push(self.dx.footprint());
    }
}

impl GraphAggregator {
    /// Registers the encoder as `{prefix}.enc.{0,1}.{weight,bias}`.
    pub fn new(
        layout: &mut ParamLayout,
        prefix: &str,
        obs_dim: usize,
        hidden: usize,
        n_agents: usize,
        alpha: f64,
        owner: Owner,
    ) -> Self {
        let encoder = Mlp::encoder(layout, &format!("{prefix}.enc"), obs_dim, hidden, owner);
        GraphAggregator {
            encoder,
            alpha,
            n_agents,
        }
    }

    /// Forward on `obs` (`obs_dim x steps n`) with `adj` (`steps n n`); caches in `ws`.
    pub fn forward<T: Scalar>(
        &self,
        params: &[T],
        obs: MatRef<'_, T>,
        adj: &[T],
        ws: &mut AggWs<T>,
    ) {
        let n = self.n_agents;
        let b = obs.ncols();
        let steps = b / n;
        assert_eq!(b, steps * n, "nn: batch is not whole time steps");
        self.encoder.forward(params, obs, &mut ws.enc);
        let mix = ws.mix.slice_mut(steps * n * n);
        mixing_matrices(adj, n, steps, self.alpha, mix);
        let hidden = self.encoder.out_dim();
        ws.cols = b;
        let AggWs { enc, mix, h, .. } = ws;
        mix_forward(
            mix.slice(steps * n * n),
            self.encoder.output(enc),
            n,
            h.mat_mut(hidden, b),
        );
    }

    /// The output `h` of the last forward, `(hidden x B)`.
    pub fn output<'a, T: Scalar>(&self, ws: &'a AggWs<T>) -> MatRef<'a, T> {
        ws.h.mat(self.encoder.out_dim(), ws.cols)
    }

    /// Backward of the last forward given `dh`: writes the encoder's gradients into `grads`.
    pub fn backward<T: Scalar>(
        &self,
        params: &[T],
        obs: MatRef<'_, T>,
        ws: &mut AggWs<T>,
        dh: MatRef<'_, T>,
        grads: &mut [T],
    ) {
        let n = self.n_agents;
        let b = ws.cols;
        let steps = b / n;
        let hidden = self.encoder.out_dim();
        let AggWs { enc, mix, dx, .. } = ws;
        let mut dxm = dx.mat_mut(hidden, b);
        mix_backward(mix.slice(steps * n * n), dh, n, dxm.rb_mut());
        let dxr = dx.mat(hidden, b);
        self.encoder.backward(params, obs, enc, dxr, grads, None);
    }
}
