//! The scenario's configuration (docs/scenario.md §1): one struct whose `Default` is the paper's
//! setting, with this project's choices marked where the paper is silent.

use crate::error::check::{count, implied, non_negative, positive, unit_interval};
use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};
use std::fmt;

/// How terminals are laid out at each reset (docs/scenario.md §1.1).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TerminalLayout {
    /// Uniform on the map (paper §4.2).
    Uniform,
    /// Gaussian clusters (ours, after the public Soft-DRGN code): `clusters` centres at least
    /// `separation * map` apart, terminal k around centre k mod `clusters` with standard deviation
    /// `sigma * map`, clipped to the map.
    Clustered {
        /// Number of centres (default 3).
        clusters: usize,
        /// Standard deviation as a fraction of the map side (default 0.1).
        sigma: f64,
        /// Minimum centre distance as a fraction of the map side (default 0.25).
        separation: f64,
    },
}

impl Connectivity {
    /// The `penalty` mode with its default weight 5 (the paper's scenario).
    pub const PENALTY: Connectivity = Connectivity::Penalty { weight: 5.0 };
    /// The `shield` mode with its default undo penalty 0.
    pub const SHIELD: Connectivity = Connectivity::Shield { undo_penalty: 0.0 };
    /// The `repair` mode with its default change penalty 0.
    pub const REPAIR: Connectivity = Connectivity::Repair {
        change_penalty: 0.0,
    };

    /// Whether the mode is a safety layer that changes moves (`shield` or `repair`), so that
    /// the swarm stays connected whatever the policy proposes.
    pub fn changes_moves(self) -> bool {
        matches!(
            self,
            Connectivity::Shield { .. } | Connectivity::Repair { .. }
        )
    }
}

impl TerminalLayout {
    /// The `clustered` layout with the defaults of docs/scenario.md §1.1.
    pub const CLUSTERED: TerminalLayout = TerminalLayout::Clustered {
        clusters: 3,
        sigma: 0.1,
        separation: 0.25,
    };
}

/// The individual reward term (docs/scenario.md §1.4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum IndividualReward {
    /// n_i = terminals within coverage radius of i; -1 if none (paper §3.1.3).
    Paper,
    /// n_i counts only terminals that no other UAV covers (Soft-DRGN code).
    Exclusive,
}

/// The group reward term (docs/scenario.md §1.4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum GroupReward {
    /// 0.1 (total - n_i), the paper's formula.
    Formula,
    /// 0.1 (total_c - n_i) / (|c| - 1) over i's connected component c, 0 when alone.
    ComponentAverage,
}

/// Connectivity preservation (docs/scenario.md §1.5; the paper names the goal, not the mechanism).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Connectivity {
    /// Agents outside the largest component get `-weight` (ties: the component of the lowest id).
    Penalty {
        /// Penalty per agent and step (default 5).
        weight: f64,
    },
    /// Moves that would disconnect the swarm are undone; each undone UAV gets `-undo_penalty`.
    Shield {
        /// Penalty per undone move (default 0).
        undo_penalty: f64,
    },
    /// No connectivity term (ablations).
    None,
    // Declared last: checkpoints encode the variant's index, so earlier ones keep theirs.
    /// The minimal-intervention filter (docs/scenario.md §1.5): when the proposed joint move
    /// disconnects the swarm, the actions of as few UAVs as it can find are replaced, each by
    /// the nearest action (in acceleration) that reconnects, pivotal movers first; velocities
    /// are kept. Each changed UAV gets `-change_penalty`.
    Repair {
        /// Penalty per changed move (default 0).
        change_penalty: f64,
    },
}

// The names of the command line and of configs; serde's kebab-case variant names, which trace
// headers use, are the same (pinned by a test in `trace`).
crate::named!(Connectivity, "env.connectivity", "connectivity mode", params [
    Connectivity::Penalty { .. } => "penalty" = Connectivity::PENALTY,
    Connectivity::Shield { .. } => "shield" = Connectivity::SHIELD,
    Connectivity::Repair { .. } => "repair" = Connectivity::REPAIR,
    Connectivity::None => "none" = Connectivity::None,
]);
crate::named!(TerminalLayout, "env.terminal_layout", "terminal layout", params [
    TerminalLayout::Uniform => "uniform" = TerminalLayout::Uniform,
    TerminalLayout::Clustered { .. } => "clustered" = TerminalLayout::CLUSTERED,
]);
crate::named!(IndividualReward, "env.individual_reward", "individual reward", [
    Paper => "paper",
    Exclusive => "exclusive",
]);
crate::named!(GroupReward, "env.group_reward", "group reward", [
    Formula => "formula",
    ComponentAverage => "component-average",
]);

