r"""``hqp``: the task stack as a lexicographic hierarchical QP (SPEC §4, issue 3).

Symbols (one tick; :math:`n` joints):

=====================================  ==============================================
:math:`\dot q`                          joint velocity [rad/s], shape (n,)
:math:`\underline{q}, \overline{q}`     hard velocity bounds (the joint-limit level), (n,)
:math:`A_k, b_k`                        equality rows of level :math:`k`, (m_k, n), (m_k,)
:math:`C_k, l_k, u_k`                   inequality rows of level :math:`k`, (p_k, n), (p_k,)
:math:`w`                               slack of level :math:`k`'s inequality rows, (p_k,)
:math:`v_k`                             achieved violation of those rows, (p_k,), ``>= 0``
:math:`x_k`                             solution after level :math:`k`, (n,)
:math:`R_k`                             orthonormal rows spanning the eliminated space
:math:`Z_k`                             orthonormal basis of its complement, (n, n - r_k)
=====================================  ==============================================

Level :math:`k` (highest first, after the bounds) solves

.. math::

    \min_{z, w}\; \lVert A_k (x_{k-1} + Z_{k-1} z) - b_k \rVert^2 + \lVert w \rVert^2
    \quad\text{s.t.}\quad
    \begin{cases}
      \underline{q} \le x_{k-1} + Z_{k-1} z \le \overline{q} & \text{hard bounds} \\
      l_j - v_j \le C_j (x_{k-1} + Z_{k-1} z) \le u_j + v_j, \ j < k
          & \text{achieved slacks kept} \\
      l_k \le C_k (x_{k-1} + Z_{k-1} z) + w \le u_k & \text{own rows, slack } w
    \end{cases}

and :math:`\dot q = x_{k-1} + Z_{k-1} z`. The equality rows of every higher level keep
their achieved values :math:`A_j \dot q = A_j x_j` by construction (null-space
elimination, as in Kanoun et al. 2011 and Escande et al. 2014): they are never re-imposed
numerically. What a level achieves, the residual :math:`(A_k \dot q - b_k, w)`, is unique
(the minimum-norm point of a convex set), so it is well defined even where :math:`\dot q`
is not. The slack is signed: :math:`|w_i|` is the violation of row :math:`i`, one slack
per row serving both sides. After the level, :math:`v_k = \max(0, l_k - C_k \dot q,
C_k \dot q - u_k)`, :math:`x_k = \dot q`, and these rows join the eliminated space
(rank-revealing SVD, relative tolerance ``rank_tolerance``):

* the projected equality rows :math:`A_k Z_{k-1}`;
* the violated inequality rows (:math:`v_{k,i} > 0`): any lower level that reduced a
  violation would have lowered this level's optimum, so they are equalities below;
* the constraints that bind with a multiplier :math:`\lambda_i >` ``dual_tolerance``: from
  the KKT conditions, every direction :math:`d` that keeps this level optimal has
  :math:`\lambda^\top G d = -\nabla f^\top d = 0` with each term :math:`\ge 0`, so
  :math:`G_i d = 0`. Freezing them leaves the levels below without the degenerate
  vertices (more binding rows than freedom) that stall QP solvers.

A last level, not reported, makes the result the minimum-norm lexicographic optimum:
:math:`\min \lVert x_K + Z_K z \rVert^2` under the same constraints.

Numerics and speed:

* a level without rows is skipped (status ``empty``);
* each level is first tried in closed form: the minimum-norm least-squares step of its
  equality rows in the null space, :math:`\Delta = (A_k P)^+ (b_k - A_k x_{k-1})` with
  :math:`P = I - R^\top R` (zero without equality rows). If the result keeps the bounds,
  the kept slacks and the level's own inequality rows (to ``tolerance``), it *is* the
  level's optimum (an unconstrained optimum that is feasible). The minimum-norm level
  likewise tries :math:`R^\top R\, x_K` first. In the usual tick (no bound binding,
  obstacles satisfied by the pose step) no QP runs at all;
* otherwise the level's QP, a least squares under the carried rows and its own, is first
  solved by a primal active set in one compiled call
  (:func:`hyperik_pin._kernels.least_squares_active_set`: minimum-norm steps from a
  feasible start, a KKT check before it is accepted) when its objective has at most
  :data:`~hyperik_pin._kernels.ACTIVE_SET_ROWS` rows (always for the minimum-norm level, a
  projection); it hands over to the backend when it does not settle;
* the backend solves a QP in :math:`(z, w)` on a *working set* of the carried
  constraints: those the closed-form step violates and those that bound at this level
  on the previous tick (plus every joint bound when the Hessian is only semi-definite,
  which keeps the set of optima bounded). The solution is checked against every carried
  constraint and the violated ones are added until none is (a relaxation whose optimum
  is feasible is optimal), so the minimum-norm QP, for one, has a few rows instead of
  one per joint;
* every carried constraint is relaxed to contain :math:`z = 0`
  (e.g. :math:`\min(\underline{q} - x, 0) \le Z z`): each QP is feasible by construction,
  and "stay where the levels above left you" is always an answer;
* ``regularization`` makes each QP strictly convex without biasing it: it is proxsuite's
  proximal parameter :math:`\rho`, or the weight of a proximal-point term
  :math:`\tfrac{\mu}{2}\lVert z - z_j\rVert^2` iterated to convergence for qpsolvers
  backends (see :mod:`.qp_backends`). A fixed Tikhonov weight would leave residuals of
  order :math:`\mu\lVert z\rVert/\sigma` and make reachable levels look ``degraded``;
* the result is clipped to the hard bounds (it moves by at most the QP accuracy), so the
  bounds hold exactly.

If a level's QP fails (backend error or status), the level is reported ``failed`` and
treated as if it had achieved what :math:`x_{k-1}` gives it: the levels above are never
given up, and the levels below may not make this one worse than that.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from .._cascade import SOLVED, hqp_cascade
from .._kernels import (
    ACTIVE_SET_ROWS,
    carried_rows,
    check_level_rows,
    complement_basis,
    keeps_rows,
    least_squares_active_set,
    row_figures,
    thin_svd,
)
from ..exceptions import SolverError
from ..stack import FloatArray, Level, StackProblem
from .base import LevelReport, LevelStatus, Solution, Solver
from .qp_backends import PROXSUITE, QPBackend, make_backend
from .registry import register_solver

logger = logging.getLogger(__name__)

JOINT_LIMITS = "joint_limits"

IntArray = np.ndarray


@dataclass(frozen=True)
class _LevelRows:
    """A level's rows as ``hqp`` uses them (zero-activation and free rows dropped)."""

    eq_matrix: FloatArray  # (m, n)
    eq_target: FloatArray  # (m,)
    in_matrix: FloatArray  # (p, n)
    in_lower: FloatArray  # (p,)
    in_upper: FloatArray  # (p,)

    @property
    def rows(self) -> int:
        return int(self.eq_matrix.shape[0] + self.in_matrix.shape[0])


