//! Shared helpers of the crate's tests: a seeded generator (the crate has no dependencies, not
//! even for tests), blobs with random weights, and random swarm states.

#![allow(dead_code)]

use sbppo_actor::safety::{ActionMask, Connectivity, Safety};
use sbppo_actor::{
    Accel, Activation, Actor, Arch, LayerShape, ObsLayout, Own, Peer, Spec, encode, encoded_len,
};

/// The safety layer the test blobs record.
pub const SAFETY: Safety = Safety {
    connectivity: Connectivity::Shield,
    action_mask: ActionMask::V2,
};

/// SplitMix64: small, seeded, good enough to spread test inputs.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Rng(seed)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Uniform in `0..n`.
    pub fn below(&mut self, n: usize) -> usize {
        (self.unit() * n as f64) as usize
    }
    pub fn f32_in(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.unit() as f32
    }
}

/// The paper's observation layout (10 UAVs, 95 entries).
pub fn paper_obs() -> ObsLayout {
    ObsLayout {
        n_agents: 10,
        position_bits: 10,
        sensed_terminals: 12,
        uav_slots: 9,
        map_size: 200.0,
        v_max: 2.0,
        sensing_radius: 19.0,
        comm_range: 30.0,
    }
}

/// A small layout (3 UAVs, 20 entries) for cheap blobs.
pub fn tiny_obs() -> ObsLayout {
    ObsLayout {
        n_agents: 3,
        position_bits: 4,
        sensed_terminals: 2,
        uav_slots: 1,
        map_size: 100.0,
        v_max: 2.0,
        sensing_radius: 19.0,
        comm_range: 30.0,
    }
}

/// The exported network's shape: encoder `d-h-h`, head `h-h-17`, all tanh but the logits.
pub fn layers(obs: &ObsLayout, hidden: usize) -> [LayerShape; 4] {
    let l = |inputs, outputs, activation| LayerShape {
        inputs,
        outputs,
        activation,
    };
    [
        l(obs.obs_dim(), hidden, Activation::Tanh),
        l(hidden, hidden, Activation::Tanh),
        l(hidden, hidden, Activation::Tanh),
        l(hidden, 17, Activation::Identity),
    ]
}

/// A blob of `arch` with weights uniform in +-`scale / sqrt(inputs)` and small biases.
pub fn blob(arch: Arch, obs: ObsLayout, hidden: usize, seed: u64) -> Vec<u8> {
    let shapes = layers(&obs, hidden);
    let mut rng = Rng::new(seed);
    let mut values = Vec::new();
    for s in &shapes {
        let a = 2.5 / (s.inputs as f32).sqrt();
        values.extend((0..s.inputs * s.outputs).map(|_| rng.f32_in(-a, a)));
        values.extend((0..s.outputs).map(|_| rng.f32_in(-0.1, 0.1)));
    }
    let spec = Spec {
        arch,
        alpha: 0.5,
        obs,
        accel: Accel {
            low: 0.5,
            high: 1.0,
        },
        safety: SAFETY,
        dt: 1.0,
        drag: 0.8,
        encoder_layers: 2,
        layers: &shapes,
    };
    let mut out = vec![0u8; encoded_len(&spec).unwrap()];
    let len = encode(&spec, &values, &mut out).unwrap();
    assert_eq!(len, out.len());
    out
}

/// Points on the map.
pub type Points = Vec<[f64; 2]>;

/// A random swarm: UAVs spread over a quarter of the map (so that links are frequent but not
/// universal), terminals over the map. Returns `(positions, velocities, terminals)`.
pub fn swarm(rng: &mut Rng, obs: &ObsLayout, terminals: usize) -> (Points, Points, Points) {
    let side = obs.map_size / 2.0;
    let pos = (0..obs.n_agents)
        .map(|_| [side * rng.unit(), side * rng.unit()])
        .collect();
    let vel = (0..obs.n_agents)
        .map(|_| [4.0 * rng.unit() - 2.0, 4.0 * rng.unit() - 2.0])
        .collect();
    let ts = (0..terminals)
        .map(|_| [obs.map_size * rng.unit(), obs.map_size * rng.unit()])
        .collect();
    (pos, vel, ts)
}

/// Every UAV's observation (each hearing all others) and the adjacency of a swarm.
pub fn inputs(
    actor: &Actor<'_>,
    pos: &[[f64; 2]],
    vel: &[[f64; 2]],
    terminals: &[[f64; 2]],
) -> (Vec<f32>, Vec<f32>) {
    let layout = actor.header().obs;
    let (n, d) = (layout.n_agents, layout.obs_dim());
    let mut obs = vec![0f32; n * d];
    for (i, o) in obs.chunks_exact_mut(d).enumerate() {
        let peers: Vec<Peer> = (0..n)
            .filter(|&j| j != i)
            .map(|j| Peer { id: j, pos: pos[j] })
            .collect();
        let own = Own {
            id: i,
            pos: pos[i],
            vel: vel[i],
        };
        layout.write(&own, terminals, &peers, o).unwrap();
    }
    let mut adj = vec![0f32; n * n];
    layout.write_adjacency(pos, &mut adj).unwrap();
    (obs, adj)
}
