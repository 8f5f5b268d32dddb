"""Tests of hyperik_pin.urdf: the snake template, its rendering, the cache, the shipped models."""

from __future__ import annotations

import functools
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from hyperik_pin.exceptions import HyperIKError, ModelError, XacroError
from hyperik_pin.urdf import (
    SHIPPED_MODELS,
    SHIPPED_MODELS_DIR,
    SNAKE_TEMPLATE,
    TEMPLATE_DIR,
    UNLIMITED,
    UNLIMITED_THRESHOLD,
    SnakeSpec,
    default_cache_dir,
    render_shipped_models,
    render_snake_urdf,
    render_xacro,
    snake_urdf_path,
    write_urdf,
)

UNEVEN_PLANAR = SnakeSpec(
    joints=6,
    plane="xz",
    link_lengths=(0.3, 0.7, 0.25, 0.5, 0.1, 0.45),
    link_radius=0.02,
    limits=(None, 0.5, 1.0, None, 2.0, 3.0),
    name="uneven",
)
SPATIAL = SnakeSpec(
    joints=5,
    plane="3d",
    link_lengths=(0.4, 0.3, 0.2, 0.35, 0.25),
    link_radius=0.015,
    limits=(None,) * 5,
    name="spatial",
)
TILTED = SnakeSpec(
    joints=4,
    plane="3d",
    link_lengths=(0.4, 0.3, 0.2, 0.35),
    limits=(None,) * 4,
    base_rpy=(0.3, -0.7, 1.9),
    name="tilted",
)
THIN = SnakeSpec.uniform(3, link_length=0.2, limit=1.0, link_radius=0.0, name="thin")
SPECS = {
    "snake13": SHIPPED_MODELS["snake13_planar.urdf"],
    "snake5": SHIPPED_MODELS["snake5_planar.urdf"],
    "uneven": UNEVEN_PLANAR,
    "spatial": SPATIAL,
    "tilted": TILTED,
    "thin": THIN,
    "single": SnakeSpec.uniform(1, link_length=0.8),
}


@functools.cache
def urdf_of(spec: SnakeSpec) -> str:
    return render_snake_urdf(spec)


@functools.cache
def model_of(spec: SnakeSpec) -> pin.Model:
    return pin.buildModelFromXML(urdf_of(spec))


@functools.cache
def collision_model_of(spec: SnakeSpec) -> pin.GeometryModel:
    return pin.buildGeomFromUrdfString(model_of(spec), urdf_of(spec), pin.COLLISION)


def tip_placement(spec: SnakeSpec, q: np.ndarray) -> pin.SE3:
    model = model_of(spec)
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    return data.oMf[model.getFrameId("tip")]


def planar_tip(lengths: tuple[float, ...], q: np.ndarray) -> np.ndarray:
    """x = sum L_k cos(theta_k), z = sum L_k sin(theta_k), theta_k = q_1 + ... + q_k."""
    theta = np.cumsum(q)
    lengths_array = np.asarray(lengths)
    return np.array([lengths_array @ np.cos(theta), 0.0, lengths_array @ np.sin(theta)])


def rotation_about_minus_y(angle: float) -> np.ndarray:
    return pin.AngleAxis(angle, np.array([0.0, -1.0, 0.0])).toRotationMatrix()


# --- loading ---------------------------------------------------------------------------------


@pytest.mark.parametrize("key", SPECS)
def test_rendered_urdf_loads_with_one_dof_per_joint_a_tip_frame_and_one_cylinder_per_link(key: str) -> None:
    spec = SPECS[key]
    model = model_of(spec)
    assert model.name == spec.name
    assert model.nq == model.nv == spec.joints
    assert model.njoints == spec.joints + 1  # + universe
    assert [model.names[i] for i in range(1, model.njoints)] == [f"joint_{k}" for k in range(1, spec.joints + 1)]
    assert model.existFrame("tip")
    for body in ["base_link", *(f"link_{k}" for k in range(1, spec.joints + 1))]:
        assert model.existFrame(body)

    for kind in (pin.COLLISION, pin.VISUAL):
        geometry_model = pin.buildGeomFromUrdfString(model, urdf_of(spec), kind)
        assert geometry_model.ngeoms == spec.joints
        for k, geometry_object in enumerate(geometry_model.geometryObjects):
            assert geometry_object.parentJoint == k + 1
            assert isinstance(geometry_object.geometry, pin.coal.Cylinder)
            assert geometry_object.geometry.radius == pytest.approx(spec.link_radius, abs=0.0)
            assert 2 * geometry_object.geometry.halfLength == pytest.approx(spec.link_lengths[k], rel=1e-15)


