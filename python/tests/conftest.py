"""Shared fixtures: the `sbppo` command-line binary (the reference the bindings are checked
against), a reader of its CSV traces that does not go through the bindings, and a small
checkpoint trained by the command line."""

from __future__ import annotations

import csv
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def cli() -> Path:
    """The release CLI (`cargo build --release`), or `$SBPPO_CLI`."""
    path = Path(os.environ.get("SBPPO_CLI", REPO / "target" / "release" / "sbppo"))
    if not path.is_file():
        pytest.fail(f"no sbppo binary at {path}: run `cargo build --release` or set SBPPO_CLI")
    return path


def run(cli: Path, *args) -> str:
    """Runs the CLI, failing the test with its stderr if it fails."""
    done = subprocess.run([str(cli), *map(str, args)], capture_output=True, text=True)
    assert done.returncode == 0, f"sbppo {' '.join(map(str, args))}: {done.stderr}"
    return done.stdout


class CsvTrace:
    """A trace file read with the csv module: the header keys and per-step arrays."""

    def __init__(self, path: Path):
        lines = Path(path).read_text().splitlines()
        self.header = dict(
            line[2:].split("=", 1) for line in lines if line.startswith(("# env.", "# meta."))
        )
        rows = list(csv.DictReader(line for line in lines if not line.startswith("#")))
        n = int(self.header["env.n_uavs"])
        steps = int(self.header["env.episode_length"])
        uav = [r for r in rows if r["kind"] == "uav"]
        self.terminals = np.array(
            [[float(r["x"]), float(r["y"])] for r in rows if r["kind"] == "terminal"]
        )
        self.positions = np.zeros((steps + 1, n, 2))
        self.velocities = np.zeros((steps + 1, n, 2))
        self.actions = np.zeros((steps, n), dtype=np.int64)
        self.rewards = np.zeros((steps, n))
        self.energy = np.zeros((steps, n))
        # Format 3: what explains each reward.
        self.undone = np.zeros((steps, n), dtype=bool)
        self.individual = np.zeros((steps, n))
        self.group = np.zeros((steps, n))
        self.link = np.zeros((steps, n))
        self.component = np.zeros((steps, n), dtype=np.int64)
        for r in uav:
            t, i = int(r["step"]), int(r["id"])
            self.positions[t, i] = float(r["x"]), float(r["y"])
            self.velocities[t, i] = float(r["vx"]), float(r["vy"])
            if t > 0:
                self.actions[t - 1, i] = int(r["action"])
                self.rewards[t - 1, i] = float(r["reward"])
                self.energy[t - 1, i] = float(r["energy"])
                self.undone[t - 1, i] = r["undone"] == "1"
                self.individual[t - 1, i] = float(r["individual"])
                self.group[t - 1, i] = float(r["group"])
                self.link[t - 1, i] = float(r["link"])
                self.component[t - 1, i] = int(r["component"])
        swarm = sorted((r for r in rows if r["kind"] == "step"), key=lambda r: int(r["step"]))
        self.coverage = np.array([float(r["coverage"]) for r in swarm])
        self.covered = np.array([int(r["covered"]) for r in swarm])
        self.connected = np.array([r["connected"] == "1" for r in swarm])
        self.interventions = np.array([int(r["interventions"]) for r in swarm])

    @property
    def seed(self) -> int:
        return int(self.header["meta.seed"])


def same_bits(a, b) -> bool:
    """Whether two float64 arrays hold the same bits (so -0.0 differs from 0.0)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return a.shape == b.shape and np.array_equal(a.view(np.uint64), b.view(np.uint64))


@pytest.fixture(scope="session")
def checkpoint(cli, tmp_path_factory) -> Path:
    """A gcn-shared checkpoint after one training iteration at paper size."""
    out = tmp_path_factory.mktemp("run") / "gcn-shared"
    run(cli, "train", "--iterations", 1, "--threads", 1, "--out", out)
    return out / "checkpoint.bin"
