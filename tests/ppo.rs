//! Shared Backbone PPO against docs/scenario.md §2.2, §2.3, §3 and §4: routing, determinism, exact
//! resume, and learning. Small configurations test the logic; run in release mode.

mod common;

use sbppo::checkpoint;
use sbppo::env::{Connectivity, EnvConfig, EpisodeMetrics, GroupReward, IndividualReward, VecEnv};
use sbppo::nn::{
    Adam, AdamConfig, Arch, Model, ModelConfig, N_ACTIONS, Owner, SharedReach, sample,
};
use sbppo::policy::{Random, evaluate};
use sbppo::ppo::{
    Checkpoint, Learned, PpoConfig, Routing, TrainConfig, Trainer, apply_update, policy_loss,
    value_loss,
};
use sbppo::rng::{Stream, stream};
use sbppo::runs::train_in;
use std::path::{Path, PathBuf};

/// Branch gradients of one real minibatch (2 time steps of env data) for `arch`, and the same
/// with the actor loss made zero (zero logit gradients through the same backward).
fn branch_grads(arch: Arch) -> (Model, Vec<f32>, [Vec<f32>; 3]) {
    let env_cfg = EnvConfig {
        scenarios: 2,
        ..EnvConfig::default()
    };
    let mut env = VecEnv::new(env_cfg.clone(), 5).unwrap();
    let mut buf = env.buffers();
    env.reset(None, &mut buf).unwrap();
    let model = Model::new(ModelConfig {
        arch,
        ..ModelConfig::default()
    })
    .unwrap();
    let params = model
        .init_params::<f32, _>(&mut stream(5, Stream::Init))
        .values;
    let mut ws = sbppo::nn::Workspace::new();
    let b = 20;
    let (mut actions, mut logp) = (vec![0usize; b], vec![0f32; b]);
    let out = model.forward(&params, &mut ws, &buf.obs, &buf.adj, 2);
    sample(
        out.logits,
        None,
        &mut stream(5, Stream::Actions),
        &mut actions,
        &mut logp,
    );
    let adv: Vec<f32> = (0..b).map(|k| ((k * 37 % 11) as f32 - 5.0) / 3.0).collect();
    let targets = vec![0.5f32; b];
    let mut dlogits = vec![0f32; N_ACTIONS * b];
    let mut dvalues = vec![0f32; b];
    let dl = faer::MatMut::from_column_major_slice_mut(&mut dlogits, N_ACTIONS, b);
    policy_loss(
        out.logits,
        None,
        &actions,
        &logp,
        &adv,
        b,
        &PpoConfig::default().loss(),
        dl,
    );
    value_loss(out.values, &targets, b, &mut dvalues);
    let n = model.n_params();
    let (mut actor, mut critic, mut zero_actor, mut critic2) =
        (vec![0f32; n], vec![0f32; n], vec![0f32; n], vec![0f32; n]);
    let dl = faer::MatRef::from_column_major_slice(&dlogits, N_ACTIONS, b);
    model.backward(
        &params,
        &mut ws,
        dl,
        &dvalues,
        SharedReach::BOTH,
        &mut actor,
        &mut critic,
    );
    let zeros = vec![0f32; N_ACTIONS * b];
    let dz = faer::MatRef::from_column_major_slice(&zeros, N_ACTIONS, b);
    model.backward(
        &params,
        &mut ws,
        dz,
        &dvalues,
        SharedReach::BOTH,
        &mut zero_actor,
        &mut critic2,
    );
    assert_eq!(critic, critic2);
    assert!(zero_actor.iter().all(|&g| g == 0.0));
    (model, params, [actor, critic, zero_actor])
}

fn one_update(
    model: &Model,
    params: &[f32],
    actor: &[f32],
    critic: &[f32],
    routing: Routing,
) -> Vec<f32> {
    let n = params.len();
    let (mut p, mut combined) = (params.to_vec(), vec![0f32; n]);
    let mut adam = Adam::new(n, AdamConfig::default());
    apply_update(
        model,
        routing,
        0.5,
        actor,
        critic,
        &mut combined,
        &mut adam,
        &mut p,
    )
    .expect("finite gradients");
    p
}

