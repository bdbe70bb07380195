"""Agent-steps per second of the scenario from Python, against the Rust figure.

    python python/benches/bench_envs.py [--seconds 1] [--rounds 3] [--cli target/release/sbppo]

Measures, at the paper's size (5 scenarios of 10 UAVs and 120 terminals) and at 100 UAVs:

* ``sbppo.VecEnv`` (numpy buffers rewritten in place, actions as an int array);
* ``sbppo.parallel_env``, PettingZoo's dict API (one scenario);
* ``numpy_env.NumpyCoverage``, the same step in plain vectorised numpy (bit-identical to the
  library's: ``tests/test_bit_exact.py``), which starts every episode from a stored state
  instead of placing a new swarm, a saving the others do not get;
* and, if the CLI is found, ``sbppo bench env``'s Rust figure (``cargo run --release -- bench
  env``).

Every loop is the one of ``sbppo bench env``: each step writes observations, adjacency and
rewards, the actions come from a fixed pseudo-random table (no policy cost), and episodes are
reset as they end, resets included in the time. A measurement, never a test.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

import sbppo

sys.path.insert(0, str(Path(__file__).resolve().parent))
from numpy_env import NumpyCoverage  # noqa: E402

REPO = Path(__file__).resolve().parents[2]


def sizes():
    """The sizes of ``sbppo::bench::env_sizes``: the paper's, and 100 UAVs at its density."""
    factor = 10.0 ** 0.5
    return [
        ("paper (10 UAVs, 120 terminals, 5 scenarios)", {}),
        (
            "100 UAVs, 1200 terminals",
            {"n_uavs": 100, "n_terminals": 1200, "map_size": 200.0 * factor,
             "scenarios": 1, "uav_slots": 9},
        ),
    ]


def action_table(agents: int) -> np.ndarray:
    """``sbppo::bench``'s table: 97 steps of pseudo-random actions for ``agents`` agents."""
    k = np.arange(agents * 97)
    return ((k * 7919 + k // 13) % 17).reshape(97, agents)


def rate(seconds: float, agents: int, step) -> float:
    """Calls ``step(k)`` for k = 0, 1, ... for at least ``seconds``; agent-steps per second."""
    start, k = time.perf_counter(), 0
    while True:
        for _ in range(10):
            step(k)
            k += 1
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return k * agents / elapsed


def bench_vec_env(cfg: dict, seconds: float) -> float:
    env = sbppo.VecEnv(seed=0, **cfg)
    s, n = env.num_scenarios, env.n_agents
    table = action_table(s * n).reshape(97, s, n)
    env.reset()

    def step(k):
        if env.truncated:
            env.reset()
        env.step(table[k % 97])

    return rate(seconds, s * n, step)


def bench_parallel_env(cfg: dict, seconds: float) -> float:
    env = sbppo.parallel_env(**cfg)
    n = len(env.possible_agents)
    table = [dict(zip(env.possible_agents, row.tolist())) for row in action_table(n)]
    env.reset(seed=0)

    def step(k):
        if not env.agents:
            env.reset()
        env.step(table[k % 97])

    return rate(seconds, n, step)


def bench_numpy(cfg: dict, seconds: float) -> float:
    start = sbppo.VecEnv(seed=0, **cfg)
    start.reset()
    state = (start.terminals(), start.positions(), start.velocities())
    env = NumpyCoverage(start.config, *state)
    s, n = start.num_scenarios, start.n_agents
    table = action_table(s * n).reshape(97, s, n)
    length = start.episode_length
    t = 0

    def step(k):
        nonlocal t
        if t == length:
            env.reset(*state)
            t = 0
        env.step(table[k % 97])
        env.observe()
        t += 1

    return rate(seconds, s * n, step)


def rust_figures(cli: Path, seconds: float) -> list[float]:
    """Agent-steps per second that ``sbppo bench env`` prints, per size (placement starts)."""
    out = subprocess.run(
        [str(cli), "bench", "env", "--seconds", str(seconds)],
        capture_output=True, text=True, check=True,
    ).stdout
    # One line per size; the lattice-start lines measure another start and are left out.
    figures = re.findall(r"^(?!.*lattice).*?: ([0-9.]+) M agent-steps/s", out, re.M)
    if not figures:
        raise SystemExit(f"cannot read the figures of `sbppo bench env`:\n{out}")
    return [float(x) * 1e6 for x in figures]


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=1.0, help="seconds per measurement")
    parser.add_argument("--rounds", type=int, default=3, help="rounds; each figure is the best")
    parser.add_argument("--cli", type=Path, default=REPO / "target" / "release" / "sbppo")
    args = parser.parse_args()
    if not args.cli.is_file():
        print(f"(no CLI at {args.cli}: build it with `cargo build --release` for the Rust figure)")
    # Rounds interleave the Rust and Python measurements, and each figure is the best of its
    # rounds, so that other work on a shared machine slows them alike and least.
    best: dict = {}
    for _ in range(args.rounds):
        if args.cli.is_file():
            for k, r in enumerate(rust_figures(args.cli, args.seconds)[: len(sizes())]):
                best[k, "rust"] = max(best.get((k, "rust"), 0.0), r)
        for k, (_, cfg) in enumerate(sizes()):
            for what, measure, c in [
                ("vec", bench_vec_env, cfg),
                ("dict", bench_parallel_env, {**cfg, "scenarios": 1}),
                ("numpy", bench_numpy, cfg),
            ]:
                best[k, what] = max(best.get((k, what), 0.0), measure(c, args.seconds))
    for k, (name, _) in enumerate(sizes()):
        vec, plain = best[k, "vec"], best[k, "numpy"]
        print(f"{name}:")
        if (k, "rust") in best:
            rust = best[k, "rust"]
            print(f"  Rust VecEnv (sbppo bench env): {rust / 1e6:8.3f} M agent-steps/s")
            print(f"  sbppo.VecEnv:                  {vec / 1e6:8.3f} M agent-steps/s "
                  f"(Rust / VecEnv: {rust / vec:.2f})")
        else:
            print(f"  sbppo.VecEnv:                  {vec / 1e6:8.3f} M agent-steps/s")
        print(f"  sbppo.parallel_env (dict API): {best[k, 'dict'] / 1e6:8.3f} M agent-steps/s")
        print(f"  numpy implementation:          {plain / 1e6:8.3f} M agent-steps/s "
              f"(VecEnv / numpy: {vec / plain:.1f})")


if __name__ == "__main__":
    main()
