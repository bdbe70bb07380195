//! The trained actor as a [`Policy`]: actions sampled from its categorical head.

use super::rollout::{add_prior, unit_adjacency};
use super::trainer::{initial_params, model_for};
use super::{Checkpoint, TrainConfig};
use crate::env::{DENSE_MAX_UAVS, MaskScratch, N_ACTIONS, Neighbors, Scenario};
use crate::error::{Error, Result};
use crate::nn::{Model, Workspace, greedy as greedy_actions, masked_mass, sample};
use crate::policy::{HeuristicPrior, Policy};
use crate::rng::{self, Stream};
use faer::MatRef;
use rand_chacha::ChaCha8Rng;

/// How a [`Learned`] policy acts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Acting {
    /// The most probable action instead of a sample.
    pub greedy: bool,
    /// The raw network: no action mask even if the scenario has one (see
    /// [`crate::env::EnvConfig::action_mask`]).
    pub no_mask: bool,
}

/// A trained (or freshly initialised) network acting through its actor branch, sampling from
/// the `Actions` stream of the evaluation seed (or greedily), under the scenario's action mask
/// when it has one.
pub struct Learned {
    net: Net,
    rng: ChaCha8Rng,
    logp: Vec<f32>,
    acting: Acting,
    mask: Vec<u8>,
    scratch: MaskScratch,
    all: Vec<usize>,
    masked: MaskHits,
}

/// What computes a [`Learned`] policy's logits, apart from what samples from them.
struct Net {
    model: Model,
    params: Vec<f32>,
    ws: Workspace<f32>,
    /// The adjacency as training saw it: dense up to `DENSE_MAX_UAVS` UAVs, else `lists`.
    adj: Vec<f32>,
    lists: Neighbors,
    /// A residual policy's prior (docs/scenario.md §3.3), its term of the logits, and the
    /// logits it shifts.
    prior: Option<HeuristicPrior>,
    prior_terms: Vec<f32>,
    logits: Vec<f32>,
}

impl Net {
    /// The logits in `scenario`'s current state, one column per UAV: the network's, plus the
    /// prior's term for a residual policy.
    fn logits_in(&mut self, scenario: &Scenario, obs: &[f32]) -> MatRef<'_, f32> {
        if self.adj.is_empty() {
            self.lists.clear();
            scenario.graph().append_lists(&mut self.lists);
        } else {
            scenario.graph().write_adjacency(&mut self.adj);
        }
        let n = self.model.config().n_agents;
        let adj = unit_adjacency(&self.adj, &self.lists, n, 0..1);
        let out = self.model.forward(&self.params, &mut self.ws, obs, adj, 1);
        match self.prior.as_mut() {
            Some(p) => {
                p.write(scenario, &mut self.prior_terms);
                add_prior(out.logits, &self.prior_terms, &mut self.logits)
            }
            None => out.logits,
        }
    }

    /// The network's logits for `steps` steps of observations and adjacency given directly,
    /// checked as [`Learned::act_on`] describes; `slots` is the caller's output length, which
    /// must be `steps n` times `per_sample`.
    fn logits_on(
        &mut self,
        obs: &[f32],
        adj: &[f32],
        steps: usize,
        slots: usize,
        per_sample: usize,
    ) -> Result<Option<MatRef<'_, f32>>> {
        let c = self.model.config();
        let (n, d) = (c.n_agents, c.obs_dim);
        let b = steps.saturating_mul(n);
        if obs.len() != b.saturating_mul(d)
            || adj.len() != b.saturating_mul(n)
            || slots != b.saturating_mul(per_sample)
        {
            return Err(Error::Usage(format!(
                "{steps} steps of {n} agents need {} observation values, {} adjacency values \
                 and {} output slots, got {}, {} and {slots}",
                b.saturating_mul(d),
                b.saturating_mul(n),
                b.saturating_mul(per_sample),
                obs.len(),
                adj.len(),
            )));
        }
        if self.prior.is_some() {
            return Err(Error::Usage(
                "this policy refines the heuristic (warm_start = residual): its prior needs the \
                 scenario's state, not observations alone; act through a scenario"
                    .into(),
            ));
        }
        if steps == 0 {
            return Ok(None);
        }
        let out = self
            .model
            .forward(&self.params, &mut self.ws, obs, adj, steps);
        Ok(Some(out.logits))
    }
}

