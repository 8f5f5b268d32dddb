r"""``hqp``: the task stack as a lexicographic hierarchical QP (SPEC §4, issue 3).

Symbols (one tick; :math:`n` joints):

=====================  ===========================================================
:math:`\dot q`          joint velocity [rad/s], shape (n,)
:math:`\underline{q}, \overline{q}`  hard velocity bounds (the joint-limit level), (n,)
:math:`A_k, b_k`        equality rows of level :math:`k`, (m_k, n) and (m_k,)
:math:`C_k, l_k, u_k`   inequality rows of level :math:`k`, (p_k, n) and (p_k,)
:math:`w_k`             slack of level :math:`k`'s inequality rows, (p_k,)
:math:`v_k`             achieved violation of those rows, (p_k,), ``>= 0``
:math:`x_k`             solution after level :math:`k`, (n,)
:math:`R_k`             orthonormal basis (rows) of the eliminated equality space
:math:`Z_k`             orthonormal basis (columns) of its complement, (n, n - r_k)
=====================  ===========================================================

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

with :math:`\dot q = x_{k-1} + Z_{k-1} z`: the equality rows of every higher level are
kept at their achieved values :math:`A_j \dot q = A_j x_j` by construction (null-space
elimination, Kanoun et al. 2011; Escande et al. 2014), never re-imposed numerically. The
residual :math:`(A_k \dot q - b_k, w)` of a level is unique (the minimum-norm point of a
convex set), so what each level achieves is well defined even when :math:`\dot q` is not.
The slack :math:`w` is signed: :math:`|w_i|` is the violation of row :math:`i`, and one slack
per row serves both sides. After the level, :math:`v_k = \max(0, l_k - C_k \dot q,
C_k \dot q - u_k)`, :math:`A_k Z_{k-1}` is appended to the eliminated space (rank-revealing
SVD, relative tolerance ``rank_tolerance``) and :math:`x_k = \dot q`.

A last level, not reported, makes the result the minimum-norm lexicographic optimum:
:math:`\min \lVert x_K + Z_K z \rVert^2` under the same constraints.

Numerics and speed:

* a level without rows is skipped (status ``empty``);
* a level is first tried in closed form: the minimum-norm least-squares step of its
  equality rows in the null space, :math:`\Delta = (A_k P)^+ (b_k - A_k x_{k-1})` with
  :math:`P = I - R^\top R` (zero when it has none); if the result keeps the bounds, the
  kept slacks and the level's own inequality rows (to ``tolerance``), it *is* the level's
  optimum (an unconstrained optimum that is feasible). Only otherwise a QP is solved. The
  minimum-norm level likewise tries :math:`R^\top R\, x_K` first. In the usual tick (no
  bound binding, obstacles satisfied by the pose step) no QP runs at all;
* every carried constraint is relaxed to contain :math:`z = 0`
  (e.g. :math:`\min(\underline{q} - x, 0) \le Z z`), so each QP is feasible by construction
  and "stay where the levels above left you" is always an answer;
* the QP is strictly convex through ``regularization``: proxsuite's proximal parameter
  :math:`\rho`, or a proximal-point term :math:`\tfrac{\mu}{2}\lVert z - z_j\rVert^2` iterated to
  convergence for qpsolvers backends (see :mod:`.qp_backends`). Neither biases the
  optimum, unlike a fixed Tikhonov weight, which would leave residuals of order
  :math:`\mu\,\lVert z \rVert / \sigma` and make reachable levels look ``degraded``;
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
from typing import Any

import numpy as np

from ..exceptions import SolverError
from ..stack import FloatArray, Level, StackProblem
from .base import LevelReport, LevelStatus, Solution, Solver
from .qp_backends import PROXSUITE, QPBackend, make_backend
from .registry import register_solver

logger = logging.getLogger(__name__)

JOINT_LIMITS = "joint_limits"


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
    """Orthonormal basis (columns) of the orthogonal complement of ``row_basis``'s rows.

    Householder reflections of ``row_basis.T`` accumulated explicitly (a complete QR),
    written out because LAPACK's complete QR is several times slower on these thin
    matrices when OpenBLAS runs threaded. Shape (n, n - r).
    """
    r, n = row_basis.shape
    q = np.eye(n)
    v_all = row_basis.T.copy()  # (n, r)
    for k in range(r):
        x = v_all[k:, k]
        norm = float(np.linalg.norm(x))
        if norm == 0.0:
            continue
        v = x.copy()
        v[0] += math.copysign(norm, v[0]) if v[0] != 0.0 else norm
        beta = 2.0 / float(v @ v)
        v_all[k:, k:] -= beta * np.outer(v, v @ v_all[k:, k:])
        q[:, k:] -= beta * np.outer(q[:, k:] @ v, v)
    return q[:, r:]


class HierarchicalQPSolver(Solver):
    """Lexicographic hierarchical QP: bounds, then each level, then minimum norm.

    Args:
        backend: ``"proxsuite"`` (dense ProxQP, warm-started per level; default) or any
            qpsolvers backend name (``"daqp"``, ``"proxqp"``, ``"quadprog"``, ...).
        regularization: Proximal weight that makes each level's QP strictly convex
            (proxsuite's :math:`\\rho`; the proximal-point weight for qpsolvers backends).
            It does not bias the optimum (see the module docstring).
        tolerance: Threshold on a level's equality residual (``degraded`` above it) and on
            its inequality slack (``infeasible`` above it); also how far a closed-form
            candidate may miss a constraint and still be accepted.
        qp_tolerance: Absolute accuracy asked of the backend (default ``tolerance / 10``):
            finer than ``tolerance`` so that a reachable level is not reported short of it.
        rank_tolerance: Singular values of a projected equality matrix below
            ``rank_tolerance * max(1, ||A_k||_F)`` count as zero.
        active_tolerance: A bound or inequality row within this distance [rad/s, task
            units] of its limit counts as binding (``active``, ``saturated``).
        backend_options: Backend settings: proxsuite ``qp.settings`` attributes, or keyword
            arguments forwarded to the qpsolvers backend.
        strict: Raise :class:`~hyperik_pin.exceptions.SolverError` when a level's QP fails
            instead of reporting it ``failed``.

    Raises:
        UnknownBackendError: No backend of that name.
        BackendNotInstalledError: The backend's package is missing (message has the pip line).
        SolverError: A non-positive tolerance or a negative regularization.
    """

    name = "hqp"

    def __init__(self, backend: str = PROXSUITE, regularization: float = 1e-6,
                 tolerance: float = 1e-9, *, qp_tolerance: float | None = None,
                 rank_tolerance: float = 1e-10, active_tolerance: float = 1e-7,
                 backend_options: Mapping[str, Any] | None = None, strict: bool = False) -> None:
        for label, value in (("tolerance", tolerance), ("rank_tolerance", rank_tolerance),
                             ("active_tolerance", active_tolerance)):
            if not (math.isfinite(value) and value > 0.0):
                raise SolverError(f"hqp: {label} must be a positive number, got {value!r}")
        if not (math.isfinite(regularization) and regularization >= 0.0):
            raise SolverError(f"hqp: regularization must be >= 0, got {regularization!r}")
        if qp_tolerance is None:
            qp_tolerance = tolerance / 10.0
        if not (math.isfinite(qp_tolerance) and qp_tolerance > 0.0):
            raise SolverError(f"hqp: qp_tolerance must be a positive number, got {qp_tolerance!r}")
        self.backend_name = backend
        self.regularization = float(regularization)
        self.tolerance = float(tolerance)
        self.qp_tolerance = float(qp_tolerance)
        self.rank_tolerance = float(rank_tolerance)
        self.active_tolerance = float(active_tolerance)
        self.strict = strict
        self.backend: QPBackend = make_backend(backend, eps_abs=self.qp_tolerance,
                                               regularization=self.regularization,
                                               options=backend_options)
        # Warm start per cascade slot: (solution in joint space, slack) of the last tick.
        self._previous: dict[int, tuple[FloatArray, FloatArray]] = {}

    def reset(self) -> None:
        """Forget warm starts and backend workspaces."""
        self._previous.clear()
        self.backend.reset()

    # ------------------------------------------------------------------ input

    @staticmethod
    def _level_rows(level: Level, index: int, n: int) -> _LevelRows:
        eq, ineq = level.equalities, level.inequalities
        where = f"hqp: level {index} ({level.name!r})"
        if eq.matrix.shape != (eq.rows, n) or eq.target.shape != (eq.rows,) \
                or eq.activation.shape != (eq.rows,):
            raise SolverError(f"{where}: equality shapes {eq.matrix.shape}, {eq.target.shape}, "
                              f"{eq.activation.shape} do not match (m, {n}), (m,), (m,)")
        if ineq.matrix.shape != (ineq.rows, n) or ineq.lower.shape != (ineq.rows,) \
                or ineq.upper.shape != (ineq.rows,):
            raise SolverError(f"{where}: inequality shapes {ineq.matrix.shape}, "
                              f"{ineq.lower.shape}, {ineq.upper.shape} do not match "
                              f"(p, {n}), (p,), (p,)")
        if not (np.all(np.isfinite(eq.matrix)) and np.all(np.isfinite(eq.target))
                and np.all(np.isfinite(ineq.matrix))):
            raise SolverError(f"{where}: non-finite entries in its matrices or targets")
        if np.any(np.isnan(ineq.lower)) or np.any(np.isnan(ineq.upper)) \
                or np.any(ineq.lower == np.inf) or np.any(ineq.upper == -np.inf):
            raise SolverError(f"{where}: inequality bounds must be finite, -inf (lower) or "
                              "inf (upper)")
        bad = np.flatnonzero(ineq.lower > ineq.upper)
        if bad.size:
            i = int(bad[0])
            raise SolverError(f"{where}: inequality row {i} has lower {ineq.lower[i]!r} > "
                              f"upper {ineq.upper[i]!r}")
        kept_eq = eq.activation > 0.0
        kept_in = np.isfinite(ineq.lower) | np.isfinite(ineq.upper)
        if kept_eq.all() and kept_in.all():
            return _LevelRows(eq.matrix, eq.target, ineq.matrix, ineq.lower, ineq.upper)
        return _LevelRows(eq.matrix[kept_eq], eq.target[kept_eq], ineq.matrix[kept_in],
                          ineq.lower[kept_in], ineq.upper[kept_in])

    # ------------------------------------------------------------------ solve

    def solve(self, problem: StackProblem) -> Solution:
        """Solve one tick; see the module docstring for the cascade."""
        n = problem.nv
        lower = np.asarray(problem.lower, dtype=np.float64)
        upper = np.asarray(problem.upper, dtype=np.float64)
        if lower.shape != (n,) or upper.shape != (n,):
            raise SolverError(f"hqp: bounds of shapes {lower.shape}, {upper.shape}; expected ({n},)")
        if np.any(np.isnan(lower)) or np.any(np.isnan(upper)) or np.any(lower == np.inf) \
                or np.any(upper == -np.inf):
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

        outcomes = [cascade.level(k, level_rows) for k, level_rows in enumerate(rows)]
        cascade.minimum_norm(len(rows))

        qdot = np.clip(cascade.x, lower, upper)
        return self._solution(problem, qdot, outcomes, bounds_time)

    # ---------------------------------------------------------------- reports

    def _solution(self, problem: StackProblem, qdot: FloatArray, outcomes: list[_LevelOutcome],
                  bounds_time: float) -> Solution:
        lower, upper = problem.lower, problem.upper
        act = self.active_tolerance
        finite_lower, finite_upper = np.isfinite(lower), np.isfinite(upper)
        at_lower = finite_lower & (qdot <= lower + act)
        at_upper = finite_upper & (qdot >= upper - act)
        saturated = at_lower | at_upper
        bound_rows = int(np.count_nonzero(finite_lower) + np.count_nonzero(finite_upper))
        gap = np.maximum(lower - upper, 0.0)
        bound_residual = float(np.linalg.norm(0.5 * gap[np.isfinite(gap)]))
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
        eq_residual = float(np.linalg.norm(rows.eq_matrix @ qdot - rows.eq_target))
        values = rows.in_matrix @ qdot
        slack = float(np.linalg.norm(_violation(values, rows.in_lower, rows.in_upper)))
        act = self.active_tolerance
        active = int(np.count_nonzero((values <= rows.in_lower + act)
                                      | (values >= rows.in_upper - act)))
        status: LevelStatus
        if outcome.failed:
            status = "failed"
        elif slack > self.tolerance:
            status = "infeasible"
        elif eq_residual > self.tolerance:
            status = "degraded"
        else:
            status = "ok"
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
        self.bounded = np.flatnonzero(np.isfinite(lower) | np.isfinite(upper))
        self.lower_b = lower[self.bounded]
        self.upper_b = upper[self.bounded]
        self.x = np.zeros(n)
        self.row_basis = np.zeros((0, n))  # R: (r, n), orthonormal rows
        self._null_basis: FloatArray | None = np.eye(n)  # Z: (n, n - r), None when stale
        self.kept_matrix = np.zeros((0, n))  # C_j of the levels above, stacked
        self.kept_lower = np.zeros(0)  # l_j - v_j
        self.kept_upper = np.zeros(0)  # u_j + v_j

    # ------------------------------------------------------------ utilities

    @property
    def null_basis(self) -> FloatArray:
        if self._null_basis is None:
            self._null_basis = _complement_basis(self.row_basis)
        return self._null_basis

    def feasible(self, q: FloatArray) -> bool:
        """Does ``q`` keep the bounds and every kept inequality (to ``tolerance``)?"""
        tol = self.solver.tolerance
        if np.any(q < self.lower - tol) or np.any(q > self.upper + tol):
            return False
        if self.kept_matrix.shape[0]:
            values = self.kept_matrix @ q
            if np.any(values < self.kept_lower - tol) or np.any(values > self.kept_upper + tol):
                return False
        return True

    def carried_constraints(self, z_basis: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Bounds and kept inequalities in ``z`` (``q = x + Z z``), relaxed to contain 0."""
        x = self.x
        kept = self.kept_matrix.shape[0]
        nb = self.bounded.shape[0]
        matrix = np.empty((nb + kept, z_basis.shape[1]))  # (nb + kept, nz)
        matrix[:nb] = z_basis[self.bounded]
        low = np.empty(nb + kept)
        high = np.empty(nb + kept)
        xb = x[self.bounded]
        np.minimum(self.lower_b - xb, 0.0, out=low[:nb])
        np.maximum(self.upper_b - xb, 0.0, out=high[:nb])
        if kept:
            matrix[nb:] = self.kept_matrix @ z_basis
            values = self.kept_matrix @ x
            np.minimum(self.kept_lower - values, 0.0, out=low[nb:])
            np.maximum(self.kept_upper - values, 0.0, out=high[nb:])
        return matrix, low, high

    def _solve_qp(self, slot: int, hessian: FloatArray, gradient: FloatArray,
                  matrix: FloatArray, low: FloatArray, high: FloatArray,
                  guess: FloatArray | None, what: str) -> tuple[FloatArray | None, int]:
        result = self.solver.backend.solve(slot, hessian, gradient, matrix, low, high, guess)
        if result.solved:
            if result.message:
                logger.debug("hqp %s: %s", what, result.message)
            return result.x, result.iterations
        if self.solver.strict:
            raise SolverError(f"hqp: QP of {what} failed: {result.message}")
        logger.warning("hqp: QP of %s failed (%s); keeping the levels above", what, result.message)
        return None, result.iterations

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
            u_svd, s_svd, vt_svd = np.linalg.svd(projected, full_matrices=False)
            sigma_min = float(s_svd[-1])
            threshold = solver.rank_tolerance * max(1.0, float(np.linalg.norm(a)))
            rank = int(np.count_nonzero(s_svd > threshold))
            new_rows = vt_svd[:rank]  # (rank, n), orthogonal to R
            step = new_rows.T @ ((u_svd[:, :rank].T @ (b - a @ x)) / s_svd[:rank])

        # Closed form: the unconstrained optimum, if it is feasible, is the optimum.
        candidate = x + step
        iterations = 0
        failed = False
        ok = self.feasible(candidate)
        if ok and p:
            ok = bool(np.all(_violation(c @ candidate, lo, up) <= solver.tolerance))
        if ok:
            q = candidate
            slack = np.zeros(p)
        else:
            q, slack, iterations, failed = self._level_qp(slot, rows)

        self._previous_store(slot, q, slack)
        violation = _violation(c @ q, lo, up) if p else np.zeros(0)
        if p:
            self.kept_matrix = np.vstack((self.kept_matrix, c))
            self.kept_lower = np.concatenate((self.kept_lower, lo - violation))
            self.kept_upper = np.concatenate((self.kept_upper, up + violation))
        if rank:
            self.row_basis = np.vstack((self.row_basis, new_rows))
            self._null_basis = None
        self.x = q
        return _LevelOutcome(rows, rank, sigma_min, iterations, time.perf_counter() - start, failed)

    def _previous_store(self, slot: int, q: FloatArray, slack: FloatArray) -> None:
        self.solver._previous[slot] = (q, slack)

    def _guess(self, slot: int, z_basis: FloatArray, p: int) -> FloatArray | None:
        previous = self.solver._previous.get(slot)
        if previous is None:
            return None
        q_prev, w_prev = previous
        z = z_basis.T @ (q_prev - self.x)
        w = w_prev if w_prev.shape[0] == p else np.zeros(p)
        return np.concatenate((z, w))

    def _level_qp(self, slot: int, rows: _LevelRows) -> tuple[FloatArray, FloatArray, int, bool]:
        """The level's QP in ``(z, w)``; returns ``(q, w, iterations, failed)``."""
        x = self.x
        a, b = rows.eq_matrix, rows.eq_target
        c, lo, up = rows.in_matrix, rows.in_lower, rows.in_upper
        p = c.shape[0]
        z_basis = self.null_basis  # (n, nz)
        nz = z_basis.shape[1]
        if nz == 0:  # the levels above fix qdot: nothing to choose
            return x, np.zeros(p), 0, False
        nvar = nz + p
        hessian = np.zeros((nvar, nvar))
        gradient = np.zeros(nvar)
        if a.shape[0]:
            az = a @ z_basis  # (m, nz)
            hessian[:nz, :nz] = az.T @ az
            gradient[:nz] = az.T @ (a @ x - b)
        hessian[nz:, nz:] = np.eye(p)
        carried, low_c, high_c = self.carried_constraints(z_basis)
        k = carried.shape[0]
        matrix = np.zeros((k + p, nvar))  # (k + p, nz + p)
        matrix[:k, :nz] = carried
        low = np.empty(k + p)
        high = np.empty(k + p)
        low[:k], high[:k] = low_c, high_c
        if p:
            matrix[k:, :nz] = c @ z_basis
            matrix[k:, nz:] = np.eye(p)
            values = c @ x
            low[k:] = lo - values
            high[k:] = up - values
        solution, iterations = self._solve_qp(slot, hessian, gradient, matrix, low, high,
                                              self._guess(slot, z_basis, p), f"level {slot}")
        if solution is None:
            return x, np.zeros(p), iterations, True
        return x + z_basis @ solution[:nz], solution[nz:], iterations, False

    def minimum_norm(self, slot: int) -> None:
        """The last level: the minimum-norm point of what the levels above allow."""
        x = self.x
        basis = self.row_basis
        candidate = basis.T @ (basis @ x) if basis.shape[0] else np.zeros(self.n)
        if self.feasible(candidate):
            self.x = candidate
            self._previous_store(slot, candidate, np.zeros(0))
            return
        z_basis = self.null_basis
        nz = z_basis.shape[1]
        if nz == 0:
            return
        matrix, low, high = self.carried_constraints(z_basis)
        solution, _ = self._solve_qp(slot, np.eye(nz), z_basis.T @ x, matrix, low, high,
                                     self._guess(slot, z_basis, 0), "the minimum-norm level")
        if solution is not None:
            self.x = x + z_basis @ solution
        self._previous_store(slot, self.x, np.zeros(0))


register_solver("hqp", HierarchicalQPSolver)
