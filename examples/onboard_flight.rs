//! Flies one episode of the scenario with the on-board actor alone: every UAV runs its own
//! copy of the exported policy (`sbppo-actor`), from its own sensor data and what it hears from
//! its neighbours, and the library's simulator serves only as the world (physics, the ground
//! sensor, the radio's range).
//!
//! ```text
//! cargo run --release -- train --iterations 100 --out runs/demo
//! cargo run --release -- export --checkpoint runs/demo --out runs/demo/onboard
//! cargo run --release --example onboard_flight -- runs/demo/onboard/actor.bin [SEED]
//! ```
//!
//! Each step has the two radio exchanges of the graph architectures: beacons `(id, position)`,
//! from which each UAV writes its observation and encoding; then `(id, degree, h)`, from which
//! it acts. It prints the episode's coverage and connectivity (and checks on the way that the
//! on-board observations are the simulator's, bit for bit). Scenario settings the blob does not
//! carry (120 uniform terminals, the reward) are the defaults.

use std::process::ExitCode;

use sbppo::env::{EnvConfig, POSITION_BITS, Scenario};
use sbppo::rng::{Stream, stream};
use sbppo_actor::{Actor, Neighbour, Own, Peer};

/// The private buffers of one UAV's flight computer, sized once.
struct Computer {
    obs: Vec<f32>,
    scratch: Vec<f32>,
    logits: Vec<f32>,
    terminals: Vec<[f64; 2]>,
}

fn fly(path: &str, seed: u64) -> Result<(), String> {
    let bytes = std::fs::read(path).map_err(|e| format!("{path}: {e}"))?;
    let actor = Actor::new(&bytes).map_err(|e| format!("{path}: {e}"))?;
    let hd = *actor.header();
    let layout = hd.obs;
    let cfg = EnvConfig {
        n_uavs: layout.n_agents,
        map_size: layout.map_size,
        v_max: layout.v_max,
        sensing_radius: layout.sensing_radius,
        comm_range: layout.comm_range,
        sensed_terminals: layout.sensed_terminals,
        uav_slots: Some(layout.uav_slots),
        accel_low: hd.accel.low,
        accel_high: hd.accel.high,
        ..EnvConfig::default()
    };
    if layout.position_bits != POSITION_BITS || cfg.obs_dim() != hd.obs_dim() {
        return Err(format!(
            "{path}: an observation layout the simulator cannot produce"
        ));
    }
    let mut world = Scenario::new(cfg.clone(), stream(seed, Stream::Scenario(0)))
        .and_then(|mut w| w.reset().map(|()| w))
        .map_err(|e| e.to_string())?;
    let (n, d) = (cfg.n_uavs, hd.obs_dim());
    let mut computers: Vec<Computer> = (0..n)
        .map(|_| Computer {
            obs: vec![0.0; d],
            scratch: vec![0.0; actor.scratch_len()],
            logits: vec![0.0; hd.n_actions()],
            terminals: Vec::new(),
        })
        .collect();
    // What each UAV heard in the first exchange (its links), and broadcast in the second.
    let mut heard: Vec<Vec<Peer>> = vec![Vec::with_capacity(n); n];
    let mut hs: Vec<Vec<f32>> = vec![vec![0.0; hd.hidden()]; n];
    let (mut actions, mut rewards) = (vec![0usize; n], vec![0f64; n]);
    let mut simulated = vec![0f32; n * d];
    let mut differing = 0usize;
    for _ in 0..cfg.episode_length {
        let (pos, vel) = (world.positions().to_vec(), world.velocities().to_vec());
        world.write_observations(&mut simulated);
        // Exchange 1, beacons: each UAV hears the UAVs in range, senses the terminals near it,
        // writes its observation and encodes it.
        for (i, c) in computers.iter_mut().enumerate() {
            heard[i].clear();
            heard[i].extend(
                (0..n)
                    .filter(|&j| j != i && layout.linked(pos[i], pos[j]))
                    .map(|j| Peer { id: j, pos: pos[j] }),
            );
            let mut sensed = Vec::new();
            world.terminals_near(pos[i], |k| sensed.push(k));
            sensed.sort_unstable();
            c.terminals.clear();
            c.terminals
                .extend(sensed.iter().map(|&k| world.terminals()[k]));
            let own = Own {
                id: i,
                pos: pos[i],
                vel: vel[i],
            };
            layout
                .write(&own, &c.terminals, &heard[i], &mut c.obs)
                .map_err(|e| e.to_string())?;
            differing += c
                .obs
                .iter()
                .zip(&simulated[i * d..(i + 1) * d])
                .filter(|(a, b)| a.to_bits() != b.to_bits())
                .count();
            actor
                .encode(&c.obs, &mut hs[i], &mut c.scratch)
                .map_err(|e| e.to_string())?;
        }
        // Exchange 2, (id, degree, h): each UAV acts on what its neighbours sent.
        for (i, c) in computers.iter_mut().enumerate() {
            let msgs: Vec<Neighbour> = heard[i]
                .iter()
                .map(|p| Neighbour {
                    id: p.id,
                    degree: 1 + heard[p.id].len(),
                    h: &hs[p.id],
                })
                .collect();
            actions[i] = actor
                .act(i, &hs[i], &msgs, &mut c.scratch, &mut c.logits)
                .map_err(|e| e.to_string())?;
        }
        world
            .step(&actions, &mut rewards)
            .map_err(|e| e.to_string())?;
    }
    let m = world.episode_metrics();
    println!("policy: {} ({path})", hd.arch);
    println!("steps: {}", cfg.episode_length);
    println!("coverage: {:.4}", m.coverage);
    println!("connectivity: {:.4}", m.connectivity);
    println!("reward: {:.4}", m.reward);
    println!("energy: {:.4}", m.energy);
    println!("observation values differing from the simulator's: {differing}");
    Ok(())
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let seed = match args.get(1).map(|s| s.parse::<u64>()) {
        None => Ok(0),
        Some(Ok(s)) => Ok(s),
        Some(Err(_)) => Err(()),
    };
    match (args.first(), seed) {
        (Some(path), Ok(seed)) if args.len() <= 2 => match fly(path, seed) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::FAILURE
            }
        },
        _ => {
            eprintln!("usage: onboard_flight ACTOR.bin [SEED]");
            ExitCode::from(2)
        }
    }
}
