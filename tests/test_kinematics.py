"""Tests of hyperik_pin.kinematics: tip and point Jacobians against finite differences,
segment end points against the planar closed form (SPEC §2), the torus start posture."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import hyperik_pin as hk
from hyperik_pin import Kinematics, RobotModel
from hyperik_pin.kinematics import SerialChainFK
from hyperik_pin.testing import pinocchio_data_made
from hyperik_pin.urdf import SnakeSpec, render_snake_urdf

REPO = Path(__file__).resolve().parents[1]
TORUS_CONFIG = REPO / "configs" / "torus13.yaml"
SNAKE13_URDF = REPO / "models" / "urdf" / "snake13_planar.urdf"

H = 1e-6  # central-difference step [rad]
FD_TOL = 1e-7  # central differences: error O(h^2 * |d3p|) + O(eps/h) ~ 1e-9 .. 1e-8


def _tip_pose(kin: Kinematics, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    kin.update(q)
    return kin.tip_position.copy(), kin.tip_rotation.copy()


def _fd_tip_jacobian(kin: Kinematics, q: np.ndarray) -> np.ndarray:
    """Central differences of the tip position and, via log3, of the tip rotation."""
    n = q.size
    jac = np.zeros((6, n))
    for j in range(n):
        dq = np.zeros(n)
        dq[j] = H
        p_plus, r_plus = _tip_pose(kin, q + dq)
        p_minus, r_minus = _tip_pose(kin, q - dq)
        jac[:3, j] = (p_plus - p_minus) / (2 * H)
        # R(q+h) R(q-h)^T = exp([omega] 2h) in the world frame.
        jac[3:, j] = pin.log3(r_plus @ r_minus.T) / (2 * H)
    return jac


@pytest.mark.parametrize("plane", ["xz", "3d"])
@pytest.mark.parametrize("seed", range(4))
def test_tip_jacobian_matches_finite_differences(make_random_snake, random_q, plane: str,
                                                 seed: int) -> None:
    rng = np.random.default_rng(1000 + seed + (0 if plane == "xz" else 100))
    robot = make_random_snake(rng, plane)
    kin = Kinematics(robot)
    for _ in range(3):
        q = random_q(rng, robot)
        kin.update(q)
        analytic = kin.tip_jacobian().copy()
        assert analytic.shape == (6, robot.nv)
        numeric = _fd_tip_jacobian(kin, q)
        np.testing.assert_allclose(analytic, numeric, atol=FD_TOL, rtol=0)


def test_planar_tip_jacobian_has_no_out_of_plane_rows(make_random_snake, random_q) -> None:
    rng = np.random.default_rng(7)
    robot = make_random_snake(rng, "xz")
    kin = Kinematics(robot)
    kin.update(random_q(rng, robot))
    jac = kin.tip_jacobian()
    # planar x-z snake: no y velocity, no rotation about x or z, omega_y = -sum of rates
    np.testing.assert_allclose(jac[[1, 3, 5]], 0.0, atol=1e-14)
    np.testing.assert_allclose(jac[4], -1.0, atol=1e-14)


def _joint_placement(kin: Kinematics, joint: int) -> tuple[np.ndarray, np.ndarray]:
    placement = kin.data.oMi[joint]  # oMi: joint frame in the world
    return np.array(placement.rotation), np.array(placement.translation)


@pytest.mark.parametrize("plane", ["xz", "3d"])
@pytest.mark.parametrize("seed", range(4))
def test_point_jacobians_match_finite_differences(make_random_snake, random_q, plane: str,
                                                  seed: int) -> None:
    rng = np.random.default_rng(2000 + seed + (0 if plane == "xz" else 100))
    robot = make_random_snake(rng, plane)
    kin = Kinematics(robot)
    segs = robot.segments
    q = random_q(rng, robot)
    kin.update(q)
    m = 8
    links = rng.integers(0, segs.count, m)
    t = rng.uniform(0.0, 1.0, m)
    # points on the axis, plus a random body-fixed offset (on the capsule's surface or beyond)
    points = (kin.segment_start[links] + t[:, None] * (kin.segment_end[links] - kin.segment_start[links])
              + rng.normal(0.0, 0.05, (m, 3)))
    analytic = kin.point_jacobians(points, links).copy()
    assert analytic.shape == (m, 3, robot.nv)

    # each point in its link's joint frame at q
    local = []
    for point, link in zip(points, links, strict=True):
        rot, trans = _joint_placement(kin, int(segs.joint_ids[link]))
        local.append(rot.T @ (point - trans))

    def world_points(qq: np.ndarray) -> np.ndarray:
        kin.update(qq)
        out = np.zeros((m, 3))
        for i, link in enumerate(links):
            rot, trans = _joint_placement(kin, int(segs.joint_ids[link]))
            out[i] = rot @ local[i] + trans
        return out

    np.testing.assert_allclose(world_points(q), points, atol=1e-12)
    numeric = np.zeros_like(analytic)
    for j in range(robot.nv):
        dq = np.zeros(robot.nv)
        dq[j] = H
        numeric[:, :, j] = (world_points(q + dq) - world_points(q - dq)) / (2 * H)
    np.testing.assert_allclose(analytic, numeric, atol=FD_TOL, rtol=0)
    # joints after a link do not move it
    for i, link in enumerate(links):
        np.testing.assert_array_equal(analytic[i][:, ~segs.support[link]], 0.0)


def test_point_jacobian_at_tip_equals_tip_jacobian(make_random_snake, random_q) -> None:
    rng = np.random.default_rng(3)
    robot = make_random_snake(rng, "3d")
    kin = Kinematics(robot)
    kin.update(random_q(rng, robot))
    last = robot.segments.count - 1
    jac = kin.point_jacobians(kin.tip_position[None], np.array([last]))[0]
    np.testing.assert_allclose(jac, kin.tip_jacobian()[:3], atol=1e-12)


def _planar_closed_form(lengths: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """SPEC §2: theta = cumsum q, x = sum L cos theta, z = sum L sin theta (y = 0)."""
    theta = np.cumsum(q)
    steps = np.column_stack([lengths * np.cos(theta), np.zeros_like(theta),
                             lengths * np.sin(theta)])
    ends = np.cumsum(steps, axis=0)
    starts = np.vstack([np.zeros(3), ends[:-1]])
    return starts, ends


@pytest.mark.parametrize("seed", range(5))
def test_planar_segments_match_closed_form(make_snake, seed: int) -> None:
    rng = np.random.default_rng(3000 + seed)
    n = int(rng.integers(3, 21))
    lengths = rng.uniform(0.1, 0.6, n)
    spec = SnakeSpec(joints=n, plane="xz", link_lengths=tuple(float(x) for x in lengths),
                     link_radius=0.01, limits=(None,) * n, name=f"closed{seed}")
    robot = make_snake(spec)
    kin = Kinematics(robot)
    for _ in range(3):
        q = rng.uniform(-np.pi, np.pi, n)
        kin.update(q)
        starts, ends = _planar_closed_form(lengths, q)
        np.testing.assert_allclose(kin.segment_start, starts, atol=1e-12)
        np.testing.assert_allclose(kin.segment_end, ends, atol=1e-12)
        np.testing.assert_allclose(kin.tip_position, ends[-1], atol=1e-12)
        heading = np.arctan2(kin.tip_rotation[2, 0], kin.tip_rotation[0, 0])
        total = np.sum(q)
        assert abs(np.angle(np.exp(1j * (heading - total)))) < 1e-12


def test_positive_angle_turns_x_toward_z(make_snake) -> None:
    """SPEC §2: zero configuration along +x; a positive angle turns the link toward +z."""
    spec = SnakeSpec(joints=2, plane="xz", link_lengths=(0.5, 0.5), link_radius=0.01,
                     limits=(None, None), name="two")
    kin = Kinematics(make_snake(spec))
    kin.update(np.zeros(2))
    np.testing.assert_allclose(kin.tip_position, [1.0, 0.0, 0.0], atol=1e-15)
    kin.update(np.array([np.pi / 2, 0.0]))
    np.testing.assert_allclose(kin.tip_position, [0.0, 0.0, 1.0], atol=1e-15)
    kin.update(np.array([0.0, 0.1]))
    assert kin.tip_position[2] > 0


@pytest.mark.parametrize("seed", range(3))
def test_3d_segments_form_a_chain_of_the_right_lengths(make_random_snake, random_q,
                                                       seed: int) -> None:
    rng = np.random.default_rng(4000 + seed)
    robot = make_random_snake(rng, "3d")
    kin = Kinematics(robot)
    kin.update(random_q(rng, robot))
    lengths = np.linalg.norm(robot.segments.end_local - robot.segments.start_local, axis=1)
    np.testing.assert_allclose(kin.segment_start[0], 0.0, atol=1e-15)
    np.testing.assert_allclose(kin.segment_start[1:], kin.segment_end[:-1], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(kin.segment_end - kin.segment_start, axis=1),
                               lengths, atol=1e-12)
    np.testing.assert_allclose(kin.tip_position, kin.segment_end[-1], atol=1e-12)


def test_update_copies_pinocchio_results(make_random_snake, random_q) -> None:
    """Values read after one update must not change when the next update runs."""
    rng = np.random.default_rng(5)
    robot = make_random_snake(rng, "3d")
    kin = Kinematics(robot)
    kin.update(random_q(rng, robot))
    tip, rot = kin.tip_position, kin.tip_rotation
    saved = tip.copy(), rot.copy()
    kin.update(random_q(rng, robot))
    np.testing.assert_array_equal(tip, saved[0])
    np.testing.assert_array_equal(rot, saved[1])


def test_torus_start_tip_is_below_the_entrance_gap() -> None:
    """SPEC §2: the torus start (Table 4.1) puts the tip at about (-0.89, 0.93), pointing up."""
    scenario = hk.load_scenario(TORUS_CONFIG)
    np.testing.assert_allclose(
        scenario.q0,
        -np.pi / np.array([1, 3, 3, 3.5, 4.5, 5, 5, 5, 5.5, 5.5, 5.5, 5.5, 7.5]), rtol=0, atol=1e-15)
    kin = Kinematics(RobotModel.from_urdf(SNAKE13_URDF))
    kin.update(scenario.q0)
    assert kin.tip_position[0] == pytest.approx(-0.89, abs=0.01)
    assert kin.tip_position[1] == 0.0
    assert kin.tip_position[2] == pytest.approx(0.93, abs=0.01)
    # pointing up, toward the gap centred at x = -0.925, z = 1.4
    assert kin.tip_rotation[2, 0] > 0.9
    lengths = np.full(13, 0.5)
    starts, ends = _planar_closed_form(lengths, scenario.q0)
    np.testing.assert_allclose(kin.segment_start, starts, atol=1e-12)
    np.testing.assert_allclose(kin.segment_end, ends, atol=1e-12)


@pytest.mark.parametrize("plane", ["xz", "3d"])
@pytest.mark.parametrize("joints", [1, 2, 7, 40])
def test_serial_chain_fk_matches_pinocchio(make_snake, plane: str, joints: int) -> None:
    """The batched prefix-product FK equals Pinocchio's joint placements (planar and scan paths)."""
    rng = np.random.default_rng(joints)
    spec = SnakeSpec(joints=joints, plane=plane,  # type: ignore[arg-type]
                     link_lengths=tuple(rng.uniform(0.1, 0.7, joints)), link_radius=0.01,
                     limits=(None,) * joints, base_rpy=(0.3, -0.2, 0.5))
    robot = make_snake(spec)
    assert SerialChainFK.applies_to(robot.model)
    chain = SerialChainFK(robot.model)
    assert chain.planar == (plane == "xz" or joints == 1)
    kin = Kinematics(robot)
    for _ in range(5):
        q = rng.uniform(-3.0, 3.0, joints)
        kin.update(q)
        expected = np.array([kin.data.oMi[j].homogeneous for j in range(1, joints + 1)])
        np.testing.assert_allclose(chain.update(q), expected, atol=1e-12)
        # the segments (the planar closed form or the scan) against Pinocchio's placements
        segs = robot.segments
        place = expected[segs.joint_ids - 1]
        for got, local in ((kin.segment_start, segs.start_local),
                           (kin.segment_end, segs.end_local)):
            want = np.einsum("lij,lj->li", place[:, :3, :3], local) + place[:, :3, 3]
            np.testing.assert_allclose(got, want, atol=1e-12)
        np.testing.assert_allclose(np.hstack(kin.segments_at(q)),
                                   np.hstack([kin.segment_start, kin.segment_end]), atol=0)


