//! The safety layers' contract on their own (their bits against the library's are checked by
//! the `sbppo` crate's `tests/onboard_safety.rs`): every bad input is an error value and writes
//! nothing; the shield and the repair filter reconnect a swarm that was connected; the masks
//! always allow braking and keep a swarm that takes allowed actions connected; the choice
//! under the mask.

mod common;

use common::Rng;
use sbppo_actor::safety::{
    self, ActionMask, Connectivity, Dynamics, Outcome, Safety, SafetyError, Scratch,
};
use sbppo_actor::{Accel, blob::MAX_AGENTS};

fn paper() -> Dynamics {
    Dynamics {
        map_size: 200.0,
        comm_range: 30.0,
        dt: 1.0,
        drag: 0.8,
        v_max: 2.0,
        accel: Accel {
            low: 0.5,
            high: 1.0,
        },
    }
}

/// Buffers for `n` UAVs.
struct Bufs {
    ints: Vec<u32>,
    reals: Vec<f64>,
    pos: Vec<[f64; 2]>,
    vel: Vec<[f64; 2]>,
    actions: Vec<usize>,
    changed: Vec<bool>,
}

impl Bufs {
    fn new(n: usize) -> Self {
        Bufs {
            ints: vec![0; safety::int_scratch_len(n)],
            reals: vec![0.0; safety::real_scratch_len(n)],
            pos: vec![[-1.0; 2]; n],
            vel: vec![[-1.0; 2]; n],
            actions: vec![99; n],
            changed: vec![true; n],
        }
    }

    fn parts(&mut self) -> (Outcome<'_>, Scratch<'_>) {
        (
            Outcome {
                pos: &mut self.pos,
                vel: &mut self.vel,
                actions: &mut self.actions,
                changed: &mut self.changed,
            },
            Scratch {
                ints: &mut self.ints,
                reals: &mut self.reals,
            },
        )
    }
}

/// A chain of `n` UAVs `gap` apart along y = 100, at rest.
fn chain(n: usize, gap: f64) -> (Vec<[f64; 2]>, Vec<[f64; 2]>) {
    let pos = (0..n).map(|i| [20.0 + gap * i as f64, 100.0]).collect();
    (pos, vec![[0.0; 2]; n])
}

/// Whether the UAVs at `pos` are connected within `range`.
fn connected(pos: &[[f64; 2]], range: f64) -> bool {
    let n = pos.len();
    let mut seen = vec![false; n];
    let mut stack = vec![0];
    seen[0] = true;
    while let Some(i) = stack.pop() {
        for j in 0..n {
            let (dx, dy) = (pos[j][0] - pos[i][0], pos[j][1] - pos[i][1]);
            if !seen[j] && dx * dx + dy * dy <= range * range {
                seen[j] = true;
                stack.push(j);
            }
        }
    }
    seen.iter().all(|&s| s)
}

