//! Hand-written layers on faer matrices: [`Linear`], [`Tanh`], [`Relu`], [`Mlp`].
//!
//! Activations are feature-major `(features x batch)` column-major matrices. Parameters live in
//! one flat slice described by a [`ParamLayout`]; a layer only stores where its tensors are.
//! Backward passes *overwrite* (never accumulate) the gradient entries of their own tensors in
//! the flat gradient slice they are given.

use faer::linalg::matmul::matmul;
use faer::prelude::ReborrowMut;
use faer::{Accum, MatMut, MatRef, Par};
use serde::{Deserialize, Serialize};

use super::kernels::{self, Act};
use super::params::{Owner, ParamLayout, TensorInit};
use super::scalar::Scalar;

/// A growable scratch buffer that never shrinks, so that once it has held `n` scalars, any
/// request for at most `n` does not allocate.
#[derive(Debug, Clone, Default)]
pub(crate) struct Buf<T> {
    data: Vec<T>,
}

impl<T: Scalar> Buf<T> {
    pub(crate) fn slice_mut(&mut self, len: usize) -> &mut [T] {
        if self.data.len() < len {
            self.data.resize(len, T::ZERO);
        }
        &mut self.data[..len]
    }
    pub(crate) fn slice(&self, len: usize) -> &[T] {
        &self.data[..len]
    }
    pub(crate) fn mat_mut(&mut self, rows: usize, cols: usize) -> MatMut<'_, T> {
        MatMut::from_column_major_slice_mut(self.slice_mut(rows * cols), rows, cols)
    }
    pub(crate) fn mat(&self, rows: usize, cols: usize) -> MatRef<'_, T> {
        MatRef::from_column_major_slice(self.slice(rows * cols), rows, cols)
    }
    /// `(pointer, capacity)`, to check that a workspace did not reallocate.
    pub(crate) fn footprint(&self) -> (usize, usize) {
        (self.data.as_ptr() as usize, self.data.capacity())
    }
}

/// `Y = W X + b` with `W` stored `(out x in)` column-major in the flat buffer.
///
/// ```
/// use faer::Mat;
/// use sbppo::nn::{Act, Linear, Owner, ParamLayout, Params};
/// use sbppo::rng::{Stream, stream};
///
/// let mut layout = ParamLayout::new();
/// let lin = Linear::new(&mut layout, "l", 3, 2, Owner::Actor, 1.0);
/// let p: Params<f64> = Params::init(&layout, &mut stream(0, Stream::Init));
/// let x = Mat::<f64>::from_fn(3, 4, |i, j| (i * 4 + j) as f64); // 4 samples
/// let mut y = Mat::<f64>::zeros(2, 4);
/// lin.forward(&p, x.as_ref(), y.as_mut(), Act::Identity);
/// let (w, b) = (lin.w(&p), lin.b(&p));
/// let y12 = (0..3).map(|k| w[(1, k)] * x[(k, 2)]).sum::<f64>() + b[1];
/// assert!((y[(1, 2)] - y12).abs() < 1e-12);
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Linear {
    /// Input features.
    pub in_dim: usize,
    /// Output features.
    pub out_dim: usize,
    /// Index of the weight tensor in the layout.
    pub weight: usize,
    /// Index of the bias tensor in the layout.
    pub bias: usize,
    w_off: usize,
    b_off: usize,
}

impl Linear {
    /// Registers `{prefix}.weight` (`out x in`, orthogonal with `gain`) and `{prefix}.bias`
    /// (`out x 1`, zeros) in `layout`.
    pub fn new(
        layout: &mut ParamLayout,
        prefix: &str,
        in_dim: usize,
        out_dim: usize,
        owner: Owner,
        gain: f64,
    ) -> Self {
        let weight = layout.push(
            format!("{prefix}.weight"),
            out_dim,
            in_dim,
            owner,
            TensorInit::Orthogonal { gain },
        );
        let bias = layout.push(
            format!("{prefix}.bias"),
            out_dim,
            1,
            owner,
            TensorInit::Zeros,
        );
        let w_off = layout.tensors()[weight].offset;
        let b_off = layout.tensors()[bias].offset;
        Linear {
            in_dim,
            out_dim,
            weight,
            bias,
            w_off,
            b_off,
        }
    }