fn tensors_of(model: &Model, owner: Owner) -> Vec<std::ops::Range<usize>> {
    model
        .layout()
        .tensors()
        .iter()
        .filter(|t| t.owner == owner)
        .map(|t| t.range())
        .collect()
}

#[test]
fn critic_routing_leaves_the_shared_backbone_as_a_zero_actor_loss_update_would() {
    for arch in [Arch::GcnShared, Arch::MlpShared] {
        let (model, params, [actor, critic, zero_actor]) = branch_grads(arch);
        let full = one_update(&model, &params, &actor, &critic, Routing::Critic);
        let zero = one_update(&model, &params, &zero_actor, &critic, Routing::Critic);
        let shared = tensors_of(&model, Owner::Shared);
        assert!(!shared.is_empty());
        for r in &shared {
            assert_eq!(
                full[r.clone()],
                zero[r.clone()],
                "{arch}: actor loss reached the backbone"
            );
            assert_ne!(
                full[r.clone()],
                params[r.clone()],
                "{arch}: the critic did not update it"
            );
        }
        for r in tensors_of(&model, Owner::Actor) {
            assert_ne!(
                full[r.clone()],
                params[r.clone()],
                "{arch}: actor head did not change"
            );
            assert_eq!(zero[r.clone()], params[r.clone()]);
        }
    }
}

#[test]
fn both_routing_lets_the_actor_loss_reach_the_backbone_and_actor_routing_stops_the_critic() {
    for arch in [Arch::GcnShared, Arch::MlpShared] {
        let (model, params, [actor, critic, zero_actor]) = branch_grads(arch);
        let full = one_update(&model, &params, &actor, &critic, Routing::Both);
        let zero = one_update(&model, &params, &zero_actor, &critic, Routing::Both);
        for r in tensors_of(&model, Owner::Shared) {
            assert_ne!(
                full[r.clone()],
                zero[r.clone()],
                "{arch}: both-routing ignored the actor"
            );
        }
        // Actor routing: the critic loss does not reach the backbone.
        let zero_critic = vec![0f32; critic.len()];
        let a = one_update(&model, &params, &actor, &critic, Routing::Actor);
        let b = one_update(&model, &params, &actor, &zero_critic, Routing::Actor);
        for r in tensors_of(&model, Owner::Shared) {
            assert_eq!(a[r.clone()], b[r.clone()]);
        }
    }
}

/// Through the trainer itself: from one seed, one update (one epoch of one minibatch) under
/// `critic` and under `both` routing gives different shared parameters and bit-identical actor-
/// and critic-owned ones. The gradient-norm clip is lifted so that the actor branch's clip
/// coefficient (taken over the shared tensors too under `both`) cannot differ; a trainer that
/// ignored the configured routing fails one half or the other.
#[test]
fn critic_and_both_routing_differ_exactly_on_the_shared_backbone_after_one_update() {
    let run = |routing| {
        let mut cfg = tiny(4, Arch::GcnShared, 1);
        cfg.routing = routing;
        cfg.ppo.epochs = 1;
        cfg.ppo.minibatches = 1;
        cfg.ppo.max_grad_norm = 1e9;
        let mut t = Trainer::new(cfg).unwrap();
        let start = t.params().values.clone();
        t.iterate().unwrap();
        (t.model().clone(), start, t.params().values.clone())
    };
    let (model, start, critic) = run(Routing::Critic);
    let (_, start2, both) = run(Routing::Both);
    assert!(start == start2);
    // Compared with `==` on whole tensors: a failure names the tensor, not its values.
    for owner in [Owner::Shared, Owner::Actor, Owner::Critic] {
        for r in tensors_of(&model, owner) {
            assert!(
                critic[r.clone()] != start[r.clone()],
                "{owner} {r:?} did not move"
            );
            if owner == Owner::Shared {
                assert!(
                    critic[r.clone()] != both[r.clone()],
                    "shared tensor {r:?} is the same under critic and both routing"
                );
            } else {
                assert!(
                    critic[r.clone()] == both[r.clone()],
                    "{owner} tensor {r:?} differs between critic and both routing"
                );
            }
        }
    }
}

