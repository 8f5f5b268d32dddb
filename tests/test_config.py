"""Tests of scenario loading and validation (hyperik_pin.config, hyperik_pin.scenario).

The shipped configs must load with every number of SPEC §6; every bad input must be
refused with a ConfigError that names the file and the dotted key. Bad configs are the
prototype's YAML, modified and written to tmp_path.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

import hyperik_pin as hk
from hyperik_pin import ConfigError, UnknownKeyError

REPO = Path(__file__).resolve().parents[1]
TORUS_CONFIG = REPO / "configs" / "torus13.yaml"
PROTOTYPE_CONFIG = REPO / "configs" / "prototype5.yaml"
SNAKE5_URDF = REPO / "models" / "urdf" / "snake5_planar.urdf"


# ------------------------------------------------------------------ shipped configs
def test_torus_config_has_the_numbers_of_spec() -> None:
    scenario = hk.load_scenario(TORUS_CONFIG)
    spec_q0 = -math.pi / np.array([1, 3, 3, 3.5, 4.5, 5, 5, 5, 5.5, 5.5, 5.5, 5.5, 7.5])
    np.testing.assert_allclose(scenario.q0, spec_q0, rtol=0, atol=1e-15)
    robot = scenario.robot
    assert robot.nv == 13
    assert robot.lower[0] == -np.inf and robot.upper[0] == np.inf  # joint 1 unlimited
    np.testing.assert_allclose(robot.upper[1:], math.pi / 3, rtol=1e-12)
    np.testing.assert_allclose(robot.lower[1:], -math.pi / 3, rtol=1e-12)
    np.testing.assert_allclose(robot.segments.radius, 0.01)
    np.testing.assert_allclose(np.linalg.norm(robot.segments.end_local - robot.segments.start_local,
                                              axis=1), 0.5)
    obstacles = {o.name: o for o in scenario.obstacles}
    assert len(scenario.obstacles) == 5
    expected = {  # name: (kind, centre, radius)
        "drum": ("repulsive_sphere", (0, 0, 0), 0.4),
        "entrance_left": ("repulsive_sphere", (-1.25, 0, 1.4), 0.15),
        "entrance_right": ("repulsive_sphere", (-0.6, 0, 1.4), 0.15),
        "inner_wall": ("repulsive_sphere", (-0.9, 0, 3), 0.95),
        "outer_wall": ("attractive_sphere", (-0.9, 0, 3), 1.45),
    }
    for name, (kind, centre, radius) in expected.items():
        obs = obstacles[name]
        assert obs.kind == kind
        np.testing.assert_allclose(obs.center, centre)
        assert obs.radius == radius
        assert (obs.critical_distance, obs.influence_distance) == (0.05, 0.1)
    assert obstacles["drum"].excluded_links == frozenset({0, 1, 2})  # links 1-3, 0-based
    assert all(not o.excluded_links for n, o in obstacles.items() if n != "drum")
    assert len(obstacles["outer_wall"].entrance_zones) == 1
    assert scenario.pose_task.position_axes == (0, 2)


def test_prototype_config_has_the_numbers_of_spec() -> None:
    scenario = hk.load_scenario(PROTOTYPE_CONFIG)
    np.testing.assert_array_equal(scenario.q0, [0.790, 0.786, 0.787, 0.786, 0.788])
    np.testing.assert_allclose(scenario.robot.upper, [0.9, 1.3, 0.95, 1.1, 1.3])
    np.testing.assert_allclose(scenario.robot.lower, [-0.9, -1.3, -0.95, -1.1, -1.3])
    obstacle, ceiling = scenario.obstacles
    assert obstacle.kind == "repulsive_sphere"
    np.testing.assert_allclose(obstacle.center, [0.75, 0, 0.4])
    assert obstacle.radius == 0.225
    assert (obstacle.critical_distance, obstacle.influence_distance) == (0.05, 0.1)
    # via points of SPEC §6, the first being the start tip
    kin = hk.Kinematics(scenario.robot)
    kin.update(scenario.q0)
    np.testing.assert_allclose(scenario.via_points[0], kin.tip_position[[0, 2]], atol=1e-12)
    np.testing.assert_allclose(scenario.via_points[1:, 0], [1.25, 0.3, 2.1, 1.5, 1.0])
    np.testing.assert_allclose(scenario.via_points[1:, 1], [1.2, 2.0, 1.1, 0.1, 0.1])
    # the ceiling: a half-space whose free side is below it, above the highest via point
    assert ceiling.kind == "half_space"
    np.testing.assert_allclose(ceiling.normal, [0, 0, -1])
    assert ceiling.center[2] > scenario.via_points[:, 1].max()
    assert ceiling.center[2] - scenario.via_points[:, 1].max() >= ceiling.influence_distance


# ---------------------------------------------------------------- bad configs
def _prototype() -> dict[str, Any]:
    data = yaml.safe_load(PROTOTYPE_CONFIG.read_text())
    data["robot"]["urdf"] = str(SNAKE5_URDF)
    return data


def _write(tmp_path: Path, data: Any, name: str = "bad.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _refused(tmp_path: Path, edit: Callable[[dict[str, Any]], None], key: str,
             *fragments: str, error: type[ConfigError] = ConfigError) -> ConfigError:
    """Write the edited prototype, load it, and check the error names file and key."""
    data = _prototype()
    edit(data)
    path = _write(tmp_path, data)
    with pytest.raises(error) as info:
        hk.load_scenario(path)
    exc = info.value
    message = str(exc)
    assert exc.path == str(path)
    assert str(path) in message
    assert exc.key == key
    assert key in message
    for fragment in fragments:
        assert fragment in message, message
    return exc


def test_rewritten_prototype_loads(tmp_path: Path) -> None:
    scenario = hk.load_scenario(_write(tmp_path, _prototype(), "good.yaml"))
    np.testing.assert_array_equal(scenario.q0, hk.load_scenario(PROTOTYPE_CONFIG).q0)


def test_yaml_syntax_error(tmp_path: Path) -> None:
    path = tmp_path / "broken.yaml"
    path.write_text("name: prototype\nrobot: {urdf: [unclosed\n")
    with pytest.raises(ConfigError) as info:
        hk.load_scenario(path)
    assert str(path) in str(info.value)
    assert "YAML syntax error" in str(info.value)
    assert "line" in str(info.value)


def test_missing_config_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="file not found"):
        hk.load_scenario(tmp_path / "nothing.yaml")


def test_root_must_be_a_mapping(tmp_path: Path) -> None:
    path = tmp_path / "list.yaml"
    path.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="expected a mapping") as info:
        hk.load_scenario(path)
    assert str(path) in str(info.value)


def test_unknown_top_level_key_suggests_the_nearest(tmp_path: Path) -> None:
    def edit(d: dict[str, Any]) -> None:
        d["obstacels"] = d.pop("obstacles")

    _refused(tmp_path, edit, "obstacels", "did you mean 'obstacles'", "valid keys",
             error=UnknownKeyError)


def _extra_sphere(**fields: Any) -> dict[str, Any]:
    return {"name": "extra", "kind": "repulsive_sphere", "center": [2.0, 0.0, 2.0],
            "critical_distance": 0.05, "influence_distance": 0.1} | fields


def test_unknown_nested_key_suggests_the_nearest(tmp_path: Path) -> None:
    def edit(d: dict[str, Any]) -> None:
        d["obstacles"].insert(1, _extra_sphere(radius=0.1, radus=0.1))

    _refused(tmp_path, edit, "obstacles[1].radus", "did you mean 'radius'",
             error=UnknownKeyError)


def test_wrong_type(tmp_path: Path) -> None:
    def edit(d: dict[str, Any]) -> None:
        d["controller"]["dt"] = "fast"

    _refused(tmp_path, edit, "controller.dt", "expected a number", "'fast'")


def test_pi_expressions_are_numbers_but_code_is_not(tmp_path: Path) -> None:
    data = _prototype()
    data["start"]["q"][0] = "pi/4"
    assert hk.load_scenario(_write(tmp_path, data, "pi.yaml")).q0[0] == pytest.approx(math.pi / 4)

    def edit(d: dict[str, Any]) -> None:
        d["start"]["q"][0] = "__import__('os').getcwd()"

    _refused(tmp_path, edit, "start.q[0]", "expected a number")


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_non_finite_number(tmp_path: Path, value: float) -> None:
    def edit(d: dict[str, Any]) -> None:
        d["obstacles"][0]["center"][1] = value

    _refused(tmp_path, edit, "obstacles[0].center[1]", "must be finite")
    assert (".nan" if math.isnan(value) else ".inf") in (tmp_path / "bad.yaml").read_text()


def test_negative_radius(tmp_path: Path) -> None:
    def edit(d: dict[str, Any]) -> None:
        d["obstacles"][0]["radius"] = -0.2

    _refused(tmp_path, edit, "obstacles[0].radius", "must be > 0")


@pytest.mark.parametrize("dm", [0.1, 0.2])
def test_critical_distance_not_below_influence_distance(tmp_path: Path, dm: float) -> None:
    def edit(d: dict[str, Any]) -> None:
        d["obstacles"][0]["critical_distance"] = dm

    _refused(tmp_path, edit, "obstacles[0].influence_distance", "critical_distance")


def test_zero_half_space_normal(tmp_path: Path) -> None:
    def edit(d: dict[str, Any]) -> None:
        d["obstacles"][1]["normal"] = [0, 0, 0]

    _refused(tmp_path, edit, "obstacles[1].normal", "non-zero")


def test_q0_wrong_length(tmp_path: Path) -> None:
    def edit(d: dict[str, Any]) -> None:
        d["start"]["q"] = d["start"]["q"][:4]

    _refused(tmp_path, edit, "start.q", "expected 5 numbers", "got 4")


def test_q0_outside_limits(tmp_path: Path) -> None:
    def edit(d: dict[str, Any]) -> None:
        d["start"]["q"][2] = 1.0  # limit 0.95

    _refused(tmp_path, edit, "start.q[2]", "outside the limits", "0.95")


def _obstacle_on_link_1(d: dict[str, Any]) -> None:
    # link 1 runs from the origin at angle q0[0] = 0.79: put the obstacle on its middle
    a = d["start"]["q"][0]
    d["obstacles"][0]["center"] = [0.25 * math.cos(a), 0.0, 0.25 * math.sin(a)]


def test_start_penetrating_an_obstacle(tmp_path: Path) -> None:
    _refused(tmp_path, _obstacle_on_link_1, "start.q", "penetrates", "'obstacle'")


def test_start_penetration_can_be_allowed(tmp_path: Path) -> None:
    data = _prototype()
    _obstacle_on_link_1(data)
    data["start"]["allow_penetration"] = True
    scenario = hk.load_scenario(_write(tmp_path, data, "allowed.yaml"))
    assert scenario.allow_start_penetration
    controller = scenario.controller()  # does not raise either
    state = controller.check_start(scenario.q0, allow_penetration=True)
    assert state.clearance[0] < 0


def test_penetration_hint_names_the_real_key(tmp_path: Path) -> None:
    _refused(tmp_path, _obstacle_on_link_1, "start.q", "allow_penetration: true")


def test_missing_urdf(tmp_path: Path) -> None:
    def edit(d: dict[str, Any]) -> None:
        d["robot"]["urdf"] = str(tmp_path / "missing.urdf")

    _refused(tmp_path, edit, "robot.urdf", "file not found", "missing.urdf")


def test_unknown_tip_frame_lists_the_frames(tmp_path: Path) -> None:
    data = _prototype()
    data["robot"]["tip_frame"] = "nope"
    path = _write(tmp_path, data)
    with pytest.raises(ConfigError) as info:
        hk.load_scenario(path)
    message = str(info.value)
    assert str(path) in message
    assert "'nope'" in message
    assert "frames in the model" in message
    for frame in ("tip", "link_1", "joint_5"):
        assert frame in message


def test_unknown_tip_frame_names_the_key(tmp_path: Path) -> None:
    def edit(d: dict[str, Any]) -> None:
        d["robot"]["tip_frame"] = "nope"

    _refused(tmp_path, edit, "robot.tip_frame", "'nope'")


def test_unknown_method(tmp_path: Path) -> None:
    def edit(d: dict[str, Any]) -> None:
        d["controller"]["method"] = "magic"

    _refused(tmp_path, edit, "controller.method", "'magic'", "exact", "successive")


def test_unknown_obstacle_kind(tmp_path: Path) -> None:
    def edit(d: dict[str, Any]) -> None:
        d["obstacles"][0]["kind"] = "cone"

    _refused(tmp_path, edit, "obstacles[0].kind", "'cone'", "repulsive_sphere")


def test_via_point_out_of_reach(tmp_path: Path) -> None:
    def edit(d: dict[str, Any]) -> None:
        d["trajectory"]["via_points"][2] = [3.0, 1.5]  # 3.35 m from the base, robot 2.5 m

    _refused(tmp_path, edit, "trajectory.via_points[2]", "out of reach")


def test_via_point_wrong_length(tmp_path: Path) -> None:
    def edit(d: dict[str, Any]) -> None:
        d["trajectory"]["via_points"][1] = [1.0, 0.0, 1.0]

    _refused(tmp_path, edit, "trajectory.via_points[1]", "expected 2 numbers")


def test_duplicate_obstacle_name(tmp_path: Path) -> None:
    def edit(d: dict[str, Any]) -> None:
        d["obstacles"][1]["name"] = d["obstacles"][0]["name"]

    _refused(tmp_path, edit, "obstacles[1].name", "duplicate", "'obstacle'")


@pytest.mark.parametrize("links", [[6], [0], [1, 7]])
def test_exclude_links_out_of_range(tmp_path: Path, links: list[int]) -> None:
    def edit(d: dict[str, Any]) -> None:
        d["obstacles"][0]["exclude_links"] = links

    _refused(tmp_path, edit, "obstacles[0].exclude_links", "does not exist", "1..5")


def test_exclude_links_wrong_type(tmp_path: Path) -> None:
    def edit(d: dict[str, Any]) -> None:
        d["obstacles"][0]["exclude_links"] = ["one"]

    _refused(tmp_path, edit, "obstacles[0].exclude_links", "1..5")


def test_missing_required_section(tmp_path: Path) -> None:
    def edit(d: dict[str, Any]) -> None:
        del d["trajectory"]

    _refused(tmp_path, edit, "trajectory", "required")


def test_non_positive_dt(tmp_path: Path) -> None:
    def edit(d: dict[str, Any]) -> None:
        d["controller"]["dt"] = 0

    _refused(tmp_path, edit, "controller.dt", "> 0")

