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
:meth:`RecursiveSolver._step`), which lets the levels below move a link that has just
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

from ..exceptions import SolverError
from ..stack import FloatArray, StackProblem
from .base import LevelReport, LevelStatus, Solution, Solver
from .linalg import ABSOLUTE_RANK_TOLERANCE, damped_pinv, truncated_pinv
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
            row removes from the levels below (see :meth:`_step`).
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

    def _pinv(self, a: FloatArray):  # type: ignore[no-untyped-def]
        return damped_pinv(a, self.epsilon, self.max_damping)

    def solve(self, problem: StackProblem) -> Solution:
        start = time.perf_counter()
        levels = problem.levels
        active = [np.zeros(lv.inequalities.rows, dtype=bool) for lv in levels]
        values = [np.zeros(lv.inequalities.rows) for lv in levels]
        passes = 0
        for _ in range(self.max_inequality_passes):
            qdot, diags, used, weighted = self._solve_stack(problem, active, values)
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

    def _solve_stack(self, problem: StackProblem, active: list[np.ndarray],
                     values: list[FloatArray]
                     ) -> tuple[FloatArray, list[tuple[int, float, float]], int,
                                list[tuple[FloatArray, FloatArray]]]:
        """One pass down the stack: (qdot, per-level diagnostics, saturation passes, the
        activation-weighted equality rows (A, b) of each level)."""
        n = problem.nv
        lower, upper = problem.lower, problem.upper
        # Level 1, the bounds: start from the bounded point nearest to zero; joints whose
        # bounds exclude zero (measured past a limit) are fixed there.
        qdot = np.minimum(np.maximum(np.zeros(n), lower), upper)
        proj = np.diag((qdot == 0.0).astype(float))
        passes = 0
        diags: list[tuple[int, float, float]] = []
        weighted: list[tuple[FloatArray, FloatArray]] = []
        for k, level in enumerate(problem.levels):
            eq = level.equalities
            a = eq.activation[:, None] * eq.matrix
            b = eq.activation * eq.target
            weighted.append((a, b))
            weights = eq.activation
            if active[k].any():
                a = np.vstack([a, level.inequalities.matrix[active[k]]])
                b = np.concatenate([b, values[k][active[k]]])
                weights = np.concatenate([weights, np.ones(int(np.count_nonzero(active[k])))])
            if a.shape[0] == 0:
                diags.append((0, 0.0, 0.0))
                continue
            qdot, proj, diag, used = self._level(a, b, qdot, proj, lower, upper, weights)
            passes += used
            diags.append(diag)
        return qdot, diags, passes, weighted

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

    def _step(self, a: FloatArray, b: FloatArray, qdot: FloatArray, proj: FloatArray,
              weights: FloatArray) -> tuple[FloatArray, FloatArray, tuple[int, float, float]]:
        """The level's increment (in the null space of the levels above) and new projector.

        ``weights`` are the rows' activations h. The increment solves the rows scaled by h
        with the damped inverse, so a row with h well below the damping threshold ε
        achieves only about h²/(h² + ε²) of its target. With ``activation_projector=
        "weighted"`` the projector takes the same share of the row's direction from the
        levels below, ``W = diag(h² / (h² + ε²))`` (see :meth:`_weighted_projector`; 1 for
        a fully active row: the exact projector). With ``"full"`` a row that has just
        become active (h ≈ 0) already takes its whole direction from the levels below
        while doing nothing with it: a link entering the influence distance is held there.
        """
        n = qdot.shape[0]
        partial = False
        if self.weighted:
            share = weights ** 2 / (weights ** 2 + self.epsilon ** 2)
            partial = bool(np.any((weights > 0.0) & (share < 1.0 - 1e-3)))
        if self.variant == "exact":
            ap = a @ proj
            inv = self._pinv(ap)
            # N_k = N_{k-1} - (J_k N_{k-1})^+ W (J_k N_{k-1}).
            basis = inv.row_basis
            removed = (self._weighted_projector(a, weights, share, proj) if partial
                       else basis.T @ (basis @ proj))
            return inv.matrix @ (b - a @ qdot), proj - removed, (
                inv.rank, inv.sigma_min, inv.damping)
        inv = self._pinv(a)
        if partial:
            new_proj = proj @ (np.eye(n) - self._weighted_projector(a, weights, share, np.eye(n)))
        else:  # N (I - V_r V_r^T)
            new_proj = proj - (proj @ inv.row_basis.T) @ inv.row_basis
        return proj @ (inv.matrix @ b), new_proj, (inv.rank, inv.sigma_min, inv.damping)

    @staticmethod
    def _weighted_projector(a: FloatArray, weights: FloatArray, share: FloatArray,
                            proj: FloatArray) -> FloatArray:
        """``Σ w_i u_i u_iᵀ`` over the rows ``J_i N`` of ``a = diag(h) J`` (times ``N``).

        The ``u_i`` are the rows made orthonormal in order of decreasing share (Gram-
        Schmidt), so a fully active row removes its whole direction and a partly active
        one only its share of what is left; with all shares 1 this is the exact projector.
        Collinear rows (the escape row and the guard row of one pair) are harmless.
        """
        on = np.flatnonzero(weights > 0.0)
        rows = (a[on] / weights[on, None]) @ proj
        removed = np.zeros((proj.shape[1], proj.shape[1]))
        basis: list[FloatArray] = []
        for i in np.argsort(-share[on], kind="stable"):
            u = rows[i].copy()
            for e in basis:
                u -= (e @ u) * e
            norm = float(np.linalg.norm(u))
            if norm <= max(1e-7 * float(np.linalg.norm(rows[i])), ABSOLUTE_RANK_TOLERANCE):
                continue
            u /= norm
            basis.append(u)
            removed += share[on][i] * np.outer(u, u)
        return removed @ proj

    def _level(self, a: FloatArray, b: FloatArray, qdot: FloatArray, proj: FloatArray,
               lower: FloatArray, upper: FloatArray, weights: FloatArray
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
                sp = p[sat_rows]  # the saturated joints' rows of the identity, times N
                # Undamped (truncated) inverse: a saturated joint must land on its bound
                # exactly wherever the null space allows it.
                sat_inv = truncated_pinv(sp)
                start = qdot + sat_inv @ (np.array(sat_values) - qdot[sat_rows])
                p = p - sat_inv @ sp
            delta, new_proj, diag = self._step(a, b, start, p, weights)
            candidate = start + delta
            over = np.maximum(candidate - upper, lower - candidate)
            if sat_rows:
                over[sat_rows] = -np.inf
            worst = int(np.argmax(over))
            if over[worst] <= 1e-12 or used > self.max_saturation_passes:
                break
            sat_rows.append(worst)
            sat_values.append(float(upper[worst] if candidate[worst] > upper[worst]
                                    else lower[worst]))
        # Task scaling: the largest s in [0, 1] with qdot + s (candidate - qdot) in bounds,
        # counting only joints the candidate really pushes past a bound (not rounding).
        step = candidate - qdot
        tol = 1e-9
        over_hi = (candidate > upper + tol) & (step > tol)
        over_lo = (candidate < lower - tol) & (step < -tol)
        scale = 1.0
        if over_hi.any():
            scale = min(scale, float(np.min(np.maximum(upper - qdot, 0.0)[over_hi]
                                            / step[over_hi])))
        if over_lo.any():
            scale = min(scale, float(np.min(np.minimum(lower - qdot, 0.0)[over_lo]
                                            / step[over_lo])))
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
