"""Kinematics of one tick, computed once and shared by every task.

Pinocchio's ``computeJointJacobians`` runs forward kinematics and fills the world-frame
joint Jacobians in one call; everything else (tip Jacobian, link segments, the
Jacobian of any point on any link) is derived from it without recomputing. A serial
chain of revolute joints gets its segments, tip frame and joint Jacobians from one
compiled loop instead (:class:`PlanarSegments` for a planar chain, :class:`ChainKinematics`
for any other), the same as Pinocchio's to rounding (tested), and Pinocchio's ``Data`` is
made and formed only when read: its tensors grow as nv³ (4 GB at 500 joints).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ._kernels import (
    chain_kinematics,
    chain_segments,
    chain_step,
    euler_step,
    planar_kinematics,
    planar_segments,
    planar_step,
    tip_jacobian,
)
from ._kernels import reduced_jacobians as _reduced_jacobians
from ._records import ArrayBlocks
from .model import RobotModel
from .stack import FloatArray


def skew_batch(v: FloatArray) -> FloatArray:
    """Skew-symmetric matrices of vectors, shape (m, 3) -> (m, 3, 3)."""
    out = np.zeros((v.shape[0], 3, 3))
    out[:, 0, 1], out[:, 0, 2] = -v[:, 2], v[:, 1]
    out[:, 1, 0], out[:, 1, 2] = v[:, 2], -v[:, 0]
    out[:, 2, 0], out[:, 2, 1] = -v[:, 1], v[:, 0]
    return out


#: The axis of each of Pinocchio's revolute joint models about a frame axis.
_FRAME_AXES = {"JointModelRX": (1.0, 0.0, 0.0), "JointModelRY": (0.0, 1.0, 0.0),
               "JointModelRZ": (0.0, 0.0, 1.0)}


def revolute_axis(joint: Any) -> FloatArray:
    """The axis (3,) of a Pinocchio revolute joint model in its own frame, as its motion
    subspace has it (the angular part of ``S``): a frame axis, or an unaligned joint's
    stored axis. ValueError for any other joint model."""
    name = joint.shortname()
    if name in _FRAME_AXES:
        return np.array(_FRAME_AXES[name])
    if name == "JointModelRevoluteUnaligned":
        return np.array(joint.extract().axis, dtype=float)
    raise ValueError(f"{name} is not a revolute joint about one axis")


class SerialChainFK:
    r"""All joint placements of a serial chain of revolute joints in :math:`O(\log n)` numpy calls.

    Pinocchio computes every joint placement in ``computeJointJacobians``, but reading
    them back costs a Python call per joint (about 5 µs each). For a serial chain,
    :math:`{}^oM_k = {}^oM_{k-1}\,P_k\,\exp(\hat a_k q_k)` is a prefix product, computed
    here as a parallel (Hillis-Steele) scan over batched 4x4 products, with Rodrigues'
    formula for every joint at once. Checked against Pinocchio in the tests.
    """

    def __init__(self, model: object) -> None:
        """Reads the joints' placements and axes from ``model`` itself: no Pinocchio
        ``Data`` (one holds tensors of nv³ entries, 0.36 s to make at 200 joints and 4 GB
        at 500, with Pinocchio 4.1)."""
        m = model
        n = m.njoints - 1  # type: ignore[attr-defined]
        self.placement = np.zeros((n, 4, 4))
        #: Each joint's axis in its own frame, shape (n, 3).
        self.axes = np.zeros((n, 3))
        for j in range(1, n + 1):
            self.placement[j - 1] = m.jointPlacements[j].homogeneous  # type: ignore[attr-defined]
            self.axes[j - 1] = revolute_axis(m.joints[j])  # type: ignore[attr-defined]
        self.skew = skew_batch(self.axes)
        self.skew2 = self.skew @ self.skew
        self.transforms = np.zeros((n, 4, 4))
        # Planar chains (one axis for all joints, placements after the first pure
        # translations): every rotation is R_1 exp(K theta_k), theta = cumsum(q), and the
        # positions are a cumulative sum: O(1) numpy calls.
        same_axis = bool(np.allclose(self.skew, self.skew[:1], atol=1e-12))
        straight = bool(np.allclose(self.placement[1:, :3, :3], np.eye(3), atol=1e-12))
        self.planar = same_axis and straight

    def _rotations(self, angles: FloatArray) -> FloatArray:
        s, c = np.sin(angles)[:, None, None], np.cos(angles)[:, None, None]
        return np.eye(3) + s * self.skew + (1.0 - c) * self.skew2

    @staticmethod
    def applies_to(model: object) -> bool:
        """True for a chain 1 -> 2 -> ... of one-dof revolute joints (no prismatic, no tree)."""
        m = model
        for j in range(1, m.njoints):  # type: ignore[attr-defined]
            joint = m.joints[j]  # type: ignore[attr-defined]
            name = joint.shortname()
            revolute = name in _FRAME_AXES or name == "JointModelRevoluteUnaligned"
            if not (revolute and joint.nv == 1
                    and joint.idx_v == j - 1 and m.parents[j] == j - 1):  # type: ignore[attr-defined]
                return False
        return m.njoints > 1  # type: ignore[attr-defined]

    def update(self, q: FloatArray) -> FloatArray:
        """World placements of every joint, shape (n, 4, 4)."""
        if self.planar:
            out = np.zeros_like(self.placement)
            out[:, 3, 3] = 1.0
            rot = self.placement[0, :3, :3] @ self._rotations(np.cumsum(q))  # (n, 3, 3)
            out[:, :3, :3] = rot
            # p_k = p_{k-1} + R_{k-1} t_k, with p_1 = t_1
            steps = (rot[:-1] @ self.placement[1:, :3, 3, None])[:, :, 0]
            out[0, :3, 3] = self.placement[0, :3, 3]
            out[1:, :3, 3] = self.placement[0, :3, 3] + np.cumsum(steps, axis=0)
            self.transforms = out
            return out
        local = self.placement.copy()
        local[:, :3, :3] = self.placement[:, :3, :3] @ self._rotations(q)
        out = local
        offset = 1
        n = q.shape[0]
        while offset < n:
            nxt = out.copy()
            nxt[offset:] = out[:-offset] @ out[offset:]
            out = nxt
            offset *= 2
        self.transforms = out
        return out


class PlanarSegments:
    r"""Link segments of a planar serial chain straight from the joint angles.

    For a chain whose joints share one axis :math:`K` (:attr:`SerialChainFK.planar`),
    :math:`R_k = R_1 (I + \sin\theta_k K + (1 - \cos\theta_k) K^2)` with
    :math:`\theta = \mathrm{cumsum}(q)`, so every rotated vector :math:`R_k x` is
    :math:`R_1 x + \sin\theta_k\,R_1 K x + (1 - \cos\theta_k) R_1 K^2 x`: the three
    vectors are fixed, computed here once for the joint offsets and the segment end
    points. A tick is then one compiled loop over the joints and the segments.
    """

    def __init__(self, chain: SerialChainFK, seg_index: np.ndarray, start_local: FloatArray,
                 end_local: FloatArray, tip_joint: int = -1,
                 tip_placement: FloatArray | None = None) -> None:
        """``tip_placement``: the tip frame's (4, 4) in joint ``tip_joint`` (0-based)."""
        r1 = chain.placement[0, :3, :3]
        maps = np.stack([r1, r1 @ chain.skew[0], r1 @ chain.skew2[0]])  # (3, 3, 3)
        self.base = chain.placement[0, :3, 3].copy()
        self.steps = np.ascontiguousarray(np.einsum("bij,kj->bki", maps, chain.placement[1:, :3, 3]))
        self.starts = np.ascontiguousarray(np.einsum("bij,lj->bli", maps, start_local))
        self.ends = np.ascontiguousarray(np.einsum("bij,lj->bli", maps, end_local))
        self.seg_index = np.ascontiguousarray(seg_index, dtype=np.int64)
        fixed = self.seg_index < 0  # on Pinocchio's joint 0: the end points in the world
        for vectors, local in ((self.starts, start_local), (self.ends, end_local)):
            vectors[:, fixed] = 0.0
            vectors[0, fixed] = np.asarray(local, dtype=float)[fixed]
        #: The tip: its joint (0-based, -1: none), its point's three vectors (3, 3) and
        #: its rotation's three matrices (3, 3, 3).
        self.tip_joint = int(tip_joint)
        tip = np.eye(4) if tip_placement is None else np.asarray(tip_placement, dtype=float)
        self.tip = np.ascontiguousarray(np.einsum("bij,j->bi", maps, tip[:3, 3]))
        self.tip_rotation_maps = maps @ tip[:3, :3]
        #: The joints' common axis in the world (3,): the first joint's, R_1 a.
        self.axis = r1 @ chain.axes[0]
        n_seg = self.seg_index.shape[0]
        self._outputs = ArrayBlocks((((n_seg, 3), np.float64), ((n_seg, 3), np.float64),
                                     ((3,), np.float64)))
        self._step_outputs = ArrayBlocks((((self.steps.shape[1] + 1,), np.float64),
                                          *self._outputs.shapes))

    def __call__(self, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(starts, ends) of every segment, shapes (L, 3), at ``q`` (compiled)."""
        return planar_segments(q, self.base, self.steps, self.starts, self.ends, self.seg_index)

    def with_tip(self, q: FloatArray, jacobian: FloatArray
                 ) -> tuple[FloatArray, FloatArray, FloatArray, None]:
        """(starts, ends, tip position (3,), None: the tip's rotation is
        :meth:`tip_rotation`, when read) at ``q`` [m], and the world-frame joint Jacobians
        into ``jacobian`` (6, n), in one compiled call (:meth:`ChainKinematics.with_tip`'s
        outputs)."""
        starts, ends, tip = self._outputs.take()
        planar_kinematics(q, self.base, self.steps, self.starts, self.ends, self.seg_index,
                          self.tip, self.tip_joint, self.axis, starts, ends, tip, jacobian)
        return starts, ends, tip, None

    def step_with_tip(self, q: FloatArray, qdot: FloatArray, dt: float, lower: FloatArray,
                      upper: FloatArray, jacobian: FloatArray
                      ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, None]:
        """(q_next, starts, ends, tip position, None) of :meth:`with_tip` at the Euler step
        ``q_next = euler_step(q, qdot, dt, lower, upper)``, in one compiled call."""
        q_next, starts, ends, tip = self._step_outputs.take()
        planar_step(q, qdot, dt, lower, upper, self.base, self.steps, self.starts, self.ends,
                    self.seg_index, self.tip, self.tip_joint, self.axis, q_next, starts, ends,
                    tip, jacobian)
        return q_next, starts, ends, tip, None

    def tip_rotation(self, q: FloatArray) -> FloatArray:
        r"""The tip frame's rotation (3, 3) at ``q``:
        :math:`R_1 (I + \sin\theta_k K + (1 - \cos\theta_k) K^2) R_f` with
        :math:`\theta = \mathrm{cumsum}(q)`, k the tip's joint and :math:`R_f` the frame's
        rotation in it."""
        theta = float(np.cumsum(q[:self.tip_joint + 1])[-1])  # as the kernel sums them
        maps = self.tip_rotation_maps
        return maps[0] + math.sin(theta) * maps[1] + (1.0 - math.cos(theta)) * maps[2]


class ChainKinematics:
    """Link segments, the tip frame and the joint Jacobians of any serial chain of revolute
    joints (:class:`SerialChainFK`'s) in one compiled loop over the joints
    (:func:`hyperik_pin._kernels.chain_kinematics`): the chains that are not planar
    (:class:`PlanarSegments` takes those). No Pinocchio ``Data``."""

    def __init__(self, chain: SerialChainFK, seg_index: np.ndarray, start_local: FloatArray,
                 end_local: FloatArray, tip_joint: int, tip_placement: FloatArray) -> None:
        """``tip_placement``: the tip frame's (4, 4) in joint ``tip_joint`` (0-based)."""
        self.rotations = np.ascontiguousarray(chain.placement[:, :3, :3])
        self.translations = np.ascontiguousarray(chain.placement[:, :3, 3])
        self.axes = np.ascontiguousarray(chain.axes)
        self.start_local = np.ascontiguousarray(start_local, dtype=float)
        self.end_local = np.ascontiguousarray(end_local, dtype=float)
        self.seg_index = np.ascontiguousarray(seg_index, dtype=np.int64)
        self.tip_joint = int(tip_joint)
        self.tip_local = np.ascontiguousarray(tip_placement[:3, 3], dtype=float)
        self.tip_rotation_local = np.ascontiguousarray(tip_placement[:3, :3], dtype=float)
        n_seg = self.seg_index.shape[0]
        self._outputs = ArrayBlocks((((n_seg, 3), np.float64), ((n_seg, 3), np.float64),
                                     ((3,), np.float64), ((3, 3), np.float64)))
        self._step_outputs = ArrayBlocks((((self.axes.shape[0],), np.float64),
                                          *self._outputs.shapes))

    def __call__(self, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(starts, ends) of every segment, shapes (L, 3), at ``q`` (compiled)."""
        return chain_segments(q, self.rotations, self.translations, self.axes,
                              self.start_local, self.end_local, self.seg_index)

    def with_tip(self, q: FloatArray, jacobian: FloatArray
                 ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """(starts, ends, tip position (3,), tip rotation (3, 3)) at ``q``, and the
        world-frame joint Jacobians into ``jacobian`` (6, n), in one compiled call."""
        starts, ends, tip, rotation = self._outputs.take()
        chain_kinematics(q, self.rotations, self.translations, self.axes, self.start_local,
                         self.end_local, self.seg_index, self.tip_local,
                         self.tip_rotation_local, self.tip_joint, starts, ends, tip, rotation,
                         jacobian)
        return starts, ends, tip, rotation

    def step_with_tip(self, q: FloatArray, qdot: FloatArray, dt: float, lower: FloatArray,
                      upper: FloatArray, jacobian: FloatArray
                      ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        """(q_next, starts, ends, tip position, tip rotation) of :meth:`with_tip` at the
        Euler step ``q_next = euler_step(q, qdot, dt, lower, upper)``, in one compiled
        call."""
        q_next, starts, ends, tip, rotation = self._step_outputs.take()
        chain_step(q, qdot, dt, lower, upper, self.rotations, self.translations, self.axes,
                   self.start_local, self.end_local, self.seg_index, self.tip_local,
                   self.tip_rotation_local, self.tip_joint, q_next, starts, ends, tip, rotation,
                   jacobian)
        return q_next, starts, ends, tip, rotation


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
        # Pinocchio's Data, made when first needed (data): its size and making grow as nv³
        # (0.36 s and 266 MB resident at 200 joints, about 4 GB at 500), and a serial
        # chain's ticks (planar or spatial, its tip on one of its joints) never read it
        self._data: Any = None
        self._data_stale = False  # a planar update leaves Pinocchio's data for when it is read
        segs = robot.segments
        self._seg_joints = [int(j) for j in segs.joint_ids]
        self.q: FloatArray = np.zeros(robot.nv)
        self.segment_start: FloatArray = np.zeros((segs.count, 3))
        self.segment_end: FloatArray = np.zeros((segs.count, 3))
        self.tip_position: FloatArray = np.zeros(3)
        self._tip_rotation: FloatArray = np.eye(3)
        self._tip_jacobian: FloatArray | None = np.zeros((6, robot.nv))
        self.joint_jacobian: FloatArray = np.zeros((6, robot.nv))
        # data.J: Pinocchio's joint Jacobians, one view of the same memory for good (made
        # with the data)
        self._joint_jacobian_view: FloatArray | None = None
        # the chain kernels' joint Jacobians (the same layout), written by every update
        self._chain_jacobian = np.zeros((6, robot.nv), order="F")
        self._rotations = np.zeros((segs.count, 3, 3))
        self._translations = np.zeros((segs.count, 3))
        self._chain = (SerialChainFK(robot.model)
                       if SerialChainFK.applies_to(robot.model) else None)
        # segments_at's second Data (this object's state stays at self.q), for the models
        # that the chain's own forward kinematics do not cover
        self._probe_data = robot.model.createData() if self._chain is None else None
        self._seg_index = np.array(self._seg_joints, dtype=int) - 1
        self._planar: PlanarSegments | None = None
        self._spatial: ChainKinematics | None = None
        # the tip rides on its joint: its position comes with the segments when that joint
        # is one of the chain's (in a serial chain, joint id k is joint k - 1)
        frame = robot.model.frames[robot.tip_frame_id]
        tip_joint = int(frame.parentJoint) - 1
        if self._chain is not None and self._chain.planar:
            self._planar = PlanarSegments(self._chain, self._seg_index, segs.start_local,
                                          segs.end_local, tip_joint,
                                          frame.placement.homogeneous)
        elif self._chain is not None and tip_joint >= 0:
            self._spatial = ChainKinematics(self._chain, self._seg_index, segs.start_local,
                                            segs.end_local, tip_joint,
                                            frame.placement.homogeneous)
        #: The compiled kinematics every update takes, tip included (None: Pinocchio's).
        self._fast = (self._planar if self._planar is not None and tip_joint >= 0
                      else self._spatial)
        self._rotation_stale = False
        #: The joints that move the tip, shape (nv,) (the compiled tick forms the tip's
        #: Jacobian rows from :attr:`joint_jacobian` with it).
        self.tip_support = robot.joint_support(int(frame.parentJoint))

    def update(self, q: FloatArray, *, copy: bool = True) -> None:
        """Forward kinematics and all joint Jacobians at ``q`` [rad], shape (nv,).
        ``copy=False`` keeps ``q`` itself as :attr:`q` (a float64 array the caller will not
        change)."""
        self.q = np.array(q, dtype=float) if copy else q
        self._tip_jacobian = None  # formed when read (tip_jacobian)
        # world-frame joint Jacobians, [v at the world origin; omega], (6, nv), valid until
        # the next update: the planar kernel's, or a view of Pinocchio's data
        if self._fast is not None:  # Pinocchio's data only when read (data)
            (self.segment_start, self.segment_end, self.tip_position,
             rotation) = self._fast.with_tip(self.q, self._chain_jacobian)
            self._took_fast(rotation)
            return
        data = self._made_data()
        self._pin.computeJointJacobians(self.robot.model, data, self.q)
        self._data_stale = False
        assert self._joint_jacobian_view is not None  # made with the data
        self.joint_jacobian = self._joint_jacobian_view
        self.tip_position = self._read_tip()
        if self._planar is not None:
            self.segment_start, self.segment_end = self._planar(self.q)
            return
        if self._chain is not None:
            placements = self._segment_frames(self._chain.update(self.q))
            self._rotations = placements[:, :3, :3]
            self._translations = placements[:, :3, 3]
        else:
            for row, joint in enumerate(self._seg_joints):
                placement = data.oMi[joint]  # oMi: joint frame in the world
                self._rotations[row] = placement.rotation
                self._translations[row] = placement.translation
        segs = self.robot.segments
        self.segment_start = (np.einsum("lij,lj->li", self._rotations, segs.start_local)
                              + self._translations)
        self.segment_end = (np.einsum("lij,lj->li", self._rotations, segs.end_local)
                            + self._translations)

    def advance(self, q: FloatArray, qdot: FloatArray, dt: float, lower: FloatArray,
                upper: FloatArray) -> FloatArray:
        """:meth:`update` at the Euler step ``euler_step(q, qdot, dt, lower, upper)``
        (float64 (n,) arrays, else ValueError; ``Controller.integrate``'s step), which it
        returns: one compiled call for a serial chain."""
        if self._fast is not None:
            self._tip_jacobian = None
            (self.q, self.segment_start, self.segment_end, self.tip_position,
             rotation) = self._fast.step_with_tip(q, qdot, dt, lower, upper,
                                                  self._chain_jacobian)
            self._took_fast(rotation)
            return self.q
        q_next = euler_step(q, qdot, dt, lower, upper)
        self.update(q_next, copy=False)
        return q_next

    def _took_fast(self, rotation: FloatArray | None) -> None:
        """After a compiled chain update: its joint Jacobians, Pinocchio's data stale, and
        the tip's rotation (None: the planar chain's, formed when read)."""
        self.joint_jacobian = self._chain_jacobian
        self._data_stale = True
        self._rotation_stale = rotation is None
        if rotation is not None:
            self._tip_rotation = rotation

    def _made_data(self) -> Any:
        """Pinocchio's ``Data``, made on the first call, and marked stale then (the
        :attr:`data` property forms it at :attr:`q` when read)."""
        if self._data is None:
            self._data = self.robot.model.createData()
            self._joint_jacobian_view = np.reshape(self._data.J, (6, self.robot.nv))
            self._data_stale = True  # nothing computed in it yet
        return self._data

    @property
    def data(self) -> Any:
        """Pinocchio's ``Data`` at :attr:`q`: joint placements and Jacobians (made on the
        first read, and formed when read after an update that did not need them, the
        planar chains')."""
        data = self._made_data()
        if self._data_stale:
            self._data_stale = False
            self._pin.computeJointJacobians(self.robot.model, data, self.q)
        return data

    def _read_tip(self) -> FloatArray:
        """The tip's rotation from Pinocchio's placement of its frame (kept), and its
        position (returned)."""
        pin, tip_frame = self._pin, self.robot.tip_frame_id
        pin.updateFramePlacement(self.robot.model, self.data, tip_frame)
        # oMf: placement of the tip frame in the world (copied: Pinocchio returns references).
        tip = self.data.oMf[tip_frame].homogeneous
        self._tip_rotation = tip[:3, :3].copy()
        self._rotation_stale = False
        return tip[:3, 3].copy()

    @property
    def tip_rotation(self) -> FloatArray:
        """Rotation of the tip frame in the world, (3, 3), at :attr:`q`. A planar chain's
        (its updates leave it stale) is its closed form (:meth:`PlanarSegments.tip_rotation`):
        no Pinocchio ``Data``."""
        if self._rotation_stale:
            assert self._planar is not None  # only planar updates leave it stale
            self._tip_rotation = self._planar.tip_rotation(self.q)
            self._rotation_stale = False
        return self._tip_rotation

    def _segment_frames(self, transforms: FloatArray) -> FloatArray:
        """Each segment's joint frame (L, 4, 4) from the chain's joint frames (n, 4, 4): the
        identity for a segment on Pinocchio's joint 0 (the world)."""
        index = self._seg_index
        frames = transforms[np.maximum(index, 0)]
        frames[index < 0] = np.eye(4)
        return frames

    def segment_placements(self) -> FloatArray:
        """World placement of each segment's joint frame at :attr:`q`, shape (L, 4, 4):
        a serial chain's from its own forward kinematics (no Pinocchio ``Data``), any other
        model's from Pinocchio's ``oMi``."""
        if self._chain is not None:
            return self._segment_frames(self._chain.update(self.q))
        data = self.data
        return np.array([data.oMi[j].homogeneous for j in self._seg_joints])

    def segments_at(self, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Link segments (starts, ends), shapes (L, 3), at ``q``, without changing this
        object's state and without Jacobians (forward kinematics only)."""
        q = np.asarray(q, dtype=float)
        if q.shape != (self.robot.nv,):
            raise ValueError(f"q must have shape ({self.robot.nv},), got {q.shape}")
        if self._planar is not None:
            return self._planar(q)
        if self._spatial is not None:
            return self._spatial(q)
        if self._chain is not None:
            placements = self._segment_frames(self._chain.update(q))
            rotations, translations = placements[:, :3, :3], placements[:, :3, 3]
        else:
            pin = self._pin
            data = self._probe_data  # a second Data: this object's state stays at self.q
            assert data is not None  # made for every model without the chain
            pin.forwardKinematics(self.robot.model, data, q)
            rotations = np.array([data.oMi[j].rotation for j in self._seg_joints])
            translations = np.array([data.oMi[j].translation for j in self._seg_joints])
        segs = self.robot.segments
        return (np.einsum("lij,lj->li", rotations, segs.start_local) + translations,
                np.einsum("lij,lj->li", rotations, segs.end_local) + translations)

    def tip_jacobian(self) -> FloatArray:
        """Tip Jacobian in the world-aligned tip frame, [v; omega], shape (6, nv), formed
        on the first call after :meth:`update` from :attr:`joint_jacobian` and
        :attr:`tip_position` as Pinocchio's ``getFrameJacobian(LOCAL_WORLD_ALIGNED)`` forms
        it (:func:`hyperik_pin._kernels.tip_jacobian`; the compiled tick forms its rows
        the same way, so the two paths have the same rows to the last bit)."""
        if self._tip_jacobian is None:
            self._tip_jacobian = np.empty((6, self.robot.nv))
            tip_jacobian(self.joint_jacobian, self.tip_position, self.tip_support,
                         self._tip_jacobian)
        return self._tip_jacobian

    def reduced_jacobians(self, points: FloatArray, links: np.ndarray,
                          directions: FloatArray) -> FloatArray:
        r""":math:`d^T J_p` for points fixed to links, eq. (3.8), shape (m, nv).

        With :math:`v_p = v_j + \omega_j \times p`:
        :math:`d^T v_p = d^T v_j + \omega_j^T (p \times d)`, one compiled loop.
        """
        m = links.shape[0]
        if points.shape != (m, 3) or directions.shape != (m, 3) or (
                m and not 0 <= int(links.min()) <= int(links.max()) < self.robot.segments.count):
            raise ValueError(f"reduced_jacobians: points {points.shape} and directions "
                             f"{directions.shape} must be ({m}, 3) for {m} links in "
                             f"0..{self.robot.segments.count - 1}")
        return _reduced_jacobians(np.ascontiguousarray(points, dtype=float),
                                  np.ascontiguousarray(links, dtype=np.int64),
                                  np.ascontiguousarray(directions, dtype=float),
                                  self.joint_jacobian, self.robot.segments.support)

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
        jac = self.joint_jacobian  # (6, nv), world frame: [v at world origin; omega]
        lin, ang = jac[:3], jac[3:]
        # v_p = v_o - p x omega = lin - skew(p) @ ang
        out = lin[None] - np.einsum("mij,jn->min", skew_batch(points), ang)
        out *= self.robot.segments.support[links][:, None, :]
        return out
