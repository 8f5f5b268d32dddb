r"""End-effector pose task, level 3: closed-loop :math:`\dot x_d + K e` (thesis eq. 2.6)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..exceptions import ConfigError
from ..kinematics import Kinematics
from ..stack import EqualityRows, FloatArray


@dataclass(frozen=True)
class PoseError:
    """Tip error of one tick.

    Attributes:
        position: Target minus tip position on the tracked axes [m], shape (k,).
        orientation: Orientation error (heading [rad] or SO(3) log), shape (0,), (1,) or (3,).
    """

    position: FloatArray
    orientation: FloatArray


@dataclass(frozen=True)
class PoseTask:
    """Tip position (and optionally orientation) task.

    Attributes:
        position_axes: World axes tracked, e.g. ``(0, 2)`` for a planar x-z snake.
        gain: K [1/s] of the closed loop.
        orientation: ``None``, ``"heading"`` (planar: the tip's x axis angle in the x-z
            plane from +x toward +z) or ``"full"`` (3D, SO(3) log).
        orientation_target: Heading [rad] or rotation matrix (3, 3).
    """

    position_axes: tuple[int, ...] = (0, 2)
    gain: float = 10.0
    orientation: str | None = None
    orientation_target: FloatArray | float | None = None

    def __post_init__(self) -> None:
        axes = self.position_axes
        if not (isinstance(axes, tuple) and all(
                isinstance(a, int | np.integer) and not isinstance(a, bool) and 0 <= a <= 2
                for a in axes) and len(set(axes)) == len(axes)):
            raise ConfigError("<pose task>", "position_axes",
                              f"must be a tuple of distinct world axes 0 (x), 1 (y), 2 (z), "
                              f"got {axes!r}")
        if self.orientation not in (None, "heading", "full"):
            raise ConfigError("<pose task>", "orientation",
                              f"{self.orientation!r} is not valid; choose None, 'heading' or "
                              f"'full'")

    def error(self, kin: Kinematics, target_position: FloatArray) -> PoseError:
        axes = list(self.position_axes)
        pos = target_position[axes] - kin.tip_position[axes]
        if self.orientation == "heading":
            rot = kin.tip_rotation
            heading = np.arctan2(rot[2, 0], rot[0, 0])
            err = float(self.orientation_target or 0.0) - heading
            return PoseError(pos, np.array([np.arctan2(np.sin(err), np.cos(err))]))
        if self.orientation == "full":
            import pinocchio as pin

            target = np.asarray(self.orientation_target, dtype=float)
            return PoseError(pos, np.asarray(pin.log3(target @ kin.tip_rotation.T)))
        return PoseError(pos, np.zeros(0))

    def equality_rows(self, kin: Kinematics, target_position: FloatArray,
                      target_velocity: FloatArray) -> EqualityRows:
        """Rows ``J qdot = xdot_d + K e``, shape (k, n)."""
        axes = list(self.position_axes)
        jac = kin.tip_jacobian()
        err = self.error(kin, target_position)
        rows = [jac[axes]]
        target = [target_velocity[axes] + self.gain * err.position]
        if self.orientation == "heading":
            rows.append(-jac[4:5])  # heading rate = -omega_y
            target.append(self.gain * err.orientation)
        elif self.orientation == "full":
            rows.append(jac[3:6])
            target.append(self.gain * err.orientation)
        matrix = rows[0] if len(rows) == 1 else np.vstack(rows)
        goal = target[0] if len(target) == 1 else np.concatenate(target)
        return EqualityRows(matrix, goal, np.ones(matrix.shape[0]))
