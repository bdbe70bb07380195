//! The connectivity safety layers of the training library (docs/scenario.md §1.5), for the
//! swarm: a policy trained under one of them expects it in flight too. Each is a swarm-level
//! function of the whole swarm's state, which a ground station or a simulator calls once per
//! step, into buffers the caller provides ([`Scratch`], sized by [`int_scratch_len`] and
//! [`real_scratch_len`]); nothing allocates, and a wrong length is a [`SafetyError`], never a
//! panic.
//!
//! - [`shield`]: the proposed moves are made, then undone (position back, velocity 0) one UAV
//!   at a time until the swarm is connected (`env.connectivity = shield`).
//! - [`repair`]: the minimal-intervention filter: as few UAVs as it can find get the nearest
//!   action that reconnects the swarm, velocity kept (`env.connectivity = repair`).
//! - [`write_mask`]: the preemptive masks v1 and v2 (`env.action_mask = on | v2`): the actions
//!   each UAV may take so that the swarm stays connected whatever the others do among theirs;
//!   [`masked_argmax`] is the greedy action under the mask (what the library's trained policy
//!   takes), [`nearest_allowed`] and [`hold_to_mask`] hold any proposed action to it (the
//!   library's `policy::Masked`).
//!
//! # Same bits as the training library
//! The library computes all of this in plain IEEE `f64`, without fused multiply-adds; this
//! module does the same operations in the same order (square roots correctly rounded,
//! [`crate::math::sqrt`]), so that on the same state it undoes, replaces and masks exactly what
//! the library does, and the resulting positions and velocities are the library's bit for bit
//! (`tests/onboard_safety.rs` of the `sbppo` crate checks it on thousands of states of real
//! episodes). A near copy would now and then decide a test at a rounding boundary (a link at
//! exactly the comm range, a mask test at exactly half of it) the other way, undo or allow
//! another move than the library would, and the flight would part from the trajectories the
//! policy was trained and evaluated on.
//!
//! # Cost
//! The communication graph is rebuilt from all pairs, `O(n^2)` per rebuild; the shield rebuilds
//! it once per undo (at most `n`), the repair filter once per UAV it tests as a pivotal mover
//! and once per action it tries (at most `16 n`), so a step that breaks the swarm costs up to
//! `O(n^3)`, a step that does not `O(n^2)`; the masks cost `O(n^2)`. Meant for swarms of tens
//! of UAVs; at most [`MAX_AGENTS`].

use core::fmt;

use crate::blob::MAX_AGENTS;
use crate::math::sqrt;
use crate::obs::{Accel, N_ACTIONS, dist2};

/// The connectivity mode a policy was trained with (the library's `env.connectivity`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Connectivity {
    /// No connectivity term (`none`).
    None,
    /// A reward penalty for the UAVs outside the largest component (`penalty`): a training
    /// signal only, nothing to run on board.
    Penalty,
    /// Moves undone until the swarm is connected ([`shield`]).
    Shield,
    /// The minimal-intervention filter ([`repair`]).
    Repair,
}

impl Connectivity {
    /// Every mode, in code order.
    pub const ALL: [Connectivity; 4] = [
        Connectivity::None,
        Connectivity::Penalty,
        Connectivity::Shield,
        Connectivity::Repair,
    ];

    /// The code stored in a blob (the position in [`Connectivity::ALL`]).
    pub fn code(self) -> u32 {
        self as u32
    }

    /// The mode of a stored code.
    pub fn from_code(code: u32) -> Option<Connectivity> {
        Connectivity::ALL.get(code as usize).copied()
    }

    /// The library's name (`none`, `penalty`, `shield`, `repair`).
    pub fn name(self) -> &'static str {
        match self {
            Connectivity::None => "none",
            Connectivity::Penalty => "penalty",
            Connectivity::Shield => "shield",
            Connectivity::Repair => "repair",
        }
    }

    /// Whether the mode changes moves after the policy chose them (`shield` or `repair`).
    pub fn changes_moves(self) -> bool {
        matches!(self, Connectivity::Shield | Connectivity::Repair)
    }
}

/// The preemptive mask a policy was trained under (the library's `env.action_mask`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ActionMask {
    /// No mask (`off`).
    Off,
    /// Mask v1 (`on`).
    V1,
    /// Mask v2 (`v2`).
    V2,
}

impl ActionMask {
    /// Every mask, in code order.
    pub const ALL: [ActionMask; 3] = [ActionMask::Off, ActionMask::V1, ActionMask::V2];

    /// The code stored in a blob (the position in [`ActionMask::ALL`], as in the library's
    /// checkpoints).
    pub fn code(self) -> u32 {
        self as u32
    }

    /// The mask of a stored code.
    pub fn from_code(code: u32) -> Option<ActionMask> {
        ActionMask::ALL.get(code as usize).copied()
    }

    /// The library's name (`off`, `on`, `v2`).
    pub fn name(self) -> &'static str {
        match self {
            ActionMask::Off => "off",
            ActionMask::V1 => "on",
            ActionMask::V2 => "v2",
        }
    }
}

