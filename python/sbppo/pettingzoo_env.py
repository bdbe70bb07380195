"""The scenario as a PettingZoo ``ParallelEnv`` (dict API), over the native ``Env``."""

from __future__ import annotations

import os

import gymnasium
import numpy as np
from gymnasium.spaces import Box, Discrete
from pettingzoo import ParallelEnv

from . import _sbppo
from . import global_state


class CoverageEnv(ParallelEnv):
    """Multi-UAV communication coverage (paper section 3.1, docs/scenario.md §1), one map.

    Agents ``uav_0`` ... ``uav_{n-1}`` observe ``obs_dim`` values in [-1, 1] (95 at paper size)
    and choose one of 17 actions. Episodes end by time limit only (``truncations``, never
    ``terminations``) after ``episode_length`` steps, when ``agents`` empties.

    Seeding follows ``sbppo rollout``: ``reset(seed=S)`` places terminals and swarm from the
    seed's scenario stream, each further ``reset()`` continues it (the command's episodes 1,
    2, ...); an unseeded first reset uses seed 0.

    Each agent's ``infos`` entry is flat (numbers and arrays only, as TorchRL's and
    SuperSuit's wrappers need): ``adjacency`` (the ``(n, n)`` float32 matrix of the
    communication graph, the same array for every agent), the agent's ``energy``, the step's
    ``coverage``, ``covered``, ``connected`` and safety-layer ``interventions``, and the
    episode's metrics so far as ``episode_reward``, ``episode_coverage``, ``episode_energy``,
    ``episode_connectivity`` and ``episode_interventions``. With the action mask on
    (``action_mask=True`` or ``"v2"``) it also holds ``action_mask``, the agent's allowed
    actions in the current state (``(17,)`` int8, 1 where allowed: the key PettingZoo's
    ``sample(mask=...)`` and TorchRL read), and ``action_replaced``, whether the mask replaced
    the agent's last action: the env holds every action to the mask, an action it removes
    becoming the allowed action nearest to it in acceleration (as ``sbppo eval`` holds the
    baselines), so that the swarm stays connected whatever the policy proposes.
    ``state()`` is the agent-specific global state of the global critics (docs/scenario.md
    §1.6), one row per agent.
    Observations and infos are copies: they stay valid after the next step.

    The env pickles (``pickle``, ``copy.deepcopy``, SuperSuit's and multiprocessing's
    cloudpickle): the copy continues the episode and the seeding bit for bit.
    """

    metadata = {"name": "sbppo_coverage_v0", "render_modes": ["svg"], "is_parallelizable": True}

    def __init__(self, render_mode: str | None = None, **config):
        if render_mode not in (None, "svg"):
            raise ValueError(f"render_mode must be None or 'svg', got {render_mode!r}")
        self.render_mode = render_mode
        self._core = _sbppo.Env(config, render_mode == "svg")
        self.possible_agents = list(self._core.agents)
        self.agents = []
        n, d = len(self.possible_agents), self._core.obs_dim
        self.observation_spaces = {
            a: Box(-1.0, 1.0, (d,), np.float32) for a in self.possible_agents
        }
        self.action_spaces = {a: Discrete(_sbppo.N_ACTIONS) for a in self.possible_agents}
        self.state_space = Box(-1.0, 1.0, (n, (n + 1) * d), np.float32)
        self._views()

    def _views(self):
        core = self._core
        self._obs, self._adj, self._rewards = core.obs, core.adj, core.rewards
        self._mask = core.action_mask

    def __getstate__(self):
        # The views belong to the native env; the copy makes its own from its own env.
        state = self.__dict__.copy()
        for view in ("_obs", "_adj", "_rewards", "_mask"):
            del state[view]
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._views()

    def observation_space(self, agent):
        return self.observation_spaces[agent]

    def action_space(self, agent):
        return self.action_spaces[agent]

    def reset(self, seed: int | None = None, options: dict | None = None):
        """Starts an episode (``options`` are accepted and unused); returns
        ``(observations, infos)``."""
        self._core.reset(seed)
        self.agents = self.possible_agents[:]
        return dict(zip(self.agents, self._obs.copy())), self._infos()

    def step(self, actions: dict):
        """One step with an action for every live agent; returns ``(observations, rewards,
        terminations, truncations, infos)``. Stepping after the episode ended raises
        ``RuntimeError``; an invalid action raises ``ValueError`` before anything moves. With
        the action mask on, an action it removes is replaced (see the class docs)."""
        truncated = self._core.step(actions)
        agents = self.agents
        observations = dict(zip(agents, self._obs.copy()))
        rewards = dict(zip(agents, self._rewards.tolist()))
        terminations = dict.fromkeys(agents, False)
        truncations = dict.fromkeys(agents, truncated)
        infos = self._infos()
        if truncated:
            self.agents = []
        return observations, rewards, terminations, truncations, infos

    def _infos(self) -> dict:
        adjacency = self._adj.copy()
        shared = self._core.info()
        shared.update({f"episode_{k}": v for k, v in self._core.metrics().items()})
        energy = self._core.energy().tolist()
        infos = {
            a: {"adjacency": adjacency, "energy": e, **shared}
            for a, e in zip(self.possible_agents, energy)
        }
        if self._mask is not None:
            mask, replaced = self._mask.copy(), self._core.replaced().tolist()
            for info, m, r in zip(infos.values(), mask, replaced):
                info["action_mask"] = m
                info["action_replaced"] = r
        return infos

    def state(self) -> np.ndarray:
        """The agent-specific global state, ``(n, (n + 1) obs_dim)``: per agent its own
        observation, then all agents' in id order."""
        return global_state(self._obs)

    def render(self):
        """The scene as SVG text (``render_mode="svg"``), as ``sbppo render`` draws it."""
        if self.render_mode is None:
            gymnasium.logger.warn(
                "render() called without a render mode; make the env with render_mode='svg'"
            )
            return None
        return self._core.render_svg()

    def record(self, path, policy: str = "python") -> None:
        """Writes the episode in progress (if it has taken no step yet, or with
        ``render_mode="svg"``), else the next one, to ``path`` as a CSV trace when it ends:
        the format of ``sbppo rollout --trace``, which ``sbppo replay`` and :func:`replay`
        check bit for bit. ``policy`` names the policy in the header."""
        self._core.record(os.fspath(path), policy)

    def heuristic_actions(self) -> dict:
        """The heuristic baseline's action for every live agent."""
        if not self.agents:
            return {}
        return dict(zip(self.agents, self._core.heuristic_actions().tolist()))

    def metrics(self) -> dict:
        """The episode's metrics so far (docs/scenario.md §1.4)."""
        return self._core.metrics()

    def positions(self) -> np.ndarray:
        """UAV positions ``(n, 2)`` float64."""
        return self._core.positions()

    def velocities(self) -> np.ndarray:
        """UAV velocities ``(n, 2)`` float64."""
        return self._core.velocities()

    def terminals(self) -> np.ndarray:
        """Terminal positions ``(n_terminals, 2)`` float64."""
        return self._core.terminals()

    @property
    def config(self) -> dict:
        """The configuration as keywords."""
        return self._core.config

    def close(self):
        pass
