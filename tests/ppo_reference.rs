//! A whole trainer iteration recomputed by independent, plainly written f64 code (GAE, the
//! value-normalisation update and targets, per-minibatch advantage normalisation, the clipped
//! surrogate, entropy and value losses, per-branch gradient clipping, routing and Adam;
//! docs/scenario.md §3), compared with [`Trainer`] after one and two iterations.
//!
//! The reference takes from the trainer only the sampled actions (the sampler's stream is the
//! trainer's business); it replays the scenarios itself from the seed, runs the network in f64
//! on its own parameters (the network's forward and backward are checked against finite
//! differences in tests/nn_*.rs), and keeps its own Adam moments and return statistics. It never
//! splits a minibatch: the gradient of a minibatch is the sum over its samples, so however the
//! trainer chunks it, the result must agree.
//!
//! Tolerance. The trainer runs in f32 (unit roundoff 6e-8); its gradients are sums of a few
//! hundred terms of order 1, so they carry absolute errors of about 1e-6. Adam turns a gradient
//! `g` into a step `lr m / (sqrt(v) + eps)` whose error is at most `|dg| / eps` times `lr`
//! (eps = 1e-5 here), i.e. up to ~0.1 `lr` per step for the few coordinates whose gradient is
//! near 0, and far less elsewhere. Over the 2 x 6 Adam steps of two iterations that bounds the
//! parameter error by ~`lr` in the worst case; measured, it is below 5e-4 `lr` (printed with
//! `--nocapture`), because few coordinates sit that close to 0. The test allows 0.01 `lr` on
//! every parameter and 1e-4 (relative) on the logged statistics (f64 sums of f32 terms, whose
//! measured differences are below 1e-5), while each of the bugs this file exists to catch moves
//! some parameter by a large fraction of `lr` or a statistic by a percent or more.
//!
//! The configuration ([`common::binding_clips`], shared with a golden fixture of tests/ppo.rs)
//! makes every part of the update matter: the surrogate clip and both branches' norm clips bind
//! (asserted below), minibatches are uneven, value normalisation is on. Each of these bugs,
//! introduced on purpose, fails here: the trainer using `both` routing whatever the config
//! (critic test), rollout values not denormalised before GAE (from the second iteration, when
//! the statistics are no longer 0 and 1), the advantage standard deviation divided by N instead
//! of N - 1, a minibatch gather that shifts the advantages by one agent, a chunk that skips a
//! unit, a removed surrogate clip, a removed gradient-norm clip.
//! Run in release mode (a few seconds).

// The reference is written as plain index loops on purpose, to read like the formulas.
#![allow(clippy::needless_range_loop)]

use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use sbppo::env::VecEnv;
use sbppo::nn::{Model, ModelConfig, N_ACTIONS, Owner, SharedReach, Workspace};
use sbppo::ppo::{IterationLog, Routing, TrainConfig, Trainer};
use sbppo::rng::{Stream, stream};

mod common;

use common::binding_clips as config;

/// The reference's running state: parameters, Adam, return statistics, the scenarios and the
/// minibatch stream.
struct Reference {
    cfg: TrainConfig,
    model: Model,
    params: Vec<f64>,
    adam_m: Vec<f64>,
    adam_v: Vec<f64>,
    adam_t: i32,
    /// Running (mean, mean of squares, debias weight), MAPPO's ValueNorm.
    vn: [f64; 3],
    env: VecEnv,
    minibatch_rng: ChaCha8Rng,
    ws: Workspace<f64>,
    /// Over the whole run: minibatch updates where the actor / critic gradient was clipped.
    actor_clipped: usize,
    critic_clipped: usize,
    /// Over the whole run: samples whose ratio left the clip range.
    ratio_clipped: f64,
}

/// The statistics of one iteration, as [`IterationLog`] reports them.
#[derive(Debug, Default)]
struct Stats {
    policy_loss: f64,
    value_loss: f64,
    entropy: f64,
    approx_kl: f64,
    clip_frac: f64,
}

/// Reorders per-unit data (`per` values a unit) between the scenario-major order of the
/// trainer's buffer (unit `s * len + t`) and time-major order (unit `t * scenarios + s`):
/// to time-major, or back with `back`.
fn time_major<T: Copy>(v: &[T], per: usize, scenarios: usize, len: usize, back: bool) -> Vec<T> {
    let mut out = Vec::with_capacity(v.len());
    if back {
        for s in 0..scenarios {
            for t in 0..len {
                let u = t * scenarios + s;
                out.extend_from_slice(&v[u * per..(u + 1) * per]);
            }
        }
    } else {
        for t in 0..len {
            for s in 0..scenarios {
                let u = s * len + t;
                out.extend_from_slice(&v[u * per..(u + 1) * per]);
            }
        }
    }
    out
}

