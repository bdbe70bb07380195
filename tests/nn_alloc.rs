//! The hot path allocates nothing once the workspaces are sized: a counting global allocator
//! (counting only on the test's thread) sees zero allocations during forward, losses,
//! backward, clip + combine, Adam and sampling on batches no larger than the first one.

mod common;

use faer::{MatMut, MatRef};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sbppo::nn::{
    Adam, AdamConfig, Arch, Model, ModelConfig, N_ACTIONS, Workspace, cast_slice, sample,
};
use sbppo::ppo::{PpoConfig, Routing, clip_and_combine, policy_loss, value_loss};

#[global_allocator]
static GLOBAL: common::alloc::Counting = common::alloc::Counting;

use common::alloc::counted;

#[test]
fn hot_path_allocates_nothing_after_warm_up() {
    // The counter works.
    let (v, allocs) = counted(|| vec![1u8; 10]);
    assert_eq!((v.len(), allocs), (10, 1));
    let (n, d) = common::env_dims();
    for arch in Arch::ALL {
        let m = Model::new(ModelConfig {
            arch,
            obs_dim: d,
            n_agents: n,
            ..ModelConfig::default()
        })
        .unwrap();
        let mut p = m.init_params::<f32, _>(&mut ChaCha8Rng::seed_from_u64(3));
        let (obs, adj) = common::env_batch(70, 50);
        let (obs, adj): (Vec<f32>, Vec<f32>) = (cast_slice(&obs), cast_slice(&adj));
        let big = 50;
        let bmax = big * n;
        let mut ws = Workspace::new();
        let (mut ga, mut gc, mut g) = (
            m.zero_grads::<f32>(),
            m.zero_grads::<f32>(),
            m.zero_grads::<f32>(),
        );
        let mut adam = Adam::<f32>::new(m.n_params(), AdamConfig::default());
        let mut dl = vec![0f32; N_ACTIONS * bmax];
        let mut dv = vec![0f32; bmax];
        let mut actions = vec![0usize; bmax];
        let mut logp = vec![0f32; bmax];
        let adv: Vec<f32> = (0..bmax).map(|j| ((j % 7) as f32 - 3.0) / 3.0).collect();
        let ret: Vec<f32> = (0..bmax).map(|j| ((j % 5) as f32 - 2.0) / 2.0).collect();
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut step = |steps: usize,
                        ws: &mut Workspace<f32>,
                        p: &mut Vec<f32>,
                        ga: &mut sbppo::nn::Grads<f32>,
                        gc: &mut sbppo::nn::Grads<f32>,
                        g: &mut sbppo::nn::Grads<f32>| {
            let b = steps * n;
            let out = m.forward(p, ws, &obs[..b * d], &adj[..steps * n * n], steps);
            sample(
                out.logits,
                None,
                &mut rng,
                &mut actions[..b],
                &mut logp[..b],
            );
            let dlm = MatMut::from_column_major_slice_mut(&mut dl[..N_ACTIONS * b], N_ACTIONS, b);
            let st = policy_loss(
                out.logits,
                None,
                &actions[..b],
                &logp[..b],
                &adv[..b],
                b,
                &PpoConfig::default().loss(),
                dlm,
            );
            let vl = value_loss(out.values, &ret[..b], b, &mut dv[..b]);
            let dlr = MatRef::from_column_major_slice(&dl[..N_ACTIONS * b], N_ACTIONS, b);
            m.backward(p, ws, dlr, &dv[..b], Routing::Both.reach(), ga, gc);
            let norms = clip_and_combine(m.layout(), Routing::Both, 0.5, ga, gc, g);
            adam.step(p, g);
            (st.actor_loss + vl + norms.actor + norms.critic).is_finite()
        };
        step(big, &mut ws, &mut p.values, &mut ga, &mut gc, &mut g);
        for steps in [big, 25, 1, 5, 49, big] {
            let (ok, allocs) =
                counted(|| step(steps, &mut ws, &mut p.values, &mut ga, &mut gc, &mut g));
            assert!(ok);
            assert_eq!(
                allocs, 0,
                "{arch}: {allocs} allocations in a {steps}-step update after warm-up"
            );
        }
    }
}
