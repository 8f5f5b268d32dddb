"""What every solver returns, and the base class they share."""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np

from ..stack import FloatArray, StackProblem

LevelStatus = Literal["ok", "empty", "degraded", "infeasible", "failed"]


class LevelReport(NamedTuple):
    """Diagnostics of one priority level after a solve (a named tuple of scalars: a few
    are made every control tick).

    Attributes:
        name: Level name (``"joint_limits"`` for the bounds, then the stack's levels).
        rows: Number of rows the level had (equalities + inequalities).
        active: Rows that acted: saturated joints, activated or binding rows.
        rank: Numerical rank of the level's projected matrix (recursive solvers).
        sigma_min: Smallest singular value of the projected matrix, 0 when empty.
        damping: Damping used in the damped pseudo-inverse [same units as sigma].
        residual: Equality rows: ``||A qdot - b||`` (activation-weighted);
            inequality rows: ``||max(0, l - C qdot, C qdot - u)||``.
        status: ``ok``; ``empty`` (nothing to do); ``degraded`` (the level could only be
            met partly because of the levels above or a singularity); ``infeasible``
            (inequality rows not kept: ``hqp`` solves each level's QP, so for it the levels
            above make them impossible; ``exact`` and ``successive`` hold violated rows at
            their bounds for a few passes, and rows still missed after them are reported
            so even where a QP could keep them); ``failed`` (backend error).
        iterations: Solver iterations (QP backends; active-set passes otherwise).
        time_s: Time spent on this level [s].
    """

    name: str
    rows: int
    active: int
    rank: int
    sigma_min: float
    damping: float
    residual: float
    status: LevelStatus
    iterations: int = 0
    time_s: float = 0.0


@dataclass(frozen=True)
class Solution:
    """Result of one solve.

    Attributes:
        qdot: Joint velocity [rad/s], shape (n,).
        levels: One report per level, ``joint_limits`` first.
        saturated: Joints held at one of their velocity bounds, shape (n,).
    """

    qdot: FloatArray
    levels: tuple[LevelReport, ...]
    saturated: np.ndarray

    def level_statuses(self) -> dict[str, str]:
        """Each level's status, by name, in the order of :attr:`levels` (a new dict)."""
        return {report.name: report.status for report in self.levels}

    def level(self, name: str) -> LevelReport:
        for report in self.levels:
            if report.name == name:
                return report
        raise KeyError(f"no level {name!r}; levels: {[r.name for r in self.levels]}")


class Solver(abc.ABC):
    """Turns a :class:`StackProblem` into a :class:`Solution`. Takes matrices only."""

    name: str = ""

    @abc.abstractmethod
    def solve(self, problem: StackProblem) -> Solution:
        """Solve one tick."""

    def reset(self) -> None:  # noqa: B027 - optional hook, default has no state
        """Forget warm-start state (called when a run restarts)."""
