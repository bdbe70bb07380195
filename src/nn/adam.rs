//! Adam with bias correction (docs/scenario.md §3), over the flat parameter buffer.

use serde::{Deserialize, Serialize};

use super::kernels::multiversion;
use super::scalar::Scalar;

/// Adam hyper-parameters (docs/scenario.md §3 defaults: lr 5e-4, betas 0.9 / 0.999, eps 1e-5).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AdamConfig {
    /// Learning rate.
    pub lr: f64,
    /// First-moment decay.
    pub beta1: f64,
    /// Second-moment decay.
    pub beta2: f64,
    /// Added to the corrected second-moment root.
    pub eps: f64,
}

impl Default for AdamConfig {
    fn default() -> Self {
        AdamConfig {
            lr: 5e-4,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-5,
        }
    }
}

/// The optimiser state: moments and step count, serialisable so that a checkpoint restores it
/// exactly.
///
/// ```
/// use sbppo::nn::{Adam, AdamConfig};
///
/// // The first bias-corrected step moves each parameter by about lr against its gradient.
/// let mut adam = Adam::<f64>::new(2, AdamConfig::default());
/// let mut p = [1.0, 1.0];
/// adam.step(&mut p, &[0.3, -2.0]);
/// assert!((p[0] - (1.0 - 5e-4)).abs() < 1e-7 && (p[1] - (1.0 + 5e-4)).abs() < 1e-7);
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(bound = "T: Scalar")]
pub struct Adam<T> {
    /// Hyper-parameters.
    pub config: AdamConfig,
    /// First moments.
    pub m: Vec<T>,
    /// Second moments.
    pub v: Vec<T>,
    /// Steps taken so far.
    pub t: u64,
}

impl<T: Scalar> Adam<T> {
    /// Zero moments for `n` parameters.
    pub fn new(n: usize, config: AdamConfig) -> Self {
        Adam {
            config,
            m: vec![T::ZERO; n],
            v: vec![T::ZERO; n],
            t: 0,
        }
    }

    /// One step, as PyTorch's `Adam` (non-fused): with `t` the new step count,
    /// `m = b1 m + (1 - b1) g`, `v = b2 v + (1 - b2) g^2`,
    /// `p -= (lr / (1 - b1^t)) m / (sqrt(v) / sqrt(1 - b2^t) + eps)`.
    /// The bias-correction factors are computed in f64, the update in `T`.
    ///
    /// # Panics
    /// If the lengths differ from the state's.
    pub fn step(&mut self, params: &mut [T], grad: &[T]) {
        let n = self.m.len();
        assert!(
            params.len() == n && grad.len() == n,
            "nn: Adam buffer lengths differ"
        );
        let (step, m, v) = self.begin_step();
        step.apply(params, grad, m, v);
    }

    /// [`Adam::step`] in parts, so that several threads can share it: advances the step count
    /// and returns the step's coefficients with the moments. Applying them to every part of the
    /// buffers (the moments' matching parts) is `step` on the whole, bit for bit, since the
    /// update is element-wise.
    pub(crate) fn begin_step(&mut self) -> (AdamStep<T>, &mut [T], &mut [T]) {
        self.t += 1;
        let c = &self.config;
        let t = i32::try_from(self.t).unwrap_or(i32::MAX);
        let bc1 = 1.0 - c.beta1.powi(t);
        let bc2 = 1.0 - c.beta2.powi(t);
        let step = AdamStep {
            step: T::from_f64(c.lr / bc1),
            bc2_sqrt: T::from_f64(bc2.sqrt()),
            b1: T::from_f64(c.beta1),
            b2: T::from_f64(c.beta2),
            one_b1: T::from_f64(1.0 - c.beta1),
            one_b2: T::from_f64(1.0 - c.beta2),
            eps: T::from_f64(c.eps),
        };
        (step, &mut self.m, &mut self.v)
    }
}

/// The coefficients of one step, in `T` (see [`Adam::begin_step`]).
#[derive(Debug, Clone, Copy)]
pub(crate) struct AdamStep<T> {
    step: T,
    bc2_sqrt: T,
    b1: T,
    b2: T,
    one_b1: T,
    one_b2: T,
    eps: T,
}

impl<T: Scalar> AdamStep<T> {
    /// The step on `params` and its moments `m` and `v`, with gradient `grad` (all of one
    /// length: a part of the buffers, or the whole).
    pub(crate) fn apply(&self, params: &mut [T], grad: &[T], m: &mut [T], v: &mut [T]) {
        let n = params.len();
        assert!(
            grad.len() == n && m.len() == n && v.len() == n,
            "nn: Adam buffer lengths differ"
        );
        adam_apply(self, params, grad, m, v);
    }
}

#[inline(always)]
fn adam_apply_impl<T: Scalar>(
    s: &AdamStep<T>,
    params: &mut [T],
    grad: &[T],
    m: &mut [T],
    v: &mut [T],
) {
    let AdamStep {
        step,
        bc2_sqrt,
        b1,
        b2,
        one_b1,
        one_b2,
        eps,
    } = *s;
    for (((p, g), m), v) in params.iter_mut().zip(grad).zip(m).zip(v) {
        let g = *g;
        *m = b1 * *m + one_b1 * g;
        *v = b2 * *v + one_b2 * g * g;
        let denom = v.sqrt() / bc2_sqrt + eps;
        *p -= step * (*m / denom);
    }
}

multiversion!(
    /// [`Adam::step`]'s loop: IEEE `+ - * /` and a correctly rounded square root, no fused
    /// multiply-add, so every version gives the same bits.
    fn adam_apply / adam_apply_impl(
        s: &AdamStep<T>,
        params: &mut [T],
        grad: &[T],
        m: &mut [T],
        v: &mut [T],
    )
);
