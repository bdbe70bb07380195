//! A warm start from the heuristic (docs/scenario.md §3.2, ours): the first iterations of a run
//! clone the virtual-force deployment of [`crate::policy::Heuristic`] into the actor, then warm
//! the critic up with the actor frozen, then hand over to PPO with a cross-entropy term to the
//! heuristic whose weight fades to zero.
//!
//! The phases are iterations of the run (each one rollout, then one update), so that the
//! [`Phase`] of an iteration is a function of its number and a checkpoint taken in any phase
//! resumes bit for bit with no extra state:
//!
//! | iterations | phase | who acts in the rollout | what the update trains |
//! |---|---|---|---|
//! | `bc_iterations` | [`Phase::Clone`] | the heuristic | the actor, cross-entropy to the heuristic's actions |
//! | `dagger_iterations` | [`Phase::Dagger`] | the learner (sampled) | the actor, cross-entropy to the heuristic's actions on the learner's states |
//! | `critic_warmup_iterations` | [`Phase::CriticWarmup`] | the learner | the critic only (actor-owned parameters frozen) |
//! | the rest | [`Phase::Ppo`] | the learner | PPO plus `w_t` times the cross-entropy, `w_t` falling linearly from `ce_weight` to 0 over `ce_fade_iterations` |
//!
//! The heuristic needs the scenario state, not the local observation, so every rollout of a
//! warm-started run labels each sample with the heuristic's action in that state
//! ([`Teacher`]); the rollout also measures the cross-entropy and the greedy agreement with
//! those labels under the rollout policy ([`WarmLog`]).

use crate::env::{N_ACTIONS, Scenario, nearest_allowed};
use crate::error::check::{count, non_negative};
use crate::error::{Error, Result};
use crate::nn::heads::col;
use crate::nn::{Scalar, greedy, logp_entropy_col};
use crate::policy::{Heuristic, HeuristicParams, Policy};
use faer::MatRef;
use serde::{Deserialize, Serialize};

/// The warm start of a run (`warm_start`; docs/scenario.md §3.2): `off` (the paper's method,
/// the default) or `heuristic` with its schedule and the heuristic's weights.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum WarmStart {
    /// No warm start: every iteration is PPO (default).
    #[default]
    Off,
    /// Clone the heuristic, then warm the critic up, then PPO with a fading cross-entropy.
    Heuristic {
        /// Iterations of behaviour cloning on the heuristic's own episodes (20).
        bc_iterations: usize,
        /// Passes over the rollout per cloning update, in both cloning phases (10).
        bc_epochs: usize,
        /// Iterations of DAgger-style cloning on the learner's own states, relabelled by the
        /// heuristic (20).
        dagger_iterations: usize,
        /// Iterations that train only the critic, the actor frozen (10).
        critic_warmup_iterations: usize,
        /// The cross-entropy weight at the first PPO iteration (1.0).
        ce_weight: f64,
        /// PPO iterations over which the weight falls linearly to 0 (100; 0: no term).
        ce_fade_iterations: usize,
        /// The heuristic's weights (those of `policy::HeuristicParams`, defaults tuned there).
        teacher: HeuristicParams,
    },
    // Declared last: checkpoints encode the variant's index, so earlier ones keep theirs.
    /// Residual policy learning on the heuristic (docs/scenario.md §3.3): the actor's logits
    /// are `z_theta(o) + beta log pi_h(a | s)`, `pi_h` the softened heuristic
    /// ([`crate::policy::HeuristicPrior`]), and `z_theta` starts at 0 (the actor's output layer
    /// is zero at iteration 0), so the greedy policy starts as the heuristic itself. Every
    /// iteration is PPO.
    Residual {
        /// The prior's weight `beta` (1.0).
        beta: f64,
        /// The softening temperature `tau`, in units of `accel_high^2` (0.05).
        temperature: f64,
        /// The heuristic's weights (those of `policy::HeuristicParams`, defaults tuned there).
        teacher: HeuristicParams,
    },
}

impl WarmStart {
    /// The heuristic warm start with its default schedule.
    pub const HEURISTIC: WarmStart = WarmStart::Heuristic {
        bc_iterations: 20,
        bc_epochs: 10,
        dagger_iterations: 20,
        critic_warmup_iterations: 10,
        ce_weight: 1.0,
        ce_fade_iterations: 100,
        teacher: HeuristicParams::DEFAULT,
    };

