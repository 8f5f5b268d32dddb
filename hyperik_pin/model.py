"""Robot models: a Pinocchio model, its joint limits, its tip frame and its link segments.

A snake's links are modelled for distance queries as segments (capsules of radius
``link_radius``), thesis §3.1.2. The URDF carries cylinders (urdfdom drops capsules);
the segments are read from those cylinders here and turned into coal capsules by
:mod:`hyperik_pin.obstacles`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .exceptions import ModelError
from .stack import FloatArray

logger = logging.getLogger(__name__)

#: A URDF limit at or beyond this magnitude [rad] means "unlimited" (our xacro writes 1e6).
UNLIMITED_THRESHOLD = 1e5


@dataclass(frozen=True)
class LinkSegments:
    """The links as segments in their parent-joint frames.

    Attributes:
        names: Link names, shape (L,).
        joint_ids: Pinocchio joint index each segment moves with, shape (L,).
        start_local: Segment start in the joint frame [m], shape (L, 3).
        end_local: Segment end in the joint frame [m], shape (L, 3).
        radius: Capsule radius [m], shape (L,).
        support: ``support[l, v]`` is True when velocity index v moves link l, shape (L, nv).
    """

    names: tuple[str, ...]
    joint_ids: np.ndarray
    start_local: FloatArray
    end_local: FloatArray
    radius: FloatArray
    support: np.ndarray

    @property
    def count(self) -> int:
        return len(self.names)


class RobotModel:
    """A kinematic chain ready for the controller.

    Args:
        model: Pinocchio model (nq must equal nv: revolute/prismatic joints only).
        collision_model: Pinocchio collision geometry (cylinders or capsules per link).
        tip_frame: Name of the end-effector frame.
        source: Where the model came from (file name or ``example-robot-data:NAME``).
        link_radius: Override of the capsule radius of every link [m]; ``None`` keeps
            the URDF cylinders' radii.

    Raises:
        ModelError: the tip frame is missing, nq != nv, limits inverted, no links.
    """

    def __init__(self, model: Any, collision_model: Any, tip_frame: str, *,
                 source: str = "<python>", link_radius: float | None = None) -> None:
        self.model: Any = model  # a pinocchio.Model
        self.collision_model: Any = collision_model  # a pinocchio.GeometryModel
        self.source = source
        if self.model.nq != self.model.nv:
            raise ModelError(
                f"{source}: model has nq={self.model.nq} != nv={self.model.nv}; only revolute "
                "and prismatic joints are supported (write unlimited joints as revolute with "
                "limits beyond ±1e5 rad, not as 'continuous')")
        if not self.model.existFrame(tip_frame):
            frames = [f.name for f in self.model.frames]
            raise ModelError(f"{source}: no frame named {tip_frame!r}; frames in the model: "
                             f"{', '.join(frames)}")
        self._nv = int(self.model.nv)
        self.tip_frame = tip_frame
        self.tip_frame_id = int(self.model.getFrameId(tip_frame))
        self.joint_names: tuple[str, ...] = tuple(self.model.names[1:])
        lower = np.array(self.model.lowerPositionLimit, dtype=float)
        upper = np.array(self.model.upperPositionLimit, dtype=float)
        unlimited = (np.abs(lower) >= UNLIMITED_THRESHOLD) | (np.abs(upper) >= UNLIMITED_THRESHOLD)
        self.lower: FloatArray = np.where(unlimited, -np.inf, lower)
        self.upper: FloatArray = np.where(unlimited, np.inf, upper)
        self._check_limits()
        self.segments = self._read_segments(link_radius)

    # ------------------------------------------------------------------ loading
    @classmethod
    def from_urdf(cls, path: str | Path, tip_frame: str = "tip", *,
                  link_radius: float | None = None) -> RobotModel:
        """Load a robot from a URDF file."""
        import pinocchio as pin

        path = Path(path)
        if not path.is_file():
            raise ModelError(f"{path}: URDF file not found")
        text = path.read_text()
        check_urdf_text(text, str(path))
        try:
            model = pin.buildModelFromXML(text)
            collision = pin.buildGeomFromUrdfString(model, text, pin.GeometryType.COLLISION)
        except (RuntimeError, ValueError) as exc:
            raise ModelError(f"{path}: Pinocchio could not parse the URDF: {exc}") from exc
        return cls(model, collision, tip_frame, source=str(path), link_radius=link_radius)

    @classmethod
    def from_example_robot_data(cls, name: str, tip_frame: str, *,
                                link_radius: float = 0.02) -> RobotModel:
        """Load an arm from example-robot-data (its links become joint-to-joint segments)."""
        try:
            import example_robot_data as erd
        except ImportError as exc:  # pragma: no cover - dependency of the package
            raise ModelError("example-robot-data is not installed: pip install "
                             "example-robot-data example-robot-data-loaders") from exc
        try:
            robot = erd.load(name)
        except (ValueError, ImportError, OSError, AttributeError) as exc:
            raise ModelError(f"example-robot-data:{name}: cannot load: {exc}") from exc
        return cls(robot.model, robot.collision_model, tip_frame,
                   source=f"example-robot-data:{name}", link_radius=link_radius)

    # ---------------------------------------------------------------- internals
    def _check_limits(self) -> None:
        bad = np.flatnonzero(np.isfinite(self.lower) & ~(self.upper > self.lower))
        if bad.size:
            i = int(bad[0])
            raise ModelError(
                f"{self.source}: joint {self.joint_names[i]!r} has limits "
                f"[{self.lower[i]}, {self.upper[i]}]: lower must be < upper")

    def _read_segments(self, link_radius: float | None) -> LinkSegments:
        import coal

        names: list[str] = []
        joints: list[int] = []
        starts: list[FloatArray] = []
        ends: list[FloatArray] = []
        radii: list[float] = []
        for geom in self.collision_model.geometryObjects:
            shape = geom.geometry
            if isinstance(shape, coal.Cylinder | coal.Capsule):
                axis = geom.placement.rotation[:, 2]
                centre = geom.placement.translation
                half = float(shape.halfLength)
                names.append(geom.name)
                joints.append(int(geom.parentJoint))
                starts.append(centre - half * axis)
                ends.append(centre + half * axis)
                radii.append(float(shape.radius) if link_radius is None else link_radius)
        if not names:
            # No cylinders (e.g. meshes): joint-to-child-joint skeleton segments.
            for j in range(1, self.model.njoints):
                for child in range(j + 1, self.model.njoints):
                    if self.model.parents[child] == j:
                        offset = np.array(self.model.jointPlacements[child].translation)
                        if np.linalg.norm(offset) > 1e-6:
                            names.append(f"{self.model.names[j]}_segment")
                            joints.append(j)
                            starts.append(np.zeros(3))
                            ends.append(offset)
                            radii.append(0.02 if link_radius is None else link_radius)
            logger.info("%s: no cylinder collision geometry; using %d skeleton segments",
                        self.source, len(names))
        if not names:
            raise ModelError(f"{self.source}: no link geometry (cylinders or capsules) found; "
                             "check the URDF's <collision> elements (capsules are dropped by "
                             "urdfdom: write cylinders)")
        support = np.array([self.joint_support(joint) for joint in joints], dtype=bool)
        return LinkSegments(tuple(names), np.array(joints), np.array(starts), np.array(ends),
                            np.array(radii), support)

    # ------------------------------------------------------------------- public
    def joint_support(self, joint: int) -> np.ndarray:
        """The velocity indices that move Pinocchio joint ``joint`` (0: the universe,
        moved by none), shape (nv,) bool: the joint and its ancestors."""
        support = np.zeros(self.model.nv, dtype=bool)
        while joint > 0:
            idx = self.model.joints[joint].idx_v
            support[idx: idx + self.model.joints[joint].nv] = True
            joint = int(self.model.parents[joint])
        return support

    @property
    def nv(self) -> int:
        """Number of joints (velocity dimension); the model's, read once."""
        return self._nv

    @property
    def limited(self) -> np.ndarray:
        """Joints that have finite limits, shape (nv,)."""
        return np.isfinite(self.lower)

    def with_limits(self, lower: FloatArray, upper: FloatArray) -> RobotModel:
        """Override the URDF limits (``±inf`` = unlimited); validates and returns self."""
        if lower.shape != (self.nv,) or upper.shape != (self.nv,):
            raise ModelError(f"{self.source}: limits must have {self.nv} entries")
        bad = np.flatnonzero(np.isnan(lower) | np.isnan(upper))
        if bad.size:
            raise ModelError(f"{self.source}: joint {self.joint_names[int(bad[0])]!r} has a NaN "
                             "limit; use -inf/inf (or null in YAML) for an unlimited joint")
        self.lower = np.asarray(lower, dtype=float)
        self.upper = np.asarray(upper, dtype=float)
        self._check_limits()
        return self


def check_urdf_text(text: str, source: str) -> None:
    """Refuse URDF text with DTDs/entities (XML entity expansion tricks)."""
    upper = text.upper()
    if "<!DOCTYPE" in upper or "<!ENTITY" in upper:
        raise ModelError(f"{source}: URDF contains a DOCTYPE or ENTITY declaration; "
                         "refused (entity expansion is not allowed)")