/// The safety layer a policy was trained with, as its blob records it: two independent
/// settings of the library, the connectivity mode and the action mask. In flight the mask
/// comes first (the policy picks among the allowed actions, [`masked_argmax`]), then the
/// connectivity mode's layer, if it changes moves, filters the chosen moves ([`shield`] or
/// [`repair`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Safety {
    /// `env.connectivity`.
    pub connectivity: Connectivity,
    /// `env.action_mask`.
    pub action_mask: ActionMask,
}

/// `shield`, `mask v2 + repair`, `none (penalty only)`, ...: the layers to run, in order.
impl fmt::Display for Safety {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mask = match self.action_mask {
            ActionMask::Off => None,
            ActionMask::V1 => Some("mask v1"),
            ActionMask::V2 => Some("mask v2"),
        };
        let filter = self
            .connectivity
            .changes_moves()
            .then(|| self.connectivity.name());
        match (mask, filter) {
            (Some(m), Some(c)) => write!(f, "{m} + {c}"),
            (Some(m), None) => f.write_str(m),
            (None, Some(c)) => f.write_str(c),
            (None, None) if self.connectivity == Connectivity::Penalty => {
                f.write_str("none (penalty only)")
            }
            (None, None) => f.write_str("none"),
        }
    }
}

/// The physics a safety layer needs: the library's dynamics (docs/scenario.md §1.3) and the
/// comm range. [`crate::Header::dynamics`] gives a blob's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dynamics {
    /// Side of the square map, origin at a corner.
    pub map_size: f64,
    /// Two UAVs are linked iff their distance is at most this.
    pub comm_range: f64,
    /// Time step.
    pub dt: f64,
    /// Velocity retention per step: `v' = drag v + a dt`.
    pub drag: f64,
    /// Speed limit.
    pub v_max: f64,
    /// The actions' acceleration magnitudes.
    pub accel: Accel,
}

impl Dynamics {
    /// The state of a UAV at `p` moving at `v` after `action`, as the library's step moves it:
    /// `v' = drag v + a dt`, clipped to `v_max` in norm, `p' = p + v' dt`, then the walls
    /// (clamped to the map, the velocity component into the wall zeroed). `None` for an action
    /// outside `0..17`.
    pub fn advance(&self, action: usize, p: [f64; 2], v: [f64; 2]) -> Option<([f64; 2], [f64; 2])> {
        let a = self.accel.of(action)?;
        let dt = self.dt;
        let mut vx = self.drag * v[0] + a[0] * dt;
        let mut vy = self.drag * v[1] + a[1] * dt;
        let speed = sqrt(vx * vx + vy * vy);
        if speed > self.v_max {
            let s = self.v_max / speed;
            vx *= s;
            vy *= s;
        }
        let (x, vx) = wall(p[0] + vx * dt, vx, self.map_size);
        let (y, vy) = wall(p[1] + vy * dt, vy, self.map_size);
        Some(([x, y], [vx, vy]))
    }

    /// [`Dynamics::advance`] of an action known to be in range.
    fn step(&self, action: usize, p: [f64; 2], v: [f64; 2]) -> ([f64; 2], [f64; 2]) {
        self.advance(action, p, v).unwrap_or((p, v))
    }

    /// The acceleration of an action known to be in range.
    fn accel_of(&self, action: usize) -> [f64; 2] {
        self.accel.of(action).unwrap_or([0.0; 2])
    }

    fn check(&self, mask: bool) -> Result<(), SafetyError> {
        let positive = |x: f64| x.is_finite() && x > 0.0;
        let bad = |what| Err(SafetyError::Dynamics { what });
        if !positive(self.map_size) {
            return bad("map_size");
        }
        if !positive(self.comm_range) {
            return bad("comm_range");
        }
        if !positive(self.dt) {
            return bad("dt");
        }
        if !positive(self.v_max) {
            return bad("v_max");
        }
        if !(0.0..=1.0).contains(&self.drag) || (mask && self.drag >= 1.0) {
            return bad("drag");
        }
        let accel = |x: f64| x.is_finite() && x >= 0.0;
        if !accel(self.accel.low) || !accel(self.accel.high) {
            return bad("accel");
        }
        Ok(())
    }
}

/// Clamps one coordinate to `[0, map]`; where it was clamped, the velocity component pointing
/// into the wall becomes 0.
fn wall(x: f64, v: f64, map: f64) -> (f64, f64) {
    if x < 0.0 {
        (0.0, v.max(0.0))
    } else if x > map {
        (map, v.min(0.0))
    } else {
        (x, v)
    }
}

/// Why a safety layer was not applied.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SafetyError {
    /// A slice has the wrong length (a scratch slice: is too short).
    Length {
        /// Which argument.
        what: &'static str,
        /// Values needed.
        expected: usize,
        /// Values given.
        found: usize,
    },
    /// More UAVs than [`MAX_AGENTS`].
    TooManyUavs {
        /// How many were given.
        n: usize,
    },
    /// A proposed action is not in `0..17`.
    Action {
        /// The UAV.
        uav: usize,
        /// Its action.
        action: usize,
    },
    /// A position or velocity is not finite.
    State {
        /// The UAV.
        uav: usize,
    },
    /// A [`Dynamics`] field is out of range (not positive and finite; a drag outside [0, 1],
    /// or not below 1 for a mask, whose proof needs a UAV able to brake to a stop).
    Dynamics {
        /// The field.
        what: &'static str,
    },
}