/// A unit's data for the update.
struct Rollout {
    obs: Vec<f64>,
    adj: Vec<f64>,
    mask: Vec<u8>,
    actions: Vec<usize>,
    logp: Vec<f64>,
    advantages: Vec<f64>,
    targets: Vec<f64>,
}

const BETA: f64 = 0.99999;

/// Log-probabilities of the (masked) softmax of one column of logits, in f64.
fn log_softmax(z: &[f64], mask: Option<&[u8]>) -> Vec<f64> {
    let allowed = |c: usize| mask.is_none_or(|m| m[c] != 0);
    let max = (0..z.len())
        .filter(|&c| allowed(c))
        .map(|c| z[c])
        .fold(f64::NEG_INFINITY, f64::max);
    let lse = max
        + (0..z.len())
            .filter(|&c| allowed(c))
            .map(|c| (z[c] - max).exp())
            .sum::<f64>()
            .ln();
    (0..z.len())
        .map(|c| {
            if allowed(c) {
                z[c] - lse
            } else {
                f64::NEG_INFINITY
            }
        })
        .collect()
}

impl Reference {
    fn new(cfg: &TrainConfig, start: &[f32]) -> Self {
        let model = Model::new(ModelConfig {
            arch: cfg.arch,
            obs_dim: cfg.env.obs_dim(),
            n_agents: cfg.env.n_uavs,
            alpha: cfg.alpha,
            ..ModelConfig::default()
        })
        .unwrap();
        let n = model.n_params();
        Reference {
            params: start.iter().map(|&p| f64::from(p)).collect(),
            adam_m: vec![0.0; n],
            adam_v: vec![0.0; n],
            adam_t: 0,
            vn: [0.0; 3],
            env: VecEnv::new(cfg.env.clone(), cfg.seed).unwrap(),
            minibatch_rng: stream(cfg.seed, Stream::Minibatch),
            ws: Workspace::new(),
            actor_clipped: 0,
            critic_clipped: 0,
            ratio_clipped: 0.0,
            cfg: cfg.clone(),
            model,
        }
    }

    /// (mean, std) of the returns so far; (0, 1) before the first update.
    fn mean_std(&self) -> (f64, f64) {
        let [m, sq, d] = self.vn;
        if d == 0.0 {
            return (0.0, 1.0);
        }
        let d = d.max(1e-5);
        let mean = m / d;
        (mean, (sq / d - mean * mean).max(1e-2).sqrt())
    }

    /// Forward of `steps` units in f64: (logits column-major 17 x B, values).
    fn forward(&mut self, obs: &[f64], adj: &[f64], steps: usize) -> (Vec<f64>, Vec<f64>) {
        let out = self
            .model
            .forward(&self.params, &mut self.ws, obs, adj, steps);
        let b = out.values.len();
        let logits = (0..b)
            .flat_map(|j| (0..N_ACTIONS).map(move |k| (k, j)))
            .map(|(k, j)| out.logits[(k, j)])
            .collect();
        (logits, out.values.to_vec())
    }

