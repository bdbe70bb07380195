//! Finite-difference checks of the layers (f64), on observations and adjacency from the
//! environment with fixed seeds. Error measure everywhere: `rel = |a - n| / max(|a| + |n|,
//! floor)` (a = analytic, n = central difference with step h); each test states h, floor and
//! the tolerance on the worst coordinate.

mod common;

use common::fd::{self, Worst};
use faer::{Mat, MatMut, MatRef};
use sbppo::nn::init::init_layout;
use sbppo::nn::scalar::tanh_f32_rational;
use sbppo::nn::{
    Act, Adjacency, AggWs, GlobalEncoder, GlobalWs, GraphAggregator, Linear, ListMixing, Mlp,
    MlpWs, Owner, ParamLayout, Relu, Tanh, mix_backward, mix_forward, mix_forward_lists,
    mixing_lists, mixing_matrices, transpose_lists,
};
use sbppo::rng::{Stream, stream};

/// Step of the five-point central differences of smooth (non-affine) functions.
const H: f64 = 1e-4;
/// Step for affine functions (exact up to rounding, so a large step only cuts rounding).
const H_AFFINE: f64 = 1e-2;

/// Init from the layout, plus uniform noise in [-0.1, 0.1) so that biases are not zero.
fn random_params(layout: &ParamLayout, seed: u64) -> Vec<f64> {
    let mut p = init_layout(layout, &mut stream(seed, Stream::Init));
    for (v, e) in p
        .iter_mut()
        .zip(fd::uniform(seed + 1, layout.len(), -0.1, 0.1))
    {
        *v += e;
    }
    p
}

/// `sum_ij g_ij m_ij`, column-major order.
fn dot(m: MatRef<'_, f64>, g: &[f64]) -> f64 {
    let r = m.nrows();
    fd::sum(
        (0..m.ncols())
            .flat_map(|j| (0..r).map(move |i| (i, j)))
            .map(|(i, j)| m[(i, j)] * g[i + j * r]),
    )
}

fn flat(m: MatRef<'_, f64>) -> Vec<f64> {
    let mut v = Vec::with_capacity(m.nrows() * m.ncols());
    for j in 0..m.ncols() {
        for i in 0..m.nrows() {
            v.push(m[(i, j)]);
        }
    }
    v
}

#[test]
fn tanh_f32_rational_is_accurate() {
    // Tolerance: max |fast(x) - tanh(x)| <= 4e-7 (3.4 f32 epsilons; measured 2.57e-7, and
    // 3.25e-7 with the polynomials in separate products and sums, near |x| = 5.9, where tanh
    // is within 1e-5 of 1) on [-12, 12] in
    // steps of 1e-4 and at a few special points; |fast| <= 1; odd.
    let mut worst = 0.0f64;
    let mut k = -120_000i32;
    while k <= 120_000 {
        let x = k as f32 * 1e-4;
        let y = tanh_f32_rational(x);
        let e = (f64::from(y) - f64::from(x).tanh()).abs();
        worst = worst.max(e);
        assert!(y.abs() <= 1.0, "|tanh({x})| > 1");
        assert_eq!(y, -tanh_f32_rational(-x), "not odd at {x}");
        k += 1;
    }
    for x in [0.0f32, 1e-30, 3.9e-4, 4.1e-4, 7.9, 8.0, 1e4, f32::INFINITY] {
        let e = (f64::from(tanh_f32_rational(x)) - f64::from(x).tanh()).abs();
        worst = worst.max(e);
    }
    assert!(tanh_f32_rational(f32::NAN).is_nan());
    println!("fast f32 tanh: max abs error {worst:.3e}");
    assert!(worst <= 4e-7, "max abs error {worst:e}");
}

#[test]
fn linear_fd_weights_bias_input() {
    // The layer is affine, so the difference quotient is exact up to rounding: h = 1e-2
    // (five-point), floor 1e-8, tolerance 1e-8.
    let (n, d) = common::env_dims();
    let (obs, _) = common::env_batch(11, 3);
    let b = 3 * n;
    let mut layout = ParamLayout::new();
    let lin = Linear::new(&mut layout, "l", d, 32, Owner::Actor, 2f64.sqrt());
    let mut p = random_params(&layout, 1);
    let g = fd::uniform(2, 32 * b, -1.0, 1.0);
    let mut x = obs.clone();
    let mut y = Mat::<f64>::zeros(32, b);
    let mut grads = vec![0.0; layout.len()];
    let mut dx = Mat::<f64>::zeros(d, b);
    let dz = MatRef::from_column_major_slice(&g, 32, b);
    lin.backward(
        &p,
        MatRef::from_column_major_slice(&x, d, b),
        dz,
        &mut grads,
        Some(dx.as_mut()),
    );

    let mut f = |p: &[f64]| {
        lin.forward(
            p,
            MatRef::from_column_major_slice(&obs, d, b),
            y.as_mut(),
            Act::Identity,
        );
        dot(y.as_ref(), &g)
    };
    fd::check(
        "linear weight",
        &mut f,
        &mut p,
        &grads,
        fd::coords(3, d * 32, 300),
        H_AFFINE,
        1e-8,
        1e-8,
    );
    let bias: Vec<usize> = layout.tensors()[lin.bias].range().collect();
    fd::check(
        "linear bias",
        &mut f,
        &mut p,
        &grads,
        bias,
        H_AFFINE,
        1e-8,
        1e-8,
    );

    let mut y2 = Mat::<f64>::zeros(32, b);
    let pc = p.clone();
    let mut fx = |x: &[f64]| {
        lin.forward(
            &pc,
            MatRef::from_column_major_slice(x, d, b),
            y2.as_mut(),
            Act::Identity,
        );
        dot(y2.as_ref(), &g)
    };
    let dxf = flat(dx.as_ref());
    fd::check(
        "linear input",
        &mut fx,
        &mut x,
        &dxf,
        fd::coords(4, d * b, 300),
        H_AFFINE,
        1e-8,
        1e-8,
    );
}

