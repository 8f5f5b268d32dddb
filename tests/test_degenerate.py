"""Singular and degenerate states, and faults during a run (issue 6).

Singular states: a fully stretched snake (q = 0) and a fully folded one, with the target
exactly at the tip, at the base, behind it or beyond reach; two obstacles with the same
centre; a critical point exactly at a joint; an obstacle centre on a link's axis. Every
solver must return a finite, bounded q̇, report the rank loss in its level reports
(rank < rows, or a ``degraded``/``infeasible`` status) and raise no numpy warning
(conftest turns floating-point errors into exceptions, pytest turns warnings into errors).

Faults: a joint locked from some tick on (``Controller.lock_joint`` and the YAML key
``start.locked_joints``) has zero velocity from then on, the limits and the clearance are
kept with the joints left, and a tracking loss is reported; noise on the measured q
(``start.q_noise_std``) keeps the limits.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

import hyperik_pin as hk
from hyperik_pin.scenario import JointLock
from hyperik_pin.solvers import LevelReport
from hyperik_pin.tasks import PoseTask
from hyperik_pin.urdf import SnakeSpec

pytestmark = pytest.mark.filterwarnings("error")

REPO = Path(__file__).resolve().parents[1]
PROTOTYPE_CONFIG = REPO / "configs" / "prototype5.yaml"
SNAKE5_URDF = REPO / "models" / "urdf" / "snake5_planar.urdf"

SOLVERS = hk.available_solvers()
#: Solvers that enforce the obstacle level (the baselines ignore it by design).
GUARDED = ("exact", "hqp", "successive")
LINK = 0.5
VMAX = hk.ControllerSettings().max_joint_velocity

MakeSnake = Callable[[SnakeSpec], hk.RobotModel]


# ----------------------------------------------------------------------------- robots
@pytest.fixture(scope="module")
def planar(make_snake: MakeSnake) -> hk.RobotModel:
    """Five links of 0.5 m; joints 3 and 5 limited to ±1 rad, the others unlimited."""
    return make_snake(SnakeSpec(joints=5, link_lengths=(LINK,) * 5,
                                limits=(None, None, 1.0, None, 1.0), name="degenerate5"))


@pytest.fixture(scope="module")
def spatial(make_snake: MakeSnake) -> hk.RobotModel:
    """A 3D snake of six links (pitch, yaw, ...), joints 2 and 4 limited to ±1.5 rad."""
    return make_snake(SnakeSpec(joints=6, plane="3d", link_lengths=(LINK,) * 6,
                                limits=(None, 1.5, None, 1.5, None, None), name="degenerate6"))


def _constant(position: Sequence[float] | np.ndarray,
              ) -> Callable[[float], tuple[np.ndarray, np.ndarray]]:
    p = np.asarray(position, dtype=float)
    return lambda t: (p.copy(), np.zeros(3))


@dataclass(frozen=True)
class Ticks:
    """Reports and states of a short closed-loop run."""

    reports: list[hk.TickReport]
    q: np.ndarray  # (T + 1, n)
    qdot: np.ndarray  # (T, n)

    @property
    def first(self) -> hk.TickReport:
        return self.reports[0]


def _run(robot: hk.RobotModel, obstacles: tuple[hk.Obstacle, ...],
         target: Sequence[float] | np.ndarray,
         q0: np.ndarray, method: str, *, steps: int = 20, allow_penetration: bool = False,
         settings: hk.ControllerSettings | None = None,
         axes: tuple[int, ...] = (0, 2)) -> Ticks:
    """A short run; asserts the per-tick guarantees (finite, bounded, inside the limits)."""
    controller = hk.Controller(robot, obstacles, _constant(target), method, settings,
                               PoseTask(axes, (settings or hk.ControllerSettings()).pose_gain))
    controller.check_start(q0, allow_penetration=allow_penetration)
    vmax = controller.settings.max_joint_velocity
    q = np.array(q0, dtype=float)
    states, commands, reports = [q.copy()], [], []
    for k in range(steps):
        qdot, report = controller.step(q, k * controller.settings.dt)
        assert np.all(np.isfinite(qdot)), (method, k, qdot)
        assert np.max(np.abs(qdot)) <= vmax + 1e-9, (method, k, qdot)
        assert all(r.status != "failed" for r in report.solution.levels), (method, k, report)
        q = controller.integrate(q, qdot)
        lim = robot.limited
        assert np.all(q[lim] >= robot.lower[lim]) and np.all(q[lim] <= robot.upper[lim])
        states.append(q.copy())
        commands.append(qdot)
        reports.append(report)
    return Ticks(reports, np.array(states), np.array(commands))


def _level(report: hk.TickReport, name: str) -> LevelReport:
    return report.solution.level(name)


def _status(report: hk.TickReport, name: str) -> str:
    return report.level_status.get(name, _level(report, name).status)


def _tip(robot: hk.RobotModel, q: np.ndarray) -> np.ndarray:
    kin = hk.Kinematics(robot)
    kin.update(q)
    return kin.tip_position.copy()


# ------------------------------------------------------------------ stretched snake
@pytest.mark.parametrize("method", SOLVERS)
@pytest.mark.parametrize("robot_name", ["planar", "spatial"])
def test_stretched_snake_with_the_target_at_its_tip(method: str, robot_name: str,
                                                    request: pytest.FixtureRequest) -> None:
    """q = 0 is singular (no motion along the body): nothing to do, rank loss reported."""
    robot: hk.RobotModel = request.getfixturevalue(robot_name)
    q0 = np.zeros(robot.nv)
    tip = _tip(robot, q0)
    np.testing.assert_allclose(tip, [LINK * robot.nv, 0, 0], atol=1e-12)
    axes = (0, 2) if robot_name == "planar" else (0, 1, 2)
    ticks = _run(robot, (), tip, q0, method, steps=5, axes=axes)
    np.testing.assert_allclose(ticks.qdot, 0.0, atol=1e-9)
    pose = _level(ticks.first, "pose")
    assert pose.rank < pose.rows, pose  # x-row of the Jacobian is zero
    assert pose.sigma_min < 1e-9
    assert ticks.first.ee_error < 1e-12


@pytest.mark.parametrize("method", SOLVERS)
@pytest.mark.parametrize(("where", "target"), [
    ("beyond reach along the body", (4.0, 0.0, 0.0)),
    ("at the base", (0.0, 0.0, 0.0)),
    ("behind the base", (-1.0, 0.0, 0.0)),
    ("beyond reach, off the axis", (3.0, 0.0, 2.5)),
])
def test_stretched_snake_with_an_unreachable_or_singular_target(planar: hk.RobotModel,
                                                                method: str, where: str,
                                                                target: tuple[float, ...]) -> None:
    ticks = _run(planar, (), target, np.zeros(5), method, steps=30)
    pose = _level(ticks.first, "pose")
    assert pose.rank < pose.rows, (where, pose)
    assert pose.sigma_min < 1e-9
    assert _status(ticks.first, "pose") == "degraded", (where, ticks.first.level_status)


@pytest.mark.parametrize("method", SOLVERS)
def test_out_of_reach_target_ends_degraded(planar: hk.RobotModel, method: str) -> None:
    """Pulled toward a target 1.4 m beyond reach: the snake stretches, and says so."""
    target = np.array([3.0, 0.0, 2.5])
    ticks = _run(planar, (), target, np.full(5, 0.2), method, steps=200)
    last = ticks.reports[-1]
    assert last.ee_error >= np.linalg.norm(target) - 5 * LINK - 1e-9
    assert _status(last, "pose") == "degraded"


@pytest.mark.parametrize("method", SOLVERS)
def test_stretched_snake_target_on_the_singular_direction_is_reported(
        planar: hk.RobotModel, method: str) -> None:
    """At the base, the error lies along the body where J has no row: q̇ = 0, degraded."""
    ticks = _run(planar, (), (0.0, 0.0, 0.0), np.zeros(5), method, steps=3)
    np.testing.assert_allclose(ticks.qdot[0], 0.0, atol=1e-9)
    assert ticks.first.ee_error == pytest.approx(2.5)
    assert _level(ticks.first, "pose").rank == 1


# --------------------------------------------------------------------- folded snake
FOLDED = np.array([0.3, math.pi, -1.0, -math.pi, 1.0])  # joints 3 and 5 on their limits


@pytest.mark.parametrize("method", SOLVERS)
@pytest.mark.parametrize("target", [(0.0, 0.0, 0.0), (0.2, 0.0, 0.5), (3.0, 0.0, 0.0)])
def test_fully_folded_snake(planar: hk.RobotModel, method: str,
                            target: tuple[float, ...]) -> None:
    """Links folded back on each other, two joints on their limits: bounded, limits kept."""
    ticks = _run(planar, (), target, FOLDED, method, steps=30)
    first = ticks.first
    assert _level(first, "joint_limits").status == "ok"
    pose = _level(first, "pose")
    assert pose.rank <= pose.rows
    assert np.all(np.isfinite([r.ee_error for r in ticks.reports]))


@pytest.mark.parametrize("method", SOLVERS)
def test_folded_onto_the_base_is_rank_deficient(make_snake: MakeSnake, method: str) -> None:
    """Four links folded so that the tip sits on the base: J has rank 1 (tangential only)."""
    robot = make_snake(SnakeSpec(joints=4, link_lengths=(LINK,) * 4, limits=(None,) * 4,
                                 name="fold4"))
    q0 = np.array([0.4, math.pi, 0.0, math.pi])  # out and back twice: tip at the base
    np.testing.assert_allclose(_tip(robot, q0), 0.0, atol=1e-12)
    ticks = _run(robot, (), (0.0, 0.0, 0.0), q0, method, steps=5)
    pose = _level(ticks.first, "pose")
    assert pose.rank < pose.rows
    np.testing.assert_allclose(ticks.qdot, 0.0, atol=1e-9)  # already there


# ------------------------------------------------------------ obstacle degeneracies
def _sphere(name: str, centre: Sequence[float], radius: float, dm: float = 0.05,
            di: float = 0.2) -> hk.Obstacle:
    return hk.Obstacle(name, "repulsive_sphere", np.asarray(centre, dtype=float), dm, di,
                       radius=radius)


@pytest.mark.parametrize("method", SOLVERS)
def test_two_obstacles_with_the_same_centre(planar: hk.RobotModel, method: str) -> None:
    """Identical rows: rank loss in the obstacle level, both clearances equal and kept."""
    centre = (1.0, 0.0, 0.35)
    obstacles = (_sphere("a", centre, 0.2), _sphere("b", centre, 0.2),
                 _sphere("c", centre, 0.15, dm=0.02, di=0.3))
    ticks = _run(planar, obstacles, (1.0, 0.0, 0.35), np.zeros(5), method, steps=40)
    for report in ticks.reports:
        assert report.clearance[0] == report.clearance[1]
        assert report.clearance[2] == pytest.approx(report.clearance[0] + 0.05, abs=1e-12)
    level = _level(ticks.first, "obstacles")
    assert level.rows >= 2
    assert level.rank < level.rows, level
    if method in GUARDED:
        clearance = np.array([r.clearance for r in ticks.reports])
        declared = [r.clearance_infeasible or r.level_status.get("obstacles") == "infeasible"
                    for r in ticks.reports]
        assert np.all(clearance >= -1e-9) or any(declared)


@pytest.mark.parametrize("method", SOLVERS)
def test_critical_point_exactly_at_a_joint(planar: hk.RobotModel, method: str) -> None:
    """Above joint 3 of the stretched snake: links 2 and 3 share the critical point."""
    joint3 = np.array([2 * LINK, 0.0, 0.0])
    sphere = _sphere("above_joint_3", joint3 + np.array([0.0, 0.0, 0.35]), 0.2)
    ticks = _run(planar, (sphere,), (1.0, 0.0, 0.6), np.zeros(5), method, steps=40)
    first = ticks.first
    link = int(first.critical_link[0])
    assert link in (1, 2)
    controller = hk.Controller(planar, (sphere,), _constant((1.0, 0.0, 0.6)), method)
    state = controller.check_start(np.zeros(5))
    np.testing.assert_allclose(state.link_point[0], joint3 + np.array([0, 0, planar.segments.radius[link]]),
                               atol=1e-9)
    pairs = state.pairs
    np.testing.assert_allclose(pairs.clearance[0, 1], pairs.clearance[0, 2], atol=1e-12)
    # Its Jacobian: joints 3-5 do not move a point on joint 3's axis.
    jd = controller.obstacle_task.reduced_jacobians(
        controller.kinematics, np.array([1, 2]), pairs.link_points[0, 1:3], pairs.normals[0, 1:3])
    np.testing.assert_allclose(jd[:, 2:], 0.0, atol=1e-12)
    np.testing.assert_allclose(jd[0], jd[1], atol=1e-12)
    if method in GUARDED:
        assert min(float(r.clearance[0]) for r in ticks.reports) >= -1e-9


@pytest.mark.parametrize("method", SOLVERS)
def test_obstacle_centre_on_the_axis_beyond_the_tip(planar: hk.RobotModel,
                                                    method: str) -> None:
    """In front of the stretched tip: n0 is along the body, so n0ᵀJ0 = 0 (a zero row)."""
    radius = 0.2
    centre = (5 * LINK + radius + 0.04 + planar.segments.radius[0], 0.0, 0.0)  # d = 0.04 < d_m
    sphere = _sphere("ahead", centre, radius)
    ticks = _run(planar, (sphere,), (4.0, 0.0, 0.0), np.zeros(5), method, steps=10)
    first = ticks.first
    assert first.clearance[0] == pytest.approx(0.04, abs=1e-9)
    level = _level(first, "obstacles")
    assert level.rows >= 1 and level.rank < level.rows, level
    assert _status(first, "obstacles") in ("degraded", "infeasible"), first.level_status
    np.testing.assert_allclose(ticks.qdot[0], 0.0, atol=1e-9)  # nothing can open or close it


@pytest.mark.parametrize("method", SOLVERS)
def test_obstacle_centre_on_a_link(planar: hk.RobotModel, method: str) -> None:
    """The centre on link 3's axis (the start penetrates, allowed): the normal is undefined."""
    sphere = _sphere("pierced", (2.5 * LINK, 0.0, 0.0), 0.1)
    ticks = _run(planar, (sphere,), (2.0, 0.0, 1.0), np.zeros(5), method, steps=30,
                 allow_penetration=True)
    first = ticks.first
    assert first.clearance[0] < 0
    assert _status(first, "obstacles") in ("degraded", "infeasible"), first.level_status
    for report in ticks.reports:
        assert np.all(np.isfinite(report.clearance))


