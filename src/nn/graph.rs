//! The graph aggregator of docs/scenario.md §2 (§3.2.1): `x = Enc(obs)`, then for every time step
//! `y = D^-1/2 A D^-1/2 x` with that step's adjacency and `h = alpha x + (1 - alpha) y`.
//!
//! Per step `t` this is `h_i = sum_j P_ij x_j` with the mixing matrix
//! `P = alpha I + (1 - alpha) D^-1/2 A D^-1/2` (`D_ii = sum_j A_ij`, self loop included). In the
//! feature-major layout the `n` columns of step `t` form `X_t` (`hidden x n`), and
//! `H_t = X_t P^T`, one faer product per step; the backward pass is the transpose product
//! `dX_t = dH_t P`. `P^T` is stored per step in the workspace: its column `i` is row `i` of `P`,
//! so it has the same index pattern as the adjacency slice (`i n + j`).
//!
//! A large swarm's adjacency is mostly zeros (a UAV links to the handful within comm range), and
//! the dense `n x n` per step grows as `n^2` in memory and time. [`Adjacency::Lists`] gives the
//! same graph as neighbour lists; the aggregator then stores `P` per edge (one weight per link
//! and one per self loop) and applies it per edge: `h_i = P_ii x_i + sum_{j in N(i)} P_ij x_j`,
//! and the backward pass `dx_j = P_jj dh_j + sum_i P_ij dh_i` as the same gather over the
//! transposed lists. Both forms give the same result up to the summation order of the sum
//! (the dense form's order is faer's); which one a caller uses is its choice (the environment's
//! and PPO's is [`crate::env::DENSE_MAX_UAVS`]).

use faer::linalg::matmul::matmul;
use faer::prelude::ReborrowMut;
use faer::{Accum, MatMut, MatRef, Par};
use serde::{Deserialize, Serialize};

use super::kernels::{col_mut, col_ref, multiversion};
use super::layers::{Buf, Mlp, MlpWs};
use super::params::{Owner, ParamLayout};
use super::scalar::Scalar;

/// The rows of an observation's id one-hot block (docs/scenario.md §1.6) that an encoder of a
/// swarm of `n` may gather instead of multiplying ([`Mlp::forward_one_hot`]): all `n` above
/// [`crate::env::DENSE_MAX_UAVS`] UAVs, none up to it (the paper's size keeps the plain product's
/// bits).
pub(crate) fn id_rows(n: usize, obs_dim: usize) -> usize {
    if n > crate::env::DENSE_MAX_UAVS && n <= obs_dim {
        n
    } else {
        0
    }
}

/// The adjacency of `steps` time steps of `n` agents, as the aggregator reads it.
#[derive(Debug, Clone, Copy)]
pub enum Adjacency<'a, T> {
    /// `steps n n` values, step `t`'s entry `(i, j)` at `t n n + i n + j` (symmetric 0/1, unit
    /// diagonal; docs/scenario.md §1.6).
    Dense(&'a [T]),
    /// Neighbour lists in compressed rows: the neighbours of sample `c = t n + i` are the agents
    /// `nbrs[start[c]..start[c + 1]]` of step `t` (numbered `0..n`, without `i` itself: the self
    /// loop is implied). `start` holds `steps n + 1` offsets into `nbrs`, which need not begin at
    /// 0, so a range of steps is a subslice of `start` over the same `nbrs`.
    Lists {
        /// Row offsets into `nbrs`, `steps n + 1` of them, non-decreasing.
        start: &'a [u32],
        /// Neighbour ids within their step.
        nbrs: &'a [u32],
    },
    /// Steps of a [`ListMixing`], whose per-edge weights (and their transpose) were computed
    /// once for all the steps a caller will batch again and again (the PPO update's epochs):
    /// the batch's step `k` is the store's step `units[k]`. The same bits as
    /// [`Adjacency::Lists`] on those steps' lists.
    Mixed {
        /// The weights of every step.
        mixing: &'a ListMixing<T>,
        /// The store's step of each batch step.
        units: &'a [usize],
    },
}

impl<'a, T> From<&'a [T]> for Adjacency<'a, T> {
    fn from(a: &'a [T]) -> Self {
        Adjacency::Dense(a)
    }
}

