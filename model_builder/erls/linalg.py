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
def lu_solve(LU, piv, b):
    """Solve A x = b from :func:`lu_factor`'s output."""
    n = b.size
    x = b.copy()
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
    return x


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
def band_solve(LU, m, bw, b):
    """Solve with the leading block factorised by :func:`band_factor`."""
    x = b.copy()
    for i in range(m):
        for j in range(max(0, i - bw), i):
            x[i] -= LU[i, j] * x[j]
    for i in range(m - 1, -1, -1):
        for j in range(i + 1, min(i + bw + 1, m)):
            x[i] -= LU[i, j] * x[j]
        x[i] /= LU[i, i]
    return x


@njit
def factor_bordered(J, bw):
    """Factorise the iteration matrix J = [[A, b], [c^T, d]] (A banded, the q border dense).

    Returns ``(LU, piv, z, schur, banded)``: with ``banded``, LU holds the band factors of A,
    z = A^-1 b and schur = d - c.z; otherwise LU, piv are a dense pivoted factorisation of J.
    """
    n = J.shape[0]
    m = n - 1
    LU = J.copy()
    if band_factor(LU, m, bw):
        z = band_solve(LU, m, bw, J[:m, m].copy())
        schur = J[m, m] - J[m, :m] @ z
        if abs(schur) > 1e-12 * abs(J[m, m]):
            return LU, np.empty(0, dtype=np.int64), z, schur, True
    LU = J.copy()
    return LU, lu_factor(LU), np.empty(0), 0.0, False


@njit
def solve_bordered(J, LU, piv, z, schur, banded, bw, r):
    """Solve J x = r with the output of :func:`factor_bordered` (J is the unfactorised matrix)."""
    if not banded:
        return lu_solve(LU, piv, r)
    m = r.size - 1
    y = band_solve(LU, m, bw, r[:m].copy())
    xq = (r[m] - J[m, :m] @ y) / schur
    x = np.empty(m + 1)
    x[:m] = y - z * xq
    x[m] = xq
    return x
