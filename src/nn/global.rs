//! The global critic's encoder (§3.2.2, "global" critics): an [`Mlp`]-shaped encoder whose
//! input for agent `i` at step `t` is the agent-specific global state
//! `g(t, i) = [obs(t, i); obs(t, 0); ...; obs(t, n-1)]` (`d (n + 1)` features).
//!
//! The `d (n + 1) x B` input is never built. With the first weight split as
//! `W = [W_own | W_all]`, `W g(t, i) = W_own obs(t, i) + W_all s_t`, where `s_t` (the step's `n`
//! observations stacked, `d n` values) is column `t` of the observation slice read as a
//! `(d n x T)` matrix: one product over the `B` samples and one over the `T` steps.

use faer::linalg::matmul::matmul;
use faer::prelude::{Reborrow, ReborrowMut};
use faer::{Accum, MatMut, MatRef, Par};
use serde::{Deserialize, Serialize};

use super::kernels::{self, Act};
use super::layers::{Buf, Linear, Mlp, MlpWs};
use super::params::{Owner, ParamLayout};
use super::scalar::Scalar;

/// The first layer of the global encoder: `y(t, i) = act(W_own obs(t, i) + W_all s_t + b)`,
/// stored as one `Linear(d (n + 1), out)` (`W = [W_own | W_all]`).
///
/// ```
/// use sbppo::nn::{Act, GlobalLinear, Owner, ParamLayout, Params};
/// use sbppo::rng::{Stream, stream};
///
/// let (d, n, steps, out) = (3, 2, 4, 5);
/// let mut layout = ParamLayout::new();
/// let layer = GlobalLinear::new(&mut layout, "g", d, n, out, Owner::Critic, 1.0);
/// let params: Params<f64> = Params::init(&layout, &mut stream(0, Stream::Init));
/// let obs: Vec<f64> = (0..d * n * steps).map(|k| k as f64 / 10.0).collect();
/// let (mut y, mut c) = (faer::Mat::zeros(out, n * steps), faer::Mat::zeros(out, steps));
/// layer.forward(&params, &obs, steps, y.as_mut(), c.as_mut(), Act::Identity);
/// // Sample 1 of step 0 equals W [obs(0,1); obs(0,0); obs(0,1)] + b, built explicitly.
/// let w = layer.linear.w(&params);
/// let g = [&obs[3..6], &obs[0..6]].concat();
/// let y01: f64 = (0..g.len()).map(|k| w[(0, k)] * g[k]).sum::<f64>() + layer.linear.b(&params)[0];
/// assert!((y[(0, 1)] - y01).abs() < 1e-12);
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GlobalLinear {
    /// The weight `[W_own | W_all]` (`out x d (n + 1)`) and bias.
    pub linear: Linear,
    /// Observation length `d` of one agent.
    pub obs_dim: usize,
    /// Agents `n` per time step.
    pub n_agents: usize,
}

impl GlobalLinear {
    /// Registers `{prefix}.weight` (`out x d (n + 1)`, orthogonal with `gain`) and
    /// `{prefix}.bias`.
    pub fn new(
        layout: &mut ParamLayout,
        prefix: &str,
        obs_dim: usize,
        n_agents: usize,
        out_dim: usize,
        owner: Owner,
        gain: f64,
    ) -> Self {
        let in_dim = obs_dim * (n_agents + 1);
        GlobalLinear {
            linear: Linear::new(layout, prefix, in_dim, out_dim, owner, gain),
            obs_dim,
            n_agents,
        }
    }

    /// `y = act(W_own X + W_all S + b)` on the observation slice of `steps` steps
    /// (sample-major, `steps n` samples); `c` receives `W_all S` (`out x steps`).
    pub fn forward<T: Scalar>(
        &self,
        params: &[T],
        obs: &[T],
        steps: usize,
        mut y: MatMut<'_, T>,
        mut c: MatMut<'_, T>,
        act: Act,
    ) {
        let (d, n) = (self.obs_dim, self.n_agents);
        let (x, s) = self.inputs(obs, steps);
        let w = self.linear.w(params);
        matmul(
            y.rb_mut(),
            Accum::Replace,
            w.subcols(0, d),
            x,
            T::ONE,
            Par::Seq,
        );
        matmul(
            c.rb_mut(),
            Accum::Replace,
            w.subcols(d, d * n),
            s,
            T::ONE,
            Par::Seq,
        );
        kernels::bias_group_act(y, c.rb(), n, self.linear.b(params), act);
    }

    /// Backward given `dz`, the gradient of the pre-activation: `db = sum_j dz[:, j]`,
    /// `dW_own = dz X^T`, `dC[:, t] = sum_i dz[:, t n + i]`, `dW_all = dC S^T` (no input
    /// gradient: the input is the observations). `dc` is scratch (`out x steps`).
    pub fn backward<T: Scalar>(
        &self,
        obs: &[T],
        steps: usize,
        dz: MatRef<'_, T>,
        mut dc: MatMut<'_, T>,
        grads: &mut [T],
    ) {
        let (d, n) = (self.obs_dim, self.n_agents);
        let (x, s) = self.inputs(obs, steps);
        kernels::group_sums(dz, n, dc.rb_mut());
        let (mut dw, _) = self.linear.split_grads(grads);
        matmul(
            dw.rb_mut().subcols_mut(0, d),
            Accum::Replace,
            dz,
            x.transpose(),
            T::ONE,
            Par::Seq,
        );
        matmul(
            dw.subcols_mut(d, d * n),
            Accum::Replace,
            dc.rb(),
            s.transpose(),
            T::ONE,
            Par::Seq,
        );
    }

