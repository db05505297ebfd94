"""Pseudo-inverse with a documented singular-value threshold and the rank reported.

Threshold rule (the same as ``numpy.linalg.pinv(A, rcond)``): with ``s_1 >= s_2 >= ...`` the
singular values of A, every ``s_i < rcond * s_1`` is treated as exactly zero, so the inverse
does not act along that direction at all (instead of amplifying it by ``1/s_i``).  The rank
reported is the number of singular values kept.  ``rcond`` is ``control.rcond`` in the
daemon's config.  Consequence worth knowing: a law whose matrix is singular along the
direction the error asks for (the course's symmetric case with the mean interaction
matrix) commands nothing along it and stalls; it can only "escape" when rounding leaves a
singular value above the threshold, i.e. when ``rcond`` is set below the relative size of
that numerical residue.
"""

from __future__ import annotations

import numpy as np

#: Default relative threshold: singular values below ``RCOND * s_max`` are treated as zero.
#: 1e-6 keeps an interaction matrix with a genuinely singular direction (the course's
#: symmetric case) from producing huge commands along it.
RCOND = 1e-6

#: Well-conditioned fast path: when the eigenvalues of A^T A say s_min / s_max is above this
#: (so the normal equations lose at most ~8 of 16 digits), solve them instead of running an
#: SVD.  Why: numpy releases the GIL around LAPACK's gesdd, and on the daemon's control thread
#: another Python thread may then take the interpreter for up to a switch interval; eigvalsh
#: and solve on 6x6 hold it in practice (measured: tests/test_laws_gil.py).  Below this ratio
#: -- near a singularity, where the threshold above decides the rank -- the SVD is used.
#: The normal equations alone lose ~cond^2 eps; one refinement step with the residual of A
#: itself (corrected semi-normal equations) brings the result to ~cond eps, which is also
#: what lets the compiled kernels (vsd.control.kernels) agree with this reference to 1e-12.
WELL_CONDITIONED = 1e-4


def _well_conditioned(A: np.ndarray, rcond: float):
    """``(AtA, s_max, s_min)`` when the fast path applies, else None."""
    m, n = A.shape
    if m < n or not np.all(np.isfinite(A)):
        return None
    AtA = np.matmul(A.T, A)
    lam = np.linalg.eigvalsh(AtA)  # ascending
    lam_max = float(lam[-1])
    if not lam_max > 0.0:
        return None
    ratio2 = float(lam[0]) / lam_max
    if ratio2 < max(WELL_CONDITIONED, rcond) ** 2:
        return None
    return AtA, lam_max ** 0.5, float(lam[0]) ** 0.5


def pinv_rank(A: np.ndarray, rcond: float = RCOND) -> tuple[np.ndarray, int, float]:
    """Moore-Penrose pseudo-inverse of A (m,n) by SVD.

    Singular values ``s_i < rcond * s_max`` are dropped.  Returns ``(A_pinv (n,m), rank,
    condition)`` where condition is ``s_max / s_min`` over the kept values (inf if rank 0).
    Uses np.matmul (not np.dot) so the call does not release the GIL on small matrices.
    """
    fast = _well_conditioned(A, rcond)
    if fast is not None:  # full column rank, far from the threshold: A^+ = (A^T A)^-1 A^T
        AtA, s_max, s_min = fast
        P = np.linalg.solve(AtA, A.T)
        # one refinement step with the residual of every column (corrected semi-normal
        # equations): the error falls from ~cond^2 eps to ~cond eps
        R = -np.matmul(A, P)
        R[np.diag_indices_from(R)] += 1.0
        P += np.linalg.solve(AtA, np.matmul(A.T, R))
        return P, A.shape[1], s_max / s_min
    U, s, Vt = np.linalg.svd(A, full_matrices=False)
    if s.size == 0 or not s[0] > 0.0:  # also catches NaN
        return np.zeros((A.shape[1], A.shape[0])), 0, float("inf")
    keep = s >= rcond * s[0]
    rank = int(np.count_nonzero(keep))
    s_inv = np.where(keep, 1.0 / np.where(keep, s, 1.0), 0.0)
    A_pinv = np.matmul(Vt.T * s_inv, U.T)
    return A_pinv, rank, float(s[0] / s[rank - 1])


def solve_pinv(A: np.ndarray, b: np.ndarray, rcond: float = RCOND) -> tuple[np.ndarray, int, float]:
    """``A^+ b`` (least squares, minimum norm) with the threshold above, without forming A^+:
    (m,n), (m,) -> ((n,), rank, condition).  The laws' hot path: one SVD, three small
    matmuls (singular values come sorted, so the kept ones are a leading slice)."""
    fast = _well_conditioned(A, rcond)
    if fast is not None:  # full column rank, far from the threshold: solve the normal equations
        AtA, s_max, s_min = fast
        x = np.linalg.solve(AtA, np.matmul(b, A))
        # one refinement step with the true residual (corrected semi-normal equations, Bjorck):
        # forward error ~cond eps instead of the normal equations' ~cond^2 eps
        x += np.linalg.solve(AtA, np.matmul(b - np.matmul(A, x), A))
        return x, A.shape[1], s_max / s_min
    U, s, Vt = np.linalg.svd(A, full_matrices=False)
    s_max = float(s[0]) if s.size else 0.0
    if not s_max > 0.0:  # also catches NaN
        return np.zeros(A.shape[1]), 0, float("inf")
    rank = int(np.count_nonzero(s >= rcond * s_max))
    if rank == s.size:
        x = np.matmul(np.matmul(b, U) / s, Vt)
    else:
        x = np.matmul(np.matmul(b, U[:, :rank]) / s[:rank], Vt[:rank])
    return x, rank, s_max / float(s[rank - 1])
