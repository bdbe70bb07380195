//! The six architectures of docs/scenario.md §2.2 on one flat parameter buffer, with the per-thread
//! [`Workspace`] kept apart from the weights.

use faer::MatRef;
use rand::Rng;
use serde::{Deserialize, Serialize};

use super::global::{GlobalEncoder, GlobalWs};
use super::graph::{Adjacency, AggWs, GraphAggregator, id_rows};
use super::heads::N_ACTIONS;
use super::kernels::Act;
use super::layers::{Buf, Mlp, MlpWs};
use super::params::{Owner, ParamLayout, Params};
use super::scalar::Scalar;
use crate::{Error, Result};

/// Hidden width of every layer (docs/scenario.md §2.1).
pub const HIDDEN: usize = 128;

/// The six architectures of docs/scenario.md §2.2 (§3.2.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Arch {
    /// Actor `Encoder_a(own obs)`, critic `Encoder_c(own obs)`.
    MlpIndividual,
    /// Actor `Encoder_a(own obs)`, critic `MLP(global state)`.
    MlpGlobal,
    /// One shared `Encoder(own obs)` feeding both heads.
    MlpShared,
    /// Actor `Aggregator_a(obs, A)`, critic `Encoder_c(own obs)`.
    GcnIndividual,
    /// Actor `Aggregator_a(obs, A)`, critic `MLP(global state)`.
    GcnGlobal,
    /// One shared `Aggregator(obs, A)` feeding both heads (the paper's method).
    #[default]
    GcnShared,
}

impl Arch {
    /// Whether actor and critic share a backbone.
    pub fn is_shared(self) -> bool {
        matches!(self, Arch::MlpShared | Arch::GcnShared)
    }

    /// Whether the actor (or shared) trunk is the graph aggregator, i.e. the adjacency is read.
    pub fn uses_graph(self) -> bool {
        matches!(
            self,
            Arch::GcnIndividual | Arch::GcnGlobal | Arch::GcnShared
        )
    }

    /// Whether the critic reads the global state.
    pub fn has_global_critic(self) -> bool {
        matches!(self, Arch::MlpGlobal | Arch::GcnGlobal)
    }
}

crate::named!(Arch, "arch", "architecture", [
    MlpIndividual => "mlp-individual",
    MlpGlobal => "mlp-global",
    MlpShared => "mlp-shared",
    GcnIndividual => "gcn-individual",
    GcnGlobal => "gcn-global",
    GcnShared => "gcn-shared",
]);

/// What a [`Model`] is built from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ModelConfig {
    /// The architecture (default `gcn-shared`).
    pub arch: Arch,
    /// Observation length of one agent (95 with the defaults of docs/scenario.md).
    pub obs_dim: usize,
    /// Agents per time step (10).
    pub n_agents: usize,
    /// The aggregator's self weight `alpha` in [0, 1] (0.5, §3.2.1).
    pub alpha: f64,
    /// Hidden width (128).
    pub hidden: usize,
    /// Number of actions (17).
    pub n_actions: usize,
}

impl Default for ModelConfig {
    fn default() -> Self {
        ModelConfig {
            arch: Arch::default(),
            obs_dim: 95,
            n_agents: 10,
            alpha: 0.5,
            hidden: HIDDEN,
            n_actions: N_ACTIONS,
        }
    }
}

/// What turns observations into the `hidden x B` features a head reads.
#[derive(Debug, Clone, PartialEq)]
enum Trunk {
    /// The Encoder on the own observation.
    Mlp(Mlp),
    /// The global critic's encoder on the agent-specific global state.
    Global(GlobalEncoder),
    /// The graph aggregator.
    Graph(GraphAggregator),
}

/// The per-thread cache of a [`Trunk`].
#[derive(Debug, Clone, Default)]
struct TrunkWs<T> {
    mlp: MlpWs<T>,
    global: GlobalWs<T>,
    graph: AggWs<T>,
}

impl<T: Scalar> TrunkWs<T> {
    fn new() -> Self {
        TrunkWs {
            mlp: MlpWs::new(),
            global: GlobalWs::new(),
            graph: AggWs::new(),
        }
    }
    fn footprint(&self, out: &mut Vec<(usize, usize)>) {
        self.mlp.footprint(out);
        self.global.footprint(out);
        self.graph.footprint(out);
    }
}

