//! The crate allocates nothing, ever (it has no allocator to call: `no_std` without `alloc`);
//! this shows it at run time with a counting global allocator (counting on the test's thread
//! only) around validation, observation writing, encoding, acting, swarm steps, on both
//! kernels, the C header written into a fixed buffer, and the safety layers.

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use common::{Rng, blob, paper_obs, swarm};
use sbppo_actor::safety::{self, ActionMask, Outcome, Scratch};
use sbppo_actor::{Actor, Arch, Kernel, Neighbour, Own, Peer, write_c_header};

struct Counting;

thread_local! {
    static ON: Cell<bool> = const { Cell::new(false) };
    static COUNT: Cell<usize> = const { Cell::new(0) };
}

fn note() {
    let _ = ON.try_with(|on| {
        if on.get() {
            let _ = COUNT.try_with(|c| c.set(c.get() + 1));
        }
    });
}

// SAFETY: forwards every call to the system allocator unchanged.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn counted<R>(f: impl FnOnce() -> R) -> (R, usize) {
    COUNT.with(|c| c.set(0));
    ON.with(|o| o.set(true));
    let r = f();
    ON.with(|o| o.set(false));
    (r, COUNT.with(Cell::get))
}

/// A `fmt::Write` into a fixed byte buffer.
struct Fixed<'a> {
    buf: &'a mut [u8],
    len: usize,
}

impl std::fmt::Write for Fixed<'_> {
    fn write_str(&mut self, s: &str) -> std::fmt::Result {
        let end = self.len + s.len();
        self.buf
            .get_mut(self.len..end)
            .ok_or(std::fmt::Error)?
            .copy_from_slice(s.as_bytes());
        self.len = end;
        Ok(())
    }
}

#[test]
fn nothing_allocates() {
    let (v, allocs) = counted(|| vec![1u8; 10]);
    assert_eq!((v.len(), allocs), (10, 1), "the counter works");
    let mut rng = Rng::new(21);
    let layout = paper_obs();
    let (n, d, hid, k) = (10, layout.obs_dim(), 128, 17);
    let (pos, vel, ts) = swarm(&mut rng, &layout, 120);
    let peers: Vec<Vec<Peer>> = (0..n)
        .map(|i| {
            (0..n)
                .filter(|&j| j != i)
                .map(|j| Peer { id: j, pos: pos[j] })
                .collect()
        })
        .collect();
    let (mut obs, mut adj) = (vec![0f32; n * d], vec![0f32; n * n]);
    let mut scratch = vec![0f32; 4 * n * hid + 4 * hid + n];
    let (mut logits, mut actions) = (vec![0f32; n * k], vec![0usize; n]);
    let mut hs = vec![0f32; n * hid];
    let mut text = vec![0u8; 1 << 16];
    for arch in Arch::ALL {
        let b = blob(arch, layout, hid, 5);
        for kernel in [Kernel::Portable, Kernel::detect()] {
            let (written, allocs) = counted(|| {
                let mut actor = Actor::new(&b).unwrap();
                actor.set_kernel(kernel).unwrap();
                for (i, o) in obs.chunks_exact_mut(d).enumerate() {
                    let own = Own {
                        id: i,
                        pos: pos[i],
                        vel: vel[i],
                    };
                    layout.write(&own, &ts, &peers[i], o).unwrap();
                }
                layout.write_adjacency(&pos, &mut adj).unwrap();
                actor
                    .swarm_step(&obs, &adj, &mut scratch, &mut logits, &mut actions)
                    .unwrap();
                for (o, h) in obs.chunks_exact(d).zip(hs.chunks_exact_mut(hid)) {
                    actor.encode(o, h, &mut scratch).unwrap();
                }
                let msgs = [
                    Neighbour {
                        id: 1,
                        degree: 3,
                        h: &hs[hid..2 * hid],
                    },
                    Neighbour {
                        id: 4,
                        degree: 2,
                        h: &hs[4 * hid..5 * hid],
                    },
                ];
                actor
                    .act(0, &hs[..hid], &msgs, &mut scratch, &mut logits[..k])
                    .unwrap();
                let mut out = Fixed {
                    buf: &mut text,
                    len: 0,
                };
                write_c_header(&actor, &mut out).unwrap();
                out.len
            });
            assert!(written > 1000);
            assert_eq!(allocs, 0, "{arch} on {kernel:?}: {allocs} allocations");
        }
    }
    // The safety layers, on the swarm above and on the moves of its greedy actions.
    let d = Actor::new(&blob(Arch::GcnShared, layout, hid, 5))
        .unwrap()
        .header()
        .dynamics();
    let (mut ints, mut reals) = (
        vec![0u32; safety::int_scratch_len(n)],
        vec![0f64; safety::real_scratch_len(n)],
    );
    let (mut mask, mut next_pos, mut next_vel) = (vec![0u8; n * k], pos.clone(), vel.clone());
    let (mut executed, mut changed) = (vec![0usize; n], vec![false; n]);
    let ((), allocs) = counted(|| {
        let mut sc = Scratch {
            ints: &mut ints,
            reals: &mut reals,
        };
        for m in [ActionMask::V1, ActionMask::V2] {
            safety::write_mask(&d, m, &pos, &vel, &mut mask, &mut sc).unwrap();
            safety::hold_to_mask(&d.accel, &mask, &mut actions).unwrap();
        }
        let mut out = Outcome {
            pos: &mut next_pos,
            vel: &mut next_vel,
            actions: &mut executed,
            changed: &mut changed,
        };
        safety::shield(&d, &pos, &vel, &actions, &mut out, &mut sc).unwrap();
        safety::repair(&d, &pos, &vel, &actions, &mut out, &mut sc).unwrap();
        safety::integrate(&d, &pos, &vel, &actions, &mut out).unwrap();
    });
    assert_eq!(allocs, 0, "the safety layers: {allocs} allocations");
}
