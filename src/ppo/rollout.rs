//! Collecting experience (Algorithm 1, "collect trajectories"): one episode in every parallel
//! scenario. Each scenario is stepped on its own: a forward of its `n` agents per step, actions
//! from its own sampling stream, observations written by the environment straight into the
//! rollout buffer. The scenarios share nothing, so they run on any number of threads with the
//! same bits (docs/scenario.md §4).

use super::ValueNorm;
use super::warm::{Labeler, Teacher};
use crate::env::{DENSE_MAX_UAVS, EpisodeMetrics, MaskScratch, Neighbors, Scenario, VecEnv};
use crate::error::Result;
use crate::nn::{Adjacency, Model, N_ACTIONS, Params, Workspace, masked_mass, one_hot_id, sample};
use crate::policy::HeuristicPrior;
use faer::MatRef;
use rand_chacha::ChaCha8Rng;

/// The rollout buffer of one iteration. The time steps of all scenarios are "units" of `n`
/// agents, numbered scenario-major, `u = s * steps + t`; agent `i` of unit `u` is sample
/// `u * n + i`, so a unit's observations, adjacency, actions, ... are contiguous, and so is
/// each scenario's whole episode.
#[derive(Debug, Clone, Default)]
pub struct RolloutBuffer {
    /// Observations, `obs_dim` per sample.
    pub obs: Vec<f32>,
    /// Where the model takes the id one-hot as ids ([`Model::id_rows`] above 0) and every
    /// sample's id block is one-hot: the row of each sample's 1 in it, which lets the update
    /// copy the observations without that block ([`Model::obs_input_ids`]); empty otherwise.
    pub ids: Vec<u32>,
    /// Adjacency, `n * n` per unit, for swarms of up to [`crate::env::DENSE_MAX_UAVS`] UAVs;
    /// empty otherwise.
    pub adj: Vec<f32>,
    /// Otherwise the neighbour lists, one row per sample in sample order (empty when `adj` is
    /// dense).
    pub nbrs: Neighbors,
    /// Each scenario's lists of the episode, before they are joined into `nbrs`.
    parts: Vec<Neighbors>,
    /// With the action mask on: the allowed actions, 17 per sample; empty otherwise.
    pub mask: Vec<u8>,
    /// For a residual policy (docs/scenario.md §3.3): the prior's term `beta log pi_h` of the
    /// policy's logits, 17 per sample, so that the update adds it without recomputing the
    /// heuristic; empty otherwise.
    pub prior: Vec<f32>,
    /// Sampled actions (the heuristic's while it acts, see [`Teacher`]).
    pub actions: Vec<usize>,
    /// With a warm start: the heuristic's action per sample, the cloning target; empty
    /// otherwise.
    pub labels: Vec<usize>,
    /// Their log-probabilities under the rollout policy.
    pub logp: Vec<f32>,
    /// V(s_t) (denormalised when value normalisation is on).
    pub values: Vec<f64>,
    /// Rewards (the environment's; the trainer shapes them when the connectivity cost is on).
    pub rewards: Vec<f64>,
    /// The connectivity cost of each sample's move (docs/scenario.md §1.7; 0 with it off).
    pub costs: Vec<f64>,
    /// V of the state after the last step, `n` per scenario.
    pub bootstrap: Vec<f64>,
    /// GAE advantages.
    pub advantages: Vec<f64>,
    /// Returns, `A + V`.
    pub returns: Vec<f64>,
    /// The critic's regression targets (the returns, normalised when value norm is on).
    pub targets: Vec<f32>,
    /// The mask-hit rate: the mean over samples of the probability mass the action mask removed
    /// from the rollout policy (0 with the mask off; docs/scenario.md §1.5).
    pub mask_hit: f64,
}