@pytest.mark.parametrize("plane", ["xz", "3d"])
@pytest.mark.parametrize("seed", range(3))
def test_compiled_tip_rows_equal_pinocchios_tip_jacobian(snake_cache, random_q, plane: str,
                                                         seed: int) -> None:
    """The compiled tick's tip rows (``_kernels.stack_rows``, from the joint Jacobians, the
    tip position and :attr:`Kinematics.tip_support`) against Pinocchio's
    ``getFrameJacobian(LOCAL_WORLD_ALIGNED)``, all six rows, for the tip at the end and for
    a tip frame partway along the chain (the joints beyond it must give zero columns); and
    the same to the last bit as :meth:`Kinematics.tip_jacobian`, which the tasks read."""
    from conftest import _random_spec

    from hyperik_pin._kernels import stack_rows

    rng = np.random.default_rng(4100 + seed + (0 if plane == "xz" else 50))
    spec = _random_spec(rng, plane, int(rng.integers(4, 15)))
    path = hk.snake_urdf_path(spec, cache_dir=snake_cache)
    middle = f"link_{spec.joints // 2}"
    for frame in ("tip", middle):
        robot = RobotModel.from_urdf(path, tip_frame=frame)
        kin = Kinematics(robot)
        n, links = robot.nv, robot.segments.count
        beyond = np.arange(n) >= spec.joints // 2
        assert kin.tip_support.tolist() == ([True] * n if frame == "tip" else (~beyond).tolist())
        for _ in range(3):
            kin.update(random_q(rng, robot))
            f, i = np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
            rows = stack_rows(i, i, np.zeros((0, links), dtype=np.int64), f, f,
                              np.zeros((0, links)), np.zeros(0), i, f, f, kin.joint_jacobian,
                              robot.segments.support, np.zeros(0), np.zeros(0), np.zeros(0),
                              1.0, 1.0, True, True, kin.tip_support, np.arange(6),
                              kin.tip_position, np.zeros(3), np.zeros(3), 1.0)[0]
            expected = pin.getFrameJacobian(robot.model, kin.data, robot.tip_frame_id,
                                            pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            # the same to rounding (the planar tip position is the planar kernel's)
            np.testing.assert_allclose(rows, expected, rtol=0, atol=1e-14)
            np.testing.assert_array_equal(rows, kin.tip_jacobian())
            if frame != "tip":
                assert np.all(rows[:, beyond] == 0.0) and np.any(rows[:, ~beyond] != 0.0)


@pytest.mark.parametrize("seed", range(4))
def test_planar_joint_jacobians_equal_pinocchios(make_random_snake, random_q, seed: int) -> None:
    """A planar chain's update forms the joint Jacobians in its compiled loop, without
    Pinocchio: they equal ``computeJointJacobians``' on a Data of our own, update after
    update, and ``Kinematics.data`` read afterwards is at the new q (formed when read)."""
    rng = np.random.default_rng(4300 + seed)
    robot = make_random_snake(rng, "xz")
    kin = Kinematics(robot)
    assert kin._planar is not None and kin._planar.tip_joint >= 0  # the planar path
    data = robot.model.createData()
    for _ in range(4):
        q = random_q(rng, robot)
        kin.update(q)
        jac = kin.joint_jacobian.copy()
        assert kin._data_stale  # Pinocchio did not run
        pin.computeJointJacobians(robot.model, data, q)
        np.testing.assert_allclose(jac, np.reshape(data.J, (6, robot.nv)), rtol=0, atol=1e-14)
        last = robot.model.njoints - 1
        np.testing.assert_allclose(kin.data.oMi[last].homogeneous, data.oMi[last].homogeneous,
                                   rtol=0, atol=1e-14)
        assert not kin._data_stale
        np.testing.assert_array_equal(kin.joint_jacobian, jac)  # the kernel's, kept


@pytest.mark.parametrize("plane", ["xz", "3d"])
@pytest.mark.parametrize("seed", range(3))
def test_advance_is_the_euler_step_then_update(make_random_snake, random_q, plane: str,
                                               seed: int) -> None:
    """``Kinematics.advance`` (one compiled call for a planar chain) lands where
    ``euler_step`` then ``update`` land, bit for bit: q, the segments, the tip, the joint
    Jacobians; steps past a limit are clipped as ``euler_step`` clips them, a NaN rate
    stays NaN, and each call hands out fresh arrays."""
    from hyperik_pin._kernels import euler_step

    rng = np.random.default_rng(4400 + seed)
    robot = make_random_snake(rng, plane)
    fused, plain = Kinematics(robot), Kinematics(robot)
    assert (fused._planar is not None and fused._planar.tip_joint >= 0) == (plane == "xz")
    kept = []
    for k in range(4):
        q = random_q(rng, robot)
        qdot = rng.normal(size=robot.nv)
        limited = np.flatnonzero(np.isfinite(robot.upper) & (robot.upper < 10.0))
        past = limited[k % len(limited)]
        qdot[past] = (robot.upper[past] - q[past]) / 0.01 + 5.0  # lands past the limit
        if k == 3:
            qdot[(past + 1) % robot.nv] = np.nan
        q_next = fused.advance(q, qdot, 0.01, robot.lower, robot.upper)
        expected = euler_step(q, qdot, 0.01, robot.lower, robot.upper)
        plain.update(expected)
        np.testing.assert_array_equal(q_next, expected)
        assert fused.q is q_next
        assert q_next[past] == robot.upper[past]
        assert np.isnan(q_next).sum() == (k == 3)
        for name in ("segment_start", "segment_end", "tip_position", "joint_jacobian"):
            np.testing.assert_array_equal(getattr(fused, name), getattr(plain, name))
        np.testing.assert_array_equal(fused.tip_jacobian(), plain.tip_jacobian())
        np.testing.assert_array_equal(fused.tip_rotation, plain.tip_rotation)
        last = robot.model.njoints - 1
        np.testing.assert_array_equal(fused.data.oMi[last].homogeneous,
                                      plain.data.oMi[last].homogeneous)
        kept.append((q_next, fused.segment_start, fused.tip_position))
    for (qa, sa, ta), (qb, sb, tb) in itertools.pairwise(kept):
        assert not (np.shares_memory(qa, qb) or np.shares_memory(sa, sb)
                    or np.shares_memory(ta, tb))
    for longer in ("q", "qdot"):  # the planar kernel writes a block of nv entries
        arrays = {"q": np.zeros(robot.nv), "qdot": np.zeros(robot.nv)}
        arrays[longer] = np.zeros(robot.nv + 1)
        with pytest.raises(ValueError, match="must have one length"):
            fused.advance(arrays["q"], arrays["qdot"], 0.01, robot.lower, robot.upper)


def _pinocchio_segments(robot: RobotModel, data: object, q: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray]:
    """The segments (starts, ends) at ``q`` from Pinocchio's joint placements (``data``'s
    state is moved to ``q``)."""
    pin.forwardKinematics(robot.model, data, q)
    segs = robot.segments
    place = np.array([data.oMi[int(j)].homogeneous for j in segs.joint_ids])  # type: ignore[attr-defined]
    return tuple(np.einsum("lij,lj->li", place[:, :3, :3], local) + place[:, :3, 3]
                 for local in (segs.start_local, segs.end_local))  # type: ignore[return-value]


@pytest.mark.parametrize("plane", ["xz", "3d"])
def test_pinocchio_data_is_made_only_when_needed(make_random_snake, random_q, plane: str) -> None:
    """A ``Data`` holds tensors of nv³ entries (0.36 s and 266 MB at 200 joints, 4 GB at
    500): a serial chain's kinematics, planar or not, never make one for what a tick reads
    (update, advance, the joint Jacobians, the tip's position and rotation, the segments'
    placements, segments_at), and those agree with Pinocchio's; reading
    :attr:`Kinematics.data` makes one, once, at the current q. A model the chain does not
    cover makes one for the ticks and a second for :meth:`Kinematics.segments_at`, which
    then keeps the object's state as it was."""
    rng = np.random.default_rng(9)
    robot = make_random_snake(rng, plane, 5)
    assert SerialChainFK.applies_to(robot.model)
    kin, made = pinocchio_data_made(lambda: Kinematics(robot))
    assert made == 0 and isinstance(kin, Kinematics) and kin._probe_data is None
    data = robot.model.createData()
    tip = robot.tip_frame_id

    def ticks() -> None:
        for _ in range(3):
            q = random_q(rng, robot)
            kin.update(q)
            kin.advance(q, rng.normal(size=robot.nv), 0.01, robot.lower, robot.upper)
            pin.computeJointJacobians(robot.model, data, kin.q)
            pin.updateFramePlacements(robot.model, data)
            np.testing.assert_allclose(kin.joint_jacobian, np.reshape(data.J, (6, robot.nv)),
                                       rtol=0, atol=1e-13)
            np.testing.assert_allclose(kin.tip_position, data.oMf[tip].translation, rtol=0,
                                       atol=1e-14)
            np.testing.assert_allclose(kin.tip_rotation, data.oMf[tip].rotation, rtol=0,
                                       atol=1e-14)
            placements = kin.segment_placements()
            expected = [data.oMi[int(j)].homogeneous for j in robot.segments.joint_ids]
            np.testing.assert_allclose(placements, expected, rtol=0, atol=1e-14)
            probe = random_q(rng, robot)  # segments_at: at its q, the state left at kin.q
            state = kin.segment_start.copy(), kin.segment_end.copy(), kin.tip_position.copy()
            got = kin.segments_at(probe)
            np.testing.assert_allclose(np.hstack(got), np.hstack(_pinocchio_segments(
                robot, data, probe)), rtol=0, atol=1e-14)
            for now, then in zip((kin.segment_start, kin.segment_end, kin.tip_position), state,
                                 strict=True):
                np.testing.assert_array_equal(now, then)

    assert pinocchio_data_made(ticks)[1] == 0
    assert pinocchio_data_made(lambda: kin.data)[1] == 1
    pin.forwardKinematics(robot.model, data, kin.q)
    np.testing.assert_allclose(kin.data.oMi[robot.nv].homogeneous,
                               data.oMi[robot.nv].homogeneous, rtol=0, atol=1e-14)  # at kin.q
    assert pinocchio_data_made(lambda: (kin.update(random_q(rng, robot)), kin.data))[1] == 0
    arm = RobotModel.from_example_robot_data("panda", "panda_hand")
    assert not SerialChainFK.applies_to(arm.model)
    panda, made = pinocchio_data_made(lambda: Kinematics(arm))
    assert made == 1 and isinstance(panda, Kinematics)  # the probe
    assert pinocchio_data_made(lambda: panda.update(random_q(rng, arm)))[1] == 1
    kin = Kinematics(arm)
    q0, q1 = random_q(rng, arm), random_q(rng, arm)
    kin.update(q0)
    before = kin.segment_start.copy(), kin.segment_end.copy(), kin.tip_position.copy()
    probed = kin.segments_at(q1)
    for now, then in zip((kin.segment_start, kin.segment_end, kin.tip_position), before,
                         strict=True):
        np.testing.assert_array_equal(now, then)
    kin.update(q1)
    np.testing.assert_allclose(np.hstack(probed), np.hstack([kin.segment_start,
                                                             kin.segment_end]), atol=1e-15)


def test_a_serial_arm_of_example_robot_data_takes_the_chain_and_matches_pinocchio(
        random_q) -> None:
    """UR5 (frame-aligned axes, rotated joint placements, a tool frame off its last joint)
    is a serial chain that is not planar: its ticks take the compiled chain, without a
    Pinocchio ``Data``, and give Pinocchio's joint Jacobians, tip position and rotation."""
    arm = RobotModel.from_example_robot_data("ur5", "tool0")
    kin = Kinematics(arm)
    assert kin._spatial is not None and kin._planar is None
    data = arm.model.createData()
    rng = np.random.default_rng(11)

    def ticks() -> None:
        for _ in range(5):
            q = random_q(rng, arm)
            kin.update(q)
            pin.computeJointJacobians(arm.model, data, q)
            pin.updateFramePlacements(arm.model, data)
            np.testing.assert_allclose(kin.joint_jacobian, data.J, rtol=0, atol=1e-14)
            placement = data.oMf[arm.tip_frame_id]
            np.testing.assert_allclose(kin.tip_position, placement.translation, rtol=0,
                                       atol=1e-14)
            np.testing.assert_allclose(kin.tip_rotation, placement.rotation, rtol=0,
                                       atol=1e-14)

    assert pinocchio_data_made(ticks)[1] == 0


def test_chain_kinematics_on_arbitrary_axes_and_placements() -> None:
    """``ChainKinematics`` on hand-built chains that no template makes: every joint type
    the chain takes (RX, RY, RZ, unaligned axes of random direction), random joint
    placements, segments on random joints, the tip frame on an inner joint. Segments, tip
    frame, joint Jacobians and :meth:`ChainKinematics.step_with_tip` against Pinocchio."""
    from hyperik_pin._kernels import euler_step
    from hyperik_pin.kinematics import ChainKinematics
    from hyperik_pin.testing import random_rotation

    rng = np.random.default_rng(12)
    for n in (1, 2, 6, 25):
        model = pin.Model()
        parent = 0
        for k in range(n):
            kind = int(rng.integers(4)) if k else 0  # an RX joint in every chain
            axis = rng.normal(size=3)
            joint = ([pin.JointModelRX(), pin.JointModelRY(), pin.JointModelRZ()][kind]
                     if kind < 3 else pin.JointModelRevoluteUnaligned(axis / np.linalg.norm(axis)))
            placement = pin.SE3(random_rotation(rng), rng.normal(size=3) * 0.3)
            parent = model.addJoint(parent, joint, placement, f"j{k}")
        tip_joint = int(rng.integers(n))  # 0-based
        tip = pin.SE3(random_rotation(rng), rng.normal(size=3) * 0.2)
        model.addFrame(pin.Frame("tip", tip_joint + 1, tip, pin.FrameType.OP_FRAME))
        assert SerialChainFK.applies_to(model)
        seg_index = np.concatenate([[-1], rng.integers(n, size=2 * n)])  # one on the world
        start_local, end_local = rng.normal(size=(2, seg_index.size, 3)) * 0.2
        kin = ChainKinematics(SerialChainFK(model), seg_index, start_local, end_local,
                              tip_joint, tip.homogeneous)
        data = model.createData()
        for _ in range(3):
            q = rng.uniform(-np.pi, np.pi, n)
            jacobian = np.zeros((6, n), order="F")
            starts, ends, position, rotation = kin.with_tip(q, jacobian)
            pin.computeJointJacobians(model, data, q)
            pin.updateFramePlacements(model, data)
            place = np.array([np.eye(4)] + [data.oMi[j].homogeneous for j in range(1, n + 1)])
            frames = place[seg_index + 1]
            for got, local in ((starts, start_local), (ends, end_local)):
                want = np.einsum("lij,lj->li", frames[:, :3, :3], local) + frames[:, :3, 3]
                np.testing.assert_allclose(got, want, rtol=0, atol=1e-13)
            np.testing.assert_allclose(np.hstack(kin(q)), np.hstack([starts, ends]), rtol=0,
                                       atol=0)
            frame = data.oMf[model.getFrameId("tip")]
            np.testing.assert_allclose(position, frame.translation, rtol=0, atol=1e-13)
            np.testing.assert_allclose(rotation, frame.rotation, rtol=0, atol=1e-13)
            np.testing.assert_allclose(jacobian, np.reshape(data.J, (6, n)), rtol=0, atol=1e-13)
            qdot = rng.normal(size=n)
            low, high = np.full(n, -np.inf), np.full(n, np.inf)
            stepped = np.zeros((6, n), order="F")
            q_next, *moved = kin.step_with_tip(q, qdot, 0.01, low, high, stepped)
            np.testing.assert_array_equal(q_next, euler_step(q, qdot, 0.01, low, high))
            again = np.zeros((6, n), order="F")
            for one, other in zip(moved, kin.with_tip(q_next, again), strict=True):
                np.testing.assert_array_equal(one, other)
            np.testing.assert_array_equal(stepped, again)


@pytest.mark.parametrize("plane", ["xz", "3d"])
def test_a_link_on_the_base_stays_where_the_base_is(tmp_path: Path, plane: str) -> None:
    """A collision cylinder on the base link is a segment of Pinocchio's joint 0, fixed to
    the world: every path (update, advance, segments_at, segment_placements, planar and
    spatial) puts it where Pinocchio's ``oMi[0]`` does, not on the last joint (an index of
    -1 read from the end)."""
    import re

    spec = SnakeSpec.uniform(4, 0.3, (None, 1.0, 1.0, 1.0), plane=plane,  # type: ignore[arg-type]
                             name=f"based_{plane}")
    text = render_snake_urdf(spec)
    base = ('<link name="base_link">\n    <collision>\n      <origin xyz="0 0 -0.1" '
            'rpy="0 0 0"/>\n      <geometry>\n        <cylinder radius="0.02" length="0.2"/>'
            '\n      </geometry>\n    </collision>\n  </link>')
    text, count = re.subn(r'<link name="base_link"\s*/>', base, text)
    assert count == 1
    path = tmp_path / "based.urdf"
    path.write_text(text)
    robot = RobotModel.from_urdf(path)
    segs = robot.segments
    assert 0 in segs.joint_ids and segs.count == 5
    world = int(np.flatnonzero(segs.joint_ids == 0)[0])
    kin = Kinematics(robot)
    data = robot.model.createData()
    rng = np.random.default_rng(5)
    q = rng.uniform(-1.0, 1.0, robot.nv)
    for _ in range(2):
        kin.update(q)
        want = _pinocchio_segments(robot, data, q)
        np.testing.assert_allclose(np.hstack([kin.segment_start, kin.segment_end]),
                                   np.hstack(want), rtol=0, atol=1e-14)
        np.testing.assert_allclose(kin.segment_start[world], segs.start_local[world], atol=0)
        np.testing.assert_allclose(kin.segment_placements()[world], np.eye(4), atol=0)
        probe = rng.uniform(-1.0, 1.0, robot.nv)
        np.testing.assert_allclose(np.hstack(kin.segments_at(probe)),
                                   np.hstack(_pinocchio_segments(robot, data, probe)),
                                   rtol=0, atol=1e-14)
        q = kin.advance(q, rng.normal(size=robot.nv), 0.01, robot.lower, robot.upper)
