"""The examples of python/examples run as written (briefly). Those that need torch are
skipped where it is not installed; CI does not install it."""

from __future__ import annotations

import importlib.util
import subprocess
import sys

import numpy as np
import pytest

from conftest import REPO

EXAMPLES = REPO / "python" / "examples"


def run_example(name: str, *args) -> str:
    done = subprocess.run([sys.executable, str(EXAMPLES / name), *map(str, args)],
                          capture_output=True, text=True, cwd=REPO)
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_the_numpy_vec_env_loop_trains():
    spec = importlib.util.spec_from_file_location("vec_env_reinforce", EXAMPLES / "vec_env_reinforce.py")
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    history = example.train(iterations=3, seed=1)
    assert len(history) == 3 and np.isfinite(history).all()
    assert "last 10 iterations" in run_example("vec_env_reinforce.py", "--iterations", 2)


def test_the_sb3_supersuit_example_runs():
    pytest.importorskip("stable_baselines3")
    pytest.importorskip("supersuit")
    out = run_example("sb3_supersuit.py", "--timesteps", 2000, "--copies", 2)
    assert "sb3 ppo: coverage" in out


def test_the_torchrl_example_runs():
    pytest.importorskip("torchrl")
    out = run_example("torchrl_mappo.py", "--frames", 400, "--batch", 200)
    assert "episodes" in out
    out = run_example("torchrl_mappo.py", "--frames", 400, "--batch", 200, "--action-mask")
    assert "episodes" in out


def test_the_readmes_python_runs_as_written():
    import re

    blocks = re.findall(r"```python\n(.*?)```", (REPO / "README.md").read_text(), re.S)
    assert blocks, "the README has no Python block"
    for code in blocks:
        done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                              cwd=REPO)
        assert done.returncode == 0, done.stderr