    /// The residual prior on the heuristic with its default weight and temperature.
    pub const RESIDUAL: WarmStart = WarmStart::Residual {
        beta: 1.0,
        temperature: 0.05,
        teacher: HeuristicParams::DEFAULT,
    };

    /// Whether the cloning warm start is on (its phases, its labels and `warm_start.csv`); the
    /// residual prior has none of them.
    pub fn is_on(&self) -> bool {
        matches!(self, WarmStart::Heuristic { .. })
    }

    /// The heuristic prior of a residual policy (`warm_start = residual`), if this is one.
    pub fn prior(&self) -> Option<crate::policy::HeuristicPrior> {
        match *self {
            WarmStart::Residual {
                beta,
                temperature,
                teacher,
            } => Some(crate::policy::HeuristicPrior::new(
                teacher,
                beta,
                temperature,
            )),
            _ => None,
        }
    }

    /// The phase of the iteration that follows `done` completed iterations.
    pub fn phase(&self, done: u64) -> Phase {
        let WarmStart::Heuristic {
            bc_iterations,
            dagger_iterations,
            critic_warmup_iterations,
            ..
        } = *self
        else {
            return Phase::Ppo;
        };
        let (bc, dagger) = (bc_iterations as u64, dagger_iterations as u64);
        let warm = critic_warmup_iterations as u64;
        if done < bc {
            Phase::Clone
        } else if done < bc + dagger {
            Phase::Dagger
        } else if done < bc + dagger + warm {
            Phase::CriticWarmup
        } else {
            Phase::Ppo
        }
    }

    /// The weight of the cross-entropy in the update of the iteration after `done`: 1 in the
    /// cloning phases, 0 in the critic warm-up, and in PPO `ce_weight (1 - k / fade)` for its
    /// `k`-th PPO iteration (from 0) while `k < fade`, then 0.
    pub fn ce_weight(&self, done: u64) -> f64 {
        let WarmStart::Heuristic {
            bc_iterations,
            dagger_iterations,
            critic_warmup_iterations,
            ce_weight,
            ce_fade_iterations,
            ..
        } = *self
        else {
            return 0.0;
        };
        match self.phase(done) {
            Phase::Clone | Phase::Dagger => 1.0,
            Phase::CriticWarmup => 0.0,
            Phase::Ppo => {
                let start = (bc_iterations + dagger_iterations + critic_warmup_iterations) as u64;
                let k = done - start;
                let fade = ce_fade_iterations as u64;
                if k < fade {
                    ce_weight * (1.0 - k as f64 / fade as f64)
                } else {
                    0.0
                }
            }
        }
    }

    /// Passes over the rollout in the update of the iteration after `done`: `bc_epochs` in the
    /// cloning phases, `ppo_epochs` otherwise.
    pub fn epochs(&self, done: u64, ppo_epochs: usize) -> usize {
        match (self, self.phase(done)) {
            (WarmStart::Heuristic { bc_epochs, .. }, Phase::Clone | Phase::Dagger) => *bc_epochs,
            _ => ppo_epochs,
        }
    }

    /// Checks every field; the error names the first invalid one.
    pub fn validate(&self) -> Result<()> {
        if let WarmStart::Residual {
            beta,
            temperature,
            teacher,
        } = *self
        {
            in_range("warm_start.beta", beta, 1e-3, 1e3)?;
            in_range("warm_start.temperature", temperature, 1e-4, 1e4)?;
            return validate_teacher(teacher);
        }
        let WarmStart::Heuristic {
            bc_iterations,
            bc_epochs,
            dagger_iterations,
            critic_warmup_iterations,
            ce_weight,
            ce_fade_iterations,
            teacher,
        } = *self
        else {
            return Ok(());
        };
        const MAX: usize = 10_000_000;
        count("warm_start.bc_iterations", bc_iterations, 0, MAX)?;
        count("warm_start.bc_epochs", bc_epochs, 1, 1_000)?;
        count("warm_start.dagger_iterations", dagger_iterations, 0, MAX)?;
        count(
            "warm_start.critic_warmup_iterations",
            critic_warmup_iterations,
            0,
            MAX,
        )?;
        non_negative("warm_start.ce_weight", ce_weight)?;
        count("warm_start.ce_fade_iterations", ce_fade_iterations, 0, MAX)?;
        validate_teacher(teacher)
    }
}

