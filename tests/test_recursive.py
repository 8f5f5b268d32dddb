"""Tests of the recursive solvers (``exact`` 3.21, ``successive`` 3.19), the damped
pseudo-inverse, the joint-limit velocity bounds and the chapter-2 baselines.

References are computed here with ``np.linalg.pinv``, independently of the library.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import hyperik_pin as hk
from hyperik_pin import Controller, ControllerSettings, Level, StackProblem, get_solver
from hyperik_pin.solvers.linalg import damped_pinv
from hyperik_pin.tasks import JointLimitTask, PoseTask

EPSILON = 0.02  # the solvers' default damping threshold on sigma_min
MAX_DAMPING = 0.02


# ------------------------------------------------------------------ damped_pinv
def _matrix_with_singular_values(rng: np.random.Generator, m: int, n: int,
                                 sigmas: np.ndarray) -> np.ndarray:
    u, _ = np.linalg.qr(rng.normal(size=(m, m)))
    v, _ = np.linalg.qr(rng.normal(size=(n, n)))
    k = min(m, n)
    return (u[:, :k] * sigmas) @ v[:, :k].T


@pytest.mark.parametrize("seed", range(10))
def test_damped_pinv_is_the_pseudo_inverse_when_well_conditioned(seed: int) -> None:
    rng = np.random.default_rng(seed)
    m, n = sorted(rng.integers(1, 30, 2))
    if seed % 2:
        m, n = n, m  # tall and wide
    sigmas = np.sort(rng.uniform(0.05, 3.0, min(m, n)))[::-1]
    a = _matrix_with_singular_values(rng, int(m), int(n), sigmas)
    inv = damped_pinv(a, EPSILON, MAX_DAMPING)
    assert inv.matrix.shape == (n, m)
    np.testing.assert_allclose(inv.matrix, np.linalg.pinv(a), atol=1e-10)
    assert inv.damping == 0.0
    assert inv.rank == min(m, n)
    assert inv.sigma_min == pytest.approx(sigmas[-1], rel=1e-10)


@pytest.mark.parametrize("smallest", [0.0, 1e-14, 1e-8, 1e-4, 5e-3, 0.0199])
def test_damped_pinv_is_bounded_near_a_singularity(smallest: float) -> None:
    rng = np.random.default_rng(1)
    sigmas = np.array([2.0, 1.0, 0.5, smallest])
    a = _matrix_with_singular_values(rng, 4, 9, sigmas)
    inv = damped_pinv(a, EPSILON, MAX_DAMPING)
    gain = np.linalg.norm(inv.matrix, 2)
    # sup over s of s / (s^2 + lambda(s)^2) with lambda(s)^2 = lmax^2 (1 - (s/eps)^2)
    bound = max(1.0 / (2 * MAX_DAMPING), 1.0 / EPSILON)
    assert gain <= bound * (1 + 1e-9)
    assert inv.sigma_min == pytest.approx(smallest, abs=1e-12)
    assert inv.damping > 0
    assert inv.damping <= MAX_DAMPING
    assert inv.rank == (3 if smallest <= 1e-7 * 2.0 else 4)
    # a A^# a stays close to a: the damping only blurs the near-singular direction
    np.testing.assert_allclose(a @ inv.matrix @ a, a, atol=MAX_DAMPING)


def test_damped_pinv_is_continuous_at_the_threshold() -> None:
    rng = np.random.default_rng(2)
    below = _matrix_with_singular_values(rng, 3, 6, np.array([1.0, 0.5, EPSILON * (1 - 1e-9)]))
    above = below * (1 + 2e-9)
    np.testing.assert_allclose(damped_pinv(below).matrix, damped_pinv(above).matrix, atol=1e-6)


def test_damped_pinv_of_an_empty_matrix() -> None:
    inv = damped_pinv(np.zeros((0, 5)))
    assert inv.matrix.shape == (5, 0)
    assert inv.rank == 0


# ------------------------------------------------------------------ random stacks
def _unbounded(n: int, levels: tuple[Level, ...]) -> StackProblem:
    return StackProblem(np.full(n, -np.inf), np.full(n, np.inf), levels)


def _weighted(level: Level) -> tuple[np.ndarray, np.ndarray]:
    eq = level.equalities
    return eq.activation[:, None] * eq.matrix, eq.activation * eq.target


def _sigma_min(a: np.ndarray) -> float:
    return float(np.linalg.svd(a, compute_uv=False)[-1])


def _classic_exact(levels: tuple[Level, ...], n: int) -> tuple[np.ndarray, list[float]]:
    """qdot_k = qdot_{k-1} + (A_k N)^+ (b_k - A_k qdot_{k-1}); N -= (A_k N)^+ A_k N."""
    qdot, proj = np.zeros(n), np.eye(n)
    smallest = []
    for level in levels:
        a, b = _weighted(level)
        ap = a @ proj
        smallest.append(_sigma_min(ap))
        inv = np.linalg.pinv(ap)
        qdot = qdot + inv @ (b - a @ qdot)
        proj = proj - inv @ ap
    return qdot, smallest


def _classic_successive(levels: tuple[Level, ...], n: int) -> np.ndarray:
    """Eq. (3.19): qdot = sum_k (prod_{j<k} N_j) A_k^+ b_k, N_j = I - A_j^+ A_j."""
    qdot, prod = np.zeros(n), np.eye(n)
    for level in levels:
        a, b = _weighted(level)
        inv = np.linalg.pinv(a)
        qdot = qdot + prod @ inv @ b
        prod = prod @ (np.eye(n) - inv @ a)
    return qdot


def _random_stack(rng: np.random.Generator, *, conflict: bool, activation: bool = False
                  ) -> tuple[int, tuple[Level, ...]]:
    """2-3 random equality levels on n in 5..40 joints, highest first.

    Without conflict the levels have fewer rows than n in total; with conflict they have
    more, and level 2 repeats a row of level 1 with another target.
    """
    n = int(rng.integers(8 if conflict else 5, 41))
    count = int(rng.integers(2, 4))
    if conflict:
        cap = n - 3  # count * cap > n for n >= 8: the loop below ends
        sizes = [int(rng.integers(1, cap + 1)) for _ in range(count)]
        while sum(sizes) <= n:
            k = int(rng.integers(count))
            sizes[k] = min(cap, sizes[k] + 1 + n // 4)
    else:
        budget = int(rng.integers(count, n))  # total rows < n
        cuts = np.sort(rng.choice(np.arange(1, budget), count - 1, replace=False))
        sizes = [int(x) for x in np.diff(np.concatenate([[0], cuts, [budget]]))]
    levels: list[Level] = []
    for k, m in enumerate(sizes):
        a = rng.normal(size=(m, n))
        if conflict and k == 1:
            a[0] = levels[0].equalities.matrix[0]
        act = rng.uniform(0.3, 1.0, m) if activation else None
        levels.append(Level.from_equalities(f"level{k + 1}", a, rng.normal(size=m), act))
    return n, tuple(levels)


def _draw(rng: np.random.Generator, accept, **kwargs) -> tuple[int, tuple[Level, ...]]:  # type: ignore[no-untyped-def]
    """A random stack that satisfies ``accept(n, levels)`` (rejection sampling)."""
    for _ in range(200):
        n, levels = _random_stack(rng, **kwargs)
        if accept(n, levels):
            return n, levels
    raise AssertionError("no acceptable random stack drawn")


def _top_is_well_conditioned(n: int, levels: tuple[Level, ...]) -> bool:
    return _sigma_min(_weighted(levels[0])[0]) > 2 * EPSILON


def _undamped_recursion(n: int, levels: tuple[Level, ...]) -> bool:
    return min(_classic_exact(levels, n)[1]) > 2 * EPSILON


def _each_level_well_conditioned(n: int, levels: tuple[Level, ...]) -> bool:
    return all(_sigma_min(_weighted(level)[0]) > 2 * EPSILON for level in levels)


@pytest.mark.parametrize("method", ["exact", "successive"])
@pytest.mark.parametrize("conflict", [False, True])
@pytest.mark.parametrize("seed", range(15))
def test_lower_levels_never_change_the_top_level(method: str, conflict: bool, seed: int) -> None:
    """A1 qdot is the same with and without levels 2-3 when level 1 is feasible."""
    rng = np.random.default_rng(10_000 + seed + 100 * conflict)
    n, levels = _draw(rng, _top_is_well_conditioned, conflict=conflict,
                      activation=bool(seed % 3 == 0))
    a1, _ = _weighted(levels[0])
    solver = get_solver(method)
    alone = solver.solve(_unbounded(n, levels[:1])).qdot
    full = solver.solve(_unbounded(n, levels)).qdot
    scale = max(1.0, float(np.linalg.norm(a1 @ alone)))
    np.testing.assert_allclose(a1 @ full, a1 @ alone, rtol=0, atol=1e-9 * scale)


@pytest.mark.parametrize("method", ["exact", "successive"])
@pytest.mark.parametrize("smallest", [0.003, 0.01])
def test_lower_levels_never_change_an_ill_conditioned_top_level(method: str,
                                                                smallest: float) -> None:
    rng = np.random.default_rng(77)
    n = 12
    a1 = _matrix_with_singular_values(rng, 3, n, np.array([1.5, 0.8, smallest]))
    levels = (Level.from_equalities("level1", a1, rng.normal(size=3)),
              Level.from_equalities("level2", rng.normal(size=(4, n)), 5 * rng.normal(size=4)))
    solver = get_solver(method)
    alone = solver.solve(_unbounded(n, levels[:1])).qdot
    full = solver.solve(_unbounded(n, levels)).qdot
    np.testing.assert_allclose(a1 @ full, a1 @ alone, rtol=0, atol=1e-9)


@pytest.mark.parametrize("seed", range(15))
def test_exact_meets_every_level_without_conflict(seed: int) -> None:
    rng = np.random.default_rng(20_000 + seed)
    n, levels = _draw(rng, _undamped_recursion, conflict=False, activation=bool(seed % 2))
    _, smallest = _classic_exact(levels, n)
    solution = get_solver("exact").solve(_unbounded(n, levels))
    for level in levels:
        a, b = _weighted(level)
        np.testing.assert_allclose(a @ solution.qdot, b, atol=1e-9 * max(1.0, np.abs(b).max()))
    assert [r.status for r in solution.levels[1:]] == ["ok"] * len(levels)
    for report, s in zip(solution.levels[1:], smallest, strict=True):
        assert report.sigma_min == pytest.approx(s, rel=1e-8)
        assert report.damping == 0.0


@pytest.mark.parametrize("seed", range(20))
def test_exact_is_the_classic_recursion(seed: int) -> None:
    """Where no level needs damping, ``exact`` is the recursion (3.21) with np.linalg.pinv."""
    rng = np.random.default_rng(30_000 + seed)
    n, levels = _draw(rng, _undamped_recursion, conflict=False, activation=bool(seed % 2))
    reference, _ = _classic_exact(levels, n)
    qdot = get_solver("exact").solve(_unbounded(n, levels)).qdot
    np.testing.assert_allclose(qdot, reference, atol=1e-9 * max(1.0, np.abs(reference).max()))


@pytest.mark.parametrize("conflict", [False, True])
@pytest.mark.parametrize("seed", range(15))
def test_successive_is_equation_3_19(conflict: bool, seed: int) -> None:
    rng = np.random.default_rng(40_000 + seed + 100 * conflict)
    # each task on its own well conditioned: (3.19) inverts each undamped
    n, levels = _draw(rng, _each_level_well_conditioned, conflict=conflict,
                      activation=bool(seed % 2))
    qdot = get_solver("successive").solve(_unbounded(n, levels)).qdot
    reference = _classic_successive(levels, n)
    np.testing.assert_allclose(qdot, reference, atol=1e-9 * max(1.0, np.abs(reference).max()))


def test_conflicting_second_level_yields_to_the_first() -> None:
    """Two levels asking opposite things of the same row: the higher one wins."""
    n = 6
    row = np.zeros((1, n))
    row[0, 2] = 1.0
    levels = (Level.from_equalities("first", row, np.array([1.0])),
              Level.from_equalities("second", row, np.array([-1.0])))
    for method in ("exact", "successive"):
        solution = get_solver(method).solve(_unbounded(n, levels))
        assert solution.qdot[2] == pytest.approx(1.0, abs=1e-12)
        assert solution.level("second").status == "degraded"


# ------------------------------------------------------------------------ bounds
def _random_bounds(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    lower, upper = -rng.uniform(0.05, 2.0, n), rng.uniform(0.05, 2.0, n)
    lower[rng.random(n) < 0.15] = 0.0  # at a lower limit
    upper[rng.random(n) < 0.15] = 0.0  # at an upper limit
    return lower, upper


@pytest.mark.parametrize("method", ["exact", "successive"])
@pytest.mark.parametrize("seed", range(15))
def test_qdot_stays_within_the_bounds(method: str, seed: int) -> None:
    rng = np.random.default_rng(50_000 + seed)
    n, levels = _random_stack(rng, conflict=bool(seed % 2))
    levels = tuple(Level.from_equalities(lv.name, lv.equalities.matrix, 10 * lv.equalities.target)
                   for lv in levels)
    lower, upper = _random_bounds(rng, n)
    solution = get_solver(method).solve(StackProblem(lower, upper, levels))
    assert np.all(solution.qdot >= lower)
    assert np.all(solution.qdot <= upper)
    assert np.all(np.isfinite(solution.qdot))


@pytest.mark.parametrize("method", ["exact", "successive"])
@pytest.mark.parametrize("seed", range(15))
def test_top_level_is_kept_when_lower_levels_hit_the_bounds(method: str, seed: int) -> None:
    rng = np.random.default_rng(60_000 + seed)
    n = int(rng.integers(8, 41))
    m1 = int(rng.integers(1, max(2, n // 3)))
    a1 = rng.normal(size=(m1, n))
    # a level-1 target reachable well inside the bounds
    lower, upper = -rng.uniform(0.5, 2.0, n), rng.uniform(0.5, 2.0, n)
    b1 = a1 @ (0.05 * rng.uniform(-1, 1, n))
    level1 = Level.from_equalities("level1", a1, b1)
    # lower levels ask for far more than the bounds allow
    lower_levels = tuple(Level.from_equalities(f"level{k}", rng.normal(size=(m, n)),
                                               50 * rng.normal(size=m))
                         for k, m in enumerate(rng.integers(1, n // 2 + 1, 2), start=2))
    solver = get_solver(method)
    alone = solver.solve(StackProblem(lower, upper, (level1,))).qdot
    np.testing.assert_allclose(a1 @ alone, b1, atol=1e-9)
    full = solver.solve(StackProblem(lower, upper, (level1, *lower_levels)))
    assert np.any(full.saturated)  # the lower levels did push into the bounds
    assert np.all((full.qdot >= lower) & (full.qdot <= upper))
    np.testing.assert_allclose(a1 @ full.qdot, a1 @ alone, atol=1e-9)


def test_top_level_is_kept_when_the_bounds_make_it_infeasible() -> None:
    """Level 1 asks more than the bounds allow; its best effort must survive level 2."""
    worst, infeasible = 0.0, 0
    for seed in range(30):
        rng = np.random.default_rng(65_000 + seed)
        n = int(rng.integers(6, 20))
        m1 = int(rng.integers(1, n // 2))
        a1 = rng.normal(size=(m1, n))
        level1 = Level.from_equalities("level1", a1, 3 * rng.normal(size=m1))
        lower, upper = -rng.uniform(0.3, 1.0, n), rng.uniform(0.3, 1.0, n)
        level2 = Level.from_equalities("level2", rng.normal(size=(3, n)), 5 * rng.normal(size=3))
        solver = get_solver("exact")
        alone = solver.solve(StackProblem(lower, upper, (level1,)))
        full = solver.solve(StackProblem(lower, upper, (level1, level2)))
        infeasible += alone.levels[1].status == "degraded"
        worst = max(worst, float(np.abs(a1 @ full.qdot - a1 @ alone.qdot).max()))
    assert infeasible > 5  # the case under test does occur
    assert worst < 1e-8


@pytest.mark.parametrize("method", ["exact", "successive"])
def test_joint_at_its_upper_bound_can_still_move_down(method: str) -> None:
    n = 5
    lower, upper = np.full(n, -1.0), np.full(n, 1.0)
    upper[0] = 0.0  # joint 0 at its upper limit
    lower[1] = 0.0  # joint 1 at its lower limit
    level = Level.from_equalities("task", np.eye(n), np.full(n, -0.5))
    qdot = get_solver(method).solve(StackProblem(lower, upper, (level,))).qdot
    # Holding joint 1 makes the 5-row task rank-deficient, which switches on the full
    # damping (sigma_min = 0 < epsilon) for every direction: -0.5 / (1 + 0.02^2).
    assert qdot[0] == pytest.approx(-0.5, rel=1e-3)  # away from the limit: free
    assert qdot[1] == 0.0  # toward the limit: held
    np.testing.assert_allclose(qdot[2:], -0.5, rtol=1e-3)


@pytest.mark.parametrize("method", ["exact", "successive"])
def test_joint_at_its_upper_bound_moves_down_for_a_coupled_task(method: str) -> None:
    """A 2-row task on 4 joints whose min-norm answer moves joint 0 down and others up."""
    a = np.array([[1.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 1.0]])
    b = np.array([-0.4, 0.6])
    lower, upper = np.full(4, -1.0), np.full(4, 1.0)
    upper[0] = 0.0
    qdot = get_solver(method).solve(StackProblem(lower, upper,
                                                 (Level.from_equalities("t", a, b),))).qdot
    assert qdot[0] < -0.1
    np.testing.assert_allclose(a @ qdot, b, atol=1e-12)


@pytest.mark.parametrize("method", ["exact", "successive"])
def test_a_fast_joint_does_not_excuse_another_joints_overshoot(method: str) -> None:
    """An unbounded joint at 1e7 rad/s beside a joint that the task pushes 5e-6 past its
    bound: that joint is saturated (the other joint of its row takes the rest), not left
    to the task scaling, which would slow the whole level. The saturation tolerance is
    relative to the level's velocities but never above 1e-9."""
    a = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 1.0]])
    b = np.array([1e7, 2e-3 + 1e-5])
    lower, upper = np.array([-np.inf, -1.0, -1.0]), np.array([np.inf, 1e-3, 1.0])
    solution = get_solver(method).solve(StackProblem(lower, upper,
                                                     (Level.from_equalities("t", a, b),)))
    assert solution.qdot[0] == pytest.approx(1e7, rel=1e-15)  # not scaled
    assert solution.qdot[1] == pytest.approx(1e-3, abs=1e-15)  # saturated at its bound
    assert solution.levels[0].iterations == 2
    if method == "exact":  # the other joint of the row takes the rest (3.21)
        np.testing.assert_allclose(a @ solution.qdot, b, rtol=1e-15, atol=1e-12)