    /// Replays one episode of every scenario with the trainer's `actions`, then GAE, the
    /// return statistics and the critic targets. The replay runs time-major (unit
    /// `t * scenarios + s`, all scenarios stepped together); the result is in the trainer's
    /// buffer order, scenario-major (unit `s * episode_length + t`), agent `i` of a unit at
    /// `unit * n + i`, since the minibatches shuffle units by that order.
    fn rollout(&mut self, trainer_actions: &[usize]) -> Rollout {
        let e = self.cfg.env.clone();
        let (n, s, len) = (e.n_uavs, e.scenarios, e.episode_length);
        let width = n * s;
        let actions = &time_major(trainer_actions, n, s, len, false)[..];
        let mut step = self.env.buffers();
        self.env.reset(None, &mut step).unwrap();
        let (mut obs, mut adj, mut mask) = (Vec::new(), Vec::new(), Vec::new());
        let (mut values, mut rewards, mut logp) = (Vec::new(), Vec::new(), Vec::new());
        let (mean, std) = self.mean_std();
        for t in 0..len {
            let o: Vec<f64> = step.obs.iter().map(|&x| f64::from(x)).collect();
            let a: Vec<f64> = step.adj.iter().map(|&x| f64::from(x)).collect();
            let (logits, v) = self.forward(&o, &a, s);
            for j in 0..width {
                let m = e
                    .action_mask
                    .is_on()
                    .then(|| &step.mask[j * N_ACTIONS..(j + 1) * N_ACTIONS]);
                let lp = log_softmax(&logits[j * N_ACTIONS..(j + 1) * N_ACTIONS], m);
                logp.push(lp[actions[t * width + j]]);
                // The critic predicts normalised returns: map them back before GAE.
                values.push(v[j] * std + mean);
            }
            obs.extend(o);
            adj.extend(a);
            mask.extend_from_slice(&step.mask);
            self.env
                .step(&actions[t * width..(t + 1) * width], &mut step)
                .unwrap();
            rewards.extend_from_slice(&step.rewards);
        }
        let o: Vec<f64> = step.obs.iter().map(|&x| f64::from(x)).collect();
        let a: Vec<f64> = step.adj.iter().map(|&x| f64::from(x)).collect();
        let (_, last) = self.forward(&o, &a, s);
        // GAE with the time-limit bootstrap, one agent of one scenario at a time.
        let (gamma, lambda) = (self.cfg.ppo.gamma, self.cfg.ppo.lambda);
        let mut advantages = vec![0.0; len * width];
        for k in 0..width {
            let mut next_v = last[k] * std + mean;
            let mut next_a = 0.0;
            for t in (0..len).rev() {
                let i = t * width + k;
                let delta = rewards[i] + gamma * next_v - values[i];
                next_a = delta + gamma * lambda * next_a;
                advantages[i] = next_a;
                next_v = values[i];
            }
        }
        let returns: Vec<f64> = advantages.iter().zip(&values).map(|(a, v)| a + v).collect();
        let k = returns.len() as f64;
        let m1 = returns.iter().sum::<f64>() / k;
        let m2 = returns.iter().map(|g| g * g).sum::<f64>() / k;
        let [m, sq, d] = self.vn;
        self.vn = [
            BETA * m + (1.0 - BETA) * m1,
            BETA * sq + (1.0 - BETA) * m2,
            BETA * d + (1.0 - BETA),
        ];
        let (mean, std) = self.mean_std();
        let targets: Vec<f64> = returns.iter().map(|g| (g - mean) / std).collect();
        let dim = e.obs_dim();
        let back = |v: &[f64], per: usize| time_major(v, per, s, len, true);
        Rollout {
            obs: back(&obs, n * dim),
            adj: back(&adj, n * n),
            mask: if mask.is_empty() {
                mask
            } else {
                time_major(&mask, n * N_ACTIONS, s, len, true)
            },
            actions: trainer_actions.to_vec(),
            logp: back(&logp, n),
            advantages: back(&advantages, n),
            targets: back(&targets, n),
        }
    }

    /// Epochs of shuffled minibatches of whole units, each one Adam step; the mean statistics.
    fn update(&mut self, r: &Rollout) -> Stats {
        let e = self.cfg.env.clone();
        let p = self.cfg.ppo.clone();
        let (n, dim) = (e.n_uavs, e.obs_dim());
        let units = e.episode_length * e.scenarios;
        let mut order: Vec<usize> = (0..units).collect();
        let mut sum = Stats::default();
        let mut updates = 0.0;
        for _ in 0..p.epochs {
            order.shuffle(&mut self.minibatch_rng);
            let mut start = 0;
            for m in 0..p.minibatches {
                let len = units / p.minibatches + usize::from(m < units % p.minibatches);
                let mb = &order[start..start + len];
                start += len;
                let st = self.minibatch(r, mb, n, dim);
                sum.policy_loss += st.policy_loss;
                sum.value_loss += st.value_loss;
                sum.entropy += st.entropy;
                sum.approx_kl += st.approx_kl;
                sum.clip_frac += st.clip_frac;
                updates += 1.0;
            }
        }
        Stats {
            policy_loss: sum.policy_loss / updates,
            value_loss: sum.value_loss / updates,
            entropy: sum.entropy / updates,
            approx_kl: sum.approx_kl / updates,
            clip_frac: sum.clip_frac / updates,
        }
    }