#[test]
fn tanh_fd() {
    // h = 1e-4, floor 1e-8, tolerance 1e-6.
    let (n, d) = common::env_dims();
    let (obs, _) = common::env_batch(12, 2);
    let b = 2 * n;
    let mut x: Vec<f64> = obs
        .iter()
        .zip(fd::uniform(5, d * b, -2.0, 2.0))
        .map(|(o, e)| o + e)
        .collect();
    let g = fd::uniform(6, d * b, -1.0, 1.0);
    let mut y = Mat::<f64>::zeros(d, b);
    Tanh::forward(MatRef::from_column_major_slice(&x, d, b), y.as_mut());
    let mut dx = Mat::<f64>::zeros(d, b);
    Tanh::backward(
        y.as_ref(),
        MatRef::from_column_major_slice(&g, d, b),
        dx.as_mut(),
    );
    let dxf = flat(dx.as_ref());
    let mut f = |x: &[f64]| {
        Tanh::forward(MatRef::from_column_major_slice(x, d, b), y.as_mut());
        dot(y.as_ref(), &g)
    };
    fd::check("tanh", &mut f, &mut x, &dxf, 0..d * b, H, 1e-8, 1e-6);
}

#[test]
fn relu_fd_away_from_kinks() {
    // Inputs with |x| >= 0.01, so x +- 2h never crosses 0 and the function is linear along
    // every probe: h = 1e-3 (five-point), floor 1e-8, tolerance 1e-8.
    let (n, d) = common::env_dims();
    let (obs, _) = common::env_batch(13, 2);
    let b = 2 * n;
    let mut x: Vec<f64> = obs
        .iter()
        .zip(fd::uniform(7, d * b, -1.0, 1.0))
        .map(|(o, e)| {
            let v = o + e - 0.5;
            if v.abs() < 0.01 { 0.5 } else { v }
        })
        .collect();
    let g = fd::uniform(8, d * b, -1.0, 1.0);
    let mut y = Mat::<f64>::zeros(d, b);
    Relu::forward(MatRef::from_column_major_slice(&x, d, b), y.as_mut());
    let mut dx = Mat::<f64>::zeros(d, b);
    Relu::backward(
        y.as_ref(),
        MatRef::from_column_major_slice(&g, d, b),
        dx.as_mut(),
    );
    let dxf = flat(dx.as_ref());
    assert!(dxf.contains(&0.0) && dxf.iter().any(|v| *v != 0.0));
    let mut f = |x: &[f64]| {
        Relu::forward(MatRef::from_column_major_slice(x, d, b), y.as_mut());
        dot(y.as_ref(), &g)
    };
    fd::check("relu", &mut f, &mut x, &dxf, 0..d * b, 1e-3, 1e-8, 1e-8);
}

#[test]
fn mlp_two_layer_fd() {
    // The encoder of docs/scenario.md §2.1, Linear(95,128)-tanh-Linear(128,128)-tanh, and a relu
    // stack Linear(95,8)-relu-Linear(8,4): 200 coordinates per tensor and 300 input coordinates. h
    // = 1e-4 (five-point), floor 1e-8, tolerance 1e-6. For the relu stack the parameter seed is
    // searched (deterministically) until every pre-activation is at least 2e-3 away from the kink;
    // a step of 2h moves a pre-activation by at most about 2e-4 here.
    let (n, d) = common::env_dims();
    let (obs, _) = common::env_batch(14, 2);
    let b = 2 * n;
    let x = MatRef::from_column_major_slice(&obs, d, b);
    for relu in [false, true] {
        let mut layout = ParamLayout::new();
        let mlp = if relu {
            Mlp::new(
                &mut layout,
                "m",
                &[d, 8, 4],
                &[Act::Relu, Act::Identity],
                &[1.4, 1.0],
                Owner::Critic,
            )
        } else {
            Mlp::encoder(&mut layout, "enc", d, 128, Owner::Actor)
        };
        let out = mlp.out_dim();
        let mut p = random_params(&layout, 20);
        if relu {
            let mut z = Mat::<f64>::zeros(8, b);
            let margin = |p: &[f64], z: &mut Mat<f64>| {
                mlp.layers[0].forward(p, x, z.as_mut(), Act::Identity);
                flat(z.as_ref())
                    .iter()
                    .fold(f64::INFINITY, |m, v| m.min(v.abs()))
            };
            let seed = (100..200u64)
                .find(|s| margin(&random_params(&layout, *s), &mut z) >= 2e-3)
                .expect("a seed");
            p = random_params(&layout, seed);
            let m = margin(&p, &mut z);
            println!("relu stack: param seed {seed}, smallest |pre-activation| {m:.2e}");
            let zeros = flat(z.as_ref()).iter().filter(|v| **v < 0.0).count();
            assert!(
                zeros > 0 && zeros < 8 * b,
                "both relu branches are exercised"
            );
        }
        let g = fd::uniform(21, out * b, -1.0, 1.0);
        let mut ws = MlpWs::new();
        mlp.forward(&p, x, &mut ws);
        let mut grads = vec![0.0; layout.len()];
        let mut dx = Mat::<f64>::zeros(d, b);
        mlp.backward(
            &p,
            x,
            &mut ws,
            MatRef::from_column_major_slice(&g, out, b),
            &mut grads,
            Some(dx.as_mut()),
        );
        let name = if relu { "relu mlp" } else { "encoder" };
        let mut f = |p: &[f64]| {
            let mut ws = MlpWs::new();
            mlp.forward(p, MatRef::from_column_major_slice(&obs, d, b), &mut ws);
            dot(mlp.output(&ws), &g)
        };
        fd::check_tensors(
            name, &layout, &mut f, &mut p, &grads, 30, 200, H, 1e-8, 1e-6,
        );
        let pc = p.clone();
        let mut xs = obs.clone();
        let mut fx = |x: &[f64]| {
            let mut ws = MlpWs::new();
            mlp.forward(&pc, MatRef::from_column_major_slice(x, d, b), &mut ws);
            dot(mlp.output(&ws), &g)
        };
        let dxf = flat(dx.as_ref());
        fd::check(
            &format!("{name} input"),
            &mut fx,
            &mut xs,
            &dxf,
            fd::coords(40, d * b, 300),
            H,
            1e-8,
            1e-6,
        );
    }
}

