//! A self-contained throughput measurement of the network passes: forward plus backward of
//! `gcn-shared` in f32 on a PPO minibatch (125 steps x 10 agents = 1,250 columns, obs 95), next
//! to faer's own rate on a large square f32 product, both single-threaded (`Par::Seq`).
//! `benches/nn.rs` runs the same passes under criterion.

use std::fmt;
use std::time::Instant;

use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, MatRef, Par};
use rand::RngExt;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::nn::{Arch, Grads, Model, ModelConfig, Params, SharedReach, Workspace};

/// What [`measure`] runs.
#[derive(Debug, Clone, PartialEq)]
pub struct NnBenchConfig {
    /// Architecture (`gcn-shared`).
    pub arch: Arch,
    /// Time steps per minibatch (125).
    pub steps: usize,
    /// Agents (10).
    pub n_agents: usize,
    /// Observation length (95).
    pub obs_dim: usize,
    /// Timed repetitions of the network passes (the fastest counts).
    pub repeats: usize,
    /// Side of the square reference product (1024).
    pub matmul_size: usize,
    /// Timed repetitions of the reference product.
    pub matmul_repeats: usize,
    /// Steps of the forward-only rollout batch (1: the rollout forwards one scenario's 10
    /// agents at a time, docs/scenario.md §4).
    pub rollout_steps: usize,
    /// Which heads' gradients enter the shared backbone (the paper's critic-only update).
    pub reach: SharedReach,
}

impl Default for NnBenchConfig {
    fn default() -> Self {
        NnBenchConfig {
            arch: Arch::GcnShared,
            steps: 125,
            n_agents: 10,
            obs_dim: 95,
            repeats: 30,
            matmul_size: 1024,
            matmul_repeats: 10,
            rollout_steps: 1,
            reach: SharedReach::CRITIC,
        }
    }
}

/// Figures of one [`measure`] run.
#[derive(Debug, Clone, PartialEq)]
pub struct NnBenchReport {
    /// Architecture measured.
    pub arch: Arch,
    /// Columns per minibatch.
    pub cols: usize,
    /// Parameters of the network.
    pub params: usize,
    /// Fastest forward, seconds.
    pub forward_s: f64,
    /// Fastest backward, seconds.
    pub backward_s: f64,
    /// Fastest forward + backward, seconds.
    pub fwd_bwd_s: f64,
    /// Minibatch samples per second through forward + backward.
    pub samples_per_s: f64,
    /// Analytic matmul FLOPs of one forward + backward (2 m n k per product).
    pub flops: u64,
    /// Achieved GFLOP/s of forward + backward.
    pub gflops: f64,
    /// Achieved GFLOP/s of the forward alone.
    pub forward_gflops: f64,
    /// Achieved GFLOP/s of the backward alone.
    pub backward_gflops: f64,
    /// faer's GFLOP/s on the square reference product.
    pub matmul_gflops: f64,
    /// Side of the reference product.
    pub matmul_size: usize,
    /// `gflops / matmul_gflops`.
    pub ratio: f64,
    /// Columns of the forward-only rollout batch.
    pub rollout_cols: usize,
    /// Fastest forward-only rollout batch, microseconds.
    pub rollout_forward_us: f64,
}

impl fmt::Display for NnBenchReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "arch: {}", self.arch)?;
        writeln!(f, "precision: f32")?;
        writeln!(f, "threads: 1 (Par::Seq)")?;
        writeln!(f, "minibatch_cols: {}", self.cols)?;
        writeln!(f, "params: {}", self.params)?;
        writeln!(f, "forward_ms: {:.3}", self.forward_s * 1e3)?;
        writeln!(f, "backward_ms: {:.3}", self.backward_s * 1e3)?;
        writeln!(f, "fwd_bwd_ms: {:.3}", self.fwd_bwd_s * 1e3)?;
        writeln!(f, "samples_per_s: {:.0}", self.samples_per_s)?;
        writeln!(f, "matmul_flops_per_pass: {}", self.flops)?;
        writeln!(f, "fwd_bwd_gflops: {:.1}", self.gflops)?;
        writeln!(f, "forward_gflops: {:.1}", self.forward_gflops)?;
        writeln!(f, "backward_gflops: {:.1}", self.backward_gflops)?;
        writeln!(f, "large_matmul: {0}x{0}x{0} f32", self.matmul_size)?;
        writeln!(f, "large_matmul_gflops: {:.1}", self.matmul_gflops)?;
        writeln!(f, "ratio: {:.3}", self.ratio)?;
        writeln!(f, "rollout_forward_cols: {}", self.rollout_cols)?;
        write!(f, "rollout_forward_us: {:.1}", self.rollout_forward_us)
    }
}