@dataclass(frozen=True)
class _Carried:
    """Constraints carried from above, in ``z``: ``low <= matrix z <= high``.

    ``ids`` name each row across ticks: joint ``i``'s bound is ``i``, kept inequality row
    ``j`` is ``n + j``.
    """

    matrix: FloatArray  # (k, nz)
    low: FloatArray  # (k,)
    high: FloatArray  # (k,)
    ids: IntArray  # (k,)


class _SlotMemory(NamedTuple):
    """What one slot of the cascade keeps from the previous tick, for warm starts (a
    named tuple: it is made for every level of every tick)."""

    q: FloatArray  # solution in joint space, (n,)
    slack: FloatArray  # slack of the level's own rows, (p,)
    active_ids: IntArray  # ids of the carried rows that bound (next tick's working set)


@dataclass(frozen=True)
class _QPOutcome:
    y: FloatArray  # (nz + p,)
    iterations: int
    carried: _Carried
    duals: FloatArray  # multiplier of every carried row (0 outside the working set), (k,)
    own_duals: FloatArray  # (p,)
    values: FloatArray  # carried.matrix @ z, (k,)


@dataclass(frozen=True)
class _LevelOutcome:
    rows: _LevelRows
    rank: int
    sigma_min: float
    iterations: int
    time_s: float
    failed: bool


def _violation(values: FloatArray, lower: FloatArray, upper: FloatArray) -> FloatArray:
    """``max(0, l - c, c - u)`` row by row."""
    return np.maximum(np.maximum(lower - values, values - upper), 0.0)


def _complement_basis(row_basis: FloatArray) -> FloatArray:
    """Orthonormal basis (columns) of the orthogonal complement of ``row_basis``'s rows,
    shape (n, n - r): Householder reflections of ``row_basis.T`` accumulated explicitly (a
    complete QR), compiled (:func:`hyperik_pin._kernels.complement_basis`)."""
    return complement_basis(np.ascontiguousarray(row_basis, dtype=np.float64))