/// Dense reference: `h = alpha x + (1 - alpha) D^-1/2 A D^-1/2 x` per step, from the formula.
fn aggregate_reference(x: MatRef<'_, f64>, adj: &[f64], n: usize, alpha: f64) -> Mat<f64> {
    let steps = x.ncols() / n;
    let mut h = Mat::<f64>::zeros(x.nrows(), x.ncols());
    for t in 0..steps {
        let a = |i: usize, j: usize| adj[t * n * n + i * n + j];
        let deg: Vec<f64> = (0..n).map(|i| (0..n).map(|j| a(i, j)).sum()).collect();
        for i in 0..n {
            for r in 0..x.nrows() {
                let mut y = 0.0;
                for j in 0..n {
                    y += a(i, j) / (deg[i].sqrt() * deg[j].sqrt()) * x[(r, t * n + j)];
                }
                h[(r, t * n + i)] = alpha * x[(r, t * n + i)] + (1.0 - alpha) * y;
            }
        }
    }
    h
}

/// The neighbour lists of dense adjacency (`steps n n`, unit diagonal): row `t n + i` lists the
/// `j != i` with `A_ij != 0`; `start` offset by `base` (a subslice of a larger store).
fn to_lists(adj: &[f64], n: usize, base: u32) -> (Vec<u32>, Vec<u32>) {
    let (mut start, mut nbrs) = (vec![base], vec![0; base as usize]);
    for row in adj.chunks_exact(n).enumerate() {
        let i = row.0 % n;
        nbrs.extend(
            (0..n)
                .filter(|&j| j != i && row.1[j] != 0.0)
                .map(|j| j as u32),
        );
        start.push(nbrs.len() as u32);
    }
    (start, nbrs)
}

/// Checks the aggregator with dense adjacency, then with the same graph as neighbour lists.
/// The lists `start` / `nbrs` of `n` agents (offsets from `start[0]`, `nbrs` padded before it
/// alike) without every link `(i, j)` with `i > j` and `(i + j) % m == 1`: one direction of
/// some links dropped, so the lists are not symmetric.
fn drop_links(start: &[u32], nbrs: &[u32], n: usize, m: usize) -> (Vec<u32>, Vec<u32>) {
    let base = start[0];
    let (mut s2, mut n2) = (vec![base], vec![0u32; base as usize]);
    for c in 0..start.len() - 1 {
        let i = c % n;
        for &j in &nbrs[start[c] as usize..start[c + 1] as usize] {
            if !(i > j as usize && (i + j as usize) % m == 1) {
                n2.push(j);
            }
        }
        s2.push(n2.len() as u32);
    }
    (s2, n2)
}

/// The per-edge mixing's backward pass as the aggregator runs it: the gather of
/// [`mix_forward_lists`] over the transposed lists.
fn backward_lists<T: sbppo::nn::scalar::Scalar>(
    start: &[u32],
    self_w: &[T],
    cols: &[u32],
    inv: &[f64],
    alpha: f64,
    dh: MatRef<'_, T>,
    dx: MatMut<'_, T>,
) {
    let (mut ts, mut tw, mut tc) = (Vec::new(), Vec::new(), Vec::new());
    transpose_lists(start, cols, inv, alpha, &mut ts, &mut tw, &mut tc);
    mix_forward_lists(&ts, self_w, &tw, &tc, dh, dx);
}

/// The per-edge loops written plainly, as a reference for the kernels' bits: `h_c = P_cc x_c`,
/// then `h_c += P_ce x_cols[e]` edge by edge (forward); `dx_c = P_cc dh_c`, then
/// `dx_cols[e] += P_ce dh_c` for every column `c` and edge `e` in order (backward).
fn plain_lists<T: sbppo::nn::scalar::Scalar>(
    start: &[u32],
    self_w: &[T],
    edge_w: &[T],
    cols: &[u32],
    x: &[T],
    rows: usize,
    backward: bool,
) -> Vec<T> {
    let b = start.len() - 1;
    let base = start[0] as usize;
    let mut out = vec![T::ZERO; rows * b];
    for c in 0..b {
        for k in 0..rows {
            out[c * rows + k] = self_w[c] * x[c * rows + k];
        }
    }
    for c in 0..b {
        for e in start[c] as usize - base..start[c + 1] as usize - base {
            let j = cols[e] as usize;
            for k in 0..rows {
                if backward {
                    out[j * rows + k] += edge_w[e] * x[c * rows + k];
                } else {
                    out[c * rows + k] += edge_w[e] * x[j * rows + k];
                }
            }
        }
    }
    out
}

fn check_aggregator(name: &str, obs: &[f64], adj: &[f64], alpha: f64) {
    check_aggregator_with(name, obs, adj, alpha, false);
    check_aggregator_with(&format!("{name}, lists"), obs, adj, alpha, true);
}