#[test]
fn bad_inputs_are_errors_and_write_nothing() {
    let d = paper();
    let (pos, vel) = chain(4, 25.0);
    let actions = [1, 5, 9, 13];
    let mut b = Bufs::new(4);
    let len = |what, expected, found| SafetyError::Length {
        what,
        expected,
        found,
    };
    for filter in [safety::shield as safety::Filter, safety::repair] {
        let (mut out, mut sc) = b.parts();
        let mut run = |d: &Dynamics, p: &[[f64; 2]], v: &[[f64; 2]], a: &[usize]| {
            filter(d, p, v, a, &mut out, &mut sc).unwrap_err()
        };
        assert_eq!(run(&d, &pos, &vel[..3], &actions), len("vel", 4, 3));
        assert_eq!(run(&d, &pos, &vel, &actions[..3]), len("actions", 4, 3));
        assert_eq!(
            run(&d, &pos, &vel, &[1, 5, 17, 0]),
            SafetyError::Action { uav: 2, action: 17 }
        );
        let mut off = pos.clone();
        off[3][1] = f64::NAN;
        assert_eq!(run(&d, &off, &vel, &actions), SafetyError::State { uav: 3 });
        let mut fast = vel.clone();
        fast[1][0] = f64::INFINITY;
        assert_eq!(
            run(&d, &pos, &fast, &actions),
            SafetyError::State { uav: 1 }
        );
        for (what, bad) in [
            ("dt", Dynamics { dt: 0.0, ..d }),
            ("drag", Dynamics { drag: 1.5, ..d }),
            (
                "comm_range",
                Dynamics {
                    comm_range: f64::NAN,
                    ..d
                },
            ),
            (
                "map_size",
                Dynamics {
                    map_size: -1.0,
                    ..d
                },
            ),
            ("v_max", Dynamics { v_max: 0.0, ..d }),
            (
                "accel",
                Dynamics {
                    accel: Accel {
                        low: -0.5,
                        high: 1.0,
                    },
                    ..d
                },
            ),
        ] {
            assert_eq!(
                run(&bad, &pos, &vel, &actions),
                SafetyError::Dynamics { what }
            );
        }
        let big = vec![[0.0; 2]; MAX_AGENTS + 1];
        assert_eq!(
            run(&d, &big, &big, &[]),
            SafetyError::TooManyUavs { n: MAX_AGENTS + 1 }
        );
    }
    // Nothing was written by any of those calls.
    assert!(b.pos.iter().flatten().all(|&x| x == -1.0) && b.changed.iter().all(|&c| c));
    // Short scratch and outcome buffers.
    let mut short = Bufs::new(3);
    let (mut out, mut sc) = short.parts();
    let e = safety::shield(&d, &pos, &vel, &actions, &mut out, &mut sc).unwrap_err();
    assert_eq!(e, len("scratch.ints", 36, 27));
    let mut ints = vec![0u32; 36];
    let mut sc = Scratch {
        ints: &mut ints,
        reals: &mut [0.0; 24],
    };
    let e = safety::repair(&d, &pos, &vel, &actions, &mut out, &mut sc).unwrap_err();
    assert_eq!(e, len("out.pos", 4, 3));
    // The masks: lengths, and a drag of 1 (no braking to a stop) refused under a mask only.
    let mut b = Bufs::new(4);
    let (_, mut sc) = b.parts();
    let mut mask = vec![7u8; 4 * 17];
    let stuck = Dynamics { drag: 1.0, ..d };
    for m in [ActionMask::V1, ActionMask::V2] {
        assert_eq!(
            safety::write_mask(&stuck, m, &pos, &vel, &mut mask, &mut sc),
            Err(SafetyError::Dynamics { what: "drag" })
        );
        assert_eq!(
            safety::write_mask(&d, m, &pos, &vel, &mut mask[..67], &mut sc),
            Err(len("out", 68, 67))
        );
    }
    assert!(mask.iter().all(|&m| m == 7));
    safety::write_mask(&stuck, ActionMask::Off, &pos, &vel, &mut mask, &mut sc).unwrap();
    assert!(mask.iter().all(|&m| m == 1));
    let row = [1u8; 17];
    assert_eq!(
        safety::nearest_allowed(&d.accel, 17, &row),
        Err(SafetyError::Action { uav: 0, action: 17 })
    );
    assert_eq!(
        safety::nearest_allowed(&d.accel, 3, &row[..16]),
        Err(len("allowed", 17, 16))
    );
    let mut acts = [1, 40];
    assert_eq!(
        safety::hold_to_mask(&d.accel, &[1; 34], &mut acts),
        Err(SafetyError::Action { uav: 1, action: 40 })
    );
    assert_eq!(acts, [1, 40]);
    assert_eq!(safety::masked_argmax(&[1.0; 17], &[0; 17]), None);
    assert_eq!(safety::masked_argmax(&[1.0; 16], &[1; 17]), None);
    for e in [len("vel", 4, 3), SafetyError::TooManyUavs { n: 5000 }] {
        assert!(!e.to_string().is_empty() && !e.to_string().contains('\n'));
    }
}

