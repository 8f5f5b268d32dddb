r"""Obstacle avoidance in the reduced operational space (thesis §3.1.2, eqs. 3.7-3.13).

For each obstacle, the critical point :math:`p_0` on the nearest link, its Jacobian
:math:`J_0` (3 x n, eq. 3.7) and the reduced Jacobian :math:`J_{d0} = n_0^T J_0`
(1 x n, eq. 3.8): :math:`\dot d_0 = J_{d0}\dot q`.

Equality form (recursive solvers): one row per obstacle within :math:`d_i`, target escape
velocity :math:`\dot x_0 = k_{obs}(d_i - d_0)` [m/s], activation :math:`\alpha` (3.12). The
thesis's single weighted row :math:`\sum_i w_i \alpha_i J_{d0,i}` (3.9, 3.19) is
``combine="sum"``; the default stacks one row per obstacle, which keeps two obstacles
that push in opposite directions apart.

Inequality form (``hqp``): a velocity damper (Faverjon-Tournassoud)
:math:`\dot d_0 \ge -\xi\,(d_0 - d_s)/(d_i - d_s)`, :math:`d_s \le d_m`, active within
:math:`d_i`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..kinematics import Kinematics
from ..obstacles import ObstacleState
from ..stack import EqualityRows, FloatArray, InequalityRows
from .activation import binary_activation, cosine_activation


@dataclass(frozen=True)
class NearPairs:
    """(obstacle, link) pairs with their clearances [m] and reduced Jacobians (3.8),
    shapes (m,), (m,), (m,), (m, n): computed once per tick, read by the first-order
    clearance check and by the inequality rows of the same pairs."""

    obstacles: np.ndarray
    links: np.ndarray
    clearance: FloatArray
    jacobians: FloatArray


@dataclass(frozen=True)
class ObstacleAvoidanceTask:
    """Obstacle-avoidance task.

    Attributes:
        critical_distance, influence_distance: d_m, d_i per obstacle [m], shape (O,).
        gain: k_obs [1/s] of the escape velocity (equality form).
        damper_gain: ξ [m/s] of the velocity damper (inequality form).
        safety_distance: d_s [m] per obstacle, shape (O,), <= d_m.
        combine: ``"stack"`` (one row per obstacle, default) or ``"sum"`` (thesis 3.19).
        rows: ``"per_obstacle"`` (the critical link only, thesis) or ``"per_link"`` (every
            link within d_i of the obstacle gets its own row).
        activation: ``"smooth"`` (3.12) or ``"binary"``.
    """

    critical_distance: FloatArray
    influence_distance: FloatArray
    safety_distance: FloatArray
    gain: float = 3.0
    damper_gain: float = 0.5
    combine: Literal["stack", "sum"] = "stack"
    rows: Literal["per_obstacle", "per_link"] = "per_obstacle"
    activation: Literal["smooth", "binary"] = "smooth"

    def _active_pairs(self, state: ObstacleState) -> tuple[np.ndarray, np.ndarray, FloatArray,
                                                            FloatArray, FloatArray]:
        """(obstacle idx, link idx, clearance, link point, normal) of the active pairs."""
        if self.rows == "per_obstacle":
            obs = np.flatnonzero(state.clearance < self.influence_distance)
            return (obs, state.critical_link[obs], state.clearance[obs],
                    state.link_point[obs], state.normal[obs])
        pairs = state.pairs
        obs, link = pairs.within(self.influence_distance)
        points, _, normals = pairs.points(obs, link)
        return obs, link, pairs.clearance[obs, link], points, normals

    def reduced_jacobians(self, kin: Kinematics, links: np.ndarray, points: FloatArray,
                          normals: FloatArray) -> FloatArray:
        """:math:`J_{d0} = n_0^T J_0` for each pair, eq. (3.8), shape (m, n)."""
        return kin.reduced_jacobians(points, links, normals)

    def activations(self, state: ObstacleState) -> FloatArray:
        """α of each obstacle (3.12) at its critical clearance, shape (O,)."""
        fn = cosine_activation if self.activation == "smooth" else binary_activation
        return fn(state.clearance, self.critical_distance, self.influence_distance)

    def _known_rows(self, state: ObstacleState, known: NearPairs | None, obs: np.ndarray,
                    links: np.ndarray) -> np.ndarray | None:
        """Rows of ``known`` holding the pairs (obs, links), or ``None`` when some pair is
        not among them. ``known`` lists its pairs row-major, as the near pairs are."""
        if known is None or not obs.size:
            return None
        if obs is known.obstacles and links is known.links:
            return np.arange(obs.size)
        n_links = state.pairs.clearance.shape[1]
        keys = known.obstacles * n_links + known.links
        wanted = obs * n_links + links
        rows = np.searchsorted(keys, wanted)
        if (rows >= keys.size).any() or not np.array_equal(keys[rows], wanted):
            return None
        return rows

    def equality_rows(self, kin: Kinematics, state: ObstacleState,
                      known: NearPairs | None = None) -> EqualityRows:
        """Escape-velocity rows with their activations (thesis 3.13 / 3.19).

        ``known``: pairs whose reduced Jacobians the caller already has (the near pairs);
        the rows of the pairs among them are taken from it.
        """
        n = kin.robot.nv
        obs, links, dist, points, normals = self._active_pairs(state)
        if obs.size == 0:
            return EqualityRows.empty(n)
        fn = cosine_activation if self.activation == "smooth" else binary_activation
        dm, di = self.critical_distance[obs], self.influence_distance[obs]
        alpha = fn(dist, dm, di)
        rows = self._known_rows(state, known, obs, links)
        jd = (self.reduced_jacobians(kin, links, points, normals) if rows is None
              else known.jacobians[rows])  # type: ignore[union-attr]
        escape = self.gain * (di - dist)
        if self.combine == "sum":
            excess = di - dist
            w = excess / np.sum(excess)  # eq. (3.9)
            row = (w * alpha) @ jd
            target = np.array([(w * alpha) @ escape])
            return EqualityRows(row[None], target, np.ones(1))
        return EqualityRows(jd, escape, alpha)

    def inequality_rows(self, kin: Kinematics, state: ObstacleState,
                        known: NearPairs | None = None) -> InequalityRows:
        """Velocity-damper rows :math:`\\dot d \\ge -\\xi (d - d_s)/(d_i - d_s)`.

        ``known``: pairs whose reduced Jacobians the caller already has; reused when they
        are exactly this task's pairs (``per_link`` rows of the near pairs, usually).
        """
        n = kin.robot.nv
        if self.rows == "per_link" and known is not None:  # usually exactly the known pairs
            obs, links = state.pairs.within(self.influence_distance)
            if obs.size == 0:
                return InequalityRows.empty(n)
            if (obs is known.obstacles and links is known.links) or (
                    np.array_equal(obs, known.obstacles) and np.array_equal(links, known.links)):
                ds, di = self.safety_distance[obs], self.influence_distance[obs]
                dist = state.pairs.clearance[obs, links]
                lower = -self.damper_gain * (dist - ds) / (di - ds)
                return InequalityRows(known.jacobians, lower, np.full(obs.size, np.inf))
        obs, links, dist, points, normals = self._active_pairs(state)
        if obs.size == 0:
            return InequalityRows.empty(n)
        ds, di = self.safety_distance[obs], self.influence_distance[obs]
        jd = self.reduced_jacobians(kin, links, points, normals)
        lower = -self.damper_gain * (dist - ds) / (di - ds)
        return InequalityRows(jd, lower, np.full(obs.size, np.inf))