    /// The weight `(out x in)` inside `params`.
    pub fn w<'a, T: Scalar>(&self, params: &'a [T]) -> MatRef<'a, T> {
        MatRef::from_column_major_slice(
            &params[self.w_off..self.w_off + self.out_dim * self.in_dim],
            self.out_dim,
            self.in_dim,
        )
    }

    /// The bias inside `params`.
    pub fn b<'a, T: Scalar>(&self, params: &'a [T]) -> &'a [T] {
        &params[self.b_off..self.b_off + self.out_dim]
    }

    pub(crate) fn split_grads<'a, T: Scalar>(
        &self,
        grads: &'a mut [T],
    ) -> (MatMut<'a, T>, &'a mut [T]) {
        // The bias follows the weight directly (see `new`).
        debug_assert_eq!(self.b_off, self.w_off + self.out_dim * self.in_dim);
        let (w, rest) = grads[self.w_off..].split_at_mut(self.out_dim * self.in_dim);
        (
            MatMut::from_column_major_slice_mut(w, self.out_dim, self.in_dim),
            &mut rest[..self.out_dim],
        )
    }

    /// `y = act(W x + b)`; `x` is `(in x B)`, `y` `(out x B)` with unit row stride.
    pub fn forward<T: Scalar>(
        &self,
        params: &[T],
        x: MatRef<'_, T>,
        mut y: MatMut<'_, T>,
        act: Act,
    ) {
        matmul(
            y.rb_mut(),
            Accum::Replace,
            self.w(params),
            x,
            T::ONE,
            Par::Seq,
        );
        kernels::bias_act(y, self.b(params), act);
    }

    /// Backward of the affine part given `dz`, the gradient of the pre-activation `W x + b`:
    /// writes `dW = dz x^T` and `db = sum_j dz[:, j]` into `grads`, and `dx = W^T dz` if asked.
    pub fn backward<T: Scalar>(
        &self,
        params: &[T],
        x: MatRef<'_, T>,
        dz: MatRef<'_, T>,
        grads: &mut [T],
        dx: Option<MatMut<'_, T>>,
    ) {
        let (dw, db) = self.split_grads(grads);
        kernels::row_sums(dz, db);
        self.backward_weights_input(params, x, dz, dw, dx);
    }

    /// [`Linear::forward`] when the first `rows` input rows are one-hot with the 1 of column `c`
    /// at row `ids[c]` (see [`Mlp::forward_one_hot`]); `x_rest` holds the other input rows.
    fn forward_one_hot<T: Scalar>(
        &self,
        params: &[T],
        x_rest: MatRef<'_, T>,
        rows: usize,
        ids: &[u32],
        mut y: MatMut<'_, T>,
        act: Act,
    ) {
        let (w, rest) = (self.w(params), self.in_dim - rows);
        matmul(
            y.rb_mut(),
            Accum::Replace,
            w.subcols(rows, rest),
            x_rest,
            T::ONE,
            Par::Seq,
        );
        for (c, &id) in ids.iter().enumerate() {
            let wc = kernels::col_ref(w, id as usize);
            for (o, &v) in kernels::col_mut(&mut y, c).iter_mut().zip(wc) {
                *o += v;
            }
        }
        kernels::bias_act(y, self.b(params), act);
    }

    /// The backward products of [`Linear::forward_one_hot`]: `dW[:, rows..] = dz x[rows..]^T`
    /// (`x_rest` holding those rows), `dW[:, id] = sum of dz[:, c]` over the columns `c` with
    /// that id (in column order), and `dx = W^T dz` if asked.
    #[allow(clippy::too_many_arguments)]
    fn backward_one_hot<T: Scalar>(
        &self,
        params: &[T],
        x_rest: MatRef<'_, T>,
        rows: usize,
        ids: &[u32],
        dz: MatRef<'_, T>,
        mut dw: MatMut<'_, T>,
        dx: Option<MatMut<'_, T>>,
    ) {
        let rest = self.in_dim - rows;
        matmul(
            dw.rb_mut().subcols_mut(rows, rest),
            Accum::Replace,
            dz,
            x_rest.transpose(),
            T::ONE,
            Par::Seq,
        );
        dw.rb_mut().subcols_mut(0, rows).fill(T::ZERO);
        for (c, &id) in ids.iter().enumerate() {
            let g = kernels::col_ref(dz, c);
            for (o, &v) in kernels::col_mut(&mut dw, id as usize).iter_mut().zip(g) {
                *o += v;
            }
        }
        if let Some(dx) = dx {
            matmul(
                dx,
                Accum::Replace,
                self.w(params).transpose(),
                dz,
                T::ONE,
                Par::Seq,
            );
        }
    }

    /// `dW = dz x^T`, `dx = W^T dz`: the two products of the backward pass.
    pub(crate) fn backward_weights_input<T: Scalar>(
        &self,
        params: &[T],
        x: MatRef<'_, T>,
        dz: MatRef<'_, T>,
        dw: MatMut<'_, T>,
        dx: Option<MatMut<'_, T>>,
    ) {
        matmul(dw, Accum::Replace, dz, x.transpose(), T::ONE, Par::Seq);
        if let Some(dx) = dx {
            matmul(
                dx,
                Accum::Replace,
                self.w(params).transpose(),
                dz,
                T::ONE,
                Par::Seq,
            );
        }
    }
}

