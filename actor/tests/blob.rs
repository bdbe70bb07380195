//! The blob format: what `encode` writes reads back; every fault has its own error; and a
//! seeded fuzz of a few thousand mutants (truncations, bit flips, huge shapes, rewritten
//! fields) is always refused with an error value, or, where the mutant is still a valid blob
//! (a changed weight under a fixed-up checksum), acts without fault.

mod common;

use common::{Rng, SAFETY, blob, paper_obs, tiny_obs};
use sbppo_actor::blob::{FIXED_HEADER_V1, LAYER_ENTRY, TRAILER, VERSION, field, fnv1a};
use sbppo_actor::safety::{self, ActionMask, Outcome, Scratch};
use sbppo_actor::{Actor, Arch, BlobError};

/// A version-1 blob, as exports before the safety fields wrote it: `blob(GcnShared,
/// tiny_obs(), 8, 3)` of that format.
const V1: &[u8] = include_bytes!("fixtures/actor-v1.bin");

/// Recomputes the trailing checksum, so that a mutant reaches the field checks.
fn fix_checksum(b: &mut [u8]) {
    let body = b.len() - TRAILER;
    let sum = fnv1a(&b[..body]);
    b[body..].copy_from_slice(&sum.to_le_bytes());
}

fn put_u32(b: &mut [u8], at: usize, v: u32) {
    b[at..at + 4].copy_from_slice(&v.to_le_bytes());
}

fn put_f64(b: &mut [u8], at: usize, v: f64) {
    b[at..at + 8].copy_from_slice(&v.to_le_bytes());
}

/// A swarm step and a one-UAV step on zero inputs of the sizes the blob claims.
fn acts(actor: &Actor<'_>) {
    let h = actor.header();
    let (n, d, k) = (h.n_agents(), h.obs_dim(), h.n_actions());
    let mut adj = vec![0f32; n * n];
    for i in 0..n {
        adj[i * n + i] = 1.0;
    }
    let mut scratch = vec![0f32; actor.swarm_scratch_len()];
    let (mut logits, mut actions) = (vec![0f32; n * k], vec![0usize; n]);
    actor
        .swarm_step(
            &vec![0.0; n * d],
            &adj,
            &mut scratch,
            &mut logits,
            &mut actions,
        )
        .unwrap();
    assert!(actions.iter().all(|&a| a < k));
    let mut hv = vec![0f32; h.hidden()];
    actor.encode(&vec![0.0; d], &mut hv, &mut scratch).unwrap();
    actor
        .act(0, &hv, &[], &mut scratch, &mut logits[..k])
        .unwrap();
    // The safety layers with the header's dynamics, on a chain across the map: an error value
    // (e.g. a drag the masks refuse) or a result, never a panic.
    let d = h.dynamics();
    let pos: Vec<[f64; 2]> = (0..n)
        .map(|i| {
            [
                d.map_size * (i + 1) as f64 / (n + 1) as f64,
                d.map_size / 2.0,
            ]
        })
        .collect();
    let vel = vec![[0.5, -0.25]; n];
    let (mut ints, mut reals) = (
        vec![0u32; safety::int_scratch_len(n)],
        vec![0f64; safety::real_scratch_len(n)],
    );
    let mut sc = Scratch {
        ints: &mut ints,
        reals: &mut reals,
    };
    let mut mask = vec![0u8; n * 17];
    for m in ActionMask::ALL {
        if safety::write_mask(&d, m, &pos, &vel, &mut mask, &mut sc).is_ok() {
            assert!(mask.chunks_exact(17).all(|r| r[0] == 1));
        }
    }
    let actions: Vec<usize> = (0..n).map(|i| (5 * i) % 17).collect();
    let (mut p2, mut v2, mut a2, mut c2) = (
        vec![[0.0; 2]; n],
        vec![[0.0; 2]; n],
        vec![0; n],
        vec![false; n],
    );
    let mut out = Outcome {
        pos: &mut p2,
        vel: &mut v2,
        actions: &mut a2,
        changed: &mut c2,
    };
    let _ = safety::shield(&d, &pos, &vel, &actions, &mut out, &mut sc);
    let _ = safety::repair(&d, &pos, &vel, &actions, &mut out, &mut sc);
}

