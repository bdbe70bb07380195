//! Policies behind one trait (docs/scenario.md §5): the baselines `random`, `hover` and
//! `heuristic`; the learned policy implements the same trait. [`evaluate`] runs any of them on
//! seeded episodes.

mod heuristic;

pub use heuristic::{Heuristic, HeuristicParams, HeuristicPrior};

use crate::env::{
    EnvConfig, EpisodeMetrics, MaskScratch, N_ACTIONS, Scenario, StepInfo, nearest_allowed,
};
use crate::error::Result;
use crate::rng::{self, Stream};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;

/// Chooses one action per UAV from the scenario's current state and observations.
pub trait Policy {
    /// Writes one action in `0..17` per UAV. `obs` holds the scenario's observations as
    /// [`Scenario::write_observations`] wrote them for the current state.
    fn act(&mut self, scenario: &Scenario, obs: &[f32], actions: &mut [usize]);
}

/// Uniform over the 17 actions, from the `Actions` stream of the seed.
#[derive(Debug, Clone)]
pub struct Random {
    rng: ChaCha8Rng,
}

impl Random {
    /// A random policy drawing from stream `Actions` of `seed`.
    pub fn new(seed: u64) -> Self {
        Random {
            rng: rng::stream(seed, Stream::Actions),
        }
    }
}

impl Policy for Random {
    fn act(&mut self, _: &Scenario, _: &[f32], actions: &mut [usize]) {
        actions
            .iter_mut()
            .for_each(|a| *a = self.rng.random_range(0..N_ACTIONS));
    }
}

/// Always action 0: with the paper's reward a strong local optimum (docs/scenario.md §1.4).
#[derive(Debug, Clone, Copy, Default)]
pub struct Hover;

impl Policy for Hover {
    fn act(&mut self, _: &Scenario, _: &[f32], actions: &mut [usize]) {
        actions.iter_mut().for_each(|a| *a = 0);
    }
}

/// Another policy held to the scenario's action mask (docs/scenario.md §1.5): each action the
/// mask removes becomes the allowed action nearest to it ([`nearest_allowed`]), the rule the
/// warm start labels with. With the mask off it acts as the inner policy. This puts a baseline
/// under the same safety layer as a masked learned policy, so that the two compare on what
/// the mask lets them do (`report` evaluates `heuristic masked` beside a masked sweep).
#[derive(Debug, Clone)]
pub struct Masked<P> {
    inner: P,
    scratch: MaskScratch,
    mask: Vec<u8>,
    removed: usize,
    decisions: usize,
}

impl<P: Policy> Masked<P> {
    /// `inner`, held to the mask.
    pub fn new(inner: P) -> Self {
        Masked {
            inner,
            scratch: MaskScratch::default(),
            mask: Vec::new(),
            removed: 0,
            decisions: 0,
        }
    }

    /// The share of decisions whose action the mask removed (the deterministic counterpart of
    /// the mask-hit rate); `None` before any masked decision.
    pub fn mask_hit(&self) -> Option<f64> {
        (self.decisions > 0).then(|| self.removed as f64 / self.decisions as f64)
    }
}

impl<P: Policy> Policy for Masked<P> {
    fn act(&mut self, scenario: &Scenario, obs: &[f32], actions: &mut [usize]) {
        self.inner.act(scenario, obs, actions);
        let cfg = scenario.config();
        if !cfg.action_mask.is_on() {
            return;
        }
        self.mask.resize(actions.len() * N_ACTIONS, 0);
        scenario.write_action_mask(&mut self.scratch, &mut self.mask);
        for (a, m) in actions.iter_mut().zip(self.mask.chunks_exact(N_ACTIONS)) {
            let allowed = nearest_allowed(cfg, *a, m);
            self.removed += usize::from(allowed != *a);
            self.decisions += 1;
            *a = allowed;
        }
    }
}

/// The baselines by name, for the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Baseline {
    /// [`Random`].
    Random,
    /// [`Hover`].
    Hover,
    /// [`Heuristic`].
    Heuristic,
}

