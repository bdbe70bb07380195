//! Gradient routing of the shared backbone (§3.2.3; docs/scenario.md §2.3 and the "gradient
//! clipping" row of docs/scenario.md §3): each loss branch's gradient is clipped to its global norm
//! over the parameters it updates, and the routing decides which branch (or both) updates the
//! shared backbone.

use serde::{Deserialize, Serialize};

use crate::nn::{Owner, ParamLayout, Scalar, SharedReach, clip_grad_norm};

/// Which loss updates the shared backbone (docs/scenario.md §2.3): `critic` (default, the paper's
/// §3.2.2), `both` (sum of the two clipped branch gradients) or `actor`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Routing {
    /// Only the critic loss updates the shared part (default).
    #[default]
    Critic,
    /// Both losses update it.
    Both,
    /// Only the actor loss updates it.
    Actor,
}

impl Routing {
    /// The owners whose parameters the actor-branch buffer updates (and is clipped over).
    pub fn actor_owners(self) -> &'static [Owner] {
        match self {
            Routing::Critic => &[Owner::Actor],
            Routing::Both | Routing::Actor => &[Owner::Actor, Owner::Shared],
        }
    }

    /// The owners whose parameters the critic-branch buffer updates (and is clipped over).
    pub fn critic_owners(self) -> &'static [Owner] {
        match self {
            Routing::Actor => &[Owner::Critic],
            Routing::Both | Routing::Critic => &[Owner::Critic, Owner::Shared],
        }
    }

    /// Which heads' gradients the backward pass must carry into a shared backbone: the one
    /// this routing discards is skipped.
    pub fn reach(self) -> SharedReach {
        SharedReach {
            actor: self != Routing::Critic,
            critic: self != Routing::Actor,
        }
    }
}

crate::named!(Routing, "routing", "gradient routing", [
    Critic => "critic",
    Both => "both",
    Actor => "actor",
]);

/// Writes into `out` the one gradient the optimiser applies (docs/scenario.md §3): actor-owned
/// tensors take `actor`, critic-owned take `critic`, shared take `critic` (`Routing::Critic`),
/// `actor` (`Routing::Actor`) or `actor + critic` (`Routing::Both`). No clipping; see
/// [`clip_and_combine`].
pub fn combine<T: Scalar>(
    layout: &ParamLayout,
    routing: Routing,
    actor: &[T],
    critic: &[T],
    out: &mut [T],
) {
    let n = layout.len();
    assert!(
        actor.len() == n && critic.len() == n && out.len() == n,
        "ppo: gradient buffers do not match the layout"
    );
    for t in layout.tensors() {
        let r = t.range();
        match (t.owner, routing) {
            (Owner::Actor, _) | (Owner::Shared, Routing::Actor) => {
                out[r.clone()].copy_from_slice(&actor[r]);
            }
            (Owner::Critic, _) | (Owner::Shared, Routing::Critic) => {
                out[r.clone()].copy_from_slice(&critic[r]);
            }
            (Owner::Shared, Routing::Both) => {
                for ((o, a), c) in out[r.clone()]
                    .iter_mut()
                    .zip(&actor[r.clone()])
                    .zip(&critic[r])
                {
                    *o = *a + *c;
                }
            }
        }
    }
}

/// The pre-clip norms returned by [`clip_and_combine`].
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct GradNorms {
    /// Norm of the actor-branch buffer over [`Routing::actor_owners`], before clipping.
    pub actor: f64,
    /// Norm of the critic-branch buffer over [`Routing::critic_owners`], before clipping.
    pub critic: f64,
}

/// docs/scenario.md §3's gradient clipping in one call: clips the actor buffer to `max_norm` (0.5
/// by default) over the parameters it updates under `routing` ([`Routing::actor_owners`]), the
/// critic buffer likewise ([`Routing::critic_owners`]), both in place, then [`combine`]s them into
/// `out`. Returns both pre-clip norms.
pub fn clip_and_combine<T: Scalar>(
    layout: &ParamLayout,
    routing: Routing,
    max_norm: f64,
    actor: &mut [T],
    critic: &mut [T],
    out: &mut [T],
) -> GradNorms {
    let a = clip_grad_norm(layout, actor, routing.actor_owners(), max_norm);
    let c = clip_grad_norm(layout, critic, routing.critic_owners(), max_norm);
    combine(layout, routing, actor, critic, out);
    GradNorms {
        actor: a,
        critic: c,
    }
}
