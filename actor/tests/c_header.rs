//! `actor.h` works for C flight code: a C program that knows the blob only through the header
//! (sizes, offsets, checksum, and the helpers' fmaf chains, tanh and mixing weights) computes
//! the same logits, bit for bit, as the crate. It is compiled with the C compiler every Rust
//! toolchain on this platform links with (`cc`, or `$CC`).

mod common;

use std::path::PathBuf;
use std::process::Command;

use common::{Rng, blob, inputs, paper_obs, swarm};
use sbppo_actor::{Actor, Arch, write_c_header};

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("sbppo-actor-c-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn a_c_swarm_step_from_the_header_gives_the_same_bits() {
    let cc = std::env::var("CC").unwrap_or_else(|_| "cc".into());
    let source = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/c/swarm.c");
    let mut rng = Rng::new(31);
    for arch in [Arch::GcnShared, Arch::MlpIndividual] {
        let d = dir(arch.name());
        let b = blob(arch, paper_obs(), 128, 9);
        let actor = Actor::new(&b).unwrap();
        let mut header = String::new();
        write_c_header(&actor, &mut header).unwrap();
        std::fs::write(d.join("actor.h"), &header).unwrap();
        std::fs::write(d.join("actor.bin"), &b).unwrap();
        let exe = d.join("swarm");
        let built = Command::new(&cc)
            .args([
                "-std=c99",
                "-O2",
                "-ffp-contract=off",
                "-Wall",
                "-Werror",
                "-I",
            ])
            .arg(&d)
            .arg(&source)
            .arg("-o")
            .arg(&exe)
            .arg("-lm")
            .output()
            .expect("a C compiler (`cc`, or set CC)");
        assert!(
            built.status.success(),
            "{}",
            String::from_utf8_lossy(&built.stderr)
        );
        let h = actor.header();
        let (n, k) = (h.n_agents(), h.n_actions());
        for s in 0..5 {
            let (pos, vel, ts) = swarm(&mut rng, &h.obs, 120);
            let (obs, adj) = inputs(&actor, &pos, &vel, &ts);
            let bytes: Vec<u8> = obs
                .iter()
                .chain(&adj)
                .flat_map(|v| v.to_le_bytes())
                .collect();
            let input = d.join(format!("in{s}.bin"));
            std::fs::write(&input, bytes).unwrap();
            let run = Command::new(&exe)
                .arg(d.join("actor.bin"))
                .arg(&input)
                .output()
                .unwrap();
            assert!(run.status.success(), "{arch}: exit {:?}", run.status.code());
            let mut scratch = vec![0f32; actor.swarm_scratch_len()];
            let (mut logits, mut actions) = (vec![0f32; n * k], vec![0usize; n]);
            actor
                .swarm_step(&obs, &adj, &mut scratch, &mut logits, &mut actions)
                .unwrap();
            let want: String = logits
                .chunks_exact(k)
                .map(|l| {
                    l.iter()
                        .map(|v| format!("{:08x}", v.to_bits()))
                        .collect::<Vec<_>>()
                        .join(" ")
                        + "\n"
                })
                .collect();
            assert_eq!(
                String::from_utf8_lossy(&run.stdout),
                want,
                "{arch}, state {s}"
            );
        }
        let _ = std::fs::remove_dir_all(&d);
    }
}