use common::tiny_train as tiny;

fn tmp(name: &str) -> PathBuf {
    common::tmp_dir("ppo", name)
}

fn bytes(dir: &Path, file: &str) -> Vec<u8> {
    std::fs::read(dir.join(file)).unwrap()
}

fn train(dir: &Path, cfg: Option<TrainConfig>, iterations: Option<usize>, threads: usize) {
    train_in(dir, cfg, iterations, 2, threads, |_, _| true).unwrap();
}

#[test]
fn same_seed_gives_identical_files_and_another_seed_differs() {
    let (a, b, c) = (tmp("det-a"), tmp("det-b"), tmp("det-c"));
    train(&a, Some(tiny(1, Arch::GcnShared, 3)), None, 2);
    train(&b, Some(tiny(1, Arch::GcnShared, 3)), None, 2);
    train(&c, Some(tiny(2, Arch::GcnShared, 3)), None, 2);
    for f in ["metrics.csv", "checkpoint.bin", "curves.svg"] {
        assert_eq!(
            bytes(&a, f),
            bytes(&b, f),
            "{f} differs between identical runs"
        );
        assert_ne!(
            bytes(&a, f),
            bytes(&c, f),
            "{f} is the same for another seed"
        );
    }
    let metrics = String::from_utf8(bytes(&a, "metrics.csv")).unwrap();
    assert_eq!(metrics.lines().count(), 4);
    assert!(
        metrics.starts_with("iteration,agent_steps,episode_reward,coverage,energy,connectivity,")
    );
    assert!(metrics.lines().nth(3).unwrap().starts_with("3,720,"));
    assert_eq!(
        String::from_utf8(bytes(&a, "timing.csv"))
            .unwrap()
            .lines()
            .count(),
        4
    );
}

/// Five scenarios (the rollout's lanes) and 8 chunks of 3 units per minibatch (the update's):
/// 1, 2, 3 and 8 threads split both phases differently (3 leaves lanes and workers uneven, 8
/// more than the scenarios) and give the same bytes.
#[test]
fn the_thread_count_does_not_change_a_bit() {
    for arch in [Arch::GcnShared, Arch::MlpGlobal] {
        let cfg = || {
            let mut c = tiny(3, arch, 2);
            c.env.scenarios = 5;
            c.env.episode_length = 10;
            c.env.action_mask = if arch == Arch::GcnShared {
                sbppo::env::ActionMask::On
            } else {
                sbppo::env::ActionMask::Off
            };
            c
        };
        assert_eq!(cfg().ppo.chunks, 8);
        let one = tmp(&format!("t1-{arch}"));
        train(&one, Some(cfg()), None, 1);
        for threads in [2, 3, 8] {
            let other = tmp(&format!("t{threads}-{arch}"));
            train(&other, Some(cfg()), None, threads);
            for f in ["checkpoint.bin", "metrics.csv"] {
                assert_eq!(
                    bytes(&one, f),
                    bytes(&other, f),
                    "{arch}: {f} differs between 1 and {threads} threads"
                );
            }
        }
    }
}

/// The chunk count is a setting of the run: it changes the bits (the gradient is summed in
/// another order), which is why it is fixed by the configuration and not by the threads.
#[test]
fn the_chunk_count_is_part_of_the_run() {
    let (eight, two) = (tmp("chunks-8"), tmp("chunks-2"));
    train(&eight, Some(tiny(3, Arch::GcnShared, 2)), None, 2);
    let mut c = tiny(3, Arch::GcnShared, 2);
    c.ppo.chunks = 2;
    train(&two, Some(c), None, 2);
    let load = |d: &Path| -> Checkpoint { checkpoint::load(&d.join("checkpoint.bin")).unwrap() };
    let (a, b) = (load(&eight), load(&two));
    assert_eq!((a.config.ppo.chunks, b.config.ppo.chunks), (8, 2));
    assert_ne!(a.params, b.params);
}

