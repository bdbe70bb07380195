"""What standard MARL tooling needs of the package: flat infos, the action mask from Python
(exposed and enforced), environments that pickle, policies that give their own scenario and
their logits, and consistent exceptions."""

from __future__ import annotations

import copy
import pickle
import warnings

import numpy as np
import pytest
from conftest import run
from pettingzoo.test import parallel_api_test

import sbppo


def trajectory(env, actions, resets=1):
    """Observations, rewards and infos of `env` stepped with `actions` (a list of dicts), then
    of `resets` further resets: everything a copy must reproduce."""
    out = []
    for a in actions:
        obs, rewards, _, _, infos = env.step(a)
        out.append((obs, rewards, infos))
        if not env.agents:
            break
    for _ in range(resets):
        out.append(env.reset())
    return out


def same(a, b) -> bool:
    """Deep equality of nested dicts, tuples and arrays, arrays compared exactly."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.dtype == b.dtype and np.array_equal(a, b)
    return type(a) is type(b) and a == b


def random_actions(env, rng, steps):
    return [{a: int(rng.integers(sbppo.N_ACTIONS)) for a in env.possible_agents} for _ in range(steps)]


# --- infos ------------------------------------------------------------------------------------


@pytest.mark.parametrize("mask", [False, True, "v2"])
def test_infos_are_flat_numbers_and_arrays(mask):
    env = sbppo.parallel_env(action_mask=mask, episode_length=5)
    _, infos = env.reset(seed=0)
    while env.agents:
        _, _, _, _, infos = env.step(sbppo.heuristic_actions(env))
        for info in infos.values():
            for key, value in info.items():
                assert isinstance(value, (int, float, bool, np.ndarray)), (key, value)
    metrics = env.metrics()
    assert {k: infos["uav_3"][f"episode_{k}"] for k in metrics} == metrics
    assert ("action_mask" in infos["uav_0"]) == bool(mask)


def test_the_mask_is_in_infos_as_int8_and_holds_the_actions_to_it():
    env = sbppo.parallel_env(action_mask=True, connectivity="none")
    rng = np.random.default_rng(5)
    _, infos = env.reset(seed=2)
    replaced = 0
    while env.agents:
        masks = {a: infos[a]["action_mask"] for a in env.agents}
        for m in masks.values():
            assert m.dtype == np.int8 and m.shape == (sbppo.N_ACTIONS,)
            assert set(np.unique(m)) <= {0, 1} and m[0] == 1  # braking is always allowed
        proposed = {a: int(rng.integers(sbppo.N_ACTIONS)) for a in env.agents}
        _, _, _, _, infos = env.step(proposed)
        for a, action in proposed.items():
            # Replaced exactly when the mask of the state it was proposed in removed it.
            assert infos[a]["action_replaced"] == (masks[a][action] == 0)
            replaced += infos[a]["action_replaced"]
        assert infos["uav_0"]["connected"]  # the mask's guarantee, with no shield behind it
    assert replaced > 0
    assert env.metrics()["connectivity"] == 1.0
    # The same random actions without the mask break the swarm.
    env = sbppo.parallel_env(connectivity="none")
    env.reset(seed=2)
    rng = np.random.default_rng(5)
    while env.agents:
        env.step({a: int(rng.integers(sbppo.N_ACTIONS)) for a in env.agents})
    assert env.metrics()["connectivity"] < 1.0


def test_a_replaced_action_is_the_one_a_masked_trace_replays(tmp_path):
    env = sbppo.parallel_env(action_mask="v2", connectivity="none", episode_length=40)
    env.reset(seed=9)
    env.record(tmp_path / "masked.csv")
    rng = np.random.default_rng(1)
    while env.agents:
        env.step({a: int(rng.integers(sbppo.N_ACTIONS)) for a in env.agents})
    assert sbppo.replay(tmp_path / "masked.csv")["steps"] == 40


def test_pettingzoo_api_test_samples_from_the_info_mask():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_api_test(sbppo.parallel_env(episode_length=30, action_mask="v2"), num_cycles=60)


def test_vec_env_mask_is_a_view_and_steps_hold_to_it():
    env = sbppo.VecEnv(seed=3, scenarios=2, action_mask=True, connectivity="none")
    assert sbppo.VecEnv(seed=3, scenarios=2).action_mask is None
    env.reset()
    mask = env.action_mask
    assert mask.shape == (2, 10, sbppo.N_ACTIONS) and mask.dtype == np.int8
    rng = np.random.default_rng(0)
    truncated = False
    while not truncated:
        before = mask.copy()
        proposed = rng.integers(0, sbppo.N_ACTIONS, (2, 10))
        truncated = env.step(proposed)[3]
        removed = np.take_along_axis(before, proposed[..., None], axis=-1)[..., 0] == 0
        assert np.array_equal(env.replaced(), removed)
        assert env.info()["connected"].all()
    assert env.action_mask is mask or np.shares_memory(env.action_mask, mask)


# --- pickling ---------------------------------------------------------------------------------


@pytest.mark.parametrize("config", [{}, {"action_mask": "v2", "connectivity": "repair"}])
def test_a_pickled_env_continues_the_episode_and_the_seeding_bit_for_bit(config):
    rng = np.random.default_rng(0)
    env = sbppo.parallel_env(episode_length=30, **config)
    fresh = pickle.loads(pickle.dumps(env))  # never reset: starts like the original
    assert same(fresh.reset(seed=4), env.reset(seed=4))
    trajectory(env, random_actions(env, rng, 12), resets=0)
    actions = random_actions(env, rng, 40)
    copies = [pickle.loads(pickle.dumps(env)), copy.deepcopy(env)]
    want = trajectory(env, actions, resets=2)
    for c in copies:
        assert same(trajectory(c, actions, resets=2), want)


def test_a_pickled_env_after_its_episode_refuses_steps_and_keeps_rendering():
    env = sbppo.parallel_env(episode_length=6, render_mode="svg")
    env.reset(seed=1)
    while env.agents:
        env.step(sbppo.heuristic_actions(env))
    c = pickle.loads(pickle.dumps(env))
    assert c.agents == [] and c.render() == env.render()
    with pytest.raises(RuntimeError):
        c._core.step(np.zeros(10, dtype=np.int64))
    assert same(c.reset(), env.reset())


def test_a_pickled_vec_env_continues_bit_for_bit():
    env = sbppo.VecEnv(seed=7, scenarios=3, episode_length=20, action_mask=True)
    before = pickle.loads(pickle.dumps(env))
    env.reset()
    before.reset()
    assert np.array_equal(before.obs, env.obs)
    rng = np.random.default_rng(3)
    for _ in range(8):
        env.step(rng.integers(0, sbppo.N_ACTIONS, (3, 10)))
    c = pickle.loads(pickle.dumps(env))
    assert np.array_equal(c.obs, env.obs) and np.array_equal(c.action_mask, env.action_mask)
    for _ in range(12):
        a = rng.integers(0, sbppo.N_ACTIONS, (3, 10))
        for e in (env, c):
            e.step(a)
        assert np.array_equal(c.obs, env.obs) and np.array_equal(c.rewards, env.rewards)
    env.reset()
    c.reset()
    assert np.array_equal(c.obs, env.obs) and c.metrics()["coverage"].tolist() == env.metrics()["coverage"].tolist()


def test_a_damaged_pickle_raises_value_error():
    env = sbppo.parallel_env()
    env.reset(seed=0)
    restore, (config, history, (seed, episode, rng, actions)) = env._core.__reduce__()
    for bad in [
        (seed, episode, (b"short", rng[1], rng[2]), actions),
        (seed, episode, rng, b"\x11" * 10),  # action 17
        (seed, episode, rng, b"\x00" * 11),  # not whole steps
        (seed, episode, rng, b"\x00" * 10 * 101),  # longer than an episode
    ]:
        with pytest.raises(ValueError):
            restore(config, history, bad)


def test_supersuit_concatenates_copies_of_the_env():
    ss = pytest.importorskip("supersuit")
    vec = ss.pettingzoo_env_to_vec_env_v1(sbppo.parallel_env(episode_length=10))
    for cpus in (0, 1):
        envs = ss.concat_vec_envs_v1(vec, 2, num_cpus=cpus, base_class="gymnasium")
        obs, _ = envs.reset(seed=0)
        assert obs.shape == (20, 95)
        for _ in range(12):  # past the end of an episode: the vector env resets itself
            obs, rewards, _, _, _ = envs.step(np.zeros(20, dtype=np.int64))
        assert obs.shape == (20, 95) and np.isfinite(rewards).all()
        envs.close()


# --- policies ---------------------------------------------------------------------------------


def test_make_env_gives_the_training_scenario_and_acting_elsewhere_warns(cli, tmp_path):
    out = tmp_path / "shielded"
    run(cli, "train", "--iterations", 1, "--threads", 1, "--connectivity", "shield",
        "--action-mask", "v2", "--out", out)
    policy = sbppo.Policy.load(out)
    env = policy.make_env()
    assert env.config == policy.env_config
    assert env.config["connectivity"] == "shield" and env.config["action_mask"] == "v2"
    env.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        policy.act_in(env)  # its own scenario: no warning
    other = policy.make_env(connectivity="penalty", action_mask=False)
    assert other.config["penalty_weight"] == sbppo.default_config()["penalty_weight"]
    other.reset(seed=0)
    with pytest.warns(UserWarning, match="safety layer"):
        policy.act_in(other)
    vec = policy.make_vec_env(seed=2, scenarios=2)
    assert vec.config["action_mask"] == "v2" and vec.num_scenarios == 2


def test_logits_are_what_the_actions_are_drawn_from(checkpoint):
    policy = sbppo.Policy.load(checkpoint, seed=1)
    env = sbppo.VecEnv(seed=0, scenarios=3)
    obs, adj = env.reset()
    logits = policy.logits(obs, adj)
    assert logits.shape == (3, 10, sbppo.N_ACTIONS) and logits.dtype == np.float32
    greedy, greedy_logits = policy.act(obs, adj, greedy=True, return_logits=True)
    assert np.array_equal(greedy_logits, logits)
    assert np.array_equal(greedy, logits.argmax(axis=-1))
    # Sampling with logits returned draws the same actions as without.
    a = sbppo.Policy.load(checkpoint, seed=1).act(obs, adj)
    b, _ = sbppo.Policy.load(checkpoint, seed=1).act(obs, adj, return_logits=True)
    assert np.array_equal(a, b)


def test_logits_in_an_env_carry_the_mask(checkpoint):
    policy = sbppo.Policy.load(checkpoint)
    env = sbppo.parallel_env(action_mask=True)
    _, infos = env.reset(seed=3)
    with pytest.warns(UserWarning):
        actions, logits = policy.act_in(env, greedy=True, return_logits=True)
    mask = np.stack([infos[a]["action_mask"] for a in env.agents])
    assert np.array_equal(np.isneginf(logits), mask == 0)
    assert np.array_equal(actions, logits.argmax(axis=-1))
    # Without the mask they are the network's, as `logits` gives them.
    free = sbppo.parallel_env()
    obs, infos = free.reset(seed=3)
    _, logits = policy.act_in(free, return_logits=True)
    want = policy.logits(np.stack([obs[a] for a in free.agents]), infos["uav_0"]["adjacency"])
    assert np.array_equal(logits, want)


# --- exceptions -------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [-1, 2**64, 1.5, True, "1"])
def test_bad_seeds_raise_value_error_everywhere(seed, checkpoint):
    with pytest.raises(ValueError, match="seed"):
        sbppo.parallel_env().reset(seed=seed)
    with pytest.raises(ValueError, match="seed"):
        sbppo.VecEnv(seed=seed)
    with pytest.raises(ValueError, match="seed"):
        sbppo.VecEnv(seed=0).reset(seed=seed)
    with pytest.raises(ValueError, match="seed"):
        sbppo.Policy.load(checkpoint, seed=seed)


def test_numpy_integer_seeds_are_accepted():
    a = sbppo.parallel_env().reset(seed=np.uint64(5))
    b = sbppo.parallel_env().reset(seed=5)
    assert same(a, b)


def test_act_with_a_mask_acts_as_act_in_under_the_envs_mask(checkpoint):
    env = sbppo.parallel_env(action_mask=True)
    obs, infos = env.reset(seed=6)
    in_env, from_obs = sbppo.Policy.load(checkpoint, seed=2), sbppo.Policy.load(checkpoint, seed=2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the checkpoint was trained without the mask
        for _ in range(15):
            mask = np.stack([infos[a]["action_mask"] for a in env.agents])
            o = np.stack([obs[a] for a in env.agents])
            adj = infos["uav_0"]["adjacency"]
            for greedy in (True, False):
                want = in_env.act_in(env, greedy=greedy)
                got, logits = from_obs.act(o, adj, greedy=greedy, return_logits=True, mask=mask)
                assert np.array_equal(got, want)
                assert np.all(mask[np.arange(10), got] == 1)
                assert np.array_equal(np.isneginf(logits), mask == 0)
            obs, _, _, _, infos = env.step(dict(zip(env.agents, want.tolist())))


def test_act_on_a_vec_env_takes_its_mask_view(checkpoint):
    policy = sbppo.Policy.load(checkpoint)
    env = sbppo.VecEnv(seed=1, scenarios=3, action_mask="v2")
    env.reset()
    for _ in range(5):
        actions = policy.act(env.obs, env.adj, mask=env.action_mask)
        chosen = np.take_along_axis(env.action_mask, actions[..., None], axis=-1)
        assert chosen.all()
        env.step(actions)
        assert not env.replaced().any()  # nothing to replace: the policy kept to the mask


@pytest.mark.parametrize("bad,message", [
    (lambda m: m[:, :5], "shape"),
    (lambda m: m.astype(np.float32), "integer or bool"),
    (lambda m: np.zeros_like(m), "allows no action"),
])
def test_bad_masks_raise_value_error(checkpoint, bad, message):
    policy = sbppo.Policy.load(checkpoint)
    env = sbppo.VecEnv(seed=1, scenarios=2, action_mask=True)
    env.reset()
    with pytest.raises(ValueError, match=message):
        policy.act(env.obs, env.adj, mask=bad(env.action_mask))
