"""Python against the Rust library, bit for bit: episodes recorded by `sbppo rollout --trace`
re-run from Python with the same seed and actions (their traces rewritten from Python are the
same bytes, and `sbppo replay` accepts them), the learned policy's actions, the VecEnv's
seeding, and the observations against the independent numpy step of `benches/numpy_env.py`."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

import sbppo
from conftest import CsvTrace, run, same_bits

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benches"))
from numpy_env import NumpyCoverage  # noqa: E402

# (policy, seed, command-line scenario options, the same scenario as keywords)
EPISODES = [
    ("random", 7, [], {}),
    (
        "random",
        11,
        ["--connectivity", "shield", "--undo-penalty", "0.5"],
        {"connectivity": "shield", "undo_penalty": 0.5},
    ),
    (
        "random",
        3,
        [
            "--terminals", "clustered",
            "--individual-reward", "exclusive",
            "--group-reward", "component-average",
        ],
        {
            "terminal_layout": "clustered",
            "individual_reward": "exclusive",
            "group_reward": "component-average",
        },
    ),
    ("heuristic", 5, ["--connectivity", "none"], {"connectivity": "none"}),
    # Under the action mask the CLI holds the heuristic to it, and so does heuristic_actions.
    ("heuristic", 1, ["--action-mask", "on"], {"action_mask": True}),
]


@pytest.mark.parametrize("policy,seed,flags,config", EPISODES)
def test_a_cli_episode_re_runs_bit_for_bit_from_python(cli, tmp_path, policy, seed, flags, config):
    cli_trace, py_trace = tmp_path / "cli.csv", tmp_path / "py.csv"
    run(cli, "rollout", "--policy", policy, "--seed", seed, "--episodes", 1,
        "--trace", cli_trace, *flags)
    rec = CsvTrace(cli_trace)
    # Every reward is explained by its terms, with the simulator's rounding; the undone flags
    # add up to the shield's interventions.
    assert same_bits((rec.individual + rec.group) / rec.energy + rec.link, rec.rewards)
    assert (rec.undone.sum(axis=1) == rec.interventions).all()
    if config.get("action_mask"):
        assert rec.connected.all(), "a policy held to the mask stays connected"

    env = sbppo.parallel_env(**config)
    env.reset(seed=seed)
    env.record(py_trace, policy=policy)
    assert same_bits(env.terminals(), rec.terminals)
    assert same_bits(env.positions(), rec.positions[0])
    assert same_bits(env.velocities(), rec.velocities[0])
    for t, actions in enumerate(rec.actions):
        if policy == "heuristic":
            assert list(sbppo.heuristic_actions(env).values()) == actions.tolist(), f"step {t + 1}"
        _, rewards, terminations, truncations, infos = env.step(
            dict(zip(env.agents, actions.tolist()))
        )
        info = infos["uav_0"]
        assert same_bits(list(rewards.values()), rec.rewards[t]), f"rewards at step {t + 1}"
        assert same_bits(env.positions(), rec.positions[t + 1]), f"positions at step {t + 1}"
        assert same_bits(env.velocities(), rec.velocities[t + 1]), f"velocities at step {t + 1}"
        assert same_bits([infos[a]["energy"] for a in infos], rec.energy[t])
        assert same_bits(info["coverage"], rec.coverage[t])
        assert (info["covered"], info["connected"], info["interventions"]) == (
            rec.covered[t], rec.connected[t], rec.interventions[t])
        assert not any(terminations.values())
        assert all(truncations.values()) == (t + 1 == len(rec.actions))
    assert env.agents == []

    # Recorded from Python, the episode is the command line's file, byte for byte.
    assert py_trace.read_bytes() == cli_trace.read_bytes()
    assert "replay matches" in run(cli, "replay", "--trace", py_trace)
    report = sbppo.replay(cli_trace)
    assert report["steps"] == len(rec.actions)
    assert report["metrics"] == env.metrics()


def test_a_trace_recorded_from_python_replays_in_the_cli(cli, tmp_path):
    path = tmp_path / "mine.csv"
    env = sbppo.parallel_env(n_uavs=6, n_terminals=40, episode_length=30, connectivity="shield")
    env.reset(seed=123)
    env.step(dict.fromkeys(env.agents, 9))  # not from the start: the next episode is recorded
    env.record(path, policy="my-policy")
    env.reset()
    rng = np.random.default_rng(0)
    while env.agents:
        env.step({a: int(rng.integers(17)) for a in env.agents})
    assert "replay matches: 30 steps" in run(cli, "replay", "--trace", path)
    assert "# meta.policy=my-policy\n# meta.seed=123\n# meta.scenario=0\n# meta.episode=1\n" in path.read_text()
    assert sbppo.replay(path)["metrics"] == env.metrics()


def test_the_learned_policy_acts_as_in_the_cli(cli, checkpoint, tmp_path):
    trace = tmp_path / "learned.csv"
    run(cli, "rollout", "--checkpoint", checkpoint, "--seed", 5, "--episodes", 1, "--trace", trace)
    rec = CsvTrace(trace)
    policy = sbppo.Policy.load(checkpoint, seed=5)
    assert (policy.arch, policy.iteration) == ("gcn-shared", 1)
    env = sbppo.parallel_env(**policy.env_config)
    obs, infos = env.reset(seed=5)
    for t, want in enumerate(rec.actions):
        acts = policy.act(np.stack([obs[a] for a in env.agents]), infos["uav_0"]["adjacency"])
        assert acts.tolist() == want.tolist(), f"step {t + 1}"
        obs, _, _, _, infos = env.step(dict(zip(env.agents, acts.tolist())))
    assert same_bits(env.positions(), rec.positions[-1])


def test_a_residual_policy_acts_in_an_environment_as_in_the_cli(cli, tmp_path):
    """A policy that refines the heuristic (warm_start = residual) needs the scenario's state
    for its prior: `act_in(env)` acts as `sbppo rollout --checkpoint` does, under the repair
    filter it was trained with, and `act(obs, adj)` refuses it in a sentence."""
    out = tmp_path / "residual"
    run(cli, "train", "--iterations", 1, "--threads", 1, "--out", out, "--warm-start", "residual",
        "--connectivity", "repair", "--set", "env.scenarios=2")
    trace = tmp_path / "residual.csv"
    run(cli, "rollout", "--checkpoint", out, "--seed", 5, "--episodes", 1, "--trace", trace)
    rec = CsvTrace(trace)
    policy = sbppo.Policy.load(out, seed=5)
    env = sbppo.parallel_env(**policy.env_config)
    obs, infos = env.reset(seed=5)
    with pytest.raises(ValueError, match="refines the heuristic"):
        policy.act(np.stack([obs[a] for a in env.agents]), infos["uav_0"]["adjacency"])
    for t, want in enumerate(rec.actions):
        acts = policy.act_in(env)
        assert acts.tolist() == want.tolist(), f"step {t + 1}"
        env.step(dict(zip(env.agents, acts.tolist())))
    assert same_bits(env.positions(), rec.positions[-1])


def test_greedy_actions_draw_nothing_and_batches_act_like_steps(checkpoint):
    env = sbppo.VecEnv(seed=1)
    obs, adj = env.reset()
    a, b = sbppo.Policy.load(checkpoint, seed=9), sbppo.Policy.load(checkpoint.parent, seed=9)
    greedy = a.act(obs, adj, greedy=True)
    assert greedy.shape == (5, 10) and greedy.dtype == np.int64
    assert np.array_equal(greedy, a.act(obs, adj, greedy=True))
    # Sampling five scenarios at once draws as five single steps in order.
    batch = a.act(obs, adj)
    assert np.array_equal(batch, np.stack([b.act(obs[k], adj[k]) for k in range(5)]))
    # Strided views read the same values.
    assert np.array_equal(a.act(obs[::2], adj[::2], greedy=True), greedy[::2])


def test_vec_env_scenarios_are_the_libraries_streams():
    # Scenario 0 of a VecEnv seeded S is the scenario of `sbppo rollout --seed S` (stream
    # Scenario(0)); the others have their own streams.
    vec, one = sbppo.VecEnv(seed=7, episode_length=20), sbppo.parallel_env(episode_length=20)
    rng = np.random.default_rng(1)
    for episode in range(2):
        vec.reset(seed=7 if episode == 0 else None)
        one.reset(seed=7 if episode == 0 else None)
        assert same_bits(vec.positions()[0], one.positions())
        assert not same_bits(vec.positions()[1], vec.positions()[0])
        while one.agents:
            actions = rng.integers(0, 17, size=(5, 10))
            vec.step(actions)
            _, rewards, _, truncations, _ = one.step(dict(zip(one.agents, actions[0].tolist())))
            assert same_bits(vec.rewards[0], list(rewards.values()))
            assert np.array_equal(vec.obs[0], one._core.obs)
            assert np.array_equal(vec.adj[0], one._core.adj)
        assert vec.truncated
        assert {k: v[0] for k, v in vec.metrics().items()} == one.metrics()


def f32_bits(a):
    return np.asarray(a, dtype=np.float32).view(np.uint32)


@pytest.mark.parametrize(
    "config",
    [
        {},
        {"connectivity": "none", "terminal_layout": "clustered"},
        {"n_uavs": 7, "n_terminals": 60, "map_size": 150.0, "uav_slots": 3,
         "sensed_terminals": 4, "penalty_weight": 2.0},
    ],
)
def test_observations_rewards_and_states_match_an_independent_numpy_step(config):
    env = sbppo.VecEnv(seed=4, episode_length=40, **config)
    obs, adj = env.reset()
    ref = NumpyCoverage(env.config, env.terminals(), env.positions(), env.velocities())
    rng = np.random.default_rng(2)
    for t in range(env.episode_length + 1):
        want_obs, want_adj = ref.observe()
        assert np.array_equal(f32_bits(obs), f32_bits(want_obs)), f"observations at step {t}"
        assert np.array_equal(adj, want_adj), f"adjacency at step {t}"
        if t == env.episode_length:
            break
        # Half heuristic (a connected, covering swarm), half random (broken links, walls).
        actions = env.heuristic_actions() if t % 2 else rng.integers(0, 17, size=obs.shape[:2])
        obs, adj, rewards, _ = env.step(actions)
        want = ref.step(actions)
        assert same_bits(rewards, want), f"rewards at step {t + 1}"
        assert same_bits(env.positions(), ref.pos) and same_bits(env.velocities(), ref.vel)
        assert same_bits(env.energy(), ref.energy)
        assert np.array_equal(env.info()["covered"], ref.covered)
        assert np.array_equal(env.info()["connected"], ref.connected)
