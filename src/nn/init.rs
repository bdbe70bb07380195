//! Seeded initialisation (docs/scenario.md §2.1): orthogonal weights like PyTorch's `orthogonal_`,
//! zero biases.

use rand::Rng;

use super::params::{ParamLayout, Params, TensorInit};
use super::scalar::Scalar;

/// One standard normal pair by Box-Muller ([`crate::rng::box_muller`]).
pub fn gaussian_pair<R: Rng + ?Sized>(rng: &mut R) -> (f64, f64) {
    let (r, th) = crate::rng::box_muller(rng);
    (r * th.cos(), r * th.sin())
}

/// Fills `out` with standard normal draws, two per pair of uniforms, in order.
pub fn fill_gaussian<R: Rng + ?Sized>(rng: &mut R, out: &mut [f64]) {
    let mut chunks = out.chunks_exact_mut(2);
    for c in &mut chunks {
        let (a, b) = gaussian_pair(rng);
        c[0] = a;
        c[1] = b;
    }
    if let [last] = chunks.into_remainder() {
        *last = gaussian_pair(rng).0;
    }
}

/// A `rows x cols` column-major orthogonal matrix times `gain`, as PyTorch's `orthogonal_`:
/// a Gaussian `max x min` matrix `G` (filled column by column), its thin QR by modified
/// Gram-Schmidt in f64, `Q` with the sign of each column fixed by `sign(diag R)` (Gram-Schmidt
/// already gives a positive diagonal, so the fix is a no-op kept for clarity), transposed when
/// `rows < cols`. The result has orthonormal rows (`W W^T = gain^2 I`) if `rows <= cols`,
/// orthonormal columns (`W^T W = gain^2 I`) otherwise.
pub fn orthogonal<R: Rng + ?Sized>(rng: &mut R, rows: usize, cols: usize, gain: f64) -> Vec<f64> {
    let (m, k) = (rows.max(cols), rows.min(cols));
    let mut q = vec![0.0f64; m * k];
    fill_gaussian(rng, &mut q);
    for j in 0..k {
        let (done, rest) = q.split_at_mut(j * m);
        let v = &mut rest[..m];
        for i in 0..j {
            let qi = &done[i * m..(i + 1) * m];
            let r: f64 = qi.iter().zip(v.iter()).map(|(a, b)| a * b).sum();
            for (x, a) in v.iter_mut().zip(qi) {
                *x -= r * a;
            }
        }
        let rjj = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        let s = if rjj < 0.0 { -1.0 } else { 1.0 };
        // A Gaussian matrix is full rank with probability 1; guard the measure-zero case.
        let inv = if rjj > 0.0 { s / rjj } else { 0.0 };
        for x in v.iter_mut() {
            *x *= inv;
        }
    }
    let mut w = vec![0.0f64; rows * cols];
    for j in 0..cols {
        for i in 0..rows {
            // q is m x k column-major.
            let v = if rows >= cols {
                q[i + j * m]
            } else {
                q[j + i * m]
            };
            w[i + j * rows] = gain * v;
        }
    }
    w
}

/// Every parameter of `layout`, in f64, drawn in layout order from `rng`: orthogonal tensors
/// consume Gaussian draws, zero tensors none.
pub fn init_layout<R: Rng + ?Sized>(layout: &ParamLayout, rng: &mut R) -> Vec<f64> {
    let mut out = vec![0.0f64; layout.len()];
    for t in layout.tensors() {
        match t.init {
            TensorInit::Zeros => {}
            TensorInit::Orthogonal { gain } => {
                let w = orthogonal(rng, t.rows, t.cols, gain);
                out[t.range()].copy_from_slice(&w);
            }
        }
    }
    out
}

impl<T: Scalar> Params<T> {
    /// Fresh parameters of `layout` from `rng` (docs/scenario.md §2.1): orthogonal weights, zero
    /// biases, drawn in f64 in layout order ([`init_layout`]), then rounded to `T`.
    pub fn init<R: Rng + ?Sized>(layout: &ParamLayout, rng: &mut R) -> Self {
        Params::from_vec(
            init_layout(layout, rng)
                .into_iter()
                .map(T::from_f64)
                .collect(),
        )
    }
}
