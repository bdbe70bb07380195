//! Flies episodes of the scenario with the on-board actor alone: every UAV runs its own copy of
//! the exported policy (`sbppo-actor`), from its own sensor data and what it hears from its
//! neighbours, under the safety layer the blob names (`sbppo_actor::safety`, run as a ground
//! station would, for the whole swarm); the library's simulator serves only as the world
//! (physics, the ground sensor, the radio's range).
//!
//! ```text
//! cargo run --release -- train --iterations 100 --out runs/demo
//! cargo run --release -- export --checkpoint runs/demo --out runs/demo/onboard
//! cargo run --release --example onboard_flight -- runs/demo/onboard/actor.bin [SEED] [--episodes N] [--no-safety]
//! ```
//!
//! Each step has the two radio exchanges of the graph architectures: beacons `(id, position)`,
//! from which each UAV writes its observation and encoding; then `(id, degree, h)`, from which
//! it acts: greedily, among the actions of the mask if the policy was trained under one (the
//! mask computed on board from the swarm's positions and velocities). Then, for a policy
//! trained under the shield or the repair filter, the on-board layer filters the moves; the
//! world runs the same layer in its step (an undone move is physics the world must carry out),
//! and the example checks that the two agree bit for bit. `--no-safety` flies the policy
//! without any layer. It prints the episodes' mean coverage and connectivity, the share of moves
//! the layer changed, and (checking on the way) how many observation values, masks and filtered
//! states differ from the simulator's. Scenario settings the blob does not carry (120 uniform
//! terminals, the reward) are the defaults. The maps are those of `sbppo eval --seed SEED`.

use std::process::ExitCode;

use sbppo::env::{
    ActionMask, Connectivity, EnvConfig, EpisodeMetrics, MaskScratch, N_ACTIONS, POSITION_BITS,
    Scenario,
};
use sbppo::rng::{Stream, stream};
use sbppo_actor::safety::{self, Outcome, Safety, Scratch};
use sbppo_actor::{Actor, Neighbour, Own, Peer};

/// The private buffers of one UAV's flight computer, sized once.
struct Computer {
    obs: Vec<f32>,
    scratch: Vec<f32>,
    logits: Vec<f32>,
    terminals: Vec<[f64; 2]>,
}

/// The ground station's buffers for the swarm-level safety layer.
struct Station {
    ints: Vec<u32>,
    reals: Vec<f64>,
    mask: Vec<u8>,
    pos: Vec<[f64; 2]>,
    vel: Vec<[f64; 2]>,
    executed: Vec<usize>,
    changed: Vec<bool>,
}

/// What the flight counted besides the episode metrics.
#[derive(Default)]
struct Counts {
    moves: usize,
    /// Moves the shield or the repair filter changed.
    changed: usize,
    /// Decisions whose greedy action the mask removed.
    masked: usize,
    /// Observation values, mask entries and filtered states that differ from the simulator's.
    obs_differing: usize,
    mask_differing: usize,
    filter_differing: usize,
}

struct Options {
    path: String,
    seed: u64,
    episodes: usize,
    no_safety: bool,
}