/// A trunk's input: `rows` values per sample, the whole observation (`ids` `None`) or, with
/// `ids = Some((id_rows, ids))`, its rows past the id one-hot and each sample's id
/// ([`Model::obs_input_ids`]).
#[derive(Clone, Copy)]
struct TrunkInput<'a, T> {
    obs: &'a [T],
    rows: usize,
    ids: Option<(usize, &'a [u32])>,
}

impl<'a, T: Scalar> TrunkInput<'a, T> {
    fn mat(&self) -> MatRef<'a, T> {
        MatRef::from_column_major_slice(self.obs, self.rows, self.obs.len() / self.rows)
    }
}

impl Trunk {
    fn forward<T: Scalar>(
        &self,
        params: &[T],
        input: TrunkInput<'_, T>,
        adj: Adjacency<'_, T>,
        steps: usize,
        ws: &mut TrunkWs<T>,
    ) {
        let x = input.mat();
        match (self, input.ids) {
            (Trunk::Mlp(m), Some((rows, ids))) => m.forward_ids(params, x, rows, ids, &mut ws.mlp),
            (Trunk::Mlp(m), None) => {
                let n = x.ncols() / steps.max(1);
                m.forward_one_hot(params, x, id_rows(n, input.rows), &mut ws.mlp)
            }
            (Trunk::Graph(g), Some((rows, ids))) => {
                g.forward_ids(params, x, rows, ids, adj, &mut ws.graph)
            }
            (Trunk::Graph(g), None) => g.forward(params, x, adj, &mut ws.graph),
            (Trunk::Global(g), None) => g.forward(params, input.obs, steps, &mut ws.global),
            (Trunk::Global(_), Some(_)) => {
                unreachable!("nn: the global critic reads whole observations")
            }
        }
    }

    fn output<'a, T: Scalar>(&self, ws: &'a TrunkWs<T>) -> MatRef<'a, T> {
        match self {
            Trunk::Mlp(m) => m.output(&ws.mlp),
            Trunk::Global(g) => g.output(&ws.global),
            Trunk::Graph(g) => g.output(&ws.graph),
        }
    }

    fn backward<T: Scalar>(
        &self,
        params: &[T],
        input: TrunkInput<'_, T>,
        ws: &mut TrunkWs<T>,
        dh: MatRef<'_, T>,
        grads: &mut [T],
    ) {
        let x = input.mat();
        match self {
            Trunk::Mlp(m) => m.backward(params, x, &mut ws.mlp, dh, grads, None),
            Trunk::Global(g) => g.backward(params, input.obs, &mut ws.global, dh, grads),
            Trunk::Graph(g) => g.backward(params, x, &mut ws.graph, dh, grads),
        }
    }

    /// Multiply-add count `2 m n k` of the products of one forward and one backward (no input
    /// gradient) on `steps` steps of `n` agents.
    fn matmul_flops(&self, steps: u64, n: u64) -> (u64, u64) {
        match self {
            Trunk::Mlp(m) => mlp_flops(m, steps * n, false),
            Trunk::Global(g) => {
                let (o, d) = (g.first.linear.out_dim as u64, g.first.obs_dim as u64);
                // W_own X over the samples, W_all S over the steps; dW of both, no dX.
                let first = 2 * o * d * steps * n + 2 * o * d * n * steps;
                let (f, b) = mlp_flops(&g.rest, steps * n, true);
                (first + f, first + b)
            }
            Trunk::Graph(g) => {
                let (f, b) = mlp_flops(&g.encoder, steps * n, false);
                let mix = 2 * g.encoder.out_dim() as u64 * n * n * steps;
                (f + mix, b + mix)
            }
        }
    }
}