impl fmt::Display for SafetyError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            SafetyError::Length {
                what,
                expected,
                found,
            } => write!(f, "`{what}` holds {found} values, needs {expected}"),
            SafetyError::TooManyUavs { n } => {
                write!(f, "{n} UAVs, the safety layers take at most {MAX_AGENTS}")
            }
            SafetyError::Action { uav, action } => {
                write!(f, "action {action} of UAV {uav} is not in 0..{N_ACTIONS}")
            }
            SafetyError::State { uav } => {
                write!(f, "UAV {uav}: position or velocity not finite")
            }
            SafetyError::Dynamics { what } => write!(f, "dynamics field `{what}` out of range"),
        }
    }
}

impl core::error::Error for SafetyError {}

/// `u32` values of [`Scratch::ints`] that every function of this module needs for `n` UAVs.
pub const fn int_scratch_len(n: usize) -> usize {
    9 * n
}

/// `f64` values of [`Scratch::reals`] that every function of this module needs for `n` UAVs
/// (only the masks use them).
pub const fn real_scratch_len(n: usize) -> usize {
    6 * n
}

/// The caller's working memory for one call: at least [`int_scratch_len`]`(n)` and
/// [`real_scratch_len`]`(n)` values (one pair of buffers serves every layer); their contents
/// on entry do not matter.
#[derive(Debug)]
pub struct Scratch<'s> {
    /// Indices and flags.
    pub ints: &'s mut [u32],
    /// Reals.
    pub reals: &'s mut [f64],
}

/// Where [`shield`], [`repair`] and [`integrate`] write the step's result, one entry per UAV.
#[derive(Debug)]
pub struct Outcome<'o> {
    /// Positions after the step.
    pub pos: &'o mut [[f64; 2]],
    /// Velocities after the step.
    pub vel: &'o mut [[f64; 2]],
    /// The actions as executed: the proposed ones, except those [`repair`] replaced (a UAV the
    /// shield undid keeps the action it was given last).
    pub actions: &'o mut [usize],
    /// Whether the layer changed the UAV's move (undone or replaced): the library's
    /// `Scenario::undone`.
    pub changed: &'o mut [bool],
}

fn check_len(what: &'static str, found: usize, expected: usize) -> Result<(), SafetyError> {
    if found == expected {
        Ok(())
    } else {
        Err(SafetyError::Length {
            what,
            expected,
            found,
        })
    }
}

fn check_scratch(what: &'static str, found: usize, expected: usize) -> Result<(), SafetyError> {
    if found >= expected {
        Ok(())
    } else {
        Err(SafetyError::Length {
            what,
            expected,
            found,
        })
    }
}

/// Checks a swarm's state and the scratch; returns `n`.
fn check_state(
    d: &Dynamics,
    pos: &[[f64; 2]],
    vel: &[[f64; 2]],
    scratch: &Scratch<'_>,
    mask: bool,
) -> Result<usize, SafetyError> {
    let n = pos.len();
    if n > MAX_AGENTS {
        return Err(SafetyError::TooManyUavs { n });
    }
    check_len("vel", vel.len(), n)?;
    d.check(mask)?;
    check_scratch("scratch.ints", scratch.ints.len(), int_scratch_len(n))?;
    check_scratch("scratch.reals", scratch.reals.len(), real_scratch_len(n))?;
    let finite = |p: &[f64; 2]| p[0].is_finite() && p[1].is_finite();
    match (0..n).find(|&i| !finite(&pos[i]) || !finite(&vel[i])) {
        Some(uav) => Err(SafetyError::State { uav }),
        None => Ok(n),
    }
}

/// Checks the proposed actions and the outcome's lengths.
fn check_step(n: usize, actions: &[usize], out: &Outcome<'_>) -> Result<(), SafetyError> {
    check_len("actions", actions.len(), n)?;
    check_len("out.pos", out.pos.len(), n)?;
    check_len("out.vel", out.vel.len(), n)?;
    check_len("out.actions", out.actions.len(), n)?;
    check_len("out.changed", out.changed.len(), n)?;
    match actions.iter().position(|&a| a >= N_ACTIONS) {
        Some(uav) => Err(SafetyError::Action {
            uav,
            action: actions[uav],
        }),
        None => Ok(()),
    }
}

/// Moves every UAV by its action, no layer: the outcome the others start from.
fn move_all(
    d: &Dynamics,
    pos: &[[f64; 2]],
    vel: &[[f64; 2]],
    actions: &[usize],
    out: &mut Outcome<'_>,
) {
    for i in 0..pos.len() {
        (out.pos[i], out.vel[i]) = d.step(actions[i], pos[i], vel[i]);
    }
    out.actions.copy_from_slice(actions);
    out.changed.fill(false);
}

/// The step without a safety layer: every UAV at `pos`, `vel` moves by its action
/// ([`Dynamics::advance`]); nothing is changed.
///
/// # Errors
/// [`SafetyError`] for a wrong length, an action outside `0..17`, a non-finite state or
/// invalid dynamics.
pub fn integrate(
    d: &Dynamics,
    pos: &[[f64; 2]],
    vel: &[[f64; 2]],
    actions: &[usize],
    out: &mut Outcome<'_>,
) -> Result<(), SafetyError> {
    let n = pos.len();
    check_len("vel", vel.len(), n)?;
    d.check(false)?;
    check_step(n, actions, out)?;
    move_all(d, pos, vel, actions, out);
    Ok(())
}

