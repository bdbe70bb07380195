"""TorchRL MAPPO on `sbppo.parallel_env`, through TorchRL's own `PettingZooWrapper` (no
custom wrapper): a shared-parameter actor and a centralised critic (`MultiAgentMLP`),
`ClipPPOLoss` with GAE, and a `Collector`, as in TorchRL's multi-agent PPO tutorial.

    pip install torchrl    # brings torch
    python python/examples/torchrl_mappo.py --frames 100000

The scenario is the paper's under the shield (exclusive + component-average reward). With
`--action-mask` the env runs mask v2 and the wrapper masks the actor's distribution with
the `action_mask` of every agent's infos. It prints the mean episode reward and coverage of
each batch.
"""

from __future__ import annotations

import argparse

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.data.replay_buffers import ReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.data.replay_buffers.storages import LazyTensorStorage
from torchrl.envs import PettingZooWrapper
from torchrl.envs.utils import check_env_specs
from torchrl.modules import MaskedCategorical, MultiAgentMLP, ProbabilisticActor
from torchrl.objectives import ClipPPOLoss, ValueEstimators

import sbppo

GROUP = "uav"  # TorchRL groups uav_0 ... uav_9 by their name's prefix


def make_env(action_mask: bool, seed: int) -> PettingZooWrapper:
    scenario = sbppo.parallel_env(
        connectivity="shield",
        individual_reward="exclusive",
        group_reward="component-average",
        action_mask="v2" if action_mask else False,
    )
    return PettingZooWrapper(env=scenario, categorical_actions=True, seed=seed)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=100_000, help="env steps (x10 agents)")
    parser.add_argument("--batch", type=int, default=2_000, help="env steps per update")
    parser.add_argument("--action-mask", action="store_true")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.manual_seed(args.seed)
    torch.set_num_threads(1)  # networks this small run fastest on one thread

    env = make_env(args.action_mask, args.seed)
    check_env_specs(env)
    n_agents = len(env.group_map[GROUP])
    obs_dim = env.observation_spec[GROUP, "observation"].shape[-1]

    actor_net = MultiAgentMLP(n_agent_inputs=obs_dim, n_agent_outputs=sbppo.N_ACTIONS,
                              n_agents=n_agents, centralised=False, share_params=True,
                              depth=2, num_cells=128, activation_class=nn.Tanh)
    in_keys, dist_keys = [(GROUP, "observation")], {"logits": (GROUP, "logits")}
    if args.action_mask:
        dist_keys["mask"] = (GROUP, "action_mask")
    actor = ProbabilisticActor(
        TensorDictModule(actor_net, in_keys=in_keys, out_keys=[(GROUP, "logits")]),
        in_keys=dist_keys,
        out_keys=[(GROUP, "action")],
        distribution_class=MaskedCategorical if args.action_mask else torch.distributions.Categorical,
        return_log_prob=True,
        log_prob_key=(GROUP, "action_log_prob"),
    )
    critic_net = MultiAgentMLP(n_agent_inputs=obs_dim, n_agent_outputs=1, n_agents=n_agents,
                               centralised=True, share_params=True, depth=2, num_cells=128,
                               activation_class=nn.Tanh)
    critic = TensorDictModule(critic_net, in_keys=in_keys, out_keys=[(GROUP, "state_value")])

    collector = Collector(env, actor, frames_per_batch=args.batch, total_frames=args.frames,
                          auto_register_policy_transforms=False)
    buffer = ReplayBuffer(storage=LazyTensorStorage(args.batch),
                          sampler=SamplerWithoutReplacement(), batch_size=args.batch // 4)
    loss = ClipPPOLoss(actor_network=actor, critic_network=critic, clip_epsilon=0.2,
                       entropy_coeff=0.01, normalize_advantage=False)
    loss.set_keys(reward=(GROUP, "reward"), action=(GROUP, "action"),
                  sample_log_prob=(GROUP, "action_log_prob"), value=(GROUP, "state_value"),
                  done=(GROUP, "done"), terminated=(GROUP, "terminated"))
    loss.make_value_estimator(ValueEstimators.GAE, gamma=0.95, lmbda=0.95)
    optimiser = torch.optim.Adam(loss.parameters(), lr=3e-4)

    for k, batch in enumerate(collector):
        with torch.no_grad():
            loss.value_estimator(batch, params=loss.critic_network_params,
                                 target_params=loss.target_critic_network_params)
        buffer.extend(batch.reshape(-1))
        for _ in range(4):  # epochs
            for _ in range(4):  # minibatches
                parts = loss(buffer.sample())
                total = parts["loss_objective"] + parts["loss_critic"] + parts["loss_entropy"]
                optimiser.zero_grad()
                total.backward()
                nn.utils.clip_grad_norm_(loss.parameters(), 0.5)
                optimiser.step()
        collector.update_policy_weights_()
        info = batch["next", GROUP, "info"]
        ended = batch["next", "done"].squeeze(-1)
        if ended.any():
            coverage = info["episode_coverage"][ended][:, 0].mean().item()
            reward = info["episode_reward"][ended][:, 0].mean().item()
            print(f"batch {k:3d}: {int(ended.sum())} episodes, reward {reward:8.1f}, "
                  f"coverage {coverage:.3f}")
    collector.shutdown()


if __name__ == "__main__":
    main()
