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
:meth:`RecursiveSolver.solve`), which lets the levels below move a link that has just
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

import functools
import time
from typing import Literal

import numpy as np

from .._kernels import (
    LEVEL_TOLERANCE,
    STATUS_DEGRADED,
    STATUS_EMPTY,
    STATUS_INFEASIBLE,
    STATUS_OK,
    solve_recursive_figures,
)
from .._records import record
from ..exceptions import SolverError
from ..stack import StackProblem
from .base import LevelReport, LevelStatus, Solution, Solver
from .registry import register_solver

#: The status of each of :func:`hyperik_pin._kernels.level_figures`' codes.
_STATUSES: dict[int, LevelStatus] = {STATUS_OK: "ok", STATUS_EMPTY: "empty",
                                      STATUS_DEGRADED: "degraded",
                                      STATUS_INFEASIBLE: "infeasible"}


def level_status(residual: float, target_norm: float, rows: int,
                 tolerance: float = LEVEL_TOLERANCE) -> LevelStatus:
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
            row removes from the levels below (see :meth:`solve`).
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
        """One tick's solve, in one compiled call (:func:`hyperik_pin._kernels.solve_recursive`).

        A pass goes down the stack level by level. Level k's rows are its activation-
        weighted equalities (weights h), then the inequality rows held at a bound (weight 1):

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

        After a pass, the inequality rows of the highest level that the result violates
        are held at their violated bound and the stack is solved again.
        """
        start = time.perf_counter()
        return self.solve_stacked(*problem.stacked(self.name), start)

    def solve_stacked(self, eq_a: np.ndarray, eq_b: np.ndarray, eq_w: np.ndarray,
                      eq_off: np.ndarray, in_c: np.ndarray, in_lo: np.ndarray,
                      in_hi: np.ndarray, in_off: np.ndarray, lower: np.ndarray,
                      upper: np.ndarray, names: tuple[str, ...], start: float) -> Solution:
        """:meth:`solve` on levels already stacked (float64, contiguous, the shapes of
        :func:`hyperik_pin._kernels.solve_recursive`; not checked here), named ``names``;
        ``start`` is the ``time.perf_counter()`` the report's time counts from."""
        qdot, figures, levels, saturated, counts = solve_recursive_figures(
            eq_a, eq_b, eq_w, eq_off, in_c, in_lo, in_hi, in_off, lower, upper,
            self.variant == "exact", self.weighted, self.epsilon, self.max_damping,
            self.max_saturation_passes, self.max_inequality_passes, self.inequality_tolerance,
            self.infeasible_tolerance)
        return self.solution(qdot, figures, levels, saturated, counts.tolist(), names, start)

    def solution(self, qdot: np.ndarray, figures: np.ndarray, levels: np.ndarray,
                 saturated: np.ndarray, counts: list[int], names: tuple[str, ...],
                 start: float) -> Solution:
        """The :class:`Solution` of a compiled solve (the joint-limit level's time is the
        whole call's, from ``start``; the others' 0): ``figures`` (K, 3) and ``levels``
        (K, 4) as :func:`hyperik_pin._kernels.solve_recursive_figures` gives them, and its
        ``counts`` as a list of ints (``counts.tolist()``: saturation passes, joints at a
        bound, finite bounds, ...); ``names``, one per row of ``figures`` and ``levels``
        (:meth:`CompiledSolution.level_statuses` does not check it, :attr:`levels` does)."""
        elapsed = time.perf_counter() - start
        return record(CompiledSolution, {
            "qdot": qdot, "saturated": saturated, "_names": names,
            "_figures": (figures.tolist(), levels.tolist(), counts[:3], elapsed)})


class CompiledSolution(Solution):
    """The :class:`Solution` of a compiled solve (:meth:`RecursiveSolver.solution`): its
    level reports are formed from the solve's figures when :attr:`levels` is first read
    (a control loop that reads only the statuses does not pay for them)."""

    @functools.cached_property
    def levels(self) -> tuple[LevelReport, ...]:  # type: ignore[override]
        """One report per level, ``joint_limits`` first."""
        figures, levels, (passes, n_sat, finite), elapsed = self.__dict__["_figures"]
        reports = [LevelReport("joint_limits", finite, n_sat, self.qdot.shape[0] - n_sat, 0.0,
                               0.0, 0.0, "ok", passes, elapsed)]
        for name, (smin, damp, res), (rows, acted, rank, code) in zip(
                self.__dict__["_names"], figures, levels, strict=True):
            reports.append(LevelReport(name, rows, acted, rank, smin, damp, res,
                                       _STATUSES[code], passes, 0.0))
        return tuple(reports)

    def level_statuses(self) -> dict[str, str]:
        """Each level's status, by name (from the figures: no report is formed)."""
        statuses: dict[str, str] = {"joint_limits": "ok"}
        # one name per level of the figures (solution() is given both; zip without strict:
        # its check costs a fifth of this method, every tick)
        for name, level in zip(self.__dict__["_names"], self.__dict__["_figures"][1]):  # noqa: B905
            statuses[name] = _STATUSES[level[3]]
        return statuses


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
