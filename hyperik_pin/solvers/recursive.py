r"""The thesis's recursive task-priority solvers, ``exact`` (3.20-3.21) and ``successive`` (3.19).

``exact`` (Siciliano & Slotine 1991, the recursion of eq. 3.21):

.. math::
    \dot q_k = \dot q_{k-1} + (J_k N_{k-1})^{\#}(\dot x_k - J_k \dot q_{k-1}), \qquad
    N_k = N_{k-1} - (J_k N_{k-1})^{\#} J_k N_{k-1}

``successive`` (eq. 3.19, projectors of each task taken on its own):

.. math::
    \dot q = \sum_k \Big(\prod_{j<k} N_j\Big) J_k^{\#}\dot x_k,\qquad N_j = I - J_j^{\#}J_j

Rows are scaled by their activation before inversion; the damped inverse makes a row
with small activation fade out continuously.

The joint-limit level (the problem's velocity bounds) is enforced by saturation in the
null space: the stack is solved, the joint that most exceeds its bound is fixed at it
(a row of the identity at level 0, the thesis's :math:`H` row) and the stack is solved
again in the remaining joints, until no bound is exceeded (Flacco, De Luca & Khatib 2012).
A joint is only ever held at the bound it would cross, so it stays free to move away.
"""

from __future__ import annotations

import time
from typing import Literal

import numpy as np

from ..stack import FloatArray, StackProblem
from .base import LevelReport, LevelStatus, Solution, Solver
from .linalg import damped_pinv
from .registry import register_solver


def level_status(residual: float, target_norm: float, rows: int,
                 tolerance: float = 1e-6) -> LevelStatus:
    if rows == 0:
        return "empty"
    return "ok" if residual <= tolerance * max(1.0, target_norm) else "degraded"


