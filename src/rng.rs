//! Random streams (docs/scenario.md §4): every stream is an independent ChaCha8 stream of the one
//! master seed, told apart by its stream number, so that no stream's draws depend on how many draws
//! another stream made. Nothing is ever seeded from time or thread scheduling.

use rand::{Rng, RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The purpose of a random stream; its discriminant is the ChaCha stream number.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stream {
    /// Network initialisation (docs/scenario.md §2.1).
    Init,
    /// Action sampling of every policy that samples (evaluation, rollouts of a policy).
    Actions,
    /// Action sampling of parallel training scenario `k`: each scenario of a training rollout
    /// samples from its own stream, so that scenarios step on any number of threads.
    ScenarioActions(u32),
    /// Minibatch shuffles of the PPO update.
    Minibatch,
    /// Placements (terminals and UAVs) of parallel scenario `k`.
    Scenario(u32),
    /// Bootstrap resampling of a report's statistics (never training).
    Bootstrap,
}

impl Stream {
    fn number(self) -> u64 {
        match self {
            Stream::Init => 1,
            Stream::Actions => 2,
            Stream::Minibatch => 3,
            Stream::Bootstrap => 4,
            Stream::Scenario(k) => 1_000 + u64::from(k),
            // Above every `Scenario(k)` number (1_000 + u32::MAX < 2^32).
            Stream::ScenarioActions(k) => (1 << 33) + u64::from(k),
        }
    }
}

/// The ChaCha8 stream `stream` of `master_seed`.
pub fn stream(master_seed: u64, stream: Stream) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(master_seed);
    rng.set_stream(stream.number());
    rng
}

/// One Box-Muller draw in polar form: the radius `sqrt(-2 ln(1 - u1))` and the angle `2 pi u2`
/// of two uniforms `u1, u2` in [0, 1), drawn in that order. `(r cos, r sin)` of them are two
/// independent standard normals (rand 0.10 has no `Normal`); callers scale `r` before the
/// cosine where they need a standard deviation, so that the rounding stays theirs.
pub fn box_muller<R: Rng + ?Sized>(rng: &mut R) -> (f64, f64) {
    let u1: f64 = rng.random();
    let u2: f64 = rng.random();
    ((-2.0 * (1.0 - u1).ln()).sqrt(), std::f64::consts::TAU * u2)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_distinct_and_repeatable() {
        let a = stream(7, Stream::Scenario(0)).next_u64();
        assert_eq!(a, stream(7, Stream::Scenario(0)).next_u64());
        assert_ne!(a, stream(7, Stream::Scenario(1)).next_u64());
        assert_ne!(a, stream(8, Stream::Scenario(0)).next_u64());
        assert_ne!(a, stream(7, Stream::ScenarioActions(0)).next_u64());
        assert_ne!(
            stream(7, Stream::ScenarioActions(0)).next_u64(),
            stream(7, Stream::ScenarioActions(1)).next_u64()
        );
        assert_ne!(
            stream(7, Stream::Init).next_u64(),
            stream(7, Stream::Actions).next_u64()
        );
    }
}