/// The trunks' input from a workspace's observation buffer (see [`Workspace`]).
fn trunk_input<'a, T: Scalar>(
    obs: &'a Buf<T>,
    ids: &'a [u32],
    id_rows: usize,
    obs_dim: usize,
    b: usize,
) -> TrunkInput<'a, T> {
    let rows = obs_dim - id_rows;
    TrunkInput {
        obs: obs.slice(rows * b),
        rows,
        ids: (id_rows > 0).then(|| (id_rows, &ids[..b])),
    }
}

/// `(forward, backward)` products of an [`Mlp`] on `b` columns; `input_grad`: whether the
/// backward also computes the gradient of its input.
fn mlp_flops(m: &Mlp, b: u64, input_grad: bool) -> (u64, u64) {
    let (mut f, mut bw) = (0, 0);
    for (l, layer) in m.layers.iter().enumerate() {
        let prod = 2 * layer.out_dim as u64 * layer.in_dim as u64 * b;
        f += prod;
        bw += prod; // dW
        if l > 0 || input_grad {
            bw += prod; // dX
        }
    }
    (f, bw)
}

/// Which heads' gradients the backward pass propagates into a shared backbone. A branch whose
/// gradient the optimiser discards need not be computed: under the paper's critic-only update,
/// the actor head's gradient stops at the backbone (§3.2.3).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SharedReach {
    /// The actor loss reaches the shared backbone.
    pub actor: bool,
    /// The critic loss reaches the shared backbone.
    pub critic: bool,
}

impl SharedReach {
    /// Both losses reach the backbone: both branch buffers are complete.
    pub const BOTH: SharedReach = SharedReach {
        actor: true,
        critic: true,
    };
    /// Only the critic loss reaches the backbone (the paper's update, §3.2.3).
    pub const CRITIC: SharedReach = SharedReach {
        actor: false,
        critic: true,
    };
}

/// One of the six networks: its configuration, its [`ParamLayout`] and where each layer's
/// tensors are. It holds no parameters and no per-batch state, so one `Model` is shared by
/// every thread; each thread owns a [`Workspace`] and its gradient buffers.
#[derive(Debug, Clone, PartialEq)]
pub struct Model {
    config: ModelConfig,
    layout: ParamLayout,
    actor_trunk: Trunk,
    critic_trunk: Option<Trunk>,
    actor_head: Mlp,
    critic_head: Mlp,
}

/// The forward outputs, borrowed from the [`Workspace`].
#[derive(Debug, Clone, Copy)]
pub struct Outputs<'a, T> {
    /// `(n_actions x B)` logits, column `j` for sample `j`.
    pub logits: MatRef<'a, T>,
    /// `B` values.
    pub values: &'a [T],
}

/// Per-thread caches and scratch of a [`Model`]: every buffer grows to the largest batch seen
/// and never shrinks, so a forward / backward on at most as many columns allocates nothing.
#[derive(Debug, Clone, Default)]
pub struct Workspace<T> {
    obs: Buf<T>,
    /// With `id_rows > 0`, `obs` holds each sample's observation past its id one-hot (the first
    /// `id_rows` values) and `ids` the sample's id ([`Model::obs_input_ids`]).
    ids: Vec<u32>,
    id_rows: usize,
    actor: TrunkWs<T>,
    critic: TrunkWs<T>,
    actor_head: MlpWs<T>,
    critic_head: MlpWs<T>,
    dh_actor: Buf<T>,
    dh_critic: Buf<T>,
    cols: usize,
    steps: usize,
}

impl<T: Scalar> Workspace<T> {
    /// An empty workspace (buffers grow on first use).
    pub fn new() -> Self {
        Workspace {
            obs: Buf::default(),
            ids: Vec::new(),
            id_rows: 0,
            actor: TrunkWs::new(),
            critic: TrunkWs::new(),
            actor_head: MlpWs::new(),
            critic_head: MlpWs::new(),
            dh_actor: Buf::default(),
            dh_critic: Buf::default(),
            cols: 0,
            steps: 0,
        }
    }

    /// Columns of the last forward.
    pub fn cols(&self) -> usize {
        self.cols
    }

