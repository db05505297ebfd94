"""Compiled pseudo-inverse and least squares, the same rule as :mod:`vsd.control.pinv`.

Threshold, rank and condition follow the numpy reference exactly: the well-conditioned fast
path solves the normal equations ``(A^T A) x = A^T b`` when the eigenvalues of ``A^T A`` say
``s_min / s_max >= max(WELL_CONDITIONED, rcond)``; otherwise an SVD drops every singular value
``< rcond * s_max``.  Here the eigenvalues come from a cyclic Jacobi sweep on the (n,n)
``A^T A``, the normal equations are solved by Cholesky, and the SVD is a one-sided Jacobi SVD:
small loops over at most 6 columns, no LAPACK call, so no GIL release and no call overhead.
Shapes: A (m,n) with n <= 6 in the laws; b (m,).
"""

from __future__ import annotations

import math

import numpy as np
from vsd.control.kernels._jit import helper
from vsd.control.pinv import WELL_CONDITIONED

_SWEEPS = 60


@helper
def sym_eig_extremes(S):
    """(lambda_min, lambda_max) of the symmetric (n,n) S by cyclic Jacobi rotations."""
    n = S.shape[0]
    a = S.copy()
    for _ in range(_SWEEPS):
        off = 0.0
        diag = 0.0
        for p in range(n):
            diag += a[p, p] * a[p, p]
            for q in range(p + 1, n):
                off += a[p, q] * a[p, q]
        if off <= 1e-36 * diag or off == 0.0:
            break
        for p in range(n - 1):
            for q in range(p + 1, n):
                apq = a[p, q]
                if apq == 0.0:
                    continue
                theta = (a[q, q] - a[p, p]) / (2.0 * apq)
                t = (1.0 if theta >= 0.0 else -1.0) / (abs(theta) + math.sqrt(theta * theta + 1.0))
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                for k in range(n):  # columns p, q
                    akp = a[k, p]
                    akq = a[k, q]
                    a[k, p] = c * akp - s * akq
                    a[k, q] = s * akp + c * akq
                for k in range(n):  # rows p, q
                    apk = a[p, k]
                    aqk = a[q, k]
                    a[p, k] = c * apk - s * aqk
                    a[q, k] = s * apk + c * aqk
    lo = a[0, 0]
    hi = a[0, 0]
    for p in range(1, n):
        if a[p, p] < lo:
            lo = a[p, p]
        if a[p, p] > hi:
            hi = a[p, p]
    return lo, hi


@helper
def cholesky(S):
    """Lower-triangular Lc with Lc Lc^T = S for symmetric positive-definite S (n,n); an
    empty (0,0) array when S is not numerically positive definite."""
    n = S.shape[0]
    Lc = np.zeros((n, n))
    for j in range(n):
        d = S[j, j]
        for p in range(j):
            d -= Lc[j, p] * Lc[j, p]
        if not d > 0.0:
            return np.zeros((0, 0))
        d = math.sqrt(d)
        Lc[j, j] = d
        for i in range(j + 1, n):
            acc = S[i, j]
            for p in range(j):
                acc -= Lc[i, p] * Lc[j, p]
            Lc[i, j] = acc / d
    return Lc


@helper
def cholesky_solve_inplace(Lc, B):
    """B (n,k) <- S^-1 B with S = Lc Lc^T (from :func:`cholesky`)."""
    n = Lc.shape[0]
    for c in range(B.shape[1]):
        for i in range(n):  # forward: Lc y = b
            acc = B[i, c]
            for p in range(i):
                acc -= Lc[i, p] * B[p, c]
            B[i, c] = acc / Lc[i, i]
        for i in range(n - 1, -1, -1):  # back: Lc^T x = y
            acc = B[i, c]
            for p in range(i + 1, n):
                acc -= Lc[p, i] * B[p, c]
            B[i, c] = acc / Lc[i, i]


