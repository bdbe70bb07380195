"""Stable-Baselines3 PPO with parameter sharing on `sbppo.parallel_env`, through SuperSuit
(PettingZoo's own SB3 tutorial pattern): every UAV of every copy of the env is one entry of
an SB3 vector env, so one MLP policy acts for all of them.

    pip install stable-baselines3 supersuit    # brings torch
    python python/examples/sb3_supersuit.py --timesteps 200000

It trains in the paper's scenario under the shield (exclusive + component-average reward),
then evaluates the policy on 5 held-out episodes beside the random and heuristic baselines.
"""

from __future__ import annotations

import argparse

import numpy as np
import supersuit as ss
from stable_baselines3 import PPO
from stable_baselines3.common.utils import set_random_seed

import sbppo

SCENARIO = dict(
    connectivity="shield",
    individual_reward="exclusive",
    group_reward="component-average",
)


def evaluate(act, episodes: int = 5, seed: int = 1_000_000) -> dict:
    """Mean episode metrics of `act(env, obs) -> {agent: action}` on held-out seeds."""
    runs = []
    for e in range(episodes):
        env = sbppo.parallel_env(**SCENARIO)
        obs, _ = env.reset(seed=seed + e)
        while env.agents:
            obs, *_ = env.step(act(env, obs))
        runs.append(env.metrics())
    return {k: float(np.mean([r[k] for r in runs])) for k in runs[0]}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=200_000, help="agent-steps to train")
    parser.add_argument("--copies", type=int, default=4, help="copies of the env")
    parser.add_argument("--cpus", type=int, default=1, help="worker processes for the copies")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    env = ss.pettingzoo_env_to_vec_env_v1(sbppo.parallel_env(**SCENARIO))
    env = ss.concat_vec_envs_v1(env, args.copies, num_cpus=args.cpus, base_class="stable_baselines3")
    # SB3's `PPO(seed=...)` calls `env.seed`, which SuperSuit's vector envs lack: seed torch
    # here, and the copies through a first reset (copy i from seed + i, then each its own
    # sequence of maps).
    set_random_seed(args.seed)
    env.venv.reset(seed=args.seed)
    model = PPO("MlpPolicy", env, n_steps=100, batch_size=1000, n_epochs=4, learning_rate=3e-4,
                gamma=0.95, ent_coef=0.01, verbose=0)
    model.learn(total_timesteps=args.timesteps)
    env.close()

    rng = np.random.default_rng(0)
    policies = {
        "random": lambda env, obs: {a: int(rng.integers(sbppo.N_ACTIONS)) for a in env.agents},
        "heuristic": lambda env, obs: sbppo.heuristic_actions(env),
        "sb3 ppo": lambda env, obs: dict(zip(env.agents, model.predict(
            np.stack([obs[a] for a in env.agents]), deterministic=False)[0].tolist())),
    }
    print(f"trained {args.timesteps} agent-steps; held-out episodes (seeds 1,000,000+):")
    for name, act in policies.items():
        m = evaluate(act)
        print(f"{name:>10}: coverage {m['coverage']:.3f}, reward {m['reward']:8.1f}, "
              f"connectivity {m['connectivity']:.3f}, undone per episode {m['interventions']:.0f}")


if __name__ == "__main__":
    main()