/// `logits` (one column per sample) sample-major into `out`, 17 per sample.
fn write_sample_major(logits: MatRef<'_, f32>, out: &mut [f32]) {
    for (j, row) in out.chunks_exact_mut(N_ACTIONS).enumerate() {
        for (a, o) in row.iter_mut().enumerate() {
            *o = logits[(a, j)];
        }
    }
}

/// What the action mask took from a [`Learned`] policy's decisions under it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct MaskHits {
    /// Sampling: the probability mass removed; greedy: decisions whose unmasked choice was
    /// masked. Summed.
    removed: f64,
    /// Decisions taken under the mask.
    decisions: u64,
}

impl Learned {
    /// The policy of a checkpoint, sampling with stream `Actions` of `seed`.
    pub fn from_checkpoint(ck: &Checkpoint, seed: u64) -> Result<Self> {
        Ok(Self::new(
            ck.model()?,
            ck.params.clone(),
            seed,
            ck.config.warm_start.prior(),
        ))
    }

    /// The untrained policy of a configuration (its initial parameters, as training starts).
    pub fn initial(cfg: &TrainConfig, seed: u64) -> Result<Self> {
        let model = model_for(cfg)?;
        let params = initial_params(cfg, &model);
        Ok(Self::new(
            model,
            params.values,
            seed,
            cfg.warm_start.prior(),
        ))
    }

    /// The mask-hit rate of the decisions taken so far under the scenario's action mask: when
    /// sampling, the mean probability mass the mask removed (the expected share of moves it
    /// prevented, as in `metrics.csv`, docs/scenario.md §1.5); when greedy, the share of
    /// decisions whose unmasked most probable action was masked. `None` if no decision was
    /// masked (mask off or [`Acting::no_mask`]).
    pub fn mask_hit(&self) -> Option<f64> {
        let m = self.masked;
        (m.decisions > 0).then(|| m.removed / m.decisions as f64)
    }

    /// Acts as `acting` says.
    pub fn with(mut self, acting: Acting) -> Self {
        self.acting = acting;
        self
    }

    /// Acts as `acting` says from now on.
    pub fn set_acting(&mut self, acting: Acting) {
        self.acting = acting;
    }

    /// Actions for `steps` time steps of observations and adjacency given directly, laid out
    /// as in [`crate::env::VecStep`] (sample-major `obs`, one row-major `n x n` matrix per
    /// step in `adj`), for callers that hold observations rather than a [`Scenario`], such as
    /// the Python bindings (where `steps` may count parallel scenarios instead). It samples
    /// from the policy's stream exactly as [`Policy::act`] does; with `greedy` it takes each
    /// agent's most likely action (ties to the lowest index) and draws nothing. With `mask`
    /// (17 entries per sample, nonzero where allowed, as [`crate::env::VecStep::mask`]) it
    /// acts on the masked distribution, as [`Policy::act`] does under the scenario's mask.
    /// Slices of the wrong length, or a mask that allows no action of some sample, are an
    /// [`Error::Usage`] naming the problem, and nothing is drawn.
    pub fn act_on(
        &mut self,
        obs: &[f32],
        adj: &[f32],
        steps: usize,
        mask: Option<&[u8]>,
        greedy: bool,
        actions: &mut [usize],
    ) -> Result<()> {
        if let Some(m) = mask {
            let b = actions.len();
            if m.len() != b.saturating_mul(N_ACTIONS) {
                return Err(Error::Usage(format!(
                    "a mask of {b} samples needs {} entries, got {}",
                    b.saturating_mul(N_ACTIONS),
                    m.len()
                )));
            }
            if let Some(k) = m
                .chunks_exact(N_ACTIONS)
                .position(|r| r.iter().all(|&x| x == 0))
            {
                return Err(Error::Usage(format!(
                    "the mask allows no action of sample {k}"
                )));
            }
        }
        let Some(logits) = self.net.logits_on(obs, adj, steps, actions.len(), 1)? else {
            return Ok(());
        };
        if greedy {
            greedy_actions(logits, mask, actions);
        } else {
            self.logp.resize(actions.len(), 0.0);
            sample(logits, mask, &mut self.rng, actions, &mut self.logp);
        }
        Ok(())
    }