/// One worker's scratch: a forward workspace, the action mask's scratch, the residual prior
/// with the logits it shifts, and the observation of the state after the last step (for the
/// bootstrap). Kept across rollouts.
#[derive(Debug, Clone, Default)]
pub struct Lane {
    ws: Workspace<f32>,
    mask: MaskScratch,
    prior: Option<HeuristicPrior>,
    logits: Vec<f32>,
    last_obs: Vec<f32>,
    last_adj: Vec<f32>,
    last_nbrs: Neighbors,
}

impl Lane {
    /// A lane for a policy with the residual prior `prior` (`None`: the network alone).
    pub fn new(prior: Option<HeuristicPrior>) -> Self {
        Lane {
            prior,
            ..Lane::default()
        }
    }
}

/// `z + prior` into `out` (column-major, one column of 17 per sample), the logits of a
/// residual policy (docs/scenario.md §3.3).
pub(crate) fn add_prior<'o>(
    z: MatRef<'_, f32>,
    prior: &[f32],
    out: &'o mut Vec<f32>,
) -> MatRef<'o, f32> {
    let (k, cols) = (z.nrows(), z.ncols());
    out.resize(k * cols, 0.0);
    for (j, (o, p)) in out
        .chunks_exact_mut(k)
        .zip(prior.chunks_exact(k))
        .enumerate()
    {
        for (a, (o, &p)) in o.iter_mut().zip(p).enumerate() {
            *o = z[(a, j)] + p;
        }
    }
    MatRef::from_column_major_slice(&out[..], k, cols)
}

/// The adjacency of `units` (consecutive units of `n` agents) from a unit-major store: the dense
/// `n * n` values per unit when `dense` holds any, else rows of `lists`.
pub(crate) fn unit_adjacency<'a>(
    dense: &'a [f32],
    lists: &'a Neighbors,
    n: usize,
    units: std::ops::Range<usize>,
) -> Adjacency<'a, f32> {
    if dense.is_empty() {
        Adjacency::Lists {
            start: &lists.start[units.start * n..=units.end * n],
            nbrs: &lists.nbrs,
        }
    } else {
        Adjacency::Dense(&dense[units.start * n * n..units.end * n * n])
    }
}

/// The policy of a rollout: network, parameters, one action-sampling stream per scenario and
/// the value normalisation its critic's outputs are mapped back through (`None`: off).
pub struct RolloutPolicy<'a> {
    /// The network.
    pub model: &'a Model,
    /// Its parameters.
    pub params: &'a Params<f32>,
    /// The action-sampling streams, one per scenario.
    pub rngs: &'a mut [ChaCha8Rng],
    /// The value normalisation, if on.
    pub value_norm: Option<&'a ValueNorm>,
    /// With a warm start: the heuristic that labels (and may take) every action.
    pub teacher: Option<&'a mut Teacher>,
}

/// One scenario's labeller and its share of the labels, with a warm start.
struct Teach<'b> {
    labeler: &'b mut Labeler,
    labels: &'b mut [usize],
    /// Whether the labels are the actions taken.
    acts: bool,
}

/// One scenario's share of the rollout buffer.
struct Slot<'b> {
    obs: &'b mut [f32],
    /// The dense adjacency (empty above [`DENSE_MAX_UAVS`] UAVs) ...
    adj: &'b mut [f32],
    /// ... or the scenario's neighbour lists, one row per sample.
    nbrs: &'b mut Neighbors,
    mask: &'b mut [u8],
    /// The residual prior's term of the logits, 17 per sample (empty without one).
    prior: &'b mut [f32],
    actions: &'b mut [usize],
    logp: &'b mut [f32],
    values: &'b mut [f64],
    rewards: &'b mut [f64],
    costs: &'b mut [f64],
    bootstrap: &'b mut [f64],
    /// Where the model takes ids ([`Model::id_rows`]): each sample's id, and whether every
    /// sample so far had a one-hot id block (empty and `false` otherwise).
    ids: &'b mut [u32],
    ids_ok: &'b mut bool,
    /// The probability mass the mask removed, summed over the episode's samples.
    removed: &'b mut f64,
    teach: Option<Teach<'b>>,
}