/// Fixed benchmark inputs: observations, adjacency, loss gradients.
#[derive(Debug, Clone)]
pub struct BenchData {
    /// The model.
    pub model: Model,
    /// Its parameters (seed 7).
    pub params: Params<f32>,
    /// `obs_dim x steps n` observations, sample-major.
    pub obs: Vec<f32>,
    /// `steps n n` adjacency.
    pub adj: Vec<f32>,
    /// `n_actions x steps n` logit gradients.
    pub dlogits: Vec<f32>,
    /// `steps n` value gradients.
    pub dvalues: Vec<f32>,
    /// Time steps.
    pub steps: usize,
}

/// Observation-like values (an id one-hot, 0/1 bits, values in [-1, 1]) and the adjacency of a
/// drifting swarm (docs/scenario.md §1.1-style connected placement, comm range 30 on a 200 map,
/// random velocity updates), all from a fixed seed.
pub fn bench_data(arch: Arch, steps: usize, n: usize, obs_dim: usize) -> BenchData {
    let model = Model::new(ModelConfig {
        arch,
        obs_dim,
        n_agents: n,
        ..ModelConfig::default()
    })
    .expect("valid bench model");
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let params = model.init_params::<f32, _>(&mut rng);
    let mut pos: Vec<(f64, f64)> = Vec::with_capacity(n);
    pos.push((rng.random_range(40.0..160.0), rng.random_range(40.0..160.0)));
    while pos.len() < n {
        let (px, py) = pos[rng.random_range(0..pos.len())];
        let r = 30.0 * rng.random::<f64>().sqrt();
        let th = std::f64::consts::TAU * rng.random::<f64>();
        let q = (
            (px + r * th.cos()).clamp(0.0, 200.0),
            (py + r * th.sin()).clamp(0.0, 200.0),
        );
        pos.push(q);
    }
    let mut vel = vec![(0.0f64, 0.0f64); n];
    let mut obs = vec![0.0f32; obs_dim * n * steps];
    let mut adj = vec![0.0f32; n * n * steps];
    for t in 0..steps {
        for i in 0..n {
            let o = &mut obs[(t * n + i) * obs_dim..(t * n + i + 1) * obs_dim];
            for (k, v) in o.iter_mut().enumerate() {
                *v = if k < n {
                    f32::from(u8::from(k == i))
                } else if k < n + 20 {
                    f32::from(u8::from(rng.random_bool(0.5)))
                } else {
                    rng.random_range(-1.0f32..1.0)
                };
            }
            for j in 0..n {
                let d = ((pos[i].0 - pos[j].0).powi(2) + (pos[i].1 - pos[j].1).powi(2)).sqrt();
                adj[t * n * n + i * n + j] = f32::from(u8::from(d <= 30.0));
            }
        }
        for (p, v) in pos.iter_mut().zip(vel.iter_mut()) {
            v.0 = 0.8 * v.0 + rng.random_range(-1.0..1.0);
            v.1 = 0.8 * v.1 + rng.random_range(-1.0..1.0);
            p.0 = (p.0 + v.0).clamp(0.0, 200.0);
            p.1 = (p.1 + v.1).clamp(0.0, 200.0);
        }
    }
    let b = n * steps;
    let na = model.config().n_actions;
    let dlogits = (0..na * b)
        .map(|_| rng.random_range(-1e-3f32..1e-3))
        .collect();
    let dvalues = (0..b).map(|_| rng.random_range(-1e-3f32..1e-3)).collect();
    BenchData {
        model,
        params,
        obs,
        adj,
        dlogits,
        dvalues,
        steps,
    }
}

impl BenchData {
    /// One forward on the whole minibatch.
    pub fn forward(&self, ws: &mut Workspace<f32>) {
        self.model
            .forward(&self.params, ws, &self.obs, &self.adj, self.steps);
    }

    /// One backward of the last forward.
    pub fn backward(
        &self,
        ws: &mut Workspace<f32>,
        reach: SharedReach,
        ga: &mut Grads<f32>,
        gc: &mut Grads<f32>,
    ) {
        let b = self.steps * self.model.config().n_agents;
        let dl = MatRef::from_column_major_slice(&self.dlogits, self.model.config().n_actions, b);
        self.model
            .backward(&self.params, ws, dl, &self.dvalues, reach, ga, gc);
    }

