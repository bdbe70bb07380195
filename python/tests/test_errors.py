"""Bad input from Python is a Python exception carrying the library's one-line message, and
nothing steps on a refused call."""

from __future__ import annotations

import numpy as np
import pytest

import sbppo
from conftest import run


@pytest.mark.parametrize(
    "config,message",
    [
        ({"n_uav": 3}, r"unknown config key `n_uav` \(valid: map_size, n_uavs, "),
        ({"comm_range": -1}, r"invalid config: env\.comm_range: must be a positive finite number, got -1"),
        ({"n_uavs": 0}, r"invalid config: env\.n_uavs: must be in 1\.\.=4096, got 0"),
        ({"n_uavs": -3}, r"n_uavs must be a non-negative integer, got -3"),
        ({"n_uavs": 2.5}, r"n_uavs must be a non-negative integer, got 2\.5"),
        ({"map_size": "big"}, r"map_size must be a number, got 'big'"),
        ({"drag": True}, r"drag must be a number, got True"),
        ({"connectivity": "soft"}, r"unknown connectivity mode `soft` \(valid: penalty, shield, repair, none\)"),
        ({"connectivity": 1}, r"connectivity must be a string, got 1"),
        ({"undo_penalty": 1.0}, r"undo_penalty needs connectivity='shield'"),
        ({"connectivity": "none", "penalty_weight": 1.0}, r"penalty_weight needs connectivity='penalty'"),
        ({"sigma": 0.2}, r"sigma needs terminal_layout='clustered'"),
        ({"scenarios": 1000, "n_terminals": 1_000_000}, r"invalid config: env\.scenarios: implies"),
    ],
)
def test_invalid_configs_raise_value_error_naming_the_key(config, message):
    for make in (sbppo.parallel_env, sbppo.VecEnv):
        with pytest.raises(ValueError, match=message):
            make(**config)


def test_steps_out_of_order_raise_runtime_error():
    env = sbppo.parallel_env(episode_length=3)
    with pytest.raises(RuntimeError, match="episode: step before reset"):
        env.step({})
    env.reset(seed=0)
    for _ in range(3):
        env.step(dict.fromkeys(env.agents, 0))
    assert env.agents == []
    with pytest.raises(RuntimeError, match="episode: the episode ended after 3 steps; reset first"):
        env.step({})
    vec = sbppo.VecEnv(episode_length=2)
    with pytest.raises(RuntimeError, match="episode: step before reset"):
        vec.step(np.zeros((5, 10), dtype=np.int64))
    vec.reset()
    for _ in range(2):
        vec.step(np.zeros((5, 10), dtype=np.int64))
    with pytest.raises(RuntimeError, match="ended after 2 steps"):
        vec.step(np.zeros((5, 10), dtype=np.int64))
    with pytest.raises(RuntimeError, match="not been reset"):
        sbppo.VecEnv().heuristic_actions()
    with pytest.raises(RuntimeError, match="not been reset"):
        sbppo.parallel_env()._core.heuristic_actions()


@pytest.mark.parametrize(
    "change,message",
    [
        (lambda a: a.pop("uav_4"), r"no action for agent uav_4"),
        (lambda a: a.update(uav_99=0), r"an action for unknown agent 'uav_99'"),
        (lambda a: a.update(uav_2=17), r"invalid argument: action 17 of uav_2 is not in 0\.\.17"),
        (lambda a: a.update(uav_2=-1), r"action -1 of uav_2 is not in 0\.\.17"),
        (lambda a: a.update(uav_0=2**70), r"the action of uav_0 must be an integer"),
        (lambda a: a.update(uav_0=1.0), r"the action of uav_0 must be an integer, got 1\.0"),
        (lambda a: a.update(uav_0=np.float32(3)), r"the action of uav_0 must be an integer"),
        (lambda a: a.update(uav_0=True), r"the action of uav_0 must be an integer, got True"),
        (lambda a: a.update(uav_0="3"), r"the action of uav_0 must be an integer, got '3'"),
    ],
)
def test_invalid_dict_actions_raise_value_error_and_nothing_moves(change, message):
    env = sbppo.parallel_env()
    env.reset(seed=1)
    env.step(dict.fromkeys(env.agents, 10))
    before = env.positions()
    actions = dict.fromkeys(env.agents, 3)
    change(actions)
    with pytest.raises(ValueError, match=message):
        env.step(actions)
    assert np.array_equal(env.positions(), before) and env._core.steps == 1
    # Numpy integers are actions too.
    env.step({a: np.int32(3) for a in env.agents})


@pytest.mark.parametrize(
    "actions,message",
    [
        (np.zeros(50, dtype=np.int64), r"actions must have shape \[5, 10\], got \[50\]"),
        (np.zeros((5, 10, 1), dtype=np.int64), r"actions must have shape \[5, 10\], got \[5, 10, 1\]"),
        (np.zeros((5, 10)), r"actions must be an integer array, got dtype float64"),
        (np.zeros((5, 10), dtype=bool), r"actions must be an integer array, got dtype bool"),
        ([[0] * 10] * 5, r"actions must be a numpy integer array of shape \[5, 10\], got \[\[0,"),
        (np.full((5, 10), 17, dtype=np.uint8), r"action 17 of uav 0 of scenario 0 is not in 0\.\.17"),
    ],
)
def test_invalid_vec_actions_raise_value_error_and_no_scenario_steps(actions, message):
    env = sbppo.VecEnv(seed=2)
    env.reset()
    before = env.positions()
    with pytest.raises(ValueError, match=message):
        env.step(actions)
    assert np.array_equal(env.positions(), before) and env.steps == 0