impl Baseline {
    /// The policy as written, seeded from `seed` where it samples; it ignores the action mask
    /// (`report` evaluates it as the unmasked reference). To run a baseline in a scenario, use
    /// [`Baseline::policy_in`].
    pub fn policy(self, seed: u64) -> Box<dyn Policy> {
        match self {
            Baseline::Random => Box::new(Random::new(seed)),
            Baseline::Hover => Box::new(Hover),
            Baseline::Heuristic => Box::new(Heuristic::default()),
        }
    }

    /// The policy as it acts in scenarios of `cfg`: held to the action mask ([`Masked`]) when
    /// `cfg` has it on, else [`Baseline::policy`]. `rollout` and `eval` run baselines this way,
    /// so that the mask means the same for every policy they run.
    pub fn policy_in(self, cfg: &EnvConfig, seed: u64) -> Box<dyn Policy> {
        if !cfg.action_mask.is_on() {
            return self.policy(seed);
        }
        match self {
            Baseline::Random => Box::new(Masked::new(Random::new(seed))),
            Baseline::Hover => Box::new(Masked::new(Hover)),
            Baseline::Heuristic => Box::new(Masked::new(Heuristic::default())),
        }
    }
}

// Report order.
crate::named!(Baseline, "policy", "policy", [
    Heuristic => "heuristic",
    Hover => "hover",
    Random => "random",
]);

/// What [`evaluate`] shows an observer after every step of every episode.
pub struct StepView<'a> {
    /// Episode number, from 0.
    pub episode: usize,
    /// The scenario after the step.
    pub scenario: &'a Scenario,
    /// The observations the actions were chosen from (the state before the step).
    pub observations: &'a [f32],
    /// The actions taken.
    pub actions: &'a [usize],
    /// The rewards received.
    pub rewards: &'a [f64],
    /// The step's info.
    pub info: &'a StepInfo,
}

/// Runs `episodes` episodes of one scenario whose placements come from stream `Scenario(0)` of
/// `seed`, so that every policy evaluated with the same seed meets the same maps. `on_start`
/// sees each episode's initial state and `on_step` each step (for traces and progress).
pub fn evaluate(
    cfg: &EnvConfig,
    seed: u64,
    episodes: usize,
    policy: &mut dyn Policy,
    on_start: impl FnMut(usize, &Scenario),
    on_step: impl FnMut(StepView<'_>),
) -> Result<Vec<EpisodeMetrics>> {
    let mut sc = Scenario::seeded(cfg.clone(), seed)?;
    evaluate_in(&mut sc, episodes, policy, on_start, on_step)
}

/// [`evaluate`] in a scenario the caller built (e.g. with
/// [`Scenario::set_cost_tracking`] on): `episodes` episodes from its placement stream as it is.
pub fn evaluate_in(
    sc: &mut Scenario,
    episodes: usize,
    policy: &mut dyn Policy,
    mut on_start: impl FnMut(usize, &Scenario),
    mut on_step: impl FnMut(StepView<'_>),
) -> Result<Vec<EpisodeMetrics>> {
    let cfg = sc.config().clone();
    let n = cfg.n_uavs;
    let mut obs = vec![0.0f32; n * cfg.obs_dim()];
    let (mut actions, mut rewards) = (vec![0usize; n], vec![0.0f64; n]);
    let mut out = Vec::with_capacity(episodes);
    for episode in 0..episodes {
        sc.reset()?;
        on_start(episode, sc);
        loop {
            sc.write_observations(&mut obs);
            policy.act(sc, &obs, &mut actions);
            let info = sc.step(&actions, &mut rewards)?;
            on_step(StepView {
                episode,
                scenario: sc,
                observations: &obs,
                actions: &actions,
                rewards: &rewards,
                info: &info,
            });
            if info.truncated {
                break;
            }
        }
        out.push(sc.episode_metrics());
    }
    Ok(out)
}
