//! The adaptive connectivity cost (docs/scenario.md §1.7; ours, the paper has none): a
//! Lagrange multiplier on the rate of moves that break the swarm, set once per iteration by a
//! PID controller (Stooke, Achiam and Abbeel 2020, "Responsive Safety in Reinforcement Learning
//! by PID Lagrangian Methods", Algorithm 2), and the reward it shapes:
//! `(r_i - lambda c_i) / (1 + lambda)` per agent, `c_i` the environment's pivotal-mover cost
//! ([`crate::env::Scenario::costs`]).

use crate::env::{Connectivity, EnvConfig};
use crate::error::check::{non_negative, unit_interval};
use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};
use std::fmt;

/// Whether the trainer charges the connectivity cost, and how its multiplier is set.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ConnectivityCost {
    /// No cost: the rewards are the environment's (the paper's method; the default).
    #[default]
    Off,
    /// The PID Lagrangian: `lambda = max(0, kp e + ki I + kd max(0, J - J_prev))` with
    /// `e = J - budget`, `I = max(0, I + e)`, `J` the iteration's cost rate (charged moves per
    /// agent step).
    Pid {
        /// The cost rate the run may spend, in [0, 1] (default 0.005: one move in 200).
        budget: f64,
        /// Proportional gain (default 20).
        kp: f64,
        /// Integral gain (default 5).
        ki: f64,
        /// Derivative gain, on increases of the rate only (default 20).
        kd: f64,
    },
}

impl ConnectivityCost {
    /// The `pid` mode with its defaults (docs/scenario.md §1.7).
    pub const PID: ConnectivityCost = ConnectivityCost::Pid {
        budget: 0.005,
        kp: 20.0,
        ki: 5.0,
        kd: 20.0,
    };

    /// Whether the cost is charged.
    pub fn is_on(self) -> bool {
        self != ConnectivityCost::Off
    }

    /// Checks the gains and budget, and that the scenario is one where moves can break the
    /// swarm and nothing else already charges for it: `connectivity none`, no action mask.
    pub fn validate(self, env: &EnvConfig) -> Result<()> {
        let ConnectivityCost::Pid { budget, kp, ki, kd } = self else {
            return Ok(());
        };
        unit_interval("ppo.connectivity_cost.budget", budget)?;
        non_negative("ppo.connectivity_cost.kp", kp)?;
        non_negative("ppo.connectivity_cost.ki", ki)?;
        non_negative("ppo.connectivity_cost.kd", kd)?;
        if env.connectivity != Connectivity::None {
            return Err(Error::config(
                "ppo.connectivity_cost",
                format!(
                    "needs env.connectivity=none (the cost takes the place of the shield and \
                     the penalty), got {}",
                    env.connectivity.name()
                ),
            ));
        }
        if env.action_mask.is_on() {
            return Err(Error::config(
                "ppo.connectivity_cost",
                "needs env.action_mask=false (a masked swarm never breaks, so the cost would \
                 always be 0)",
            ));
        }
        Ok(())
    }
}

crate::named!(ConnectivityCost, "ppo.connectivity_cost", "connectivity cost", params [
    ConnectivityCost::Off => "off" = ConnectivityCost::Off,
    ConnectivityCost::Pid { .. } => "pid" = ConnectivityCost::PID,
]);

impl fmt::Display for ConnectivityCost {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ConnectivityCost::Off => write!(f, "off"),
            ConnectivityCost::Pid { budget, kp, ki, kd } => {
                write!(f, "pid(budget {budget}, kp {kp}, ki {ki}, kd {kd})")
            }
        }
    }
}

/// The controller's state: what a checkpoint must hold for a resumed run to set the same
/// multipliers.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PidLagrangian {
    /// The multiplier of the last update (0 before the first).
    pub lambda: f64,
    /// The integral of the rate's excess over the budget, kept at >= 0.
    pub integral: f64,
    /// The rate of the last update (`None` before the first: no derivative kick then).
    pub prev_rate: Option<f64>,
}

impl PidLagrangian {
    /// Folds in the cost rate of one iteration and returns the new multiplier; with the cost
    /// off the multiplier stays 0.
    pub fn update(&mut self, cost: ConnectivityCost, rate: f64) -> f64 {
        let ConnectivityCost::Pid { budget, kp, ki, kd } = cost else {
            return 0.0;
        };
        let e = rate - budget;
        let rise = self.prev_rate.map_or(0.0, |p| (rate - p).max(0.0));
        self.integral = (self.integral + e).max(0.0);
        self.lambda = (kp * e + ki * self.integral + kd * rise).max(0.0);
        self.prev_rate = Some(rate);
        self.lambda
    }

