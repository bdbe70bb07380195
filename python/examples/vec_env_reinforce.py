"""A training loop on `sbppo.VecEnv` with numpy alone: one linear softmax policy shared by
every UAV, trained with REINFORCE (discounted reward-to-go, normalised per iteration) on
the paper's scenario under the shield, in the exclusive + component-average reward.

    python python/examples/vec_env_reinforce.py --iterations 200

Each iteration is one episode (100 steps) in each of the 5 scenarios; it prints the mean
episode reward and coverage, which rise from the random start. The arrays `VecEnv` returns
are views rewritten by every step, hence the copies kept for the update.
"""

from __future__ import annotations

import argparse

import numpy as np

import sbppo


def softmax(z: np.ndarray) -> np.ndarray:
    z = z - z.max(axis=-1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=-1, keepdims=True)


def train(iterations: int = 200, seed: int = 0, lr: float = 2.0, gamma: float = 0.95):
    """Trains the policy; returns the per-iteration mean episode reward and coverage."""
    env = sbppo.VecEnv(
        seed=seed,
        connectivity="shield",
        individual_reward="exclusive",
        group_reward="component-average",
    )
    s, n, d, k = env.num_scenarios, env.n_agents, env.obs_dim, sbppo.N_ACTIONS
    rng = np.random.default_rng(seed)
    weights = np.zeros((d + 1, k))  # the observation and a bias, to 17 logits
    history = []
    for iteration in range(iterations):
        obs, _ = env.reset()
        inputs, probs, actions, rewards = [], [], [], []
        truncated = False
        while not truncated:
            x = np.concatenate([obs.reshape(s * n, d), np.ones((s * n, 1))], axis=1)
            p = softmax(x @ weights)
            a = (p.cumsum(axis=1) > rng.random((s * n, 1))).argmax(axis=1)
            inputs.append(x)
            probs.append(p)
            actions.append(a)
            obs, _, r, truncated = env.step(a.reshape(s, n))
            rewards.append(r.reshape(-1).copy())
        returns = np.zeros_like(np.array(rewards))
        running = np.zeros(s * n)
        for t in reversed(range(len(rewards))):
            running = rewards[t] + gamma * running
            returns[t] = running
        advantage = (returns - returns.mean()) / (returns.std() + 1e-8)
        grad = np.zeros_like(weights)
        for x, p, a, adv in zip(inputs, probs, actions, advantage):
            score = -p
            score[np.arange(len(a)), a] += 1.0  # d log pi(a) / d logits
            grad += x.T @ (score * adv[:, None])
        weights += lr * grad / advantage.size
        m = env.metrics()
        history.append((float(m["reward"].mean()), float(m["coverage"].mean())))
        if iteration % 10 == 0 or iteration == iterations - 1:
            print(f"iteration {iteration:4d}: reward {history[-1][0]:8.1f}, coverage {history[-1][1]:.3f}")
    return history


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    history = train(args.iterations, args.seed)
    first, last = np.mean(history[:10], axis=0), np.mean(history[-10:], axis=0)
    print(f"first 10 iterations: reward {first[0]:.1f}, coverage {first[1]:.3f}")
    print(f"last 10 iterations:  reward {last[0]:.1f}, coverage {last[1]:.3f}")


if __name__ == "__main__":
    main()