/// The tanh layer (stateless; the forward output is what the backward needs).
///
/// ```
/// use faer::mat;
/// use sbppo::nn::Tanh;
///
/// let x = mat![[0.0f64, 0.5]];
/// let (mut y, mut dx) = (x.clone(), x.clone());
/// Tanh::forward(x.as_ref(), y.as_mut());
/// Tanh::backward(y.as_ref(), mat![[1.0, 1.0]].as_ref(), dx.as_mut());
/// assert_eq!((y[(0, 0)], dx[(0, 0)]), (0.0, 1.0));
/// assert!((dx[(0, 1)] - (1.0 - 0.5f64.tanh().powi(2))).abs() < 1e-15);
/// ```
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Tanh;

impl Tanh {
    /// `y = tanh(x)` (with [`Scalar::act_tanh`]).
    pub fn forward<T: Scalar>(x: MatRef<'_, T>, mut y: MatMut<'_, T>) {
        y.copy_from(x);
        elementwise(y, Act::Tanh);
    }
    /// `dx = dy * (1 - y^2)`, `y` being the forward output.
    pub fn backward<T: Scalar>(y: MatRef<'_, T>, dy: MatRef<'_, T>, dx: MatMut<'_, T>) {
        kernels::act_backward(y, dy, dx, None, Act::Tanh);
    }
}

/// The ReLU layer.
///
/// ```
/// use faer::mat;
/// use sbppo::nn::Relu;
///
/// let x = mat![[-1.0f64, 2.0]];
/// let (mut y, mut dx) = (x.clone(), x.clone());
/// Relu::forward(x.as_ref(), y.as_mut());
/// Relu::backward(y.as_ref(), mat![[3.0, 3.0]].as_ref(), dx.as_mut());
/// assert_eq!((y[(0, 0)], y[(0, 1)], dx[(0, 0)], dx[(0, 1)]), (0.0, 2.0, 0.0, 3.0));
/// ```
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Relu;

impl Relu {
    /// `y = max(x, 0)`.
    pub fn forward<T: Scalar>(x: MatRef<'_, T>, mut y: MatMut<'_, T>) {
        y.copy_from(x);
        elementwise(y, Act::Relu);
    }
    /// `dx = dy * [y > 0]`.
    pub fn backward<T: Scalar>(y: MatRef<'_, T>, dy: MatRef<'_, T>, dx: MatMut<'_, T>) {
        kernels::act_backward(y, dy, dx, None, Act::Relu);
    }
}

fn elementwise<T: Scalar>(mut y: MatMut<'_, T>, act: Act) {
    for j in 0..y.ncols() {
        for i in 0..y.nrows() {
            let v = y[(i, j)];
            y[(i, j)] = match act {
                Act::Identity => v,
                Act::Tanh => v.act_tanh(),
                Act::Relu => {
                    if v > T::ZERO {
                        v
                    } else {
                        T::ZERO
                    }
                }
            };
        }
    }
}