@pytest.mark.parametrize("key", SPECS)
def test_each_link_has_a_valid_inertia(key: str) -> None:
    spec = SPECS[key]
    model = model_of(spec)
    for k in range(1, spec.joints + 1):
        inertia = model.inertias[k]
        assert inertia.mass == pytest.approx(0.1)
        assert np.linalg.eigvalsh(inertia.inertia).min() > 0.0
        np.testing.assert_allclose(inertia.lever, [spec.link_lengths[k - 1] / 2, 0.0, 0.0], atol=1e-15)


def test_rendering_is_deterministic_and_uses_no_capsule_nor_continuous_joint() -> None:
    for spec in SPECS.values():
        first = render_snake_urdf(spec)
        assert first == render_snake_urdf(spec)
        assert "capsule" not in first
        assert "continuous" not in first
        assert "/work" not in first and str(TEMPLATE_DIR) not in first  # no absolute path of the checkout


# --- forward kinematics ---------------------------------------------------------------------------


@pytest.mark.parametrize("key", SPECS)
def test_zero_configuration_is_stretched_along_plus_x(key: str) -> None:
    """Stretched along +x (along the base's rotated x when base_rpy is not zero)."""
    spec = SPECS[key]
    base_rotation = pin.rpy.rpyToMatrix(np.array(spec.base_rpy))
    tip = tip_placement(spec, pin.neutral(model_of(spec)))
    np.testing.assert_allclose(tip.translation, base_rotation @ [spec.total_length, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(tip.rotation, base_rotation, atol=1e-12)


@pytest.mark.parametrize("key", ["snake13", "snake5", "uneven", "spatial"])
def test_positive_first_angle_turns_plus_x_toward_plus_z(key: str) -> None:
    spec = SPECS[key]
    q = np.zeros(spec.joints)
    q[0] = math.pi / 2
    tip = tip_placement(spec, q)
    np.testing.assert_allclose(tip.translation, [0.0, 0.0, spec.total_length], atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_planar_tip_follows_the_analytic_formula(data: st.DataObject) -> None:
    spec = data.draw(st.sampled_from([SPECS["snake13"], SPECS["snake5"], UNEVEN_PLANAR]))
    q = data.draw(arrays(np.float64, spec.joints, elements=st.floats(-math.pi, math.pi)))
    tip = tip_placement(spec, q)
    np.testing.assert_allclose(tip.translation, planar_tip(spec.link_lengths, q), atol=1e-12)
    np.testing.assert_allclose(tip.rotation, rotation_about_minus_y(float(np.sum(q))), atol=1e-12)


@pytest.mark.parametrize("key", ["snake13", "uneven", "spatial", "tilted"])
def test_joint_axes_in_the_zero_configuration(key: str) -> None:
    """Planar: every axis is -y. 3d: odd joints (1, 3, ...) pitch about -y, even ones yaw about +z."""
    spec = SPECS[key]
    model = model_of(spec)
    data = model.createData()
    q = pin.neutral(model)
    jacobian = pin.computeJointJacobians(model, data, q)  # (6, nv), world frame
    base_rotation = pin.rpy.rpyToMatrix(np.array(spec.base_rpy))
    for k in range(spec.joints):
        local_axis = [0.0, 0.0, 1.0] if spec.plane == "3d" and (k + 1) % 2 == 0 else [0.0, -1.0, 0.0]
        np.testing.assert_allclose(jacobian[3:, k], base_rotation @ local_axis, atol=1e-12)


def test_spatial_yaw_joint_turns_plus_x_toward_plus_y() -> None:
    spec = SPATIAL
    q = np.zeros(spec.joints)
    q[1] = math.pi / 2  # joint 2 yaws about +z
    tip = tip_placement(spec, q)
    first = spec.link_lengths[0]
    np.testing.assert_allclose(tip.translation, [first, spec.total_length - first, 0.0], atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(q=arrays(np.float64, TILTED.joints, elements=st.floats(-math.pi, math.pi)))
def test_base_rpy_rotates_the_whole_snake(q: np.ndarray) -> None:
    untilted = SnakeSpec(
        joints=TILTED.joints,
        plane=TILTED.plane,
        link_lengths=TILTED.link_lengths,
        link_radius=TILTED.link_radius,
        limits=TILTED.limits,
        name="untilted",
    )
    base_rotation = pin.rpy.rpyToMatrix(np.array(TILTED.base_rpy))
    tilted_tip = tip_placement(TILTED, q)
    straight_tip = tip_placement(untilted, q)
    np.testing.assert_allclose(tilted_tip.translation, base_rotation @ straight_tip.translation, atol=1e-12)
    np.testing.assert_allclose(tilted_tip.rotation, base_rotation @ straight_tip.rotation, atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(data=st.data())
def test_collision_cylinders_lie_along_their_links(data: st.DataObject) -> None:
    """Cylinder k is centred halfway along link k with its axis along the link."""
    spec = data.draw(st.sampled_from([UNEVEN_PLANAR, SPATIAL, TILTED]))
    q = data.draw(arrays(np.float64, spec.joints, elements=st.floats(-math.pi, math.pi)))
    model = model_of(spec)
    geometry_model = collision_model_of(spec)
    model_data = model.createData()
    geometry_data = geometry_model.createData()
    pin.framesForwardKinematics(model, model_data, q)
    pin.updateGeometryPlacements(model, model_data, geometry_model, geometry_data)
    for k in range(spec.joints):
        joint_placement = model_data.oMi[k + 1]  # oMi: placement of joint k+1 in the world
        link_axis = joint_placement.rotation[:, 0]
        start = joint_placement.translation
        cylinder = geometry_data.oMg[k]  # oMg: placement of geometry k in the world
        np.testing.assert_allclose(cylinder.translation, start + spec.link_lengths[k] / 2 * link_axis, atol=1e-12)
        np.testing.assert_allclose(cylinder.rotation[:, 2], link_axis, atol=1e-12)  # coal cylinders lie along z


# --- limits ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("key", SPECS)
def test_pinocchio_reads_the_limits_of_the_spec(key: str) -> None:
    spec = SPECS[key]
    model = model_of(spec)
    expected = np.array([UNLIMITED if limit is None else limit for limit in spec.limits])
    np.testing.assert_array_equal(model.upperPositionLimit, expected)
    np.testing.assert_array_equal(model.lowerPositionLimit, -expected)
    for limit, upper in zip(spec.limits, model.upperPositionLimit, strict=True):
        assert (limit is None) == (upper >= UNLIMITED_THRESHOLD)
    np.testing.assert_array_equal(model.effortLimit, np.full(spec.joints, 100.0))
    np.testing.assert_array_equal(model.velocityLimit, np.full(spec.joints, 10.0))


def test_shipped_specs_match_the_thesis_robots() -> None:
    torus = SHIPPED_MODELS["snake13_planar.urdf"]
    assert torus.limits == (None,) + (math.pi / 3,) * 12
    assert torus.link_lengths == (0.5,) * 13
    prototype = SHIPPED_MODELS["snake5_planar.urdf"]
    assert prototype.limits == (0.9, 1.3, 0.95, 1.1, 1.3)
    assert prototype.link_lengths == (0.5,) * 5


# --- shipped files ----------------------------------------------------------------------------


@pytest.mark.parametrize("file_name", SHIPPED_MODELS)
def test_shipped_file_is_what_the_template_renders_now(file_name: str) -> None:
    shipped = SHIPPED_MODELS_DIR / file_name
    assert shipped.is_file(), f"missing {shipped}: run hyperik_pin.urdf.render_shipped_models()"
    assert shipped.read_bytes() == render_snake_urdf(SHIPPED_MODELS[file_name]).encode("utf-8"), (
        f"{shipped} is stale: run hyperik_pin.urdf.render_shipped_models()"
    )


def test_render_shipped_models_writes_every_model(tmp_path: Path) -> None:
    written = render_shipped_models(tmp_path / "out")
    assert [path.name for path in written] == list(SHIPPED_MODELS)
    for path in written:
        assert path.read_bytes() == (SHIPPED_MODELS_DIR / path.name).read_bytes()


# --- cache and writing --------------------------------------------------------------------


def test_cache_renders_once_per_spec(tmp_path: Path) -> None:
    spec = SPECS["snake5"]
    first = snake_urdf_path(spec, cache_dir=tmp_path)
    assert first.is_file() and first.parent == tmp_path
    assert first.read_text(encoding="utf-8") == render_snake_urdf(spec)
    modified = first.stat().st_mtime_ns
    again = snake_urdf_path(spec, cache_dir=tmp_path)
    assert again == first
    assert again.stat().st_mtime_ns == modified  # not rendered again

    equal_spec = SnakeSpec.uniform(5, link_length=0.5, limit=(0.9, 1.3, 0.95, 1.1, 1.3), name="snake5_planar")
    assert snake_urdf_path(equal_spec, cache_dir=tmp_path) == first

    other = SnakeSpec.uniform(5, link_length=0.5, limit=(0.9, 1.3, 0.95, 1.1, 1.2), name="snake5_planar")
    other_path = snake_urdf_path(other, cache_dir=tmp_path)
    assert other_path != first
    assert other_path.read_text(encoding="utf-8") == render_snake_urdf(other)
    # Nothing else in the folder: no temporary file left behind.
    assert sorted(path.name for path in tmp_path.iterdir()) == sorted([first.name, other_path.name])


def test_cache_dir_defaults_to_the_environment_variable(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HYPERIK_CACHE", str(tmp_path / "cache"))
    assert default_cache_dir() == tmp_path / "cache"
    path = snake_urdf_path(THIN)
    assert path.parent == tmp_path / "cache"
    assert path.is_file()
    monkeypatch.delenv("HYPERIK_CACHE")
    assert default_cache_dir() == Path.home() / ".cache" / "hyperik_pin"


def test_write_urdf_creates_folders_and_replaces_atomically(tmp_path: Path) -> None:
    target = tmp_path / "a" / "b" / "robot.urdf"
    write_urdf("first", target)
    write_urdf("second é", target)
    assert target.read_text(encoding="utf-8") == "second é"
    assert [path.name for path in target.parent.iterdir()] == ["robot.urdf"]


# --- invalid arguments --------------------------------------------------------------------

VALID: dict[str, Any] = {
    "joints": 3,
    "plane": "xz",
    "link_lengths": (0.5, 0.5, 0.5),
    "link_radius": 0.01,
    "limits": (None, 1.0, 1.0),
}


@pytest.mark.parametrize(
    ("change", "fragment"),
    [
        ({"joints": 0}, "joints: expected an integer >= 1"),
        ({"joints": 3.0}, "joints: expected an integer >= 1"),
        ({"joints": True}, "joints: expected an integer >= 1"),
        ({"plane": "xy"}, "plane: expected one of xz, 3d, got 'xy'"),
        ({"link_lengths": (0.5, -0.5, 0.5)}, "link_lengths[1]: expected a finite length > 0 [m], got -0.5"),
        ({"link_lengths": (0.5, 0.0, 0.5)}, "link_lengths[1]: expected a finite length > 0"),
        ({"link_lengths": (0.5, math.nan, 0.5)}, "link_lengths[1]: expected a finite length > 0"),
        ({"link_lengths": (0.5, 0.5)}, "link_lengths: expected 3 values (one per joint), got 2"),
        ({"link_lengths": "0.5 0.5 0.5"}, "link_lengths: expected a sequence"),
        ({"link_radius": -0.01}, "link_radius: expected a finite radius >= 0 [m]"),
        ({"link_radius": math.inf}, "link_radius: expected a finite radius >= 0 [m]"),
        ({"limits": (None, 1.0)}, "limits: expected 3 values (one per joint, None for unlimited), got 2"),
        ({"limits": (None, 1.0, -1.0)}, "limits[2]: expected None (unlimited) or a finite limit L > 0"),
        ({"limits": (None, 1.0, math.inf)}, "limits[2]: expected None (unlimited) or a finite limit L > 0"),
        ({"limits": (None, 1.0, "1.0")}, "limits[2]: expected None (unlimited)"),
        ({"base_rpy": (0.0, 0.0)}, "base_rpy: expected 3 finite angles"),
        ({"base_rpy": (0.0, math.nan, 0.0)}, "base_rpy[1]: expected a finite angle [rad]"),
        ({"name": "my robot"}, "name: expected a non-empty name"),
        ({"name": ""}, "name: expected a non-empty name"),
    ],
)
def test_invalid_spec_raises_xacro_error_naming_the_argument(change: dict[str, Any], fragment: str) -> None:
    with pytest.raises(XacroError) as raised:
        SnakeSpec(**{**VALID, **change})
    assert fragment in str(raised.value)
    assert isinstance(raised.value, ModelError) and isinstance(raised.value, HyperIKError)


def test_uniform_builds_equal_links_and_validates() -> None:
    spec = SnakeSpec.uniform(4, link_length=0.25, limit=np.float64(1.5), plane="3d", name="u")
    assert spec.link_lengths == (0.25,) * 4
    assert spec.limits == (1.5,) * 4
    assert all(type(limit) is float for limit in spec.limits)
    assert SnakeSpec.uniform(2, limit=[None, 0.5]).limits == (None, 0.5)
    with pytest.raises(XacroError, match="limits: expected 4 values"):
        SnakeSpec.uniform(4, limit=[1.0, 1.0])
    with pytest.raises(XacroError, match="joints: expected an integer >= 1"):
        SnakeSpec.uniform(-2)


def test_numpy_inputs_are_stored_as_python_floats() -> None:
    spec = SnakeSpec(
        joints=np.int64(2),  # type: ignore[arg-type]  # numpy input on purpose
        link_lengths=np.array([0.5, 0.25]),  # type: ignore[arg-type]
        limits=(None, np.float64(0.5)),
        base_rpy=np.zeros(3),  # type: ignore[arg-type]
    )
    assert type(spec.joints) is int
    assert spec.link_lengths == (0.5, 0.25) and all(type(length) is float for length in spec.link_lengths)
    assert "np.float64" not in render_snake_urdf(spec)


@pytest.mark.parametrize(
    ("mappings", "fragment"),
    [
        ({"joints": "3", "link_lengths": "0.5 0.5 0.5", "limits": "none 1.0"}, "limits needs 3 tokens"),
        ({"joints": "2", "link_lengths": "0.5", "limits": "none none"}, "link_lengths needs 2 values"),
        ({"joints": "2", "link_lengths": "0.5 -0.5", "limits": "none none"}, "link_lengths must be > 0"),
        ({"joints": "2", "link_lengths": "0.5 0.5", "limits": "none -1"}, "limit of joint 2 must be > 0 or none"),
        ({"plane": "xy"}, "plane must be xz or 3d"),
        ({"joints": "0"}, "joints must be >= 1"),
        ({"joints": "two"}, "invalid literal for int()"),
    ],
)
def test_template_checks_its_own_arguments(mappings: dict[str, str], fragment: str) -> None:
    with pytest.raises(XacroError) as raised:
        render_xacro(SNAKE_TEMPLATE, mappings)
    message = str(raised.value)
    assert fragment in message
    assert str(SNAKE_TEMPLATE) in message
    assert repr(mappings)[1:-1] in message  # the argument values


def test_a_long_snake_renders_within_a_shallow_recursion() -> None:
    """The template splits the chain in halves (a recursion log2(N) deep): 64 joints
    render with room for 150 more Python frames, in order and chained, where a macro
    calling itself for the next joint needed about four frames per joint (it failed past
    about 250 joints with Python's default limit)."""
    import inspect
    import sys

    joints = 64
    spec = SnakeSpec.uniform(joints, 0.05, (None,) + (1.0,) * (joints - 1), plane="3d")
    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(len(inspect.stack(0)) + 150)
    try:
        text = render_snake_urdf(spec)
    finally:
        sys.setrecursionlimit(limit)
    model = pin.buildModelFromXML(text)
    assert model.nq == joints
    names = [str(model.names[j]) for j in range(1, model.njoints)]
    assert names == [f"joint_{k}" for k in range(1, joints + 1)]
    assert list(model.parents)[1:] == list(range(joints))  # a chain, joint k on joint k - 1
    assert text.index('name="tip_joint"') > text.index(f'name="link_{joints}"')


def test_a_failed_render_cuts_long_arguments_in_its_message() -> None:
    """A 500-joint snake's arguments run to thousands of characters: the message names
    each argument and cuts its value, with the number of tokens."""
    lengths = " ".join(["0.01"] * 499 + ["-0.01"])
    with pytest.raises(XacroError) as raised:
        render_xacro(SNAKE_TEMPLATE, {"joints": "500", "link_lengths": lengths,
                                      "limits": " ".join(["none"] * 500)})
    message = str(raised.value)
    assert "link_lengths must be > 0" in message and str(SNAKE_TEMPLATE) in message
    assert "'link_lengths': '0.01 0.01" in message and "(500 tokens)" in message
    assert len(message) < 1000


def test_template_defaults_render_a_five_joint_snake() -> None:
    model = pin.buildModelFromXML(render_xacro(SNAKE_TEMPLATE, {}))
    assert model.name == "snake"
    assert model.nq == 5


# --- trust --------------------------------------------------------------------------------------

EXTERNAL_XACRO = """<?xml version="1.0"?>
<robot xmlns:xacro="http://www.ros.org/wiki/xacro" name="external">
  <xacro:arg name="size" default="1"/>
  <link name="base"><visual><geometry><box size="$(arg size) 1 1"/></geometry></visual></link>
</robot>
"""


def test_external_xacro_is_refused_unless_trusted(tmp_path: Path) -> None:
    external = tmp_path / "external.urdf.xacro"
    external.write_text(EXTERNAL_XACRO, encoding="utf-8")
    with pytest.raises(XacroError, match="trusted=True") as raised:
        render_xacro(external, {"size": "2"})
    assert str(external) in str(raised.value)
    # The same file reached through a path that passes by the template folder is still outside it.
    through_templates = TEMPLATE_DIR / os.path.relpath(external, TEMPLATE_DIR)  # xacro/../../tmp/...
    assert str(through_templates).startswith(str(TEMPLATE_DIR))
    with pytest.raises(XacroError, match="trusted=True"):
        render_xacro(through_templates, {})
    text = render_xacro(external, {"size": "2"}, trusted=True)
    assert '<box size="2 1 1"/>' in text
    assert str(tmp_path) not in text


def test_missing_xacro_file_is_refused(tmp_path: Path) -> None:
    missing = tmp_path / "nothing.urdf.xacro"
    for trusted in (False, True):
        with pytest.raises(XacroError, match="not found") as raised:
            render_xacro(missing, {}, trusted=trusted)
        assert str(missing) in str(raised.value)


def test_malformed_xacro_raises_xacro_error(tmp_path: Path) -> None:
    broken = tmp_path / "broken.urdf.xacro"
    broken.write_text('<robot name="x"><link name="a"></robot>', encoding="utf-8")
    with pytest.raises(XacroError, match="xacro failed on"):
        render_xacro(broken, {}, trusted=True)


def test_the_suite_renders_into_its_own_cache(snake_cache: Path) -> None:
    """The tests' default cache is the session's folder (conftest), not the user's: a snake
    rendered without a folder lands there."""
    assert default_cache_dir() == snake_cache
    spec = SnakeSpec.uniform(4, 0.2, (None, 1.0, 1.0, 1.0), name="suite_cache_probe")
    assert snake_urdf_path(spec).parent == snake_cache