@pytest.mark.parametrize("method", GUARDED)
def test_obstacle_between_two_links_at_a_joint(planar: hk.RobotModel, method: str) -> None:
    """A sphere in the crook of a bent joint pushes two links in opposite directions."""
    q0 = np.array([0.0, 0.0, 1.0, 0.0, 0.0])
    kin = hk.Kinematics(planar)
    kin.update(q0)
    joint3 = kin.segment_start[2]
    bisector = np.array([np.cos(0.5 + np.pi / 2), 0.0, np.sin(0.5 + np.pi / 2)])
    sphere = _sphere("crook", joint3 + 0.3 * bisector, 0.1)
    ticks = _run(planar, (sphere,), (1.0, 0.0, 0.4), q0, method, steps=40)
    assert min(float(r.clearance[0]) for r in ticks.reports) >= -1e-9


# ---------------------------------------------------------------------------- faults
def _prototype(**start: Any) -> dict[str, Any]:
    data = yaml.safe_load(PROTOTYPE_CONFIG.read_text())
    data["robot"]["urdf"] = str(SNAKE5_URDF)
    data["start"].update(start)
    return data


def _scenario(tmp_path: Path, data: dict[str, Any], name: str = "fault.yaml") -> hk.Scenario:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return hk.load_scenario(path)