#[test]
fn a_large_swarm_trains_on_neighbour_lists_whatever_the_thread_count() {
    // 40 UAVs at the paper's density (EnvConfig::scaled): above DENSE_MAX_UAVS, so the rollout
    // and the minibatches hold neighbour lists, not n x n matrices, and the encoder gathers
    // the id one-hot. Two iterations on 1 and on 2 threads: finite, and the same bytes.
    const { assert!(40 > sbppo::env::DENSE_MAX_UAVS) };
    let cfg = |seed| TrainConfig {
        seed,
        env: EnvConfig {
            episode_length: 8,
            ..EnvConfig::scaled(40)
        },
        ppo: PpoConfig {
            iterations: 2,
            epochs: 2,
            minibatches: 2,
            ..PpoConfig::default()
        },
        ..TrainConfig::default()
    };
    let (one, two) = (tmp("swarm40-t1"), tmp("swarm40-t2"));
    train(&one, Some(cfg(4)), None, 1);
    train(&two, Some(cfg(4)), None, 2);
    assert_eq!(bytes(&one, "checkpoint.bin"), bytes(&two, "checkpoint.bin"));
    assert_eq!(bytes(&one, "metrics.csv"), bytes(&two, "metrics.csv"));
    let mut t = Trainer::new(cfg(4)).unwrap();
    let log = t.iterate().unwrap();
    assert!(log.policy_loss.is_finite() && log.value_loss.is_finite());
    // The rollout kept every sample's id (agent i's one-hot is row i), so the update copied
    // the observations without their id block; a global critic reads whole observations.
    let r = t.rollout();
    assert_eq!(r.ids.len(), r.actions.len());
    assert!(
        r.ids
            .iter()
            .enumerate()
            .all(|(c, &id)| id as usize == c % 40)
    );
    let mut g = Trainer::new(TrainConfig {
        arch: Arch::GcnGlobal,
        ..cfg(4)
    })
    .unwrap();
    g.iterate().unwrap();
    assert!(g.rollout().ids.is_empty());
    // The trained policy acts on neighbour lists too.
    let mut learned = Learned::from_checkpoint(&t.checkpoint(), 1).unwrap();
    let m = evaluate(&cfg(4).env, 1, 1, &mut learned, |_, _| {}, |_| {}).unwrap();
    assert!(m[0].coverage.is_finite());
}

#[test]
fn a_masked_run_resumes_bit_exactly_and_never_needs_the_shield() {
    let masked = |iterations| {
        let mut c = tiny(6, Arch::GcnShared, iterations);
        c.env.action_mask = sbppo::env::ActionMask::On;
        c.env.connectivity = Connectivity::SHIELD;
        c
    };
    let (whole, split) = (tmp("mask-whole"), tmp("mask-split"));
    train(&whole, Some(masked(4)), None, 2);
    train(&split, Some(masked(2)), None, 1);
    train(&split, None, Some(4), 2);
    for f in ["checkpoint.bin", "metrics.csv", "curves.svg"] {
        assert_eq!(
            bytes(&whole, f),
            bytes(&split, f),
            "{f} differs after resume"
        );
    }
    let metrics = String::from_utf8(bytes(&whole, "metrics.csv")).unwrap();
    for row in metrics.lines().skip(1) {
        let cells: Vec<&str> = row.split(',').collect();
        assert_eq!(cells[5], "1", "a masked swarm disconnected: {row}");
        assert_eq!(cells[12], "0", "the shield undid a masked move: {row}");
        let hit: f64 = cells[13].parse().unwrap();
        assert!(hit > 0.0 && hit < 1.0, "mask-hit rate {hit}: {row}");
    }
    // Without the mask nothing is removed.
    let unmasked = tmp("mask-off");
    train(&unmasked, Some(tiny(6, Arch::GcnShared, 1)), None, 1);
    let off = String::from_utf8(bytes(&unmasked, "metrics.csv")).unwrap();
    assert!(off.lines().skip(1).all(|r| r.ends_with(",0")), "{off}");
}

#[test]
fn resuming_gives_the_bytes_of_an_uninterrupted_run() {
    let (whole, split) = (tmp("whole"), tmp("split"));
    train(&whole, Some(tiny(4, Arch::GcnShared, 6)), None, 2);
    train(&split, Some(tiny(4, Arch::GcnShared, 3)), None, 2);
    train(&split, None, Some(6), 2);
    for f in ["checkpoint.bin", "metrics.csv", "curves.svg"] {
        assert_eq!(
            bytes(&whole, f),
            bytes(&split, f),
            "{f} differs after resume"
        );
    }
}