# ---------------------------------------------------------------- JointLimitTask
def _task(limit: float = 1.0, band: float = 0.1, vmax: float = 2.0,
          activation: str = "smooth") -> JointLimitTask:
    lower = np.array([-limit, -limit, -np.inf])
    upper = np.array([limit, limit, np.inf])
    return JointLimitTask(lower, upper, band, 0.3, vmax, activation)  # type: ignore[arg-type]


@pytest.mark.parametrize("activation", ["smooth", "binary"])
def test_joint_limit_bounds_at_and_away_from_the_limits(activation: str) -> None:
    task = _task(activation=activation)
    at = task.bounds(np.array([1.0, -1.0, 7.0]), 0.01)
    np.testing.assert_array_equal(at.upper[:2], [0.0, 2.0])  # no speed toward the limit
    np.testing.assert_array_equal(at.lower[:2], [-2.0, 0.0])  # full speed away from it
    np.testing.assert_array_equal(at.activation[:2], [1.0, 1.0])
    assert (at.lower[2], at.upper[2], at.activation[2]) == (-2.0, 2.0, 0.0)  # unlimited
    free = task.bounds(np.array([0.5, -0.2, 0.0]), 0.01)
    np.testing.assert_array_equal(free.lower, -2.0)
    np.testing.assert_array_equal(free.upper, 2.0)
    np.testing.assert_array_equal(free.activation, 0.0)