#[test]
fn encode_then_read_gives_the_spec_back() {
    let b = blob(Arch::GcnShared, paper_obs(), 128, 1);
    let a = Actor::new(&b).unwrap();
    let h = a.header();
    assert_eq!(
        (h.arch, h.n_agents(), h.obs_dim(), h.hidden(), h.n_actions()),
        (Arch::GcnShared, 10, 95, 128, 17)
    );
    assert_eq!(h.obs, paper_obs());
    assert_eq!((h.alpha, h.accel.low, h.accel.high), (0.5, 0.5, 1.0));
    assert_eq!(h.layers().len(), 4);
    assert_eq!(
        h.data_len,
        95 * 128 + 128 + 2 * (128 * 128 + 128) + 128 * 17 + 17
    );
    assert_eq!(h.header_len, 224);
    assert_eq!(
        (h.version, h.safety, h.dt, h.drag),
        (VERSION, Some(SAFETY), 1.0, 0.8)
    );
    assert_eq!(h.header_len % 16, 0);
    assert_eq!(b.len(), h.blob_len());
    assert_eq!(
        u64::from_le_bytes(b[b.len() - 8..].try_into().unwrap()),
        h.checksum
    );
    // Any alignment: the same blob one byte into a buffer reads the same.
    let mut shifted = vec![0u8; b.len() + 1];
    shifted[1..].copy_from_slice(&b);
    assert_eq!(Actor::new(&shifted[1..]).unwrap().header(), h);
    for arch in Arch::ALL {
        assert_eq!(Arch::from_name(arch.name()), Some(arch));
        assert_eq!(Arch::from_code(arch.code()), Some(arch));
        acts(&Actor::new(&blob(arch, tiny_obs(), 8, 2)).unwrap());
    }
}

#[test]
fn every_fault_has_its_own_error() {
    let good = blob(Arch::GcnShared, tiny_obs(), 8, 3);
    let err = |b: &[u8]| Actor::new(b).unwrap_err();
    let edited = |f: &dyn Fn(&mut Vec<u8>)| {
        let mut b = good.clone();
        f(&mut b);
        fix_checksum(&mut b);
        err(&b)
    };
    assert_eq!(
        err(b""),
        BlobError::Truncated {
            len: 0,
            need: FIXED_HEADER_V1 as u64
        }
    );
    assert_eq!(
        err(b"SBPP"),
        BlobError::Truncated {
            len: 4,
            need: FIXED_HEADER_V1 as u64
        }
    );
    assert_eq!(err(b"hello, not a blob at all"), BlobError::NotABlob);
    assert_eq!(
        err(&good[..good.len() - 1]),
        BlobError::Truncated {
            len: good.len() - 1,
            need: good.len() as u64
        }
    );
    let mut long = good.clone();
    long.extend_from_slice(&[0; 3]);
    assert_eq!(err(&long), BlobError::TrailingBytes { extra: 3 });
    let mut flip = good.clone();
    flip[good.len() / 2] ^= 4;
    assert_eq!(err(&flip), BlobError::Checksum);
    assert_eq!(
        edited(&|b| put_u32(b, field::VERSION, 3)),
        BlobError::Version { found: 3 }
    );
    assert_eq!(
        edited(&|b| put_u32(b, field::VERSION, 0)),
        BlobError::Version { found: 0 }
    );
    let field_err = |name| BlobError::Field { name };
    assert_eq!(edited(&|b| put_u32(b, field::ARCH, 6)), field_err("arch"));
    assert_eq!(edited(&|b| put_u32(b, field::GRAPH, 0)), field_err("graph"));
    assert_eq!(
        edited(&|b| put_u32(b, field::N_LAYERS, 9)),
        field_err("n_layers")
    );
    assert_eq!(
        edited(&|b| put_u32(b, field::HEADER_LEN, 200)),
        field_err("header_len")
    );
    assert_eq!(
        edited(&|b| put_u32(b, field::N_AGENTS, 0)),
        field_err("n_agents")
    );
    assert_eq!(
        edited(&|b| put_u32(b, field::UAV_SLOTS, 3)),
        field_err("uav_slots")
    );
    assert_eq!(
        edited(&|b| put_u32(b, field::RESERVED, 1)),
        field_err("reserved")
    );
    assert_eq!(
        edited(&|b| put_u32(b, field::OBS_DIM, 21)),
        field_err("obs_dim")
    );
    assert_eq!(
        edited(&|b| put_u32(b, field::N_ACTIONS, 16)),
        field_err("n_actions")
    );
    assert_eq!(
        edited(&|b| put_u32(b, field::ENCODER_LAYERS, 4)),
        field_err("encoder_layers")
    );
    assert_eq!(
        edited(&|b| put_f64(b, field::ALPHA, 1.5)),
        field_err("alpha")
    );
    assert_eq!(
        edited(&|b| put_f64(b, field::COMM_RANGE, f64::NAN)),
        field_err("comm_range")
    );
    assert_eq!(
        edited(&|b| put_f64(b, field::ACCEL_HIGH, -1.0)),
        field_err("accel_high")
    );
    assert_eq!(
        edited(&|b| put_u32(b, field::CONNECTIVITY, 4)),
        field_err("connectivity")
    );
    assert_eq!(
        edited(&|b| put_u32(b, field::ACTION_MASK, 3)),
        field_err("action_mask")
    );
    assert_eq!(edited(&|b| put_f64(b, field::DT, 0.0)), field_err("dt"));
    assert_eq!(
        edited(&|b| put_f64(b, field::DT, f64::INFINITY)),
        field_err("dt")
    );
    assert_eq!(
        edited(&|b| put_f64(b, field::DRAG, f64::NAN)),
        field_err("drag")
    );
    assert_eq!(
        edited(&|b| put_f64(b, field::DRAG, -0.5)),
        field_err("drag")
    );
    // A mask needs a UAV able to brake to a stop (drag below 1); without one, drag 1 is fine.
    assert_eq!(edited(&|b| put_f64(b, field::DRAG, 1.0)), field_err("drag"));
    let mut unmasked = good.clone();
    put_u32(&mut unmasked, field::ACTION_MASK, 0);
    put_f64(&mut unmasked, field::DRAG, 1.0);
    fix_checksum(&mut unmasked);
    assert_eq!(Actor::new(&unmasked).unwrap().header().drag, 1.0);
    let layer = |l: usize, k: usize| field::LAYERS + l * LAYER_ENTRY + 4 * k;
    let bad = |index, what| BlobError::Layer { index, what };
    assert_eq!(
        edited(&|b| put_u32(b, layer(2, 2), 7)),
        bad(2, "unknown activation")
    );
    assert_eq!(
        edited(&|b| put_u32(b, layer(1, 0), 9)),
        bad(1, "inputs differ from the previous layer's outputs")
    );
    assert_eq!(
        edited(&|b| put_u32(b, layer(3, 3), 0)),
        bad(3, "tensors not where the previous ones end")
    );
    assert_eq!(
        edited(&|b| put_u32(b, layer(0, 1), 0)),
        bad(0, "outputs out of range")
    );
    let data = u32::from_le_bytes(
        good[field::HEADER_LEN..field::HEADER_LEN + 4]
            .try_into()
            .unwrap(),
    ) as usize;
    assert_eq!(
        edited(&|b| b[data + 4 * 5..data + 4 * 6].copy_from_slice(&f32::INFINITY.to_le_bytes())),
        BlobError::NonFinite { index: 5 }
    );
    for e in [
        BlobError::Checksum,
        BlobError::NotABlob,
        bad(1, "outputs out of range"),
    ] {
        assert!(!e.to_string().is_empty() && !e.to_string().contains('\n'));
    }
}