    fn minibatch(&mut self, r: &Rollout, units: &[usize], n: usize, dim: usize) -> Stats {
        let samples: Vec<usize> = units.iter().flat_map(|&u| u * n..(u + 1) * n).collect();
        let b = samples.len();
        let obs: Vec<f64> = samples
            .iter()
            .flat_map(|&j| r.obs[j * dim..(j + 1) * dim].iter().copied())
            .collect();
        let adj: Vec<f64> = units
            .iter()
            .flat_map(|&u| r.adj[u * n * n..(u + 1) * n * n].iter().copied())
            .collect();
        // Advantages standardised over the minibatch, with the unbiased standard deviation.
        let raw: Vec<f64> = samples.iter().map(|&j| r.advantages[j]).collect();
        let mean = raw.iter().sum::<f64>() / b as f64;
        let var = raw.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / (b - 1) as f64;
        let adv: Vec<f64> = raw
            .iter()
            .map(|a| (a - mean) / (var.sqrt() + 1e-8))
            .collect();

        let (logits, values) = self.forward(&obs, &adj, units.len());
        let (eps, c) = (self.cfg.ppo.clip_eps, self.cfg.ppo.entropy_coef);
        let mut st = Stats::default();
        let mut dlogits = vec![0.0; N_ACTIONS * b];
        let mut dvalues = vec![0.0; b];
        for (k, &j) in samples.iter().enumerate() {
            let m = self
                .cfg
                .env
                .action_mask
                .is_on()
                .then(|| &r.mask[j * N_ACTIONS..(j + 1) * N_ACTIONS]);
            let lp = log_softmax(&logits[k * N_ACTIONS..(k + 1) * N_ACTIONS], m);
            let allowed: Vec<usize> = (0..N_ACTIONS).filter(|&a| lp[a].is_finite()).collect();
            let h: f64 = -allowed.iter().map(|&a| lp[a].exp() * lp[a]).sum::<f64>();
            let a = r.actions[j];
            let ratio = (lp[a] - r.logp[j]).exp();
            let clipped = ratio.clamp(1.0 - eps, 1.0 + eps);
            let (s1, s2) = (ratio * adv[k], clipped * adv[k]);
            st.policy_loss -= s1.min(s2);
            st.entropy += h;
            st.approx_kl += ratio - 1.0 - (lp[a] - r.logp[j]);
            st.clip_frac += f64::from(u8::from((ratio - 1.0).abs() > eps));
            // d(-min(s1, s2))/d logp_a: -ratio A where the unclipped term is the minimum.
            let g = if s1 <= s2 { -s1 } else { 0.0 } / b as f64;
            for &q in &allowed {
                let pq = lp[q].exp();
                let onehot = f64::from(u8::from(q == a));
                // d(-c H)/dz_q = c p_q (log p_q + H).
                dlogits[k * N_ACTIONS + q] = g * (onehot - pq) + c * pq * (lp[q] + h) / b as f64;
            }
            let err = values[k] - r.targets[j];
            st.value_loss += 0.5 * err * err;
            dvalues[k] = err / b as f64;
        }
        self.ratio_clipped += st.clip_frac;
        for x in [
            &mut st.policy_loss,
            &mut st.entropy,
            &mut st.approx_kl,
            &mut st.clip_frac,
            &mut st.value_loss,
        ] {
            *x /= b as f64;
        }

        let np = self.model.n_params();
        let (mut ga, mut gc) = (vec![0.0; np], vec![0.0; np]);
        let dl = faer::MatRef::from_column_major_slice(&dlogits, N_ACTIONS, b);
        self.model.backward(
            &self.params,
            &mut self.ws,
            dl,
            &dvalues,
            SharedReach::BOTH,
            &mut ga,
            &mut gc,
        );
        // Each branch is clipped over the tensors it updates; the routing decides who owns
        // the shared backbone.
        let routing = self.cfg.routing;
        let actor_shared = routing != Routing::Critic;
        let critic_shared = routing != Routing::Actor;
        let tensors = self.model.layout().tensors().to_vec();
        let clip = |g: &mut Vec<f64>, own: Owner, shared: bool| -> bool {
            let mine = |o: Owner| o == own || (shared && o == Owner::Shared);
            let norm = tensors
                .iter()
                .filter(|t| mine(t.owner))
                .flat_map(|t| g[t.range()].iter())
                .map(|x| x * x)
                .sum::<f64>()
                .sqrt();
            let coef = self.cfg.ppo.max_grad_norm / (norm + 1e-6);
            for t in tensors.iter().filter(|t| mine(t.owner)) {
                for x in &mut g[t.range()] {
                    *x *= coef.min(1.0);
                }
            }
            coef < 1.0
        };
        self.actor_clipped += usize::from(clip(&mut ga, Owner::Actor, actor_shared));
        self.critic_clipped += usize::from(clip(&mut gc, Owner::Critic, critic_shared));
        let mut grad = vec![0.0; np];
        for t in &tensors {
            for i in t.range() {
                grad[i] = match t.owner {
                    Owner::Actor => ga[i],
                    Owner::Critic => gc[i],
                    Owner::Shared => {
                        f64::from(u8::from(actor_shared)) * ga[i]
                            + f64::from(u8::from(critic_shared)) * gc[i]
                    }
                };
            }
        }
        // Adam with bias correction.
        let a = self.cfg.ppo.adam;
        self.adam_t += 1;
        let (bc1, bc2) = (
            1.0 - a.beta1.powi(self.adam_t),
            1.0 - a.beta2.powi(self.adam_t),
        );
        for i in 0..np {
            let g = grad[i];
            self.adam_m[i] = a.beta1 * self.adam_m[i] + (1.0 - a.beta1) * g;
            self.adam_v[i] = a.beta2 * self.adam_v[i] + (1.0 - a.beta2) * g * g;
            let m_hat = self.adam_m[i] / bc1;
            let v_hat = self.adam_v[i] / bc2;
            self.params[i] -= a.lr * m_hat / (v_hat.sqrt() + a.eps);
        }
        st
    }
}