/// A stack of [`Linear`] layers with one activation after each (e.g. the Encoder
/// `Linear(obs,128)-tanh-Linear(128,128)-tanh`, or a head `Linear(128,128)-tanh-Linear(128,17)`;
/// see docs/scenario.md §2.1).
///
/// ```
/// use faer::{Mat, MatRef};
/// use sbppo::nn::{Act, Mlp, MlpWs, Owner, ParamLayout, Params};
/// use sbppo::rng::{Stream, stream};
///
/// let mut layout = ParamLayout::new();
/// let enc = Mlp::encoder(&mut layout, "enc", 4, 8, Owner::Actor);
/// let params: Params<f64> = Params::init(&layout, &mut stream(0, Stream::Init));
/// let x = Mat::<f64>::from_fn(4, 3, |i, j| (i + j) as f64 / 10.0); // 3 samples
/// let mut ws = MlpWs::new();
/// enc.forward(&params, x.as_ref(), &mut ws);
/// assert_eq!(enc.output(&ws).shape(), (8, 3));
/// // Backward of sum(h): every weight and bias gradient is written.
/// let mut grads = layout.zero_grads::<f64>();
/// enc.backward(&params, x.as_ref(), &mut ws, Mat::ones(8, 3).as_ref(), &mut grads, None);
/// assert!(grads.iter().all(|g| g.is_finite()) && grads.iter().any(|g| *g != 0.0));
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Mlp {
    /// The layers, input first.
    pub layers: Vec<Linear>,
    /// The activation after each layer.
    pub acts: Vec<Act>,
}

/// The per-thread cache and scratch of one [`Mlp`].
#[derive(Debug, Clone, Default)]
pub struct MlpWs<T> {
    outs: Vec<Buf<T>>,
    g: [Buf<T>; 2],
    cols: usize,
    /// After [`Mlp::forward_one_hot`] took the one-hot path: per column, the row of its 1 among
    /// the first `one_hot_rows` input rows (`one_hot_rows` is 0 after a plain forward).
    one_hot: Vec<u32>,
    one_hot_rows: usize,
}

impl<T: Scalar> MlpWs<T> {
    /// An empty workspace; buffers grow on the first forward.
    pub fn new() -> Self {
        MlpWs {
            outs: Vec::new(),
            g: [Buf::default(), Buf::default()],
            cols: 0,
            one_hot: Vec::new(),
            one_hot_rows: 0,
        }
    }
    pub(crate) fn footprint(&self, out: &mut Vec<(usize, usize)>) {
        out.extend(self.outs.iter().map(Buf::footprint));
        out.extend(self.g.iter().map(Buf::footprint));
        out.push((self.one_hot.as_ptr() as usize, self.one_hot.capacity()));
    }
}

/// The row of the single 1 of a one-hot `code` (all zeros but one 1), or `None` if it is not
/// one.
pub fn one_hot_id<T: Scalar>(code: &[T]) -> Option<u32> {
    // The first nonzero must be a 1 with only zeros after it.
    let id = code.iter().position(|&v| v != T::ZERO)?;
    (code[id] == T::ONE && code[id + 1..].iter().all(|&v| v == T::ZERO)).then_some(id as u32)
}

/// Whether every column of `x` has, in its first `rows` rows, a single 1 and zeros elsewhere;
/// if so `ids` holds the row of each column's 1.
fn one_hot_rows<T: Scalar>(x: MatRef<'_, T>, rows: usize, ids: &mut Vec<u32>) -> bool {
    ids.clear();
    for c in 0..x.ncols() {
        let Some(id) = one_hot_id(&kernels::col_ref(x, c)[..rows]) else {
            return false;
        };
        ids.push(id);
    }
    true
}

impl Mlp {
    /// A stack with sizes `dims[0] -> dims[1] -> ...`, layer `l` named `{prefix}.{l}`, with
    /// `acts[l]` after layer `l` and orthogonal gains `gains[l]`.
    pub fn new(
        layout: &mut ParamLayout,
        prefix: &str,
        dims: &[usize],
        acts: &[Act],
        gains: &[f64],
        owner: Owner,
    ) -> Self {
        assert!(dims.len() >= 2 && acts.len() == dims.len() - 1 && gains.len() == acts.len());
        let layers = (0..acts.len())
            .map(|l| {
                Linear::new(
                    layout,
                    &format!("{prefix}.{l}"),
                    dims[l],
                    dims[l + 1],
                    owner,
                    gains[l],
                )
            })
            .collect();
        Mlp {
            layers,
            acts: acts.to_vec(),
        }
    }