fn check_aggregator_with(name: &str, obs: &[f64], adj: &[f64], alpha: f64, lists: bool) {
    // Forward against the dense formula: max abs difference <= 1e-12.
    // Backward: every encoder tensor, 150 coordinates each; h = 1e-4, floor 1e-8, tol 1e-6.
    // The mixing's own backward (transpose product) w.r.t. the encoder output x: all
    // coordinates; it is linear, so h = 1e-2, floor 1e-8, tolerance 1e-8.
    // With lists the same tolerances hold (only the summation order differs), on 50 coordinates
    // per tensor.
    let (n, d) = common::env_dims();
    let b = obs.len() / d;
    let (start, nbrs) = to_lists(adj, n, 7);
    let a = if lists {
        Adjacency::Lists {
            start: &start,
            nbrs: &nbrs,
        }
    } else {
        Adjacency::Dense(adj)
    };
    let mut layout = ParamLayout::new();
    let agg = GraphAggregator::new(&mut layout, "agg", d, 128, n, alpha, Owner::Shared);
    let mut p = random_params(&layout, 50);
    let x = MatRef::from_column_major_slice(obs, d, b);
    let mut ws = AggWs::new();
    agg.forward(&p, x, a, &mut ws);
    let mut enc_ws = MlpWs::new();
    agg.encoder.forward(&p, x, &mut enc_ws);
    let reference = aggregate_reference(agg.encoder.output(&enc_ws), adj, n, alpha);
    let out = agg.output(&ws);
    let mut diff = 0.0f64;
    for j in 0..b {
        for i in 0..128 {
            diff = diff.max((out[(i, j)] - reference[(i, j)]).abs());
        }
    }
    assert!(
        diff <= 1e-12,
        "{name}: forward differs from the formula by {diff:e}"
    );

    let g = fd::uniform(51, 128 * b, -1.0, 1.0);
    let mut grads = vec![0.0; layout.len()];
    agg.backward(
        &p,
        x,
        &mut ws,
        MatRef::from_column_major_slice(&g, 128, b),
        &mut grads,
    );
    let mut f = |p: &[f64]| {
        let mut ws = AggWs::new();
        agg.forward(p, MatRef::from_column_major_slice(obs, d, b), a, &mut ws);
        dot(agg.output(&ws), &g)
    };
    let coords = if lists { 50 } else { 150 };
    fd::check_tensors(
        name, &layout, &mut f, &mut p, &grads, 60, coords, H, 1e-8, 1e-6,
    );

    // The mixing step alone, w.r.t. its input.
    let steps = b / n;
    let mut mix = vec![0.0; steps * n * n];
    mixing_matrices(adj, n, steps, alpha, &mut mix);
    let (mut sw, mut ew, mut cols, mut inv) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    mixing_lists(
        &start, &nbrs, n, alpha, &mut sw, &mut ew, &mut cols, &mut inv,
    );
    let mut xs = flat(agg.encoder.output(&enc_ws));
    let mut dx = Mat::<f64>::zeros(128, b);
    let gm = MatRef::from_column_major_slice(&g, 128, b);
    if lists {
        backward_lists(&start, &sw, &cols, &inv, alpha, gm, dx.as_mut());
    } else {
        mix_backward(&mix, gm, n, dx.as_mut());
    }
    let dxf = flat(dx.as_ref());
    let mut hm = Mat::<f64>::zeros(128, b);
    let mut fx = |x: &[f64]| {
        let xm = MatRef::from_column_major_slice(x, 128, b);
        if lists {
            mix_forward_lists(&start, &sw, &ew, &cols, xm, hm.as_mut());
        } else {
            mix_forward(&mix, xm, n, hm.as_mut());
        }
        dot(hm.as_ref(), &g)
    };
    let mut w = Worst::default();
    for (i, &a) in dxf.iter().enumerate() {
        let num = fd::central(&mut fx, &mut xs, i, H_AFFINE);
        w.add(|| format!("x[{i}]"), a, num, 1e-8);
    }
    w.assert_below(&format!("{name}: mixing input"), 1e-8);
}

#[test]
fn aggregator_fd_env_adjacency_alphas() {
    let (obs, adj) = common::env_batch(21, 3);
    let n = common::env_dims().0;
    let edges = adj.iter().filter(|a| **a != 0.0).count();
    assert!(
        edges > 3 * n && edges < 3 * n * n,
        "env adjacency should be neither empty nor complete"
    );
    for alpha in [0.0, 0.5, 1.0] {
        check_aggregator(&format!("env alpha {alpha}"), &obs, &adj, alpha);
    }
}

#[test]
fn aggregator_fd_isolated_agent() {
    let (obs, adj, seed, step, agent) = common::isolated_agent_batch(2);
    let n = common::env_dims().0;
    println!("isolated agent {agent} at batch step {step} (seed {seed})");
    let row = &adj[step * n * n + agent * n..step * n * n + (agent + 1) * n];
    assert!(
        row.iter()
            .enumerate()
            .all(|(j, a)| (*a == 1.0) == (j == agent))
    );
    check_aggregator("isolated alpha 0.5", &obs, &adj, 0.5);
    check_aggregator("isolated alpha 0", &obs, &adj, 0.0);
}

#[test]
fn aggregator_fd_fully_connected() {
    let (obs, adj) = common::fully_connected_batch(22, 2);
    check_aggregator("fully connected alpha 0.5", &obs, &adj, 0.5);
    check_aggregator("fully connected alpha 0", &obs, &adj, 0.0);
}

