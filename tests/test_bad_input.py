"""Bad input, each refused with an exception under HyperIKError that says what would be valid.

Completes tests/test_config.py (which covers the first cases of each family: YAML syntax,
a misspelt top-level key, NaN in an obstacle centre, a negative sphere radius, d_m >= d_i,
q0 of the wrong length or outside the limits, a penetrating start, a missing URDF, an
unknown tip frame, an unknown method): the same families everywhere else in the schema, in
the Python API, and through the command line, whose exit status must be 2 with the output
directory left untouched (not created, or not modified when it exists).
"""

from __future__ import annotations

import copy
import math
import re
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

import hyperik_pin as hk
from hyperik_pin import (
    ConfigError,
    HyperIKError,
    ModelError,
    ObstacleError,
    StartStateError,
    TargetError,
    UnknownKeyError,
    UnknownSolverError,
    XacroError,
)
from hyperik_pin.model import check_urdf_text
from hyperik_pin.urdf import SNAKE_TEMPLATE, TEMPLATE_DIR, render_xacro

REPO = Path(__file__).resolve().parents[1]
PROTOTYPE_CONFIG = REPO / "configs" / "prototype5.yaml"
SNAKE5_URDF = REPO / "models" / "urdf" / "snake5_planar.urdf"
LIMITS5 = [0.9, 1.3, 0.95, 1.1, 1.3]

Edit = Callable[[dict[str, Any]], None]


# ----------------------------------------------------------------------------- helpers
def _prototype() -> dict[str, Any]:
    data = yaml.safe_load(PROTOTYPE_CONFIG.read_text())
    data["robot"]["urdf"] = str(SNAKE5_URDF)
    return data