/// The size fields of the header and of every layer entry of a blob with `n_layers` layers
/// whose table starts at `layers_at`.
fn size_fields(layers_at: usize, n_layers: usize) -> Vec<usize> {
    let mut v = vec![
        field::HEADER_LEN,
        field::DATA_LEN,
        field::N_AGENTS,
        field::OBS_DIM,
        field::N_ACTIONS,
        field::N_LAYERS,
        field::ENCODER_LAYERS,
        field::POSITION_BITS,
        field::SENSED_TERMINALS,
        field::UAV_SLOTS,
    ];
    for l in 0..n_layers {
        v.extend(
            (0..5)
                .filter(|&k| k != 2)
                .map(|k| layers_at + l * LAYER_ENTRY + 4 * k),
        );
    }
    v
}

#[test]
fn fuzzed_blobs_are_refused_or_act_safely() {
    let bases = [
        blob(Arch::GcnShared, tiny_obs(), 8, 4),
        blob(Arch::MlpIndividual, tiny_obs(), 8, 5),
        blob(Arch::GcnGlobal, paper_obs(), 128, 6),
        V1.to_vec(),
    ];
    let huge = [
        u32::MAX,
        u32::MAX - 3,
        1 << 31,
        1 << 30,
        1 << 24,
        1 << 16,
        65_537,
        16_385,
        4_097,
    ];
    let mut rng = Rng::new(7);
    let (mut refused, mut accepted) = (0usize, 0usize);
    for m in 0..4_000 {
        // The paper-size base for one mutant in eight: its 190 kB make the rest slow. The
        // version-1 base for one in eight too.
        let at = match m % 8 {
            7 => 2,
            3 => 3,
            k => k % 2,
        };
        let base = &bases[at];
        let layers_at = if at == 3 {
            field::LAYERS_V1
        } else {
            field::LAYERS
        };
        let mut b = base.clone();
        let kind = m % 6;
        let must_fail = match kind {
            0 => {
                b.truncate(rng.below(base.len()));
                true
            }
            1 => {
                b.extend((0..1 + rng.below(64)).map(|_| rng.next_u64() as u8));
                true
            }
            2 => {
                // Flips anywhere, checksum left alone: FNV-1a changes with any one byte.
                let at = rng.below(b.len());
                b[at] ^= 1 << rng.below(8);
                true
            }
            3 => {
                // A huge or random size in a size field, checksum fixed up.
                let fields = size_fields(layers_at, 4);
                let at = fields[rng.below(fields.len())];
                let v = if rng.next_u64() & 1 == 0 {
                    huge[rng.below(huge.len())]
                } else {
                    rng.next_u64() as u32
                };
                let old = u32::from_le_bytes(b[at..at + 4].try_into().unwrap());
                put_u32(&mut b, at, if v == old { v ^ 1 } else { v });
                fix_checksum(&mut b);
                true
            }
            4 => {
                // Random bytes anywhere in the header, checksum fixed up: may stay valid
                // (e.g. another alpha or radius).
                let head = u32::from_le_bytes(
                    b[field::HEADER_LEN..field::HEADER_LEN + 4]
                        .try_into()
                        .unwrap(),
                ) as usize;
                for _ in 0..1 + rng.below(4) {
                    let at = 8 + rng.below(head.min(b.len() - TRAILER) - 8);
                    b[at] = rng.next_u64() as u8;
                }
                fix_checksum(&mut b);
                false
            }
            _ => {
                // A flipped value in the data, checksum fixed up: valid unless non-finite.
                let head = u32::from_le_bytes(
                    b[field::HEADER_LEN..field::HEADER_LEN + 4]
                        .try_into()
                        .unwrap(),
                ) as usize;
                let at = head + rng.below(b.len() - TRAILER - head);
                b[at] ^= 1 << rng.below(8);
                fix_checksum(&mut b);
                false
            }
        };
        match Actor::new(&b) {
            Err(e) => {
                assert!(!e.to_string().is_empty());
                refused += 1;
            }
            Ok(actor) => {
                assert!(!must_fail, "mutant {m} (kind {kind}) was accepted");
                acts(&actor);
                accepted += 1;
            }
        }
    }
    eprintln!("fuzz: {refused} mutants refused, {accepted} still valid and acted");
    assert!(refused >= 4 * 4_000 / 6 && accepted > 0);
}