@helper
def jacobi_svd(A):
    """Thin SVD of A (m,n), m >= n, by one-sided Jacobi: (U (m,n), s (n,) descending, V (n,n))
    with A = U diag(s) V^T.  Columns of U for zero singular values are zero (never used)."""
    m, n = A.shape
    U = A.copy()
    V = np.eye(n)
    fro2 = 0.0  # ||A||_F^2, invariant under the rotations
    for i in range(m):
        for j in range(n):
            fro2 += A[i, j] * A[i, j]
    negligible = 1e-32 * fro2  # a column this small is a zero singular value already
    for _ in range(_SWEEPS):
        rotated = False
        for p in range(n - 1):
            for q in range(p + 1, n):
                alpha = 0.0
                beta = 0.0
                gamma = 0.0
                for i in range(m):
                    alpha += U[i, p] * U[i, p]
                    beta += U[i, q] * U[i, q]
                    gamma += U[i, p] * U[i, q]
                if (gamma == 0.0 or abs(gamma) <= 1e-15 * math.sqrt(alpha * beta)
                        or alpha <= negligible or beta <= negligible):
                    continue
                rotated = True
                zeta = (beta - alpha) / (2.0 * gamma)
                t = (1.0 if zeta >= 0.0 else -1.0) / (abs(zeta) + math.sqrt(1.0 + zeta * zeta))
                c = 1.0 / math.sqrt(1.0 + t * t)
                s = c * t
                for i in range(m):
                    up = U[i, p]
                    uq = U[i, q]
                    U[i, p] = c * up - s * uq
                    U[i, q] = s * up + c * uq
                for i in range(n):
                    vp = V[i, p]
                    vq = V[i, q]
                    V[i, p] = c * vp - s * vq
                    V[i, q] = s * vp + c * vq
        if not rotated:
            break
    sv = np.empty(n)
    for j in range(n):
        acc = 0.0
        for i in range(m):
            acc += U[i, j] * U[i, j]
        sv[j] = math.sqrt(acc)
    order = np.argsort(-sv)
    Uo = np.zeros((m, n))
    Vo = np.empty((n, n))
    so = np.empty(n)
    for jj in range(n):
        j = order[jj]
        so[jj] = sv[j]
        for i in range(n):
            Vo[i, jj] = V[i, j]
        if sv[j] > 0.0:
            for i in range(m):
                Uo[i, jj] = U[i, j] / sv[j]
    return Uo, so, Vo


@helper
def _ata(A):
    m, n = A.shape
    S = np.empty((n, n))
    for p in range(n):
        for q in range(p, n):
            acc = 0.0
            for i in range(m):
                acc += A[i, p] * A[i, q]
            S[p, q] = acc
            S[q, p] = acc
    return S


@helper
def _atb(A, b, B):
    """B[:, 0] <- A^T b (b @ A)."""
    m, n = A.shape
    for j in range(n):
        acc = 0.0
        for i in range(m):
            acc += b[i] * A[i, j]
        B[j, 0] = acc


@helper
def well_conditioned(A, rcond):
    """(1.0, s_max, s_min) when the normal-equations fast path applies to A (m,n), else
    (0.0, 0.0, 0.0): the test of :func:`vsd.control.pinv._well_conditioned`."""
    m, n = A.shape
    if m < n:
        return 0.0, 0.0, 0.0
    for i in range(m):
        for j in range(n):
            if not math.isfinite(A[i, j]):
                return 0.0, 0.0, 0.0
    AtA = _ata(A)
    lam_min, lam_max = sym_eig_extremes(AtA)
    if not lam_max > 0.0:
        return 0.0, 0.0, 0.0
    th = max(WELL_CONDITIONED, rcond)
    if lam_min / lam_max < th * th:
        return 0.0, 0.0, 0.0
    return 1.0, math.sqrt(lam_max), math.sqrt(lam_min)


