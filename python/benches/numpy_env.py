"""The scenario's step in plain numpy, vectorised over parallel scenarios: the baseline of
``bench_envs.py``, and an independent check of the Rust step (``tests/test_bit_exact.py``
compares its observations, rewards and states with the library's, bit for bit).

It implements docs/scenario.md §1.2-1.6 for the paper's reward forms
(``individual_reward="paper"``, ``group_reward="formula"``) and the ``penalty`` or ``none``
connectivity modes: dynamics and walls, the communication graph and its largest component,
coverage, rewards, energy, observations and adjacency. Placement (docs/scenario.md §1.1) is not
reimplemented: episodes start from given states. Every operation is the same IEEE double
operation, in the same order, as in the Rust code, which is what makes the results
bit-identical.
"""

from __future__ import annotations

import numpy as np

POSITION_BITS = 10
GROUP_WEIGHT = 0.1


def action_table(accel_low: float, accel_high: float):
    """Acceleration magnitude and unit direction of the 17 actions (docs/scenario.md §1.2)."""
    d = np.sqrt(0.5)  # the correctly rounded 1/sqrt(2), as Rust's FRAC_1_SQRT_2
    dirs = [(1.0, 0.0), (d, d), (0.0, 1.0), (-d, d), (-1.0, 0.0), (-d, -d), (0.0, -1.0), (d, -d)]
    mag = np.array([0.0] + [accel_low] * 8 + [accel_high] * 8)
    unit = np.array([(0.0, 0.0)] + dirs + dirs)
    return mag, unit