    /// Whether the state is made of finite numbers (a checkpoint's is checked on load).
    pub fn is_finite(&self) -> bool {
        self.lambda.is_finite()
            && self.integral.is_finite()
            && self.prev_rate.is_none_or(f64::is_finite)
    }
}

/// The shaped reward of one agent: `(r - lambda c) / (1 + lambda)`, which keeps the reward's
/// scale as lambda grows (Stooke et al. §4).
pub fn shaped(reward: f64, cost: f64, lambda: f64) -> f64 {
    (reward - lambda * cost) / (1.0 + lambda)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_controller_follows_stooke_et_al() {
        // Dyadic numbers, so that every step is exact.
        let cost = ConnectivityCost::Pid {
            budget: 0.25,
            kp: 2.0,
            ki: 0.5,
            kd: 3.0,
        };
        let mut c = PidLagrangian::default();
        // Over budget by 0.5: I = 0.5, no derivative on the first update.
        assert_eq!(c.update(cost, 0.75), 2.0 * 0.5 + 0.5 * 0.5);
        // Rising to 1: e = 0.75, I = 1.25, rise 0.25.
        assert_eq!(c.update(cost, 1.0), 2.0 * 0.75 + 0.5 * 1.25 + 3.0 * 0.25);
        // Under budget: e = -0.25 shrinks I to 1; -0.5 + 0.5 = 0.
        assert_eq!(c.update(cost, 0.0), 0.0);
        assert_eq!(c.integral, 1.0);
        // Staying under budget: lambda is clamped at 0 (-0.5 + 0.375), then the integral too.
        assert_eq!(c.update(cost, 0.0), 0.0);
        for _ in 0..5 {
            c.update(cost, 0.0);
        }
        assert_eq!((c.integral, c.lambda, c.prev_rate), (0.0, 0.0, Some(0.0)));
        // A falling rate adds no derivative term: from 0.5 down to 0.375, only P and I.
        c.update(cost, 0.5);
        assert_eq!(c.update(cost, 0.375), 2.0 * 0.125 + 0.5 * (0.25 + 0.125));
        let mut off = PidLagrangian::default();
        assert_eq!(off.update(ConnectivityCost::Off, 1.0), 0.0);
        assert_eq!(off, PidLagrangian::default());
    }

    #[test]
    fn the_shaped_reward_is_the_reward_without_cost_or_multiplier() {
        assert_eq!(shaped(3.0, 1.0, 0.0), 3.0);
        assert_eq!(shaped(3.0, 0.0, 1.0), 1.5);
        assert_eq!(shaped(3.0, 1.0, 1.0), 1.0);
    }

    #[test]
    fn bad_settings_are_one_line_errors_naming_the_field() {
        let none = EnvConfig {
            connectivity: Connectivity::None,
            ..EnvConfig::default()
        };
        assert!(ConnectivityCost::PID.validate(&none).is_ok());
        assert!(
            ConnectivityCost::Off
                .validate(&EnvConfig::default())
                .is_ok()
        );
        let msg = |c: ConnectivityCost, e: &EnvConfig| c.validate(e).unwrap_err().to_string();
        let with_budget = |budget| ConnectivityCost::Pid {
            budget,
            kp: 1.0,
            ki: 1.0,
            kd: 0.0,
        };
        for b in [-0.1, 1.5, f64::NAN] {
            let m = msg(with_budget(b), &none);
            assert!(m.contains("ppo.connectivity_cost.budget"), "{m}");
        }
        let m = msg(
            ConnectivityCost::Pid {
                budget: 0.1,
                kp: -1.0,
                ki: 0.0,
                kd: 0.0,
            },
            &none,
        );
        assert!(m.contains("ppo.connectivity_cost.kp"), "{m}");
        for c in [Connectivity::SHIELD, Connectivity::PENALTY] {
            let e = EnvConfig {
                connectivity: c,
                ..EnvConfig::default()
            };
            let m = msg(ConnectivityCost::PID, &e);
            assert!(m.contains("needs env.connectivity=none"), "{m}");
            assert!(!m.contains('\n'));
        }
        let masked = EnvConfig {
            action_mask: crate::env::ActionMask::On,
            ..none
        };
        assert!(msg(ConnectivityCost::PID, &masked).contains("env.action_mask=false"));
    }
}