#[test]
fn a_run_killed_between_checkpoints_resumes_from_its_checkpoint() {
    let (whole, killed) = (tmp("kwhole"), tmp("killed"));
    train(&whole, Some(tiny(6, Arch::MlpShared, 4)), None, 2);
    // A run killed after writing iteration 3's row and part of a row of 4, while its last
    // checkpoint is from iteration 2: the rows of 3 and 4 must be redone, not kept.
    train(&killed, Some(tiny(6, Arch::MlpShared, 3)), None, 2);
    let two = tmp("two");
    train(&two, Some(tiny(6, Arch::MlpShared, 2)), None, 2);
    let ck: Checkpoint = checkpoint::load(&two.join("checkpoint.bin")).unwrap();
    assert_eq!(ck.iteration, 2);
    std::fs::copy(two.join("checkpoint.bin"), killed.join("checkpoint.bin")).unwrap();
    let mut m = std::fs::OpenOptions::new()
        .append(true)
        .open(killed.join("metrics.csv"))
        .unwrap();
    std::io::Write::write_all(&mut m, b"4,960,12.5,0.1").unwrap();
    train(&killed, None, Some(4), 2);
    assert_eq!(bytes(&whole, "metrics.csv"), bytes(&killed, "metrics.csv"));
    assert_eq!(
        bytes(&whole, "checkpoint.bin"),
        bytes(&killed, "checkpoint.bin")
    );
}

#[test]
fn a_directory_holding_a_run_is_never_overwritten() {
    let d = tmp("refuse");
    train(&d, Some(tiny(7, Arch::MlpIndividual, 2)), None, 1);
    let before = bytes(&d, "checkpoint.bin");
    let e = train_in(
        &d,
        Some(tiny(7, Arch::MlpIndividual, 2)),
        None,
        2,
        1,
        |_, _| true,
    )
    .unwrap_err();
    assert!(
        e.to_string().contains("already holds a finished run"),
        "{e}"
    );
    train(&d, None, Some(3), 1);
    let e = train_in(&d, None, Some(2), 2, 1, |_, _| true).unwrap_err();
    assert!(e.to_string().contains("below the 3 iterations"), "{e}");
    assert_ne!(before, bytes(&d, "checkpoint.bin"));
    let stopped = tmp("stopped");
    train(&stopped, Some(tiny(7, Arch::MlpIndividual, 1)), None, 1);
    std::fs::write(stopped.join("checkpoint.bin"), b"garbage").unwrap();
    let e = train_in(&stopped, None, None, 2, 1, |_, _| true)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("not an sbppo checkpoint") && !e.contains('\n'),
        "{e}"
    );
}

#[test]
fn every_architecture_trains_an_iteration_with_finite_losses() {
    for arch in Arch::ALL {
        let mut t = Trainer::new(tiny(8, arch, 1)).unwrap();
        let log = t.iterate().unwrap();
        for v in [
            log.policy_loss,
            log.value_loss,
            log.entropy,
            log.approx_kl,
            log.episode.reward,
        ] {
            assert!(v.is_finite(), "{arch}: {log:?}");
        }
        assert!(
            log.entropy > 2.7,
            "{arch}: a fresh policy is near uniform, entropy {}",
            log.entropy
        );
    }
}

#[test]
fn invalid_training_configs_name_the_field() {
    let field = |f: fn(&mut TrainConfig)| {
        let mut c = TrainConfig::default();
        f(&mut c);
        match Trainer::new(c) {
            Err(sbppo::Error::Config { field, .. }) => field,
            Err(e) => panic!("unexpected {e}"),
            Ok(_) => panic!("accepted"),
        }
    };
    assert_eq!(field(|c| c.ppo.iterations = 0), "ppo.iterations");
    assert_eq!(field(|c| c.ppo.epochs = 0), "ppo.epochs");
    assert_eq!(field(|c| c.ppo.minibatches = 0), "ppo.minibatches");
    assert_eq!(field(|c| c.ppo.minibatches = 501), "ppo.minibatches");
    assert_eq!(field(|c| c.ppo.chunks = 0), "ppo.chunks");
    assert_eq!(field(|c| c.ppo.chunks = 257), "ppo.chunks");
    assert_eq!(field(|c| c.ppo.gamma = 1.5), "ppo.gamma");
    assert_eq!(field(|c| c.ppo.adam.lr = 0.0), "ppo.adam.lr");
    assert_eq!(field(|c| c.alpha = -0.5), "alpha");
    assert_eq!(field(|c| c.env.n_uavs = 0), "env.n_uavs");
}

