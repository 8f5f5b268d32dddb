r"""Damped pseudo-inverse with damping that grows as the smallest singular value falls.

.. math::
    J^{\#} = V\,\mathrm{diag}\!\left(\frac{\sigma_i}{\sigma_i^2 + \lambda^2}\right) U^T,
    \qquad \lambda^2 = \begin{cases} 0 & \sigma_{min} \ge \varepsilon \\
    \lambda_{max}^2\left(1 - (\sigma_{min}/\varepsilon)^2\right) & \sigma_{min} < \varepsilon
    \end{cases}

(Nakamura & Hanafusa 1986; Maciejewski & Klein 1988.) Exact pseudo-inverse away from
singularities, bounded gain near them, continuous in between.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._kernels import ABSOLUTE_RANK_TOLERANCE, damped_inverse, truncated_inverse
from ..stack import FloatArray

__all__ = ["ABSOLUTE_RANK_TOLERANCE", "DampedInverse", "damped_pinv", "truncated_pinv"]


def truncated_pinv(a: FloatArray) -> FloatArray:
    """Undamped pseudo-inverse with singular values below the tolerances set to zero
    (:func:`hyperik_pin._kernels.truncated_inverse`)."""
    return truncated_inverse(np.ascontiguousarray(a, dtype=np.float64))


@dataclass(frozen=True)
class DampedInverse:
    """Result of :func:`damped_pinv`.

    Attributes:
        matrix: The damped pseudo-inverse, shape (n, m).
        rank: Number of singular values above ``max(1e-7 sigma_max, ABSOLUTE_RANK_TOLERANCE)``.
        sigma_min: Smallest of the min(m, n) singular values (0 for an empty matrix).
        damping: λ used.
        row_basis: Orthonormal basis of the row space, :math:`V_r^T` (rank, n): the
            rank-truncated (undamped) right singular vectors. Null-space projectors are
            built from it, never from the damped inverse, so that lower levels cannot
            disturb a higher one even where the higher one is damped. Applied as
            :math:`V_r (V_r^T N)`, it costs rank·n² instead of the n³ of a product with
            the (n, n) projector.
    """

    matrix: FloatArray
    rank: int
    sigma_min: float
    damping: float
    row_basis: FloatArray

    @property
    def row_projector(self) -> FloatArray:
        """Exact projector onto the row space, :math:`V_r V_r^T`, shape (n, n)."""
        return self.row_basis.T @ self.row_basis


def damped_pinv(a: FloatArray, epsilon: float = 0.02, max_damping: float = 0.02) -> DampedInverse:
    """Damped pseudo-inverse of ``a`` (m, n); see the module docstring. This is
    :func:`hyperik_pin._kernels.damped_inverse`, for Python callers; the recursive solvers'
    compiled solve applies the same inverse to each level's right-hand side through its
    factors, without forming it (:func:`hyperik_pin._kernels.damped_solve`)."""
    matrix, rank, sigma_min, damping, basis = damped_inverse(
        np.ascontiguousarray(a, dtype=np.float64), float(epsilon), float(max_damping))
    return DampedInverse(matrix, int(rank), float(sigma_min), float(damping), basis)
