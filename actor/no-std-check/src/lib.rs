//! The no_std build check of `.ci/run`: a static library with `core` alone (no `std`, no
//! `alloc`, no allocator) that calls every on-board entry point. If `sbppo-actor` needed
//! anything beyond `core`, this would not build.

#![no_std]

use core::panic::PanicInfo;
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