#[test]
fn sparse_mixing_weights_equal_the_dense_ones_and_its_backward_is_the_transpose() {
    // Per-edge weights: bit-identical to the dense P entries (same f64 formula). The per-edge
    // backward against central differences of the per-edge forward (linear: h = 1e-2, floor
    // 1e-8, tolerance 1e-8) on lists made asymmetric by dropping one direction of some links,
    // where "the same as the forward" would be wrong.
    let (_, adj) = common::env_batch(23, 2);
    let n = common::env_dims().0;
    let (start, nbrs) = to_lists(&adj, n, 0);
    let (mut sw, mut ew, mut cols) = (Vec::new(), Vec::new(), Vec::new());
    mixing_lists(
        &start,
        &nbrs,
        n,
        0.3,
        &mut sw,
        &mut ew,
        &mut cols,
        &mut Vec::new(),
    );
    let mut mix = vec![0.0; adj.len()];
    mixing_matrices(&adj, n, 2, 0.3, &mut mix);
    for c in 0..2 * n {
        let (t, i) = (c / n, c % n);
        assert_eq!(sw[c], mix[t * n * n + i * n + i]);
        for e in start[c] as usize..start[c + 1] as usize {
            let j = cols[e] as usize - t * n;
            assert_eq!(ew[e], mix[t * n * n + i * n + j], "edge ({c}, {j})");
        }
    }
    // Drop every link (i, j) with i > j and (i + j) odd: asymmetric lists.
    let (s2, n2) = drop_links(&start, &nbrs, n, 2);
    assert!(n2.len() < nbrs.len(), "the test graph should lose links");
    let mut inv = Vec::new();
    mixing_lists(&s2, &n2, n, 0.3, &mut sw, &mut ew, &mut cols, &mut inv);
    let (rows, b) = (5, 2 * n);
    let g = fd::uniform(24, rows * b, -1.0, 1.0);
    let mut dx = Mat::<f64>::zeros(rows, b);
    let gm = MatRef::from_column_major_slice(&g, rows, b);
    backward_lists(&s2, &sw, &cols, &inv, 0.3, gm, dx.as_mut());
    let dxf = flat(dx.as_ref());
    let mut hm = Mat::<f64>::zeros(rows, b);
    let mut fx = |x: &[f64]| {
        let xm = MatRef::from_column_major_slice(x, rows, b);
        mix_forward_lists(&s2, &sw, &ew, &cols, xm, hm.as_mut());
        dot(hm.as_ref(), &g)
    };
    let mut xs = fd::uniform(25, rows * b, -1.0, 1.0);
    let mut w = Worst::default();
    for (i, &a) in dxf.iter().enumerate() {
        let num = fd::central(&mut fx, &mut xs, i, H_AFFINE);
        w.add(|| format!("x[{i}]"), a, num, 1e-8);
    }
    w.assert_below("asymmetric lists: mixing input", 1e-8);
}

#[test]
fn sparse_mixing_kernels_are_the_plain_per_edge_loops_bit_for_bit() {
    // The blocked gather (forward) and the gather over transposed lists (backward) against the
    // plain loops of `plain_lists`, bit for bit, in f32 and f64, on 150 UAVs at the paper's
    // density (2 steps of the environment's lists, offsets not starting at 0) made asymmetric
    // by dropping one direction of some links; rows 128 (whole blocks) and 77 (a partial one).
    let cfg = sbppo::env::EnvConfig::scaled(150);
    let (_, adj) = common::batch_with(&cfg, 30, 2);
    let n = cfg.n_uavs;
    let (start, nbrs) = to_lists(&adj, n, 5);
    let (s2, n2) = drop_links(&start, &nbrs, n, 3);
    assert!(
        n2.len() < nbrs.len() && n2.len() > 5 + 4 * n,
        "{}",
        n2.len()
    );
    fn check<T: sbppo::nn::scalar::Scalar + std::fmt::Debug>(
        start: &[u32],
        nbrs: &[u32],
        n: usize,
        rows: usize,
    ) {
        let (mut sw, mut ew, mut cols, mut inv) =
            (Vec::<T>::new(), Vec::new(), Vec::new(), Vec::new());
        mixing_lists(start, nbrs, n, 0.3, &mut sw, &mut ew, &mut cols, &mut inv);
        let b = start.len() - 1;
        let x: Vec<T> = fd::uniform(31, rows * b, -1.0, 1.0)
            .iter()
            .map(|&v| T::from_f64(v))
            .collect();
        let xm = MatRef::from_column_major_slice(&x, rows, b);
        let mut h = Mat::<T>::zeros(rows, b);
        mix_forward_lists(start, &sw, &ew, &cols, xm, h.as_mut());
        let fwd = plain_lists(start, &sw, &ew, &cols, &x, rows, false);
        let mut dx = Mat::<T>::zeros(rows, b);
        backward_lists(start, &sw, &cols, &inv, 0.3, xm, dx.as_mut());
        let bwd = plain_lists(start, &sw, &ew, &cols, &x, rows, true);
        for c in 0..b {
            for k in 0..rows {
                let i = c * rows + k;
                assert!(
                    h[(k, c)].to_f64().to_bits() == fwd[i].to_f64().to_bits(),
                    "forward ({k}, {c})"
                );
                assert!(
                    dx[(k, c)].to_f64().to_bits() == bwd[i].to_f64().to_bits(),
                    "backward ({k}, {c})"
                );
            }
        }
    }
    for rows in [128, 77] {
        check::<f32>(&s2, &n2, n, rows);
        check::<f64>(&s2, &n2, n, rows);
    }
}

