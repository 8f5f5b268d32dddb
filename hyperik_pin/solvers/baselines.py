r"""Chapter-2 baselines, for comparison: one main task (the stack's last level, the tip).

* ``pinv``: :math:`\dot q = J^{\#}\dot x + (I - J^{\#}J)\dot q_0` (2.4/2.6), with
  :math:`\dot q_0` the problem's rest velocity (push toward the joint centres);
* ``dls``: :math:`\dot q = (J^TJ + \lambda^2 I)^{-1}J^T\dot x` (2.7);
* ``transpose``: :math:`\dot q = \gamma J^T \dot x`, with Buss's step
  :math:`\gamma = \langle \dot x, JJ^T\dot x\rangle / \|JJ^T\dot x\|^2`.

They know no priorities and no obstacles; the joint bounds are applied as a final clip
(the limit guarantee holds for every solver). A level they do not enforce (the obstacles)
is reported ``infeasible`` whenever it has rows: they make no clearance promise.
"""

from __future__ import annotations

import time

import numpy as np

from ..stack import FloatArray, StackProblem
from .base import LevelReport, Solution, Solver
from .linalg import damped_pinv
from .recursive import level_status
from .registry import register_solver


class _Baseline(Solver):
    def __init__(self, damping: float = 0.05) -> None:
        self.damping = damping

    def _main(self, a: FloatArray, b: FloatArray, rest: FloatArray) -> tuple[FloatArray, int,
                                                                           float, float]:
        raise NotImplementedError

    def solve(self, problem: StackProblem) -> Solution:
        start = time.perf_counter()
        n = problem.nv
        rest = np.zeros(n) if problem.rest_velocity is None else problem.rest_velocity
        main = next((lv for lv in reversed(problem.levels) if lv.equalities.rows), None)
        if main is None:
            qdot, rank, smin, damp = rest.copy(), 0, 0.0, 0.0
        else:
            eq = main.equalities
            qdot, rank, smin, damp = self._main(eq.activation[:, None] * eq.matrix,
                                                eq.activation * eq.target, rest)
        clipped = np.clip(qdot, problem.lower, problem.upper)
        saturated = np.abs(clipped - qdot) > 0
        reports = [LevelReport("joint_limits", n, int(np.count_nonzero(saturated)), n, 0.0, 0.0,
                               0.0, "ok", 1, time.perf_counter() - start)]
        for level in problem.levels:
            eq = level.equalities
            a = eq.activation[:, None] * eq.matrix
            b = eq.activation * eq.target
            residual = float(np.linalg.norm(a @ clipped - b)) if eq.rows else 0.0
            mine = level is main
            status = level_status(residual, float(np.linalg.norm(b)), eq.rows)
            if not mine and eq.rows + level.inequalities.rows:
                status = "infeasible"  # a level the baseline does not enforce: no promise
            reports.append(LevelReport(
                level.name, eq.rows + level.inequalities.rows,
                int(np.count_nonzero(eq.activation > 0)),
                rank if mine else 0, smin if mine else 0.0, damp if mine else 0.0, residual,
                status))
        return Solution(clipped, tuple(reports), saturated)


class PseudoInverseSolver(_Baseline):
    """Pseudo-inverse with a null-space term, (2.4)."""

    name = "pinv"

    def _main(self, a, b, rest):  # type: ignore[no-untyped-def]
        inv = damped_pinv(a)
        qdot = inv.matrix @ b + rest - inv.matrix @ (a @ rest)
        return qdot, inv.rank, inv.sigma_min, inv.damping


class DampedLeastSquaresSolver(_Baseline):
    """Damped least squares, (2.7)."""

    name = "dls"

    def _main(self, a, b, rest):  # type: ignore[no-untyped-def]
        n = a.shape[1]
        qdot = np.linalg.solve(a.T @ a + self.damping ** 2 * np.eye(n), a.T @ b)
        s = np.linalg.svd(a, compute_uv=False)
        return qdot, int(np.count_nonzero(s > 1e-9)), float(s[-1]), self.damping


class JacobianTransposeSolver(_Baseline):
    """Jacobian transpose with Buss's optimal step."""

    name = "transpose"

    def _main(self, a, b, rest):  # type: ignore[no-untyped-def]
        jjt_b = a @ (a.T @ b)
        denom = float(jjt_b @ jjt_b)
        gamma = float(b @ jjt_b) / denom if denom > 1e-18 else 0.0
        s = np.linalg.svd(a, compute_uv=False)
        return gamma * (a.T @ b), int(np.count_nonzero(s > 1e-9)), float(s[-1]), 0.0


register_solver("pinv", PseudoInverseSolver)
register_solver("dls", DampedLeastSquaresSolver)
register_solver("transpose", JacobianTransposeSolver)
