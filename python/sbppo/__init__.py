"""Multi-UAV coverage with Shared Backbone PPO: the Rust scenario of ``sbppo`` from Python.

* :func:`parallel_env` -- a PettingZoo ``ParallelEnv`` of one map (dict API), seeded like
  ``sbppo rollout``, with every scenario setting as a keyword.
* :class:`VecEnv` -- the parallel scenarios of a PPO update, stepped together, with numpy
  arrays ``(scenarios, agents, ...)`` rewritten in place (no copies).
* :func:`heuristic_actions` -- the hand-written baseline; :class:`Policy` -- a trained network
  from its checkpoint.
* :func:`replay` -- re-simulate a CSV trace (``sbppo rollout --trace`` or ``env.record``).

Every computation is the Rust library's, so the same seed and actions give the same bits as
``sbppo`` itself. Invalid input raises ``ValueError`` (a bad value, shape, dtype, keyword,
seed, action or file content) with the library's one-line message; ``RuntimeError`` is a call
out of order (a step after the episode ended); ``OSError`` (``FileNotFoundError``, ...) is the
operating system's, for a file that cannot be read or written.
"""

from __future__ import annotations

import numpy as np

try:
    from . import _sbppo
except ImportError as e:  # pragma: no cover - depends on how Python was started
    raise ImportError(
        f"sbppo's native module cannot be imported from {__path__[0]} ({e}); if that is "
        "the repository's source folder python/sbppo (Python started inside python/ finds it "
        "before the installed package), run Python from another folder, after "
        "`pip install ./python` from the repository root"
    ) from e
from ._sbppo import CONFIG_KEYS, N_ACTIONS, Policy, default_config, replay

__all__ = [
    "CONFIG_KEYS",
    "N_ACTIONS",
    "CoverageEnv",
    "Policy",
    "VecEnv",
    "default_config",
    "global_state",
    "heuristic_actions",
    "parallel_env",
    "replay",
]


def global_state(obs: np.ndarray) -> np.ndarray:
    """The agent-specific global state of the global critics (docs/scenario.md §1.6) for
    observations ``obs`` of shape ``(..., n, d)``: for each agent its own observation, then all
    agents' in id order, shape ``(..., n, (n + 1) d)``."""
    *lead, n, d = obs.shape
    everyone = np.broadcast_to(obs.reshape(*lead, 1, n * d), (*lead, n, n * d))
    return np.concatenate([obs, everyone], axis=-1)