#[test]
fn aggregator_lists_match_dense_on_a_large_swarm() {
    // 100 UAVs at the paper's density (the size where the environment switches to lists), 2
    // steps, alpha 0.5: f64 outputs within 1e-12 of the dense form, and the encoder gradients
    // within 1e-12 relative (max |a - b| / max |b|); in f32 within 1e-5 relative.
    let cfg = sbppo::env::EnvConfig::scaled(100);
    let (obs, adj) = common::batch_with(&cfg, 26, 2);
    let (n, d) = (cfg.n_uavs, cfg.obs_dim());
    let b = 2 * n;
    let (start, nbrs) = to_lists(&adj, n, 0);
    let mut layout = ParamLayout::new();
    let agg = GraphAggregator::new(&mut layout, "agg", d, 64, n, 0.5, Owner::Shared);
    let p = random_params(&layout, 27);
    let g = fd::uniform(28, 64 * b, -1.0, 1.0);
    let run = |a: Adjacency<'_, f64>| {
        let mut ws = AggWs::new();
        let x = MatRef::from_column_major_slice(&obs, d, b);
        agg.forward(&p, x, a, &mut ws);
        let h = flat(agg.output(&ws));
        let mut grads = vec![0.0; layout.len()];
        let gm = MatRef::from_column_major_slice(&g, 64, b);
        agg.backward(&p, x, &mut ws, gm, &mut grads);
        (h, grads)
    };
    let (hd, gd) = run(Adjacency::Dense(&adj));
    let lists = Adjacency::Lists {
        start: &start,
        nbrs: &nbrs,
    };
    let (hl, gl) = run(lists);
    let rel = |a: &[f64], b: &[f64]| {
        let scale = b.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        a.iter()
            .zip(b)
            .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()))
            / scale
    };
    assert!(rel(&hl, &hd) <= 1e-12, "forward {:e}", rel(&hl, &hd));
    assert!(rel(&gl, &gd) <= 1e-12, "gradients {:e}", rel(&gl, &gd));

    let (p32, obs32, adj32, g32) = (
        sbppo::nn::cast_slice::<f64, f32>(&p),
        sbppo::nn::cast_slice::<f64, f32>(&obs),
        sbppo::nn::cast_slice::<f64, f32>(&adj),
        sbppo::nn::cast_slice::<f64, f32>(&g),
    );
    let run32 = |a: Adjacency<'_, f32>| {
        let mut ws = AggWs::new();
        let x = MatRef::from_column_major_slice(&obs32, d, b);
        agg.forward(&p32, x, a, &mut ws);
        let h = agg.output(&ws);
        let hv: Vec<f64> = (0..b)
            .flat_map(|j| (0..64).map(move |i| (i, j)))
            .map(|(i, j)| f64::from(h[(i, j)]))
            .collect();
        let mut grads = vec![0.0f32; layout.len()];
        let gm = MatRef::from_column_major_slice(&g32, 64, b);
        agg.backward(&p32, x, &mut ws, gm, &mut grads);
        (hv, grads.iter().map(|&v| f64::from(v)).collect::<Vec<_>>())
    };
    let (hd, gd) = run32(Adjacency::Dense(&adj32));
    let (hl, gl) = run32(Adjacency::Lists {
        start: &start,
        nbrs: &nbrs,
    });
    assert!(rel(&hl, &hd) <= 1e-5, "f32 forward {:e}", rel(&hl, &hd));
    assert!(rel(&gl, &gd) <= 1e-5, "f32 gradients {:e}", rel(&gl, &gd));
}

#[test]
fn one_hot_first_layer_matches_the_product_and_finite_differences() {
    // An encoder on 40 UAVs' observations (id one-hot in rows 0..40), 2 steps. The gathered
    // first layer against the plain product: outputs and gradients within 1e-12 relative (f64);
    // its gradients against central differences, 80 coordinates per tensor, h = 1e-4, floor
    // 1e-8, tolerance 1e-6. Inputs that are not one-hot take the plain path bit for bit.
    let cfg = sbppo::env::EnvConfig::scaled(40);
    let (obs, _) = common::batch_with(&cfg, 29, 2);
    let (n, d) = (cfg.n_uavs, cfg.obs_dim());
    let b = 2 * n;
    let mut layout = ParamLayout::new();
    let enc = Mlp::encoder(&mut layout, "enc", d, 32, Owner::Shared);
    let mut p = random_params(&layout, 30);
    let g = fd::uniform(31, 32 * b, -1.0, 1.0);
    let run = |p: &[f64], obs: &[f64], rows: usize| {
        let x = MatRef::from_column_major_slice(obs, d, b);
        let mut ws = MlpWs::new();
        enc.forward_one_hot(p, x, rows, &mut ws);
        let y = flat(enc.output(&ws));
        let mut grads = vec![0.0; layout.len()];
        let gm = MatRef::from_column_major_slice(&g, 32, b);
        enc.backward(p, x, &mut ws, gm, &mut grads, None);
        (y, grads)
    };
    let (yp, gp) = run(&p, &obs, 0);
    let (yo, go) = run(&p, &obs, n);
    let rel = |a: &[f64], b: &[f64]| {
        let scale = b.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        a.iter()
            .zip(b)
            .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()))
            / scale
    };
    assert!(rel(&yo, &yp) <= 1e-12, "forward {:e}", rel(&yo, &yp));
    assert!(rel(&go, &gp) <= 1e-12, "gradients {:e}", rel(&go, &gp));
    assert_ne!(
        yo, yp,
        "the one-hot path should have been taken (other summation order)"
    );
    let mut f = |p: &[f64]| {
        let mut ws = MlpWs::new();
        let x = MatRef::from_column_major_slice(&obs, d, b);
        enc.forward_one_hot(p, x, n, &mut ws);
        dot(enc.output(&ws), &g)
    };
    fd::check_tensors(
        "one-hot encoder",
        &layout,
        &mut f,
        &mut p,
        &go,
        61,
        80,
        H,
        1e-8,
        1e-6,
    );
    // Column 3 gets a second 1 in its id block: not one-hot, so the plain path, same bits.
    let mut bad = obs.clone();
    bad[3 * d + (3 + 1) % n] = 1.0;
    assert_eq!(run(&p, &bad, n), run(&p, &bad, 0));
}