def test_joint_limit_speed_toward_a_limit_shrinks_smoothly() -> None:
    task = _task()
    distances = np.linspace(0.1, 0.0, 21)
    caps = [task.bounds(np.array([1.0 - d, 0.0, 0.0]), 0.01).upper[0] for d in distances]
    assert caps[0] == pytest.approx(2.0)
    assert caps[-1] == 0.0
    assert np.all(np.diff(caps) <= 1e-12)  # monotone


@settings(max_examples=300, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), dt=st.floats(1e-4, 0.5), band=st.floats(1e-3, 0.5),
       vmax=st.floats(0.01, 50.0), activation=st.sampled_from(["smooth", "binary"]))
def test_joint_limit_bounds_never_step_past_a_limit(seed: int, dt: float, band: float,
                                                    vmax: float, activation: str) -> None:
    rng = np.random.default_rng(seed)
    n = 8
    lower = -rng.uniform(0.05, 3.0, n)
    upper = rng.uniform(0.05, 3.0, n)
    q = rng.uniform(lower, upper)
    lower[0], upper[0] = -np.inf, np.inf  # an unlimited joint
    q[0] = rng.normal()
    q[1] = upper[1]  # exactly at a limit
    q[2] = lower[2]
    with np.errstate(all="raise", under="ignore"):
        task = JointLimitTask(lower, upper, band, 0.3, vmax, activation)  # type: ignore[arg-type]
        bounds = task.bounds(q, dt)
    assert np.all(bounds.lower <= 0.0) and np.all(bounds.upper >= 0.0)
    assert np.all(bounds.lower >= -vmax) and np.all(bounds.upper <= vmax)
    # q + (limit - q)/dt * dt may round one ulp past the limit (see the xfail below);
    # Controller.integrate clips that away. Allow a few ulps here.
    slack = 4 * np.finfo(float).eps * np.maximum(np.abs(lower[1:]), np.abs(upper[1:]))
    for qdot in (bounds.lower, bounds.upper, rng.uniform(bounds.lower, bounds.upper)):
        q_next = q + qdot * dt
        assert np.all(q_next[1:] <= upper[1:] + slack)
        assert np.all(q_next[1:] >= lower[1:] - slack)
    assert bounds.upper[1] == 0.0 and bounds.lower[2] == 0.0
    # full speed away from the limit, unless the opposite limit (or its band) is nearer
    if 2 * band < upper[1] - lower[1] - vmax * dt:
        assert bounds.lower[1] == pytest.approx(-vmax)