    /// The observations as `X` (`d x steps n`) and as `S` (`d n x steps`).
    fn inputs<'a, T: Scalar>(&self, obs: &'a [T], steps: usize) -> (MatRef<'a, T>, MatRef<'a, T>) {
        let (d, n) = (self.obs_dim, self.n_agents);
        let b = n * steps;
        assert!(obs.len() >= d * b, "nn: observation slice too short");
        (
            MatRef::from_column_major_slice(&obs[..d * b], d, b),
            MatRef::from_column_major_slice(&obs[..d * b], d * n, steps),
        )
    }
}

/// The global critic's encoder: [`GlobalLinear`]`(d (n + 1), h)`-tanh-`Linear(h, h)`-tanh, with
/// the tensors named as the plain encoder's (`{prefix}.0`, `{prefix}.1`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GlobalEncoder {
    /// The first layer, on the global state.
    pub first: GlobalLinear,
    /// The rest of the stack, on the first layer's output.
    pub rest: Mlp,
}

/// The per-thread cache of a [`GlobalEncoder`].
#[derive(Debug, Clone, Default)]
pub struct GlobalWs<T> {
    y: Buf<T>,
    c: Buf<T>,
    dy: Buf<T>,
    rest: MlpWs<T>,
    steps: usize,
}

impl<T: Scalar> GlobalWs<T> {
    /// An empty workspace.
    pub fn new() -> Self {
        GlobalWs {
            y: Buf::default(),
            c: Buf::default(),
            dy: Buf::default(),
            rest: MlpWs::new(),
            steps: 0,
        }
    }
    pub(crate) fn footprint(&self, out: &mut Vec<(usize, usize)>) {
        out.extend([self.y.footprint(), self.c.footprint(), self.dy.footprint()]);
        self.rest.footprint(out);
    }
}

impl GlobalEncoder {
    /// Registers `{prefix}.0` (the global layer) and `{prefix}.1`, gains sqrt 2.
    pub fn new(
        layout: &mut ParamLayout,
        prefix: &str,
        obs_dim: usize,
        n_agents: usize,
        hidden: usize,
        owner: Owner,
    ) -> Self {
        let g = std::f64::consts::SQRT_2;
        let first = GlobalLinear::new(
            layout,
            &format!("{prefix}.0"),
            obs_dim,
            n_agents,
            hidden,
            owner,
            g,
        );
        let second = Linear::new(layout, &format!("{prefix}.1"), hidden, hidden, owner, g);
        GlobalEncoder {
            first,
            rest: Mlp {
                layers: vec![second],
                acts: vec![Act::Tanh],
            },
        }
    }

    /// Output features.
    pub fn out_dim(&self) -> usize {
        self.rest.out_dim()
    }

    /// Forward on the observation slice of `steps` steps (`steps n` samples).
    pub fn forward<T: Scalar>(&self, params: &[T], obs: &[T], steps: usize, ws: &mut GlobalWs<T>) {
        let (h, b) = (self.first.linear.out_dim, steps * self.first.n_agents);
        ws.steps = steps;
        let GlobalWs { y, c, rest, .. } = ws;
        let c = c.mat_mut(h, steps);
        self.first
            .forward(params, obs, steps, y.mat_mut(h, b), c, Act::Tanh);
        self.rest.forward(params, y.mat(h, b), rest);
    }

    /// The output of the last forward, `(h x B)`.
    pub fn output<'a, T: Scalar>(&self, ws: &'a GlobalWs<T>) -> MatRef<'a, T> {
        self.rest.output(&ws.rest)
    }

    /// Backward of the last forward given the output gradient `dout`; writes every gradient of
    /// the encoder into `grads`.
    pub fn backward<T: Scalar>(
        &self,
        params: &[T],
        obs: &[T],
        ws: &mut GlobalWs<T>,
        dout: MatRef<'_, T>,
        grads: &mut [T],
    ) {
        let steps = ws.steps;
        let (h, b) = (self.first.linear.out_dim, steps * self.first.n_agents);
        let GlobalWs { y, c, dy, rest, .. } = ws;
        let y = y.mat(h, b);
        self.rest
            .backward(params, y, rest, dout, grads, Some(dy.mat_mut(h, b)));
        let (_, db) = self.first.linear.split_grads(grads);
        kernels::act_backward_inplace(y, dy.mat_mut(h, b), Some(db), Act::Tanh);
        self.first
            .backward(obs, steps, dy.mat(h, b), c.mat_mut(h, steps), grads);
    }
}
