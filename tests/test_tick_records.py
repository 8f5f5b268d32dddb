"""What the lean tick hands out (issue 5): records made without ``__init__``, arrays taken
from blocks, the planar tip, the level statuses decided in the compiled call, the landing
test in the sphere kernel and the small matrix products. Each against the plain version."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import pinocchio as pin
import pytest

import hyperik_pin as hk
from hyperik_pin._kernels import (
    STATUS_DEGRADED,
    STATUS_EMPTY,
    STATUS_INFEASIBLE,
    STATUS_OK,
    _mm,
    _mv,
    level_figures,
)
from hyperik_pin._records import ArrayBlocks
from hyperik_pin.controller import TickReport
from hyperik_pin.kinematics import Kinematics
from hyperik_pin.obstacles import DistanceEngine, Obstacle, ObstacleState
from hyperik_pin.solvers.recursive import _STATUSES, CompiledSolution, level_status
from hyperik_pin.tasks import PoseTask


def _spheres(rng: np.random.Generator, kin: Kinematics, count: int, planar: bool,
             link_radius: np.ndarray) -> tuple[Obstacle, ...]:
    """Spheres 0.02-0.3 m off random points of the body (several within d_i)."""
    obstacles: list[Obstacle] = []
    while len(obstacles) < count:
        link = int(rng.integers(kin.segment_start.shape[0]))
        point = kin.segment_start[link] + rng.random() * (kin.segment_end[link]
                                                           - kin.segment_start[link])
        radius = float(rng.uniform(0.05, 0.3))
        direction = rng.normal(size=3)
        if planar:
            direction[1] = 0.0
        direction /= np.linalg.norm(direction)
        candidate = Obstacle(f"s{len(obstacles)}", "repulsive_sphere",
                             point + direction * (radius + 0.02 + rng.uniform(0.02, 0.3)),
                             0.05, 0.15, radius=radius)
        engine = DistanceEngine((candidate,), link_radius)
        if np.min(engine.compute(kin.segment_start, kin.segment_end).clearance) > 0.0:
            obstacles.append(candidate)
    return tuple(obstacles)


def _scene(make_random_snake, random_q, seed: int, plane: str, count: int,
           near_limit: bool = False
           ) -> tuple[hk.RobotModel, np.ndarray, Kinematics, tuple[Obstacle, ...]]:
    """A random snake, a start q, its kinematics there and ``count`` spheres near it.
    ``near_limit``: the first limited joint starts 0.03 rad inside its upper limit (in
    its activation band)."""
    rng = np.random.default_rng(seed)
    robot = make_random_snake(rng, plane)
    q = random_q(rng, robot, margin=0.15)
    if near_limit:
        j = int(np.flatnonzero(np.isfinite(robot.upper))[0])
        q[j] = robot.upper[j] - 0.03
    kin = Kinematics(robot)
    kin.update(q)
    return robot, q, kin, _spheres(rng, kin, count, plane == "xz", robot.segments.radius)


def _circle(start: np.ndarray) -> Callable[[float], tuple[np.ndarray, np.ndarray]]:
    """A tip target moving on a circle through ``start``."""
    def target(t: float) -> tuple[np.ndarray, np.ndarray]:
        return (start + np.array([0.05 * np.sin(t), 0.0, 0.05 * (1 - np.cos(t))]),
                np.array([0.05 * np.cos(t), 0.0, 0.05 * np.sin(t)]))
    return target


def _tick_arrays(report: TickReport, state: ObstacleState) -> list[np.ndarray]:
    """The arrays a tick hands out; the first six change from tick to tick."""
    pairs = state.pairs
    return [report.solution.qdot, report.tip_position, report.clearance,
            report.joint_activation, report.obstacle_activation, pairs.clearance,
            report.critical_link, report.solution.saturated, state.link_point,
            state.obstacle_point, state.normal, pairs.near, pairs.point_index,
            pairs.pair_link_points, pairs.pair_normals, *pairs.near_pairs()]


def _run(make_random_snake, random_q, seed: int, plane: str, method: str, ticks: int,
         count: int = 4, near_limit: bool = False, copies: list | None = None
         ) -> tuple[list[TickReport], list[ObstacleState], hk.Controller]:
    """A closed loop of ``ticks`` ticks in a world of ``count`` spheres, the target on a
    circle; the reports and states (``near_limit``: :func:`_scene`'s). ``copies``: gets a
    copy of each tick's :func:`_tick_arrays` as the tick returns."""
    robot, q, kin, obstacles = _scene(make_random_snake, random_q, seed, plane, count,
                                      near_limit)
    controller = hk.Controller(robot, obstacles, _circle(kin.tip_position.copy()), method,
                               pose_task=PoseTask(position_axes=(0, 2)) if plane == "xz"
                               else None)
    controller.check_start(q)
    reports, states = [], []
    for k in range(ticks):
        qdot, report = controller.step(q, 0.01 * k)
        q = controller.integrate(q, qdot)
        reports.append(report)
        assert controller.last_state is not None
        states.append(controller.last_state)
        if copies is not None:
            copies.append([a.copy() for a in _tick_arrays(report, controller.last_state)])
    return reports, states, controller


@pytest.mark.parametrize("method", ["exact", "hqp"])
@pytest.mark.parametrize("plane", ["xz", "3d"])
def test_tick_records_hold_their_own_tick_s_values(make_random_snake, random_q, method: str,
                                                   plane: str) -> None:
    """The records made without ``__init__`` have exactly their dataclass's fields, each
    its own (no record shares another's fields), with this tick's values: checked against
    the tick number, the state the tick measured, the obstacle task's activations and
    the pairs' own tables; a cached property works on them."""
    reports, states, controller = _run(make_random_snake, random_q, 3, plane, method, 5)
    assert controller._fixed_inputs().compiled
    axes = list(controller.pose_task.position_axes)
    for k, (report, state) in enumerate(zip(reports, states, strict=True)):
        for obj in (report, state, state.pairs):
            assert list(vars(obj)) == [f.name for f in dataclasses.fields(obj)]
        solution = report.solution
        if isinstance(solution, CompiledSolution):  # its levels are formed when read
            assert list(vars(solution)) == ["qdot", "saturated", "_names", "_figures"]
            assert solution.levels is solution.levels
        else:
            assert list(vars(solution)) == [f.name for f in dataclasses.fields(solution)]
        assert solution.level_statuses() == {r.name: r.status for r in solution.levels}
        assert report.t == 0.01 * k
        assert report.clearance is state.clearance
        assert report.critical_link is state.critical_link
        np.testing.assert_array_equal(report.obstacle_activation,
                                      controller.obstacle_task.activations(state))
        assert report.ee_error == pytest.approx(np.linalg.norm(
            (report.target_position - report.tip_position)[axes]), rel=1e-12, abs=1e-15)
        for got, want in zip(state.pairs.near_pairs(), np.nonzero(state.pairs.near),
                             strict=True):
            np.testing.assert_array_equal(got, want)
        assert state.pairs.link_points is state.pairs.link_points  # a cached property
    assert len({id(vars(r)) for r in reports}) == len(reports)


@pytest.mark.parametrize("method", ["exact", "successive"])
def test_compiled_solutions_form_their_tick_s_levels_when_read(make_random_snake, random_q,
                                                              method: str) -> None:
    """A compiled solve's level reports, formed when first read long after their tick,
    equal those read during it (the solve's workspace is written again every tick)."""
    def run(read_now: bool) -> list[hk.TickReport]:
        robot, q, kin, obstacles = _scene(make_random_snake, random_q, 12, "xz", 3, True)
        controller = hk.Controller(robot, obstacles, _circle(kin.tip_position.copy()), method,
                                   pose_task=PoseTask(position_axes=(0, 2)))
        reports = []
        for k in range(60):
            qdot, report = controller.step(q, 0.01 * k)
            assert isinstance(report.solution, CompiledSolution)
            if read_now:
                assert report.solution.levels
            q = controller.integrate(q, qdot)
            reports.append(report)
        return reports

    now, later = run(True), run(False)
    for a, b in zip(now, later, strict=True):
        np.testing.assert_array_equal(a.solution.qdot, b.solution.qdot)
        levels = b.solution.levels
        assert [r._replace(time_s=0.0) for r in a.solution.levels] == \
            [r._replace(time_s=0.0) for r in levels]
    assert len({r.solution.levels[2].sigma_min for r in later}) > 30  # they differ by tick


@pytest.mark.parametrize("method", ["exact", "hqp"])
def test_arrays_a_tick_hands_out_are_never_written_again(make_random_snake, random_q,
                                                         method: str) -> None:
    """More ticks than one block holds, a joint in its limit band: every report's and
    state's arrays keep the values they had when their tick returned (and the ones that
    move from tick to tick do move, so a shared array would show)."""
    ticks = 140
    copies: list[list[np.ndarray]] = []
    reports, states, controller = _run(make_random_snake, random_q, 12, "xz", method, ticks,
                                       count=3, near_limit=True, copies=copies)
    assert ticks > 2 * controller._outputs.count
    assert ticks > 2 * controller.distances._state_arrays.count  # type: ignore[union-attr]
    for report, state, kept in zip(reports, states, copies, strict=True):
        for array, copy in zip(_tick_arrays(report, state), kept, strict=True):
            np.testing.assert_array_equal(array, copy)
    for column in range(6):  # qdot ... the pair clearances and points move every tick
        assert len({kept[column].tobytes() for kept in copies}) > ticks // 2, column


def test_array_blocks_hand_out_each_array_once() -> None:
    blocks = ArrayBlocks((((2, 3), np.float64), ((4,), np.bool_)), block_bytes=1000)
    assert blocks.count > 1  # several takes from one block, and several blocks
    taken: list[np.ndarray] = []
    for _ in range(3 * blocks.count + 1):
        a, b = blocks.take()
        assert a.shape == (2, 3) and a.dtype == np.float64 and a.flags.c_contiguous
        assert b.shape == (4,) and b.dtype == np.bool_ and b.flags.c_contiguous
        assert not any(np.shares_memory(new, old) for new in (a, b) for old in taken)
        taken += [a, b]


@pytest.mark.parametrize("seed", range(4))
def test_planar_tip_equals_pinocchio(make_random_snake, random_q, seed: int) -> None:
    """The tip position that comes with the planar segments, and the rotation read on
    demand, equal Pinocchio's placement of the tip frame, tick after tick."""
    rng = np.random.default_rng(70 + seed)
    robot = make_random_snake(rng, "xz")
    kin = Kinematics(robot)
    assert kin._planar is not None and kin._planar.tip_joint >= 0
    data = robot.model.createData()
    for k in range(6):
        q = random_q(rng, robot)
        kin.update(q)
        pin.framesForwardKinematics(robot.model, data, q)
        placement = data.oMf[robot.tip_frame_id]
        np.testing.assert_allclose(kin.tip_position, placement.translation, atol=1e-12)
        position = kin.tip_position
        if k % 2:  # read the rotation on odd ticks only: a stale one is never returned
            np.testing.assert_allclose(kin.tip_rotation, placement.rotation, atol=1e-12)
            assert kin.tip_position is position
        np.testing.assert_allclose(kin.tip_jacobian(), pin.computeFrameJacobian(
            robot.model, data, q, robot.tip_frame_id, pin.LOCAL_WORLD_ALIGNED), atol=1e-12)


def test_level_statuses_equal_the_python_rule() -> None:
    """The statuses the compiled call decides against ``level_status`` and the inequality
    rule ``RecursiveSolver.solution`` applied before, with NaN and empty levels."""
    rng = np.random.default_rng(5)
    assert set(_STATUSES) == {STATUS_OK, STATUS_EMPTY, STATUS_DEGRADED, STATUS_INFEASIBLE}
    for _ in range(300):
        k = int(rng.integers(1, 5))
        eq_rows = rng.integers(0, 3, k)
        in_rows = rng.integers(0, 3, k)
        eq_off = np.concatenate([[0], np.cumsum(eq_rows)]).astype(np.int64)
        in_off = np.concatenate([[0], np.cumsum(in_rows)]).astype(np.int64)
        residual = rng.choice([0.0, 1e-7, 1e-5, 1e-3, np.nan], k)
        target = rng.choice([0.0, 0.5, 20.0], k)
        slack = rng.choice([0.0, 1e-10, 1e-6, 1e-2, np.nan], k)
        acted = rng.integers(0, 3, k)
        ranks = rng.integers(0, 3, k)
        smins, damps = rng.random(k), rng.random(k)
        figures, levels = np.empty((k, 3)), np.empty((k, 4), dtype=np.int64)
        level_figures(eq_off, in_off, acted, ranks, smins, damps, residual, target, slack,
                      1e-9, 1e-3, figures, levels)
        for j in range(k):
            rows = int(eq_rows[j] + in_rows[j])
            status, res = level_status(residual[j], target[j], rows), residual[j]
            if in_rows[j]:
                if slack[j] > 1e-3:
                    status = "infeasible"
                elif slack[j] > 1e-9 and status == "ok":
                    status = "degraded"
                res = max(res, slack[j])
            assert _STATUSES[int(levels[j, 3])] == status
            assert levels[j, :3].tolist() == [rows, acted[j], ranks[j]]
            np.testing.assert_equal(figures[j], [smins[j], damps[j], res])


def test_small_products_equal_numpy() -> None:
    rng = np.random.default_rng(8)
    for m, k, p in [(3, 13, 13), (13, 3, 13), (1, 13, 13), (2, 1, 5), (0, 4, 3), (4, 0, 3),
                    (12, 50, 50), (20, 30, 40), (70, 70, 1)]:
        a, b, x = rng.normal(size=(m, k)), rng.normal(size=(k, p)), rng.normal(size=k)
        a[rng.random(a.shape) < 0.2] = 0.0
        np.testing.assert_allclose(_mm(a, b), a @ b, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(_mv(a, x), a @ x, rtol=1e-13, atol=1e-13)
    # a zero times inf or NaN is NaN, as in BLAS
    assert np.isnan(_mm(np.array([[0.0, 1.0]]), np.array([[np.inf, np.nan], [1.0, 1.0]]))).all()


@pytest.mark.parametrize("world", ["spheres", "excluded", "plane"])
def test_landing_test_equals_the_floor_test(make_random_snake, random_q, world: str) -> None:
    """``DistanceEngine.landing``'s answer is the numpy floor test on the general path's
    table (``compute``), in the sphere kernel's call (with a sphere whose every link is
    excluded and a guard that would catch its pairs if they were not at inf) and in the
    general path (a plane too); its table is ``state``'s; bad shapes are refused."""
    robot, _, kin, obstacles = _scene(make_random_snake, random_q, 21, "xz", 3)
    rng = np.random.default_rng(22)
    if world == "excluded":
        obstacles = (dataclasses.replace(obstacles[0], excluded_links=frozenset(
            range(robot.segments.count))),) + obstacles[1:]
    if world == "plane":
        obstacles += (Obstacle("floor", "half_space", np.array([0.0, 0.0, -5.0]), 0.05, 0.15,
                               normal=np.array([0.0, 0.0, 1.0])),)
    engine = DistanceEngine(obstacles, robot.segments.radius)
    answers = []
    for _ in range(20):
        kin.update(random_q(rng, robot, margin=0.15))
        now = engine.compute(kin.segment_start, kin.segment_end).clearance
        kin.update(random_q(rng, robot, margin=0.15))
        guard = rng.uniform(0.0, 0.3, len(obstacles))
        if world == "excluded":
            guard[0] = 10.0
        state, below = engine.landing(kin.segment_start, kin.segment_end, now, guard)
        table = engine.compute(kin.segment_start, kin.segment_end).clearance
        answers.append(below)
        assert below == bool(np.any(table < np.minimum(now, guard[:, None]) - 1e-12))
        np.testing.assert_array_equal(state.pairs.clearance, table)
        np.testing.assert_array_equal(
            state.pairs.clearance, engine.state(kin.segment_start, kin.segment_end).pairs.clearance)
    assert any(answers) and not all(answers)
    with pytest.raises(ValueError, match="landing"):
        engine.landing(kin.segment_start, kin.segment_end, now[:, :-1], guard)


def test_a_custom_float32_solver_and_bad_task_inputs(make_random_snake, random_q) -> None:
    """Found in review: a solver returning float32 still gets its step checked (the landing
    is where ``integrate`` takes q); axes out of 0..2, repeated or not integers, and locked
    joints of the wrong length are refused by name."""
    robot, q, kin, obstacles = _scene(make_random_snake, random_q, 31, "xz", 2)
    tip = kin.tip_position.copy()
    controller = hk.Controller(robot, obstacles, lambda t: (tip, np.zeros(3)), "dls")
    solve = controller.solver.solve

    def float32_solve(problem):  # type: ignore[no-untyped-def]
        solution = solve(problem)
        return dataclasses.replace(solution, qdot=solution.qdot.astype(np.float32))

    controller.solver.solve = float32_solve  # type: ignore[method-assign]
    qdot, _ = controller.step(q, 0.0)
    assert controller._landed is not None  # the step check landed it
    np.testing.assert_array_equal(controller._landed[0], controller.integrate(q, qdot))
    for axes in [(0, 7), (0, 3), (-1,), (0, 0), (True,), [0, 2]]:
        with pytest.raises(hk.ConfigError, match="position_axes"):
            PoseTask(position_axes=axes)  # type: ignore[arg-type]
    with pytest.raises(hk.ConfigError, match="locked_joints"):
        hk.Controller(robot, obstacles, lambda t: (tip, np.zeros(3)), "exact",
                      locked_joints=np.zeros(robot.nv + 1, dtype=bool))


def test_the_step_check_lands_where_a_subclass_integrates(make_random_snake, random_q) -> None:
    """A ``Controller`` subclass with its own ``integrate`` (here half a step): the step
    check's landing, which the next tick's measurement reuses, is where that one puts q."""
    class HalfStep(hk.Controller):
        def integrate(self, q, qdot):  # type: ignore[no-untyped-def]
            return super().integrate(q, 0.5 * np.asarray(qdot))

    robot, q, kin, obstacles = _scene(make_random_snake, random_q, 33, "xz", 2)
    controller = HalfStep(robot, obstacles, _circle(kin.tip_position.copy()), "exact",
                          pose_task=PoseTask(position_axes=(0, 2)))
    for k in range(3):
        qdot, _ = controller.step(q, 0.01 * k)
        assert controller._landed is not None
        q = controller.integrate(q, qdot)
        np.testing.assert_array_equal(controller._landed[0], q)
        assert not np.array_equal(q, hk.Controller.integrate(controller, q, qdot))


def test_sphere_state_makes_room_for_many_pairs_with_points(make_random_snake,
                                                             random_q) -> None:
    """A world where every pair is within d_i has more pairs with points than the sphere
    kernel's arrays first have room for: the room grows within the first call (a landing
    with its floor test), and that state and every one after equal the general path's
    (``compute``, room for every pair) field by field, the first one compared after 70
    more were made (past a block of takes)."""
    rng = np.random.default_rng(31)
    robot = make_random_snake(rng, "xz")
    kin = Kinematics(robot)
    kin.update(random_q(rng, robot, margin=0.15))
    links = robot.segments.count
    count = 256 // links + 2  # more pairs than 256
    obstacles = tuple(dataclasses.replace(o, influence_distance=50.0)
                      for o in _spheres(rng, kin, count, True, robot.segments.radius))
    engine = DistanceEngine(obstacles, robot.segments.radius)
    assert engine._pair_room < count * links  # the first call must grow the room
    now = engine.compute(kin.segment_start, kin.segment_end).clearance
    kin.update(random_q(rng, robot, margin=0.15))
    guard = rng.uniform(0.0, 0.3, count)
    first, below = engine.landing(kin.segment_start, kin.segment_end, now, guard)
    assert below == bool(np.any(engine.compute(kin.segment_start, kin.segment_end).clearance
                                < np.minimum(now, guard[:, None]) - 1e-12))
    tables = ("clearance", "near", "point_index", "pair_link_points", "pair_obstacle_points",
              "pair_normals")
    states = [(first, ObstacleState.from_pairs(engine.compute(kin.segment_start,
                                                              kin.segment_end)))]
    for _ in range(70):
        kin.update(random_q(rng, robot, margin=0.15))
        states.append((engine.state(kin.segment_start, kin.segment_end),
                       ObstacleState.from_pairs(engine.compute(kin.segment_start,
                                                               kin.segment_end))))
    assert engine._state_arrays is not None and engine._state_arrays.count < len(states)
    for got, want in states[::7]:
        assert got.pairs.pair_normals.shape[0] == count * links
        for name in ("clearance", "critical_link", "link_point", "obstacle_point", "normal"):
            np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=name)
        for name in tables:
            np.testing.assert_array_equal(getattr(got.pairs, name), getattr(want.pairs, name),
                                          err_msg=name)
        for got_list, want_list in zip(got.pairs.near_pairs(), want.pairs.near_pairs(),
                                       strict=True):
            np.testing.assert_array_equal(got_list, want_list)
