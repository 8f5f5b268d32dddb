r"""Cubic spline through via points with two virtual points (thesis §4.1.4, SPEC §5).

The desired end-effector trajectory :math:`x_d(t)` is a C2 cubic spline through
:math:`k \ge 2` via points :math:`p_0, \dots, p_{k-1}` (in any dimension ``d``) at times
:math:`0 = \tau_0 < \dots < \tau_{k-1} = T`, at rest at both ends:

.. math::

    \dot x_d(0) = \ddot x_d(0) = 0, \qquad \dot x_d(T) = \ddot x_d(T) = 0 .

A cubic spline has only two free boundary conditions, so, as in the thesis (after
Biagiotti & Melchiorri [11], §4.4.4), two *virtual points* are inserted: one inside the
first segment and one inside the last. Their times are fixed (the midpoint of the first and
of the last segment; with ``k == 2`` the single segment is split at 1/3 and 2/3) and their
positions are extra unknowns, which buy the two extra conditions on the accelerations.

Symbols. The ``n + 1 = k + 2`` knots (via and virtual) are :math:`t_0 < \dots < t_n`
with positions :math:`q_j` and segment lengths :math:`h_j = t_{j+1} - t_j` [s]. The unknowns
are the knot accelerations :math:`M_j = \ddot x_d(t_j)` [m/s^2]; :math:`M_0 = M_n = 0`.
On segment ``j``, with :math:`s = t - t_j \in [0, h_j]`,

.. math::

    x_d(t) = q_j + b_j s + \tfrac{M_j}{2} s^2 + \tfrac{M_{j+1} - M_j}{6 h_j} s^3,
    \qquad b_j = \frac{q_{j+1} - q_j}{h_j} - \frac{h_j (2 M_j + M_{j+1})}{6}.      (S1)

Continuity of the velocity at every interior knot ``j = 1 .. n-1`` gives the classic
tridiagonal relation

.. math::

    h_{j-1} M_{j-1} + 2 (h_{j-1} + h_j) M_j + h_j M_{j+1}
    = 6 \Big( \frac{q_{j+1} - q_j}{h_j} - \frac{q_j - q_{j-1}}{h_{j-1}} \Big).        (S2)

Zero end velocity in (S1) fixes the virtual positions as functions of the accelerations,

.. math::

    q_1 = q_0 + \tfrac{h_0^2}{6} M_1, \qquad q_{n-1} = q_n + \tfrac{h_{n-1}^2}{6} M_{n-1},  (S3)

and substituting (S3) into (S2) keeps the system in :math:`M_1 .. M_{n-1}` tridiagonal
(``k`` equations, one right-hand side column per coordinate). It is strictly diagonally
dominant with the virtual points at the midpoints / thirds, hence always solvable.
"""

from __future__ import annotations

import bisect
import math
from typing import Literal, NamedTuple, final, get_args

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .exceptions import TargetError

FloatArray = NDArray[np.float64]

Timing = Literal["chord", "uniform"]
"""How a total ``duration`` is split over the segments between via points."""

_TIMINGS: tuple[str, ...] = get_args(Timing)


class TrajectorySample(NamedTuple):
    """The desired state at one instant.

    Attributes:
        position: :math:`x_d(t)` [m] (or [rad] for headings), shape (d,).
        velocity: :math:`\\dot x_d(t)` [m/s], shape (d,).
        acceleration: :math:`\\ddot x_d(t)` [m/s^2], shape (d,).
    """

    position: FloatArray  # (d,)
    velocity: FloatArray  # (d,)
    acceleration: FloatArray  # (d,)


class TrajectorySamples(NamedTuple):
    """The desired state at ``m`` instants (rows follow the requested times).

    Attributes:
        positions: [m], shape (m, d).
        velocities: [m/s], shape (m, d).
        accelerations: [m/s^2], shape (m, d).
    """

    positions: FloatArray  # (m, d)
    velocities: FloatArray  # (m, d)
    accelerations: FloatArray  # (m, d)