    /// The Encoder: `Linear(in,h)-tanh-Linear(h,h)-tanh`, gains sqrt 2.
    pub fn encoder(
        layout: &mut ParamLayout,
        prefix: &str,
        in_dim: usize,
        hidden: usize,
        owner: Owner,
    ) -> Self {
        let g = std::f64::consts::SQRT_2;
        Mlp::new(
            layout,
            prefix,
            &[in_dim, hidden, hidden],
            &[Act::Tanh, Act::Tanh],
            &[g, g],
            owner,
        )
    }

    /// Input features.
    pub fn in_dim(&self) -> usize {
        self.layers[0].in_dim
    }

    /// Output features.
    pub fn out_dim(&self) -> usize {
        self.layers[self.layers.len() - 1].out_dim
    }

    /// Forward on the `B = x.ncols()` columns of `x`, caching every layer's output in `ws`.
    pub fn forward<T: Scalar>(&self, params: &[T], x: MatRef<'_, T>, ws: &mut MlpWs<T>) {
        self.forward_one_hot(params, x, 0, ws);
    }

    /// [`Mlp::forward`] for inputs whose first `rows` rows are a one-hot code, such as the id
    /// block of an observation (docs/scenario.md §1.6): when every column's first `rows` values
    /// are all 0 but a single 1, the first layer computes `W[:, rows..] x[rows..] + W[:, id]`
    /// (a column gather instead of `rows` multiply-adds per output) and its backward scatters
    /// `dz` into the id columns of `dW`. The result is the plain forward's up to the summation
    /// order; any other input (or `rows` 0) takes the plain forward exactly. At 1,000 UAVs the
    /// id block is 1,000 of an observation's 1,085 values.
    pub fn forward_one_hot<T: Scalar>(
        &self,
        params: &[T],
        x: MatRef<'_, T>,
        rows: usize,
        ws: &mut MlpWs<T>,
    ) {
        assert_eq!(
            x.nrows(),
            self.in_dim(),
            "nn: Mlp input has the wrong number of rows"
        );
        ws.one_hot_rows = if rows > 0 && one_hot_rows(x, rows, &mut ws.one_hot) {
            rows
        } else {
            0
        };
        let first = if ws.one_hot_rows > 0 {
            x.subrows(rows, self.in_dim() - rows)
        } else {
            x
        };
        self.forward_from(params, first, ws);
    }

    /// [`Mlp::forward_one_hot`] with the one-hot code given instead of read: `x_rest` holds the
    /// input rows past the first `rows` (the one-hot block), and `ids[c]` the row of column
    /// `c`'s 1 in that block. The same bits as [`Mlp::forward_one_hot`] on the whole input,
    /// without reading (or storing) the `rows` values per column; its backward takes `x_rest`
    /// as the input.
    ///
    /// # Panics
    /// If `rows` is 0, a shape does not match or an id is not below `rows`.
    pub fn forward_ids<T: Scalar>(
        &self,
        params: &[T],
        x_rest: MatRef<'_, T>,
        rows: usize,
        ids: &[u32],
        ws: &mut MlpWs<T>,
    ) {
        assert!(
            rows > 0 && rows < self.in_dim(),
            "nn: one-hot rows out of range"
        );
        assert_eq!(
            x_rest.nrows(),
            self.in_dim() - rows,
            "nn: Mlp input has the wrong number of rows"
        );
        assert_eq!(ids.len(), x_rest.ncols(), "nn: one id per column");
        assert!(
            ids.iter().all(|&i| (i as usize) < rows),
            "nn: one-hot id out of range"
        );
        ws.one_hot.clear();
        ws.one_hot.extend_from_slice(ids);
        ws.one_hot_rows = rows;
        self.forward_from(params, x_rest, ws);
    }