def _write(tmp_path: Path, data: Any, name: str = "bad.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _edited(tmp_path: Path, edit: Edit, name: str = "bad.yaml") -> Path:
    data = _prototype()
    edit(data)
    return _write(tmp_path, data, name)


def _refused(tmp_path: Path, edit: Edit, key: str, *fragments: str,
             error: type[ConfigError] = ConfigError) -> ConfigError:
    """Load the edited prototype: the error names the file, the dotted key, the fragments."""
    path = _edited(tmp_path, edit)
    with pytest.raises(error) as info:
        hk.load_scenario(path)
    exc = info.value
    message = str(exc)
    assert isinstance(exc, HyperIKError)
    assert exc.path == str(path) and str(path) in message, message
    assert exc.key == key, message
    assert key in message
    for fragment in fragments:
        assert fragment in message, message
    return exc


def _set(section: str, **values: Any) -> Edit:
    def edit(d: dict[str, Any]) -> None:
        d.setdefault(section, {}).update(values)

    return edit


def _obstacle(index: int, **values: Any) -> Edit:
    def edit(d: dict[str, Any]) -> None:
        d["obstacles"][index].update(values)

    return edit


def _add_obstacle(**fields: Any) -> Edit:
    def edit(d: dict[str, Any]) -> None:
        d["obstacles"].append({"name": "extra", "critical_distance": 0.05,
                               "influence_distance": 0.1} | fields)

    return edit


def _snake(**fields: Any) -> Edit:
    """robot: a snake rendered from the template (the prototype's geometry), edited."""

    def edit(d: dict[str, Any]) -> None:
        d["robot"] = {"snake": {"joints": 5, "link_length": 0.5, "limits": LIMITS5} | fields}

    return edit


def _start(**values: Any) -> Edit:
    return _set("start", **values)


def _q(index: int, value: Any) -> Edit:
    def edit(d: dict[str, Any]) -> None:
        d["start"]["q"][index] = value

    return edit


def _urdf_with_limits(lower: float, upper: float) -> str:
    """snake5_planar.urdf with joint_1's limits replaced."""
    text = SNAKE5_URDF.read_text()
    new, count = re.subn(r'lower="-0\.9" upper="0\.9"', f'lower="{lower!r}" upper="{upper!r}"',
                         text, count=1)
    assert count == 1
    return new


def _urdf_without_tip() -> str:
    text = SNAKE5_URDF.read_text()
    text, joints = re.subn(r'<joint name="tip_joint".*?</joint>\s*', "", text, flags=re.S)
    text, links = re.subn(r'<link name="tip"\s*/>\s*|<link name="tip">.*?</link>\s*', "", text,
                          flags=re.S)
    assert joints == 1 and links == 1 and 'name="tip"' not in text
    return text


# -------------------------------------------------------------------- YAML syntax
@pytest.mark.parametrize(("text", "line"), [
    ("name: a\nrobot:\n  urdf: x.urdf\n   tip_frame: tip\n", 4),  # bad indentation
    ("name: a\nstart:\n\tq: [0, 0]\n", 3),  # a tab
    ("name: a\nstart: {q: [0, 0}\n", 2),  # unbalanced brackets
    ("name: 'unterminated\n", 2),
])
def test_yaml_syntax_errors_give_the_line(tmp_path: Path, text: str, line: int) -> None:
    path = tmp_path / "syntax.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        hk.load_scenario(path)
    message = str(info.value)
    assert str(path) in message and "YAML syntax error" in message
    assert f"line {line}" in message, message


def test_yaml_python_tags_are_not_constructed(tmp_path: Path) -> None:
    """The safe loader: a !!python tag is a syntax error, never an object."""
    path = tmp_path / "tag.yaml"
    path.write_text("name: !!python/object/apply:os.getcwd []\n")
    with pytest.raises(ConfigError, match="YAML syntax error"):
        hk.load_scenario(path)


# -------------------------------------------------------------- unknown keys, suggested
def _rename(old: str, new: str, index: int | None = None) -> Edit:
    """Key ``old`` renamed ``new``: at the top level, or in obstacle ``index``."""
    def edit(d: dict[str, Any]) -> None:
        where = d if index is None else d["obstacles"][index]
        where[new] = where.pop(old)
    return edit


#: the rest of the message: the mapping's keys, or that the misspelt key is a required one
VALID, REQUIRED = "valid keys", "is required here and missing"


@pytest.mark.parametrize(("edit", "key", "near", "rest"), [
    (_start(allow_penetraton=True), "start.allow_penetraton", "allow_penetration", VALID),
    (_set("trajectory", duraton=3.0), "trajectory.duraton", "duration", VALID),
    (_set("task", axis=["x", "z"]), "task.axis", "axes", VALID),
    (_set("robot", tip_fame="tip"), "robot.tip_fame", "tip_frame", VALID),
    (_set("controller", max_joint_velocty=1.0), "controller.max_joint_velocty",
     "max_joint_velocity", VALID),
    (_set("controller", pose_gian=3.0), "controller.pose_gian", "pose_gain", VALID),
    (_snake(joint=5), "robot.snake.joint", "joints", VALID),
    (_start(locked_joints=[{"joint": 3, "form_time": 1.0}]), "start.locked_joints[0].form_time",
     "from_time", VALID),
    (_obstacle(0, entrance_zones=[{"center": [0, 0, 0], "radious": 0.1}]),
     "obstacles[0].entrance_zones[0].radious", "radius", REQUIRED),
    (_obstacle(1, normall=[0, 0, -1]), "obstacles[1].normall", "normal", VALID),
    (_rename("radius", "radus", 0), "obstacles[0].radus", "radius", REQUIRED),
    (_rename("trajectory", "trajetory"), "trajetory", "trajectory", REQUIRED),
])
def test_unknown_keys_suggest_the_nearest_valid_one(tmp_path: Path, edit: Edit, key: str,
                                                    near: str, rest: str) -> None:
    """The nearest valid key, then the keys of that mapping, or, for a misspelt required
    key, that it is required and missing (not a list of that one key)."""
    exc = _refused(tmp_path, edit, key, f"did you mean {near!r}", error=UnknownKeyError)
    if rest == REQUIRED:
        assert f"{near!r} {REQUIRED}" in str(exc) and VALID not in str(exc)
    else:
        assert VALID in str(exc) and REQUIRED not in str(exc)


def test_a_key_valid_for_another_kind_is_unknown(tmp_path: Path) -> None:
    """``half_length`` belongs to capsules: on a sphere it is refused, listing the sphere's keys."""
    exc = _refused(tmp_path, _obstacle(0, half_length=0.2), "obstacles[0].half_length",
                   "valid keys", "radius", error=UnknownKeyError)
    assert "half_extents" not in str(exc)


# ------------------------------------------------------------------ types and shapes
@pytest.mark.parametrize(("edit", "key", "fragment"), [
    (_start(q=0.5), "start.q", "expected a list of numbers"),
    (_start(q="0.5 0.5"), "start.q", "expected a list of numbers"),
    (_q(1, True), "start.q[1]", "expected a number"),
    (_q(1, [0.5]), "start.q[1]", "expected a number"),
    (lambda d: d.update(obstacles={"a": 1}), "obstacles", "expected a list"),
    (lambda d: d.update(controller=[1, 2]), "controller", "expected a mapping"),
    (_obstacle(0, center=[0.75, 0.4]), "obstacles[0].center", "expected 3 numbers"),
    (_obstacle(0, center=[[0.75], 0, 0.4]), "obstacles[0].center[0]", "expected a number"),
    (_obstacle(0, entrance_zones={"center": [0, 0, 0], "radius": 0.1}),
     "obstacles[0].entrance_zones", "expected a list"),
    (_obstacle(0, exclude_links="1"), "obstacles[0].exclude_links", "link numbers 1..5"),
    (_add_obstacle(kind="repulsive_box", center=[3, 0, 3], half_extents=[0.1, 0.1]),
     "obstacles[2].half_extents", "expected 3 numbers"),
    (_set("controller", obstacle_guard="yes"), "controller.obstacle_guard",
     "expected true or false"),
    (_set("controller", method=3), "controller.method", "expected a string"),
    (_set("controller", obstacle_combine="mean"), "controller.obstacle_combine", "stack, sum"),
    (_set("controller", joint_limit_activation="soft"), "controller.joint_limit_activation",
     "binary, smooth"),
    (_set("trajectory", via_points="start"), "trajectory.via_points", "at least 2 points"),
    (_set("trajectory", timing="fast"), "trajectory.timing", "chord, uniform"),
    (_set("task", axes=["x", "w"]), "task.axes", "distinct axes from x, y, z"),
    (_set("task", axes=["x", "x"]), "task.axes", "distinct axes from x, y, z"),
    (_set("task", orientation="full"), "task.orientation", "'heading'"),
    (_start(locked_joints=[{"joint": "three"}]), "start.locked_joints[0].joint",
     "expected an integer"),
    (_start(locked_joints=[{"joint": 9, "from_time": 1.0}]), "start.locked_joints[0].joint",
     "joints are 1..5"),
    (_start(locked_joints=[{"joint": 0}]), "start.locked_joints[0].joint", ">= 1"),
    (_start(seed=1.5), "start.seed", "expected an integer"),
    (_set("robot", limits=[0.9, 1.3]), "robot.limits", "expected 5 numbers"),
    (lambda d: d.update(name=5), "name", "expected a string"),
    (_q(1, "__import__('os')"), "start.q[1]", "expression in pi"),
    (_q(1, "10**400"), "start.q[1]", "expression in pi"),
    (_q(1, "1/0"), "start.q[1]", "expression in pi"),
])
def test_wrong_types_and_shapes(tmp_path: Path, edit: Edit, key: str, fragment: str) -> None:
    _refused(tmp_path, edit, key, fragment)


def test_two_robot_sources(tmp_path: Path) -> None:
    _refused(tmp_path, _set("robot", snake={"joints": 5}), "robot.urdf",
             "exactly one of urdf, snake, example_robot_data")


def test_unknown_example_robot_lists_the_names(tmp_path: Path) -> None:
    def edit(d: dict[str, Any]) -> None:
        d["robot"] = {"example_robot_data": "no_such_robot", "tip_frame": "tip"}

    _refused(tmp_path, edit, "robot.example_robot_data", "'no_such_robot'", "panda")


# ------------------------------------------------------------------------ NaN and inf
NAN, INF = float("nan"), float("inf")


@pytest.mark.parametrize(("edit", "key"), [
    (_q(1, NAN), "start.q[1]"),
    (_q(4, -INF), "start.q[4]"),
    (_set("controller", pose_gain=INF), "controller.pose_gain"),
    (_set("controller", obstacle_gain=NAN), "controller.obstacle_gain"),
    (_set("controller", dt=NAN), "controller.dt"),
    (_set("controller", max_joint_velocity=INF), "controller.max_joint_velocity"),
    (_obstacle(0, radius=NAN), "obstacles[0].radius"),
    (_obstacle(0, critical_distance=NAN), "obstacles[0].critical_distance"),
    (_obstacle(0, influence_distance=INF), "obstacles[0].influence_distance"),
    (_obstacle(1, normal=[0, NAN, -1]), "obstacles[1].normal[1]"),
    (_obstacle(0, entrance_zones=[{"center": [NAN, 0, 0], "radius": 0.1}]),
     "obstacles[0].entrance_zones[0].center[0]"),
    (_obstacle(0, entrance_zones=[{"center": [0, 0, 0], "radius": INF}]),
     "obstacles[0].entrance_zones[0].radius"),
    (lambda d: d["trajectory"]["via_points"].__setitem__(1, [INF, 1.0]),
     "trajectory.via_points[1][0]"),
    (_set("trajectory", duration=INF), "trajectory.duration"),
    (_set("robot", limits=[0.9, INF, 0.95, 1.1, 1.3]), "robot.limits[1]"),
    (_set("robot", link_radius=NAN), "robot.link_radius"),
    (_start(q_noise_std=NAN), "start.q_noise_std"),
    (_snake(link_length=INF), "robot.snake.link_length"),
    (_snake(link_lengths=[0.5, NAN, 0.5, 0.5, 0.5]), "robot.snake.link_lengths[1]"),
])
def test_non_finite_numbers_anywhere(tmp_path: Path, edit: Edit, key: str) -> None:
    _refused(tmp_path, edit, key, "must be finite")


def test_non_finite_values_in_the_python_api() -> None:
    with pytest.raises(ObstacleError, match="center must be 3 finite numbers"):
        hk.Obstacle("a", "repulsive_sphere", np.array([np.nan, 0, 0]), 0.05, 0.1, radius=0.1)
    with pytest.raises(ObstacleError, match="radius must be > 0"):
        hk.Obstacle("a", "repulsive_sphere", np.zeros(3), 0.05, 0.1, radius=math.nan)
    with pytest.raises(ObstacleError, match="critical_distance < influence_distance"):
        hk.Obstacle("a", "repulsive_sphere", np.zeros(3), math.nan, 0.1, radius=0.1)
    with pytest.raises(ObstacleError, match="normal must be 3 finite numbers"):
        hk.Obstacle("a", "half_space", np.zeros(3), 0.05, 0.1, normal=np.array([0, math.inf, 1]))
    with pytest.raises(ObstacleError, match="entrance zone center"):
        hk.EntranceZone(np.array([0, 0, math.inf]), 1.0)
    with pytest.raises(ConfigError, match=r"controller\.pose_gain"):
        hk.ControllerSettings(pose_gain=math.nan)
    with pytest.raises(ConfigError, match=r"controller\.dt"):
        hk.ControllerSettings(dt=math.inf)
    with pytest.raises(XacroError, match=r"link_lengths\[1\]"):
        hk.SnakeSpec(joints=2, link_lengths=(0.5, math.nan), limits=(None, None))
    with pytest.raises(TargetError, match="via_points must be finite"):
        hk.CubicSplineTrajectory(np.array([[0.0, 0.0], [np.nan, 1.0]]), duration=1.0)


@pytest.fixture(scope="module")
def snake5() -> hk.RobotModel:
    return hk.RobotModel.from_urdf(SNAKE5_URDF)


def _constant(position: Any, velocity: Any = (0.0, 0.0, 0.0)) -> Any:
    p, v = np.asarray(position, dtype=float), np.asarray(velocity, dtype=float)
    return lambda t: (p, v)


@pytest.mark.parametrize(("position", "velocity"), [
    ([np.nan, 0.0, 1.0], [0.0, 0.0, 0.0]),
    ([1.0, 0.0, 1.0], [0.0, np.inf, 0.0]),
])
def test_non_finite_target_is_a_target_error(snake5: hk.RobotModel, position: Any,
                                             velocity: Any) -> None:
    controller = hk.Controller(snake5, (), _constant(position, velocity))
    with pytest.raises(TargetError, match="not finite"):
        controller.step(np.zeros(5), 0.0)


def test_non_finite_measured_q_is_refused(snake5: hk.RobotModel) -> None:
    controller = hk.Controller(snake5, (), _constant([1.0, 0.0, 1.0]))
    q = np.array([0.0, np.nan, 0.0, 0.0, 0.0])
    with pytest.raises(HyperIKError, match=r"q\[1\]|joint_2"):
        controller.step(q, 0.0)


# --------------------------------------------------------- radii and distances
@pytest.mark.parametrize(("edit", "key", "fragment"), [
    (_add_obstacle(kind="attractive_sphere", center=[0, 0, 0], radius=-3.0),
     "obstacles[2].radius", "> 0"),
    (_add_obstacle(kind="repulsive_capsule", center=[3, 0, 3], radius=-0.1, half_length=0.2),
     "obstacles[2].radius", "> 0"),
    (_add_obstacle(kind="repulsive_capsule", center=[3, 0, 3], radius=0.1, half_length=0.0),
     "obstacles[2].half_length", "> 0"),
    (_add_obstacle(kind="repulsive_box", center=[3, 0, 3], half_extents=[0.1, -0.1, 0.1]),
     "obstacles[2].half_extents", "> 0"),
    (_obstacle(0, radius=0), "obstacles[0].radius", "> 0"),
    (_obstacle(0, entrance_zones=[{"center": [0, 0, 0], "radius": -0.1}]),
     "obstacles[0].entrance_zones[0].radius", "> 0"),
    (_set("robot", link_radius=-0.01), "robot.link_radius", ">= 0"),
    (_obstacle(0, critical_distance=-0.01), "obstacles[0].critical_distance", ">= 0"),
    (_obstacle(1, critical_distance=0.1, influence_distance=0.1),
     "obstacles[1].influence_distance", "critical_distance"),
    (_obstacle(0, influence_distance=0.0), "obstacles[0].influence_distance", "> 0"),
])
def test_negative_or_zero_sizes(tmp_path: Path, edit: Edit, key: str, fragment: str) -> None:
    _refused(tmp_path, edit, key, fragment)


def test_impossible_obstacles_in_the_python_api() -> None:
    centre = np.zeros(3)
    with pytest.raises(ObstacleError, match=r"radius must be > 0 \[m\], got -0.1"):
        hk.Obstacle("a", "repulsive_sphere", centre, 0.05, 0.1, radius=-0.1)
    with pytest.raises(ObstacleError, match="radius must be > 0"):
        hk.Obstacle("a", "attractive_sphere", centre, 0.05, 0.1, radius=0.0)
    for dm, di in ((0.1, 0.1), (0.2, 0.1), (-0.01, 0.1)):
        with pytest.raises(ObstacleError, match=r"0 <= critical_distance < influence_distance"):
            hk.Obstacle("a", "repulsive_sphere", centre, dm, di, radius=0.1)
    with pytest.raises(ObstacleError, match="box half_extents must be > 0"):
        hk.Obstacle("a", "repulsive_box", centre, 0.05, 0.1, half_extents=np.array([1, 0, 1]))
    with pytest.raises(ObstacleError, match="rotation must be a 3x3 rotation"):
        hk.Obstacle("a", "repulsive_box", centre, 0.05, 0.1, half_extents=np.ones(3),
                    rotation=np.ones((3, 3)))
    with pytest.raises(ObstacleError, match="normal must be non-zero"):
        hk.Obstacle("a", "half_space", centre, 0.05, 0.1, normal=np.zeros(3))
    with pytest.raises(ObstacleError, match="unknown kind 'cone'"):
        hk.Obstacle("a", "cone", centre, 0.05, 0.1, radius=0.1)  # type: ignore[arg-type]
    with pytest.raises(ObstacleError, match="entrance zone radius must be > 0"):
        hk.EntranceZone(centre, -1.0)


def test_excluded_link_that_does_not_exist(snake5: hk.RobotModel) -> None:
    obstacle = hk.Obstacle("a", "repulsive_sphere", np.array([3.0, 0, 0]), 0.05, 0.1, radius=0.1,
                           excluded_links=frozenset({9}))
    with pytest.raises(ObstacleError, match=r"excluded link 10 does not exist \(links are 1..5\)"):
        hk.Controller(snake5, (obstacle,), _constant([1.0, 0.0, 1.0]))


# ----------------------------------------------------------------------------- limits
@pytest.mark.parametrize("limits", [[0.9, 0, 0.95, 1.1, 1.3], [0.9, -1.3, 0.95, 1.1, 1.3]])
def test_zero_width_or_inverted_limit_override(tmp_path: Path, limits: list[float]) -> None:
    _refused(tmp_path, _set("robot", limits=limits), "robot.limits[1]", "must be > 0 (or null",
             f"got {limits[1]:g} for joint 'joint_2'")


@pytest.mark.parametrize(("lower", "upper"), [(1.0, -1.0), (0.5, 0.5)])
def test_urdf_with_inverted_or_zero_width_limits(tmp_path: Path, lower: float,
                                                 upper: float) -> None:
    urdf = tmp_path / "inverted.urdf"
    urdf.write_text(_urdf_with_limits(lower, upper))
    with pytest.raises(ModelError) as info:
        hk.RobotModel.from_urdf(urdf)
    message = str(info.value)
    assert str(urdf) in message and "'joint_1'" in message and "lower must be < upper" in message

    def edit(d: dict[str, Any]) -> None:
        d["robot"]["urdf"] = str(urdf)

    _refused(tmp_path, edit, "robot.urdf", "'joint_1'", f"[{lower}, {upper}]",
             "lower must be < upper")


def test_with_limits_refuses_inverted_and_wrong_length(snake5: hk.RobotModel) -> None:
    robot = hk.RobotModel.from_urdf(SNAKE5_URDF)
    with pytest.raises(ModelError, match="lower must be < upper"):
        robot.with_limits(np.ones(5), -np.ones(5))
    with pytest.raises(ModelError, match="limits must have 5 entries"):
        robot.with_limits(-np.ones(4), np.ones(4))


def test_with_limits_refuses_nan() -> None:
    robot = hk.RobotModel.from_urdf(SNAKE5_URDF)
    lower = -np.ones(5)
    lower[2] = np.nan
    with pytest.raises(ModelError, match="joint_3"):
        robot.with_limits(lower, np.ones(5))


# ------------------------------------------------------------------------------ start
def test_start_state_errors_in_the_python_api(snake5: hk.RobotModel) -> None:
    controller = hk.Controller(snake5, (), _constant([1.0, 0.0, 1.0]))
    with pytest.raises(StartStateError, match=r"q0 must be 5 finite angles, got shape \(4,\)"):
        controller.check_start(np.zeros(4))
    with pytest.raises(StartStateError, match="finite"):
        controller.check_start(np.array([0.0, np.nan, 0.0, 0.0, 0.0]))
    with pytest.raises(StartStateError, match=r"q0\[1\] = 1.31 rad .* 'joint_2': \[-1.3, 1.3\]"):
        controller.check_start(np.array([0.0, 1.31, 0.0, 0.0, 0.0]))
    # On the limits is inside them.
    controller.check_start(np.array(LIMITS5))
    controller.check_start(-np.array(LIMITS5))


@pytest.mark.parametrize("method", ["exact", "hqp"])
def test_a_controller_is_not_copied_or_pickled(snake_cache: Path, method: str) -> None:
    """A copy would share (shallow) or fail to carry (deep, pickle: a bare TypeError from
    boost.python) the Pinocchio data and workspaces of the ticks: each refuses with how to
    make another, and the one suggested ticks as the original does, on a 3-D snake with
    obstacles, a locked joint and a tip task on all three axes (not the default x-z)."""
    import pickle

    from hyperik_pin.testing import WorldParameters, random_world

    world = random_world(WorldParameters(3, 12, "3d", 8, "reachable"), snake_cache)
    c = world.controller(method)
    c.lock_joint(4)
    assert c.pose_task.position_axes == (0, 1, 2) and c.obstacles
    for make, word in ((copy.copy, "copied"), (copy.deepcopy, "copied"),
                       (pickle.dumps, "pickled")):
        with pytest.raises(TypeError, match=rf"cannot be {word}:.*Make another") as info:
            make(c)
    message = str(info.value)
    suggested = message.split("Make another instead: ")[1].split(" (and any task")[0]
    other = eval(suggested, {"Controller": hk.Controller, "c": c})
    q = world.q0
    for t in (0.0, 0.01, 0.02):
        qdot, _ = c.step(q, t)
        np.testing.assert_array_equal(other.step(q, t)[0], qdot)
        q = c.integrate(q, qdot)


def test_integrate_refuses_a_bad_q_or_qdot(snake5: hk.RobotModel) -> None:
    """A wrong shape, a NaN or an infinity in q or qdot: an error naming the joint, not
    numpy's broadcasting message nor a silently NaN (or clipped infinite) q."""
    controller = hk.Controller(snake5, (), _constant([1.0, 0.0, 1.0]))
    q = np.zeros(5)
    with pytest.raises(hk.VelocityError, match=r"qdot must be 5 finite velocities, got shape \(4,\)"):
        controller.integrate(q, np.zeros(4))
    with pytest.raises(StartStateError, match=r"q must be 5 finite angles, got shape \(6,\)"):
        controller.integrate(np.zeros(6), np.zeros(5))
    with pytest.raises(hk.VelocityError, match=r"qdot\[2\] \(joint 'joint_3'\) is nan"):
        controller.integrate(q, np.array([0.0, 0.0, np.nan, 0.0, 0.0]))
    # an infinite rate on a limited joint would otherwise be clipped onto the limit
    with pytest.raises(hk.VelocityError, match=r"qdot\[1\] \(joint 'joint_2'\) is inf"):
        controller.integrate(q, np.array([0.0, np.inf, 0.0, 0.0, 0.0]))
    with pytest.raises(StartStateError, match=r"q\[4\] \(joint 'joint_5'\) is -inf"):
        controller.integrate(np.array([0.0, 0.0, 0.0, 0.0, -np.inf]), np.zeros(5))
    np.testing.assert_array_equal(controller.integrate(q, np.ones(5)),
                                  np.full(5, controller.settings.dt))


def test_penetrating_start_in_the_python_api(snake5: hk.RobotModel) -> None:
    sphere = hk.Obstacle("blob", "repulsive_sphere", np.array([0.25, 0.0, 0.0]), 0.05, 0.1,
                         radius=0.1)
    controller = hk.Controller(snake5, (sphere,), _constant([1.0, 0.0, 1.0]))
    with pytest.raises(StartStateError, match=r"penetrates obstacle 'blob'.*link 1") as info:
        controller.check_start(np.zeros(5))
    assert "allow_penetration" in str(info.value)
    state = controller.check_start(np.zeros(5), allow_penetration=True)
    assert state.clearance[0] < 0


def test_q0_exactly_on_the_limits_is_accepted(tmp_path: Path) -> None:
    scenario = hk.load_scenario(_edited(tmp_path, _start(q=LIMITS5), "edge.yaml"))
    np.testing.assert_array_equal(scenario.q0, LIMITS5)


def test_q0_outside_an_override_limit(tmp_path: Path) -> None:
    def edit(d: dict[str, Any]) -> None:
        d["robot"]["limits"] = [0.5, None, None, None, None]

    _refused(tmp_path, edit, "start.q[0]", "0.79", "outside the limits", "0.5")


@pytest.mark.parametrize("q", [[0.79] * 6, []])
def test_q0_wrong_length(tmp_path: Path, q: list[float]) -> None:
    _refused(tmp_path, _start(q=q), "start.q", "expected 5 numbers", f"got {len(q)}")


def test_negative_noise(tmp_path: Path) -> None:
    _refused(tmp_path, _start(q_noise_std=-0.1), "start.q_noise_std", ">= 0")


def test_negative_lock_time(tmp_path: Path) -> None:
    _refused(tmp_path, _start(locked_joints=[{"joint": 3, "from_time": -1.0}]),
             "start.locked_joints[0].from_time", ">= 0")


@pytest.mark.parametrize("index", [7, -1])
def test_lock_joint_refuses_a_joint_that_does_not_exist(snake5: hk.RobotModel,
                                                        index: int) -> None:
    controller = hk.Controller(snake5, (), _constant([1.0, 0.0, 1.0]))
    with pytest.raises(HyperIKError, match=r"0\.\.4|1\.\.5"):
        controller.lock_joint(index)


# ------------------------------------------------------------------- URDF and xacro
def test_urdf_without_the_tip_frame(tmp_path: Path) -> None:
    urdf = tmp_path / "no_tip.urdf"
    urdf.write_text(_urdf_without_tip())
    with pytest.raises(ModelError) as info:
        hk.RobotModel.from_urdf(urdf)
    message = str(info.value)
    assert str(urdf) in message and "no frame named 'tip'" in message
    assert "link_5" in message  # the frames that would be valid

    def edit(d: dict[str, Any]) -> None:
        d["robot"]["urdf"] = str(urdf)

    _refused(tmp_path, edit, "robot.tip_frame", "no frame named 'tip'", "link_5")


def test_missing_urdf_in_the_python_api(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match="URDF file not found"):
        hk.RobotModel.from_urdf(tmp_path / "missing.urdf")


def test_relative_urdf_is_resolved_against_the_scenario_file(tmp_path: Path) -> None:
    def edit(d: dict[str, Any]) -> None:
        d["robot"]["urdf"] = "models/snake.urdf"

    _refused(tmp_path, edit, "robot.urdf", "file not found", str(tmp_path / "models" / "snake.urdf"))


@pytest.mark.parametrize("text", ["", "<robot name='x'><link", "not xml at all"])
def test_unparsable_urdf(tmp_path: Path, text: str) -> None:
    urdf = tmp_path / "broken.urdf"
    urdf.write_text(text)
    with pytest.raises(ModelError, match="could not parse the URDF") as info:
        hk.RobotModel.from_urdf(urdf)
    assert str(urdf) in str(info.value)


@pytest.mark.parametrize(("edit", "key", "fragment"), [
    (_snake(joints=0), "robot.snake.joints", ">= 1"),
    (_snake(joints=2.5), "robot.snake.joints", "expected an integer"),
    (_snake(link_length=-0.5), "robot.snake.link_length", "> 0"),
    (_snake(link_length=0), "robot.snake.link_length", "> 0"),
    (_snake(link_lengths=[0.5, 0.5]), "robot.snake.link_lengths", "expected 5 numbers"),
    (_snake(plane="4d"), "robot.snake.plane", "3d, xz"),
    (_snake(radius=-0.01), "robot.snake.radius", ">= 0"),
    (_snake(limits=[-0.9, 1.3, 0.95, 1.1, 1.3]), "robot.snake", "limits[0]"),
    (_snake(name="bad name"), "robot.snake", "letters, digits"),
])
def test_snake_xacro_with_bad_arguments(tmp_path: Path, edit: Edit, key: str,
                                        fragment: str) -> None:
    _refused(tmp_path, edit, key, fragment)


def test_xacro_errors_in_the_python_api(tmp_path: Path) -> None:
    with pytest.raises(XacroError, match="joints: expected an integer >= 1, got 0"):
        hk.SnakeSpec(joints=0, link_lengths=(), limits=())
    with pytest.raises(XacroError, match=r"link_lengths\[1\]: expected a finite length > 0"):
        hk.SnakeSpec(joints=2, link_lengths=(0.5, -0.5), limits=(None, None))
    with pytest.raises(XacroError, match=r"limits\[0\]: expected None \(unlimited\) or"):
        hk.SnakeSpec(joints=1, link_lengths=(0.5,), limits=(0.0,))
    with pytest.raises(XacroError, match="xacro file not found"):
        render_xacro(tmp_path / "nothing.urdf.xacro", {})
    # The template's own checks, reached when it is rendered with raw mappings.
    with pytest.raises(XacroError, match="link_lengths needs 3 values, got 2") as info:
        render_xacro(SNAKE_TEMPLATE, {"joints": "3", "link_lengths": "0.5 0.5"})
    assert str(SNAKE_TEMPLATE) in str(info.value)


EVIL_XACRO = """<?xml version="1.0"?>
<robot xmlns:xacro="http://www.ros.org/wiki/xacro" name="evil">
  <link name="${__import__('os').getcwd().replace('/', '_')}"/>
</robot>
"""


def test_untrusted_xacro_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "evil.urdf.xacro"
    path.write_text(EVIL_XACRO)
    assert not path.resolve().is_relative_to(TEMPLATE_DIR.resolve())
    with pytest.raises(XacroError) as info:
        render_xacro(path, {})
    message = str(info.value)
    assert "refusing to render" in message and str(path) in message
    assert "trusted=True" in message and str(TEMPLATE_DIR) in message


def test_untrusted_xacro_through_a_symlink_into_the_templates_is_refused(tmp_path: Path) -> None:
    """A link placed next to the templates does not make an outside file trusted."""
    outside = tmp_path / "evil.urdf.xacro"
    outside.write_text(EVIL_XACRO)
    link = tmp_path / "link.urdf.xacro"
    link.symlink_to(outside)
    with pytest.raises(XacroError, match="refusing to render"):
        render_xacro(link, {})


def test_trusted_xacro_renders_when_the_caller_opts_in(tmp_path: Path) -> None:
    path = tmp_path / "plain.urdf.xacro"
    path.write_text('<?xml version="1.0"?>\n<robot xmlns:xacro="http://www.ros.org/wiki/xacro" '
                    'name="plain"><link name="l${2 + 3}"/></robot>\n')
    assert '<link name="l5"/>' in render_xacro(path, {}, trusted=True)


ENTITY_TRICKS = [
    '<!DOCTYPE robot [<!ENTITY lol "lol">]>\n',
    '<!DOCTYPE robot [<!ENTITY % p SYSTEM "file:///etc/passwd"> %p;]>\n',
    '<!doctype robot SYSTEM "http://127.0.0.1:1/robot.dtd">\n',
]


@pytest.mark.parametrize("header", ENTITY_TRICKS)
def test_urdf_with_doctype_or_entity_is_refused(tmp_path: Path, header: str) -> None:
    text = SNAKE5_URDF.read_text().replace("<robot", header + "<robot", 1)
    urdf = tmp_path / "entities.urdf"
    urdf.write_text(text)
    with pytest.raises(ModelError, match="DOCTYPE or ENTITY declaration; refused") as info:
        hk.RobotModel.from_urdf(urdf)
    assert str(urdf) in str(info.value)

    def edit(d: dict[str, Any]) -> None:
        d["robot"]["urdf"] = str(urdf)

    _refused(tmp_path, edit, "robot.urdf", "DOCTYPE")


def test_entity_anywhere_is_refused() -> None:
    with pytest.raises(ModelError, match="refused"):
        check_urdf_text("<robot name='r'>" + " " * 10_000 + '<!ENTITY a "b"></robot>', "src")


def test_doctype_after_a_long_comment_is_refused() -> None:
    text = SNAKE5_URDF.read_text().replace(
        "<robot", "<!-- " + "x" * 5000 + ' -->\n<!DOCTYPE robot SYSTEM "http://127.0.0.1:1/r.dtd">'
        "\n<robot", 1)
    with pytest.raises(ModelError, match="DOCTYPE"):
        check_urdf_text(text, "late.urdf")


# -------------------------------------------------------------- methods and backends
def test_unknown_method_in_the_python_api(snake5: hk.RobotModel) -> None:
    with pytest.raises(UnknownSolverError) as info:
        hk.Controller(snake5, (), _constant([1.0, 0.0, 1.0]), "magic")
    message = str(info.value)
    assert "'magic'" in message
    for name in hk.available_solvers():
        assert name in message
    with pytest.raises(UnknownSolverError, match="valid methods"):
        hk.get_solver("magic")


def test_unknown_qp_backend_in_the_python_api(snake5: hk.RobotModel) -> None:
    with pytest.raises(ConfigError) as info:
        hk.ControllerSettings(qp_backend="nope")
    message = str(info.value)
    assert "controller.qp_backend" in message
    assert "'nope'" in message and "valid backends" in message and "proxsuite" in message
    # the installed ones first, then each known one that is not installed, once
    from hyperik_pin.solvers.qp_backends import available_backends, known_backends

    installed, _, others = message.split("installed here: ", 1)[1].partition("; also known")
    assert installed.split(", ") == list(available_backends())
    missing = [b for b in known_backends() if b not in available_backends()]
    if missing:
        assert others.split(": ", 1)[1].split(", ") == missing
    else:  # every known backend installed: nothing else to name
        assert others == ""


def test_unknown_qp_backend_is_refused_before_the_run(tmp_path: Path) -> None:
    """A scenario whose hqp backend does not exist is refused before a tick is computed."""
    path = _edited(tmp_path, _set("controller", method="hqp", qp_backend="nope"))
    with pytest.raises(HyperIKError, match=r"'nope'.*proxsuite"):
        hk.run_scenario(hk.load_scenario(path), max_steps=1)


def test_unknown_qp_backend_names_the_file_and_key(tmp_path: Path) -> None:
    _refused(tmp_path, _set("controller", method="hqp", qp_backend="nope"),
             "controller.qp_backend", "'nope'", "proxsuite")


# ------------------------------------------------------------------------------- CLI
def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "hyperik_pin.cli", *args], capture_output=True,
                          text=True, cwd=REPO, timeout=300, check=False)