def test_one_bad_action_in_the_last_scenario_stops_them_all():
    env = sbppo.VecEnv(seed=2)
    env.reset()
    actions = np.full((5, 10), 9, dtype=np.int16)
    actions[4, 7] = -2
    with pytest.raises(ValueError, match=r"action -2 of uav 7 of scenario 4 is not in 0\.\.17"):
        env.step(actions)
    assert env.steps == 0 and np.all(env.velocities() == 0.0)
    env.step(actions[:, ::-1].clip(0))  # strided input is read in its logical order
    assert env.steps == 1


def test_foreign_corrupt_and_missing_checkpoints_raise(checkpoint, tmp_path):
    foreign = tmp_path / "foreign.bin"
    foreign.write_text("not a checkpoint at all")
    with pytest.raises(ValueError, match=r"invalid checkpoint: .*foreign.bin: not an sbppo checkpoint"):
        sbppo.Policy.load(foreign)
    corrupt = tmp_path / "corrupt.bin"
    data = bytearray(checkpoint.read_bytes())
    data[100] ^= 0x10
    corrupt.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="corrupted: checksum mismatch"):
        sbppo.Policy.load(corrupt)
    truncated = tmp_path / "truncated.bin"
    truncated.write_bytes(bytes(data[:-5]))
    with pytest.raises(ValueError, match="truncated"):
        sbppo.Policy.load(truncated)
    with pytest.raises(OSError, match="i/o error: .*missing.bin"):
        sbppo.Policy.load(tmp_path / "missing.bin")
    with pytest.raises(RuntimeError, match="holds no run"):
        sbppo.Policy.load(tmp_path)


def test_policy_inputs_of_the_wrong_shape_or_dtype_raise(checkpoint):
    policy = sbppo.Policy.load(checkpoint)
    obs, adj = np.zeros((10, 95), np.float32), np.eye(10, dtype=np.float32)
    assert policy.act(obs, adj).shape == (10,)
    with pytest.raises(ValueError, match=r"obs must be a float32 array of shape \(\.\.\., 10, 95\), got float64 of shape \[10, 95\]"):
        policy.act(obs.astype(np.float64), adj)
    with pytest.raises(ValueError, match=r"obs must be .* got float32 of shape \[10, 94\]"):
        policy.act(obs[:, :94], adj)
    with pytest.raises(ValueError, match=r"adj must be a float32 array of shape \(\.\.\., 10, 10\)"):
        policy.act(obs, np.eye(9, dtype=np.float32))
    with pytest.raises(ValueError, match="differ in their leading dimensions"):
        policy.act(np.zeros((2, 10, 95), np.float32), adj)
    with pytest.raises(ValueError, match=r"got None"):
        policy.act(None, adj)
    # An observation of another scenario size is refused, not misread.
    small = sbppo.parallel_env(n_uavs=5)
    small.reset(seed=0)
    with pytest.raises(ValueError, match="obs must be"):
        policy.act(small._core.obs, small._core.adj)


def test_bad_traces_raise(cli, tmp_path):
    good = tmp_path / "good.csv"
    run(cli, "rollout", "--policy", "random", "--seed", 1, "--episodes", 1, "--trace", good)
    lines = good.read_text().splitlines(keepends=True)
    row = next(i for i, l in enumerate(lines) if l.startswith("uav,3,2,"))
    cells = lines[row].split(",")
    cells[8] = repr(float(cells[8]) + 1.0)  # the reward of uav 2 at step 3
    tampered = tmp_path / "tampered.csv"
    tampered.write_text("".join(lines[:row] + [",".join(cells)] + lines[row + 1:]))
    with pytest.raises(ValueError, match=r"replay differs at step 3: uav 2 reward: recorded"):
        sbppo.replay(tampered)
    junk = tmp_path / "junk.csv"
    junk.write_text("kind,step\n")
    with pytest.raises(ValueError, match="invalid trace: .*junk.csv"):
        sbppo.replay(junk)
    with pytest.raises(OSError):
        sbppo.replay(tmp_path / "missing.csv")
    env = sbppo.parallel_env()
    with pytest.raises(ValueError, match="is not a directory"):
        env.record(tmp_path / "no" / "such" / "dir.csv")


def test_importing_the_source_folder_says_what_happened(tmp_path):
    # What `python` started inside the repository's python/ folder imports: the package's
    # sources without the compiled module.
    import shutil
    import subprocess
    import sys

    from conftest import REPO

    shutil.copytree(REPO / "python" / "sbppo", tmp_path / "sbppo",
                    ignore=shutil.ignore_patterns("*.so", "*.pyd", "__pycache__"))
    done = subprocess.run([sys.executable, "-c", "import sbppo"], cwd=tmp_path,
                          capture_output=True, text=True)
    assert done.returncode != 0
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith("ImportError: sbppo's native module cannot be imported from"), last
    assert "run Python from another folder" in last