/// Marks a component not yet assigned.
const UNSET: u32 = u32::MAX;

/// The communication graph's connected components, numbered in order of their lowest member
/// id, as the library's `CommGraph` numbers them, over caller scratch (`3 n` values).
struct Graph<'s> {
    range2: f64,
    comp: &'s mut [u32],
    queue: &'s mut [u32],
    sizes: &'s mut [u32],
    parts: usize,
    largest: u32,
}

impl<'s> Graph<'s> {
    /// A graph of `n` UAVs on the first `3 n` values of `ints`; returns the rest.
    fn new(range: f64, n: usize, ints: &'s mut [u32]) -> (Graph<'s>, &'s mut [u32]) {
        let (comp, rest) = ints.split_at_mut(n);
        let (queue, rest) = rest.split_at_mut(n);
        let (sizes, rest) = rest.split_at_mut(n);
        let g = Graph {
            range2: range * range,
            comp,
            queue,
            sizes,
            parts: 0,
            largest: 0,
        };
        (g, rest)
    }

    fn linked(&self, a: [f64; 2], b: [f64; 2]) -> bool {
        dist2(a, b) <= self.range2
    }

    /// The components of the UAVs at `at(0), at(1), ...` (breadth first from each lowest
    /// unassigned id), and the largest (ties: the lowest component number).
    fn build(&mut self, at: impl Fn(usize) -> [f64; 2]) {
        let n = self.comp.len();
        self.comp.fill(UNSET);
        self.parts = 0;
        let mut filled = 0;
        for root in 0..n {
            if self.comp[root] != UNSET {
                continue;
            }
            let c = self.parts as u32;
            let first = filled;
            self.comp[root] = c;
            self.queue[filled] = root as u32;
            filled += 1;
            let mut next = first;
            while next < filled {
                let p = at(self.queue[next] as usize);
                next += 1;
                for j in 0..n {
                    if self.comp[j] == UNSET && dist2(p, at(j)) <= self.range2 {
                        self.comp[j] = c;
                        self.queue[filled] = j as u32;
                        filled += 1;
                    }
                }
            }
            self.sizes[self.parts] = (filled - first) as u32;
            self.parts += 1;
        }
        let mut best = 0;
        for c in 0..self.parts {
            if self.sizes[c] > self.sizes[best] {
                best = c;
            }
        }
        self.largest = best as u32;
    }

    fn connected(&self) -> bool {
        self.parts == 1
    }

    fn in_largest(&self, i: usize) -> bool {
        self.comp[i] == self.largest
    }
}

/// The shield's undo loop (the library's `connectivity::shield`): while the graph is split,
/// undo the lowest id not yet undone outside the current largest component (else the lowest
/// not yet undone), rebuilding the graph after each undo. Returns the undos.
fn undo_until_connected(
    g: &mut Graph<'_>,
    prev: &[[f64; 2]],
    pos: &mut [[f64; 2]],
    vel: &mut [[f64; 2]],
    undone: &mut [bool],
) -> usize {
    let n = pos.len();
    let mut count = 0;
    while !g.connected() {
        let pick = (0..n)
            .find(|&i| !undone[i] && !g.in_largest(i))
            .or_else(|| (0..n).find(|&i| !undone[i]));
        let Some(i) = pick else { break };
        pos[i] = prev[i];
        vel[i] = [0.0; 2];
        undone[i] = true;
        count += 1;
        g.build(|j| pos[j]);
    }
    count
}

/// The step under the shield (`env.connectivity = shield`, docs/scenario.md §1.5), as the
/// library's step does it: every UAV at `pos`, `vel` moves by its proposed action; then, while
/// the swarm is split, moves are undone (position back, velocity 0) one at a time: among the
/// UAVs not yet undone, the lowest id outside the largest component of the graph *as it is
/// now* (ties between components of equal size: the one of the lowest id), else the lowest id
/// left. Writes the result into `out` (`changed`: the undone moves) and returns how many moves
/// were undone. The result is connected whenever the swarm was before the step.
///
/// # Errors
/// [`SafetyError`] for a wrong length, an action outside `0..17`, a non-finite state, invalid
/// dynamics or too short a scratch; nothing is written then.
pub fn shield(
    d: &Dynamics,
    pos: &[[f64; 2]],
    vel: &[[f64; 2]],
    actions: &[usize],
    out: &mut Outcome<'_>,
    scratch: &mut Scratch<'_>,
) -> Result<usize, SafetyError> {
    let n = check_state(d, pos, vel, scratch, false)?;
    check_step(n, actions, out)?;
    move_all(d, pos, vel, actions, out);
    let (mut g, _) = Graph::new(d.comm_range, n, scratch.ints);
    g.build(|j| out.pos[j]);
    Ok(undo_until_connected(
        &mut g,
        pos,
        out.pos,
        out.vel,
        out.changed,
    ))
}

