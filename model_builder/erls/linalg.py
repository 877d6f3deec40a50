"""Compiled linear solvers for the ERLS iteration matrix: dense pivoted LU, banded LU, and the
bordered banded solve of a matrix that is banded apart from its last row and column (the q
border of eq. (23) with the DOFs numbered along the chain).
"""

from __future__ import annotations

import numpy as np

from model_builder.jit import njit


@njit
def lu_factor(A):
    """Dense LU factorisation with partial pivoting, in place; returns the pivot rows."""
    n = A.shape[0]
    piv = np.empty(n, dtype=np.int64)
    for k in range(n):
        p = k
        for i in range(k + 1, n):
            if abs(A[i, k]) > abs(A[p, k]):
                p = i
        piv[k] = p
        if p != k:
            for j in range(n):
                A[k, j], A[p, j] = A[p, j], A[k, j]
        inv_pivot = 1.0 / A[k, k]
        for i in range(k + 1, n):
            A[i, k] *= inv_pivot
            f = A[i, k]
            for j in range(k + 1, n):
                A[i, j] -= f * A[k, j]
    return piv


@njit
def lu_solve_into(LU, piv, x):
    """Solve A x = b in place (``x`` holds b on entry) from :func:`lu_factor`'s output."""
    n = x.size
    for k in range(n):
        p = piv[k]
        if p != k:
            x[k], x[p] = x[p], x[k]
    for i in range(n):
        for j in range(i):
            x[i] -= LU[i, j] * x[j]
    for i in range(n - 1, -1, -1):
        for j in range(i + 1, n):
            x[i] -= LU[i, j] * x[j]
        x[i] /= LU[i, i]


@njit
def band_factor(A, m, bw):
    """LU without pivoting of the leading m x m block of A, band |i - j| <= bw, in place.

    Returns False if a pivot falls below 1e-12 of the block's largest diagonal entry (the caller
    then falls back to :func:`lu_factor`).
    """
    scale = 0.0
    for k in range(m):
        scale = max(scale, abs(A[k, k]))
    for k in range(m):
        if abs(A[k, k]) <= 1e-12 * scale:
            return False
        inv_pivot = 1.0 / A[k, k]
        last = min(k + bw + 1, m)
        for i in range(k + 1, last):
            A[i, k] *= inv_pivot
            f = A[i, k]
            if f != 0.0:
                for j in range(k + 1, last):
                    A[i, j] -= f * A[k, j]
    return True


@njit
def band_solve_into(LU, m, bw, x):
    """Solve in place (``x[:m]`` holds b on entry) with the block of :func:`band_factor`."""
    for i in range(m):
        for j in range(max(0, i - bw), i):
            x[i] -= LU[i, j] * x[j]
    for i in range(m - 1, -1, -1):
        for j in range(i + 1, min(i + bw + 1, m)):
            x[i] -= LU[i, j] * x[j]
        x[i] /= LU[i, i]


@njit
def factor_bordered(J, LU, z, bw):
    """Factorise the iteration matrix J = [[A, b], [c^T, d]] (A banded, the q border dense).

    ``LU`` and ``z`` are preallocated (n, n) and (n,).  Returns ``(schur, piv)``: when ``piv``
    is empty, LU holds the band factors of A, z[:m] = A^-1 b and schur = d - c.z; otherwise
    LU, piv are a dense pivoted factorisation of J (J is zero outside its band and border).
    """
    n = J.shape[0]
    m = n - 1
    for i in range(m):
        for j in range(max(0, i - bw), min(m, i + bw + 1)):
            LU[i, j] = J[i, j]
    if band_factor(LU, m, bw):
        for i in range(m):
            z[i] = J[i, m]
        band_solve_into(LU, m, bw, z)
        schur = J[m, m]
        for i in range(m):
            schur -= J[m, i] * z[i]
        if abs(schur) > 1e-12 * abs(J[m, m]):
            return schur, np.empty(0, dtype=np.int64)
    LU[:, :] = J
    return 0.0, lu_factor(LU)


@njit
def solve_bordered(J, LU, z, schur, piv, bw, r):
    """Solve J x = r in place (``r`` becomes x) with the output of :func:`factor_bordered`."""
    if piv.size > 0:
        lu_solve_into(LU, piv, r)
        return
    m = r.size - 1
    band_solve_into(LU, m, bw, r)
    xq = r[m]
    for i in range(m):
        xq -= J[m, i] * r[i]
    xq /= schur
    for i in range(m):
        r[i] -= z[i] * xq
    r[m] = xq