class HierarchicalQPSolver(Solver):
    """Lexicographic hierarchical QP: bounds, then each level, then minimum norm.

    Args:
        backend: ``"proxsuite"`` (dense ProxQP, warm-started per level; default) or any
            qpsolvers backend name (``"daqp"``, ``"proxqp"``, ``"quadprog"``, ...).
        regularization: Proximal weight that makes each level's QP strictly convex
            (proxsuite's :math:`\\rho`; the proximal-point weight for qpsolvers backends).
            It does not bias the optimum (see the module docstring).
        tolerance: Threshold on a level's equality residual (``degraded`` above it); also
            how far a candidate may miss a constraint and still be accepted.
        infeasible_tolerance: A level is ``infeasible`` when the norm of its inequality
            rows' violations exceeds this [m/s or rad/s]. Each row may miss its bound by
            ``tolerance`` (and a backend's solution by its accuracy), so several rows at
            their bounds make a norm at that noise floor (1.0-1.1e-9 on 40 of 8,000
            drifting proxsuite ticks, against 1e-9 before this threshold); a level whose
            rows the levels above make impossible misses them by far more.
        qp_tolerance: Absolute accuracy asked of the backend (default ``tolerance / 10``):
            finer than ``tolerance`` so that a reachable level is not reported short of it.
        rank_tolerance: Singular values of a projected matrix below
            ``rank_tolerance * max(1, ||A_k||_F)`` count as zero.
        active_tolerance: A bound or inequality row within this distance [rad/s, task
            units] of its limit counts as binding (``active``, ``saturated``).
        dual_tolerance: A constraint that binds at a level's QP optimum with a multiplier
            above ``dual_tolerance * max(1, max |multiplier|)`` is frozen (kept binding,
            as an equality) for the levels below.
        backend_options: Backend settings: proxsuite ``qp.settings`` attributes, or keyword
            arguments forwarded to the qpsolvers backend.
        strict: Raise :class:`~hyperik_pin.exceptions.SolverError` when a level's QP fails
            instead of reporting the level ``failed``.
        active_set: Try a level's QP first with the compiled primal active set (exact,
            from a feasible start) when its objective has at most
            :data:`~hyperik_pin._kernels.ACTIVE_SET_ROWS` rows (the minimum-norm level
            always); the backend solves the others and those where it does not settle.
            ``False``: the backend solves every QP.
        compiled: With ``active_set``, first run the whole cascade in one compiled call
            (:func:`hyperik_pin._cascade.hqp_cascade`: the same steps over the same
            kernels); a tick where some level needs the backend, or whose rows the Python
            checks must judge, is solved by the Python cascade from the start. The
            compiled call's time is reported on the joint-limit level (the others get 0).
            ``False``: the Python cascade every tick.

    Raises:
        UnknownBackendError: No backend of that name.
        BackendNotInstalledError: The backend's package is missing (message has the pip line).
        SolverError: A non-positive tolerance or a negative regularization.
    """

    name = "hqp"

    def __init__(self, backend: str = PROXSUITE, regularization: float = 1e-6,
                 tolerance: float = 1e-9, *, infeasible_tolerance: float = 1e-6,
                 qp_tolerance: float | None = None,
                 rank_tolerance: float = 1e-10, active_tolerance: float = 1e-7,
                 dual_tolerance: float = 1e-7,
                 backend_options: Mapping[str, Any] | None = None, strict: bool = False,
                 active_set: bool = True, compiled: bool = True) -> None:
        for label, value in (("tolerance", tolerance),
                             ("infeasible_tolerance", infeasible_tolerance),
                             ("rank_tolerance", rank_tolerance),
                             ("active_tolerance", active_tolerance),
                             ("dual_tolerance", dual_tolerance)):
            if not (math.isfinite(value) and value > 0.0):
                raise SolverError(f"hqp: {label} must be a positive number, got {value!r}")
        if infeasible_tolerance < tolerance:
            raise SolverError(f"hqp: infeasible_tolerance ({infeasible_tolerance!r}) must be >= "
                              f"tolerance ({tolerance!r}): a miss a candidate may have")
        if not (math.isfinite(regularization) and regularization >= 0.0):
            raise SolverError(f"hqp: regularization must be >= 0, got {regularization!r}")
        if qp_tolerance is None:
            qp_tolerance = tolerance / 10.0
        if not (math.isfinite(qp_tolerance) and qp_tolerance > 0.0):
            raise SolverError(f"hqp: qp_tolerance must be a positive number, got {qp_tolerance!r}")
        self.backend_name = backend
        self.regularization = float(regularization)
        self.tolerance = float(tolerance)
        self.infeasible_tolerance = float(infeasible_tolerance)
        self.qp_tolerance = float(qp_tolerance)
        self.rank_tolerance = float(rank_tolerance)
        self.active_tolerance = float(active_tolerance)
        self.dual_tolerance = float(dual_tolerance)
        self.strict = strict
        self.use_active_set = bool(active_set)
        self.compiled = bool(compiled)
        self.backend: QPBackend = make_backend(backend, eps_abs=self.qp_tolerance,
                                               regularization=self.regularization,
                                               options=backend_options)
        self._memory: dict[int, _SlotMemory] = {}

    def reset(self) -> None:
        """Forget warm starts and backend workspaces."""
        self._memory.clear()
        self.backend.reset()

    # ------------------------------------------------------------------ input

    @staticmethod
    def _level_rows(level: Level, index: int, n: int) -> _LevelRows:
        eq, ineq = level.equalities, level.inequalities
        where = f"hqp: level {index} ({level.name!r})"
        m, p = eq.matrix.shape[0], ineq.matrix.shape[0]
        if eq.matrix.shape != (m, n) or eq.target.shape != (m,) or eq.activation.shape != (m,):
            raise SolverError(f"{where}: equality shapes {eq.matrix.shape}, {eq.target.shape}, "
                              f"{eq.activation.shape} do not match (m, {n}), (m,), (m,)")
        if ineq.matrix.shape != (p, n) or ineq.lower.shape != (p,) or ineq.upper.shape != (p,):
            raise SolverError(f"{where}: inequality shapes {ineq.matrix.shape}, "
                              f"{ineq.lower.shape}, {ineq.upper.shape} do not match "
                              f"(p, {n}), (p,), (p,)")
        f64 = np.float64
        code, i, all_kept = check_level_rows(
            np.asarray(eq.matrix, dtype=f64), np.asarray(eq.target, dtype=f64),
            np.asarray(eq.activation, dtype=f64), np.asarray(ineq.matrix, dtype=f64),
            np.asarray(ineq.lower, dtype=f64), np.asarray(ineq.upper, dtype=f64))
        if code == 1:
            raise SolverError(f"{where}: non-finite entries in its matrices or targets")
        if code == 2:
            raise SolverError(f"{where}: inequality bounds must be finite, -inf (lower) "
                              "or inf (upper)")
        if code == 3:
            raise SolverError(f"{where}: inequality row {i} has lower {ineq.lower[i]!r} > "
                              f"upper {ineq.upper[i]!r}")
        if all_kept:
            return _LevelRows(eq.matrix, eq.target, ineq.matrix, ineq.lower, ineq.upper)
        kept_eq = eq.activation > 0.0
        kept_in = (ineq.lower > -np.inf) | (ineq.upper < np.inf)
        return _LevelRows(eq.matrix[kept_eq], eq.target[kept_eq], ineq.matrix[kept_in],
                          ineq.lower[kept_in], ineq.upper[kept_in])

    # ------------------------------------------------------------------ solve

    def solve(self, problem: StackProblem) -> Solution:
        """Solve one tick; see the module docstring for the cascade."""
        if self.compiled and self.use_active_set:
            start = time.perf_counter()
            solution = self.solve_stacked(*problem.stacked(self.name), start)
            if solution is not None:
                return solution
        return self.solve_levels(problem)

    def solve_stacked(self, eq_a: np.ndarray, eq_b: np.ndarray, eq_w: np.ndarray,
                      eq_off: np.ndarray, in_c: np.ndarray, in_lo: np.ndarray,
                      in_hi: np.ndarray, in_off: np.ndarray, lower: np.ndarray,
                      upper: np.ndarray, names: tuple[str, ...],
                      start: float) -> Solution | None:
        """The compiled cascade on levels already stacked (float64, contiguous, the layout
        of :meth:`StackProblem.stacked`; shapes not checked here), named ``names``;
        ``start`` is the ``time.perf_counter()`` the report's time counts from. ``None``
        when it hands over (or ``compiled`` / ``active_set`` is off): then :meth:`solve`
        the :class:`StackProblem`."""
        if not (self.compiled and self.use_active_set):
            return None
        (code, qdot, figures, saturated, bound_counts, remembered, memory_q, memory_slack, ids,
         id_off) = hqp_cascade(eq_a, eq_b, eq_w, eq_off, in_c, in_lo, in_hi, in_off, lower,
                               upper, self.tolerance, self.rank_tolerance,
                               self.active_tolerance, self.dual_tolerance)
        if code != SOLVED:
            return None
        return self.cascade_solution(qdot, figures, saturated, bound_counts, remembered,
                                     memory_q, memory_slack, ids, id_off, in_off, names, start)

    def cascade_solution(self, qdot: np.ndarray, figures: np.ndarray, saturated: np.ndarray,
                         bound_counts: np.ndarray, remembered: np.ndarray,
                         memory_q: np.ndarray, memory_slack: np.ndarray, ids: np.ndarray,
                         id_off: np.ndarray, in_off: np.ndarray, names: tuple[str, ...],
                         start: float) -> Solution:
        """The :class:`Solution` of a finished :func:`hyperik_pin._cascade.hqp_cascade`
        (its outputs, the levels' inequality offsets and names), with its warm-start memory
        kept for the next tick; ``start`` is the ``time.perf_counter()`` the report's time
        counts from."""
        memory = self._memory
        n_levels = len(names)
        rows, at = in_off.tolist(), id_off.tolist()
        for slot, kept in enumerate(remembered.tolist()):
            if kept:
                slack = (memory_slack[rows[slot]:rows[slot + 1]] if slot < n_levels
                         else memory_slack[:0])
                memory[slot] = _SlotMemory(memory_q[slot], slack, ids[at[slot]:at[slot + 1]])
        bound_rows = int(bound_counts[0])
        reports = [LevelReport(JOINT_LIMITS, bound_rows, int(bound_counts[1]), 0, 0.0, 0.0, 0.0,
                               "ok" if bound_rows else "empty", 0,
                               time.perf_counter() - start)]
        for name, (rows, rank, sigma_min, iterations, eq_residual, slack, active) in zip(
                names, figures.tolist(), strict=True):
            if rows == 0:
                reports.append(LevelReport(name, 0, 0, 0, 0.0, 0.0, 0.0, "empty", 0, 0.0))
                continue
            status = self._status(eq_residual, slack)
            reports.append(LevelReport(name, int(rows), int(active), int(rank), sigma_min, 0.0,
                                       math.hypot(eq_residual, slack), status,
                                       int(iterations), 0.0))
        return Solution(qdot, tuple(reports), saturated)

    def _status(self, eq_residual: float, slack: float) -> LevelStatus:
        """A level's status from its figures: ``infeasible`` when its inequality rows miss
        by more than ``infeasible_tolerance``, ``degraded`` when its equality residual
        exceeds ``tolerance``, else ``ok`` (both cascades, compiled and Python)."""
        if slack > self.infeasible_tolerance:
            return "infeasible"
        return "degraded" if eq_residual > self.tolerance else "ok"

    def solve_levels(self, problem: StackProblem) -> Solution:
        """:meth:`solve` by the Python cascade alone (see the module docstring)."""
        n = problem.nv
        lower = np.asarray(problem.lower, dtype=np.float64)
        upper = np.asarray(problem.upper, dtype=np.float64)
        if lower.shape != (n,) or upper.shape != (n,):
            raise SolverError(f"hqp: bounds of shapes {lower.shape}, {upper.shape}; expected ({n},)")
        if not ((lower < np.inf).all() and (upper > -np.inf).all()):
            raise SolverError("hqp: velocity bounds must be finite, -inf (lower) or inf (upper)")
        rows = [self._level_rows(level, k, n) for k, level in enumerate(problem.levels)]

        start = time.perf_counter()
        # Inconsistent bounds (lower > upper): the joint is held at the midpoint, the
        # smallest violation of both; reported as an infeasible joint-limit level.
        inconsistent = lower > upper
        if inconsistent.any():
            middle = 0.5 * (lower + upper)
            lower = np.where(inconsistent, middle, lower)
            upper = np.where(inconsistent, middle, upper)
        cascade = _Cascade(self, lower, upper)
        bounds_time = time.perf_counter() - start

        # Gradual underflow (tiny slacks, multipliers, projections) is harmless here; it
        # must not raise under a caller's np.errstate(all="raise").
        with np.errstate(under="ignore"):
            outcomes = [cascade.level(k, level_rows) for k, level_rows in enumerate(rows)]
            cascade.minimum_norm(len(rows))

        qdot = np.clip(cascade.x, lower, upper)
        return self._solution(problem, qdot, outcomes, bounds_time)

    # ---------------------------------------------------------------- reports

    def _solution(self, problem: StackProblem, qdot: FloatArray, outcomes: list[_LevelOutcome],
                  bounds_time: float) -> Solution:
        lower, upper = problem.lower, problem.upper
        act = self.active_tolerance
        at_lower = qdot <= lower + act  # False where lower = -inf
        at_upper = qdot >= upper - act
        saturated = at_lower | at_upper
        bound_rows = int(np.count_nonzero(lower > -np.inf) + np.count_nonzero(upper < np.inf))
        gap = lower - upper  # -inf where a side is unbounded
        bound_residual = 0.0
        if (gap > 0.0).any():
            bound_residual = float(np.linalg.norm(0.5 * gap[gap > 0.0]))
        if bound_residual > 0.0:
            bound_status: LevelStatus = "infeasible"
        else:
            bound_status = "ok" if bound_rows else "empty"
        reports = [LevelReport(JOINT_LIMITS, bound_rows,
                               int(np.count_nonzero(at_lower) + np.count_nonzero(at_upper)),
                               0, 0.0, 0.0, bound_residual, bound_status, 0, bounds_time)]
        for level, outcome in zip(problem.levels, outcomes, strict=True):
            reports.append(self._level_report(level.name, qdot, outcome))
        return Solution(qdot, tuple(reports), saturated)

    def _level_report(self, name: str, qdot: FloatArray, outcome: _LevelOutcome) -> LevelReport:
        rows = outcome.rows
        if rows.rows == 0:
            return LevelReport(name, 0, 0, 0, 0.0, 0.0, 0.0, "empty", 0, outcome.time_s)
        eq_residual, slack, active = row_figures(
            np.ascontiguousarray(rows.eq_matrix, dtype=np.float64),
            np.ascontiguousarray(rows.eq_target, dtype=np.float64),
            np.ascontiguousarray(rows.in_matrix, dtype=np.float64),
            np.ascontiguousarray(rows.in_lower, dtype=np.float64),
            np.ascontiguousarray(rows.in_upper, dtype=np.float64), qdot, self.active_tolerance)
        eq_residual, slack, active = float(eq_residual), float(slack), int(active)
        status: LevelStatus = "failed" if outcome.failed else self._status(eq_residual, slack)
        residual = math.hypot(eq_residual, slack)
        return LevelReport(name, rows.rows, active, outcome.rank, outcome.sigma_min, 0.0,
                           residual, status, outcome.iterations, outcome.time_s)


