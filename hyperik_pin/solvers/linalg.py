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

from .._kernels import ABSOLUTE_RANK_TOLERANCE
from ..stack import FloatArray

__all__ = ["ABSOLUTE_RANK_TOLERANCE", "DampedInverse", "damped_pinv", "truncated_pinv"]


def truncated_pinv(a: FloatArray, rank_tolerance: float = 1e-7) -> FloatArray:
    """Undamped pseudo-inverse with singular values below the tolerances set to zero."""
    m, n = a.shape
    if m == 0 or n == 0:
        return np.zeros((n, m))
    u, s, vt = np.linalg.svd(a, full_matrices=False)
    tiny = max(rank_tolerance * float(s[0]), ABSOLUTE_RANK_TOLERANCE)
    inv_s = np.where(s > tiny, 1.0 / np.where(s > tiny, s, 1.0), 0.0)
    return (vt.T * inv_s) @ u.T


@dataclass(frozen=True)
class DampedInverse:
    """Result of :func:`damped_pinv`.

    Attributes:
        matrix: The damped pseudo-inverse, shape (n, m).
        rank: Number of singular values above ``rank_tolerance * sigma_max``.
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


def damped_pinv(a: FloatArray, epsilon: float = 0.02, max_damping: float = 0.02,
                rank_tolerance: float = 1e-7) -> DampedInverse:
    """Damped pseudo-inverse of ``a`` (m, n); see the module docstring."""
    m, n = a.shape
    if m == 0 or n == 0:
        return DampedInverse(np.zeros((n, m)), 0, 0.0, 0.0, np.zeros((0, n)))
    u, s, vt = np.linalg.svd(a, full_matrices=False)
    sigma_min = float(s[-1])
    if sigma_min < epsilon:
        lam2 = max_damping ** 2 * (1.0 - (sigma_min / epsilon) ** 2)
    else:
        lam2 = 0.0
    tiny = max(rank_tolerance * float(s[0]), ABSOLUTE_RANK_TOLERANCE)
    rank = int(np.count_nonzero(s > tiny))  # a prefix: LAPACK sorts s descending
    inv_s = np.zeros_like(s)
    kept = s[:rank]
    inv_s[:rank] = kept / (kept * kept + lam2)  # > 0: kept > tiny > 0
    return DampedInverse((vt.T * inv_s) @ u.T, rank, sigma_min, float(np.sqrt(lam2)),
                         vt[:rank])