    /// A forward on the first `steps` time steps only (the rollout batch).
    pub fn forward_steps(&self, ws: &mut Workspace<f32>, steps: usize) {
        let c = self.model.config();
        let b = steps * c.n_agents;
        self.model.forward(
            &self.params,
            ws,
            &self.obs[..b * c.obs_dim],
            &self.adj[..steps * c.n_agents * c.n_agents],
            steps,
        );
    }
}

/// The reference product: an `s x s x s` f32 product with faer, `Par::Seq`.
#[derive(Debug, Clone)]
pub struct SquareMatmul {
    a: Mat<f32>,
    b: Mat<f32>,
    c: Mat<f32>,
}

impl SquareMatmul {
    /// Fixed `s x s` operands, and one warm-up product.
    pub fn new(s: usize) -> Self {
        let a = Mat::<f32>::from_fn(s, s, |i, j| ((i * 7 + j * 3) % 17) as f32 / 17.0 - 0.5);
        let b = Mat::<f32>::from_fn(s, s, |i, j| ((i * 5 + j * 11) % 13) as f32 / 13.0 - 0.5);
        let mut m = SquareMatmul {
            a,
            b,
            c: Mat::<f32>::zeros(s, s),
        };
        m.gflops();
        m
    }

    /// The rate of one product, GFLOP/s.
    pub fn gflops(&mut self) -> f64 {
        let t0 = Instant::now();
        matmul(
            self.c.as_mut(),
            Accum::Replace,
            self.a.as_ref(),
            self.b.as_ref(),
            1.0,
            Par::Seq,
        );
        let t = t0.elapsed().as_secs_f64();
        std::hint::black_box(&self.c);
        2.0 * (self.a.nrows() as f64).powi(3) / t / 1e9
    }
}

/// faer's rate on an `s x s x s` f32 product, `Par::Seq`, fastest of `repeats` (GFLOP/s).
pub fn square_matmul_gflops(s: usize, repeats: usize) -> f64 {
    let mut m = SquareMatmul::new(s);
    (0..repeats.max(1)).map(|_| m.gflops()).fold(0.0, f64::max)
}

/// Runs the measurement (a few seconds with the defaults).
pub fn measure(cfg: &NnBenchConfig) -> NnBenchReport {
    let data = bench_data(cfg.arch, cfg.steps, cfg.n_agents, cfg.obs_dim);
    let model = &data.model;
    let mut ws = Workspace::new();
    let mut ga = model.zero_grads::<f32>();
    let mut gc = model.zero_grads::<f32>();
    for _ in 0..3 {
        data.forward(&mut ws);
        data.backward(&mut ws, cfg.reach, &mut ga, &mut gc);
    }
    let (mut fwd, mut bwd, mut both) = (f64::INFINITY, f64::INFINITY, f64::INFINITY);
    for _ in 0..cfg.repeats.max(1) {
        let t0 = Instant::now();
        data.forward(&mut ws);
        let t1 = Instant::now();
        data.backward(&mut ws, cfg.reach, &mut ga, &mut gc);
        let t2 = Instant::now();
        fwd = fwd.min((t1 - t0).as_secs_f64());
        bwd = bwd.min((t2 - t1).as_secs_f64());
        both = both.min((t2 - t0).as_secs_f64());
    }
    std::hint::black_box((&ga, &gc));
    let mut rws = Workspace::new();
    data.forward_steps(&mut rws, cfg.rollout_steps);
    let mut roll = f64::INFINITY;
    for _ in 0..cfg.repeats.max(1) * 10 {
        let t0 = Instant::now();
        data.forward_steps(&mut rws, cfg.rollout_steps);
        roll = roll.min(t0.elapsed().as_secs_f64());
    }
    let (ff, bf) = model.matmul_flops(cfg.steps, cfg.reach);
    let flops = ff + bf;
    let gflops = flops as f64 / both / 1e9;
    let matmul_gflops = square_matmul_gflops(cfg.matmul_size, cfg.matmul_repeats);
    let cols = cfg.steps * cfg.n_agents;
    NnBenchReport {
        arch: cfg.arch,
        cols,
        params: model.n_params(),
        forward_s: fwd,
        backward_s: bwd,
        fwd_bwd_s: both,
        samples_per_s: cols as f64 / both,
        flops,
        gflops,
        forward_gflops: ff as f64 / fwd / 1e9,
        backward_gflops: bf as f64 / bwd / 1e9,
        matmul_gflops,
        matmul_size: cfg.matmul_size,
        ratio: gflops / matmul_gflops,
        rollout_cols: cfg.rollout_steps * cfg.n_agents,
        rollout_forward_us: roll * 1e6,
    }
}