class _Cascade:
    """Working state of one solve: current point, eliminated space, kept inequalities."""

    def __init__(self, solver: HierarchicalQPSolver, lower: FloatArray, upper: FloatArray) -> None:
        self.solver = solver
        self.n = n = int(lower.shape[0])
        self.lower = lower
        self.upper = upper
        self.bounded = np.flatnonzero((lower > -np.inf) | (upper < np.inf))
        self.lower_b = lower[self.bounded]
        self.upper_b = upper[self.bounded]
        self.x = np.zeros(n)
        self.row_basis = np.zeros((0, n))  # R: (r, n), orthonormal rows
        self._null_basis: FloatArray | None = np.eye(n)  # Z: (n, n - r), None when stale
        self.kept_matrix = np.zeros((0, n))  # C_j of the levels above, stacked
        self.kept_lower = np.zeros(0)  # l_j - v_j
        self.kept_upper = np.zeros(0)  # u_j + v_j
        self._kept_scale = np.zeros(0)  # max(1, |C_j|) of kept_matrix, for vanishing rows
        self._kept_scale_of: FloatArray | None = None  # the kept_matrix it belongs to

    # ------------------------------------------------------------ utilities

    @property
    def null_basis(self) -> FloatArray:
        if self._null_basis is None:
            self._null_basis = _complement_basis(self.row_basis)
        return self._null_basis

    def feasible(self, q: FloatArray) -> bool:
        """Does ``q`` keep the bounds and every kept inequality (to ``tolerance``)?"""
        return bool(keeps_rows(np.ascontiguousarray(q, dtype=np.float64), self.lower,
                               self.upper, np.ascontiguousarray(self.kept_matrix),
                               self.kept_lower, self.kept_upper, self.solver.tolerance))

    def eliminate(self, matrix: FloatArray) -> None:
        """Append the rows of ``matrix`` (k, n), projected and rank-revealed, to ``R``."""
        if matrix.shape[0] == 0:
            return
        basis = self.row_basis
        projected = matrix - (matrix @ basis.T) @ basis if basis.shape[0] else matrix
        _, s_svd, vt_svd = thin_svd(np.ascontiguousarray(projected, dtype=np.float64))
        threshold = self.solver.rank_tolerance * max(1.0, float(np.linalg.norm(matrix)))
        rank = int(np.count_nonzero(s_svd > threshold))
        if rank:
            self.row_basis = np.vstack((basis, vt_svd[:rank]))
            self._null_basis = None

    def carried(self, z_basis: FloatArray) -> _Carried:
        """Bounds and kept inequalities in ``z`` (``q = x + Z z``), relaxed to contain 0.

        Rows that vanish in ``z`` (a joint or row fixed by the eliminated equalities) hold
        for every ``z`` and are left out. A joint bound's row is a row of ``Z`` and its
        value a component of ``x`` (one compiled pass,
        :func:`hyperik_pin._kernels.carried_rows`).
        """
        if self._kept_scale_of is not self.kept_matrix:  # kept_matrix is replaced, never edited
            self._kept_scale_of = self.kept_matrix
            self._kept_scale = np.maximum(np.linalg.norm(self.kept_matrix, axis=1), 1.0)
        matrix, low, high, ids = carried_rows(
            np.ascontiguousarray(z_basis), self.x, self.bounded, self.lower_b, self.upper_b,
            np.ascontiguousarray(self.kept_matrix), self.kept_lower, self.kept_upper,
            self._kept_scale, self.row_basis.shape[0] == 0)
        return _Carried(matrix, low, high, ids)

    def rows_of(self, ids: IntArray) -> FloatArray:
        """Joint-space rows (k, n) of carried rows named by ``ids`` (see :class:`_Carried`)."""
        rows = np.zeros((ids.shape[0], self.n))
        joint = ids < self.n
        rows[np.flatnonzero(joint), ids[joint]] = 1.0
        rows[~joint] = self.kept_matrix[ids[~joint] - self.n]
        return rows

    def _remember(self, slot: int, q: FloatArray, slack: FloatArray,
                  outcome: _QPOutcome | None = None) -> None:
        if outcome is None:
            self.solver._memory[slot] = _SlotMemory(q, slack, np.zeros(0, dtype=np.intp))
            return
        carried = outcome.carried
        tol = self.solver.active_tolerance
        binding = (outcome.duals != 0.0) | (outcome.values <= carried.low + tol) \
            | (outcome.values >= carried.high - tol)
        self.solver._memory[slot] = _SlotMemory(q, slack, carried.ids[binding])

    # ------------------------------------------------------------------- QPs

    def working_set_qp(self, slot: int, z_basis: FloatArray, hessian: FloatArray,
                       gradient: FloatArray, own_matrix: FloatArray, own_low: FloatArray,
                       own_high: FloatArray, candidate: FloatArray, what: str, *,
                       semidefinite: bool) -> _QPOutcome | None:
        """Solve ``min ½ yᵀHy + gᵀy`` under the carried rows and the level's own rows.

        ``y = (z, w)``; ``own_matrix`` (p, nz + p) holds the level's rows; ``candidate``
        (nz,) is the closed-form step, whose violated rows start the working set with the
        rows that bound on the previous tick. Rows that the solution violates are added
        until it violates none.

        With a ``semidefinite`` Hessian the joint bounds are always in the working set:
        without them the working-set problem can have an unbounded set of optima (a flat
        direction that only a dropped bound closes), on which ProxQP drifts without
        converging. Only the kept inequality rows are then selected.
        """
        solver = self.solver
        tol = solver.tolerance
        nz = z_basis.shape[1]
        nvar = hessian.shape[0]
        p = own_matrix.shape[0]
        carried = self.carried(z_basis)
        k = carried.matrix.shape[0]
        values = carried.matrix @ candidate
        working = (values < carried.low - tol) | (values > carried.high + tol)
        if semidefinite:
            working |= carried.ids < self.n
        memory = solver._memory.get(slot)
        guess: FloatArray | None = None
        if memory is not None:
            # Primal warm start only: the previous multipliers belong to rows that moved,
            # and a poor dual guess can stall ProxQP where zeros converge in a few steps.
            known = np.zeros(self.n + self.kept_matrix.shape[0], dtype=bool)
            previous = memory.active_ids
            known[previous[previous < known.shape[0]]] = True
            working |= known[carried.ids]
            w_prev = memory.slack if memory.slack.shape[0] == p else np.zeros(p)
            guess = np.concatenate((z_basis.T @ (memory.q - self.x), w_prev))
        dual_by_row = np.zeros(k)
        iterations = 0
        while True:
            index = np.flatnonzero(working)
            size = index.shape[0]
            matrix = np.zeros((size + p, nvar))  # (size + p, nz + p)
            matrix[:size, :nz] = carried.matrix[index]
            matrix[size:] = own_matrix
            low = np.concatenate((carried.low[index], own_low))
            high = np.concatenate((carried.high[index], own_high))
            result = solver.backend.solve(slot, hessian, gradient, matrix, low, high, guess)
            iterations += result.iterations
            if not result.solved:
                if solver.strict:
                    raise SolverError(f"hqp: QP of {what} failed: {result.message}")
                logger.warning("hqp: QP of %s failed (%s); keeping the levels above", what,
                               result.message)
                return None
            if result.message:
                logger.debug("hqp %s: %s", what, result.message)
            y = result.x
            values = carried.matrix @ y[:nz]
            missing = ~working & ((values < carried.low - tol) | (values > carried.high + tol))
            dual_by_row[:] = 0.0
            own_duals = np.zeros(p)
            if result.duals.shape[0] == size + p:
                dual_by_row[index] = result.duals[:size]
                own_duals = result.duals[size:]
            if not missing.any():
                return _QPOutcome(y, iterations, carried, dual_by_row, own_duals, values)
            working |= missing
            guess = y

    def active_set(self, z_basis: FloatArray, g: FloatArray, r: FloatArray,
                   own_matrix: FloatArray, own_low: FloatArray, own_high: FloatArray,
                   start: FloatArray, *, identity: bool = False) -> _QPOutcome | None:
        """The level's QP ``min ||G y - r||²`` under the carried rows and its own, by the
        compiled primal active set (:func:`hyperik_pin._kernels.least_squares_active_set`)
        from ``start`` (which keeps every row); ``None`` when it does not settle (or is
        switched off), and the QP solves the level instead."""
        if not self.solver.use_active_set or (not identity and g.shape[0] > ACTIVE_SET_ROWS):
            # many rows in the objective (a level's slacks): the active set would cost more
            # than the backend's QP (ACTIVE_SET_ROWS: 12.7 ms at 110-120 rows)
            return None
        carried = self.carried(z_basis)
        nz, nvar = z_basis.shape[1], g.shape[1]
        k, p = carried.matrix.shape[0], own_matrix.shape[0]
        rows = np.zeros((k + p, nvar))
        rows[:k, :nz] = carried.matrix
        rows[k:] = own_matrix
        y, _, duals, iterations, settled = least_squares_active_set(
            np.ascontiguousarray(g, dtype=np.float64), np.ascontiguousarray(r, dtype=np.float64),
            rows, np.concatenate((carried.low, own_low)),
            np.concatenate((carried.high, own_high)), start, self.solver.tolerance,
            4 * (k + p + nvar) + 16, identity)
        if not settled:
            logger.debug("hqp: the active set did not settle in %d iterations; solving the QP",
                         iterations)
            return None
        return _QPOutcome(y, int(iterations), carried, duals[:k], duals[k:],
                          carried.matrix @ y[:nz])

    def _frozen_rows(self, outcome: _QPOutcome, own_rows: FloatArray,
                     own_values: FloatArray, own_low: FloatArray,
                     own_high: FloatArray) -> FloatArray:
        """Joint-space rows that bind with a strong multiplier, to eliminate below."""
        duals = np.concatenate((outcome.duals, outcome.own_duals))
        if duals.shape[0] == 0:
            return np.zeros((0, self.n))
        scale = max(1.0, float(np.max(np.abs(duals))))
        strong = np.abs(duals) > self.solver.dual_tolerance * scale
        if not strong.any():
            return np.zeros((0, self.n))
        carried = outcome.carried
        tol = self.solver.tolerance
        values = np.concatenate((outcome.values, own_values))
        low = np.concatenate((carried.low, own_low))
        high = np.concatenate((carried.high, own_high))
        binding = strong & (((duals > 0) & (values >= high - tol))
                            | ((duals < 0) & (values <= low + tol)))
        k = carried.ids.shape[0]
        return np.vstack((self.rows_of(carried.ids[binding[:k]]), own_rows[binding[k:]]))

    # ---------------------------------------------------------------- levels

    def level(self, slot: int, rows: _LevelRows) -> _LevelOutcome:
        start = time.perf_counter()
        if rows.rows == 0:
            return _LevelOutcome(rows, 0, 0.0, 0, time.perf_counter() - start, False)
        solver = self.solver
        x = self.x
        a, b = rows.eq_matrix, rows.eq_target
        c, lo, up = rows.in_matrix, rows.in_lower, rows.in_upper
        m, p = a.shape[0], c.shape[0]

        # Projected equality matrix A P (P = I - R^T R) and its rank-revealing SVD.
        rank, sigma_min = 0, 0.0
        new_rows = np.zeros((0, self.n))
        step = np.zeros(self.n)
        if m:
            projected = a if self.row_basis.shape[0] == 0 else \
                a - (a @ self.row_basis.T) @ self.row_basis  # (m, n)
            u_svd, s_svd, vt_svd = thin_svd(np.ascontiguousarray(projected, dtype=np.float64))
            sigma_min = float(s_svd[-1])
            threshold = solver.rank_tolerance * max(1.0, float(np.linalg.norm(a)))
            rank = int(np.count_nonzero(s_svd > threshold))
            new_rows = vt_svd[:rank]  # (rank, n), orthogonal to R
            step = new_rows.T @ ((u_svd[:, :rank].T @ (b - a @ x)) / s_svd[:rank])

        # Closed form: the unconstrained optimum, if it is feasible, is the optimum.
        candidate = x + step
        iterations = 0
        failed = False
        frozen = np.zeros((0, self.n))
        ok = self.feasible(candidate)
        if ok and p:
            ok = bool((_violation(c @ candidate, lo, up) <= solver.tolerance).all())
        if ok:
            q, slack = candidate, np.zeros(p)
            self._remember(slot, q, slack)
        else:
            q, slack, iterations, failed, frozen = self._level_qp(slot, rows, step)

        if rank:
            self.row_basis = np.vstack((self.row_basis, new_rows))
            self._null_basis = None
        if p:
            violation = _violation(c @ q, lo, up)
            # A violated row keeps exactly its violation below (any less would have
            # lowered this level's optimum): an equality, eliminated like one.
            pinned = violation > solver.tolerance
            if pinned.any():
                frozen = np.vstack((frozen, c[pinned]))
                keep = ~pinned
                c, lo, up, violation = c[keep], lo[keep], up[keep], violation[keep]
            if c.shape[0]:
                self.kept_matrix = np.vstack((self.kept_matrix, c))
                self.kept_lower = np.concatenate((self.kept_lower, lo - violation))
                self.kept_upper = np.concatenate((self.kept_upper, up + violation))
        self.eliminate(frozen)
        self.x = q
        return _LevelOutcome(rows, rank, sigma_min, iterations, time.perf_counter() - start, failed)

    def _level_qp(self, slot: int, rows: _LevelRows, step: FloatArray
                  ) -> tuple[FloatArray, FloatArray, int, bool, FloatArray]:
        """The level's QP in ``(z, w)``; returns ``(q, w, iterations, failed, frozen rows)``."""
        x = self.x
        a, b = rows.eq_matrix, rows.eq_target
        c, lo, up = rows.in_matrix, rows.in_lower, rows.in_upper
        p = c.shape[0]
        z_basis = self.null_basis  # (n, nz)
        nz = z_basis.shape[1]
        no_rows = np.zeros((0, self.n))
        if nz == 0:  # the levels above fix qdot: nothing to choose
            self._remember(slot, x, np.zeros(p))
            return x, np.zeros(p), 0, False, no_rows
        nvar = nz + p
        hessian = np.zeros((nvar, nvar))
        gradient = np.zeros(nvar)
        if a.shape[0]:
            az = a @ z_basis  # (m, nz)
            hessian[:nz, :nz] = az.T @ az
            gradient[:nz] = az.T @ (a @ x - b)
        hessian[nz:, nz:] = np.eye(p)
        own_matrix = np.zeros((p, nvar))  # (p, nz + p): C Z z + w
        own_matrix[:, :nz] = c @ z_basis
        own_matrix[:, nz:] = np.eye(p)
        values = c @ x
        own_low, own_high = lo - values, up - values
        g = np.zeros((a.shape[0] + p, nvar))  # the objective as ||G y - r||^2
        g[:a.shape[0], :nz] = az if a.shape[0] else 0.0
        g[a.shape[0]:, nz:] = np.eye(p)
        r = np.concatenate((b - a @ x, np.zeros(p)))
        start = np.concatenate((np.zeros(nz), np.clip(0.0, own_low, own_high)))
        outcome = self.active_set(z_basis, g, r, own_matrix, own_low, own_high, start)
        if outcome is None:
            outcome = self.working_set_qp(slot, z_basis, hessian, gradient, own_matrix, own_low,
                                          own_high, z_basis.T @ step, f"level {slot}",
                                          semidefinite=True)
        if outcome is None:
            self._remember(slot, x, np.zeros(p))
            return x, np.zeros(p), 0, True, no_rows
        y = outcome.y
        q = x + z_basis @ y[:nz]
        slack = y[nz:]
        self._remember(slot, q, slack, outcome)
        frozen = self._frozen_rows(outcome, c, own_matrix @ y, own_low, own_high)
        return q, slack, outcome.iterations, False, frozen

    def minimum_norm(self, slot: int) -> None:
        """The last level: the minimum-norm point of what the levels above allow."""
        x = self.x
        basis = self.row_basis
        candidate = basis.T @ (basis @ x) if basis.shape[0] else np.zeros(self.n)
        if self.feasible(candidate):
            self.x = candidate
            self._remember(slot, candidate, np.zeros(0))
            return
        z_basis = self.null_basis
        nz = z_basis.shape[1]
        if nz == 0:
            return
        gradient = z_basis.T @ x
        outcome = self.active_set(z_basis, np.eye(nz), -gradient, np.zeros((0, nz)),
                                  np.zeros(0), np.zeros(0), np.zeros(nz), identity=True)
        if outcome is None:
            outcome = self.working_set_qp(slot, z_basis, np.eye(nz), gradient,
                                          np.zeros((0, nz)), np.zeros(0), np.zeros(0),
                                          -gradient, "the minimum-norm level",
                                          semidefinite=False)
        if outcome is not None:
            self.x = x + z_basis @ outcome.y
        self._remember(slot, self.x, np.zeros(0), outcome)


register_solver("hqp", HierarchicalQPSolver)