class VecEnv:
    """``scenarios`` scenarios of one configuration, stepped together (the library's
    ``VecEnv``: scenario k is placed from stream ``Scenario(k)`` of ``seed``).

    ``obs`` ``(scenarios, n, obs_dim)`` float32, ``adj`` ``(scenarios, n, n)`` float32 and
    ``rewards`` ``(scenarios, n)`` float64 are views of the library's step buffers: every
    ``reset`` and ``step`` rewrites them in place, so copy what must outlive a step. Episodes
    all end together after ``episode_length`` steps; then call ``reset``.

    With the action mask on (``action_mask=True`` or ``"v2"``), ``action_mask`` is a view
    ``(scenarios, n, 17)`` int8 of the actions allowed in the current states (1 where
    allowed; ``None`` with the mask off), and ``step`` holds every action to it: an action it
    removes becomes the allowed action nearest to it in acceleration (``replaced()`` says
    whose). The env pickles, and the copy continues bit for bit.

    >>> env = VecEnv(seed=0, scenarios=5)
    >>> obs, adj = env.reset()
    >>> obs, adj, rewards, truncated = env.step(env.heuristic_actions())
    """

    def __init__(self, seed: int = 0, **config):
        self._wrap(_sbppo.VecEnv(seed, config))

    def _wrap(self, core):
        self._core = core
        self.obs = core.obs
        self.adj = core.adj
        self.rewards = core.rewards
        self.action_mask = core.action_mask
        self.num_scenarios = core.num_scenarios
        self.n_agents = core.n_agents
        self.obs_dim = core.obs_dim
        self.episode_length = core.episode_length

    def __reduce__(self):
        # The arrays are views of the native env's buffers: rebuild them around its copy.
        return (_vec_env_of, (self._core,))

    def reset(self, seed: int | None = None):
        """New episodes everywhere (with ``seed``, the placements restart from it); returns
        ``(obs, adj)``."""
        self._core.reset(seed)
        return self.obs, self.adj

    def step(self, actions: np.ndarray):
        """One step with an integer array of shape ``(scenarios, n)``, every action in
        ``0..17``; returns ``(obs, adj, rewards, truncated)``."""
        truncated = self._core.step(actions)
        return self.obs, self.adj, self.rewards, truncated

    def heuristic_actions(self) -> np.ndarray:
        """The heuristic baseline's actions, ``(scenarios, n)`` int64."""
        return self._core.heuristic_actions()

    def replaced(self) -> np.ndarray:
        """Per agent, whether the action mask replaced its last action, ``(scenarios, n)``
        bool (a copy)."""
        return self._core.replaced()

    def state(self) -> np.ndarray:
        """The agent-specific global state, ``(scenarios, n, (n + 1) obs_dim)`` (a copy)."""
        return global_state(self.obs)

    @property
    def truncated(self) -> bool:
        """Whether the last step reached the time limit."""
        return self._core.truncated

    @property
    def steps(self) -> int:
        """Steps taken in the current episodes."""
        return self._core.steps

    @property
    def config(self) -> dict:
        """The configuration as keywords."""
        return self._core.config

    def info(self) -> dict:
        """Per scenario: ``coverage``, ``covered``, ``connected``, ``interventions`` of the last
        step."""
        return self._core.info()

    def metrics(self) -> dict:
        """Per scenario: the episode's ``reward``, ``coverage``, ``energy``, ``connectivity``
        and shield ``interventions`` so far (docs/scenario.md §1.4)."""
        return self._core.metrics()

    def positions(self) -> np.ndarray:
        """UAV positions ``(scenarios, n, 2)`` float64."""
        return self._core.positions()

    def velocities(self) -> np.ndarray:
        """UAV velocities ``(scenarios, n, 2)`` float64."""
        return self._core.velocities()

    def terminals(self) -> np.ndarray:
        """Terminal positions ``(scenarios, n_terminals, 2)`` float64."""
        return self._core.terminals()

    def energy(self) -> np.ndarray:
        """energy_i of the last step ``(scenarios, n)`` float64."""
        return self._core.energy()

    def __repr__(self) -> str:
        return (
            f"VecEnv({self.num_scenarios} scenarios x {self.n_agents} agents, "
            f"obs_dim {self.obs_dim})"
        )


def _vec_env_of(core) -> VecEnv:
    env = VecEnv.__new__(VecEnv)
    env._wrap(core)
    return env


def parallel_env(render_mode: str | None = None, **config):
    """A PettingZoo ``ParallelEnv`` of the scenario (one map); every setting of
    :func:`default_config` is a keyword. ``render_mode="svg"`` makes ``render()`` return the
    scene as SVG text."""
    from .pettingzoo_env import CoverageEnv

    return CoverageEnv(render_mode=render_mode, **config)


def heuristic_actions(env):
    """The heuristic baseline's actions (docs/scenario.md §5) in the current state of ``env``:
    a dict ``{agent: action}`` for a :func:`parallel_env`, an int64 array ``(scenarios, n)`` for a
    :class:`VecEnv`."""
    return env.heuristic_actions()


def __getattr__(name):
    # The PettingZoo class is imported on first use, so that `import sbppo` stays light.
    if name == "CoverageEnv":
        from .pettingzoo_env import CoverageEnv

        return CoverageEnv
    raise AttributeError(f"module 'sbppo' has no attribute {name!r}")