@pytest.mark.parametrize("method", SOLVERS)
def test_lock_joint_from_a_tick_on(method: str) -> None:
    """lock_joint(i) at tick 40: q̇_i = 0 exactly from then on; limits and clearance kept."""
    scenario = hk.load_scenario(PROTOTYPE_CONFIG)
    controller = scenario.controller(method)
    q = scenario.q0.copy()
    robot = scenario.robot
    locked_at, joint = 40, 1
    frozen = None
    for k, t in enumerate(scenario.times()[:140]):
        if k == locked_at:
            controller.lock_joint(joint)
            frozen = q[joint]
        qdot, report = controller.step(q, float(t))
        assert np.all(np.isfinite(qdot)) and np.max(np.abs(qdot)) <= VMAX + 1e-9
        if k >= locked_at:
            assert qdot[joint] == 0.0
            assert q[joint] == frozen
        if method in GUARDED:
            assert np.all(report.clearance >= -1e-9) or report.clearance_infeasible
        q = controller.integrate(q, qdot)
        assert np.all(q >= robot.lower) and np.all(q <= robot.upper)


@pytest.mark.parametrize("method", SOLVERS)
def test_locked_joints_leave_too_few_joints_and_the_report_says_so(method: str) -> None:
    """Four of five joints locked: the tip cannot follow, the pose level says degraded."""
    scenario = hk.load_scenario(PROTOTYPE_CONFIG)
    controller = scenario.controller(method)
    for joint in range(4):
        controller.lock_joint(joint)
    q = scenario.q0.copy()
    errors, statuses = [], []
    for t in scenario.times()[:400]:
        qdot, report = controller.step(q, float(t))
        np.testing.assert_array_equal(qdot[:4], 0.0)
        q = controller.integrate(q, qdot)
        errors.append(report.ee_error)
        statuses.append(_status(report, "pose"))
    np.testing.assert_array_equal(q[:4], scenario.q0[:4])
    assert max(errors) > 0.02  # the trajectory leaves the one-joint arc
    assert all(s == "degraded" for e, s in zip(errors, statuses, strict=True) if e > 1e-3)