#[test]
fn aggregator_alpha_one_is_the_encoder_and_isolated_agent_keeps_its_features() {
    // alpha = 1: h = x exactly. alpha = 0: an isolated agent (degree 1) gets y_i = x_i exactly.
    let (obs, adj, _, step, agent) = common::isolated_agent_batch(2);
    let (n, d) = common::env_dims();
    let b = obs.len() / d;
    let x = MatRef::from_column_major_slice(&obs, d, b);
    for alpha in [1.0, 0.0] {
        let mut layout = ParamLayout::new();
        let agg = GraphAggregator::new(&mut layout, "agg", d, 128, n, alpha, Owner::Actor);
        let p = random_params(&layout, 70);
        let mut ws = AggWs::new();
        agg.forward(&p, x, &adj, &mut ws);
        let mut enc = MlpWs::new();
        agg.encoder.forward(&p, x, &mut enc);
        let (h, e) = (agg.output(&ws), agg.encoder.output(&enc));
        let cols: Vec<usize> = if alpha == 1.0 {
            (0..b).collect()
        } else {
            vec![step * n + agent]
        };
        for j in cols {
            for i in 0..128 {
                assert_eq!(h[(i, j)], e[(i, j)], "alpha {alpha} col {j}");
            }
        }
    }
}

#[test]
fn global_critic_matches_explicit_global_state_and_fd() {
    // The global encoder's first layer never builds the (obs_dim (n + 1) x B) global state;
    // compare against building it explicitly (max abs diff <= 1e-12), then FD-check its
    // weights (300 coordinates of the 128 x 1045 weight, all bias entries) with h = 1e-4,
    // floor 1e-8, tol 1e-6.
    let (n, d) = common::env_dims();
    let steps = 2;
    let (obs, _) = common::env_batch(23, steps);
    let b = steps * n;
    let mut layout = ParamLayout::new();
    let enc = GlobalEncoder::new(&mut layout, "critic.enc", d, n, 128, Owner::Critic);
    assert_eq!(enc.first.linear.in_dim, d * (n + 1));
    let mut p = random_params(&layout, 80);
    let mut ws = GlobalWs::new();
    enc.forward(&p, &obs, steps, &mut ws);
    let gd = d * (n + 1);
    let mut gs = vec![0.0; gd * b];
    for t in 0..steps {
        for i in 0..n {
            let col = &mut gs[(t * n + i) * gd..(t * n + i + 1) * gd];
            col[..d].copy_from_slice(&obs[(t * n + i) * d..(t * n + i + 1) * d]);
            col[d..].copy_from_slice(&obs[t * n * d..(t + 1) * n * d]);
        }
    }
    // The same tensors as a plain stack on the explicit global state.
    let plain = Mlp {
        layers: vec![enc.first.linear.clone(), enc.rest.layers[0].clone()],
        acts: vec![Act::Tanh, Act::Tanh],
    };
    let mut ws2 = MlpWs::new();
    plain.forward(&p, MatRef::from_column_major_slice(&gs, gd, b), &mut ws2);
    let (a, r) = (enc.output(&ws), plain.output(&ws2));
    let mut diff = 0.0f64;
    for j in 0..b {
        for i in 0..128 {
            diff = diff.max((a[(i, j)] - r[(i, j)]).abs());
        }
    }
    assert!(
        diff <= 1e-12,
        "global encoder differs from the explicit global state by {diff:e}"
    );

    let g = fd::uniform(81, 128 * b, -1.0, 1.0);
    let mut grads = vec![0.0; layout.len()];
    enc.backward(
        &p,
        &obs,
        &mut ws,
        MatRef::from_column_major_slice(&g, 128, b),
        &mut grads,
    );
    // Same gradient as the plain stack on the explicit global state.
    let mut grads2 = vec![0.0; layout.len()];
    plain.backward(
        &p,
        MatRef::from_column_major_slice(&gs, gd, b),
        &mut ws2,
        MatRef::from_column_major_slice(&g, 128, b),
        &mut grads2,
        None::<MatMut<'_, f64>>,
    );
    let gdiff = common::max_abs_diff(&grads, &grads2);
    assert!(
        gdiff <= 1e-11,
        "global backward differs from the explicit one by {gdiff:e}"
    );
    let mut f = |p: &[f64]| {
        let mut ws = GlobalWs::new();
        enc.forward(p, &obs, steps, &mut ws);
        dot(enc.output(&ws), &g)
    };
    fd::check_tensors(
        "global", &layout, &mut f, &mut p, &grads, 90, 300, H, 1e-8, 1e-6,
    );
}