impl<'a, T> From<&'a Vec<T>> for Adjacency<'a, T> {
    fn from(a: &'a Vec<T>) -> Self {
        Adjacency::Dense(a)
    }
}

impl<'a, T, const N: usize> From<&'a [T; N]> for Adjacency<'a, T> {
    fn from(a: &'a [T; N]) -> Self {
        Adjacency::Dense(a)
    }
}

impl<T> Adjacency<'_, T> {
    /// Whether this holds `steps` steps of `n` agents (values or offsets in range).
    pub fn fits(&self, n: usize, steps: usize) -> bool {
        match *self {
            Adjacency::Mixed { mixing, units } => {
                mixing.n == n && units.len() == steps && units.iter().all(|&u| u < mixing.steps)
            }
            Adjacency::Dense(a) => a.len() == steps * n * n,
            Adjacency::Lists { start, nbrs } => {
                start.len() == steps * n + 1
                    && start.windows(2).all(|w| w[0] <= w[1])
                    && start[steps * n] as usize <= nbrs.len()
            }
        }
    }
}

/// The per-edge mixing weights of [`Adjacency::Lists`]: for every sample `c` its self weight
/// `P_cc = alpha + (1 - alpha) / d_c` in `self_w[c]`, and for its `e`-th listed neighbour `j`
/// the weight `P_cj = (1 - alpha) d_c^-1/2 d_j^-1/2` in `edge_w[e]` and the neighbour's column
/// `t n + j` in `cols[e]` (`e` counted from `start[0]`), with `d_c` = listed neighbours + 1
/// (the self loop); `inv` is scratch (each `d^-1/2`). The formulas are [`mixing_matrices`]'s with `A_ij = 1` (a product by 1 is
/// exact, so each weight has the dense form's bits), in f64, then rounded to `T`.
///
/// # Panics
/// If a neighbour id is not below `n`.
#[allow(clippy::too_many_arguments)]
pub fn mixing_lists<T: Scalar>(
    start: &[u32],
    nbrs: &[u32],
    n: usize,
    alpha: f64,
    self_w: &mut Vec<T>,
    edge_w: &mut Vec<T>,
    cols: &mut Vec<u32>,
    inv: &mut Vec<f64>,
) {
    let b = start.len() - 1;
    let base = start[0] as usize;
    // d^-1/2 per sample first (one square root each, not one per edge): the same f64
    // expression as the dense form's.
    inv.clear();
    inv.extend((0..b).map(|c| 1.0 / ((start[c + 1] - start[c]) as f64 + 1.0).sqrt()));
    self_w.clear();
    edge_w.clear();
    cols.clear();
    for c in 0..b {
        let t0 = c - c % n;
        let inv_c = inv[c];
        self_w.push(T::from_f64(alpha + (1.0 - alpha) * inv_c * inv_c));
        for &j in &nbrs[start[c] as usize..start[c + 1] as usize] {
            let j = j as usize;
            assert!(j < n, "nn: neighbour id {j} of a swarm of {n}");
            edge_w.push(T::from_f64((1.0 - alpha) * inv_c * inv[t0 + j]));
            cols.push((t0 + j) as u32);
        }
    }
    debug_assert_eq!(cols.len(), start[b] as usize - base);
}