class SplineKnots(NamedTuple):
    """All knots of the spline: the via points plus the two virtual points.

    Attributes:
        times: Knot times [s], strictly increasing, shape (k + 2,).
        positions: Knot positions [m], shape (k + 2, d); rows 1 and k are virtual.
    """

    times: FloatArray  # (k + 2,)
    positions: FloatArray  # (k + 2, d)


def _read_only(array: FloatArray) -> FloatArray:
    array.setflags(write=False)
    return array


def _as_float(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TargetError(f"{name} must be a real number [s]; got {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise TargetError(f"{name} must be finite [s]; got {number!r}")
    return number


def _validate_via_points(via_points: ArrayLike) -> FloatArray:
    try:
        points = np.array(via_points, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise TargetError(
            f"via_points must be a numeric array of shape (k, d); could not convert: {error}"
        ) from error
    if points.ndim != 2 or points.shape[1] < 1:
        raise TargetError(
            "via_points must have shape (k, d) with k >= 2 points and d >= 1 coordinates "
            f"(pass shape (k, 1) for 1-D data); got shape {points.shape}"
        )
    if points.shape[0] < 2:
        raise TargetError(f"via_points needs at least 2 points (k >= 2); got k = {points.shape[0]}")
    if not np.all(np.isfinite(points)):
        rows = sorted({int(r) for r in np.nonzero(~np.isfinite(points))[0]})
        raise TargetError(f"via_points must be finite; rows {rows} contain nan or inf")
    return points


def _via_times_from_duration(points: FloatArray, duration: float, timing: str) -> FloatArray:
    if duration <= 0.0:
        raise TargetError(f"duration must be > 0 [s]; got {duration!r}")
    if timing == "uniform":
        weights = np.ones(points.shape[0] - 1)
    else:  # "chord"
        weights = np.linalg.norm(np.diff(points, axis=0), axis=1)
        zero = np.nonzero(weights <= 0.0)[0]
        if zero.size:
            i = int(zero[0])
            raise TargetError(
                f"via_points {i} and {i + 1} are identical: zero-length chord, so timing='chord' "
                "cannot give that segment a duration; remove the duplicate, use "
                "timing='uniform', or give explicit times"
            )
    times = np.concatenate(([0.0], np.cumsum(weights)))
    times *= duration / times[-1]
    times[-1] = duration
    return times


def _validate_times(times: ArrayLike, k: int) -> FloatArray:
    try:
        values = np.array(times, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise TargetError(f"times must be a numeric array of shape ({k},) [s]: {error}") from error
    if values.shape != (k,):
        raise TargetError(
            f"times must have shape ({k},), one time per via point [s]; got shape {values.shape}"
        )
    if not np.all(np.isfinite(values)):
        raise TargetError(f"times must be finite [s]; got {values.tolist()}")
    if values[0] != 0.0:
        raise TargetError(f"times must start at 0 [s]; got times[0] = {values[0]!r}")
    steps = np.diff(values)
    if np.any(steps <= 0.0):
        i = int(np.nonzero(steps <= 0.0)[0][0])
        raise TargetError(
            "times must be strictly increasing [s]; "
            f"got times[{i}] = {values[i]!r} >= times[{i + 1}] = {values[i + 1]!r}"
        )
    return values


def _virtual_knot_times(via_times: FloatArray) -> FloatArray:
    """Insert the two virtual knot times: midpoints of the first and last segments (k >= 3),
    or the thirds of the only segment (k == 2). Returns shape (k + 2,)."""
    if via_times.size == 2:
        t0, t1 = float(via_times[0]), float(via_times[1])
        first, last = t0 + (t1 - t0) / 3.0, t0 + 2.0 * (t1 - t0) / 3.0
    else:
        first = 0.5 * (via_times[0] + via_times[1])
        last = 0.5 * (via_times[-2] + via_times[-1])
    return np.concatenate(([via_times[0], first], via_times[1:-1], [last, via_times[-1]]))


def _solve_knot_accelerations(
    knot_times: FloatArray, via_points: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Solve (S2) with (S3) substituted for the interior accelerations M_1 .. M_{n-1}.

    Args:
        knot_times: t_0 .. t_n [s], shape (n + 1,) with n = k + 1.
        via_points: p_0 .. p_{k-1} [m], shape (k, d).

    Returns:
        (positions, accelerations) at all knots, shapes (n + 1, d) each; rows 1 and n-1
        of positions are the solved virtual points.
    """
    n = knot_times.size - 1
    h = np.diff(knot_times)  # (n,)
    # q_j = q_known_j + c_j M_j, (S3): the virtual rows start at the end point they leave.
    q_known = np.concatenate(
        (via_points[:1], via_points[:1], via_points[1:-1], via_points[-1:], via_points[-1:])
    )  # (n + 1, d)
    c = np.zeros(n + 1)
    c[1] = h[0] ** 2 / 6.0
    c[n - 1] = h[n - 1] ** 2 / 6.0

    j = np.arange(1, n)  # interior knots, one equation each
    diagonal = 2.0 * (h[j - 1] + h[j]) + 6.0 * c[j] * (1.0 / h[j] + 1.0 / h[j - 1])
    lower = h[j - 1] - 6.0 * c[j - 1] / h[j - 1]  # coefficient of M_{j-1}
    upper = h[j] - 6.0 * c[j + 1] / h[j]  # coefficient of M_{j+1}
    slopes = np.diff(q_known, axis=0) / h[:, None]  # (n, d)
    rhs = 6.0 * (slopes[1:] - slopes[:-1])  # (n - 1, d)

    # Banded (tridiagonal) matrix; k x k is small, so a dense LU with pivoting is used.
    matrix = np.diag(diagonal) + np.diag(lower[1:], -1) + np.diag(upper[:-1], 1)
    interior = np.linalg.solve(matrix, rhs)  # (n - 1, d)

    accelerations = np.zeros_like(q_known)
    accelerations[1:n] = interior
    positions = q_known + c[:, None] * accelerations
    return positions, accelerations


@final
class CubicSplineTrajectory:
    r"""C2 cubic spline through via points, at rest (zero velocity and acceleration) at both
    ends, via two virtual points (thesis §4.1.4; equations (S1)-(S3) in the module docstring).

    Args:
        via_points: Points to pass through [m] (or [rad]), shape (k, d), k >= 2, d >= 1.
        duration: Total motion time T [s] > 0, split over the segments by ``timing``.
        times: Explicit time of every via point [s], shape (k,), strictly increasing from 0.
            Exactly one of ``duration`` and ``times`` must be given.
        timing: With ``duration``: ``"chord"`` (segment times proportional to the distance
            between consecutive via points) or ``"uniform"`` (equal segment times).
            Ignored with ``times`` (but still validated).
        hold: Time [s] >= 0 the target rests at the last point after the motion.

    Raises:
        TargetError: Any invalid argument; the message names it and says what is valid.

    Sampling clamps ``t`` to ``[0, end_time]``: before 0 the first point at rest, after
    ``duration`` the last point at rest.
    """

    __slots__ = (
        "_breaks",
        "_breaks_list",
        "_coefficients",
        "_duration",
        "_end_time",
        "_hold",
        "_knots",
        "_rest_first",
        "_rest_last",
        "_via_points",
        "_via_times",
    )

    def __init__(
        self,
        via_points: ArrayLike,
        *,
        duration: float | None = None,
        times: ArrayLike | None = None,
        timing: Timing = "chord",
        hold: float = 0.0,
    ) -> None:
        points = _validate_via_points(via_points)
        if timing not in _TIMINGS:
            raise TargetError(f"timing must be one of {list(_TIMINGS)}; got {timing!r}")
        hold_s = _as_float("hold", hold)
        if hold_s < 0.0:
            raise TargetError(f"hold must be >= 0 [s]; got {hold_s!r}")
        if (duration is None) == (times is None):
            given = "both" if duration is not None else "neither"
            raise TargetError(
                f"give exactly one of duration (total time [s]) and times (one per via point); "
                f"got {given}"
            )
        if duration is not None:
            via_times = _via_times_from_duration(points, _as_float("duration", duration), timing)
        else:
            assert times is not None
            via_times = _validate_times(times, points.shape[0])

        knot_times = _virtual_knot_times(via_times)
        knot_positions, accelerations = _solve_knot_accelerations(knot_times, points)
        if not np.all(np.isfinite(knot_positions)) or not np.all(np.isfinite(accelerations)):
            raise TargetError(
                "the spline is numerically degenerate (non-finite accelerations); check that "
                "segment times are not vanishingly small compared to the others"
            )

        # Coefficients per segment (S1), ascending powers of s: shape (n, 4, d).
        h = np.diff(knot_times)[:, None]  # (n, 1)
        q, m = knot_positions, accelerations
        b = (q[1:] - q[:-1]) / h - h * (2.0 * m[:-1] + m[1:]) / 6.0
        coefficients = np.stack((q[:-1], b, 0.5 * m[:-1], (m[1:] - m[:-1]) / (6.0 * h)), axis=1)

        self._via_points = _read_only(points)
        self._via_times = _read_only(via_times)
        self._knots = SplineKnots(_read_only(knot_times), _read_only(knot_positions))
        self._duration = float(via_times[-1])
        self._hold = hold_s
        self._end_time = self._duration + hold_s
        self._breaks = _read_only(knot_times.copy())  # (n + 1,)
        self._breaks_list: list[float] = knot_times.tolist()  # bisect on floats: cheap per tick
        self._coefficients = _read_only(coefficients)
        # Rest states (position, velocity, acceleration rows), shape (3, d), read-only.
        rest = np.zeros((2, 3, points.shape[1]))
        rest[0, 0], rest[1, 0] = points[0], points[-1]
        self._rest_first = _read_only(rest[0])
        self._rest_last = _read_only(rest[1])

    # ----------------------------------------------------------------- properties
    @property
    def via_points(self) -> FloatArray:
        """Via points [m], shape (k, d) (read-only)."""
        return self._via_points

    @property
    def knot_times(self) -> FloatArray:
        """Time of every via point [s], shape (k,) (read-only); starts at 0, ends at duration."""
        return self._via_times

    @property
    def all_knots(self) -> SplineKnots:
        """Via plus virtual knots: times [s] shape (k + 2,), positions [m] shape (k + 2, d)."""
        return self._knots

    @property
    def segment_coefficients(self) -> FloatArray:
        """Polynomial of every segment, shape (k + 1, 4, d) (read-only):
        :math:`x_d(t) = \\sum_{m=0}^{3} C[j, m] (t - t_j)^m` on :math:`[t_j, t_{j+1}]`,
        with :math:`t_j` = ``all_knots.times[j]``."""
        return self._coefficients

    @property
    def duration(self) -> float:
        """Time at which the motion ends, i.e. of the last via point [s]."""
        return self._duration

    @property
    def hold(self) -> float:
        """Rest time at the last point after the motion [s]."""
        return self._hold

    @property
    def end_time(self) -> float:
        """``duration + hold`` [s]."""
        return self._end_time

    @property
    def dim(self) -> int:
        """Number of coordinates d."""
        return int(self._via_points.shape[1])

    # ----------------------------------------------------------------- sampling
    def _locate(self, t: float) -> tuple[int, float]:
        """Segment index and local time s [s]; index -1 / -2 mean before start / after end."""
        if not math.isfinite(t):
            raise TargetError(f"t must be finite [s]; got {t!r}")
        if t <= 0.0:
            return -1, 0.0
        if t >= self._duration:
            return -2, 0.0
        # bisect on a list of floats: ~0.15 us per tick, against ~1.5 us for a scalar
        # np.searchsorted (sample_many uses np.searchsorted, same side="right" convention).
        j = bisect.bisect_right(self._breaks_list, t) - 1
        return j, t - self._breaks_list[j]

    def _evaluate(self, t: float) -> FloatArray:
        """Rows position, velocity, acceleration at ``t``, shape (3, d), one new array.

        Differentiating (S1): ``[x, x', x''] = B(s) C_j`` with
        ``B(s) = [[1, s, s^2, s^3], [0, 1, 2s, 3s^2], [0, 0, 2, 6s]]``.
        """
        j, s = self._locate(float(t))
        if j < 0:
            return self._rest_first if j == -1 else self._rest_last
        s2 = s * s
        basis = np.array(
            ((1.0, s, s2, s2 * s), (0.0, 1.0, 2.0 * s, 3.0 * s2), (0.0, 0.0, 2.0, 6.0 * s))
        )
        return np.dot(basis, self._coefficients[j])

    def sample(self, t: float) -> TrajectorySample:
        """Position [m], velocity [m/s] and acceleration [m/s^2] at time ``t`` [s], each (d,).

        ``t`` is clamped to ``[0, end_time]``: the first point at rest before 0, the last
        point at rest after ``duration``. Cost: one bisection and one (3, 4) @ (4, d) product;
        the three fields are rows of one freshly allocated (3, d) array.
        """
        rows = self._evaluate(t)
        if not rows.flags.writeable:  # a shared rest state: hand out a copy
            rows = rows.copy()
        return TrajectorySample(rows[0], rows[1], rows[2])

    def position(self, t: float) -> FloatArray:
        """:math:`x_d(t)` [m], shape (d,); same value as ``sample(t).position``."""
        return self._evaluate(t)[0].copy()

    def velocity(self, t: float) -> FloatArray:
        """:math:`\\dot x_d(t)` [m/s], shape (d,); same value as ``sample(t).velocity``."""
        return self._evaluate(t)[1].copy()

    def acceleration(self, t: float) -> FloatArray:
        """:math:`\\ddot x_d(t)` [m/s^2], shape (d,); same value as ``sample(t).acceleration``."""
        return self._evaluate(t)[2].copy()

    def sample_many(self, ts: ArrayLike) -> TrajectorySamples:
        """Vectorised :meth:`sample`: times ``ts`` [s] of shape (m,) give (m, d) arrays.

        Row ``i`` equals ``sample(ts[i])`` up to rounding (a batched product instead of
        one small product per time); the rest states before 0 and after ``duration`` are
        exact.
        """
        try:
            times = np.array(ts, dtype=np.float64)
        except (TypeError, ValueError) as error:
            raise TargetError(f"ts must be a numeric array of shape (m,) [s]: {error}") from error
        if times.ndim != 1:
            raise TargetError(f"ts must have shape (m,); got shape {times.shape}")
        if not np.all(np.isfinite(times)):
            raise TargetError("ts must be finite [s]; it contains nan or inf")
        j = np.searchsorted(self._breaks, times, side="right") - 1
        np.clip(j, 0, self._breaks.size - 2, out=j)
        s = times - self._breaks[j]  # (m,)
        one, zero = np.ones_like(s), np.zeros_like(s)
        basis = np.stack(
            (
                np.stack((one, s, s * s, s * s * s), axis=-1),
                np.stack((zero, one, 2.0 * s, 3.0 * s * s), axis=-1),
                np.stack((zero, zero, 2.0 * one, 6.0 * s), axis=-1),
            ),
            axis=1,
        )  # (m, 3, 4)
        rows = np.matmul(basis, self._coefficients[j])  # (m, 3, d)
        rows[times <= 0.0] = self._rest_first
        rows[times >= self._duration] = self._rest_last
        return TrajectorySamples(
            np.ascontiguousarray(rows[:, 0]),
            np.ascontiguousarray(rows[:, 1]),
            np.ascontiguousarray(rows[:, 2]),
        )

    def __repr__(self) -> str:
        return (
            f"CubicSplineTrajectory(k={self._via_points.shape[0]}, dim={self.dim}, "
            f"duration={self._duration:g} s, hold={self._hold:g} s)"
        )