def test_position_cap_does_not_round_past_the_limit() -> None:
    limit = np.pi / 3
    task = JointLimitTask(np.array([-limit]), np.array([limit]), band=1e-3, max_velocity=100.0)
    q = np.array([0.4])
    bounds = task.bounds(q, 0.01)
    assert bounds.upper[0] < 100.0  # the position cap binds
    assert q[0] + bounds.upper[0] * 0.01 <= limit


def test_zero_band_at_a_limit_gives_finite_bounds() -> None:
    task = JointLimitTask(np.array([-1.0]), np.array([1.0]), band=0.0)
    bounds = task.bounds(np.array([1.0]), 0.01)
    assert np.all(np.isfinite(bounds.upper)) and bounds.upper[0] == 0.0


def test_locked_joints_get_zero_bounds() -> None:
    locked = np.array([False, True, False])
    task = JointLimitTask(np.array([-1.0, -1.0, -np.inf]), np.array([1.0, 1.0, np.inf]),
                          locked=locked)
    bounds = task.bounds(np.zeros(3), 0.01)
    assert bounds.lower[1] == bounds.upper[1] == 0.0


# -------------------------------------------------------------------- baselines
@pytest.mark.parametrize("method", ["pinv", "dls", "transpose", "exact", "successive"])
@pytest.mark.parametrize("plane", ["xz", "3d"])
def test_solvers_reduce_the_tip_error(make_random_snake, random_q, method: str, plane: str) -> None:
    rng = np.random.default_rng(70_000 + (plane == "3d"))
    robot = make_random_snake(rng, plane, joints=int(rng.integers(5, 15)))
    axes = (0, 2) if plane == "xz" else (0, 1, 2)
    settings_ = ControllerSettings(dt=0.01, pose_gain=10.0, max_joint_velocity=2.0)
    for _ in range(5):
        q = random_q(rng, robot, margin=0.3)
        probe = Controller(robot, (), lambda t: (np.zeros(3), np.zeros(3)), "exact", settings_,
                           PoseTask(axes, 10.0))
        probe.kinematics.update(q)
        offset = np.zeros(3)
        offset[list(axes)] = rng.normal(0.0, 0.05, len(axes))
        target = probe.kinematics.tip_position + offset

        def fixed_target(t: float, p: np.ndarray = target) -> tuple[np.ndarray, np.ndarray]:
            return p, np.zeros(3)

        ctl = Controller(robot, (), fixed_target, method, settings_, PoseTask(axes, 10.0))
        qdot, report = ctl.step(q, 0.0)
        assert np.all(np.isfinite(qdot))
        assert np.all(np.abs(qdot) <= settings_.max_joint_velocity)
        problem, *_ = ctl.build_problem(q, 0.0)
        assert np.all((qdot >= problem.lower) & (qdot <= problem.upper))
        before = report.ee_error
        assert before == pytest.approx(np.linalg.norm(offset), rel=1e-9)
        ctl.kinematics.update(q + 1e-3 * qdot)
        after = float(np.linalg.norm(target[list(axes)] - ctl.kinematics.tip_position[list(axes)]))
        assert after < before