/// Learning (about 25 s of CPU in release; measured with `/usr/bin/time`): what learning means in this scenario is covering
/// more terminals than a swarm that never moves. With the paper's reward `hover` is a strong
/// local optimum that out-scores random moves on reward (docs/scenario.md §1.4), so a reward
/// margin over `random` is passed by a policy that collapsed to hovering; the coverage index is
/// the measure. In the exclusive regime (`exclusive` individual reward, `component-average`
/// group reward, `shield`; docs/results.md: about twice hover's coverage after 1000
/// iterations), the paper's method, briefly trained (40 iterations), must cover at least 0.04
/// more of the terminals than `hover` (about 0.08 on these maps) and than `random` (about 0.11)
/// on held-out evaluation maps (measured: 0.170 and 0.173), and its entropy must
/// fall by at least 0.3 nats from the uniform policy's 2.83, for two training seeds.
#[test]
fn gcn_shared_learns_to_cover_more_than_hover_in_the_exclusive_regime() {
    use sbppo::policy::Hover;
    const ITERS: usize = 40;
    const MARGIN: f64 = 0.04;
    for seed in [11u64, 12] {
        let cfg = TrainConfig {
            seed,
            env: EnvConfig {
                individual_reward: IndividualReward::Exclusive,
                group_reward: GroupReward::ComponentAverage,
                connectivity: Connectivity::SHIELD,
                ..EnvConfig::default()
            },
            ..TrainConfig::default()
        };
        let mut t = Trainer::new(cfg.clone()).unwrap();
        let first = t.iterate().unwrap().entropy;
        let mut last = first;
        for _ in 1..ITERS {
            last = t.iterate().unwrap().entropy;
        }
        let eval_seed = 1_000 + seed;
        let coverage = |p: &mut dyn sbppo::policy::Policy| {
            EpisodeMetrics::mean(&evaluate(&cfg.env, eval_seed, 10, p, |_, _| {}, |_| {}).unwrap())
                .coverage
        };
        let l = coverage(&mut Learned::from_checkpoint(&t.checkpoint(), eval_seed).unwrap());
        let h = coverage(&mut Hover);
        let r = coverage(&mut Random::new(eval_seed));
        eprintln!(
            "seed {seed}: coverage learned {l}, hover {h}, random {r}; entropy {first} -> {last}"
        );
        assert!(
            l > h + MARGIN && l > r + MARGIN,
            "seed {seed}: coverage learned {l} vs hover {h} and random {r}"
        );
        assert!(last < first - 0.3, "seed {seed}: entropy {first} -> {last}");
    }
}

/// Pins the numerics: a tiny run's `metrics.csv` equals the committed fixture byte for byte,
/// so a change that alters any bit of the environment, the network or the update (and with it
/// the reproducibility of committed results) fails here. Regenerate with `SBPPO_BLESS=1` when
/// such a change is intended.
#[test]
fn training_bits_match_the_golden_metrics() {
    let d = tmp("golden");
    for arch in [Arch::GcnShared, Arch::MlpGlobal] {
        let run = d.join(arch.to_string());
        train(&run, Some(tiny(21, arch, 2)), None, 2);
        let got = bytes(&run, "metrics.csv");
        let fixture = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join(format!("fixtures/golden_metrics_{arch}.csv"));
        if std::env::var_os("SBPPO_BLESS").is_some() {
            std::fs::write(&fixture, &got).unwrap();
        }
        let want = std::fs::read(&fixture).expect("fixture (SBPPO_BLESS=1 creates it)");
        assert_eq!(
            String::from_utf8(got).unwrap(),
            String::from_utf8(want).unwrap(),
            "{arch}"
        );
    }
}

