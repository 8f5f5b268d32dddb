"""RobotModel: URDF, example-robot-data, limits, frames, refusals."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import hyperik_pin as hk
from hyperik_pin import Kinematics, ModelError, RobotModel

ROOT = Path(__file__).resolve().parents[1]
SNAKE13 = ROOT / "models" / "urdf" / "snake13_planar.urdf"


def test_snake_urdf_limits_and_segments() -> None:
    robot = RobotModel.from_urdf(SNAKE13)
    assert robot.nv == 13 and robot.segments.count == 13
    assert not robot.limited[0] and np.all(robot.limited[1:])
    np.testing.assert_allclose(robot.upper[1:], np.pi / 3)
    lengths = np.linalg.norm(robot.segments.end_local - robot.segments.start_local, axis=1)
    np.testing.assert_allclose(lengths, 0.5)
    np.testing.assert_allclose(robot.segments.radius, 0.01)
    # link k moves with joints 1..k only
    assert np.array_equal(robot.segments.support, np.tril(np.ones((13, 13), dtype=bool)))


def test_example_robot_data_arm_has_skeleton_segments_and_exact_jacobian() -> None:
    robot = RobotModel.from_example_robot_data("panda", "panda_hand")
    assert robot.source == "example-robot-data:panda"
    assert robot.segments.count >= 5
    kin = Kinematics(robot)
    rng = np.random.default_rng(3)
    q = rng.uniform(robot.lower, robot.upper)
    kin.update(q)
    jac = kin.tip_jacobian()[:3].copy()
    p0 = kin.tip_position.copy()
    eps = 1e-6
    fd = np.zeros_like(jac)
    for j in range(robot.nv):
        dq = np.zeros(robot.nv)
        dq[j] = eps
        kin.update(q + dq)
        fd[:, j] = (kin.tip_position - p0) / eps
    np.testing.assert_allclose(jac, fd, atol=1e-5)


def test_unknown_example_robot_data_name() -> None:
    with pytest.raises(ModelError, match="example-robot-data:no_such_robot"):
        RobotModel.from_example_robot_data("no_such_robot", "tip")


def test_missing_tip_frame_lists_frames() -> None:
    with pytest.raises(ModelError, match=r"no frame named 'nope'.*link_13"):
        RobotModel.from_urdf(SNAKE13, "nope")


def test_missing_urdf_file(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match="not found"):
        RobotModel.from_urdf(tmp_path / "missing.urdf")


def test_inverted_limits_refused(tmp_path: Path) -> None:
    text = SNAKE13.read_text().replace('lower="-1.0471975511965976" upper="1.0471975511965976"',
                                       'lower="1.0" upper="-1.0"', 1)
    assert 'lower="1.0" upper="-1.0"' in text
    path = tmp_path / "inverted.urdf"
    path.write_text(text)
    with pytest.raises(ModelError, match="lower must be < upper"):
        RobotModel.from_urdf(path)


def test_entity_tricks_refused(tmp_path: Path) -> None:
    text = SNAKE13.read_text()
    body = text[text.index("<robot"):]
    path = tmp_path / "entity.urdf"
    path.write_text('<?xml version="1.0"?>\n<!DOCTYPE robot [<!ENTITY a "aaaa">]>\n' + body)
    with pytest.raises(ModelError, match="ENTITY"):
        RobotModel.from_urdf(path)


def test_public_api_is_explicit() -> None:
    for name in hk.__all__:
        assert hasattr(hk, name), name