/// Runs the trainer and the reference side by side for two iterations and compares the
/// parameters and the logged statistics after each.
fn compare(cfg: TrainConfig) -> Reference {
    let mut trainer = Trainer::new(cfg.clone()).unwrap();
    let mut reference = Reference::new(&cfg, trainer.params());
    let lr = cfg.ppo.adam.lr;
    for it in 1..=2 {
        let log: IterationLog = trainer.iterate().unwrap();
        let r = reference.rollout(&trainer.rollout().actions);
        let st = reference.update(&r);
        let got = trainer.params();
        let (mut worst, mut at) = (0.0f64, 0);
        for (i, (&p, &q)) in got.iter().zip(&reference.params).enumerate() {
            let d = (f64::from(p) - q).abs();
            if d > worst {
                (worst, at) = (d, i);
            }
        }
        let tensor = reference
            .model
            .layout()
            .tensors()
            .iter()
            .find(|t| t.range().contains(&at))
            .map_or("?", |t| t.name.as_str())
            .to_string();
        assert!(
            worst <= 0.01 * lr,
            "{:?} iteration {it}: parameter {at} ({tensor}) is {} lr from the reference",
            cfg.routing,
            worst / lr
        );
        for (name, a, b) in [
            ("policy_loss", log.policy_loss, st.policy_loss),
            ("value_loss", log.value_loss, st.value_loss),
            ("entropy", log.entropy, st.entropy),
            ("approx_kl", log.approx_kl, st.approx_kl),
            ("clip_frac", log.clip_frac, st.clip_frac),
        ] {
            assert!(
                (a - b).abs() <= 1e-4 * b.abs().max(1e-2),
                "{:?} iteration {it}: {name} {a} vs reference {b}",
                cfg.routing
            );
        }
        eprintln!(
            "{:?} iteration {it}: max parameter difference {:.2e} lr; policy_loss {:.2e} \
             relative; clip_frac {}",
            cfg.routing,
            worst / lr,
            (log.policy_loss - st.policy_loss).abs() / st.policy_loss.abs(),
            st.clip_frac
        );
    }
    reference
}

#[test]
fn two_trainer_iterations_match_an_f64_reference_critic_routing() {
    let cfg = config(Routing::Critic, false);
    let start: Vec<f64> = Trainer::new(cfg.clone())
        .unwrap()
        .params()
        .iter()
        .map(|&p| f64::from(p))
        .collect();
    let r = compare(cfg);
    // The configuration exercises what it must: both branches' norm clips bind, the
    // surrogate clip binds, and the parameters moved by far more than the tolerance.
    assert!(
        r.actor_clipped > 0 && r.critic_clipped > 0 && r.ratio_clipped > 0.0,
        "{} {} {}",
        r.actor_clipped,
        r.critic_clipped,
        r.ratio_clipped
    );
    let moved = start
        .iter()
        .zip(&r.params)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(moved > 5.0 * 3e-3, "moved {moved}");
}

#[test]
fn two_trainer_iterations_match_an_f64_reference_both_routing_masked() {
    let r = compare(config(Routing::Both, true));
    assert!(r.actor_clipped > 0 && r.critic_clipped > 0 && r.ratio_clipped > 0.0);
}
