//! Seeded, deterministic fuzzing of the decoders that read untrusted bytes: thousands of
//! mutants of a valid checkpoint (bit flips, truncations, insertions, edited length fields,
//! payload edits behind a recomputed checksum) never panic, and the memory they make the
//! decoder hold stays bounded. Run in release mode.

mod common;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sbppo::checkpoint::{self, MAX_BYTES};
use sbppo::nn::Arch;
use sbppo::ppo::{Checkpoint, Trainer};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

/// Tracks the bytes live on the heap and their peak.
struct Peak;

static LIVE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

fn grew(n: usize) {
    let live = LIVE.fetch_add(n, Ordering::Relaxed) + n;
    PEAK.fetch_max(live, Ordering::Relaxed);
}

// SAFETY: forwards every call to the system allocator unchanged; only counts sizes.
unsafe impl GlobalAlloc for Peak {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        grew(layout.size());
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        grew(layout.size());
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if new_size >= layout.size() {
            grew(new_size - layout.size());
        } else {
            LIVE.fetch_sub(layout.size() - new_size, Ordering::Relaxed);
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Peak = Peak;

/// One measurement at a time: the counters are global, and the test harness runs tests on
/// several threads.
static MEASURING: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// The peak of live heap bytes above what was live when `f` started.
fn peak_during<R>(f: impl FnOnce() -> R) -> (R, usize) {
    let _one = MEASURING.lock().unwrap_or_else(|p| p.into_inner());
    let base = LIVE.load(Ordering::Relaxed);
    PEAK.store(base, Ordering::Relaxed);
    let r = f();
    (r, PEAK.load(Ordering::Relaxed).saturating_sub(base))
}

/// Offsets of the frame: tag 0..8, version 8..12, payload length 12..20, payload, checksum.
const HEADER: usize = 20;

/// A mutant of `good`, one of several kinds chosen by `rng`, and whether the frame itself is
/// broken (so that it must be refused: every kind but a payload edit behind a valid checksum,
/// which may well be another valid checkpoint).
fn mutate(good: &[u8], rng: &mut ChaCha8Rng) -> (Vec<u8>, bool) {
    let mut b = good.to_vec();
    let body = HEADER..good.len() - 8;
    let kind = rng.random_range(0..7u32);
    match kind {
        // Flip 1-8 random bits anywhere.
        0 => {
            for _ in 0..rng.random_range(1..=8) {
                let k = rng.random_range(0..b.len());
                b[k] ^= 1 << rng.random_range(0..8);
            }
        }
        // Truncate anywhere.
        1 => b.truncate(rng.random_range(0..b.len())),
        // Insert random bytes.
        2 => {
            let at = rng.random_range(0..=b.len());
            let extra: Vec<u8> = (0..rng.random_range(1..64)).map(|_| rng.random()).collect();
            b.splice(at..at, extra);
        }
        // An edited payload length: huge, zero, off by a little.
        3 => {
            let len = match rng.random_range(0..4u32) {
                0 => u64::MAX,
                1 => 0,
                2 => (body.len() as u64).wrapping_add(rng.random_range(1..100)),
                _ => rng.random(),
            };
            b[12..20].copy_from_slice(&len.to_le_bytes());
        }
        // Payload edits behind a valid checksum: the decoder itself must hold.
        kind => {
            for _ in 0..rng.random_range(1..=4) {
                let k = rng.random_range(body.clone());
                b[k] = match kind {
                    4 => rng.random(),
                    5 => 0xff,
                    _ => b[k].wrapping_add(1),
                };
            }
            let sum = checkpoint::fnv1a(&b[body.clone()]);
            let end = b.len();
            b[end - 8..].copy_from_slice(&sum.to_le_bytes());
        }
    }
    let broken = kind < 4 && b != good;
    (b, broken)
}

#[test]
fn mutated_checkpoints_never_panic_and_stay_bounded() {
    let mut cfg = common::tiny_train(1, Arch::GcnShared, 1);
    cfg.env.scenarios = 1;
    let mut trainer = Trainer::new(cfg).unwrap();
    trainer.iterate().unwrap();
    let good = checkpoint::encode(&trainer.checkpoint()).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(0xF022);
    let (mut refused, mut accepted, mut worst) = (0, 0, 0usize);
    for k in 0..2_000 {
        let (bytes, broken) = mutate(&good, &mut rng);
        let (outcome, peak) = peak_during(|| {
            std::panic::catch_unwind(|| {
                // Everything a resume does before training: decode, check, build.
                checkpoint::decode::<Checkpoint>(&bytes).and_then(Trainer::from_checkpoint)
            })
        });
        let outcome = outcome.unwrap_or_else(|_| panic!("mutant {k} panicked"));
        match outcome {
            Ok(_) => {
                assert!(!broken, "mutant {k}: a broken frame was accepted");
                accepted += 1
            }
            Err(e) => {
                let msg = e.to_string();
                assert!(!msg.contains('\n'), "mutant {k}: multi-line error {msg}");
                refused += 1;
            }
        }
        worst = worst.max(peak);
    }
    // The decode limit and the config's implied-size bounds bound what a mutant can make us
    // hold: the checkpoint's bytes, and step buffers of at most 1 GiB.
    assert!(
        worst <= 2 * MAX_BYTES + (1 << 30),
        "a mutant held {worst} bytes"
    );
    println!("checkpoint mutants: {refused} refused, {accepted} accepted, peak {worst} bytes");
}

/// A mutant of trace text: byte flips, truncation, inserted bytes, a deleted, duplicated or
/// swapped line, or a header value replaced (from a list of hostile values); half of them
/// with the digest line recomputed so that parsing and replay go deeper.
fn mutate_trace(good: &str, rng: &mut ChaCha8Rng) -> Vec<u8> {
    const VALUES: [&str; 10] = [
        "",
        "-1",
        "1e308",
        "NaN",
        "18446744073709551616",
        "4096",
        "0",
        "clustered",
        "1000000",
        "\u{0}",
    ];
    let mut lines: Vec<String> = good.lines().map(str::to_string).collect();
    lines.pop(); // the digest line; recomputed or left out below
    let mut bytes = match rng.random_range(0..6u32) {
        0 | 1 => {
            let mut b = lines.join("\n").into_bytes();
            for _ in 0..rng.random_range(1..=6) {
                let k = rng.random_range(0..b.len());
                b[k] ^= 1 << rng.random_range(0..8);
            }
            b
        }
        2 => {
            let k = rng.random_range(0..lines.len());
            match rng.random_range(0..3u32) {
                0 => {
                    lines.remove(k);
                }
                1 => {
                    let l = lines[k].clone();
                    lines.insert(k, l);
                }
                _ => {
                    let j = rng.random_range(0..lines.len());
                    lines.swap(k, j);
                }
            }
            lines.join("\n").into_bytes()
        }
        3 => {
            let header: Vec<usize> = (0..lines.len())
                .filter(|&k| lines[k].starts_with("# env.") || lines[k].starts_with("# meta."))
                .collect();
            let k = header[rng.random_range(0..header.len())];
            let key = lines[k].split('=').next().unwrap().to_string();
            lines[k] = format!("{key}={}", VALUES[rng.random_range(0..VALUES.len())]);
            lines.join("\n").into_bytes()
        }
        4 => {
            let mut b = lines.join("\n").into_bytes();
            b.truncate(rng.random_range(0..b.len()));
            b
        }
        _ => {
            let mut b = lines.join("\n").into_bytes();
            let at = rng.random_range(0..=b.len());
            let extra: Vec<u8> = (0..rng.random_range(1..40)).map(|_| rng.random()).collect();
            b.splice(at..at, extra);
            b
        }
    };
    bytes.push(b'\n');
    if rng.random::<bool>() {
        let d = checkpoint::fnv1a(&bytes);
        bytes.extend_from_slice(format!("{}{d:016x}\n", sbppo::trace::DIGEST).as_bytes());
    }
    bytes
}

#[test]
fn mutated_traces_never_panic_and_stay_bounded() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/golden_trace.csv");
    let good = std::fs::read_to_string(path).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(0x7ACE);
    let (mut refused, mut replayed, mut worst) = (0, 0, 0usize);
    for k in 0..2_000 {
        let bytes = mutate_trace(&good, &mut rng);
        let (outcome, peak) = peak_during(|| {
            std::panic::catch_unwind(|| {
                sbppo::trace::Trace::from_csv(&bytes).and_then(|t| t.replay())
            })
        });
        match outcome.unwrap_or_else(|_| panic!("trace mutant {k} panicked")) {
            Ok(_) => replayed += 1,
            Err(e) => {
                let msg = e.to_string();
                assert!(
                    !msg.contains('\n'),
                    "trace mutant {k}: multi-line error {msg}"
                );
                refused += 1;
            }
        }
        worst = worst.max(peak);
    }
    // The fixture is ~150 KB; what a mutant makes us hold stays a small multiple of it.
    assert!(worst <= 64 << 20, "a trace mutant held {worst} bytes");
    println!("trace mutants: {refused} refused, {replayed} replayed, peak {worst} bytes");
}