fn fly(o: &Options) -> Result<(), String> {
    let path = &o.path;
    let bytes = std::fs::read(path).map_err(|e| format!("{path}: {e}"))?;
    let actor = Actor::new(&bytes).map_err(|e| format!("{path}: {e}"))?;
    let hd = *actor.header();
    let layout = hd.obs;
    // The layer to fly with: the blob's, or none (a reward penalty is no layer and stays, as
    // under `sbppo eval --no-safety`).
    let trained = hd.safety.unwrap_or(Safety {
        connectivity: safety::Connectivity::None,
        action_mask: safety::ActionMask::Off,
    });
    let layer = if o.no_safety {
        Safety {
            connectivity: match trained.connectivity {
                safety::Connectivity::Penalty => safety::Connectivity::Penalty,
                _ => safety::Connectivity::None,
            },
            action_mask: safety::ActionMask::Off,
        }
    } else {
        trained
    };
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
        dt: hd.dt,
        drag: hd.drag,
        connectivity: match layer.connectivity {
            safety::Connectivity::Shield => Connectivity::SHIELD,
            safety::Connectivity::Repair => Connectivity::REPAIR,
            safety::Connectivity::Penalty => Connectivity::PENALTY,
            safety::Connectivity::None => Connectivity::None,
        },
        action_mask: match layer.action_mask {
            safety::ActionMask::Off => ActionMask::Off,
            safety::ActionMask::V1 => ActionMask::On,
            safety::ActionMask::V2 => ActionMask::V2,
        },
        ..EnvConfig::default()
    };
    if layout.position_bits != POSITION_BITS || cfg.obs_dim() != hd.obs_dim() {
        return Err(format!(
            "{path}: an observation layout the simulator cannot produce"
        ));
    }
    let mut world = Scenario::new(cfg.clone(), stream(o.seed, Stream::Scenario(0)))
        .map_err(|e| e.to_string())?;
    let (n, d) = (cfg.n_uavs, hd.obs_dim());
    let dynamics = hd.dynamics();
    let mut computers: Vec<Computer> = (0..n)
        .map(|_| Computer {
            obs: vec![0.0; d],
            scratch: vec![0.0; actor.scratch_len()],
            logits: vec![0.0; hd.n_actions()],
            terminals: Vec::new(),
        })
        .collect();
    let mut station = Station {
        ints: vec![0; safety::int_scratch_len(n)],
        reals: vec![0.0; safety::real_scratch_len(n)],
        mask: vec![1; n * N_ACTIONS],
        pos: vec![[0.0; 2]; n],
        vel: vec![[0.0; 2]; n],
        executed: vec![0; n],
        changed: vec![false; n],
    };
    // What each UAV heard in the first exchange (its links), and broadcast in the second.
    let mut heard: Vec<Vec<Peer>> = vec![Vec::with_capacity(n); n];
    let mut hs: Vec<Vec<f32>> = vec![vec![0.0; hd.hidden()]; n];
    let (mut actions, mut rewards) = (vec![0usize; n], vec![0f64; n]);
    let mut simulated = vec![0f32; n * d];
    let (mut lib_mask, mut lib_scratch) = (vec![0u8; n * N_ACTIONS], MaskScratch::default());
    let mut counts = Counts::default();
    let mut episodes = Vec::with_capacity(o.episodes);
    for _ in 0..o.episodes {
        world.reset().map_err(|e| e.to_string())?;
        for _ in 0..cfg.episode_length {
            let (pos, vel) = (world.positions().to_vec(), world.velocities().to_vec());
            world.write_observations(&mut simulated);
            // Exchange 1, beacons: each UAV hears the UAVs in range, senses the terminals near
            // it, writes its observation and encodes it.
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
                counts.obs_differing += c
                    .obs
                    .iter()
                    .zip(&simulated[i * d..(i + 1) * d])
                    .filter(|(a, b)| a.to_bits() != b.to_bits())
                    .count();
                actor
                    .encode(&c.obs, &mut hs[i], &mut c.scratch)
                    .map_err(|e| e.to_string())?;
            }
            // The mask, if the policy expects one: a swarm-level computation (its spanning tree
            // needs every UAV's state), checked against the simulator's.
            let mut scratch = Scratch {
                ints: &mut station.ints,
                reals: &mut station.reals,
            };
            if layer.action_mask != safety::ActionMask::Off {
                safety::write_mask(
                    &dynamics,
                    layer.action_mask,
                    &pos,
                    &vel,
                    &mut station.mask,
                    &mut scratch,
                )
                .map_err(|e| e.to_string())?;
                world.write_action_mask(&mut lib_scratch, &mut lib_mask);
                counts.mask_differing += lib_mask
                    .iter()
                    .zip(&station.mask)
                    .filter(|(a, b)| a != b)
                    .count();
            }
            // Exchange 2, (id, degree, h): each UAV acts on what its neighbours sent, greedily
            // among the actions its row of the mask allows (all of them without a mask).
            for (i, c) in computers.iter_mut().enumerate() {
                let msgs: Vec<Neighbour> = heard[i]
                    .iter()
                    .map(|p| Neighbour {
                        id: p.id,
                        degree: 1 + heard[p.id].len(),
                        h: &hs[p.id],
                    })
                    .collect();
                let free = actor
                    .act(i, &hs[i], &msgs, &mut c.scratch, &mut c.logits)
                    .map_err(|e| e.to_string())?;
                let row = &station.mask[i * N_ACTIONS..(i + 1) * N_ACTIONS];
                actions[i] = safety::masked_argmax(&c.logits, row).unwrap_or(0);
                counts.masked += usize::from(actions[i] != free);
            }
            // The move filter, if the policy expects one; the world then steps, running the
            // same layer in its physics.
            let mut out = Outcome {
                pos: &mut station.pos,
                vel: &mut station.vel,
                actions: &mut station.executed,
                changed: &mut station.changed,
            };
            let filtered = match layer.connectivity {
                safety::Connectivity::Shield => {
                    safety::shield(&dynamics, &pos, &vel, &actions, &mut out, &mut scratch)
                }
                safety::Connectivity::Repair => {
                    safety::repair(&dynamics, &pos, &vel, &actions, &mut out, &mut scratch)
                }
                _ => safety::integrate(&dynamics, &pos, &vel, &actions, &mut out).map(|()| 0),
            };
            counts.changed += filtered.map_err(|e| e.to_string())?;
            counts.moves += n;
            world
                .step(&actions, &mut rewards)
                .map_err(|e| e.to_string())?;
            let same = |a: &[[f64; 2]], b: &[[f64; 2]]| {
                a.iter()
                    .flatten()
                    .zip(b.iter().flatten())
                    .all(|(x, y)| x.to_bits() == y.to_bits())
            };
            let agrees = same(&station.pos, world.positions())
                && same(&station.vel, world.velocities())
                && station.executed == world.executed_actions()
                && station.changed == world.undone();
            counts.filter_differing += usize::from(!agrees);
        }
        episodes.push(world.episode_metrics());
    }
    let m = EpisodeMetrics::mean(&episodes);
    let share = |k: usize, of: usize| k as f64 / of.max(1) as f64;
    println!("policy: {} ({path})", hd.arch);
    match hd.safety {
        Some(s) => println!("trained with safety layer: {s}"),
        None => println!("trained with safety layer: unknown (a format-1 blob)"),
    }
    println!("flown with safety layer: {layer}");
    println!(
        "episodes: {} of {} steps, seed {}",
        o.episodes, cfg.episode_length, o.seed
    );
    println!("coverage: {:.4}", m.coverage);
    println!("connectivity: {:.4}", m.connectivity);
    println!("reward: {:.4}", m.reward);
    println!("energy: {:.4}", m.energy);
    println!(
        "moves the shield or repair changed: {} of {} ({:.4})",
        counts.changed,
        counts.moves,
        share(counts.changed, counts.moves)
    );
    println!(
        "decisions the mask changed: {} of {} ({:.4})",
        counts.masked,
        counts.moves,
        share(counts.masked, counts.moves)
    );
    println!(
        "differing from the simulator: {} observation values, {} mask entries, {} filtered steps",
        counts.obs_differing, counts.mask_differing, counts.filter_differing
    );
    Ok(())
}

fn parse(args: &[String]) -> Option<Options> {
    let mut o = Options {
        path: String::new(),
        seed: 0,
        episodes: 1,
        no_safety: false,
    };
    let mut positional = Vec::new();
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--no-safety" => o.no_safety = true,
            "--episodes" => o.episodes = it.next()?.parse().ok().filter(|&k| k > 0)?,
            _ if a.starts_with("--") => return None,
            _ => positional.push(a),
        }
    }
    match positional[..] {
        [path] => o.path = path.clone(),
        [path, seed] => (o.path, o.seed) = (path.clone(), seed.parse().ok()?),
        _ => return None,
    }
    Some(o)
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match parse(&args) {
        Some(o) => match fly(&o) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::FAILURE
            }
        },
        None => {
            eprintln!("usage: onboard_flight ACTOR.bin [SEED] [--episodes N] [--no-safety]");
            ExitCode::from(2)
        }
    }
}
