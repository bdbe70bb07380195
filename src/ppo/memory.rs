//! What a training run holds in memory, computed from its configuration before anything is
//! allocated, so that validation refuses a configuration the machine cannot hold instead of
//! aborting (or exhausting the machine) at its first large allocation.
//!
//! The count is of the buffers that grow with the configuration (a few KiB of fixed state are
//! left out); each is sized as the code sizes it, rounded up where a size depends on the data
//! (a minibatch's share of a remainder, the neighbour lists, counted at their dense worst case).

use super::TrainConfig;
use super::trainer::model_for;
use crate::checkpoint;
use crate::error::Result;
use crate::error::check::implied;
use crate::nn::N_ACTIONS;

/// The most memory a training run may need: 8 GiB, a third of the 2-core development machine's
/// 23 GiB. [`TrainConfig::memory`] counts the paper's run at 21 MiB and a gcn-shared swarm of
/// 1,000 UAVs (`--swarm 1000`) at 1.6 GiB, where their measured peak resident memory is 20 MiB
/// and 1.0 GiB.
pub const MAX_RUN_BYTES: u128 = 8 << 30;

/// Bytes of one `f32`.
const F32: u128 = 4;

/// Hidden-width rows per workspace column: each trunk's two layers and each head's hidden
/// layer, outputs and gradients, the aggregator's mixed features, the heads' input gradients
/// (fewer for most architectures; counted for the largest).
const HIDDEN_ROWS: u128 = 16;

/// Other rows per workspace column: the logits and their gradients, the value and the
/// per-sample scratch of the losses, rounded up.
const OTHER_ROWS: u128 = 64;

const _: () = assert!(2 * N_ACTIONS + 8 <= OTHER_ROWS as usize);

/// Checkpoint bytes beyond the parameter and Adam values: the configuration, the step count,
/// the statistics and two random streams per scenario (each under 100 bytes in bincode).
fn checkpoint_overhead(scenarios: u128) -> u128 {
    64 * 1024 + 256 * scenarios
}

/// The sizes a training run's memory is made of, in bytes ([`TrainConfig::memory`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Memory {
    /// Parameters of the network.
    pub n_params: u128,
    /// The checkpoint file: parameters and both Adam moments, and the rest of the state.
    pub checkpoint: u128,
    /// Everything together, at the peak of an iteration that saves a checkpoint.
    pub total: u128,
}

impl TrainConfig {
    /// The bytes a training run of this configuration holds (the configuration's fields must be
    /// valid on their own; [`TrainConfig::validate`] checks them first, then this). Counted:
    ///
    /// - per parameter, `f32` values for the parameters, Adam's two moments, the two gradient
    ///   branches of each of the `ppo.chunks` chunks and their combination; the initialisation's
    ///   `f64` draws (the whole table, then the largest tensor twice, for its QR) come before the
    ///   chunks' buffers exist and need less;
    /// - the checkpoint, twice: the trainer's copy of its state and the encoded bytes;
    /// - the environment's observation and adjacency values of one step of every scenario;
    /// - the rollout buffer: observations, adjacency (dense or neighbour lists, `n` per sample
    ///   at worst) and eight per-sample values;
    /// - the update's minibatch copy and its workspaces: per minibatch column, the observation,
    ///   its adjacency row, and the activations and gradients of both trunks and heads.
    pub fn memory(&self) -> Result<Memory> {
        let e = &self.env;
        let model = model_for(self)?;
        let p = model.n_params() as u128;
        let (n, d) = (e.n_uavs as u128, e.obs_dim() as u128);
        let hidden = model.config().hidden as u128;
        let scenarios = e.scenarios as u128;
        let checkpoint = 3 * F32 * p + checkpoint_overhead(scenarios);
        let per_param = F32 * p * (3 + 2 * self.ppo.chunks as u128 + 1);
        let step = F32 * scenarios * n * (d + n);
        let samples = e.episode_length as u128 * scenarios * n;
        let rollout = samples * (F32 * (d + n) + 56);
        let mb_cols = (e.episode_length as u128 * scenarios).div_ceil(self.ppo.minibatches as u128)
            * n
            + self.ppo.chunks as u128 * n;
        let update = mb_cols * F32 * (2 * (d + n) + HIDDEN_ROWS * hidden + OTHER_ROWS);
        Ok(Memory {
            n_params: p,
            checkpoint,
            total: per_param + 2 * checkpoint + step + rollout + update,
        })
    }