/// Runs one episode in every scenario of `env` on `lanes.len()` threads (scenario `s` on lane
/// `s % lanes.len()`), filling `buf` up to (not including) the advantages; returns each
/// scenario's episode metrics. The bits do not depend on the number of lanes.
///
/// # Panics
/// If `lanes` is empty or `policy.rngs` does not hold one stream per scenario.
pub fn collect(
    buf: &mut RolloutBuffer,
    env: &mut VecEnv,
    policy: RolloutPolicy<'_>,
    lanes: &mut [Lane],
) -> Result<Vec<EpisodeMetrics>> {
    let RolloutPolicy {
        model,
        params,
        rngs,
        value_norm,
        teacher,
    } = policy;
    let c = env.config().clone();
    let (n, dim, s, steps) = (c.n_uavs, c.obs_dim(), c.scenarios, c.episode_length);
    assert!(!lanes.is_empty(), "rollout: no lanes");
    assert_eq!(rngs.len(), s, "rollout: one action stream per scenario");
    let samples = steps * s * n;
    let k = N_ACTIONS;
    buf.obs.resize(samples * dim, 0.0);
    let dense = n <= DENSE_MAX_UAVS;
    buf.adj
        .resize(if dense { steps * s * n * n } else { 0 }, 0.0);
    buf.parts.resize_with(s, Neighbors::default);
    buf.mask.resize(
        if c.action_mask.is_on() {
            samples * k
        } else {
            0
        },
        1,
    );
    let prior = lanes[0].prior.is_some();
    buf.prior.resize(if prior { samples * k } else { 0 }, 0.0);
    buf.actions.resize(samples, 0);
    buf.logp.resize(samples, 0.0);
    buf.values.resize(samples, 0.0);
    buf.rewards.resize(samples, 0.0);
    buf.costs.resize(samples, 0.0);
    buf.bootstrap.resize(s * n, 0.0);
    let per = steps * n;
    let mask_per = if c.action_mask.is_on() { per * k } else { 0 };
    let prior_chunks: Vec<&mut [f32]> = if prior {
        buf.prior.chunks_mut(per * k).collect()
    } else {
        (0..s).map(|_| <&mut [f32]>::default()).collect()
    };
    let mut mask_chunks: Vec<&mut [u8]> = if c.action_mask.is_on() {
        buf.mask.chunks_mut(mask_per).collect()
    } else {
        (0..s).map(|_| <&mut [u8]>::default()).collect()
    };
    let mut teach: Vec<Option<Teach<'_>>> = match teacher {
        Some(teacher) => {
            buf.labels.resize(samples, 0);
            let acts = teacher.acts;
            teacher
                .start(s)
                .iter_mut()
                .zip(buf.labels.chunks_mut(per))
                .map(|(labeler, labels)| {
                    Some(Teach {
                        labeler,
                        labels,
                        acts,
                    })
                })
                .collect()
        }
        None => {
            buf.labels.clear();
            (0..s).map(|_| None).collect()
        }
    };
    // Per scenario, summed in scenario order below (the same bits on any number of lanes).
    let mut removed = vec![0.0f64; s];
    let rows = model.id_rows();
    buf.ids.resize(if rows > 0 { samples } else { 0 }, 0);
    let mut ids_ok = vec![rows > 0; s];
    let id_chunks: Vec<&mut [u32]> = if rows > 0 {
        buf.ids.chunks_mut(per).collect()
    } else {
        (0..s).map(|_| <&mut [u32]>::default()).collect()
    };
    let adj_chunks: Vec<&mut [f32]> = if dense {
        buf.adj.chunks_mut(steps * n * n).collect()
    } else {
        (0..s).map(|_| <&mut [f32]>::default()).collect()
    };
    let slots = buf
        .obs
        .chunks_mut(per * dim)
        .zip(adj_chunks)
        .zip(buf.parts.iter_mut())
        .zip(mask_chunks.drain(..).zip(prior_chunks))
        .zip(buf.actions.chunks_mut(per))
        .zip(buf.logp.chunks_mut(per))
        .zip(buf.values.chunks_mut(per))
        .zip(buf.rewards.chunks_mut(per))
        .zip(buf.costs.chunks_mut(per))
        .zip(buf.bootstrap.chunks_mut(n))
        .zip(id_chunks.into_iter().zip(ids_ok.iter_mut()))
        .zip(removed.iter_mut())
        .zip(teach.drain(..))
        .map(
            |(
                (
                    (
                        (
                            (
                                (
                                    (
                                        (((((obs, adj), nbrs), (mask, prior)), actions), logp),
                                        values,
                                    ),
                                    rewards,
                                ),
                                costs,
                            ),
                            bootstrap,
                        ),
                        (ids, ids_ok),
                    ),
                    removed,
                ),
                teach,
            )| Slot {
                obs,
                adj,
                nbrs,
                mask,
                prior,
                actions,
                logp,
                values,
                rewards,
                costs,
                bootstrap,
                ids,
                ids_ok,
                removed,
                teach,
            },
        );
    // Scenario s goes to lane s % lanes: a fixed assignment, though any would give the same bits.
    let t = lanes.len().min(s);
    let mut work: Vec<Vec<(&mut Scenario, &mut ChaCha8Rng, Slot<'_>)>> =
        (0..t).map(|_| Vec::new()).collect();
    for (j, ((sc, rng), slot)) in env
        .scenarios_mut()
        .iter_mut()
        .zip(rngs.iter_mut())
        .zip(slots)
        .enumerate()
    {
        work[j % t].push((sc, rng, slot));
    }
    let run = |lane: &mut Lane, jobs: Vec<(&mut Scenario, &mut ChaCha8Rng, Slot<'_>)>| {
        jobs.into_iter()
            .try_for_each(|(sc, rng, slot)| episode(model, params, value_norm, sc, rng, slot, lane))
    };
    let run = &run;
    let mut results: Vec<Result<()>> = Vec::with_capacity(t);
    if t == 1 {
        results.push(run(&mut lanes[0], work.pop().expect("one lane")));
    } else {
        std::thread::scope(|scope| {
            let mut lanes_it = lanes.iter_mut();
            let first_lane = lanes_it.next().expect("a lane");
            let mut work_it = work.into_iter();
            let first_work = work_it.next().expect("work");
            let handles: Vec<_> = lanes_it
                .zip(work_it)
                .map(|(lane, jobs)| scope.spawn(move || run(lane, jobs)))
                .collect();
            results.push(run(first_lane, first_work));
            for h in handles {
                results.push(h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)));
            }
        });
    }
    results.into_iter().collect::<Result<()>>()?;
    buf.mask_hit = removed.iter().sum::<f64>() / samples as f64;
    // Scenario-major, as every other per-sample field.
    buf.nbrs.clear();
    if !dense {
        for part in &buf.parts {
            buf.nbrs.extend_rows(part, 0..per);
        }
    }
    if ids_ok.contains(&false) {
        buf.ids.clear();
    }
    Ok(env
        .scenarios()
        .iter()
        .map(|s| s.episode_metrics())
        .collect())
}