@pytest.mark.parametrize("method", ["exact", "hqp", "successive", "dls"])
def test_yaml_locked_joint_through_run_scenario(tmp_path: Path, method: str) -> None:
    """``start.locked_joints: [{joint: 3, from_time: 1.0}]``: q̇_3 = 0 from t = 1 s on."""
    scenario = _scenario(tmp_path, _prototype(locked_joints=[{"joint": 3, "from_time": 1.0}]))
    assert scenario.joint_locks == (JointLock(2, 1.0),)
    result = hk.run_scenario(scenario, method, max_steps=300)
    after = result.t >= 1.0 - 1e-12
    assert after.any() and (~after).any()
    np.testing.assert_array_equal(result.qdot[after, 2], 0.0)
    assert np.ptp(result.q[after, 2]) == 0.0 and result.q_final[2] == result.q[after, 2][0]
    assert np.any(result.qdot[~after, 2] != 0.0)  # it moved before the fault
    summary = result.summary()
    assert summary["joint_limit_violation_max_rad"] == 0.0
    assert np.all(np.isfinite(result.q)) and np.all(np.isfinite(result.qdot))
    if method in GUARDED:
        assert min(summary["clearance_min_m"].values()) >= 0.0
    # Tracking: whenever the tip is off the target after the fault, the report says so.
    pose = result.level_names.index("pose")
    off = after & (result.ee_error > 1e-3)
    assert np.all(result.level_status[off, pose] == "degraded")


