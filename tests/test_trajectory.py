"""Tests of hyperik_pin.trajectory: the cubic spline with two virtual points (SPEC §5).

scipy.interpolate.CubicSpline is the independent reference: clamped (zero end velocity)
through all the knots, via and virtual, it must be the same spline, with zero end
accelerations.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.interpolate import CubicSpline

from hyperik_pin.exceptions import HyperIKError, TargetError
from hyperik_pin.trajectory import (
    CubicSplineTrajectory,
    SplineKnots,
    Timing,
    TrajectorySample,
    TrajectorySamples,
)

TOL = 1e-9


@pytest.fixture(autouse=True)
def _floating_point_errors_are_failures() -> Iterator[None]:
    # Underflow to zero is benign (e.g. squaring a tiny coordinate); all else raises.
    with np.errstate(all="raise", under="ignore"):
        yield


def _points(k: int, d: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1.0, 1.0, size=(k, d))


def _reference(trajectory: CubicSplineTrajectory) -> CubicSpline:
    times, positions = trajectory.all_knots
    zero = np.zeros(trajectory.dim)
    return CubicSpline(times, positions, bc_type=((1, zero), (1, zero)))


def _polynomial(trajectory: CubicSplineTrajectory, j: int, s: float) -> tuple[np.ndarray, ...]:
    """Position, velocity, acceleration of segment j at local time s, from its coefficients."""
    c = trajectory.segment_coefficients[j]  # (4, d)
    position = c[0] + c[1] * s + c[2] * s**2 + c[3] * s**3
    velocity = c[1] + 2.0 * c[2] * s + 3.0 * c[3] * s**2
    acceleration = 2.0 * c[2] + 6.0 * c[3] * s
    return position, velocity, acceleration


def _assert_scipy_agreement(trajectory: CubicSplineTrajectory, ts: np.ndarray) -> None:
    reference = _reference(trajectory)
    positions, velocities, accelerations = trajectory.sample_many(ts)
    scale = 1.0 + float(np.max(np.abs(reference(ts, 2))))
    np.testing.assert_allclose(positions, reference(ts), rtol=0.0, atol=TOL)
    np.testing.assert_allclose(velocities, reference(ts, 1), rtol=0.0, atol=TOL * scale)
    np.testing.assert_allclose(accelerations, reference(ts, 2), rtol=0.0, atol=TOL * scale)
    # The reference is only clamped in velocity: its end accelerations vanish because the
    # virtual points were placed for that.
    np.testing.assert_allclose(reference(0.0, 2), 0.0, atol=TOL * scale)
    np.testing.assert_allclose(reference(trajectory.duration, 2), 0.0, atol=TOL * scale)


def _assert_end_conditions(trajectory: CubicSplineTrajectory) -> None:
    """Zero velocity and acceleration at both ends, read from the polynomials themselves
    (sample() clamps to rest outside (0, duration), so sampling exactly 0 would prove nothing)."""
    times = trajectory.all_knots.times
    last = times.size - 2
    accel_scale = 1.0 + float(np.max(np.abs(trajectory.segment_coefficients[:, 2:])))
    _, v0, a0 = _polynomial(trajectory, 0, 0.0)
    _, v1, a1 = _polynomial(trajectory, last, times[-1] - times[-2])
    for value in (v0, v1):
        np.testing.assert_allclose(value, 0.0, atol=TOL)
    for value in (a0, a1):
        np.testing.assert_allclose(value, 0.0, atol=TOL * accel_scale)
    # And just inside the motion, through the public sampling.
    eps = 1e-12
    for t in (eps, trajectory.duration - eps):
        sample = trajectory.sample(t)
        np.testing.assert_allclose(sample.velocity, 0.0, atol=TOL)
        np.testing.assert_allclose(sample.acceleration, 0.0, atol=TOL * accel_scale)


@pytest.fixture(params=[(2, 1), (2, 3), (3, 2), (6, 2), (9, 3)], ids=lambda p: f"k{p[0]}-d{p[1]}")
def trajectory(request: pytest.FixtureRequest) -> CubicSplineTrajectory:
    k, d = request.param
    return CubicSplineTrajectory(_points(k, d, seed=k * 10 + d), duration=4.0, hold=1.5)


# ------------------------------------------------------------------ interpolation


def test_passes_through_every_via_point_at_its_time(trajectory: CubicSplineTrajectory) -> None:
    for t, point in zip(trajectory.knot_times, trajectory.via_points, strict=True):
        np.testing.assert_allclose(trajectory.position(t), point, rtol=0.0, atol=1e-12)
        np.testing.assert_allclose(trajectory.sample(t).position, point, rtol=0.0, atol=1e-12)


def test_knot_bookkeeping(trajectory: CubicSplineTrajectory) -> None:
    k, d = trajectory.via_points.shape
    knots = trajectory.all_knots
    assert isinstance(knots, SplineKnots)
    assert knots.times.shape == (k + 2,)
    assert knots.positions.shape == (k + 2, d)
    assert trajectory.segment_coefficients.shape == (k + 1, 4, d)
    assert trajectory.dim == d
    assert np.all(np.diff(knots.times) > 0.0)
    # Via points are the knots other than 1 and k (the virtual ones).
    via_rows = [0, *range(2, k), k + 1]
    np.testing.assert_array_equal(knots.times[via_rows], trajectory.knot_times)
    np.testing.assert_array_equal(knots.positions[via_rows], trajectory.via_points)
    assert trajectory.knot_times[0] == 0.0
    assert trajectory.knot_times[-1] == trajectory.duration == 4.0
    assert trajectory.end_time == pytest.approx(5.5)
    with pytest.raises(ValueError):
        trajectory.via_points[0, 0] = 1.0  # read-only


def test_virtual_points_sit_in_the_first_and_last_segment() -> None:
    trajectory = CubicSplineTrajectory(_points(4, 2), times=[0.0, 1.0, 3.0, 4.0])
    np.testing.assert_allclose(trajectory.all_knots.times, [0.0, 0.5, 1.0, 3.0, 3.5, 4.0])
    two = CubicSplineTrajectory(_points(2, 2), duration=3.0)
    np.testing.assert_allclose(two.all_knots.times, [0.0, 1.0, 2.0, 3.0])


def test_zero_velocity_and_acceleration_at_both_ends(trajectory: CubicSplineTrajectory) -> None:
    _assert_end_conditions(trajectory)
    for t in (0.0, trajectory.duration):
        sample = trajectory.sample(t)
        np.testing.assert_allclose(sample.velocity, 0.0, atol=TOL)
        np.testing.assert_allclose(sample.acceleration, 0.0, atol=TOL)


def test_c2_continuity_across_every_interior_knot(trajectory: CubicSplineTrajectory) -> None:
    times = trajectory.all_knots.times
    scale = 1.0 + float(np.max(np.abs(trajectory.segment_coefficients)))
    for j in range(1, times.size - 1):
        # Coefficients: segment j-1 at its end equals segment j at its start.
        left = _polynomial(trajectory, j - 1, times[j] - times[j - 1])
        right = _polynomial(trajectory, j, 0.0)
        for a, b in zip(left, right, strict=True):
            np.testing.assert_allclose(a, b, rtol=0.0, atol=1e-12 * scale)
        # Public sampling: left and right limits.
        below, above = trajectory.sample(times[j] - 1e-9), trajectory.sample(times[j] + 1e-9)
        np.testing.assert_allclose(below.position, above.position, atol=1e-8)
        np.testing.assert_allclose(below.velocity, above.velocity, atol=1e-7 * scale)
        np.testing.assert_allclose(below.acceleration, above.acceleration, atol=1e-6 * scale)


def test_agrees_with_scipy_clamped_spline(trajectory: CubicSplineTrajectory) -> None:
    ts = np.random.default_rng(1).uniform(0.0, trajectory.duration, size=1000)
    _assert_scipy_agreement(trajectory, ts)


def test_a_scipy_spline_clamped_only_in_velocity_through_via_points_differs() -> None:
    """Sanity check that the reference test can fail: without the virtual points, a clamped
    spline through the via points alone has non-zero end accelerations."""
    trajectory = CubicSplineTrajectory(_points(5, 2), duration=4.0)
    zero = np.zeros(2)
    clamped = ((1, zero), (1, zero))
    naive = CubicSpline(trajectory.knot_times, trajectory.via_points, bc_type=clamped)
    assert np.max(np.abs(naive(0.0, 2))) > 1e-3


def test_velocity_and_acceleration_are_finite_differences(
    trajectory: CubicSplineTrajectory,
) -> None:
    step = 1e-6
    rng = np.random.default_rng(2)
    for t in rng.uniform(step, trajectory.duration - step, size=200):
        sample = trajectory.sample(t)
        velocity = (trajectory.position(t + step) - trajectory.position(t - step)) / (2 * step)
        acceleration = (trajectory.velocity(t + step) - trajectory.velocity(t - step)) / (2 * step)
        np.testing.assert_allclose(sample.velocity, velocity, rtol=0.0, atol=1e-6)
        np.testing.assert_allclose(sample.acceleration, acceleration, rtol=0.0, atol=1e-5)


def test_methods_agree_with_sample(trajectory: CubicSplineTrajectory) -> None:
    for t in np.linspace(-1.0, trajectory.end_time + 1.0, 57):
        sample = trajectory.sample(t)
        assert isinstance(sample, TrajectorySample)
        np.testing.assert_array_equal(trajectory.position(t), sample.position)
        np.testing.assert_array_equal(trajectory.velocity(t), sample.velocity)
        np.testing.assert_array_equal(trajectory.acceleration(t), sample.acceleration)


def test_sample_many_equals_sample(trajectory: CubicSplineTrajectory) -> None:
    ts = np.concatenate(
        (
            np.random.default_rng(3).uniform(-1.0, trajectory.end_time + 1.0, size=300),
            trajectory.all_knots.times,
            [0.0, trajectory.duration, trajectory.end_time],
        )
    )
    samples = trajectory.sample_many(ts)
    assert isinstance(samples, TrajectorySamples)
    assert samples.positions.shape == (ts.size, trajectory.dim)
    assert samples.velocities.shape == samples.accelerations.shape == samples.positions.shape
    scale = 1.0 + float(np.max(np.abs(trajectory.segment_coefficients)))
    for i, t in enumerate(ts):
        sample = trajectory.sample(t)
        # Equal to rounding: a batched product against one small product per time.
        for many, one in zip(samples[:], sample, strict=True):
            np.testing.assert_allclose(many[i], one, rtol=0.0, atol=1e-13 * scale)
    # The rest states are exact.
    outside = (ts <= 0.0) | (ts >= trajectory.duration)
    assert outside.any()
    expected = np.array([trajectory.sample(t).position for t in ts[outside]])
    np.testing.assert_array_equal(samples.positions[outside], expected)
    np.testing.assert_array_equal(samples.velocities[outside], 0.0)
    np.testing.assert_array_equal(samples.accelerations[outside], 0.0)


def test_samples_are_fresh_arrays(trajectory: CubicSplineTrajectory) -> None:
    """Callers may modify what they get without corrupting the trajectory."""
    for t in (-1.0, 0.5, trajectory.end_time + 1.0):
        sample = trajectory.sample(t)
        sample.position[:] = 99.0
        sample.velocity[:] = 99.0
    np.testing.assert_array_equal(trajectory.sample(-1.0).position, trajectory.via_points[0])
    np.testing.assert_array_equal(trajectory.sample(-1.0).velocity, 0.0)
    np.testing.assert_array_equal(trajectory.sample(1e9).position, trajectory.via_points[-1])


# ------------------------------------------------------------------ hold and clamping


def test_hold_rests_at_the_last_point(trajectory: CubicSplineTrajectory) -> None:
    last = trajectory.via_points[-1]
    ts = np.linspace(trajectory.duration, trajectory.end_time + 2.0, 25)
    for t in ts:
        sample = trajectory.sample(t)
        np.testing.assert_array_equal(sample.position, last)
        np.testing.assert_array_equal(sample.velocity, 0.0)
        np.testing.assert_array_equal(sample.acceleration, 0.0)
    positions, velocities, accelerations = trajectory.sample_many(ts)
    np.testing.assert_array_equal(positions, np.broadcast_to(last, positions.shape))
    np.testing.assert_array_equal(velocities, 0.0)
    np.testing.assert_array_equal(accelerations, 0.0)
    # Just before the end the motion is still (barely) moving toward the last point.
    np.testing.assert_allclose(trajectory.position(trajectory.duration - 1e-6), last, atol=1e-9)


def test_before_start_rests_at_the_first_point(trajectory: CubicSplineTrajectory) -> None:
    sample = trajectory.sample(-3.0)
    np.testing.assert_array_equal(sample.position, trajectory.via_points[0])
    np.testing.assert_array_equal(sample.velocity, 0.0)
    np.testing.assert_array_equal(sample.acceleration, 0.0)


def test_motion_between_knots_is_not_at_rest(trajectory: CubicSplineTrajectory) -> None:
    """Guard against a degenerate spline that trivially satisfies the end conditions."""
    assert np.linalg.norm(trajectory.velocity(0.5 * trajectory.knot_times[1])) > 1e-3


# ------------------------------------------------------------------ timing


def test_chord_timing_is_proportional_to_chord_length() -> None:
    points = np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 5.0], [0.0, 5.0]])  # chords 5, 1, 3
    trajectory = CubicSplineTrajectory(points, duration=18.0)
    np.testing.assert_allclose(trajectory.knot_times, [0.0, 10.0, 12.0, 18.0])


def test_uniform_timing_splits_the_duration_equally() -> None:
    points = np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 5.0], [0.0, 5.0]])
    trajectory = CubicSplineTrajectory(points, duration=6.0, timing="uniform")
    np.testing.assert_allclose(trajectory.knot_times, [0.0, 2.0, 4.0, 6.0])


def test_uniform_timing_allows_repeated_points() -> None:
    points = np.array([[0.0], [1.0], [1.0], [0.0]])
    trajectory = CubicSplineTrajectory(points, duration=3.0, timing="uniform")
    np.testing.assert_allclose(trajectory.position(2.0), [1.0], atol=1e-12)


def test_explicit_times_are_kept() -> None:
    times = [0.0, 0.3, 2.0, 2.5]
    trajectory = CubicSplineTrajectory(_points(4, 3), times=times)
    np.testing.assert_array_equal(trajectory.knot_times, times)
    assert trajectory.duration == 2.5
    assert trajectory.end_time == 2.5
    _assert_end_conditions(trajectory)


def test_headings_in_one_dimension() -> None:
    headings = np.array([[0.0], [np.pi / 2], [np.pi]])
    trajectory = CubicSplineTrajectory(headings, duration=2.0)
    assert trajectory.dim == 1
    assert trajectory.sample(1.0).position.shape == (1,)
    np.testing.assert_allclose(trajectory.position(1.0), [np.pi / 2], atol=1e-12)


# ------------------------------------------------------------------ property-based


@st.composite
def _spline_inputs(draw: st.DrawFn) -> tuple[np.ndarray, float, Timing]:
    k = draw(st.integers(min_value=2, max_value=10))
    d = draw(st.sampled_from([1, 2, 3]))
    coordinate = st.floats(min_value=-2.0, max_value=2.0, allow_nan=False, allow_infinity=False)
    flat = draw(st.lists(coordinate, min_size=k * d, max_size=k * d))
    points = np.array(flat).reshape(k, d)
    chords = np.linalg.norm(np.diff(points, axis=0), axis=1)
    assume(bool(np.all(chords > 0.05)))  # distinct consecutive points, no vanishing segment
    duration = draw(st.floats(min_value=0.5, max_value=30.0))
    timings: list[Timing] = ["chord", "uniform"]
    timing = draw(st.sampled_from(timings))
    return points, duration, timing


@settings(max_examples=50, deadline=None)
@given(_spline_inputs(), st.integers(min_value=0, max_value=2**32 - 1))
def test_property_scipy_agreement_and_end_conditions(
    inputs: tuple[np.ndarray, float, Timing], seed: int
) -> None:
    points, duration, timing = inputs
    trajectory = CubicSplineTrajectory(points, duration=duration, timing=timing)
    ts = np.random.default_rng(seed).uniform(0.0, duration, size=1000)
    _assert_scipy_agreement(trajectory, ts)
    _assert_end_conditions(trajectory)
    for t, point in zip(trajectory.knot_times, points, strict=True):
        np.testing.assert_allclose(trajectory.position(t), point, rtol=0.0, atol=1e-12)


# ------------------------------------------------------------------ validation


GOOD = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [
        ({"via_points": [[0.0, 0.0]], "duration": 1.0}, "at least 2 points"),
        ({"via_points": [], "duration": 1.0}, "shape (k, d)"),
        ({"via_points": [0.0, 1.0, 2.0], "duration": 1.0}, "shape (k, d)"),
        ({"via_points": np.zeros((3, 2, 1)), "duration": 1.0}, "shape (k, d)"),
        ({"via_points": np.zeros((3, 0)), "duration": 1.0}, "d >= 1"),
        ({"via_points": [[0.0, 1.0], [1.0]], "duration": 1.0}, "via_points must be a numeric"),
        ({"via_points": [["a", "b"], ["c", "d"]], "duration": 1.0}, "via_points must be a numeric"),
        ({"via_points": [[0.0, np.nan], [1.0, 0.0]], "duration": 1.0}, "via_points must be finite"),
        ({"via_points": [[0.0, 0.0], [np.inf, 0.0]], "duration": 1.0}, "rows [1]"),
        ({"via_points": GOOD}, "exactly one of duration"),
        ({"via_points": GOOD, "duration": 1.0, "times": [0.0, 1.0, 2.0]}, "got both"),
        ({"via_points": GOOD, "duration": 0.0}, "duration must be > 0"),
        ({"via_points": GOOD, "duration": -2.0}, "duration must be > 0"),
        ({"via_points": GOOD, "duration": float("nan")}, "duration must be finite"),
        ({"via_points": GOOD, "duration": "1"}, "duration must be a real number"),
        ({"via_points": GOOD, "times": [0.0, 1.0]}, "times must have shape (3,)"),
        ({"via_points": GOOD, "times": [[0.0, 1.0, 2.0]]}, "times must have shape (3,)"),
        ({"via_points": GOOD, "times": [0.5, 1.0, 2.0]}, "times must start at 0"),
        ({"via_points": GOOD, "times": [0.0, 1.0, 1.0]}, "strictly increasing"),
        ({"via_points": GOOD, "times": [0.0, 2.0, 1.0]}, "strictly increasing"),
        ({"via_points": GOOD, "times": [0.0, np.inf, 3.0]}, "times must be finite"),
        (
            {"via_points": [[0.0, 0.0], [1.0, 1.0], [1.0, 1.0], [2.0, 0.0]], "duration": 1.0},
            "zero-length chord",
        ),
        ({"via_points": GOOD, "duration": 1.0, "hold": -0.1}, "hold must be >= 0"),
        ({"via_points": GOOD, "duration": 1.0, "hold": float("inf")}, "hold must be finite"),
        ({"via_points": GOOD, "duration": 1.0, "timing": "linear"}, "timing must be one of"),
        ({"via_points": GOOD, "times": [0.0, 1.0, 2.0], "timing": "bogus"}, "'chord', 'uniform'"),
    ],
)
def test_invalid_arguments_raise_target_error(kwargs: dict[str, object], fragment: str) -> None:
    with pytest.raises(TargetError) as info:
        CubicSplineTrajectory(**kwargs)  # type: ignore[arg-type]
    assert fragment in str(info.value)
    assert isinstance(info.value, HyperIKError)


def test_zero_length_chord_names_the_points() -> None:
    with pytest.raises(TargetError, match=r"via_points 1 and 2 are identical"):
        CubicSplineTrajectory([[0.0], [1.0], [1.0], [2.0]], duration=1.0)


def test_non_finite_sample_time_raises(trajectory: CubicSplineTrajectory) -> None:
    with pytest.raises(TargetError, match="t must be finite"):
        trajectory.sample(float("nan"))
    with pytest.raises(TargetError, match="ts must be finite"):
        trajectory.sample_many([0.0, float("nan")])
    with pytest.raises(TargetError, match=r"ts must have shape \(m,\)"):
        trajectory.sample_many([[0.0, 1.0]])