class RecursiveSolver(Solver):
    """Shared machinery of ``exact`` and ``successive``.

    Args:
        epsilon: Singular value below which damping starts.
        max_damping: Damping at a singularity.
        max_saturation_passes: Cap on re-solves per tick for the joint-limit saturation.
    """

    variant: Literal["exact", "successive"] = "exact"

    def __init__(self, epsilon: float = 0.02, max_damping: float = 0.02,
                 max_saturation_passes: int = 64) -> None:
        self.epsilon = epsilon
        self.max_damping = max_damping
        self.max_saturation_passes = max_saturation_passes

    def _pinv(self, a: FloatArray):  # type: ignore[no-untyped-def]
        return damped_pinv(a, self.epsilon, self.max_damping)

    def solve(self, problem: StackProblem) -> Solution:
        start = time.perf_counter()
        n = problem.nv
        lower, upper = problem.lower, problem.upper
        # Level 1, the bounds: start from the bounded point nearest to zero; joints whose
        # bounds exclude zero (measured past a limit) are fixed there.
        qdot = np.clip(np.zeros(n), lower, upper)
        free = qdot == 0.0
        proj = np.diag(free.astype(float))
        passes = 1
        diags: list[tuple[int, float, float]] = []
        for level in problem.levels:
            eq = level.equalities
            if eq.rows == 0:
                diags.append((0, 0.0, 0.0))
                continue
            a = eq.activation[:, None] * eq.matrix
            b = eq.activation * eq.target
            qdot, proj, diag, used = self._level(a, b, qdot, proj, lower, upper)
            passes += used
            diags.append(diag)
        qdot = np.clip(qdot, lower, upper)  # rounding only: every level kept the bounds
        elapsed = time.perf_counter() - start
        saturated = (qdot >= upper - 1e-12) | (qdot <= lower + 1e-12)
        finite = int(np.count_nonzero(np.isfinite(lower)) + np.count_nonzero(np.isfinite(upper)))
        reports = [LevelReport("joint_limits", finite, int(np.count_nonzero(saturated)),
                               n - int(np.count_nonzero(saturated)), 0.0, 0.0, 0.0, "ok",
                               passes, elapsed)]
        for level, (rank, smin, damp) in zip(problem.levels, diags, strict=True):
            eq = level.equalities
            a = eq.activation[:, None] * eq.matrix
            b = eq.activation * eq.target
            residual = float(np.linalg.norm(a @ qdot - b)) if eq.rows else 0.0
            active = int(np.count_nonzero(eq.activation > 0))
            reports.append(LevelReport(level.name, eq.rows, active, rank, smin, damp, residual,
                                       level_status(residual, float(np.linalg.norm(b)), eq.rows),
                                       passes, 0.0))
        return Solution(qdot, tuple(reports), saturated)

    def _step(self, a: FloatArray, b: FloatArray, qdot: FloatArray,
              proj: FloatArray) -> tuple[FloatArray, FloatArray, tuple[int, float, float]]:
        """The level's increment (in the null space of the levels above) and new projector."""
        n = qdot.shape[0]
        if self.variant == "exact":
            ap = a @ proj
            inv = self._pinv(ap)
            return inv.matrix @ (b - a @ qdot), proj - inv.matrix @ ap, (
                inv.rank, inv.sigma_min, inv.damping)
        inv = self._pinv(a)
        return proj @ (inv.matrix @ b), proj @ (np.eye(n) - inv.matrix @ a), (
            inv.rank, inv.sigma_min, inv.damping)

    def _level(self, a: FloatArray, b: FloatArray, qdot: FloatArray, proj: FloatArray,
               lower: FloatArray, upper: FloatArray
               ) -> tuple[FloatArray, FloatArray, tuple[int, float, float], int]:
        """One level with saturation in the null space (SNS) and task scaling.

        The increment lives in the null space of the levels above, so they keep what they
        achieved. When it would push a joint past a bound, that joint is driven exactly to
        the bound through the remaining null space and the level is solved again without it;
        what still exceeds the bounds at the end is scaled down.
        """
        base_proj = proj
        sat_rows: list[int] = []
        sat_values: list[float] = []
        used = 0
        while True:
            used += 1
            p = base_proj
            start = qdot
            if sat_rows:
                sel = np.zeros((len(sat_rows), qdot.shape[0]))
                sel[np.arange(len(sat_rows)), sat_rows] = 1.0
                sp = sel @ p
                inv = self._pinv(sp)
                start = qdot + inv.matrix @ (np.array(sat_values) - sel @ qdot)
                p = p - inv.matrix @ sp
            delta, new_proj, diag = self._step(a, b, start, p)
            candidate = start + delta
            over = np.maximum(candidate - upper, lower - candidate)
            over[sat_rows] = -np.inf
            worst = int(np.argmax(over))
            if over[worst] <= 1e-12 or used > self.max_saturation_passes:
                break
            sat_rows.append(worst)
            sat_values.append(float(upper[worst] if candidate[worst] > upper[worst]
                                    else lower[worst]))
        # Task scaling: the largest s in [0, 1] with qdot + s (candidate - qdot) in bounds.
        step = candidate - qdot
        with np.errstate(divide="ignore", invalid="ignore"):
            s_hi = np.where(step > 1e-15, (upper - qdot) / step, np.inf)
            s_lo = np.where(step < -1e-15, (lower - qdot) / step, np.inf)
        scale = float(np.clip(min(np.min(s_hi, initial=np.inf), np.min(s_lo, initial=np.inf)),
                              0.0, 1.0))
        return qdot + scale * step, new_proj, diag, used


class ExactSolver(RecursiveSolver):
    """Recursive exact task-priority solution, thesis (3.21)."""

    name = "exact"
    variant = "exact"


class SuccessiveSolver(RecursiveSolver):
    """Successive null-space projections, thesis (3.19)."""

    name = "successive"
    variant = "successive"


register_solver("exact", ExactSolver)
register_solver("successive", SuccessiveSolver)