    /// The network's logits for observations and adjacency given directly (laid out as for
    /// [`Learned::act_on`], checked the same way), sample-major into `out`: 17 per sample,
    /// `out[k * 17 + a]`. Draws nothing; [`Learned::act_on`] samples their softmax.
    pub fn logits_on(
        &mut self,
        obs: &[f32],
        adj: &[f32],
        steps: usize,
        out: &mut [f32],
    ) -> Result<()> {
        if let Some(logits) = self.net.logits_on(obs, adj, steps, out.len(), N_ACTIONS)? {
            write_sample_major(logits, out);
        }
        Ok(())
    }

    /// The logits the policy acts on in `scenario`'s current state, sample-major into `out`
    /// (`n_uavs x 17`): the network's, plus a residual policy's prior, and
    /// `f32::NEG_INFINITY` at every action the scenario's action mask removes (unless acting
    /// with [`Acting::no_mask`]). [`Policy::act`] samples their softmax, or takes their
    /// argmax when greedy. Draws nothing. An `out` of another length is an [`Error::Usage`].
    pub fn write_logits(
        &mut self,
        scenario: &Scenario,
        obs: &[f32],
        out: &mut [f32],
    ) -> Result<()> {
        let want = self.net.model.config().n_agents * N_ACTIONS;
        if out.len() != want || scenario.config().n_uavs * N_ACTIONS != want {
            return Err(Error::Usage(format!(
                "logits of {} UAVs in a scenario of {} need {want} slots, got {}",
                want / N_ACTIONS,
                scenario.config().n_uavs,
                out.len()
            )));
        }
        let logits = self.net.logits_in(scenario, obs);
        write_sample_major(logits, out);
        if scenario.config().action_mask.is_on() && !self.acting.no_mask {
            scenario.write_action_mask(&mut self.scratch, &mut self.mask);
            for (o, &m) in out.iter_mut().zip(&self.mask) {
                if m == 0 {
                    *o = f32::NEG_INFINITY;
                }
            }
        }
        Ok(())
    }

    fn new(model: Model, params: Vec<f32>, seed: u64, prior: Option<HeuristicPrior>) -> Self {
        let n = model.config().n_agents;
        Learned {
            net: Net {
                model,
                params,
                ws: Workspace::new(),
                adj: vec![0.0; if n <= DENSE_MAX_UAVS { n * n } else { 0 }],
                lists: Neighbors::default(),
                prior,
                prior_terms: vec![0.0; n * N_ACTIONS],
                logits: Vec::new(),
            },
            rng: rng::stream(seed, Stream::Actions),
            logp: vec![0.0; n],
            acting: Acting::default(),
            mask: vec![1; n * N_ACTIONS],
            scratch: MaskScratch::default(),
            all: vec![0; n],
            masked: MaskHits::default(),
        }
    }
}