# ------------------------------------------------------- activation_projector="weighted"
@pytest.mark.parametrize("seed", range(8))
def test_weighted_projector_with_full_shares_is_the_exact_projector(seed: int) -> None:
    """The Gram-Schmidt projector itself (not the gate around it) with every share 1 is
    the orthogonal projector onto the rows' span, also with collinear rows (the escape
    and guard rows of one pair) and inside a null space."""
    from hyperik_pin._kernels import weighted_projector

    rng = np.random.default_rng(50_000 + seed)
    n, m = int(rng.integers(5, 20)), int(rng.integers(1, 5))
    rows = rng.normal(size=(m, n))
    rows = np.vstack([rows, 2.0 * rows[:1]])  # a collinear pair
    basis = np.linalg.qr(rng.normal(size=(n, n - 1)))[0]
    proj = basis @ basis.T  # a null space left by a level above
    weights = rng.uniform(0.3, 1.0, m + 1)
    removed = weighted_projector(weights[:, None] * rows, weights, np.ones(m + 1), proj)
    jn = rows @ proj
    np.testing.assert_allclose(removed, np.linalg.pinv(jn, rcond=1e-10) @ jn @ proj, atol=1e-10)


def _row_fading_stack(rng: np.random.Generator, alpha: float) -> tuple[int, tuple[Level, ...]]:
    """Level 1: one row with activation alpha that conflicts with level 2 (the tip)."""
    n = 6
    row = rng.normal(size=(1, n))
    tip = np.vstack([row[0] + 0.1 * rng.normal(size=n), rng.normal(size=n)])
    return n, (Level.from_equalities("obstacles", row, np.array([0.0]), np.array([alpha])),
               Level.from_equalities("pose", tip, np.array([1.0, -0.5])))