/// A finite number in `[lo, hi]`, else an error naming `key`.
fn in_range(key: &'static str, x: f64, lo: f64, hi: f64) -> Result<()> {
    if x.is_finite() && (lo..=hi).contains(&x) {
        Ok(())
    } else {
        Err(Error::config(
            key,
            format!("must be a finite number in [{lo}, {hi}], got {x}"),
        ))
    }
}

/// The heuristic's weights of either warm start: finite, with `spring_scale > 0`.
fn validate_teacher(teacher: HeuristicParams) -> Result<()> {
    for ((key, _), (_, x)) in TEACHER_KEYS.iter().zip(teacher.weights()) {
        if !x.is_finite() {
            return Err(Error::config(key, format!("must be finite, got {x}")));
        }
    }
    if teacher.spring_scale <= 0.0 {
        return Err(Error::config(
            "warm_start.teacher.spring_scale",
            format!("must be > 0, got {}", teacher.spring_scale),
        ));
    }
    Ok(())
}

crate::named!(WarmStart, "warm_start", "warm start", params [
    WarmStart::Off => "off" = WarmStart::Off,
    WarmStart::Heuristic { .. } => "heuristic" = WarmStart::HEURISTIC,
    WarmStart::Residual { .. } => "residual" = WarmStart::RESIDUAL,
]);

/// The configuration keys of the heuristic's weights, in the order of
/// [`HeuristicParams::weights`] (with their short names).
const TEACHER_KEYS: [(&str, &str); 9] = [
    ("warm_start.teacher.lookahead", "lookahead"),
    ("warm_start.teacher.attract_gain", "attract_gain"),
    ("warm_start.teacher.attract_cap", "attract_cap"),
    ("warm_start.teacher.repulse_gain", "repulse_gain"),
    ("warm_start.teacher.repulse_range", "repulse_range"),
    ("warm_start.teacher.spring_gain", "spring_gain"),
    ("warm_start.teacher.spring_start", "spring_start"),
    ("warm_start.teacher.spring_scale", "spring_scale"),
    ("warm_start.teacher.force_min", "force_min"),
];

/// What an iteration is for (see the module docs); `metrics` writes it as its number.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Phase {
    /// Behaviour cloning on the heuristic's episodes (0).
    Clone,
    /// Cloning on the learner's states, relabelled (1).
    Dagger,
    /// Critic only, actor frozen (2).
    CriticWarmup,
    /// PPO (3), with the fading cross-entropy while its weight is above 0.
    #[default]
    Ppo,
}

crate::named!(Phase, "phase", "warm-start phase", [
    Clone => "clone",
    Dagger => "dagger",
    CriticWarmup => "critic-warmup",
    Ppo => "ppo",
]);

impl Phase {
    /// The phase's number in `warm_start.csv` (0 clone, 1 dagger, 2 critic-warmup, 3 ppo).
    pub fn index(self) -> u64 {
        Phase::ALL.iter().position(|p| *p == self).unwrap_or(0) as u64
    }
}

/// What a warm-started iteration adds to its log (`warm_start.csv`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct WarmLog {
    /// The iteration's phase.
    pub phase: Phase,
    /// The cross-entropy weight of its update.
    pub ce_weight: f64,
    /// Mean over the rollout's samples of `-log pi(a_heur | o)` under the rollout policy
    /// (the masked distribution with the action mask on).
    pub ce_loss: f64,
    /// Share of the rollout's samples whose greedy action (the most probable allowed one) is
    /// the heuristic's.
    pub agreement: f64,
}

/// The heuristic as a labeller of rollouts: its action for every agent of every scenario at
/// every step, projected onto the allowed actions when the action mask is on. One
/// [`Labeler`] per scenario, so that the scenarios of a rollout stay independent (and run on
/// any number of threads); their scores are summed in scenario order.
#[derive(Debug, Clone)]
pub struct Teacher {
    params: HeuristicParams,
    /// Whether the heuristic's actions are the ones the rollout takes (phase `clone`).
    pub acts: bool,
    labelers: Vec<Labeler>,
}

/// One scenario's share of a [`Teacher`]: the heuristic with its scratch, and the sums of the
/// episode's cross-entropy and agreement.
#[derive(Debug, Clone)]
pub struct Labeler {
    heuristic: Heuristic,
    /// The learner's greedy actions of a step.
    greedy: Vec<usize>,
    ce_sum: f64,
    agree: u64,
    samples: u64,
}

