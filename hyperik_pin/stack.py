"""The task stack as matrices: what every solver consumes.

A :class:`StackProblem` is the whole velocity-level problem of one control tick,
with nothing of Pinocchio or coal left in it:

* hard joint-velocity bounds ``lower <= qdot <= upper`` [rad/s]: the joint-limit level,
  always the highest priority (SPEC §3, level 1);
* an ordered tuple of :class:`Level`, highest priority first (obstacles, then the tip
  pose in the thesis's stack).

Each level carries two descriptions of the same task, and each solver reads the one
it is built for:

* equality rows ``A qdot = b`` with a per-row activation in [0, 1] (the recursive
  solvers of the thesis, eqs. 3.19-3.21, scale rows by their activation);
* inequality rows ``l <= C qdot <= u`` (the hierarchical QP of ``hqp``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from .exceptions import SolverError

FloatArray = NDArray[np.float64]


def _empty_rows(n: int) -> FloatArray:
    return np.zeros((0, n))


@dataclass(frozen=True)
class EqualityRows:
    """Rows ``matrix @ qdot = target``, each weighted by an activation.

    Attributes:
        matrix: Task Jacobian, shape (m, n).
        target: Desired task velocity, shape (m,).
        activation: Per-row activation in [0, 1], shape (m,); 1 = fully enforced.
    """

    matrix: FloatArray
    target: FloatArray
    activation: FloatArray

    @staticmethod
    def empty(n: int) -> EqualityRows:
        return EqualityRows(_empty_rows(n), np.zeros(0), np.zeros(0))

    @property
    def rows(self) -> int:
        return int(self.matrix.shape[0])


@dataclass(frozen=True)
class InequalityRows:
    """Rows ``lower <= matrix @ qdot <= upper`` (use ``-inf``/``inf`` for one side).

    Attributes:
        matrix: Constraint Jacobian, shape (p, n).
        lower: Lower bounds, shape (p,).
        upper: Upper bounds, shape (p,).
    """

    matrix: FloatArray
    lower: FloatArray
    upper: FloatArray

    @staticmethod
    def empty(n: int) -> InequalityRows:
        return InequalityRows(_empty_rows(n), np.zeros(0), np.zeros(0))

    @property
    def rows(self) -> int:
        return int(self.matrix.shape[0])


@dataclass(frozen=True)
class Level:
    """One priority level of the stack.

    Attributes:
        name: Human-readable name used in reports (``"obstacles"``, ``"pose"``).
        equalities: Equality form of the level's task.
        inequalities: Inequality form of the level's task.
    """

    name: str
    equalities: EqualityRows
    inequalities: InequalityRows

    @staticmethod
    def from_equalities(name: str, matrix: FloatArray, target: FloatArray,
                        activation: FloatArray | None = None) -> Level:
        n = matrix.shape[1]
        act = np.ones(matrix.shape[0]) if activation is None else activation
        return Level(name, EqualityRows(matrix, target, act), InequalityRows.empty(n))

    @staticmethod
    def from_inequalities(name: str, matrix: FloatArray, lower: FloatArray,
                          upper: FloatArray) -> Level:
        n = matrix.shape[1]
        return Level(name, EqualityRows.empty(n), InequalityRows(matrix, lower, upper))


@dataclass(frozen=True)
class StackProblem:
    """The velocity-level problem of one tick.

    Attributes:
        lower: Hard lower bound on qdot [rad/s], shape (n,); ``-inf`` where unbounded.
        upper: Hard upper bound on qdot [rad/s], shape (n,); ``inf`` where unbounded.
        levels: Priority levels below the bounds, highest first.
        bound_names: Name of each joint, for reports (optional).
        rest_velocity: Preferred joint velocity for null-space terms of the chapter-2
            baselines (eq. 2.4), shape (n,); ``None`` = zero.
    """

    lower: FloatArray
    upper: FloatArray
    levels: tuple[Level, ...]
    bound_names: tuple[str, ...] = field(default=())
    rest_velocity: FloatArray | None = None

    @property
    def nv(self) -> int:
        return int(self.lower.shape[0])

    def stacked(self, solver: str) -> tuple[FloatArray, FloatArray, FloatArray, np.ndarray,
                                            FloatArray, FloatArray, FloatArray, np.ndarray,
                                            FloatArray, FloatArray, tuple[str, ...]]:
        """The levels stacked as the compiled solves read them, after checking every shape
        (a clear error instead of reading past an array; indices are not checked):
        (eq_a, eq_b, eq_w, eq_off, in_c, in_lo, in_hi, in_off, lower, upper, names), float64
        and contiguous, level k's equality rows ``eq_off[k]:eq_off[k + 1]`` and inequality
        rows ``in_off[k]:in_off[k + 1]``.

        Raises:
            SolverError: A shape that does not match (``solver`` names the caller).
        """
        n = self.nv
        if self.lower.shape != (n,) or np.shape(self.upper) != (n,):
            raise SolverError(f"{solver}: bounds of shapes {np.shape(self.lower)}, "
                              f"{np.shape(self.upper)}; expected ({n},)")
        n_levels = len(self.levels)
        eq_off = np.zeros(n_levels + 1, dtype=np.int64)
        in_off = np.zeros(n_levels + 1, dtype=np.int64)
        for k, level in enumerate(self.levels):
            eq, ineq = level.equalities, level.inequalities
            m, p = eq.matrix.shape[0], ineq.matrix.shape[0]
            if not (eq.matrix.shape == (m, n) and eq.target.shape == eq.activation.shape == (m,)):
                raise SolverError(f"{solver}: level {k} ({level.name!r}): equality shapes "
                                  f"{np.shape(eq.matrix)}, {np.shape(eq.target)}, "
                                  f"{np.shape(eq.activation)} do not match (m, {n}), (m,), (m,)")
            if not (ineq.matrix.shape == (p, n) and ineq.lower.shape == ineq.upper.shape == (p,)):
                raise SolverError(f"{solver}: level {k} ({level.name!r}): inequality shapes "
                                  f"{np.shape(ineq.matrix)}, {np.shape(ineq.lower)}, "
                                  f"{np.shape(ineq.upper)} do not match (p, {n}), (p,), (p,)")
            eq_off[k + 1], in_off[k + 1] = eq_off[k] + m, in_off[k] + p
        eq_a, eq_b, eq_w = _stacked([lv.equalities for lv in self.levels], n, int(eq_off[-1]),
                                    ("matrix", "target", "activation"))
        in_c, in_lo, in_hi = _stacked([lv.inequalities for lv in self.levels], n,
                                      int(in_off[-1]), ("matrix", "lower", "upper"))
        return (eq_a, eq_b, eq_w, eq_off, in_c, in_lo, in_hi, in_off,
                np.asarray(self.lower, dtype=np.float64), np.asarray(self.upper, dtype=np.float64),
                tuple(lv.name for lv in self.levels))


def _stacked(parts: list, n: int, total: int, names: tuple[str, str, str]
             ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The levels' (matrix, vector, vector) fields ``names`` stacked, as float64: (total, n),
    (total,), (total,); the arrays themselves when one level has all the rows."""
    if total == 0:
        return np.zeros((0, n)), np.zeros(0), np.zeros(0)
    full = [part for part in parts if getattr(part, names[0]).shape[0]]
    if len(full) == 1:
        out = tuple(getattr(full[0], name) for name in names)
    else:
        out = tuple(np.concatenate([getattr(part, name) for part in full]) for name in names)
    return tuple(np.ascontiguousarray(x, dtype=np.float64) for x in out)  # type: ignore[return-value]