@helper
def _svd_solve(A, b, rcond, x):
    """The SVD branch of :func:`solve_pinv`; rank -1 when A is not finite (numpy's SVD
    raises then)."""
    m, n = A.shape
    for j in range(n):
        x[j] = 0.0
    for i in range(m):
        for j in range(n):
            if not math.isfinite(A[i, j]):
                return -1, np.inf
    if m >= n:
        U, s, V = jacobi_svd(A)
    else:  # A^T = V' s U'^T, so A = U' s V'^T with the roles swapped
        V, s, U = jacobi_svd(A.T.copy())
    k = s.shape[0]
    if k == 0 or not s[0] > 0.0:
        return 0, np.inf
    rank = 0
    for j in range(k):
        if s[j] >= rcond * s[0]:
            rank += 1
    for j in range(rank):  # x = sum_j v_j (u_j . b) / s_j
        ub = 0.0
        for i in range(U.shape[0]):
            ub += U[i, j] * b[i]
        ub /= s[j]
        for i in range(V.shape[0]):
            x[i] += V[i, j] * ub
    return rank, s[0] / s[rank - 1]


@helper
def solve_pinv(A, b, rcond, x):
    """``x = A^+ b`` (least squares, minimum norm) into x (n,); returns (rank, condition),
    rank 0 and condition inf (x zero) for a zero A, rank -1 for a non-finite one.  Same rule as
    :func:`vsd.control.pinv.solve_pinv`."""
    m, n = A.shape
    ok, s_max, s_min = well_conditioned(A, rcond)
    if ok == 1.0:
        Lc = cholesky(_ata(A))
        if Lc.shape[0] == n:
            B = np.empty((n, 1))
            _atb(A, b, B)
            cholesky_solve_inplace(Lc, B)
            # one refinement step with the true residual (corrected semi-normal equations),
            # as the reference does
            r = np.empty(m)
            for i in range(m):
                acc = 0.0
                for j in range(n):
                    acc += A[i, j] * B[j, 0]
                r[i] = b[i] - acc
            D = np.empty((n, 1))
            _atb(A, r, D)
            cholesky_solve_inplace(Lc, D)
            for j in range(n):
                x[j] = B[j, 0] + D[j, 0]
            return n, s_max / s_min
    return _svd_solve(A, b, rcond, x)


@helper
def pinv_rank(A, rcond):
    """``(A^+ (n,m), rank, condition)``: :func:`vsd.control.pinv.pinv_rank` compiled (rank -1
    for a non-finite A)."""
    m, n = A.shape
    ok, s_max, s_min = well_conditioned(A, rcond)
    if ok == 1.0:
        Lc = cholesky(_ata(A))
        if Lc.shape[0] == n:
            P = A.T.copy()
            cholesky_solve_inplace(Lc, P)
            # refinement with the residual of every column: I - A P (as the reference)
            R = np.empty((m, m))
            for i in range(m):
                for c in range(m):
                    acc = 0.0
                    for j in range(n):
                        acc += A[i, j] * P[j, c]
                    R[i, c] = (1.0 if i == c else 0.0) - acc
            D = np.empty((n, m))
            for j in range(n):
                for c in range(m):
                    acc = 0.0
                    for i in range(m):
                        acc += A[i, j] * R[i, c]
                    D[j, c] = acc
            cholesky_solve_inplace(Lc, D)
            for j in range(n):
                for c in range(m):
                    P[j, c] += D[j, c]
            return P, n, s_max / s_min
    P = np.zeros((n, m))
    for i in range(m):
        for j in range(n):
            if not math.isfinite(A[i, j]):
                return P, -1, np.inf
    if m >= n:
        U, s, V = jacobi_svd(A)
    else:
        V, s, U = jacobi_svd(A.T.copy())
    k = s.shape[0]
    if k == 0 or not s[0] > 0.0:
        return P, 0, np.inf
    rank = 0
    for j in range(k):
        if s[j] >= rcond * s[0]:
            rank += 1
    for j in range(rank):  # P = sum_j v_j u_j^T / s_j
        inv_s = 1.0 / s[j]
        for r in range(n):
            vr = V[r, j] * inv_s
            for c in range(m):
                P[r, c] += vr * U[c, j]
    return P, rank, s[0] / s[rank - 1]