    /// Refuses a configuration whose checkpoint could not be read back or whose run would need
    /// more than [`MAX_RUN_BYTES`].
    pub(super) fn validate_memory(&self) -> Result<()> {
        let m = self.memory()?;
        implied(
            "arch",
            &format!(
                "bytes of checkpoint ({} parameters of {}, with their Adam moments)",
                m.n_params, self.arch
            ),
            m.checkpoint,
            checkpoint::MAX_BYTES as u128,
        )?;
        implied(
            "env.n_uavs",
            &format!(
                "bytes of memory for the run ({} parameters of {}, {} UAVs)",
                m.n_params, self.arch, self.env.n_uavs
            ),
            m.total,
            MAX_RUN_BYTES,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::EnvConfig;
    use crate::nn::Arch;

    #[test]
    fn the_paper_run_needs_a_few_mib_and_its_checkpoint_is_bounded_closely() {
        for arch in Arch::ALL {
            let cfg = TrainConfig {
                arch,
                ..TrainConfig::default()
            };
            let m = cfg.memory().unwrap();
            assert!(m.total < 64 << 20, "{arch}: {m:?}");
            let ck = crate::ppo::Trainer::new(cfg).unwrap().checkpoint();
            let bytes = checkpoint::encode(&ck).unwrap().len() as u128;
            assert!(bytes <= m.checkpoint, "{arch}: {bytes} > {m:?}");
            assert!(m.checkpoint - bytes < 128 << 10, "{arch}: {bytes} vs {m:?}");
        }
    }

    #[test]
    fn a_global_critic_over_a_large_swarm_is_refused_and_a_shared_one_is_not() {
        let swarm = |arch, n| TrainConfig {
            arch,
            env: EnvConfig::scaled(n),
            ..TrainConfig::default()
        };
        swarm(Arch::GcnShared, 1000).validate().unwrap();
        let m = swarm(Arch::GcnShared, 1000).memory().unwrap();
        assert!(m.total < MAX_RUN_BYTES / 2, "{m:?}");
        let e = swarm(Arch::MlpGlobal, 1000)
            .validate()
            .unwrap_err()
            .to_string();
        assert!(e.contains("bytes of checkpoint"), "{e}");
        let cfg = TrainConfig {
            arch: Arch::MlpGlobal,
            env: EnvConfig {
                n_uavs: 4096,
                scenarios: 1,
                episode_length: 10,
                ..EnvConfig::default()
            },
            ..TrainConfig::default()
        };
        let e = cfg.validate().unwrap_err().to_string();
        assert!(e.contains("mlp-global") && e.contains("checkpoint"), "{e}");
    }

    #[test]
    fn many_chunks_of_a_mid_size_model_exceed_the_run_limit() {
        // A checkpoint that fits (15 M parameters, 175 MiB) but 256 chunks of two gradient
        // buffers each: about 30 GiB.
        let cfg = TrainConfig {
            arch: Arch::MlpGlobal,
            env: EnvConfig {
                n_uavs: 300,
                uav_slots: Some(9),
                scenarios: 1,
                episode_length: 10,
                ..EnvConfig::default()
            },
            ppo: crate::ppo::PpoConfig {
                chunks: 256,
                minibatches: 1,
                ..Default::default()
            },
            ..TrainConfig::default()
        };
        let m = cfg.memory().unwrap();
        assert!(m.checkpoint < checkpoint::MAX_BYTES as u128, "{m:?}");
        let e = cfg.validate().unwrap_err().to_string();
        assert!(e.contains("bytes of memory for the run"), "{e}");
        let fewer = TrainConfig {
            ppo: crate::ppo::PpoConfig {
                minibatches: 1,
                ..Default::default()
            },
            ..cfg
        };
        fewer.validate().unwrap();
    }
}
