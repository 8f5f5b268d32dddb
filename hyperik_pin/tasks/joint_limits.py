r"""Joint limits, the highest-priority level (thesis §3.1.1, eqs. 3.1-3.4).

The thesis's task is :math:`J_1 = H = \mathrm{diag}(h_i)`,
:math:`e_1 = -\lambda_{JL}(q - q_{mid})`. Read literally (a joint with :math:`h_i > 0`
removed from every lower level) it freezes joints at the edge of the activation band.
Here the activation acts on the velocity *toward* the nearer limit only:

.. math::
    \dot q_i \le (1 - h^+_i)\,\dot q_{max}, \qquad \dot q_i \le (q^+_i - q_i)/\Delta t

(and symmetrically at the lower limit), where :math:`h^+_i` is the smooth activation of
the distance to the upper limit over the band :math:`\beta`: the speed toward a limit
shrinks smoothly to zero at the limit, and motion away from a limit is never restricted.
Solvers enforce these bounds as the first level: the recursive solvers saturate the
joints that would exceed them (the saturated rows are the thesis's :math:`H` rows), the
QP as hard bounds.

The thesis's push to the centre :math:`e_1 = -\lambda_{JL}(q - q_{mid})` is *not* forced
at the limit: forcing it drives the body into obstacles (on the prototype, joint 1 pushed
down at its limit swings link 2 into the obstacle). It remains the rest velocity of the
chapter-2 baselines, and the position cap pulls back a joint measured past its limit.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Literal

import numpy as np

from .._kernels import joint_bounds
from ..stack import FloatArray


@dataclass(frozen=True)
class JointVelocityBounds:
    """Velocity bounds of one tick.

    Attributes:
        lower, upper: Bounds on qdot [rad/s], shape (n,).
        activation: Activation of the nearer limit h_i in [0, 1], shape (n,).
    """

    lower: FloatArray
    upper: FloatArray
    activation: FloatArray


@dataclass(frozen=True)
class JointLimitTask:
    """Joint-limit task.

    Attributes:
        lower, upper: Position limits [rad], shape (n,), ``±inf`` where unlimited.
        band: Activation band β [rad] measured from each limit.
        gain: λ_JL [1/s] of the push toward the centre of the range.
        max_velocity: |qdot| bound of every joint [rad/s].
        activation: ``"smooth"`` (cosine, default) or ``"binary"`` (thesis 3.4).
        locked: Joints whose velocity is forced to zero (faults), shape (n,).
    """

    lower: FloatArray
    upper: FloatArray
    band: float = 0.1
    gain: float = 0.3
    max_velocity: float = 2.0
    activation: Literal["smooth", "binary"] = "smooth"
    locked: FloatArray | None = None

    @cached_property
    def _fixed(self) -> tuple[np.ndarray, FloatArray, FloatArray, FloatArray, FloatArray,
                              np.ndarray]:
        """What does not change from tick to tick: (limited, finite lower and upper
        limits, their middle, the activation band, the locked joints)."""
        limited = np.isfinite(self.lower)
        lo_pos = np.where(limited, self.lower, 0.0)
        hi_pos = np.where(limited, self.upper, 0.0)
        band = np.minimum(self.band, 0.5 * (hi_pos - lo_pos))
        locked = (np.zeros(limited.shape, dtype=bool) if self.locked is None
                  else np.asarray(self.locked, dtype=bool))
        return (limited, lo_pos, hi_pos, 0.5 * (lo_pos + hi_pos), np.where(limited, band, 1.0),
                locked)

    def bounds(self, q: FloatArray, dt: float) -> JointVelocityBounds:
        r"""Velocity bounds at ``q`` [rad] for a step of ``dt`` [s].

        Per joint, with :math:`h^\pm` the activation of the distance to each limit over
        the band: :math:`(h^- - 1)\dot q_{max} \le \dot q \le (1 - h^+)\dot q_{max}`,
        capped so that the Euler step never passes a limit; where the two cross (a range
        narrower than a step, a start on a limit or past it) both become the push toward
        the middle, clipped to the range and then to :math:`\pm\dot q_{max}`: a joint
        measured past a limit returns toward its range at no more than ``max_velocity``
        (``Controller.step`` then reports the ``joint_limits`` level ``degraded``); locked
        joints get zero. One compiled loop (:func:`hyperik_pin._kernels.joint_bounds`).
        """
        limited, lo_pos, hi_pos, mid, band_safe, locked = self._fixed
        q = np.ascontiguousarray(q, dtype=float)
        if q.shape != limited.shape:
            raise ValueError(f"q must have shape {limited.shape} (one angle per joint), got {q.shape}")
        lower, upper, activation = joint_bounds(
            q, lo_pos, hi_pos, mid, band_safe, limited,
            locked, float(self.max_velocity), float(dt), float(self.gain),
            self.activation == "smooth")
        return JointVelocityBounds(lower, upper, activation)