    /// The layers on `first`: the whole input, or its rows past the one-hot block when
    /// `ws.one_hot_rows` is set.
    fn forward_from<T: Scalar>(&self, params: &[T], first: MatRef<'_, T>, ws: &mut MlpWs<T>) {
        let b = first.ncols();
        if ws.outs.len() != self.layers.len() {
            ws.outs.resize_with(self.layers.len(), Buf::default);
        }
        ws.cols = b;
        let mut prev: Option<&Buf<T>> = None;
        for ((layer, &act), out) in self.layers.iter().zip(&self.acts).zip(ws.outs.iter_mut()) {
            let y = out.mat_mut(layer.out_dim, b);
            match prev {
                Some(p) => layer.forward(params, p.mat(layer.in_dim, b), y, act),
                None if ws.one_hot_rows > 0 => {
                    layer.forward_one_hot(params, first, ws.one_hot_rows, &ws.one_hot, y, act)
                }
                None => layer.forward(params, first, y, act),
            }
            prev = Some(out);
        }
    }

    /// The output of the last forward, `(out x B)`.
    pub fn output<'a, T: Scalar>(&self, ws: &'a MlpWs<T>) -> MatRef<'a, T> {
        ws.outs[self.layers.len() - 1].mat(self.out_dim(), ws.cols)
    }

    /// Backward of the last forward: `dout` is the gradient w.r.t. the output. Writes every
    /// layer's weight and bias gradient into `grads`, and `dx` (gradient w.r.t. the input) if
    /// asked. `x` must be the forward's input (`x_rest` after [`Mlp::forward_ids`]).
    pub fn backward<T: Scalar>(
        &self,
        params: &[T],
        x: MatRef<'_, T>,
        ws: &mut MlpWs<T>,
        dout: MatRef<'_, T>,
        grads: &mut [T],
        mut dx: Option<MatMut<'_, T>>,
    ) {
        let b = ws.cols;
        let nl = self.layers.len();
        assert_eq!(
            dout.nrows(),
            self.out_dim(),
            "nn: Mlp output gradient has the wrong rows"
        );
        assert_eq!(
            dout.ncols(),
            b,
            "nn: Mlp output gradient has the wrong columns"
        );
        let MlpWs {
            outs,
            g,
            one_hot,
            one_hot_rows,
            ..
        } = ws;
        let [g0, g1] = g;
        let (mut cur, mut other) = (g0, g1);
        // dz of the last layer: dout itself for an identity output, else dout * act'(y).
        let last = &self.layers[nl - 1];
        let identity_out = self.acts[nl - 1] == Act::Identity;
        if !identity_out {
            let (_, db) = last.split_grads(grads);
            kernels::act_backward(
                outs[nl - 1].mat(last.out_dim, b),
                dout,
                cur.mat_mut(last.out_dim, b),
                Some(db),
                self.acts[nl - 1],
            );
        }
        for l in (0..nl).rev() {
            let layer = &self.layers[l];
            let dz: MatRef<'_, T> = if l == nl - 1 && identity_out {
                let (_, db) = layer.split_grads(grads);
                kernels::row_sums(dout, db);
                dout
            } else {
                cur.mat(layer.out_dim, b)
            };
            let (dw, _) = layer.split_grads(grads);
            if l == 0 {
                if *one_hot_rows > 0 {
                    let (rows, rest) = (*one_hot_rows, layer.in_dim - *one_hot_rows);
                    // The whole input, or its rows past the id block (after `forward_ids`).
                    let x_rest = if x.nrows() == rest {
                        x
                    } else {
                        x.subrows(rows, rest)
                    };
                    layer.backward_one_hot(params, x_rest, rows, one_hot, dz, dw, dx.take());
                } else {
                    layer.backward_weights_input(params, x, dz, dw, dx.take());
                }
                break;
            }
            // The previous layer's dz: W^T dz through its activation, with its bias gradient.
            let xin = outs[l - 1].mat(layer.in_dim, b);
            let mut dprev = other.mat_mut(layer.in_dim, b);
            layer.backward_weights_input(params, xin, dz, dw, Some(dprev.rb_mut()));
            let prev = &self.layers[l - 1];
            let (_, db) = prev.split_grads(grads);
            kernels::act_backward_inplace(
                outs[l - 1].mat(prev.out_dim, b),
                dprev,
                Some(db),
                self.acts[l - 1],
            );
            std::mem::swap(&mut cur, &mut other);
        }
    }
}