impl fmt::Display for Connectivity {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Connectivity::Penalty { weight } => write!(f, "penalty({weight})"),
            Connectivity::Shield { undo_penalty } => write!(f, "shield({undo_penalty})"),
            Connectivity::Repair { change_penalty } => write!(f, "repair({change_penalty})"),
            Connectivity::None => write!(f, "none"),
        }
    }
}

impl fmt::Display for TerminalLayout {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TerminalLayout::Uniform => write!(f, "uniform"),
            TerminalLayout::Clustered {
                clusters,
                sigma,
                separation,
            } => write!(f, "clustered({clusters},{sigma},{separation})"),
        }
    }
}

/// Which preemptive connectivity mask offers each UAV its actions (docs/scenario.md §1.5; see
/// [`crate::env::write_action_mask`]).
///
/// Named `off`, `on` (mask v1) and `v2` on the command line and in settings. A configuration
/// writes `off` and `on` as the booleans `false` and `true` (what they were before v2 existed,
/// so that every `config.json`, metrics header and checkpoint written since reads the same),
/// and `v2` as the text `"v2"`; `false`, `true`, `off`, `on` and `v2` all read back. In a
/// checkpoint it is one byte, 0, 1 or 2 (a boolean's byte for the first two).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ActionMask {
    /// No mask: every action is offered.
    #[default]
    Off,
    /// Mask v1: both ends of each spanning-tree link, with their braking balls, inside one ball
    /// of half the comm range.
    On,
    /// Mask v2: each spanning-tree link kept within the comm range along the two UAVs'
    /// synchronised braking paths, its slack split evenly between its ends.
    V2,
}

impl ActionMask {
    /// Whether a mask is on (v1 or v2).
    pub fn is_on(self) -> bool {
        self != ActionMask::Off
    }
}

crate::named!(ActionMask, "env.action_mask", "action mask", [
    Off => "off",
    On => "on",
    V2 => "v2",
]);

/// The names a configuration reads (see [`ActionMask`]).
const MASK_NAMES: &[&str] = &["false", "true", "v2", "off", "on"];

impl Serialize for ActionMask {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        if !s.is_human_readable() {
            return s.serialize_u8(*self as u8);
        }
        match self {
            ActionMask::Off => s.serialize_bool(false),
            ActionMask::On => s.serialize_bool(true),
            ActionMask::V2 => s.serialize_str("v2"),
        }
    }
}

impl<'de> Deserialize<'de> for ActionMask {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        use serde::de::{self, EnumAccess, VariantAccess, Visitor};
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = ActionMask;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("off, on or v2")
            }
            fn visit_u8<E: de::Error>(self, b: u8) -> std::result::Result<ActionMask, E> {
                ActionMask::ALL
                    .get(usize::from(b))
                    .copied()
                    .ok_or_else(|| E::custom(format!("action mask {b} is not 0, 1 or 2")))
            }
            fn visit_bool<E: de::Error>(self, b: bool) -> std::result::Result<ActionMask, E> {
                Ok(if b { ActionMask::On } else { ActionMask::Off })
            }
            fn visit_str<E: de::Error>(self, s: &str) -> std::result::Result<ActionMask, E> {
                match s {
                    "false" => Ok(ActionMask::Off),
                    "true" => Ok(ActionMask::On),
                    _ => s.parse().map_err(|_| E::unknown_variant(s, MASK_NAMES)),
                }
            }
            fn visit_enum<A: EnumAccess<'de>>(
                self,
                a: A,
            ) -> std::result::Result<ActionMask, A::Error> {
                let (name, v): (String, _) = a.variant()?;
                v.unit_variant()?;
                self.visit_str(&name)
            }
        }
        if d.is_human_readable() {
            // As an enum of unit variants, which the settings' reader names and lists.
            d.deserialize_enum("ActionMask", MASK_NAMES, V)
        } else {
            d.deserialize_u8(V)
        }
    }
}