    /// Time steps of the last forward.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// `(address, capacity)` of every buffer, to check that nothing was reallocated.
    pub fn footprint(&self) -> Vec<(usize, usize)> {
        let mut v = vec![
            self.obs.footprint(),
            self.dh_actor.footprint(),
            self.dh_critic.footprint(),
            (self.ids.as_ptr() as usize, self.ids.capacity()),
        ];
        self.actor.footprint(&mut v);
        self.critic.footprint(&mut v);
        self.actor_head.footprint(&mut v);
        self.critic_head.footprint(&mut v);
        v
    }
}

impl Model {
    /// Builds the network and its parameter table. Tensors are registered (and initialised) in
    /// the order: actor or shared trunk, critic trunk, actor head, critic head.
    ///
    /// # Errors
    /// [`Error::Config`] if a dimension is 0 or `alpha` is outside [0, 1].
    pub fn new(config: ModelConfig) -> Result<Self> {
        let ModelConfig {
            arch,
            obs_dim,
            n_agents,
            alpha,
            hidden,
            n_actions,
        } = config;
        if obs_dim == 0 {
            return Err(Error::config("model.obs_dim", "must be positive"));
        }
        if n_agents == 0 {
            return Err(Error::config("model.n_agents", "must be positive"));
        }
        if hidden == 0 {
            return Err(Error::config("model.hidden", "must be positive"));
        }
        if n_actions == 0 || n_actions > 256 {
            return Err(Error::config("model.n_actions", "must be in 1..=256"));
        }
        if !(0.0..=1.0).contains(&alpha) {
            return Err(Error::config(
                "model.alpha",
                format!("must be in [0, 1], got {alpha}"),
            ));
        }
        let mut layout = ParamLayout::new();
        let trunk_owner = if arch.is_shared() {
            Owner::Shared
        } else {
            Owner::Actor
        };
        let trunk_prefix = if arch.is_shared() { "shared" } else { "actor" };
        let actor_trunk = if arch.uses_graph() {
            Trunk::Graph(GraphAggregator::new(
                &mut layout,
                &format!("{trunk_prefix}.agg"),
                obs_dim,
                hidden,
                n_agents,
                alpha,
                trunk_owner,
            ))
        } else {
            Trunk::Mlp(Mlp::encoder(
                &mut layout,
                &format!("{trunk_prefix}.enc"),
                obs_dim,
                hidden,
                trunk_owner,
            ))
        };
        let critic_trunk = if arch.is_shared() {
            None
        } else if arch.has_global_critic() {
            Some(Trunk::Global(GlobalEncoder::new(
                &mut layout,
                "critic.enc",
                obs_dim,
                n_agents,
                hidden,
                Owner::Critic,
            )))
        } else {
            Some(Trunk::Mlp(Mlp::encoder(
                &mut layout,
                "critic.enc",
                obs_dim,
                hidden,
                Owner::Critic,
            )))
        };
        let g = std::f64::consts::SQRT_2;
        let actor_head = Mlp::new(
            &mut layout,
            "actor.head",
            &[hidden, hidden, n_actions],
            &[Act::Tanh, Act::Identity],
            &[g, 0.01],
            Owner::Actor,
        );
        let critic_head = Mlp::new(
            &mut layout,
            "critic.head",
            &[hidden, hidden, 1],
            &[Act::Tanh, Act::Identity],
            &[g, 1.0],
            Owner::Critic,
        );
        Ok(Model {
            config,
            layout,
            actor_trunk,
            critic_trunk,
            actor_head,
            critic_head,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// The architecture.
    pub fn arch(&self) -> Arch {
        self.config.arch
    }

    /// The parameter table.
    pub fn layout(&self) -> &ParamLayout {
        &self.layout
    }

    /// Number of parameters.
    pub fn n_params(&self) -> usize {
        self.layout.len()
    }

    /// Fresh parameters from `rng` (docs/scenario.md §2.1): orthogonal weights (gain sqrt 2 hidden,
    /// 0.01 actor output, 1 critic output), zero biases, drawn in f64 in layout order, then rounded
    /// to `T`.
    pub fn init_params<T: Scalar, R: Rng + ?Sized>(&self, rng: &mut R) -> Params<T> {
        Params::init(&self.layout, rng)
    }

    /// Sets the actor head's output layer (weight and bias) to 0, so that the logits are 0 for
    /// any input: the start of a residual policy, whose logits are then its prior's
    /// (docs/scenario.md §3.3). The layer's weight still gets gradients, so learning starts.
    pub fn zero_actor_output<T: Scalar>(&self, params: &mut [T]) {
        let last = self.actor_head.layers.last().expect("nn: an actor head");
        for t in [last.weight, last.bias] {
            params[self.layout.tensors()[t].range()].fill(T::ZERO);
        }
    }

    /// A zero gradient buffer.
    pub fn zero_grads<T: Scalar>(&self) -> super::Grads<T> {
        self.layout.zero_grads()
    }

    /// Forward on `steps` time steps of `n_agents` agents (`B = steps n` columns, step-major).
    /// `obs` is sample-major (`obs_dim` values per sample, `B` samples), `adj` holds `steps`
    /// row-major `n x n` adjacency matrices or the neighbour lists of [`Adjacency::Lists`]
    /// (ignored, and may be empty, for `mlp-*`). The observations are copied into the workspace
    /// for the backward pass.
    ///
    /// # Panics
    /// If a slice length does not match.
    pub fn forward<'w, 'a, T: Scalar>(
        &self,
        params: &[T],
        ws: &'w mut Workspace<T>,
        obs: &[T],
        adj: impl Into<Adjacency<'a, T>>,
        steps: usize,
    ) -> Outputs<'w, T> {
        let adj = adj.into();
        let c = &self.config;
        assert_eq!(
            obs.len(),
            c.obs_dim * steps * c.n_agents,
            "nn: observation slice must hold obs_dim * steps * n_agents values"
        );
        self.obs_input(ws, steps).copy_from_slice(obs);
        self.forward_filled(params, ws, adj, steps)
    }

    /// The workspace's observation input of a forward on `steps` time steps (sample-major,
    /// `obs_dim` values per sample), for [`Model::forward_filled`]: a caller that gathers the
    /// observations anyway (the PPO update, from the rollout buffer) writes them here and saves
    /// [`Model::forward`]'s copy.
    pub fn obs_input<'w, T: Scalar>(&self, ws: &'w mut Workspace<T>, steps: usize) -> &'w mut [T] {
        let c = &self.config;
        ws.id_rows = 0;
        ws.obs.slice_mut(c.obs_dim * steps * c.n_agents)
    }