/// The other 16 actions of `action`, nearest acceleration first (Euclidean; ties to the lowest
/// index), as the library's repair filter tries them.
fn alternatives(d: &Dynamics, action: usize) -> [usize; N_ACTIONS - 1] {
    let want = d.accel_of(action);
    let mut out = [0; N_ACTIONS - 1];
    for (slot, a) in out.iter_mut().zip((0..N_ACTIONS).filter(|&a| a != action)) {
        *slot = a;
    }
    // A total order (ties broken by index), so the unstable sort is the library's stable one.
    out.sort_unstable_by(|&a, &b| {
        dist2(d.accel_of(a), want)
            .total_cmp(&dist2(d.accel_of(b), want))
            .then(a.cmp(&b))
    });
    out
}

/// The pivotal movers of the step from `prev` to `pos` whose graph is `after` (the library's
/// `pivotal::charge_pivotal`, docs/scenario.md §1.7): `blame[i] = 1` for each UAV whose move
/// alone cut a link the swarm needed, or, when there is none, for each moved end of a link of
/// the previous graph that now crosses components.
fn charge_pivotal(
    prev: &[[f64; 2]],
    pos: &[[f64; 2]],
    after: &Graph<'_>,
    trial: &mut Graph<'_>,
    blame: &mut [u32],
) {
    blame.fill(0);
    if after.connected() {
        return;
    }
    let n = pos.len();
    let mut charged = 0;
    for i in 0..n {
        // Undoing i's move can merge components only if its old position reaches a UAV of
        // another component (the library's shortcut; the full test below decides).
        let reaches_other =
            (0..n).any(|j| after.comp[j] != after.comp[i] && after.linked(prev[i], pos[j]));
        if prev[i] == pos[i] || !reaches_other {
            continue;
        }
        trial.build(|j| if j == i { prev[i] } else { pos[j] });
        if trial.parts < after.parts {
            blame[i] = 1;
            charged += 1;
        }
    }
    if charged > 0 {
        return;
    }
    for i in 0..n {
        let cut = (0..n)
            .any(|j| j != i && after.linked(prev[i], prev[j]) && after.comp[j] != after.comp[i]);
        if cut && prev[i] != pos[i] {
            blame[i] = 1;
        }
    }
}

/// The step under the minimal-intervention filter (`env.connectivity = repair`,
/// docs/scenario.md §1.5), as the library's step does it. Every UAV moves by its proposed
/// action; if the swarm is then split, the filter tries the UAVs in a fixed order: the pivotal
/// movers of the proposed move by id, then the other UAVs that moved, those outside the largest
/// component first, each by id, then the UAVs that did not move. For each it tries its other
/// 16 actions from the nearest acceleration out, moving it again from its state before the
/// step (velocity kept), and keeps the first that leaves fewer components; a UAV with none
/// keeps its move. If the swarm is still split after every UAV, the shield's undo ([`shield`],
/// over every UAV) finishes the step. Writes the result into `out` (`actions`: as executed;
/// `changed`: replaced or undone) and returns how many moves were changed.
///
/// # Errors
/// As [`shield`].
pub fn repair(
    d: &Dynamics,
    pos: &[[f64; 2]],
    vel: &[[f64; 2]],
    actions: &[usize],
    out: &mut Outcome<'_>,
    scratch: &mut Scratch<'_>,
) -> Result<usize, SafetyError> {
    let n = check_state(d, pos, vel, scratch, false)?;
    check_step(n, actions, out)?;
    move_all(d, pos, vel, actions, out);
    let (mut g, rest) = Graph::new(d.comm_range, n, scratch.ints);
    let (mut trial, rest) = Graph::new(d.comm_range, n, rest);
    let (blame, rest) = rest.split_at_mut(n);
    let (order, rest) = rest.split_at_mut(n);
    let replaced = &mut rest[..n];
    g.build(|j| out.pos[j]);
    if g.connected() {
        return Ok(0);
    }
    charge_pivotal(pos, out.pos, &g, &mut trial, blame);
    let mut len = 0;
    {
        let moved = |i: usize| pos[i] != out.pos[i];
        let groups: [&dyn Fn(usize) -> bool; 4] = [
            &|i| blame[i] > 0,
            &|i| blame[i] == 0 && moved(i) && !g.in_largest(i),
            &|i| blame[i] == 0 && moved(i) && g.in_largest(i),
            &|i| !moved(i),
        ];
        for take in groups {
            for i in (0..n).filter(|&i| take(i)) {
                order[len] = i as u32;
                len += 1;
            }
        }
    }
    replaced.fill(0);
    let mut parts = g.parts;
    for &i in &order[..len] {
        if parts == 1 {
            break;
        }
        let i = i as usize;
        let (p0, v0) = (out.pos[i], out.vel[i]);
        let mut fixed = false;
        for a in alternatives(d, out.actions[i]) {
            let (p, v) = d.step(a, pos[i], vel[i]);
            out.pos[i] = p;
            g.build(|j| out.pos[j]);
            if g.parts < parts {
                (out.vel[i], out.actions[i], replaced[i]) = (v, a, 1);
                parts = g.parts;
                fixed = true;
                break;
            }
        }
        if !fixed {
            out.pos[i] = p0;
            out.vel[i] = v0;
            g.build(|j| out.pos[j]);
        }
    }
    if parts > 1 {
        // The last resort, over every UAV (a replaced one too): reconnects a swarm that was
        // connected before the step.
        undo_until_connected(&mut g, pos, out.pos, out.vel, out.changed);
    }
    for (c, &r) in out.changed.iter_mut().zip(replaced.iter()) {
        *c |= r != 0;
    }
    Ok(out.changed.iter().filter(|&&c| c).count())
}