impl Policy for Learned {
    fn act(&mut self, scenario: &Scenario, obs: &[f32], actions: &mut [usize]) {
        let masked = scenario.config().action_mask.is_on() && !self.acting.no_mask;
        if masked {
            scenario.write_action_mask(&mut self.scratch, &mut self.mask);
        }
        let mask = masked.then_some(&self.mask[..]);
        let logits = self.net.logits_in(scenario, obs);
        if self.acting.greedy {
            greedy_actions(logits, mask, actions);
        } else {
            sample(logits, mask, &mut self.rng, actions, &mut self.logp);
        }
        if let Some(m) = mask {
            self.masked.decisions += actions.len() as u64;
            self.masked.removed += if self.acting.greedy {
                greedy_actions(logits, None, &mut self.all);
                let k = N_ACTIONS;
                self.all
                    .iter()
                    .enumerate()
                    .filter(|&(j, &a)| m[j * k + a] == 0)
                    .count() as f64
            } else {
                masked_mass(logits, mask)
            };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{EnvConfig, N_ACTIONS};

    #[test]
    fn act_on_samples_as_act_does_and_greedy_takes_the_first_largest_logit() {
        let cfg = TrainConfig::default();
        let (n, d) = (cfg.env.n_uavs, cfg.env.obs_dim());
        let mut by_scenario = Learned::initial(&cfg, 3).unwrap();
        let mut by_slices = Learned::initial(&cfg, 3).unwrap();
        let env = EnvConfig {
            episode_length: 6,
            ..cfg.env.clone()
        };
        let mut sc = Scenario::new(env, rng::stream(3, Stream::Scenario(0))).unwrap();
        sc.reset().unwrap();
        let (mut obs, mut adj) = (vec![0.0; n * d], vec![0.0; n * n]);
        let (mut want, mut got, mut rewards) = (vec![0; n], vec![0; n], vec![0.0; n]);
        for _ in 0..6 {
            sc.write_observations(&mut obs);
            sc.graph().write_adjacency(&mut adj);
            by_scenario.act(&sc, &obs, &mut want);
            by_slices
                .act_on(&obs, &adj, 1, None, false, &mut got)
                .unwrap();
            assert_eq!(want, got);
            // Greedy draws nothing, so the two streams stay in step.
            by_slices
                .act_on(&obs, &adj, 1, None, true, &mut got)
                .unwrap();
            let Net {
                model, params, ws, ..
            } = &mut by_scenario.net;
            let logits = model.forward(params, ws, &obs, &adj, 1).logits;
            for (j, &a) in got.iter().enumerate() {
                let first_max = (0..N_ACTIONS)
                    .find(|&k| (0..N_ACTIONS).all(|l| logits[(l, j)] <= logits[(k, j)]))
                    .unwrap();
                assert_eq!(a, first_max);
            }
            sc.step(&want, &mut rewards).unwrap();
        }
        // Wrong lengths are errors that draw nothing.
        let e = by_slices
            .act_on(&obs[1..], &adj, 1, None, false, &mut got)
            .unwrap_err();
        assert!(matches!(e, Error::Usage(_)), "{e}");
        assert!(
            by_slices
                .act_on(&obs, &adj, 2, None, false, &mut got)
                .is_err()
        );
        by_scenario.act(&sc, &obs, &mut want);
        by_slices
            .act_on(&obs, &adj, 1, None, false, &mut got)
            .unwrap();
        assert_eq!(want, got);
    }

    #[test]
    fn write_logits_are_what_act_draws_from_prior_and_mask_included() {
        use crate::env::ActionMask;
        use crate::ppo::WarmStart;
        let mut cfg = TrainConfig::default();
        cfg.env.episode_length = 8;
        let (n, d) = (cfg.env.n_uavs, cfg.env.obs_dim());
        let (mut obs, mut adj) = (vec![0.0; n * d], vec![0.0; n * n]);
        let (mut logits, mut direct) = (vec![0.0; n * N_ACTIONS], vec![0.0; n * N_ACTIONS]);
        let (mut greedy, mut rewards) = (vec![0; n], vec![0.0; n]);
        for (mask, warm) in [
            (ActionMask::Off, WarmStart::Off),
            (ActionMask::V2, WarmStart::RESIDUAL),
        ] {
            cfg.env.action_mask = mask;
            cfg.warm_start = warm;
            let mut policy = Learned::initial(&cfg, 5).unwrap().with(Acting {
                greedy: true,
                no_mask: false,
            });
            let mut sc =
                Scenario::new(cfg.env.clone(), rng::stream(5, Stream::Scenario(0))).unwrap();
            sc.reset().unwrap();
            let mut allowed = vec![0u8; n * N_ACTIONS];
            let mut scratch = MaskScratch::default();
            for _ in 0..8 {
                sc.write_observations(&mut obs);
                sc.graph().write_adjacency(&mut adj);
                policy.write_logits(&sc, &obs, &mut logits).unwrap();
                policy.act(&sc, &obs, &mut greedy);
                for (j, row) in logits.chunks_exact(N_ACTIONS).enumerate() {
                    let best = (0..N_ACTIONS).find(|&a| row.iter().all(|&l| l <= row[a]));
                    assert_eq!(Some(greedy[j]), best);
                }
                if mask.is_on() {
                    sc.write_action_mask(&mut scratch, &mut allowed);
                    for (&l, &m) in logits.iter().zip(&allowed) {
                        assert_eq!(l == f32::NEG_INFINITY, m == 0);
                    }
                } else {
                    policy.logits_on(&obs, &adj, 1, &mut direct).unwrap();
                    assert_eq!(logits, direct);
                }
                sc.step(&greedy, &mut rewards).unwrap();
            }
            assert!(policy.write_logits(&sc, &obs, &mut logits[1..]).is_err());
            let residual = policy.logits_on(&obs, &adj, 1, &mut direct);
            assert_eq!(residual.is_err(), warm != WarmStart::Off);
        }
    }

    #[test]
    fn act_on_with_the_scenarios_mask_samples_as_act_does_under_it() {
        use crate::env::ActionMask;
        let mut cfg = TrainConfig::default();
        cfg.env.action_mask = ActionMask::On;
        cfg.env.episode_length = 10;
        let (n, d) = (cfg.env.n_uavs, cfg.env.obs_dim());
        let mut by_scenario = Learned::initial(&cfg, 4).unwrap();
        let mut by_slices = Learned::initial(&cfg, 4).unwrap();
        let mut sc = Scenario::new(cfg.env.clone(), rng::stream(4, Stream::Scenario(0))).unwrap();
        sc.reset().unwrap();
        let (mut obs, mut adj) = (vec![0.0; n * d], vec![0.0; n * n]);
        let mut mask = vec![0u8; n * N_ACTIONS];
        let mut scratch = MaskScratch::default();
        let (mut want, mut got, mut rewards) = (vec![0; n], vec![0; n], vec![0.0; n]);
        let mut restricted = 0;
        for _ in 0..10 {
            sc.write_observations(&mut obs);
            sc.graph().write_adjacency(&mut adj);
            sc.write_action_mask(&mut scratch, &mut mask);
            restricted += mask.iter().filter(|&&m| m == 0).count();
            by_scenario.act(&sc, &obs, &mut want);
            by_slices
                .act_on(&obs, &adj, 1, Some(&mask), false, &mut got)
                .unwrap();
            assert_eq!(want, got);
            sc.step(&want, &mut rewards).unwrap();
        }
        assert!(
            restricted > 0,
            "the mask removed nothing: the test shows nothing"
        );
        mask[3 * N_ACTIONS..4 * N_ACTIONS].fill(0);
        let e = by_slices.act_on(&obs, &adj, 1, Some(&mask), false, &mut got);
        assert!(matches!(e, Err(Error::Usage(m)) if m.contains("sample 3")));
        assert!(
            by_slices
                .act_on(&obs, &adj, 1, Some(&mask[1..]), false, &mut got)
                .is_err()
        );
    }
}