/// Every field of docs/scenario.md §1. `Default` is the paper's scenario (§4.2) plus our choices.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EnvConfig {
    /// Side of the square map, origin at a corner (paper: 200).
    pub map_size: f64,
    /// Number of UAVs `n` (paper: 10).
    pub n_uavs: usize,
    /// Terminals, static within an episode, new each episode (paper: 120).
    pub n_terminals: usize,
    /// Terminal layout (paper: uniform).
    pub terminal_layout: TerminalLayout,
    /// A UAV covers terminals within this distance (paper: 15).
    pub coverage_radius: f64,
    /// A UAV observes terminals within this distance (paper: 19).
    pub sensing_radius: f64,
    /// Two UAVs are linked iff their distance is at most this (paper: 30).
    pub comm_range: f64,
    /// Steps per episode; the end is a time limit, not a terminal state (paper: 100).
    pub episode_length: usize,
    /// Parallel scenarios per PPO update (paper §4.3: 5).
    pub scenarios: usize,
    /// Time step (ours: 1).
    pub dt: f64,
    /// Low acceleration magnitude (ours: 0.5).
    pub accel_low: f64,
    /// High acceleration magnitude (ours: 1.0).
    pub accel_high: f64,
    /// Speed limit; the velocity norm is clipped to it (ours: 2.0).
    pub v_max: f64,
    /// Velocity retention per step, v' = drag v + a dt (ours: 0.8).
    pub drag: f64,
    /// Connectivity preservation mode (ours: penalty with weight 5).
    pub connectivity: Connectivity,
    /// Individual reward form (paper's by default).
    pub individual_reward: IndividualReward,
    /// Group reward form (paper's formula by default).
    pub group_reward: GroupReward,
    /// Sensed terminal slots in the observation (ours: 12).
    pub sensed_terminals: usize,
    /// Neighbour UAV slots in the observation; `None` is the paper's n - 1. Set it to bound
    /// the observation of very large swarms.
    pub uav_slots: Option<usize>,
    /// Minimum distance between UAVs at placement (ours: 1).
    pub min_separation: f64,
    /// Redraws allowed per UAV (or cluster centre) before placement fails (ours: 10,000).
    pub placement_redraws: usize,
    /// Offer each UAV only the actions of a preemptive connectivity mask (ours, off by
    /// default; see [`crate::env::write_action_mask`]): the swarm then stays connected by
    /// construction.
    pub action_mask: ActionMask,
}

impl Default for EnvConfig {
    fn default() -> Self {
        EnvConfig {
            map_size: 200.0,
            n_uavs: 10,
            n_terminals: 120,
            terminal_layout: TerminalLayout::Uniform,
            coverage_radius: 15.0,
            sensing_radius: 19.0,
            comm_range: 30.0,
            episode_length: 100,
            scenarios: 5,
            dt: 1.0,
            accel_low: 0.5,
            accel_high: 1.0,
            v_max: 2.0,
            drag: 0.8,
            connectivity: Connectivity::PENALTY,
            individual_reward: IndividualReward::Paper,
            group_reward: GroupReward::Formula,
            sensed_terminals: 12,
            uav_slots: None,
            min_separation: 1.0,
            placement_redraws: 10_000,
            action_mask: ActionMask::Off,
        }
    }
}

impl EnvConfig {
    /// The paper's scenario scaled to `n` UAVs at its densities (docs/scenario.md §1.8): 12
    /// terminals per UAV on a map of side `200 sqrt(n / 10)` (the paper's 120 terminals and 10
    /// UAVs per 200 x 200), at most 9 neighbour slots (the paper's n - 1), and
    /// `max(1, 50 / n)` parallel scenarios (about the paper's 50 agents per step); every other
    /// field is the paper's. `scaled(10)` is the default configuration.
    ///
    /// ```
    /// use sbppo::env::EnvConfig;
    ///
    /// assert_eq!(EnvConfig::scaled(10), EnvConfig::default());
    /// let c = EnvConfig::scaled(1000);
    /// assert_eq!((c.n_terminals, c.map_size, c.scenarios, c.uav_slots), (12_000, 2000.0, 1, Some(9)));
    /// ```
    pub fn scaled(n: usize) -> EnvConfig {
        let d = EnvConfig::default();
        EnvConfig {
            n_uavs: n,
            n_terminals: d.n_terminals * n / d.n_uavs,
            map_size: d.map_size * (n as f64 / d.n_uavs as f64).sqrt(),
            scenarios: (d.scenarios * d.n_uavs / n.max(1)).max(1),
            uav_slots: (n > d.n_uavs).then_some(d.n_uavs - 1),
            ..d
        }
    }
}

/// Bounds that keep every buffer of a scenario allocatable.
const MAX_UAVS: usize = 4_096;
const MAX_TERMINALS: usize = 10_000_000;
/// Observation and adjacency values of one step of all scenarios (2^28 f32 values: 1 GiB).
const MAX_STEP_VALUES: u128 = 1 << 28;
/// Terminal-steps of one episode (the coverage work: about a second per 10^8).
const MAX_TERMINAL_STEPS: u128 = 200_000_000;
const MAX_STEPS: usize = 1_000_000;
const MAX_SLOTS: usize = 4_096;