/// The signature of the move filters, [`shield`] and [`repair`], for a caller that picks one
/// from [`Safety::connectivity`].
pub type Filter = fn(
    &Dynamics,
    &[[f64; 2]],
    &[[f64; 2]],
    &[usize],
    &mut Outcome<'_>,
    &mut Scratch<'_>,
) -> Result<usize, SafetyError>;

/// Rounding margin of the masks: links count up to `comm_range (1 - MARGIN)`, so that the few
/// ulps by which a recomputed stopping point can differ never push a link past the range.
const MARGIN: f64 = 1e-9;

/// Distance travelled from velocity `v` when braking forever: `dt d / (1 - d)` times `v`.
fn braking_factor(d: &Dynamics) -> f64 {
    d.dt * d.drag / (1.0 - d.drag)
}

/// Mask v1: the stopping point and ball radius of a UAV at `p` moving at `v`.
fn stopping(d: &Dynamics, p: [f64; 2], v: [f64; 2]) -> ([f64; 2], f64) {
    let k = braking_factor(d);
    let map = d.map_size;
    let s = [
        (p[0] + k * v[0]).clamp(0.0, map),
        (p[1] + k * v[1]).clamp(0.0, map),
    ];
    (s, k * sqrt(v[0] * v[0] + v[1] * v[1]))
}

/// Mask v1: the centre and radius of the smallest ball containing `ball(a, ra)` and
/// `ball(b, rb)`.
fn containing_ball(a: [f64; 2], ra: f64, b: [f64; 2], rb: f64) -> ([f64; 2], f64) {
    let d = sqrt(dist2(a, b));
    if ra >= d + rb {
        return (a, ra);
    }
    if rb >= d + ra {
        return (b, rb);
    }
    let t = (d + rb - ra) / (2.0 * d);
    (
        [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])],
        (d + ra + rb) / 2.0,
    )
}

/// At most this many kinks in (0, 1) per braking path: each axis meets at most two walls.
const KINKS: usize = 4;

/// Mask v2: a braking path `tau -> clamp(a + tau b)`, `tau` in [0, 1], clamped to the map.
#[derive(Debug, Clone, Copy)]
struct Path {
    a: [f64; 2],
    b: [f64; 2],
}

impl Path {
    fn braking(d: &Dynamics, p: [f64; 2], v: [f64; 2]) -> Path {
        let k = braking_factor(d);
        Path {
            a: p,
            b: [k * v[0], k * v[1]],
        }
    }

    fn at(&self, tau: f64, map: f64) -> [f64; 2] {
        [
            (self.a[0] + tau * self.b[0]).clamp(0.0, map),
            (self.a[1] + tau * self.b[1]).clamp(0.0, map),
        ]
    }

    fn kinks(&self, map: f64, out: &mut [f64; KINKS]) -> usize {
        let mut k = 0;
        for axis in 0..2 {
            let (a, b) = (self.a[axis], self.b[axis]);
            if b != 0.0 {
                for wall in [0.0, map] {
                    let t = (wall - a) / b;
                    if t > 0.0 && t < 1.0 && k < KINKS {
                        out[k] = t;
                        k += 1;
                    }
                }
            }
        }
        k
    }

    /// The largest distance to `other` at the same `tau` (at 0, 1 and the kinks of both).
    fn farthest_in_step(&self, other: &Path, map: f64) -> f64 {
        let (mut ka, mut kb) = ([0.0; KINKS], [0.0; KINKS]);
        let (na, nb) = (self.kinks(map, &mut ka), other.kinks(map, &mut kb));
        [0.0, 1.0]
            .iter()
            .chain(&ka[..na])
            .chain(&kb[..nb])
            .map(|&t| sqrt(dist2(self.at(t, map), other.at(t, map))))
            .fold(0.0, f64::max)
    }

    /// The largest distance to the centre path `c` at the same `tau`.
    fn farthest_from(&self, c: &Centre, map: f64) -> f64 {
        let mut ka = [0.0; KINKS];
        let na = self.kinks(map, &mut ka);
        [0.0, 1.0]
            .iter()
            .chain(&ka[..na])
            .chain(&c.kinks[..c.n_kinks])
            .map(|&t| sqrt(dist2(self.at(t, map), c.at(t, map))))
            .fold(0.0, f64::max)
    }
}

/// Mask v2: the centre path of a tree edge `(i, j)`, the midpoint of the two UAVs' braking
/// paths from the state one more braking step leads to.
#[derive(Debug, Clone, Copy)]
struct Centre {
    u: Path,
    w: Path,
    kinks: [f64; 2 * KINKS],
    n_kinks: usize,
}

