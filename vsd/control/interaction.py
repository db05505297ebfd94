"""Interaction matrices (image Jacobians) of the course.

A point feature with normalized coordinates (x, y) at depth Z (m) in the camera frame moves
as ``s_dot = L(x, y, Z) v_c`` with v_c = [v, w] the camera twist in the camera frame.
"""

from __future__ import annotations

import numpy as np


def point_interaction_matrix(xy: np.ndarray, Z: np.ndarray) -> np.ndarray:
    """(N,2) normalized points and (N,) depths (m) -> the stacked (2N,6) interaction matrix.

    Row pair i:  [-1/Z, 0, x/Z, x y, -(1 + x^2), y]
                 [0, -1/Z, y/Z, 1 + y^2, -x y, -x]
    """
    x = xy[:, 0]
    y = xy[:, 1]
    iz = 1.0 / Z
    n = xy.shape[0]
    L = np.empty((2 * n, 6))
    L[0::2, 0] = -iz
    L[0::2, 1] = 0.0
    L[0::2, 2] = x * iz
    L[0::2, 3] = x * y
    L[0::2, 4] = -(1.0 + x * x)
    L[0::2, 5] = y
    L[1::2, 0] = 0.0
    L[1::2, 1] = -iz
    L[1::2, 2] = y * iz
    L[1::2, 3] = 1.0 + y * y
    L[1::2, 4] = -x * y
    L[1::2, 5] = -x
    return L