/// The transpose of the per-edge mixing of [`mixing_lists`] in the same compressed-row form:
/// row `j` of `P^T` lists every `(c, P_cj)` with `j` among the listed neighbours of `c`, in
/// ascending `(c, e)` order, so that [`mix_forward_lists`] on these lists computes
/// `dx_j = P_jj dh_j + sum_c P_cj dh_c` with its terms in that order: the backward pass as a
/// gather, one accumulator per output column, exact for any lists (symmetric or not). `start`,
/// `cols` and `inv` (each column's `d^-1/2`) as given to and written by [`mixing_lists`] with
/// the same `alpha`, over `b = start.len() - 1` columns; `t_start` receives `b + 1` offsets
/// from 0. Each weight is [`mixing_lists`]' expression for that edge, so it has the bits of
/// the forward's.
pub fn transpose_lists<T: Scalar>(
    start: &[u32],
    cols: &[u32],
    inv: &[f64],
    alpha: f64,
    t_start: &mut Vec<u32>,
    t_w: &mut Vec<T>,
    t_cols: &mut Vec<u32>,
) {
    let b = start.len() - 1;
    let base = start[0] as usize;
    // Counting sort by target column: counts, then each row's first slot.
    t_start.clear();
    t_start.resize(b + 1, 0);
    for &j in cols {
        t_start[j as usize + 1] += 1;
    }
    for j in 0..b {
        t_start[j + 1] += t_start[j];
    }
    // A stable fill in source order, `t_start[j]` walking row `j` (then shifted back by a row);
    // only the source is written here, the weights follow row by row (one scattered store per
    // edge instead of two).
    t_cols.clear();
    t_cols.resize(cols.len(), 0);
    for c in 0..b {
        for &j in &cols[start[c] as usize - base..start[c + 1] as usize - base] {
            let slot = &mut t_start[j as usize];
            t_cols[*slot as usize] = c as u32;
            *slot += 1;
        }
    }
    t_start.copy_within(0..b, 1);
    t_start[0] = 0;
    t_w.clear();
    t_w.reserve(cols.len());
    for j in 0..b {
        let inv_j = inv[j];
        t_w.extend(
            t_cols[t_start[j] as usize..t_start[j + 1] as usize]
                .iter()
                .map(|&c| T::from_f64((1.0 - alpha) * inv[c as usize] * inv_j)),
        );
    }
}

/// The per-edge mixing weights of every step of a set of neighbour lists, and their transpose
/// ([`mixing_lists`] and [`transpose_lists`] per step, with step-local columns), computed once
/// and read by the aggregator as [`Adjacency::Mixed`].
#[derive(Debug, Clone, Default)]
pub struct ListMixing<T> {
    n: usize,
    steps: usize,
    alpha: f64,
    /// The lists' row offsets (`steps n + 1`, from 0) and neighbour ids (step-local).
    start: Vec<u32>,
    nbrs: Vec<u32>,
    self_w: Vec<T>,
    edge_w: Vec<T>,
    /// The transposed lists; step `u`'s rows start where its lists' rows do.
    t_start: Vec<u32>,
    t_w: Vec<T>,
    t_cols: Vec<u32>,
    /// One step's [`mixing_lists`] and [`transpose_lists`] outputs before they are appended.
    step: StepScratch<T>,
}

#[derive(Debug, Clone, Default)]
struct StepScratch<T> {
    self_w: Vec<T>,
    edge_w: Vec<T>,
    cols: Vec<u32>,
    inv: Vec<f64>,
    t_start: Vec<u32>,
    t_w: Vec<T>,
    t_cols: Vec<u32>,
}

impl<T: Scalar> ListMixing<T> {
    /// The weights of `start.len() / n` steps of neighbour lists of `n` agents (`start` from 0
    /// as [`crate::env::Neighbors`] holds them) with self weight `alpha`.
    ///
    /// # Panics
    /// If the lists are not whole steps or a neighbour id is not below `n`.
    pub fn compute(&mut self, start: &[u32], nbrs: &[u32], n: usize, alpha: f64) {
        let steps = (start.len() - 1) / n;
        assert_eq!(start.len(), steps * n + 1, "nn: lists are not whole steps");
        assert_eq!(start[0], 0, "nn: lists start at offset 0");
        let ListMixing {
            start: own_start,
            nbrs: own_nbrs,
            self_w,
            edge_w,
            t_start,
            t_w,
            t_cols,
            step,
            ..
        } = self;
        let StepScratch {
            self_w: sw,
            edge_w: ew,
            cols,
            inv,
            t_start: ts,
            t_w: tw,
            t_cols: tc,
        } = step;
        own_start.clear();
        own_start.extend_from_slice(start);
        own_nbrs.clear();
        own_nbrs.extend_from_slice(&nbrs[..start[steps * n] as usize]);
        self_w.clear();
        edge_w.clear();
        t_start.clear();
        t_start.push(0);
        t_w.clear();
        t_cols.clear();
        for u in 0..steps {
            let rows = &start[u * n..=(u + 1) * n];
            mixing_lists(rows, nbrs, n, alpha, sw, ew, cols, inv);
            transpose_lists(rows, cols, inv, alpha, ts, tw, tc);
            self_w.extend_from_slice(sw);
            edge_w.extend_from_slice(ew);
            t_start.extend(ts[1..].iter().map(|&o| o + rows[0]));
            t_w.extend_from_slice(tw);
            t_cols.extend_from_slice(tc);
        }
        self.n = n;
        self.steps = steps;
        self.alpha = alpha;
    }

