"""The PettingZoo and VecEnv interfaces: PettingZoo's own API and seed tests, spaces, the
global state, infos, rendering, the configuration keywords and the in-place buffers."""

from __future__ import annotations

import gc
import warnings

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

import sbppo


def test_pettingzoo_parallel_api_test_passes():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the test warns where it is not satisfied
        parallel_api_test(sbppo.parallel_env(episode_length=30), num_cycles=100)


def test_pettingzoo_seed_test_passes():
    parallel_seed_test(lambda: sbppo.parallel_env(episode_length=30, connectivity="shield"))


def test_spaces_hold_every_observation_and_the_state_is_own_then_all():
    env = sbppo.parallel_env()
    assert env.possible_agents == [f"uav_{i}" for i in range(10)]
    assert env.action_space("uav_3").n == sbppo.N_ACTIONS == 17
    assert env.observation_space("uav_3").shape == (95,)
    obs, _ = env.reset(seed=2)
    for _ in range(30):
        for a, o in obs.items():
            assert env.observation_space(a).contains(o), a
        obs, *_ = env.step({a: env.action_space(a).sample() for a in env.agents})
    state = env.state()
    assert state.shape == env.state_space.shape == (10, 11 * 95)
    assert env.state_space.contains(state)
    everyone = np.concatenate([obs[a] for a in env.possible_agents])
    for i, a in enumerate(env.possible_agents):
        assert np.array_equal(state[i], np.concatenate([obs[a], everyone]))


def test_observations_and_infos_are_copies_that_outlive_the_step():
    env = sbppo.parallel_env()
    obs, infos = env.reset(seed=0)
    first, first_adj = obs["uav_0"].copy(), infos["uav_0"]["adjacency"].copy()
    for _ in range(5):
        env.step(dict.fromkeys(env.agents, 12))
    assert np.array_equal(obs["uav_0"], first)
    assert np.array_equal(infos["uav_0"]["adjacency"], first_adj)


def episode_of(info: dict) -> dict:
    return {k[len("episode_"):]: v for k, v in info.items() if k.startswith("episode_")}


def test_infos_carry_the_adjacency_the_step_and_the_episode_metrics():
    env = sbppo.parallel_env(connectivity="shield")
    _, infos = env.reset(seed=4)
    assert episode_of(infos["uav_0"]) == {
        "reward": 0.0, "coverage": 0.0, "energy": 0.0, "connectivity": 0.0, "interventions": 0,
    }
    total = 0
    while env.agents:
        _, _, _, _, infos = env.step({a: 9 + i % 8 for i, a in enumerate(env.agents)})
        info = infos["uav_0"]
        adj = info["adjacency"]
        assert adj.shape == (10, 10) and adj.dtype == np.float32
        assert np.array_equal(adj, adj.T) and np.all(np.diag(adj) == 1)
        assert info["connected"]  # the shield's guarantee
        total += info["interventions"]
    episode = episode_of(info)
    assert episode["connectivity"] == 1.0 and episode["interventions"] == total > 0
    assert episode == env.metrics()


def test_render_draws_the_scene_as_svg():
    env = sbppo.parallel_env(render_mode="svg")
    env.reset(seed=1)
    for _ in range(3):
        env.step(dict.fromkeys(env.agents, 1))
    svg = env.render()
    assert svg.startswith("<svg") and "step 3" in svg
    quiet = sbppo.parallel_env()
    quiet.reset(seed=1)
    with pytest.warns(UserWarning, match="render_mode='svg'"):
        assert quiet.render() is None
    with pytest.raises(ValueError, match="render_mode"):
        sbppo.parallel_env(render_mode="human")


@pytest.mark.parametrize(
    "config",
    [
        {},
        {"connectivity": "shield", "undo_penalty": 0.25, "terminal_layout": "clustered",
         "clusters": 2, "sigma": 0.05, "separation": 0.3},
        {"connectivity": "none", "individual_reward": "exclusive",
         "group_reward": "component-average", "uav_slots": 4, "n_uavs": 12, "scenarios": 2},
        {"connectivity": "repair", "change_penalty": 0.5, "action_mask": "v2"},
    ],
)
def test_every_config_keyword_round_trips(config):
    full = {**sbppo.default_config(), **config}
    if full["connectivity"] != "penalty":
        del full["penalty_weight"]
    assert set(full) <= set(sbppo.CONFIG_KEYS)
    assert sbppo.parallel_env(**config).config == full
    assert sbppo.VecEnv(**config).config == full
    assert sbppo.parallel_env(**full).config == full


def test_the_default_config_is_the_papers_scenario():
    c = sbppo.default_config()
    assert (c["map_size"], c["n_uavs"], c["n_terminals"], c["episode_length"]) == (200.0, 10, 120, 100)
    assert (c["coverage_radius"], c["sensing_radius"], c["comm_range"]) == (15.0, 19.0, 30.0)
    assert (c["connectivity"], c["penalty_weight"]) == ("penalty", 5.0)


def test_vec_env_buffers_are_written_in_place():
    env = sbppo.VecEnv(seed=3, scenarios=3, episode_length=5)
    obs, adj = env.reset()
    assert obs.shape == (3, 10, 95) and obs.dtype == np.float32
    assert adj.shape == (3, 10, 10) and env.rewards.shape == (3, 10)
    assert np.all(obs[:, :, 30] == 0.0)  # v_x / v_max: the swarm starts at rest
    out = env.step(np.full((3, 10), 9, dtype=np.int32))  # full thrust east
    assert out[0] is obs and out[1] is adj and out[2] is env.rewards
    assert np.all(obs[:, :, 30] == 0.5)  # seen through the same array
    steps = 1
    while not env.truncated:
        env.step(env.heuristic_actions())
        steps += 1
    assert steps == 5 == env.steps
    state = env.state()
    assert state.shape == (3, 10, 11 * 95)
    assert np.array_equal(state[1, 2], np.concatenate([obs[1, 2], obs[1].ravel()]))
    # A view keeps its env alive.
    rewards, want = env.rewards, env.rewards.copy()
    del env, obs, adj, out
    gc.collect()
    assert np.array_equal(rewards, want)


def test_vec_env_adjacency_stays_dense_above_the_cores_dense_limit():
    # Above 32 UAVs the core steps on neighbour lists alone; the bindings keep `adj` a dense
    # (scenarios, n, n) view, written every step: symmetric 0/1, unit diagonal, links within 30.
    env = sbppo.VecEnv(seed=2, scenarios=1, n_uavs=40, n_terminals=480, map_size=400.0,
                       uav_slots=9, episode_length=3)
    _, adj = env.reset()
    assert adj.shape == (1, 40, 40)
    for _ in range(2):
        env.step(env.heuristic_actions())
        p = env.positions()[0]
        d2 = ((p[:, None, :] - p[None, :, :]) ** 2).sum(-1)
        assert np.array_equal(adj[0], (d2 <= 900.0).astype(np.float32))


def test_vec_env_metrics_and_info_are_per_scenario():
    env = sbppo.VecEnv(seed=0, scenarios=4, episode_length=10)
    env.reset()
    while not env.truncated:
        env.step(env.heuristic_actions())
    m = env.metrics()
    assert set(m) == {"reward", "coverage", "energy", "connectivity", "interventions"}
    assert all(v.shape == (4,) for v in m.values())
    assert env.info()["covered"].shape == (4,)
    assert env.positions().shape == (4, 10, 2) and env.terminals().shape == (4, 120, 2)
