"""Kinematics of one tick, computed once and shared by every task.

Pinocchio's ``computeJointJacobians`` runs forward kinematics and fills the world-frame
joint Jacobians in one call; everything else (tip Jacobian, link segments, the
Jacobian of any point on any link) is derived from it without recomputing.
"""

from __future__ import annotations

import numpy as np

from .model import RobotModel
from .stack import FloatArray


def skew_batch(v: FloatArray) -> FloatArray:
    """Skew-symmetric matrices of vectors, shape (m, 3) -> (m, 3, 3)."""
    out = np.zeros((v.shape[0], 3, 3))
    out[:, 0, 1], out[:, 0, 2] = -v[:, 2], v[:, 1]
    out[:, 1, 0], out[:, 1, 2] = v[:, 2], -v[:, 0]
    out[:, 2, 0], out[:, 2, 1] = -v[:, 1], v[:, 0]
    return out


class Kinematics:
    """Kinematic quantities at one configuration.

    Call :meth:`update` once per tick; then read :attr:`tip_position`,
    :attr:`tip_rotation`, :meth:`tip_jacobian`, :attr:`segment_start` /
    :attr:`segment_end` and :meth:`point_jacobians`.
    """

    def __init__(self, robot: RobotModel) -> None:
        import pinocchio as pin

        self._pin = pin
        self.robot = robot
        self.data = robot.model.createData()
        segs = robot.segments
        self._seg_joints = [int(j) for j in segs.joint_ids]
        self.q: FloatArray = np.zeros(robot.nv)
        self.segment_start: FloatArray = np.zeros((segs.count, 3))
        self.segment_end: FloatArray = np.zeros((segs.count, 3))
        self.tip_position: FloatArray = np.zeros(3)
        self.tip_rotation: FloatArray = np.eye(3)
        self._tip_jacobian: FloatArray = np.zeros((6, robot.nv))
        self._rotations = np.zeros((segs.count, 3, 3))
        self._translations = np.zeros((segs.count, 3))

    def update(self, q: FloatArray) -> None:
        """Forward kinematics and all joint Jacobians at ``q`` [rad], shape (nv,)."""
        pin = self._pin
        model, data = self.robot.model, self.data
        self.q = np.array(q, dtype=float)
        pin.computeJointJacobians(model, data, self.q)
        pin.updateFramePlacement(model, data, self.robot.tip_frame_id)
        # oMf: placement of the tip frame in the world (copied: Pinocchio returns references).
        tip = data.oMf[self.robot.tip_frame_id]
        self.tip_position = np.array(tip.translation)
        self.tip_rotation = np.array(tip.rotation)
        self._tip_jacobian = pin.getFrameJacobian(
            model, data, self.robot.tip_frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        for row, joint in enumerate(self._seg_joints):
            placement = data.oMi[joint]  # oMi: joint frame in the world
            self._rotations[row] = placement.rotation
            self._translations[row] = placement.translation
        segs = self.robot.segments
        self.segment_start = (np.einsum("lij,lj->li", self._rotations, segs.start_local)
                              + self._translations)
        self.segment_end = (np.einsum("lij,lj->li", self._rotations, segs.end_local)
                            + self._translations)

    def tip_jacobian(self) -> FloatArray:
        """Tip Jacobian in the world-aligned tip frame, [v; omega], shape (6, nv)."""
        return self._tip_jacobian

    def point_jacobians(self, points: FloatArray, links: np.ndarray) -> FloatArray:
        r"""Linear Jacobians of points fixed to links, thesis (3.7).

        For a point :math:`p` on link :math:`l`, column :math:`j` of the world-frame
        joint Jacobian gives :math:`v_p = v_j + \omega_j \times p` for joints that
        support the link, zero otherwise.

        Args:
            points: World positions [m], shape (m, 3).
            links: Link (segment) index of each point, shape (m,).

        Returns:
            Jacobians, shape (m, 3, nv).
        """
        jac = self.data.J  # (6, nv), world frame: [v at world origin; omega]
        lin, ang = jac[:3], jac[3:]
        # v_p = v_o - p x omega = lin - skew(p) @ ang
        out = lin[None] - np.einsum("mij,jn->min", skew_batch(points), ang)
        out *= self.robot.segments.support[links][:, None, :]
        return out