    /// Appends step `u` as the batch's step `k` to the lists of a workspace.
    fn append_step(&self, u: usize, k: usize, ws: &mut AggWs<T>) {
        let n = self.n;
        let off = (k * n) as u32;
        let (e0, e1) = (self.start[u * n] as usize, self.start[(u + 1) * n] as usize);
        let base = ws.lists_cols.len() as u32;
        let shift = |o: &u32| o - e0 as u32 + base;
        ws.lists_start
            .extend(self.start[u * n + 1..=(u + 1) * n].iter().map(shift));
        ws.lists_self
            .extend_from_slice(&self.self_w[u * n..(u + 1) * n]);
        ws.lists_edge.extend_from_slice(&self.edge_w[e0..e1]);
        ws.lists_cols
            .extend(self.nbrs[e0..e1].iter().map(|&j| j + off));
        ws.lists_t_start
            .extend(self.t_start[u * n + 1..=(u + 1) * n].iter().map(shift));
        ws.lists_t_w.extend_from_slice(&self.t_w[e0..e1]);
        ws.lists_t_cols
            .extend(self.t_cols[e0..e1].iter().map(|&c| c + off));
    }
}

multiversion!(
    /// `h_c = P_cc x_c + sum_e P_ce x_cols[e]` for every column, with the weights of
    /// [`mixing_lists`] (`start` as given to it), the terms of each sum in edge order. On the
    /// lists of [`transpose_lists`] it is the backward pass, `dx = P^T dh`.
    pub fn mix_forward_lists / mix_forward_lists_impl(
        start: &[u32],
        self_w: &[T],
        edge_w: &[T],
        cols: &[u32],
        x: MatRef<'_, T>,
        h: MatMut<'_, T>,
    )
);

// The element-wise products and sums are the same IEEE operations at every vector width (no
// fused multiply-add), so the instruction set the CPU offers does not change a bit.
#[inline(always)]
fn mix_forward_lists_impl<T: Scalar>(
    start: &[u32],
    self_w: &[T],
    edge_w: &[T],
    cols: &[u32],
    x: MatRef<'_, T>,
    h: MatMut<'_, T>,
) {
    // 256 bytes of accumulators per block (8 AVX2 or 4 AVX-512 registers).
    if std::mem::size_of::<T>() <= 4 {
        gather::<T, 64>(start, self_w, edge_w, cols, x, h)
    } else {
        gather::<T, 32>(start, self_w, edge_w, cols, x, h)
    }
}