@pytest.mark.parametrize("method", ["exact", "successive"])
@pytest.mark.parametrize("seed", range(5))
def test_weighted_row_fades_out_continuously(method: str, seed: int) -> None:
    """As a row's activation goes to 0, ``weighted`` tends to the solution without the
    row; ``full`` does not (the row keeps its whole direction from the tip: a link that
    has just entered the influence distance is held there)."""
    rng = np.random.default_rng(60_000 + seed)
    n, levels = _row_fading_stack(rng, 1e-4)
    without = get_solver(method).solve(_unbounded(n, levels[1:])).qdot
    weighted = get_solver(method, activation_projector="weighted").solve(
        _unbounded(n, levels)).qdot
    full = get_solver(method).solve(_unbounded(n, levels)).qdot
    scale = float(np.linalg.norm(without))
    assert np.linalg.norm(weighted - without) < 1e-3 * scale
    assert np.linalg.norm(full - without) > 1e-2 * scale


@pytest.mark.parametrize("method", ["exact", "successive"])
@pytest.mark.parametrize("seed", range(8))
def test_weighted_keeps_a_fully_active_top_level(method: str, seed: int) -> None:
    """Partly active rows below do not disturb a fully active level above them."""
    rng = np.random.default_rng(70_000 + seed)
    n, levels = _draw(rng, _top_is_well_conditioned, conflict=bool(seed % 2))
    eq = levels[1].equalities
    partial = Level.from_equalities(levels[1].name, eq.matrix, eq.target,
                                    rng.uniform(0.0, 0.05, eq.rows))
    levels = (levels[0], partial, *levels[2:])
    solver = get_solver(method, activation_projector="weighted")
    a1, _ = _weighted(levels[0])
    alone = solver.solve(_unbounded(n, levels[:1])).qdot
    full = solver.solve(_unbounded(n, levels)).qdot
    scale = max(1.0, float(np.linalg.norm(a1 @ alone)))
    np.testing.assert_allclose(a1 @ full, a1 @ alone, rtol=0, atol=1e-9 * scale)