#[test]
fn the_filters_reconnect_and_the_masks_keep_a_swarm_connected() {
    // Random proposals from random connected states (a chain jittered, random velocities).
    let d = paper();
    let n = 8;
    let mut rng = Rng::new(3);
    let (mut b, mut mask) = (Bufs::new(n), vec![0u8; n * 17]);
    let (mut undone, mut replaced) = (0, 0);
    for _ in 0..400 {
        // Links of 28.5 or so, which two moves apart break.
        let (mut pos, mut vel) = chain(n, 28.5);
        for (p, v) in pos.iter_mut().zip(&mut vel) {
            p[1] += 2.0 * rng.unit() - 1.0;
            *v = [4.0 * rng.unit() - 2.0, 4.0 * rng.unit() - 2.0];
        }
        let actions: Vec<usize> = (0..n).map(|_| rng.below(17)).collect();
        {
            let (mut out, mut sc) = b.parts();
            let k = safety::shield(&d, &pos, &vel, &actions, &mut out, &mut sc).unwrap();
            undone += k;
            assert!(connected(out.pos, d.comm_range));
            assert_eq!(&out.actions[..], &actions[..]);
            for i in (0..n).filter(|&i| out.changed[i]) {
                assert_eq!((out.pos[i], out.vel[i]), (pos[i], [0.0; 2]));
            }
            assert_eq!(k, out.changed.iter().filter(|&&c| c).count());
            let k = safety::repair(&d, &pos, &vel, &actions, &mut out, &mut sc).unwrap();
            assert!(connected(out.pos, d.comm_range));
            assert_eq!(k, out.changed.iter().filter(|&&c| c).count());
            for i in 0..n {
                if out.actions[i] != actions[i] {
                    // Replaced: the new action's move from the state before the step, unless
                    // the last resort undid it after.
                    replaced += 1;
                    assert!(out.changed[i]);
                    let moved = d.advance(out.actions[i], pos[i], vel[i]).unwrap();
                    assert!((out.pos[i], out.vel[i]) == moved || out.pos[i] == pos[i]);
                } else if !out.changed[i] {
                    assert_eq!(
                        Some((out.pos[i], out.vel[i])),
                        d.advance(actions[i], pos[i], vel[i])
                    );
                }
            }
        }
        // Under either mask braking is allowed, and the held actions are allowed ones.
        for m in [ActionMask::V1, ActionMask::V2] {
            let (_, mut sc) = b.parts();
            safety::write_mask(&d, m, &pos, &vel, &mut mask, &mut sc).unwrap();
            assert!(mask.chunks_exact(17).all(|r| r[0] == 1));
            let mut held = actions.clone();
            safety::hold_to_mask(&d.accel, &mask, &mut held).unwrap();
            for (a, row) in held.iter().zip(mask.chunks_exact(17)) {
                assert_eq!(row[*a], 1);
            }
        }
    }
    assert!(
        undone > 200 && replaced > 100,
        "{undone} undone, {replaced} replaced"
    );
}

#[test]
fn a_swarm_at_rest_taking_allowed_actions_stays_connected() {
    // From a connected start at rest, 300 steps of random actions held to each mask.
    let d = paper();
    let n = 6;
    let mut rng = Rng::new(9);
    for m in [ActionMask::V1, ActionMask::V2] {
        let (mut pos, mut vel) = chain(n, 28.0);
        let (mut b, mut mask) = (Bufs::new(n), vec![0u8; n * 17]);
        let mut removed = 0;
        for _ in 0..300 {
            let mut actions: Vec<usize> = (0..n).map(|_| rng.below(17)).collect();
            let (mut out, mut sc) = b.parts();
            safety::write_mask(&d, m, &pos, &vel, &mut mask, &mut sc).unwrap();
            removed += safety::hold_to_mask(&d.accel, &mask, &mut actions).unwrap();
            safety::integrate(&d, &pos, &vel, &actions, &mut out).unwrap();
            assert!(connected(out.pos, d.comm_range), "{m:?}");
            assert!(out.changed.iter().all(|&c| !c));
            pos.copy_from_slice(out.pos);
            vel.copy_from_slice(out.vel);
        }
        assert!(removed > 50, "{m:?}: only {removed} actions removed");
    }
}

#[test]
fn the_choice_under_the_mask_and_the_names() {
    let accel = paper().accel;
    let mut row = [0u8; 17];
    row[0] = 1;
    // Only braking allowed: every action becomes 0; high east (9) masked, low east (1)
    // allowed: the low thrust the same way.
    assert_eq!(safety::nearest_allowed(&accel, 9, &row), Ok(0));
    row[1] = 1;
    assert_eq!(safety::nearest_allowed(&accel, 9, &row), Ok(1));
    assert_eq!(safety::nearest_allowed(&accel, 1, &row), Ok(1));
    // The first largest allowed logit.
    let mut logits = [0f32; 17];
    logits[5] = 3.0;
    logits[7] = 2.0;
    logits[9] = 2.0;
    let mut allowed = [1u8; 17];
    assert_eq!(safety::masked_argmax(&logits, &allowed), Some(5));
    allowed[5] = 0;
    assert_eq!(safety::masked_argmax(&logits, &allowed), Some(7));
    for (c, m, name) in [
        (
            Connectivity::Penalty,
            ActionMask::Off,
            "none (penalty only)",
        ),
        (Connectivity::None, ActionMask::Off, "none"),
        (Connectivity::Shield, ActionMask::Off, "shield"),
        (Connectivity::Repair, ActionMask::V2, "mask v2 + repair"),
        (Connectivity::Penalty, ActionMask::V1, "mask v1"),
    ] {
        let s = Safety {
            connectivity: c,
            action_mask: m,
        };
        assert_eq!(s.to_string(), name);
    }
    for c in Connectivity::ALL {
        assert_eq!(Connectivity::from_code(c.code()), Some(c));
    }
    for m in ActionMask::ALL {
        assert_eq!(ActionMask::from_code(m.code()), Some(m));
    }
    assert_eq!(
        (Connectivity::from_code(4), ActionMask::from_code(3)),
        (None, None)
    );
}