def test_yaml_locks_that_degrade_tracking(tmp_path: Path) -> None:
    locks = [{"joint": j, "from_time": 0.5} for j in (1, 2, 3, 4)]
    scenario = _scenario(tmp_path, _prototype(locked_joints=locks))
    free = hk.run_scenario(hk.load_scenario(PROTOTYPE_CONFIG), max_steps=400)
    locked = hk.run_scenario(scenario, max_steps=400)
    late = locked.t >= 0.5
    np.testing.assert_array_equal(locked.qdot[late, :4], 0.0)
    assert locked.summary()["ee_error_max_m"] > free.summary()["ee_error_max_m"] + 0.02
    pose = locked.level_names.index("pose")
    assert np.mean(locked.level_status[late, pose] == "degraded") > 0.5
    assert locked.summary()["joint_limit_violation_max_rad"] == 0.0


@pytest.mark.parametrize("method", GUARDED)
def test_a_measured_q_past_a_limit_returns_within_the_velocity_bound(
        method: str, caplog: pytest.LogCaptureFixture) -> None:
    """Joint 2 measured 0.3 rad past its lower limit (a push, a bad encoder reading): it
    returns toward its range at no more than max_velocity (before, the bounds met at the
    one-tick return, 30x the bound here), is never moved onto the limit by integrate nor
    further past it, and the report says ``joint_limits`` ``degraded`` until it is back;
    one warning at the start of the episode."""
    scenario = hk.load_scenario(PROTOTYPE_CONFIG)
    controller = scenario.controller(method)
    dt, joint = controller.settings.dt, 1
    lower, upper = controller.joint_task.lower, controller.joint_task.upper
    q = scenario.q0.copy()
    q[joint] = lower[joint] - 0.3
    caplog.set_level("WARNING", logger="hyperik_pin.controller")
    back = None
    for k, t in enumerate(scenario.times()[:40]):
        qdot, report = controller.step(q, float(t))
        past = q[joint] < lower[joint]
        assert np.all(np.isfinite(qdot)) and np.max(np.abs(qdot)) <= VMAX + 1e-12
        assert report.level_status["joint_limits"] == ("degraded" if past else "ok")
        q_next = controller.integrate(q, qdot)
        others = np.arange(q.size) != joint
        assert np.all(q_next[others] >= lower[others]) and np.all(q_next[others] <= upper[others])
        if past:
            assert 0.0 < qdot[joint] <= VMAX
            assert q_next[joint] == q[joint] + qdot[joint] * dt or q_next[joint] == lower[joint]
        elif back is None:
            back = k
        q = q_next
    assert back is not None and back >= math.ceil(0.3 / (VMAX * dt))  # no faster than VMAX
    assert back <= math.ceil(0.3 / (VMAX * dt)) + 3  # nor much slower
    assert lower[joint] <= q[joint] <= upper[joint]
    warned = [r for r in caplog.records if "past a joint limit" in r.getMessage()]
    assert len(warned) == 1 and "joint_2" in warned[0].getMessage()