/// The masked path (docs/scenario.md §1.5: the mask in the rollout's sampling, its columns in the
/// losses, the mask-hit rate) pinned like the default one: a tiny masked run in the shielded
/// Soft-DRGN regime equals its fixture byte for byte. Regenerate with `SBPPO_BLESS=1` when a
/// change is meant to move bits.
#[test]
fn training_bits_with_the_action_mask_match_their_golden_metrics() {
    let run = tmp("golden-masked");
    let mut cfg = tiny(21, Arch::GcnShared, 2);
    cfg.env.action_mask = sbppo::env::ActionMask::On;
    cfg.env.individual_reward = IndividualReward::Exclusive;
    cfg.env.group_reward = GroupReward::ComponentAverage;
    cfg.env.connectivity = Connectivity::SHIELD;
    train(&run, Some(cfg), None, 2);
    let got = String::from_utf8(bytes(&run, "metrics.csv")).unwrap();
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/golden_metrics_masked.csv");
    if std::env::var_os("SBPPO_BLESS").is_some() {
        std::fs::write(&fixture, &got).unwrap();
    }
    let want = std::fs::read_to_string(&fixture).expect("fixture (SBPPO_BLESS=1 creates it)");
    assert_eq!(got, want);
    let header: Vec<&str> = got.lines().next().unwrap().split(',').collect();
    let col = header.iter().position(|&c| c == "mask_hit").unwrap();
    for row in got.lines().skip(1) {
        let hit: f64 = row.split(',').nth(col).unwrap().parse().unwrap();
        assert!(hit > 0.0, "the mask removes mass in every iteration: {row}");
    }
}

/// The first golden fixture never leaves the clip range (`clip_frac` is 0 in every row) and
/// never binds the gradient-norm clip, so a changed clip epsilon or a removed clip leaves it
/// byte-identical. This one pins a configuration where both bind (tests/ppo_reference.rs
/// asserts that they do, and checks the same run against an f64 reference); its rows must show
/// a positive clip fraction. Regenerate with `SBPPO_BLESS=1` when a change is meant to move bits.
#[test]
fn training_bits_with_binding_clips_match_their_golden_metrics() {
    let run = tmp("golden-clips");
    train(
        &run,
        Some(common::binding_clips(Routing::Critic, false)),
        None,
        2,
    );
    let got = String::from_utf8(bytes(&run, "metrics.csv")).unwrap();
    let fixture =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/golden_metrics_binding-clips.csv");
    if std::env::var_os("SBPPO_BLESS").is_some() {
        std::fs::write(&fixture, &got).unwrap();
    }
    let want = std::fs::read_to_string(&fixture).expect("fixture (SBPPO_BLESS=1 creates it)");
    assert_eq!(got, want);
    let header: Vec<&str> = got.lines().next().unwrap().split(',').collect();
    let col = header.iter().position(|&c| c == "clip_frac").unwrap();
    for row in got.lines().skip(1) {
        let clip_frac: f64 = row.split(',').nth(col).unwrap().parse().unwrap();
        assert!(clip_frac > 0.0, "{row}");
    }
}

/// A checkpoint holds one action stream per scenario: an edited one with another count is
/// refused before anything runs, as is one with a missing placement stream.
#[test]
fn a_checkpoint_without_one_action_stream_per_scenario_is_refused() {
    let ck = Trainer::new(tiny(5, Arch::GcnShared, 1))
        .unwrap()
        .checkpoint();
    assert_eq!(ck.action_rngs.len(), 2);
    let mut short = ck.clone();
    short.action_rngs.pop();
    let e = Trainer::from_checkpoint(short).unwrap_err().to_string();
    assert!(e.contains("holds 1 action streams for 2 scenarios"), "{e}");
    let mut short = ck;
    short.scenario_rngs.pop();
    let e = Trainer::from_checkpoint(short).unwrap_err().to_string();
    assert!(
        e.contains("holds 1 scenario streams for 2 scenarios"),
        "{e}"
    );
}
