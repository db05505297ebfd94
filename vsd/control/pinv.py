"""Pseudo-inverse with a documented singular-value threshold and the rank reported."""

from __future__ import annotations

import numpy as np

#: Default relative threshold: singular values below ``RCOND * s_max`` are treated as zero.
#: 1e-6 keeps an interaction matrix with a genuinely singular direction (the course's
#: symmetric case) from producing huge commands along it.
RCOND = 1e-6


def pinv_rank(A: np.ndarray, rcond: float = RCOND) -> tuple[np.ndarray, int, float]:
    """Moore-Penrose pseudo-inverse of A (m,n) by SVD.

    Singular values ``s_i < rcond * s_max`` are dropped.  Returns ``(A_pinv (n,m), rank,
    condition)`` where condition is ``s_max / s_min`` over the kept values (inf if rank 0).
    Uses np.matmul (not np.dot) so the call does not release the GIL on small matrices.
    """
    U, s, Vt = np.linalg.svd(A, full_matrices=False)
    if s.size == 0 or s[0] <= 0.0:
        return np.zeros((A.shape[1], A.shape[0])), 0, float("inf")
    keep = s >= rcond * s[0]
    rank = int(np.count_nonzero(keep))
    s_inv = np.where(keep, 1.0 / np.where(keep, s, 1.0), 0.0)
    A_pinv = np.matmul(Vt.T * s_inv, U.T)
    return A_pinv, rank, float(s[0] / s[rank - 1])
