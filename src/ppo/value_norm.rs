//! Value normalisation (docs/scenario.md §3; MAPPO's `ValueNorm`, ours: the paper is silent). The
//! critic learns returns standardised by a running mean and variance; its outputs are mapped back
//! before they enter GAE.

use serde::{Deserialize, Serialize};

/// Running, debiased first and second moments of the returns (MAPPO: beta 0.99999,
/// epsilon 1e-5, variance floored at 1e-2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ValueNorm {
    mean: f64,
    mean_sq: f64,
    debias: f64,
}

const BETA: f64 = 0.99999;
const EPSILON: f64 = 1e-5;
const MIN_VAR: f64 = 1e-2;

impl Default for ValueNorm {
    fn default() -> Self {
        ValueNorm {
            mean: 0.0,
            mean_sq: 0.0,
            debias: 0.0,
        }
    }
}

impl ValueNorm {
    /// Folds a batch of returns into the running moments.
    pub fn update(&mut self, returns: &[f64]) {
        let k = returns.len().max(1) as f64;
        let mean = returns.iter().sum::<f64>() / k;
        let mean_sq = returns.iter().map(|r| r * r).sum::<f64>() / k;
        self.mean = BETA * self.mean + (1.0 - BETA) * mean;
        self.mean_sq = BETA * self.mean_sq + (1.0 - BETA) * mean_sq;
        self.debias = BETA * self.debias + (1.0 - BETA);
    }

    /// The debiased mean and standard deviation (0 and 1 before the first update).
    pub fn mean_std(&self) -> (f64, f64) {
        if self.debias == 0.0 {
            return (0.0, 1.0);
        }
        let d = self.debias.max(EPSILON);
        let mean = self.mean / d;
        let var = (self.mean_sq / d - mean * mean).max(MIN_VAR);
        (mean, var.sqrt())
    }

    /// Why these statistics cannot be those of `updates` updates, naming the field: each is a
    /// weighted mean (weights summing to `debias`) of batch means and of batch mean squares, so
    /// `mean_sq >= 0` and `mean^2 <= mean_sq debias` (Cauchy-Schwarz; up to rounding, which a
    /// constant return meets with equality), and `debias` is `1 - beta^updates`, computed as
    /// [`ValueNorm::update`] computes it.
    pub fn impossible(&self, updates: u64) -> Option<String> {
        let mut debias = 0.0;
        for _ in 0..updates {
            debias = BETA * debias + (1.0 - BETA);
        }
        if self.debias != debias {
            return Some(format!(
                "value_norm.debias {} is not that of {updates} updates ({debias})",
                self.debias
            ));
        }
        if self.mean_sq < 0.0 {
            return Some(format!("value_norm.mean_sq {} is negative", self.mean_sq));
        }
        let spread = self.mean_sq * self.debias - self.mean * self.mean;
        if spread < -1e-9 * self.mean_sq * self.debias {
            return Some(format!(
                "value_norm: a negative variance (mean {}, mean_sq {}, debias {})",
                self.mean, self.mean_sq, self.debias
            ));
        }
        None
    }

    /// Whether every statistic is a finite number.
    pub fn is_finite(&self) -> bool {
        [self.mean, self.mean_sq, self.debias]
            .iter()
            .all(|x| x.is_finite())
    }

    /// (x - mean) / std.
    pub fn normalize(&self, x: f64) -> f64 {
        let (m, s) = self.mean_std();
        (x - m) / s
    }

    /// x std + mean.
    pub fn denormalize(&self, x: f64) -> f64 {
        let (m, s) = self.mean_std();
        x * s + m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_update_standardises_that_batch() {
        let mut v = ValueNorm::default();
        assert_eq!(v.mean_std(), (0.0, 1.0));
        v.update(&[1.0, 3.0, 5.0, 7.0]);
        let (m, s) = v.mean_std();
        // Debiased after one update: the batch mean 4 and population std sqrt(5).
        assert!((m - 4.0).abs() < 1e-6 && (s - 5f64.sqrt()).abs() < 1e-6);
        assert!((v.denormalize(v.normalize(2.5)) - 2.5).abs() < 1e-12);
    }
}