def _yaml_text(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    return path


CLI_CASES: dict[str, tuple[Callable[[Path], Path], str]] = {
    "yaml-syntax": (lambda tmp: _yaml_text(tmp, "name: a\nstart: {q: [0, 0}\n"), "line 2"),
    "unknown-key": (lambda tmp: _edited(tmp, _start(allow_penetraton=True)),
                    "did you mean 'allow_penetration'"),
    "wrong-type": (lambda tmp: _edited(tmp, _start(q="0.5")), "start.q"),
    "nan": (lambda tmp: _edited(tmp, _obstacle(0, center=[0.75, NAN, 0.4])),
            "obstacles[0].center[1]"),
    "negative-radius": (lambda tmp: _edited(tmp, _obstacle(0, radius=-0.2)),
                        "obstacles[0].radius"),
    "dm-ge-di": (lambda tmp: _edited(tmp, _obstacle(0, critical_distance=0.2)),
                 "critical_distance"),
    "inverted-limits": (lambda tmp: _edited(tmp, _set("robot", limits=[0.9, -1, 1, 1, 1])),
                        "robot.limits"),
    "q0-outside": (lambda tmp: _edited(tmp, _q(2, 1.0)), "start.q[2]"),
    "q0-length": (lambda tmp: _edited(tmp, _start(q=[0.1, 0.2])), "expected 5 numbers"),
    "penetrating-start": (lambda tmp: _edited(tmp, _obstacle(0, center=[0.177, 0.0, 0.177])),
                          "penetrates"),
    "missing-urdf": (lambda tmp: _edited(tmp, _set("robot", urdf=str(tmp / "none.urdf"))),
                     "file not found"),
    "no-tip-frame": (lambda tmp: _edited(tmp, _set("robot", tip_frame="nose")),
                     "no frame named 'nose'"),
    "xacro-joints-0": (lambda tmp: _edited(tmp, _snake(joints=0)), "robot.snake.joints"),
    "xacro-negative-length": (lambda tmp: _edited(tmp, _snake(link_length=-0.5)),
                              "robot.snake.link_length"),
    "unknown-method": (lambda tmp: _edited(tmp, _set("controller", method="magic")),
                       "successive"),
    "unknown-qp-backend": (lambda tmp: _edited(tmp, _set("controller", method="hqp",
                                                         qp_backend="nope")), "'nope'"),
    "missing-file": (lambda tmp: tmp / "nothing.yaml", "nothing.yaml"),
}


@pytest.mark.parametrize("case", sorted(CLI_CASES))
def test_cli_exits_2_and_writes_nothing(tmp_path: Path, case: str) -> None:
    make, fragment = CLI_CASES[case]
    config = make(tmp_path)
    out = tmp_path / "out" / "run"
    proc = _cli("run", str(config), "--out", str(out))
    assert proc.returncode == 2, proc.stderr
    assert proc.stdout == ""
    assert proc.stderr.startswith("hyperik: error: "), proc.stderr
    assert fragment in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr
    assert not out.exists() and not out.parent.exists()


def test_cli_leaves_an_existing_output_directory_untouched(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    keep = out / "summary.json"
    keep.write_text("{}\n")
    before = sorted((p.name, p.stat().st_mtime_ns, p.stat().st_size) for p in out.iterdir())
    config = _edited(tmp_path, _obstacle(0, radius=-0.2))
    proc = _cli("run", str(config), "--out", str(out), "--json")
    assert proc.returncode == 2 and proc.stdout == ""
    assert "obstacles[0].radius" in proc.stderr
    after = sorted((p.name, p.stat().st_mtime_ns, p.stat().st_size) for p in out.iterdir())
    assert after == before
    assert keep.read_text() == "{}\n"


def test_cli_unknown_qp_backend_names_the_file(tmp_path: Path) -> None:
    config = _edited(tmp_path, _set("controller", method="hqp", qp_backend="nope"))
    proc = _cli("run", str(config))
    assert proc.returncode == 2
    assert str(config) in proc.stderr and "controller.qp_backend" in proc.stderr


def test_cli_penetrating_start_runs_when_allowed(tmp_path: Path) -> None:
    def edit(d: dict[str, Any]) -> None:
        d["obstacles"][0]["center"] = [0.177, 0.0, 0.177]  # on link 1 at q0[0] = 0.79
        d["start"]["allow_penetration"] = True

    config = _edited(tmp_path, edit)
    proc = _cli("run", str(config), "--json", "--max-steps", "3")
    assert proc.returncode == 0, proc.stderr
    assert '"steps": 3' in proc.stdout


def test_cli_copy_of_the_prototype_config_still_runs(tmp_path: Path) -> None:
    """Guard for the cases above: the unedited base config is valid."""
    config = _write(tmp_path, copy.deepcopy(_prototype()), "good.yaml")
    proc = _cli("run", str(config), "--json", "--max-steps", "2")
    assert proc.returncode == 0, proc.stderr