def test_unknown_activation_projector_is_refused() -> None:
    with pytest.raises(hk.SolverError, match="activation_projector must be 'full' or 'weighted'"):
        get_solver("exact", activation_projector="half")


@pytest.mark.parametrize("method", ["exact", "successive"])
def test_mis_shaped_problem_is_a_clear_error(method: str) -> None:
    """The compiled solve does not check indices: shapes are checked before it, and the
    error names the level and the expected shapes."""
    from hyperik_pin import SolverError

    n = 4
    good = Level.from_equalities("pose", np.ones((2, n)), np.zeros(2))
    bad_eq = Level.from_equalities("pose", np.ones((2, n + 1)), np.zeros(2))
    bad_target = Level.from_equalities("pose", np.ones((2, n)), np.zeros(3))
    bad_ineq = Level.from_inequalities("obstacles", np.ones((1, n)), np.zeros(2), np.ones(1))
    bounds = (-np.ones(n), np.ones(n))
    for levels, bound in (((bad_eq,), bounds), ((bad_target,), bounds), ((good, bad_ineq), bounds),
                          ((good,), (-np.ones(n), np.ones(n + 1)))):
        problem = StackProblem(bound[0], bound[1], levels)
        with pytest.raises(SolverError, match=r"shapes .* do not match|expected \(4,\)"):
            get_solver(method).solve(problem)
    assert get_solver(method).solve(StackProblem(*bounds, (good,))).qdot.shape == (n,)