    /// The rows of the observation's id one-hot (docs/scenario.md §1.6) that every trunk of
    /// this network can take as ids instead of values ([`Model::obs_input_ids`]): the swarm's
    /// `n` above [`crate::env::DENSE_MAX_UAVS`] UAVs, none at the paper's size or with a
    /// global critic (which reads whole observations).
    pub fn id_rows(&self) -> usize {
        let c = &self.config;
        if c.arch.has_global_critic() {
            0
        } else {
            id_rows(c.n_agents, c.obs_dim)
        }
    }

    /// [`Model::obs_input`] without the id one-hot: `obs_dim - id_rows` values per sample (the
    /// observation's values past its first [`Model::id_rows`]) and one id per sample (the row
    /// of its 1 in the id block, below `id_rows`), for a caller that knows the ids (the rollout,
    /// which checks each block once, and the PPO update, from the rollout buffer). [`Model::forward_filled`] then gives the bits of the
    /// whole observations without reading or copying the id block (at 1,000 UAVs 1,000 of an
    /// observation's 1,085 values). `None` where [`Model::id_rows`] is 0.
    pub fn obs_input_ids<'w, T: Scalar>(
        &self,
        ws: &'w mut Workspace<T>,
        steps: usize,
    ) -> Option<(&'w mut [T], &'w mut [u32])> {
        let rows = self.id_rows();
        if rows == 0 {
            return None;
        }
        let c = &self.config;
        let b = steps * c.n_agents;
        ws.id_rows = rows;
        ws.ids.resize(b, 0);
        Some((ws.obs.slice_mut((c.obs_dim - rows) * b), &mut ws.ids[..b]))
    }

    /// Copies whole observations (`obs_dim` values per sample) and their `ids` into the front
    /// of an input of [`Model::obs_input_ids`] (`to`, `to_ids`): each sample's values past
    /// its id block, and its id.
    pub fn copy_obs_ids<T: Scalar>(
        &self,
        obs: &[T],
        ids: &[u32],
        to: &mut [T],
        to_ids: &mut [u32],
    ) {
        let (dim, rows) = (self.config.obs_dim, self.id_rows());
        for (t, f) in to.chunks_exact_mut(dim - rows).zip(obs.chunks_exact(dim)) {
            t.copy_from_slice(&f[rows..]);
        }
        to_ids[..ids.len()].copy_from_slice(ids);
    }

    /// [`Model::forward`] on the observations written into [`Model::obs_input`] of `ws`: the
    /// same bits.
    ///
    /// # Panics
    /// If a slice length does not match.
    pub fn forward_filled<'w, 'a, T: Scalar>(
        &self,
        params: &[T],
        ws: &'w mut Workspace<T>,
        adj: impl Into<Adjacency<'a, T>>,
        steps: usize,
    ) -> Outputs<'w, T> {
        let adj = adj.into();
        let c = &self.config;
        let b = steps * c.n_agents;
        assert_eq!(
            params.len(),
            self.layout.len(),
            "nn: parameter buffer does not match the layout"
        );
        if c.arch.uses_graph() {
            assert!(
                adj.fits(c.n_agents, steps),
                "nn: adjacency slice must hold steps * n * n values or steps * n + 1 row offsets"
            );
        }
        ws.cols = b;
        ws.steps = steps;
        let Workspace {
            obs: wobs,
            ids,
            id_rows,
            actor,
            critic,
            actor_head,
            critic_head,
            ..
        } = ws;
        let input = trunk_input(wobs, ids, *id_rows, c.obs_dim, b);
        self.actor_trunk.forward(params, input, adj, steps, actor);
        if let Some(t) = &self.critic_trunk {
            t.forward(params, input, adj, steps, critic);
        }
        let ha = self.actor_trunk.output(actor);
        self.actor_head.forward(params, ha, actor_head);
        let hc = match &self.critic_trunk {
            Some(t) => t.output(critic),
            None => ha,
        };
        self.critic_head.forward(params, hc, critic_head);
        self.outputs(ws)
    }

    /// The outputs of the last forward on `ws`.
    pub fn outputs<'w, T: Scalar>(&self, ws: &'w Workspace<T>) -> Outputs<'w, T> {
        let logits = self.actor_head.output(&ws.actor_head);
        let v = self.critic_head.output(&ws.critic_head);
        let values = v
            .row(0)
            .try_as_row_major()
            .expect("nn: values are contiguous")
            .as_slice();
        Outputs { logits, values }
    }

    /// Backward of the last forward on `ws`, given the loss gradients w.r.t. the logits
    /// (`n_actions x B`) and the values (`B`).
    ///
    /// `actor_grads` receives d(actor loss)/d(params) over the actor-owned tensors,
    /// `critic_grads` d(critic loss)/d(params) over the critic-owned ones. A shared backbone is
    /// back-propagated from each head that `reach` names, into that head's buffer, so that a
    /// routing is a choice of buffers, never a recomputation; a shared tensor a branch does not
    /// reach is set to 0 in its buffer, as is every tensor of the other branch's owner.
    ///
    /// # Panics
    /// If a shape does not match the last forward.
    #[allow(clippy::too_many_arguments)]
    pub fn backward<T: Scalar>(
        &self,
        params: &[T],
        ws: &mut Workspace<T>,
        dlogits: MatRef<'_, T>,
        dvalues: &[T],
        reach: SharedReach,
        actor_grads: &mut [T],
        critic_grads: &mut [T],
    ) {
        self.backward_reached(
            params,
            ws,
            dlogits,
            dvalues,
            reach,
            actor_grads,
            critic_grads,
        );
        self.zero_unreached(reach, actor_grads, critic_grads);
    }

    /// [`Model::backward`] without its last pass: the entries that pass sets to 0 (the tensors
    /// of the other branch's owner, the shared ones a branch does not reach) are left as they
    /// are. For buffers that already hold 0 there and only ever meet the same `reach` (the
    /// update's, which would otherwise fill about 64,000 zeros per call at paper size).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn backward_reached<T: Scalar>(
        &self,
        params: &[T],
        ws: &mut Workspace<T>,
        dlogits: MatRef<'_, T>,
        dvalues: &[T],
        reach: SharedReach,
        actor_grads: &mut [T],
        critic_grads: &mut [T],
    ) {
        let c = &self.config;
        let b = ws.cols;
        assert!(b > 0, "nn: backward before forward");
        assert_eq!(dlogits.nrows(), c.n_actions, "nn: dlogits rows");
        assert_eq!(dlogits.ncols(), b, "nn: dlogits columns");
        assert_eq!(dvalues.len(), b, "nn: dvalues length");
        let n = self.layout.len();
        assert!(
            actor_grads.len() == n && critic_grads.len() == n,
            "nn: gradient buffers do not match the layout"
        );
        let shared = self.critic_trunk.is_none();
        // Whether each head's gradient continues into the (actor or shared) trunk.
        let actor_into_trunk = !shared || reach.actor;
        let critic_into_trunk = !shared || reach.critic;
        let dv = MatRef::from_column_major_slice(dvalues, 1, b);
        let hidden = c.hidden;
        let Workspace {
            obs: wobs,
            ids,
            id_rows,
            actor,
            critic,
            actor_head,
            critic_head,
            dh_actor,
            dh_critic,
            ..
        } = ws;
        let input = trunk_input(wobs, ids, *id_rows, c.obs_dim, b);
        {
            let ha = self.actor_trunk.output(actor);
            self.actor_head.backward(
                params,
                ha,
                actor_head,
                dlogits,
                actor_grads,
                actor_into_trunk.then(|| dh_actor.mat_mut(hidden, b)),
            );
            let hc = match &self.critic_trunk {
                Some(t) => t.output(critic),
                None => ha,
            };
            self.critic_head.backward(
                params,
                hc,
                critic_head,
                dv,
                critic_grads,
                critic_into_trunk.then(|| dh_critic.mat_mut(hidden, b)),
            );
        }
        if actor_into_trunk {
            let dha = dh_actor.mat(hidden, b);
            self.actor_trunk
                .backward(params, input, actor, dha, actor_grads);
        }
        if critic_into_trunk {
            let dhc = dh_critic.mat(hidden, b);
            let (trunk, tws) = match &self.critic_trunk {
                Some(t) => (t, critic),
                None => (&self.actor_trunk, actor),
            };
            trunk.backward(params, input, tws, dhc, critic_grads);
        }
    }

    /// Sets to 0 in each branch buffer the entries [`Model::backward_reached`] does not write
    /// under `reach`.
    pub(crate) fn zero_unreached<T: Scalar>(
        &self,
        reach: SharedReach,
        actor_grads: &mut [T],
        critic_grads: &mut [T],
    ) {
        let shared = self.critic_trunk.is_none();
        let actor_into_trunk = !shared || reach.actor;
        let critic_into_trunk = !shared || reach.critic;
        for t in self.layout.tensors() {
            let r = t.range();
            match t.owner {
                Owner::Critic => actor_grads[r].fill(T::ZERO),
                Owner::Actor => critic_grads[r].fill(T::ZERO),
                Owner::Shared if !actor_into_trunk => actor_grads[r].fill(T::ZERO),
                Owner::Shared if !critic_into_trunk => critic_grads[r].fill(T::ZERO),
                Owner::Shared => {}
            }
        }
    }

    /// Multiply-add count of the matrix products of one forward and one backward on `steps`
    /// time steps with `reach`, counted as `2 m n k` per product (`(forward, backward)`).
    pub fn matmul_flops(&self, steps: usize, reach: SharedReach) -> (u64, u64) {
        let (t, n) = (steps as u64, self.config.n_agents as u64);
        let shared = self.critic_trunk.is_none();
        let (actor_in, critic_in) = (!shared || reach.actor, !shared || reach.critic);
        let (af, ab) = self.actor_trunk.matmul_flops(t, n);
        let (hf, hb) = mlp_flops(&self.actor_head, t * n, actor_in);
        let (cf, cb) = mlp_flops(&self.critic_head, t * n, critic_in);
        let (tf, tb) = match &self.critic_trunk {
            Some(tr) => tr.matmul_flops(t, n),
            // The shared backbone is back-propagated once more, from the critic head.
            None => (0, if critic_in { ab } else { 0 }),
        };
        let ab = if actor_in { ab } else { 0 };
        (af + hf + cf + tf, ab + hb + cb + tb)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{EnvConfig, Scenario};
    use crate::rng::{Stream, stream};

    /// What [`Model::backward`] leaves to [`Model::zero_unreached`] is exactly what
    /// [`Model::backward_reached`] does not write: on buffers full of NaN it leaves NaN there and
    /// nowhere else, and writes `backward`'s values bit for bit (every architecture, three
    /// reaches, three steps of a paper-size scenario).
    #[test]
    fn the_reached_backward_writes_all_but_what_backward_sets_to_zero() {
        let env = EnvConfig::default();
        let (n, d, steps) = (env.n_uavs, env.obs_dim(), 3);
        let mut sc = Scenario::new(env, stream(7, Stream::Scenario(0))).unwrap();
        sc.reset().unwrap();
        let (mut obs, mut adj) = (vec![0f32; steps * n * d], vec![0f32; steps * n * n]);
        let mut rewards = vec![0f64; n];
        for t in 0..steps {
            sc.write_observations(&mut obs[t * n * d..(t + 1) * n * d]);
            sc.graph()
                .write_adjacency(&mut adj[t * n * n..(t + 1) * n * n]);
            let actions: Vec<usize> = (0..n).map(|i| (5 * i + 3 * t) % N_ACTIONS).collect();
            sc.step(&actions, &mut rewards).unwrap();
        }
        let b = steps * n;
        let dl: Vec<f32> = (0..N_ACTIONS * b)
            .map(|i| ((i * 7919) % 101) as f32 / 500.0 - 0.1)
            .collect();
        let dv: Vec<f32> = (0..b)
            .map(|i| ((i * 31) % 17) as f32 / 40.0 - 0.2)
            .collect();
        let dlm = MatRef::from_column_major_slice(&dl, N_ACTIONS, b);
        let actor_only = SharedReach {
            actor: true,
            critic: false,
        };
        for arch in Arch::ALL {
            let m = Model::new(ModelConfig {
                arch,
                obs_dim: d,
                n_agents: n,
                ..ModelConfig::default()
            })
            .unwrap();
            let p: Params<f32> = m.init_params(&mut stream(3, Stream::Init));
            let len = m.layout().len();
            for reach in [SharedReach::BOTH, SharedReach::CRITIC, actor_only] {
                let mut ws = Workspace::new();
                let (mut ga, mut gc) = (vec![f32::NAN; len], vec![f32::NAN; len]);
                m.forward(&p, &mut ws, &obs, Adjacency::Dense(&adj), steps);
                m.backward(&p, &mut ws, dlm, &dv, reach, &mut ga, &mut gc);
                let (mut ra, mut rc) = (vec![f32::NAN; len], vec![f32::NAN; len]);
                m.forward(&p, &mut ws, &obs, Adjacency::Dense(&adj), steps);
                m.backward_reached(&p, &mut ws, dlm, &dv, reach, &mut ra, &mut rc);
                let (mut za, mut zc) = (vec![1f32; len], vec![1f32; len]);
                m.zero_unreached(reach, &mut za, &mut zc);
                for (full, reached, zeroed) in [(&ga, &ra, &za), (&gc, &rc, &zc)] {
                    assert!(zeroed.contains(&0.0), "{arch}: every branch skips some");
                    for i in 0..len {
                        if zeroed[i] == 0.0 {
                            assert!(reached[i].is_nan() && full[i] == 0.0, "{arch} {i}");
                        } else {
                            assert_eq!(full[i].to_bits(), reached[i].to_bits(), "{arch} {i}");
                            assert!(!full[i].is_nan(), "{arch} {i}: not written");
                        }
                    }
                }
            }
        }
    }
}
