r"""The thesis's recursive task-priority solvers, ``exact`` (3.20-3.21) and ``successive`` (3.19).

``exact`` (Siciliano & Slotine 1991, the recursion of eq. 3.21):

.. math::
    \dot q_k = \dot q_{k-1} + (J_k N_{k-1})^{\#}(\dot x_k - J_k \dot q_{k-1}), \qquad
    N_k = N_{k-1} - (J_k N_{k-1})^{\#} J_k N_{k-1}

``successive`` (eq. 3.19, projectors of each task taken on its own):

.. math::
    \dot q = \sum_k \Big(\prod_{j<k} N_j\Big) J_k^{\#}\dot x_k,\qquad N_j = I - J_j^{\#}J_j

Rows are scaled by their activation before inversion; the damped inverse makes a row
with small activation fade out continuously. The projector passed to the levels below is
the exact one of the rank-truncated SVD (``activation_projector="full"``): a row takes its
whole direction from them as soon as its activation is non-zero. With ``"weighted"`` a
partly active row takes only the share its damped increment achieves (see
:meth:`RecursiveSolver._solve_stack`), which lets the levels below move a link that has just
entered an obstacle's influence distance (the prototype's local minimum); lower levels
then disturb partly active rows by design.

The joint-limit level (the problem's velocity bounds) is enforced by saturation in the
null space: the stack is solved, the joint that most exceeds its bound is fixed at it
(a row of the identity at level 0, the thesis's :math:`H` row) and the stack is solved
again in the remaining joints, until no bound is exceeded (Flacco, De Luca & Khatib 2012).
A joint is only ever held at the bound it would cross, so it stays free to move away.

Inequality rows of a level (the obstacles' velocity dampers, when the controller's
``obstacle_guard`` is on) are handled the same way: after a solve, the rows the result
violates are added to their level as equalities at the violated bound, and the stack is
solved again. A level whose inequalities stay violated is reported ``infeasible``.
"""

from __future__ import annotations

import math
import time
from typing import Literal

import numpy as np

from .._kernels import solve_stack
from ..exceptions import SolverError
from ..stack import FloatArray, StackProblem
from .base import LevelReport, LevelStatus, Solution, Solver
from .registry import register_solver