/// [`mix_forward_lists`] in row blocks of `B`: each block of `h_c` is summed in registers over
/// all of `c`'s edges and stored once (the load and store of the output per edge were half the
/// memory traffic of a plain per-edge `axpy`); every element sees the same operations in the
/// same order as the plain loop.
#[inline(always)]
fn gather<T: Scalar, const B: usize>(
    start: &[u32],
    self_w: &[T],
    edge_w: &[T],
    cols: &[u32],
    x: MatRef<'_, T>,
    mut h: MatMut<'_, T>,
) {
    let base = start[0] as usize;
    let rows = x.nrows();
    for c in 0..start.len() - 1 {
        let edges = start[c] as usize - base..start[c + 1] as usize - base;
        let (w_c, x_c) = (self_w[c], col_ref(x, c));
        let h_c = col_mut(&mut h, c);
        let mut k0 = 0;
        while k0 < rows {
            let len = B.min(rows - k0);
            let mut acc = [T::ZERO; B];
            if len == B {
                for (a, &v) in acc.iter_mut().zip(&x_c[k0..k0 + B]) {
                    *a = w_c * v;
                }
                for e in edges.clone() {
                    let (w, x_e) = (edge_w[e], &col_ref(x, cols[e] as usize)[k0..k0 + B]);
                    for k in 0..B {
                        acc[k] += w * x_e[k];
                    }
                }
            } else {
                for (a, &v) in acc[..len].iter_mut().zip(&x_c[k0..k0 + len]) {
                    *a = w_c * v;
                }
                for e in edges.clone() {
                    let (w, x_e) = (edge_w[e], &col_ref(x, cols[e] as usize)[k0..k0 + len]);
                    for (a, &v) in acc[..len].iter_mut().zip(x_e) {
                        *a += w * v;
                    }
                }
            }
            h_c[k0..k0 + len].copy_from_slice(&acc[..len]);
            k0 += len;
        }
    }
}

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
    /// Whether the last forward read [`Adjacency::Lists`] or [`Adjacency::Mixed`]; then the
    /// `lists_*` fields hold its weights and structure (the backward pass is given no
    /// adjacency).
    lists: bool,
    /// Whether the `lists_t_*` fields already hold the transpose (from [`Adjacency::Mixed`]).
    lists_transposed: bool,
    lists_start: Vec<u32>,
    lists_self: Vec<T>,
    lists_edge: Vec<T>,
    lists_cols: Vec<u32>,
    lists_inv: Vec<f64>,
    /// The transposed lists of the backward pass ([`transpose_lists`]).
    lists_t_start: Vec<u32>,
    lists_t_w: Vec<T>,
    lists_t_cols: Vec<u32>,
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
            lists: false,
            lists_transposed: false,
            lists_start: Vec::new(),
            lists_self: Vec::new(),
            lists_edge: Vec::new(),
            lists_cols: Vec::new(),
            lists_inv: Vec::new(),
            lists_t_start: Vec::new(),
            lists_t_w: Vec::new(),
            lists_t_cols: Vec::new(),
        }
    }
    pub(crate) fn footprint(&self, out: &mut Vec<(usize, usize)>) {
        self.enc.footprint(out);
        out.push(self.mix.footprint());
        out.push(self.h.footprint());
        out.push(self.dx.footprint());
        out.push((
            self.lists_start.as_ptr() as usize,
            self.lists_start.capacity(),
        ));
        out.push((
            self.lists_self.as_ptr() as usize,
            self.lists_self.capacity(),
        ));
        out.push((
            self.lists_edge.as_ptr() as usize,
            self.lists_edge.capacity(),
        ));
        out.push((
            self.lists_cols.as_ptr() as usize,
            self.lists_cols.capacity(),
        ));
        out.push((
            self.lists_t_start.as_ptr() as usize,
            self.lists_t_start.capacity(),
        ));
        out.push((self.lists_t_w.as_ptr() as usize, self.lists_t_w.capacity()));
        out.push((
            self.lists_t_cols.as_ptr() as usize,
            self.lists_t_cols.capacity(),
        ));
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

    /// Forward on `obs` (`obs_dim x steps n`) with the adjacency of its `steps` steps (dense
    /// `steps n n` values or neighbour lists); caches in `ws`.
    ///
    /// # Panics
    /// If the adjacency does not hold `steps` steps of `n_agents` agents.
    pub fn forward<'a, T: Scalar>(
        &self,
        params: &[T],
        obs: MatRef<'_, T>,
        adj: impl Into<Adjacency<'a, T>>,
        ws: &mut AggWs<T>,
    ) {
        let adj = adj.into();
        self.check(obs.ncols(), &adj);
        self.encoder.forward_one_hot(
            params,
            obs,
            id_rows(self.n_agents, obs.nrows()),
            &mut ws.enc,
        );
        self.mix(adj, obs.ncols(), ws);
    }

    /// [`GraphAggregator::forward`] with the observations' id one-hot given as ids
    /// ([`Mlp::forward_ids`]: `obs_rest` holds the rows past the first `rows`); the same bits.
    /// Its backward takes `obs_rest` as the observations.
    ///
    /// # Panics
    /// As [`GraphAggregator::forward`] and [`Mlp::forward_ids`].
    pub fn forward_ids<'a, T: Scalar>(
        &self,
        params: &[T],
        obs_rest: MatRef<'_, T>,
        rows: usize,
        ids: &[u32],
        adj: impl Into<Adjacency<'a, T>>,
        ws: &mut AggWs<T>,
    ) {
        let adj = adj.into();
        self.check(obs_rest.ncols(), &adj);
        self.encoder
            .forward_ids(params, obs_rest, rows, ids, &mut ws.enc);
        self.mix(adj, obs_rest.ncols(), ws);
    }

    fn check<T>(&self, b: usize, adj: &Adjacency<'_, T>) {
        let n = self.n_agents;
        let steps = b / n;
        assert_eq!(b, steps * n, "nn: batch is not whole time steps");
        assert!(
            adj.fits(n, steps),
            "nn: adjacency must hold steps * n * n values or steps * n + 1 row offsets"
        );
    }

    /// `h = P x` on the encoder's output of `b` columns, caching the mixing weights.
    fn mix<T: Scalar>(&self, adj: Adjacency<'_, T>, b: usize, ws: &mut AggWs<T>) {
        let n = self.n_agents;
        let steps = b / n;
        let hidden = self.encoder.out_dim();
        ws.cols = b;
        match adj {
            Adjacency::Dense(adj) => {
                ws.lists = false;
                let mix = ws.mix.slice_mut(steps * n * n);
                mixing_matrices(adj, n, steps, self.alpha, mix);
                let AggWs { enc, mix, h, .. } = ws;
                mix_forward(
                    mix.slice(steps * n * n),
                    self.encoder.output(enc),
                    n,
                    h.mat_mut(hidden, b),
                );
            }
            Adjacency::Lists { start, nbrs } => {
                ws.lists = true;
                ws.lists_transposed = false;
                ws.lists_start.clear();
                ws.lists_start.extend_from_slice(start);
                mixing_lists(
                    start,
                    nbrs,
                    n,
                    self.alpha,
                    &mut ws.lists_self,
                    &mut ws.lists_edge,
                    &mut ws.lists_cols,
                    &mut ws.lists_inv,
                );
                self.mix_lists(ws, b);
            }
            Adjacency::Mixed { mixing, units } => {
                assert!(
                    mixing.alpha.to_bits() == self.alpha.to_bits(),
                    "nn: mixing weights computed for another alpha"
                );
                ws.lists = true;
                ws.lists_transposed = true;
                for v in [
                    &mut ws.lists_start,
                    &mut ws.lists_cols,
                    &mut ws.lists_t_start,
                    &mut ws.lists_t_cols,
                ] {
                    v.clear();
                }
                ws.lists_start.push(0);
                ws.lists_t_start.push(0);
                for v in [&mut ws.lists_self, &mut ws.lists_edge, &mut ws.lists_t_w] {
                    v.clear();
                }
                for (k, &u) in units.iter().enumerate() {
                    mixing.append_step(u, k, ws);
                }
                self.mix_lists(ws, b);
            }
        }
    }

    /// `h = P x` per edge with the weights in `ws`.
    fn mix_lists<T: Scalar>(&self, ws: &mut AggWs<T>, b: usize) {
        let AggWs {
            enc,
            h,
            lists_start,
            lists_self,
            lists_edge,
            lists_cols,
            ..
        } = ws;
        mix_forward_lists(
            lists_start,
            lists_self,
            lists_edge,
            lists_cols,
            self.encoder.output(enc),
            h.mat_mut(self.encoder.out_dim(), b),
        );
    }

    /// The output `h` of the last forward, `(hidden x B)`.
    pub fn output<'a, T: Scalar>(&self, ws: &'a AggWs<T>) -> MatRef<'a, T> {
        ws.h.mat(self.encoder.out_dim(), ws.cols)
    }

    /// Backward of the last forward given `dh`: writes the encoder's gradients into `grads`.
    /// `obs` as given to the forward.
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
        let AggWs {
            enc,
            mix,
            dx,
            lists,
            lists_transposed,
            lists_start,
            lists_self,
            lists_cols,
            lists_inv,
            lists_t_start,
            lists_t_w,
            lists_t_cols,
            ..
        } = ws;
        let mut dxm = dx.mat_mut(hidden, b);
        if *lists {
            if !*lists_transposed {
                transpose_lists(
                    lists_start,
                    lists_cols,
                    lists_inv,
                    self.alpha,
                    lists_t_start,
                    lists_t_w,
                    lists_t_cols,
                );
            }
            mix_forward_lists(
                lists_t_start,
                lists_self,
                lists_t_w,
                lists_t_cols,
                dh,
                dxm.rb_mut(),
            );
        } else {
            mix_backward(mix.slice(steps * n * n), dh, n, dxm.rb_mut());
        }
        let dxr = dx.mat(hidden, b);
        self.encoder.backward(params, obs, enc, dxr, grads, None);
    }
}
