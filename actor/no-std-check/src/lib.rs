//! The no_std build check of `.ci/run`: a static library with `core` alone (no `std`, no
//! `alloc`, no allocator) that calls every on-board entry point. If `sbppo-actor` needed
//! anything beyond `core`, this would not build.

#![no_std]

use core::panic::PanicInfo;
use sbppo_actor::safety::{self, ActionMask, Outcome, Scratch};
use sbppo_actor::{Actor, Neighbour, Own};

#[panic_handler]
fn panic(_: &PanicInfo<'_>) -> ! {
    loop {}
}

/// One UAV's step from a blob, as flight code would call it; the action, or -1 on any error.
///
/// # Safety
/// Each pointer must be valid for its length.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn sbppo_check_act(
    blob: *const u8,
    blob_len: usize,
    scratch: *mut f32,
    scratch_len: usize,
    out: *mut f32,
    out_len: usize,
) -> i32 {
    // SAFETY: the caller's contract.
    let (blob, scratch, out) = unsafe {
        (
            core::slice::from_raw_parts(blob, blob_len),
            core::slice::from_raw_parts_mut(scratch, scratch_len),
            core::slice::from_raw_parts_mut(out, out_len),
        )
    };
    let Ok(actor) = Actor::new(blob) else {
        return -1;
    };
    let h = *actor.header();
    let (d, hid, k) = (h.obs_dim(), h.hidden(), h.n_actions());
    if out.len() < d + 2 * hid + k {
        return -1;
    }
    let (obs, rest) = out.split_at_mut(d);
    let (hv, rest) = rest.split_at_mut(hid);
    let (other, logits) = rest.split_at_mut(hid);
    let own = Own {
        id: 0,
        pos: [1.0, 2.0],
        vel: [0.0, 0.0],
    };
    if h.obs.write(&own, &[[3.0, 4.0]], &[], obs).is_err()
        || actor.encode(obs, hv, scratch).is_err()
        || actor.encode(obs, other, scratch).is_err()
    {
        return -1;
    }
    let msgs = [Neighbour {
        id: 1,
        degree: 2,
        h: other,
    }];
    match actor.act(0, hv, &msgs, scratch, &mut logits[..k]) {
        Ok(a) => a as i32,
        Err(_) => -1,
    }
}

/// The safety layers on a swarm of up to 8 UAVs with the blob's dynamics, in fixed buffers:
/// the number of moves the shield and the repair filter changed plus the actions the masks
/// removed, or -1 on any error.
///
/// # Safety
/// Each pointer must be valid for its length; `pos` and `vel` hold `2 n` values.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn sbppo_check_safety(
    blob: *const u8,
    blob_len: usize,
    pos: *const f64,
    vel: *const f64,
    n: usize,
) -> i32 {
    const MAX: usize = 8;
    if n > MAX {
        return -1;
    }
    // SAFETY: the caller's contract.
    let (blob, flat_pos, flat_vel) = unsafe {
        (
            core::slice::from_raw_parts(blob, blob_len),
            core::slice::from_raw_parts(pos, 2 * n),
            core::slice::from_raw_parts(vel, 2 * n),
        )
    };
    let Ok(actor) = Actor::new(blob) else {
        return -1;
    };
    let d = actor.header().dynamics();
    let (mut p, mut v) = ([[0.0; 2]; MAX], [[0.0; 2]; MAX]);
    for i in 0..n {
        p[i] = [flat_pos[2 * i], flat_pos[2 * i + 1]];
        v[i] = [flat_vel[2 * i], flat_vel[2 * i + 1]];
    }
    let (p, v) = (&p[..n], &v[..n]);
    let mut ints = [0u32; safety::int_scratch_len(MAX)];
    let mut reals = [0f64; safety::real_scratch_len(MAX)];
    let mut scratch = Scratch {
        ints: &mut ints,
        reals: &mut reals,
    };
    let mut mask = [0u8; 17 * MAX];
    let mut actions = [16usize; MAX];
    let mut removed = 0;
    for m in [ActionMask::V1, ActionMask::V2] {
        if safety::write_mask(&d, m, p, v, &mut mask[..17 * n], &mut scratch).is_err() {
            return -1;
        }
        match safety::hold_to_mask(&d.accel, &mask[..17 * n], &mut actions[..n]) {
            Ok(k) => removed += k,
            Err(_) => return -1,
        }
    }
    let (mut np, mut nv, mut na, mut nc) =
        ([[0.0; 2]; MAX], [[0.0; 2]; MAX], [0; MAX], [false; MAX]);
    let mut out = Outcome {
        pos: &mut np[..n],
        vel: &mut nv[..n],
        actions: &mut na[..n],
        changed: &mut nc[..n],
    };
    let proposed = [9usize; MAX];
    let shielded = safety::shield(&d, p, v, &proposed[..n], &mut out, &mut scratch);
    let repaired = safety::repair(&d, p, v, &proposed[..n], &mut out, &mut scratch);
    match (shielded, repaired) {
        (Ok(a), Ok(b)) => (a + b + removed) as i32,
        _ => -1,
    }
}