def test_a_plant_that_slips_past_a_limit_is_reported_on_the_landed_path() -> None:
    """A subclass whose integrate lets a joint slip 1 mrad past its lower limit (a plant
    model): the next tick's q is the landing's (so the tick takes the landed path, whose
    kinematics and distances the step check left), and joint_limits still says
    ``degraded`` whenever q is past a limit."""
    scenario = hk.load_scenario(PROTOTYPE_CONFIG)

    class Slip(hk.Controller):
        def integrate(self, q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
            out = super().integrate(q, qdot)
            near = np.isfinite(self.robot.lower) & (out - self.robot.lower < 1e-6)
            out[near] = self.robot.lower[near] - 1e-3
            return out

    controller = Slip(scenario.robot, scenario.obstacles, scenario.target, "exact",
                      scenario.settings, scenario.pose_task)
    lower, upper = scenario.robot.lower, scenario.robot.upper
    q = scenario.q0.copy()
    q[1] = lower[1] + 1e-7  # slips on the first step
    past_ticks = landed_ticks = 0
    for t in scenario.times()[:60]:
        past = bool(np.any((q < lower) | (q > upper)))
        qdot, report = controller.step(q, float(t))
        past_ticks += past
        assert report.level_status["joint_limits"] == ("degraded" if past else "ok")
        q = controller.integrate(q, qdot)
        landed = controller._landed
        landed_ticks += landed is not None and np.array_equal(landed[0], q)
    assert past_ticks > 10 and landed_ticks == 60  # every next tick on the landed path


def test_a_held_still_tick_past_a_limit_stays_failed() -> None:
    from hyperik_pin.solvers import Solution
    from hyperik_pin.solvers.recursive import ExactSolver

    class NaNSolver(ExactSolver):
        def solve(self, problem):  # type: ignore[no-untyped-def]
            s = super().solve(problem)
            return Solution(np.full_like(s.qdot, np.nan), s.levels, s.saturated)

    scenario = hk.load_scenario(PROTOTYPE_CONFIG)
    controller = scenario.controller("exact")
    controller.solver = NaNSolver()
    q = scenario.q0.copy()
    q[1] = controller.joint_task.lower[1] - 0.3
    qdot, report = controller.step(q, 0.0)
    np.testing.assert_array_equal(qdot, 0.0)
    assert set(report.level_status.values()) == {"failed"}


def test_euler_step_leaves_a_joint_past_a_limit_where_it_is_going() -> None:
    """``euler_step`` clips to the limits against rounding, but a joint already past one
    is only kept from going further past it (not moved onto it); NaN stays NaN."""
    from hyperik_pin._kernels import euler_step

    lower, upper = np.array([-1.0, -1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0, 1.0])
    q = np.array([-1.5, 1.5, 0.99, -1.5])
    qdot = np.array([10.0, 10.0, 10.0, np.nan])
    out = euler_step(q, qdot, 0.01, lower, upper)
    assert out[0] == -1.4  # on its way back, not onto the limit
    assert out[1] == 1.5  # not further past
    assert out[2] == 1.0  # the clip at a limit
    assert np.isnan(out[3])
    np.testing.assert_array_equal(euler_step(q, -qdot, 0.01, lower, upper)[:3], [-1.5, 1.4, 0.89])


@pytest.mark.parametrize("method", ["exact", "hqp", "successive", "pinv"])
def test_noise_on_the_measured_q_keeps_the_limits(tmp_path: Path, method: str) -> None:
    """Noise of 0.05 rad on a start 0.01 rad inside joint 3's limit (0.95)."""
    q = [0.79, 0.786, 0.94, 0.786, 0.788]
    scenario = _scenario(tmp_path, _prototype(q=q, q_noise_std=0.05, seed=7))
    result = hk.run_scenario(scenario, method, max_steps=250)
    assert result.summary()["joint_limit_violation_max_rad"] == 0.0
    q_all = np.vstack([result.q, result.q_final])
    assert np.all(q_all >= scenario.robot.lower) and np.all(q_all <= scenario.robot.upper)
    assert np.all(np.isfinite(result.qdot)) and np.max(np.abs(result.qdot)) <= VMAX + 1e-9
    again = hk.run_scenario(scenario, method, max_steps=250)
    np.testing.assert_array_equal(again.q, result.q)  # the seed makes the noise repeatable
    quiet = hk.run_scenario(_scenario(tmp_path, _prototype(q=q), "quiet.yaml"), method,
                            max_steps=250)
    assert not np.array_equal(quiet.qdot, result.qdot)


def test_noise_and_lock_together(tmp_path: Path) -> None:
    data = _prototype(q_noise_std=0.02, seed=3, locked_joints=[{"joint": 2, "from_time": 0.3}])
    result = hk.run_scenario(_scenario(tmp_path, data), "exact", max_steps=200)
    after = result.t >= 0.3 - 1e-12
    np.testing.assert_array_equal(result.qdot[after, 1], 0.0)
    assert result.summary()["joint_limit_violation_max_rad"] == 0.0


@pytest.mark.parametrize("method", GUARDED)
def test_a_joint_task_assigned_mid_run_with_q_past_its_limit(method: str) -> None:
    """A joint task of the user's, assigned between ticks with limits that the current q
    (the step check's landing, so the next tick takes the landed path) is 0.2 rad past:
    the next tick already says ``joint_limits`` ``degraded``, the joint returns at no more
    than max_velocity, and the report says ``ok`` once it is back, within the task's limits
    from then on."""
    scenario = hk.load_scenario(PROTOTYPE_CONFIG)
    controller = scenario.controller(method)
    dt, joint = controller.settings.dt, 1
    times = scenario.times()[:60]
    q = scenario.q0.copy()
    for t in times[:5]:
        q = controller.integrate(q, controller.step(q, float(t))[0])
    assert controller._landed is not None and np.array_equal(controller._landed[0], q)
    task = controller.joint_task
    lower = task.lower.copy()
    lower[joint] = q[joint] + 0.2
    controller.joint_task = dataclasses.replace(task, lower=lower)
    back = None
    for k, t in enumerate(times[5:]):
        past = q[joint] < lower[joint]
        qdot, report = controller.step(q, float(t))
        assert np.max(np.abs(qdot)) <= VMAX + 1e-12
        assert report.level_status["joint_limits"] == ("degraded" if past else "ok"), k
        if past:
            assert 0.0 < qdot[joint] <= VMAX
        elif back is None:
            back = k
        if back is not None:
            assert lower[joint] <= q[joint] <= task.upper[joint]
        q = controller.integrate(q, qdot)
    assert back is not None and math.ceil(0.2 / (VMAX * dt)) <= back
    assert back <= math.ceil(0.2 / (VMAX * dt)) + 3