/// The mixing backward is the adjoint of the forward: `<mix_forward(x), dh> = <x, mix_backward(dh)>`
/// for every step, checked with non-symmetric matrices (the environment's normalised adjacency
/// is symmetric, and with a symmetric `P` a backward that forgot the transpose would be right by
/// accident). Exact up to rounding: tolerance 1e-12 relative to the sum of absolute products.
#[test]
fn mixing_backward_is_the_adjoint_of_the_forward_for_non_symmetric_matrices() {
    let (h, n, steps) = (5, 4, 3);
    let mix = fd::uniform(31, steps * n * n, -1.0, 1.0);
    // Not symmetric: P_01 != P_10 in every step.
    for t in 0..steps {
        let p = &mix[t * n * n..(t + 1) * n * n];
        assert!((p[1] - p[n]).abs() > 1e-3);
    }
    let x = fd::uniform(32, h * n * steps, -1.0, 1.0);
    let dh = fd::uniform(33, h * n * steps, -1.0, 1.0);
    let xm = MatRef::from_column_major_slice(&x, h, n * steps);
    let dhm = MatRef::from_column_major_slice(&dh, h, n * steps);
    let mut out = Mat::<f64>::zeros(h, n * steps);
    mix_forward(&mix, xm, n, out.as_mut());
    let mut dx = Mat::<f64>::zeros(h, n * steps);
    mix_backward(&mix, dhm, n, dx.as_mut());
    let lhs = dot(out.as_ref(), &dh);
    let rhs = dot(dx.as_ref(), &x);
    let scale: f64 = flat(out.as_ref())
        .iter()
        .zip(&dh)
        .map(|(a, b)| (a * b).abs())
        .sum();
    assert!(
        (lhs - rhs).abs() <= 1e-12 * scale,
        "<P x, dh> = {lhs} but <x, P^T dh> = {rhs}"
    );
    // And the forward is the documented product: column i of step t is sum_j P_ij x_j, with
    // P row-major, so the check above cannot pass by both sides using P^T.
    let (t, i) = (1, 2);
    for f in 0..h {
        let want: f64 = (0..n)
            .map(|j| mix[t * n * n + i * n + j] * x[f + (t * n + j) * h])
            .sum();
        assert!((out[(f, t * n + i)] - want).abs() < 1e-12);
    }
}

#[test]
fn precomputed_list_mixing_is_the_lists_bit_for_bit() {
    // 100 UAVs, 3 steps of the environment's graph. `ListMixing` over the 3 steps, read as
    // `Adjacency::Mixed` for the batch of steps [2, 0, 2] (out of order, one twice), against
    // `Adjacency::Lists` on those steps' lists joined: the aggregator's output and encoder
    // gradients bit for bit, in f64 and f32. A mixing computed for another alpha is refused.
    let cfg = sbppo::env::EnvConfig::scaled(100);
    let (obs_all, adj_all) = common::batch_with(&cfg, 32, 3);
    let (n, d) = (cfg.n_uavs, cfg.obs_dim());
    let (start, nbrs) = to_lists(&adj_all, n, 0);
    let units = [2usize, 0, 2];
    let b = units.len() * n;
    let obs: Vec<f64> = units
        .iter()
        .flat_map(|&u| obs_all[u * n * d..(u + 1) * n * d].iter().copied())
        .collect();
    let adj: Vec<f64> = units
        .iter()
        .flat_map(|&u| adj_all[u * n * n..(u + 1) * n * n].iter().copied())
        .collect();
    let (bstart, bnbrs) = to_lists(&adj, n, 0);
    let mut layout = ParamLayout::new();
    let agg = GraphAggregator::new(&mut layout, "agg", d, 64, n, 0.5, Owner::Shared);
    let p = random_params(&layout, 33);
    let g = fd::uniform(34, 64 * b, -1.0, 1.0);
    fn run<T: sbppo::nn::scalar::Scalar>(
        agg: &GraphAggregator,
        p: &[T],
        obs: &[T],
        g: &[T],
        a: Adjacency<'_, T>,
        n_params: usize,
    ) -> (Vec<u64>, Vec<u64>) {
        let (d, b) = (agg.encoder.in_dim(), obs.len() / agg.encoder.in_dim());
        let mut ws = AggWs::new();
        let x = MatRef::from_column_major_slice(obs, d, b);
        agg.forward(p, x, a, &mut ws);
        let h = agg.output(&ws);
        let hv = (0..b)
            .flat_map(|j| (0..64).map(move |i| h[(i, j)].to_f64().to_bits()))
            .collect();
        let mut grads = vec![T::ZERO; n_params];
        let gm = MatRef::from_column_major_slice(g, 64, b);
        agg.backward(p, x, &mut ws, gm, &mut grads);
        (hv, grads.iter().map(|v| v.to_f64().to_bits()).collect())
    }
    let mut mixing = ListMixing::<f64>::default();
    mixing.compute(&start, &nbrs, n, 0.5);
    let lists = Adjacency::Lists {
        start: &bstart,
        nbrs: &bnbrs,
    };
    let mixed = Adjacency::Mixed {
        mixing: &mixing,
        units: &units,
    };
    assert!(mixed.fits(n, 3) && !mixed.fits(n, 2));
    assert!(
        !Adjacency::Mixed {
            mixing: &mixing,
            units: &[3]
        }
        .fits(n, 1)
    );
    let l = layout.len();
    assert_eq!(
        run(&agg, &p, &obs, &g, lists, l),
        run(&agg, &p, &obs, &g, mixed, l)
    );
    let c = sbppo::nn::cast_slice::<f64, f32>;
    let (p32, obs32, g32) = (c(&p), c(&obs), c(&g));
    let mut mixing32 = ListMixing::<f32>::default();
    mixing32.compute(&start, &nbrs, n, 0.5);
    let (lists32, mixed32) = (
        Adjacency::Lists {
            start: &bstart,
            nbrs: &bnbrs,
        },
        Adjacency::Mixed {
            mixing: &mixing32,
            units: &units,
        },
    );
    assert_eq!(
        run(&agg, &p32, &obs32, &g32, lists32, l),
        run(&agg, &p32, &obs32, &g32, mixed32, l)
    );
    mixing32.compute(&start, &nbrs, n, 0.25);
    let other = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        let mixed = Adjacency::Mixed {
            mixing: &mixing32,
            units: &units,
        };
        run(&agg, &p32, &obs32, &g32, mixed, l)
    }));
    assert!(
        other.is_err(),
        "a mixing for alpha 0.25 read by an alpha-0.5 aggregator"
    );
}