@pytest.mark.parametrize("seed", range(12))
def test_damped_solve_applies_the_damped_inverse(seed: int) -> None:
    """``damped_solve`` (the solvers' increments) gives ``damped_inverse``'s J^# applied to
    the right-hand side, and the same rank, σ_min, λ and V_rᵀ: full rank, near and past a
    singularity, rank-deficient, wide and tall, and the row counts of every SVD path."""
    from hyperik_pin._kernels import damped_inverse, damped_solve

    rng = np.random.default_rng(9100 + seed)
    m = (1, 2, 5, 9, 12, 30)[seed % 6]
    n = m + int(rng.integers(0, 40)) if seed < 8 else max(1, m - 3)
    k = min(m, n)
    sigmas = np.sort(rng.uniform(0.05, 3.0, k))[::-1]
    if seed % 3 == 1:
        sigmas[-1] = 1e-3  # damped
    elif seed % 3 == 2 and k > 1:
        sigmas[-1] = 0.0  # rank-deficient
    a = _matrix_with_singular_values(rng, m, n, sigmas)
    rhs = rng.normal(size=m)
    x, rank, smin, damp, basis = damped_solve(a, rhs, EPSILON, MAX_DAMPING)
    matrix, rank_i, smin_i, damp_i, basis_i = damped_inverse(a, EPSILON, MAX_DAMPING)
    np.testing.assert_allclose(x, matrix @ rhs, rtol=0, atol=1e-12 * max(1.0, np.abs(x).max()))
    assert (rank, smin, damp) == (rank_i, smin_i, damp_i)
    np.testing.assert_array_equal(basis, basis_i)
    assert rank == k - (seed % 3 == 2 and k > 1)


def test_damped_solve_of_empty_zero_and_large_matrices() -> None:
    """No rows, no columns, zero rows (rank 0: J^# = 0, so a NaN or inf right-hand side
    gives NaN, as J^# @ rhs does), and rows past the rotations' limit (LAPACK)."""
    from hyperik_pin._kernels import TURNED_ROWS, damped_inverse, damped_solve

    for shape in ((0, 4), (3, 0)):
        x, rank, smin, damp, basis = damped_solve(np.zeros(shape), np.ones(shape[0]),
                                                  EPSILON, MAX_DAMPING)
        np.testing.assert_array_equal(x, np.zeros(shape[1]))
        assert (rank, smin, damp, basis.shape) == (0, 0.0, 0.0, (0, shape[1]))
    zero = np.zeros((2, 5))
    for rhs, expected in (([1.0, 2.0], 0.0), ([1.0, np.nan], np.nan), ([np.inf, 0.0], np.nan)):
        x, rank, *_ = damped_solve(zero, np.array(rhs), EPSILON, MAX_DAMPING)
        np.testing.assert_array_equal(x, np.full(5, expected))
        with np.errstate(invalid="ignore"):  # 0 * NaN, 0 * inf
            reference = damped_inverse(zero, EPSILON, MAX_DAMPING)[0] @ np.array(rhs)
        np.testing.assert_array_equal(x, reference)
        assert rank == 0
    rng = np.random.default_rng(9200)
    m = TURNED_ROWS + 2
    a = _matrix_with_singular_values(rng, m, m + 10, np.sort(rng.uniform(0.05, 3.0, m))[::-1])
    rhs = rng.normal(size=m)
    x, rank, smin, damp, basis = damped_solve(a, rhs, EPSILON, MAX_DAMPING)
    matrix, rank_i, smin_i, damp_i, basis_i = damped_inverse(a, EPSILON, MAX_DAMPING)
    np.testing.assert_allclose(x, matrix @ rhs, rtol=0, atol=1e-12 * np.abs(x).max())
    assert (rank, smin, damp) == (rank_i, smin_i, damp_i) and rank == m
    np.testing.assert_array_equal(basis, basis_i)