impl Centre {
    fn of(d: &Dynamics, pos: &[[f64; 2]], vel: &[[f64; 2]], i: usize, j: usize) -> Centre {
        let next = |k: usize| {
            let (p, v, r) = (pos[k], vel[k], d.drag);
            Path::braking(
                d,
                [p[0] + v[0] * d.dt * r, p[1] + v[1] * d.dt * r],
                [r * v[0], r * v[1]],
            )
        };
        let (u, w) = (next(i), next(j));
        let mut kinks = [0.0; 2 * KINKS];
        let (mut ku, mut kw) = ([0.0; KINKS], [0.0; KINKS]);
        let (nu, nw) = (u.kinks(d.map_size, &mut ku), w.kinks(d.map_size, &mut kw));
        kinks[..nu].copy_from_slice(&ku[..nu]);
        kinks[nu..nu + nw].copy_from_slice(&kw[..nw]);
        Centre {
            u,
            w,
            kinks,
            n_kinks: nu + nw,
        }
    }

    fn at(&self, tau: f64, map: f64) -> [f64; 2] {
        let (a, b) = (self.u.at(tau, map), self.w.at(tau, map));
        [(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0]
    }
}

/// Prim's minimum spanning forest over the pairs whose `weight` is at most `limit`, from UAV 0
/// in id order, as the library's `safety::spanning_forest`: each next UAV is the first of those
/// closest to the tree, or a new root when none is within `limit`. Writes each UAV's parent
/// (`UNSET` for a root); `joined(u, p)` is called as `u` joins under `p`.
fn spanning_forest(
    limit: f64,
    best: &mut [f64],
    parent: &mut [u32],
    in_tree: &mut [u32],
    weight: impl Fn(usize, usize) -> f64,
    mut joined: impl FnMut(usize, usize),
) {
    let n = best.len();
    best.fill(f64::INFINITY);
    parent.fill(UNSET);
    in_tree.fill(0);
    for _ in 0..n {
        let Some(u) = (0..n)
            .filter(|&i| in_tree[i] == 0)
            .min_by(|&a, &b| best[a].total_cmp(&best[b]))
        else {
            break;
        };
        in_tree[u] = 1;
        if parent[u] != UNSET {
            joined(u, parent[u] as usize);
        }
        for j in 0..n {
            if in_tree[j] == 0 {
                let w = weight(u, j);
                if w <= limit && w < best[j] {
                    best[j] = w;
                    parent[j] = u as u32;
                }
            }
        }
    }
}

/// The tree edges of UAV `i`, each named by its child end (whose stored edge it is): `i`'s own
/// edge to its parent, then those of its children.
fn edges_of(parent: &[u32], i: usize) -> impl Iterator<Item = usize> + '_ {
    let own = (parent[i] != UNSET).then_some(i);
    own.into_iter()
        .chain((0..parent.len()).filter(move |&j| parent[j] as usize == i))
}

/// Writes, for every UAV `i` at `pos[i]`, `vel[i]`, `out[i * 17 + a] = 1` if the mask allows
/// action `a` and 0 if not, exactly as the library's `env::write_action_mask` (mask v1 or v2,
/// docs/scenario.md §1.5; with [`ActionMask::Off`], every action). Action 0 (braking) is always
/// allowed. A swarm whose UAVs take allowed actions only stays connected at every step, from a
/// connected start at rest (the proofs are in the library's docs).
///
/// Each UAV's row depends on the whole swarm (the spanning tree of the pairs that stay linked
/// under braking): a swarm-level computation. A UAV can check its own row alone only if it
/// knows its tree edges and its tree neighbours' positions and velocities (docs/onboard.md).
///
/// # Errors
/// [`SafetyError`] for a wrong length, a non-finite state, invalid dynamics (a drag of 1 or
/// more under a mask) or too short a scratch; nothing is written then.
pub fn write_mask(
    d: &Dynamics,
    mask: ActionMask,
    pos: &[[f64; 2]],
    vel: &[[f64; 2]],
    out: &mut [u8],
    scratch: &mut Scratch<'_>,
) -> Result<(), SafetyError> {
    let n = check_state(d, pos, vel, scratch, mask != ActionMask::Off)?;
    check_len("out", out.len(), n * N_ACTIONS)?;
    let (parent, rest) = scratch.ints.split_at_mut(n);
    let in_tree = &mut rest[..n];
    let (best, reals) = scratch.reals.split_at_mut(n);
    match mask {
        ActionMask::Off => out.fill(1),
        ActionMask::V1 => mask_v1(d, pos, vel, out, parent, in_tree, best, reals),
        ActionMask::V2 => mask_v2(d, pos, vel, out, parent, in_tree, best),
    }
    Ok(())
}