impl EnvConfig {
    /// Checks every field; the error names the first invalid one.
    pub fn validate(&self) -> Result<()> {
        positive("env.map_size", self.map_size)?;
        count("env.n_uavs", self.n_uavs, 1, MAX_UAVS)?;
        count("env.n_terminals", self.n_terminals, 1, MAX_TERMINALS)?;
        if let TerminalLayout::Clustered {
            clusters,
            sigma,
            separation,
        } = self.terminal_layout
        {
            count("env.terminal_layout.clusters", clusters, 1, 1_000)?;
            positive("env.terminal_layout.sigma", sigma)?;
            non_negative("env.terminal_layout.separation", separation)?;
            if separation * (clusters as f64 - 1.0).sqrt() > 1.0 {
                return Err(Error::config(
                    "env.terminal_layout.separation",
                    format!("{clusters} centres cannot be {separation} map apart"),
                ));
            }
        }
        positive("env.coverage_radius", self.coverage_radius)?;
        positive("env.sensing_radius", self.sensing_radius)?;
        positive("env.comm_range", self.comm_range)?;
        count("env.episode_length", self.episode_length, 1, MAX_STEPS)?;
        count("env.scenarios", self.scenarios, 1, 1_000)?;
        positive("env.dt", self.dt)?;
        non_negative("env.accel_low", self.accel_low)?;
        non_negative("env.accel_high", self.accel_high)?;
        positive("env.v_max", self.v_max)?;
        unit_interval("env.drag", self.drag)?;
        match self.connectivity {
            Connectivity::Penalty { weight } => non_negative("env.connectivity.weight", weight)?,
            Connectivity::Shield { undo_penalty } => {
                non_negative("env.connectivity.undo_penalty", undo_penalty)?
            }
            Connectivity::Repair { change_penalty } => {
                non_negative("env.connectivity.change_penalty", change_penalty)?
            }
            Connectivity::None => {}
        }
        count("env.sensed_terminals", self.sensed_terminals, 0, MAX_SLOTS)?;
        if let Some(k) = self.uav_slots {
            count("env.uav_slots", k, 0, self.n_uavs - 1)?;
        }
        non_negative("env.min_separation", self.min_separation)?;
        if self.n_uavs > 1 && self.min_separation >= self.comm_range {
            return Err(Error::config(
                "env.min_separation",
                format!(
                    "must be below comm_range {}, got {}",
                    self.comm_range, self.min_separation
                ),
            ));
        }
        // Discs of diameter min_separation must fit on the map (a necessary condition; the
        // placement's redraw bound catches the rest without hanging).
        let per_side = (self.map_size / self.min_separation.max(f64::MIN_POSITIVE)).floor() + 1.0;
        if self.n_uavs > 1 && (self.n_uavs as f64) > per_side * per_side {
            return Err(Error::config(
                "env.n_uavs",
                format!(
                    "{} UAVs cannot be {} apart on a {} map",
                    self.n_uavs, self.min_separation, self.map_size
                ),
            ));
        }
        count(
            "env.placement_redraws",
            self.placement_redraws,
            1,
            100_000_000,
        )?;
        if self.action_mask.is_on() && self.drag >= 1.0 {
            return Err(Error::config(
                "env.action_mask",
                format!(
                    "needs drag below 1 (a UAV must be able to brake to a stop), got {}",
                    self.drag
                ),
            ));
        }
        self.validate_implied_sizes()
    }

    /// Each field is bounded, but their products are what the buffers and an episode's work
    /// grow with: bound those too, so that a crafted config is refused, not run out of memory.
    /// The adjacency term is `n` values per agent whether it is dense (up to 32 UAVs) or
    /// neighbour lists (their worst case, a swarm packed within comm range).
    fn validate_implied_sizes(&self) -> Result<()> {
        let (s, n) = (self.scenarios as u128, self.n_uavs as u128);
        implied(
            "env.scenarios",
            "observation and adjacency values per step (scenarios x n_uavs x (obs_dim + n_uavs))",
            s * n * (self.obs_dim() as u128 + n),
            MAX_STEP_VALUES,
        )?;
        implied(
            "env.scenarios",
            "terminals over the parallel scenarios (scenarios x n_terminals)",
            s * self.n_terminals as u128,
            MAX_TERMINALS as u128,
        )?;
        implied(
            "env.episode_length",
            "terminal-steps per episode (episode_length x n_terminals)",
            self.episode_length as u128 * self.n_terminals as u128,
            MAX_TERMINAL_STEPS,
        )
    }

    /// Neighbour UAV slots in the observation (n - 1 unless `uav_slots` bounds it).
    pub fn uav_slot_count(&self) -> usize {
        self.uav_slots.unwrap_or(self.n_uavs - 1)
    }

    /// Length of one agent's observation (docs/scenario.md §1.6): n + 20 + 2 + 3 k_t + 3 k_u; 95 by
    /// default.
    pub fn obs_dim(&self) -> usize {
        self.n_uavs + 2 * POSITION_BITS + 2 + 3 * self.sensed_terminals + 3 * self.uav_slot_count()
    }

    /// Length of one agent's global state (docs/scenario.md §1.6): its own observation, then all
    /// agents'.
    pub fn global_state_dim(&self) -> usize {
        self.obs_dim() * (self.n_uavs + 1)
    }
}

/// Bits per axis of the binary position code (the paper's "20-unit encoding" is 2 x 10).
pub const POSITION_BITS: usize = 10;