impl Teacher {
    /// The heuristic with `params`.
    pub fn new(params: HeuristicParams) -> Self {
        Teacher {
            params,
            acts: false,
            labelers: Vec::new(),
        }
    }

    /// Starts a rollout of `scenarios` scenarios: one labeller each, with cleared sums.
    pub fn start(&mut self, scenarios: usize) -> &mut [Labeler] {
        let params = self.params;
        self.labelers.resize_with(scenarios, || Labeler {
            heuristic: Heuristic::new(params),
            greedy: Vec::new(),
            ce_sum: 0.0,
            agree: 0,
            samples: 0,
        });
        for l in &mut self.labelers {
            (l.ce_sum, l.agree, l.samples) = (0.0, 0, 0);
        }
        &mut self.labelers
    }

    /// The rollout's mean cross-entropy and agreement (sums in scenario order).
    pub fn scores(&self) -> (f64, f64) {
        let (mut ce, mut agree, mut samples) = (0.0, 0, 0);
        for l in &self.labelers {
            ce += l.ce_sum;
            agree += l.agree;
            samples += l.samples;
        }
        let k = samples.max(1) as f64;
        (ce / k, agree as f64 / k)
    }
}

impl Labeler {
    /// Labels one step of scenario `sc`: writes the heuristic's (allowed) action per agent
    /// into `labels`, scores the learner's `logits` (one column per agent) against them and,
    /// when the teacher `acts`, replaces the sampled `actions` (and their `logp`) by the labels.
    #[allow(clippy::too_many_arguments)]
    pub fn label<T: Scalar>(
        &mut self,
        sc: &Scenario,
        obs: &[f32],
        mask: Option<&[u8]>,
        logits: MatRef<'_, T>,
        labels: &mut [usize],
        actions: &mut [usize],
        logp: &mut [T],
        acts: bool,
    ) {
        let cfg = sc.config();
        let k = N_ACTIONS;
        self.heuristic.act(sc, obs, labels);
        self.greedy.resize(labels.len(), 0);
        greedy(logits, mask, &mut self.greedy);
        let (mut lp, mut p) = ([T::ZERO; N_ACTIONS], [T::ZERO; N_ACTIONS]);
        for (j, label) in labels.iter_mut().enumerate() {
            let m = mask.map(|m| &m[j * k..(j + 1) * k]);
            if let Some(m) = m {
                *label = nearest_allowed(cfg, *label, m);
            }
            let z = col(logits, j);
            let (l, _) = logp_entropy_col(z, *label, m, &mut lp, &mut p);
            self.ce_sum -= l.to_f64();
            self.agree += u64::from(self.greedy[j] == *label);
            self.samples += 1;
            if acts {
                actions[j] = *label;
                logp[j] = l;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_schedule_runs_clone_dagger_warmup_then_fading_ppo() {
        let w = WarmStart::Heuristic {
            bc_iterations: 2,
            bc_epochs: 3,
            dagger_iterations: 1,
            critic_warmup_iterations: 2,
            ce_weight: 0.5,
            ce_fade_iterations: 4,
            teacher: HeuristicParams::DEFAULT,
        };
        let phases: Vec<Phase> = (0..7).map(|t| w.phase(t)).collect();
        use Phase::*;
        assert_eq!(
            phases,
            [Clone, Clone, Dagger, CriticWarmup, CriticWarmup, Ppo, Ppo]
        );
        let weights: Vec<f64> = (0..11).map(|t| w.ce_weight(t)).collect();
        assert_eq!(
            weights,
            [1.0, 1.0, 1.0, 0.0, 0.0, 0.5, 0.375, 0.25, 0.125, 0.0, 0.0]
        );
        assert_eq!((w.epochs(2, 10), w.epochs(3, 10)), (3, 10));
        assert_eq!(WarmStart::Off.phase(0), Ppo);
        assert_eq!(WarmStart::Off.ce_weight(0), 0.0);
        assert_eq!(Phase::CriticWarmup.index(), 2);
    }

    #[test]
    fn teacher_keys_follow_the_weights() {
        for ((key, name), (field, _)) in TEACHER_KEYS.iter().zip(HeuristicParams::DEFAULT.weights())
        {
            assert_eq!(*name, field);
            assert_eq!(*key, format!("warm_start.teacher.{field}"));
        }
    }
}