/// Mask v1 (the library's `write_mask_v1`); `reals` holds `5 n` values.
#[allow(clippy::too_many_arguments)]
fn mask_v1(
    d: &Dynamics,
    pos: &[[f64; 2]],
    vel: &[[f64; 2]],
    out: &mut [u8],
    parent: &mut [u32],
    in_tree: &mut [u32],
    best: &mut [f64],
    reals: &mut [f64],
) {
    let n = pos.len();
    let half = d.comm_range * (1.0 - MARGIN) / 2.0;
    let (stops, rest) = reals.split_at_mut(3 * n);
    let centres = &mut rest[..2 * n];
    for (i, s) in stops.chunks_exact_mut(3).enumerate() {
        let ([x, y], r) = stopping(d, pos[i], vel[i]);
        s.copy_from_slice(&[x, y, r]);
    }
    let ball = |i: usize, j: usize| {
        let (a, b) = (&stops[3 * i..3 * i + 3], &stops[3 * j..3 * j + 3]);
        containing_ball([a[0], a[1]], a[2], [b[0], b[1]], b[2])
    };
    spanning_forest(
        half,
        best,
        parent,
        in_tree,
        |u, j| ball(u, j).1,
        |u, p| {
            let (c, _) = ball(u, p);
            centres[2 * u..2 * u + 2].copy_from_slice(&c);
        },
    );
    for (i, row) in out.chunks_exact_mut(N_ACTIONS).enumerate() {
        row[0] = 1;
        for (a, allowed) in row.iter_mut().enumerate().skip(1) {
            let (p, v) = d.step(a, pos[i], vel[i]);
            let (s, r) = stopping(d, p, v);
            let inside = edges_of(parent, i).all(|e| {
                let c = [centres[2 * e], centres[2 * e + 1]];
                sqrt(dist2(s, c)) + r <= half
            });
            *allowed = u8::from(inside);
        }
    }
}

/// Mask v2 (the library's `write_mask_v2`).
fn mask_v2(
    d: &Dynamics,
    pos: &[[f64; 2]],
    vel: &[[f64; 2]],
    out: &mut [u8],
    parent: &mut [u32],
    in_tree: &mut [u32],
    best: &mut [f64],
) {
    let (map, r_max) = (d.map_size, d.comm_range * (1.0 - MARGIN));
    let half = r_max / 2.0;
    let path = |i: usize| Path::braking(d, pos[i], vel[i]);
    spanning_forest(
        r_max,
        best,
        parent,
        in_tree,
        |u, j| path(u).farthest_in_step(&path(j), map),
        |_, _| {},
    );
    for (i, row) in out.chunks_exact_mut(N_ACTIONS).enumerate() {
        row[0] = 1;
        for (a, allowed) in row.iter_mut().enumerate().skip(1) {
            let (p, v) = d.step(a, pos[i], vel[i]);
            let path = Path::braking(d, p, v);
            let inside = edges_of(parent, i).all(|e| {
                let c = Centre::of(d, pos, vel, e, parent[e] as usize);
                path.farthest_from(&c, map) <= half
            });
            *allowed = u8::from(inside);
        }
    }
}

/// `action` if the mask row `allowed` (17 entries, nonzero = allowed) allows it, else the
/// allowed action whose acceleration is nearest to `action`'s (Euclidean; ties to the lowest
/// index), as the library's `env::nearest_allowed` (the rule of `policy::Masked`); 0 if the
/// row allows nothing (braking is always allowed in a mask [`write_mask`] wrote).
///
/// # Errors
/// [`SafetyError::Length`] unless `allowed` holds 17 entries, [`SafetyError::Action`] for an
/// action outside `0..17` (reported as UAV 0).
pub fn nearest_allowed(accel: &Accel, action: usize, allowed: &[u8]) -> Result<usize, SafetyError> {
    check_len("allowed", allowed.len(), N_ACTIONS)?;
    let Some(want) = accel.of(action) else {
        return Err(SafetyError::Action { uav: 0, action });
    };
    if allowed[action] != 0 {
        return Ok(action);
    }
    let mut best = (f64::INFINITY, 0);
    for c in (0..N_ACTIONS).filter(|&c| allowed[c] != 0) {
        let a = accel.of(c).unwrap_or([0.0; 2]);
        let (dx, dy) = (a[0] - want[0], a[1] - want[1]);
        let d = dx * dx + dy * dy;
        if d < best.0 {
            best = (d, c);
        }
    }
    Ok(best.1)
}

/// Holds every UAV's proposed action to its row of `mask` ([`nearest_allowed`]), in place;
/// returns how many actions it changed.
///
/// # Errors
/// [`SafetyError::Length`] unless `mask` holds 17 entries per action, [`SafetyError::Action`]
/// for an action outside `0..17`; no action is changed then.
pub fn hold_to_mask(
    accel: &Accel,
    mask: &[u8],
    actions: &mut [usize],
) -> Result<usize, SafetyError> {
    check_len("mask", mask.len(), actions.len().saturating_mul(N_ACTIONS))?;
    if let Some(uav) = actions.iter().position(|&a| a >= N_ACTIONS) {
        return Err(SafetyError::Action {
            uav,
            action: actions[uav],
        });
    }
    let mut changed = 0;
    for (a, row) in actions.iter_mut().zip(mask.chunks_exact(N_ACTIONS)) {
        let held = nearest_allowed(accel, *a, row)?;
        changed += usize::from(held != *a);
        *a = held;
    }
    Ok(changed)
}

/// The greedy action under a mask row, as the library's trained policy takes it
/// (`nn::greedy` with the mask): the first largest logit among the allowed actions (nonzero
/// entries of `allowed`); `None` if the lengths differ or nothing is allowed.
pub fn masked_argmax(logits: &[f32], allowed: &[u8]) -> Option<usize> {
    if logits.len() != allowed.len() {
        return None;
    }
    let mut best: Option<usize> = None;
    for c in (0..logits.len()).filter(|&c| allowed[c] != 0) {
        if best.is_none_or(|b| logits[c] > logits[b]) {
            best = Some(c);
        }
    }
    best
}