def _norm(v: FloatArray) -> float:
    """Euclidean norm of a vector (what ``np.linalg.norm`` computes, without its checks)."""
    return math.sqrt(float(v @ v))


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
        max_saturation_passes: Cap on re-solves per level for the joint-limit saturation.
        max_inequality_passes: Cap on re-solves per tick for inequality rows.
        inequality_tolerance: Violation of an inequality row that triggers its saturation.
        infeasible_tolerance: Violation [m/s or rad/s] left after the passes above which the
            level is reported ``infeasible`` (below it, ``degraded``: a damped row met
            almost exactly).
        activation_projector: ``"full"`` (default) or ``"weighted"``: what a partly active
            row removes from the levels below (see :meth:`_solve_stack`).
    """

    variant: Literal["exact", "successive"] = "exact"

    def __init__(self, epsilon: float = 0.02, max_damping: float = 0.02,
                 max_saturation_passes: int = 64, max_inequality_passes: int = 8,
                 inequality_tolerance: float = 1e-9, infeasible_tolerance: float = 1e-3,
                 activation_projector: Literal["full", "weighted"] = "full") -> None:
        if activation_projector not in ("full", "weighted"):
            raise SolverError(f"activation_projector must be 'full' or 'weighted', got "
                             f"{activation_projector!r}")
        self.weighted = activation_projector == "weighted"
        self.epsilon = epsilon
        self.max_damping = max_damping
        self.max_saturation_passes = max_saturation_passes
        self.max_inequality_passes = max_inequality_passes
        self.inequality_tolerance = inequality_tolerance
        self.infeasible_tolerance = infeasible_tolerance

    def solve(self, problem: StackProblem) -> Solution:
        start = time.perf_counter()
        levels = problem.levels
        # the activation-weighted equality rows (A, b) of every level: solve and report
        weighted = [(lv.equalities.activation[:, None] * lv.equalities.matrix,
                     lv.equalities.activation * lv.equalities.target) for lv in levels]
        active = [np.zeros(lv.inequalities.rows, dtype=bool) for lv in levels]
        values = [np.zeros(lv.inequalities.rows) for lv in levels]
        passes = 0
        for _ in range(self.max_inequality_passes):
            qdot, diags, used = self._solve_stack(problem, weighted, active, values)
            passes += used
            added = False
            for k, level in enumerate(levels):
                ineq = level.inequalities
                if ineq.rows == 0:
                    continue
                rate = ineq.matrix @ qdot
                below, above = ineq.lower - rate, rate - ineq.upper
                violation = np.where(active[k], -np.inf, np.maximum(below, above))
                new = violation > self.inequality_tolerance
                if new.any():
                    active[k] |= new
                    values[k] = np.where(new, np.where(below > above, ineq.lower, ineq.upper),
                                         values[k])
                    added = True
                    break  # the highest violated level first, then solve again
            if not added:
                break
        qdot = np.minimum(np.maximum(qdot, problem.lower), problem.upper)  # rounding only
        elapsed = time.perf_counter() - start
        return self._report(problem, qdot, diags, weighted, active, passes, elapsed)

    def _solve_stack(self, problem: StackProblem, weighted: list[tuple[FloatArray, FloatArray]],
                     active: list[np.ndarray], values: list[FloatArray]
                     ) -> tuple[FloatArray, list[tuple[int, float, float]], int]:
        """One pass down the stack: (qdot, per-level (rank, σ_min, λ), saturation passes).

        Level k's rows are its activation-weighted equalities ``weighted[k]`` (weights h),
        then its ``active`` inequality rows held at ``values`` (weight 1). The pass itself,
        level by level, is the compiled :func:`hyperik_pin._kernels.solve_stack`:

        - Level 1, the bounds: start from the bounded point nearest to zero; joints whose
          bounds exclude zero (measured past a limit) are fixed there.
        - Each level: its increment in the null space of the levels above, with the damped
          inverse of the rows scaled by h, so that a row with h well below ε achieves only
          about h²/(h² + ε²) of its target. With ``activation_projector="weighted"`` the
          projector takes the same share of the row's direction from the levels below,
          ``W = diag(h² / (h² + ε²))`` (the rows made orthonormal in order of decreasing
          share: a fully active row removes its whole direction, a partly active one only
          its share of what is left). With ``"full"`` a row that has just become active
          (h ≈ 0) already takes its whole direction from the levels below while doing
          nothing with it: a link entering the influence distance is held there.
        - Saturation in the null space (SNS): when the increment would push a joint past a
          bound, that joint is driven exactly to the bound (undamped, truncated inverse)
          through the remaining null space and the level is solved again without it; what
          still exceeds the bounds at the end is scaled down (task scaling), counting only
          joints the candidate really pushes past a bound.
        """
        n = problem.nv
        rows, targets, weights, offsets = [], [], [], [0]
        for k, level in enumerate(problem.levels):
            a, b = weighted[k]
            rows.append(a)
            targets.append(b)
            weights.append(level.equalities.activation)
            held = int(np.count_nonzero(active[k]))
            if held:
                rows.append(level.inequalities.matrix[active[k]])
                targets.append(values[k][active[k]])
                weights.append(np.ones(held))
            offsets.append(offsets[-1] + a.shape[0] + held)
        qdot, ranks, smins, damps, passes = solve_stack(
            np.concatenate(rows).reshape(-1, n), np.concatenate(targets),
            np.concatenate(weights), np.asarray(offsets, dtype=np.int64), problem.lower,
            problem.upper, self.variant == "exact", self.weighted, self.epsilon,
            self.max_damping, self.max_saturation_passes)
        diags = list(zip(ranks.tolist(), smins.tolist(), damps.tolist(), strict=True))
        return qdot, diags, int(passes)

    def _report(self, problem: StackProblem, qdot: FloatArray,
                diags: list[tuple[int, float, float]],
                weighted: list[tuple[FloatArray, FloatArray]], active: list[np.ndarray],
                passes: int, elapsed: float) -> Solution:
        n = problem.nv
        lower, upper = problem.lower, problem.upper
        saturated = (qdot >= upper - 1e-9) | (qdot <= lower + 1e-9)
        finite = int(np.count_nonzero(np.isfinite(lower)) + np.count_nonzero(np.isfinite(upper)))
        reports = [LevelReport("joint_limits", finite, int(np.count_nonzero(saturated)),
                               n - int(np.count_nonzero(saturated)), 0.0, 0.0, 0.0, "ok",
                               passes, elapsed)]
        for k, (level, (rank, smin, damp), (a, b)) in enumerate(
                zip(problem.levels, diags, weighted, strict=True)):
            eq, ineq = level.equalities, level.inequalities
            residual = _norm(a @ qdot - b) if eq.rows else 0.0
            status = level_status(residual, _norm(b), eq.rows + ineq.rows)
            if ineq.rows:
                rate = ineq.matrix @ qdot
                excess = np.maximum(0.0, np.maximum(ineq.lower - rate, rate - ineq.upper))
                slack = _norm(excess)
                if slack > self.infeasible_tolerance:
                    status = "infeasible"
                elif slack > self.inequality_tolerance and status == "ok":
                    status = "degraded"  # met up to the damping of a near-singular row
                residual = max(residual, slack)
            rows_active = int(np.count_nonzero(eq.activation > 0)) + int(np.count_nonzero(active[k]))
            reports.append(LevelReport(level.name, eq.rows + ineq.rows, rows_active, rank, smin,
                                       damp, residual, status, passes, 0.0))
        return Solution(qdot, tuple(reports), saturated)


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
