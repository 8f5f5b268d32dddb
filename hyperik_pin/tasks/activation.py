"""Smooth activation functions (thesis eq. 3.12, and the binary 3.4 as an option)."""

from __future__ import annotations

import numpy as np

from ..stack import FloatArray


def cosine_activation(distance: FloatArray, full: FloatArray | float,
                      zero: FloatArray | float) -> FloatArray:
    r"""Activation that is 1 at or below ``full`` and 0 at or above ``zero``, eq. (3.12).

    .. math:: \alpha = \tfrac12\left(1 + \cos\left(\pi\,\frac{d - d_m}{d_i - d_m}\right)\right)
              \quad d_m < d < d_i

    Args:
        distance: Distances [m or rad], any shape.
        full: Distance of full activation (:math:`d_m`), broadcastable.
        zero: Distance of zero activation (:math:`d_i`), broadcastable, > ``full``.
    """
    width = np.maximum(np.subtract(zero, full, dtype=float), 1e-12)
    s = np.minimum(np.maximum(np.subtract(distance, full, dtype=float) / width, 0.0), 1.0)
    return 0.5 * (1.0 + np.cos(np.pi * s))


def binary_activation(distance: FloatArray, full: FloatArray | float,
                      zero: FloatArray | float) -> FloatArray:
    """The thesis's on/off activation (3.4): 1 below ``zero``, else 0. It chatters."""
    del full
    return (np.asarray(distance, dtype=float) < zero).astype(float)