/// Writes into `ids` the row of the 1 of each observation's id block (its first `rows`
/// values), or returns `false` if a block is not one-hot.
fn ids_of(obs: &[f32], dim: usize, rows: usize, ids: &mut [u32]) -> bool {
    obs.chunks_exact(dim)
        .zip(ids.iter_mut())
        .all(|(o, id)| one_hot_id(&o[..rows]).map(|v| *id = v).is_some())
}

/// One episode of one scenario into its slot of the buffer.
fn episode(
    model: &Model,
    params: &Params<f32>,
    value_norm: Option<&ValueNorm>,
    sc: &mut Scenario,
    rng: &mut ChaCha8Rng,
    mut slot: Slot<'_>,
    lane: &mut Lane,
) -> Result<()> {
    // The critic's outputs, mapped back to returns.
    let denormalize = |v: f32| value_norm.map_or(f64::from(v), |n| n.denormalize(f64::from(v)));
    let c = sc.config();
    let (n, dim, k, masked) = (c.n_uavs, c.obs_dim(), N_ACTIONS, c.action_mask.is_on());
    let (steps, rows) = (c.episode_length, model.id_rows());
    let dense = !slot.adj.is_empty();
    sc.reset()?;
    slot.nbrs.clear();
    for t in 0..steps {
        let obs = &mut slot.obs[t * n * dim..(t + 1) * n * dim];
        sc.write_observations(obs);
        let adj = if dense {
            let adj = &mut slot.adj[t * n * n..(t + 1) * n * n];
            sc.graph().write_adjacency(adj);
            Adjacency::Dense(&adj[..])
        } else {
            sc.graph().append_lists(slot.nbrs);
            unit_adjacency(&[], slot.nbrs, n, t..t + 1)
        };
        let mask = masked.then(|| {
            let m = &mut slot.mask[t * n * k..(t + 1) * n * k];
            sc.write_action_mask(&mut lane.mask, m);
            &m[..]
        });
        // (`slot.ids` is empty unless `ids_ok` started true.)
        let out = if *slot.ids_ok && ids_of(obs, dim, rows, &mut slot.ids[t * n..(t + 1) * n]) {
            // The id blocks checked once here serve the update too (`RolloutBuffer::ids`).
            let (rest, ids) = model
                .obs_input_ids(&mut lane.ws, 1)
                .expect("rollout: ids without id rows");
            model.copy_obs_ids(obs, &slot.ids[t * n..(t + 1) * n], rest, ids);
            model.forward_filled(params, &mut lane.ws, adj, 1)
        } else {
            *slot.ids_ok = false;
            model.forward(params, &mut lane.ws, obs, adj, 1)
        };
        let logits = match lane.prior.as_mut() {
            Some(p) => {
                let prior = &mut slot.prior[t * n * k..(t + 1) * n * k];
                p.write(sc, prior);
                add_prior(out.logits, prior, &mut lane.logits)
            }
            None => out.logits,
        };
        *slot.removed += masked_mass(logits, mask);
        let at = t * n..(t + 1) * n;
        sample(
            logits,
            mask,
            rng,
            &mut slot.actions[at.clone()],
            &mut slot.logp[at.clone()],
        );
        if let Some(teach) = slot.teach.as_mut() {
            teach.labeler.label(
                sc,
                obs,
                mask,
                logits,
                &mut teach.labels[at.clone()],
                &mut slot.actions[at.clone()],
                &mut slot.logp[at.clone()],
                teach.acts,
            );
        }
        for (v, &o) in slot.values[at.clone()].iter_mut().zip(out.values) {
            *v = denormalize(o);
        }
        sc.step(&slot.actions[at.clone()], &mut slot.rewards[at.clone()])?;
        slot.costs[at].copy_from_slice(sc.costs());
    }
    // The episode ends by its time limit: bootstrap the last state with V (docs/scenario.md §3).
    lane.last_obs.resize(n * dim, 0.0);
    sc.write_observations(&mut lane.last_obs);
    let adj = if dense {
        lane.last_adj.resize(n * n, 0.0);
        sc.graph().write_adjacency(&mut lane.last_adj);
        Adjacency::Dense(&lane.last_adj[..])
    } else {
        lane.last_nbrs.clear();
        sc.graph().append_lists(&mut lane.last_nbrs);
        unit_adjacency(&[], &lane.last_nbrs, n, 0..1)
    };
    let out = model.forward(params, &mut lane.ws, &lane.last_obs, adj, 1);
    for (v, &o) in slot.bootstrap.iter_mut().zip(out.values) {
        *v = denormalize(o);
    }
    Ok(())
}