#[test]
fn a_version_1_blob_reads_with_an_unknown_safety_layer_and_acts_as_before() {
    let old = Actor::new(V1).unwrap();
    let h = old.header();
    assert_eq!((h.version, h.safety, h.header_len), (1, None, 208));
    assert_eq!((h.dt, h.drag), (1.0, 0.8));
    // The same spec and weights in the current format: everything else reads the same, and the
    // logits are the same bits.
    let new_blob = blob(Arch::GcnShared, tiny_obs(), 8, 3);
    let new = Actor::new(&new_blob).unwrap();
    let n = new.header();
    assert_eq!((n.version, n.safety), (VERSION, Some(SAFETY)));
    assert_eq!(
        (h.arch, h.alpha, h.obs, h.accel, h.data_len, h.layers()),
        (n.arch, n.alpha, n.obs, n.accel, n.data_len, n.layers())
    );
    assert_eq!(
        V1[h.header_len..V1.len() - TRAILER],
        new_blob[n.header_len..new_blob.len() - TRAILER]
    );
    let mut rng = Rng::new(11);
    let (pos, vel, ts) = common::swarm(&mut rng, &h.obs, 20);
    let (obs, adj) = common::inputs(&old, &pos, &vel, &ts);
    let k = 17 * h.n_agents();
    let (mut la, mut lb) = (vec![0f32; k], vec![0f32; k]);
    let mut acts = vec![0usize; h.n_agents()];
    let mut scratch = vec![0f32; old.swarm_scratch_len()];
    old.swarm_step(&obs, &adj, &mut scratch, &mut la, &mut acts)
        .unwrap();
    new.swarm_step(&obs, &adj, &mut scratch, &mut lb, &mut acts)
        .unwrap();
    assert!(la.iter().zip(&lb).all(|(a, b)| a.to_bits() == b.to_bits()));
    // Its own format is still validated: a version-1 field check, and the version-2 sizes
    // refused in a version-1 blob.
    let mut bad = V1.to_vec();
    put_u32(&mut bad, field::N_AGENTS, 0);
    fix_checksum(&mut bad);
    assert_eq!(
        Actor::new(&bad).unwrap_err(),
        BlobError::Field { name: "n_agents" }
    );
    let mut as_v2 = V1.to_vec();
    put_u32(&mut as_v2, field::VERSION, VERSION);
    fix_checksum(&mut as_v2);
    assert_eq!(
        Actor::new(&as_v2).unwrap_err(),
        BlobError::Field { name: "header_len" }
    );
}
