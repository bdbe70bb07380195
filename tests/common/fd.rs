//! Finite-difference utilities (f64).

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The error measure of every gradient check: `|a - n| / max(|a| + |n|, floor)`.
pub fn rel_err(a: f64, n: f64, floor: f64) -> f64 {
    (a - n).abs() / (a.abs() + n.abs()).max(floor)
}

/// The five-point central difference
/// `(f(x - 2h) - 8 f(x - h) + 8 f(x + h) - f(x + 2h)) / 12h` along coordinate `i` (truncation
/// error O(h^4), so a step of 1e-4 keeps both truncation and rounding far below 1e-6 relative),
/// restoring `x[i]`.
pub fn central<F: FnMut(&[f64]) -> f64>(f: &mut F, x: &mut [f64], i: usize, h: f64) -> f64 {
    central_multi(&mut |x: &[f64]| vec![f(x)], x, i, h)[0]
}

/// [`central`] of a vector-valued function (e.g. several losses at once).
pub fn central_multi<F: FnMut(&[f64]) -> Vec<f64>>(
    f: &mut F,
    x: &mut [f64],
    i: usize,
    h: f64,
) -> Vec<f64> {
    let x0 = x[i];
    let mut at = |dx: f64| {
        x[i] = x0 + dx;
        f(x)
    };
    let (m2, m1, p1, p2) = (at(-2.0 * h), at(-h), at(h), at(2.0 * h));
    x[i] = x0;
    // Differences first: equal values give exactly 0.
    (0..m2.len())
        .map(|k| (8.0 * (p1[k] - m1[k]) - (p2[k] - m2[k])) / (12.0 * h))
        .collect()
}

/// Neumaier-compensated sum (keeps the rounding of a loss made of many terms near one ulp).
pub fn sum(xs: impl IntoIterator<Item = f64>) -> f64 {
    let (mut s, mut c) = (0.0f64, 0.0f64);
    for x in xs {
        let t = s + x;
        if s.abs() >= x.abs() {
            c += (s - t) + x;
        } else {
            c += (x - t) + s;
        }
        s = t;
    }
    s + c
}

/// Running worst error of a check.
#[derive(Debug, Default)]
pub struct Worst {
    pub err: f64,
    pub at: String,
    pub count: usize,
}

impl Worst {
    pub fn add(&mut self, what: impl FnOnce() -> String, analytic: f64, numeric: f64, floor: f64) {
        let e = rel_err(analytic, numeric, floor);
        self.count += 1;
        if e > self.err || !e.is_finite() {
            self.err = e;
            self.at = format!("{}: analytic {analytic:e} numeric {numeric:e}", what());
        }
    }

    /// Panics (with the worst coordinate) if the worst error exceeds `tol`.
    pub fn assert_below(&self, name: &str, tol: f64) {
        println!(
            "{name}: {} coordinates, worst rel err {:.3e} ({})",
            self.count, self.err, self.at
        );
        assert!(self.count > 0, "{name}: nothing checked");
        assert!(
            self.err <= tol,
            "{name}: worst rel err {:.3e} > {tol:e} at {}",
            self.err,
            self.at
        );
    }
}

/// Checks `grad` against central differences of `f` at every coordinate in `coords`.
#[allow(clippy::too_many_arguments)]
pub fn check<F: FnMut(&[f64]) -> f64>(
    name: &str,
    f: &mut F,
    x: &mut [f64],
    grad: &[f64],
    coords: impl IntoIterator<Item = usize>,
    h: f64,
    floor: f64,
    tol: f64,
) {
    let mut w = Worst::default();
    for i in coords {
        let n = central(f, x, i, h);
        w.add(|| format!("coord {i}"), grad[i], n, floor);
    }
    w.assert_below(name, tol);
}

/// [`check`] on up to `per_tensor` coordinates of every tensor of `layout`, drawn with seed
/// `seed + tensor index`; failures name the tensor after `name`.
#[allow(clippy::too_many_arguments)]
pub fn check_tensors<F: FnMut(&[f64]) -> f64>(
    name: &str,
    layout: &sbppo::nn::ParamLayout,
    f: &mut F,
    x: &mut [f64],
    grad: &[f64],
    seed: u64,
    per_tensor: usize,
    h: f64,
    floor: f64,
    tol: f64,
) {
    for (ti, t) in layout.tensors().iter().enumerate() {
        let cs = coords(seed + ti as u64, t.len(), per_tensor)
            .into_iter()
            .map(|c| c + t.offset);
        check(&format!("{name} {}", t.name), f, x, grad, cs, h, floor, tol);
    }
}

/// `n` uniform values in `[lo, hi)` from a fixed seed.
pub fn uniform(seed: u64, n: usize, lo: f64, hi: f64) -> Vec<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n).map(|_| rng.random_range(lo..hi)).collect()
}

/// `k` distinct coordinates of `0..n` (all of them if `k >= n`), from a fixed seed.
pub fn coords(seed: u64, n: usize, k: usize) -> Vec<usize> {
    if k >= n {
        return (0..n).collect();
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut v: Vec<usize> = Vec::with_capacity(k);
    while v.len() < k {
        let c = rng.random_range(0..n);
        if !v.contains(&c) {
            v.push(c);
        }
    }
    v
}