class NumpyCoverage:
    """``S`` scenarios of ``n`` UAVs over ``m`` terminals, from given initial states.

    ``cfg`` is a config dict as ``sbppo.default_config()`` gives; ``terminals`` is
    ``(S, m, 2)``, ``positions`` and ``velocities`` ``(S, n, 2)``.
    """

    def __init__(self, cfg: dict, terminals, positions, velocities):
        if cfg["individual_reward"] != "paper" or cfg["group_reward"] != "formula":
            raise ValueError("the numpy step implements the paper's reward forms only")
        if cfg["connectivity"] not in ("penalty", "none"):
            raise ValueError("the numpy step implements the penalty and none modes only")
        self.cfg = cfg
        self.weight = cfg.get("penalty_weight", 0.0) if cfg["connectivity"] == "penalty" else 0.0
        self.slots = cfg["uav_slots"] if cfg["uav_slots"] is not None else cfg["n_uavs"] - 1
        self.mag, self.unit = action_table(cfg["accel_low"], cfg["accel_high"])
        self.reset(terminals, positions, velocities)

    def reset(self, terminals, positions, velocities):
        self.terminals = np.array(terminals, dtype=np.float64)
        self.pos = np.array(positions, dtype=np.float64)
        self.vel = np.array(velocities, dtype=np.float64)
        self.energy = np.full(self.pos.shape[:2], 0.5)
        self._graph()
        self._cover()

    def step(self, actions) -> np.ndarray:
        """One step with actions ``(S, n)``; returns the rewards ``(S, n)``."""
        c = self.cfg
        dt, vmax, drag, side = c["dt"], c["v_max"], c["drag"], c["map_size"]
        mag = self.mag[actions]
        acc = (mag[..., None] * self.unit[actions]) * dt
        v = drag * self.vel + acc
        speed = np.sqrt(v[..., 0] * v[..., 0] + v[..., 1] * v[..., 1])
        scale = np.divide(vmax, speed, out=np.ones_like(speed), where=speed > vmax)
        v = v * scale[..., None]
        p = self.pos + v * dt
        low, high = p < 0.0, p > side
        v = np.where(low, np.maximum(v, 0.0), np.where(high, np.minimum(v, 0.0), v))
        self.pos = np.clip(p, 0.0, side)
        self.vel = v
        self._graph()
        self._cover()
        n_i = self.n_i
        individual = np.where(n_i == 0, -1.0, n_i.astype(np.float64))
        group = GROUP_WEIGHT * (self.covered[:, None].astype(np.float64) - n_i)
        vx, vy = v[..., 0], v[..., 1]
        self.energy = 0.5 + 0.5 * np.sqrt(vx * vx + vy * vy) / vmax
        link = np.where(self.in_largest, 0.0, -self.weight)
        return (individual + group) / self.energy + link

    def _graph(self):
        d = self.pos[:, None, :, :] - self.pos[:, :, None, :]
        self.uav_d2 = d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1]
        r = self.cfg["comm_range"]
        n = self.pos.shape[1]
        self.linked = (self.uav_d2 <= r * r) & ~np.eye(n, dtype=bool)
        # Components by label propagation: every UAV ends with the lowest id of its component.
        label = np.broadcast_to(np.arange(n), self.pos.shape[:2]).copy()
        reach = self.linked | np.eye(n, dtype=bool)
        while True:
            nxt = np.where(reach, label[:, None, :], n).min(axis=2)
            if np.array_equal(nxt, label):
                break
            label = nxt
        sizes = (label[:, :, None] == np.arange(n)).sum(axis=1)
        # The largest component; ties to the one of the lowest id (argmax takes the first).
        best = sizes.argmax(axis=1)
        self.in_largest = label == best[:, None]
        self.connected = (label == 0).all(axis=1)

    def _cover(self):
        d = self.terminals[:, None, :, :] - self.pos[:, :, None, :]
        self.term_d2 = d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1]
        self.term_d = d
        r = self.cfg["coverage_radius"]
        cover = self.term_d2 <= r * r
        self.n_i = cover.sum(axis=2)
        self.covered = (cover.sum(axis=1) > 0).sum(axis=1)

    def observe(self):
        """Observations ``(S, n, obs_dim)`` float32 and adjacency ``(S, n, n)``
        (docs/scenario.md §1.6)."""
        c = self.cfg
        s, n = self.pos.shape[:2]
        one_hot = np.broadcast_to(np.eye(n), (s, n, n))
        levels = float((1 << POSITION_BITS) - 1)
        q = np.floor((self.pos / c["map_size"]) * levels).astype(np.int64)
        bits = (q[..., None] >> np.arange(POSITION_BITS)) & 1
        vel = np.clip(self.vel / c["v_max"], -1.0, 1.0)
        terms = self._slots(
            self.term_d2, self.term_d, c["sensing_radius"], c["sensed_terminals"], None
        )
        d = self.pos[:, None, :, :] - self.pos[:, :, None, :]
        uavs = self._slots(self.uav_d2, d, c["comm_range"], self.slots, self.linked)
        obs = np.concatenate(
            [one_hot, bits.reshape(s, n, 2 * POSITION_BITS), vel, terms, uavs], axis=2
        ).astype(np.float32)
        adj = (self.linked | np.eye(n, dtype=bool)).astype(np.float32)
        return obs, adj

    @staticmethod
    def _slots(d2, d, r, k, mask):
        """(present, dx/r, dy/r) of the k nearest points within r (or in ``mask``), nearest
        first, ties by index, zero-padded; ``d`` holds other - self."""
        s, n, m = d2.shape
        inside = d2 <= r * r if mask is None else mask
        key = np.where(inside, d2, np.inf)
        # A stable sort keeps equal distances in index order.
        order = np.argsort(key, axis=2, kind="stable")[:, :, :k]
        present = np.take_along_axis(inside, order, axis=2)
        rel = np.take_along_axis(d, order[..., None], axis=2)
        rel = np.where(present[..., None], np.clip(rel / r, -1.0, 1.0), 0.0)
        out = np.concatenate([present[..., None].astype(np.float64), rel], axis=3)
        if k > m:
            out = np.concatenate([out, np.zeros((s, n, k - m, 3))], axis=2)
        return out.reshape(s, n, 3 * k)
