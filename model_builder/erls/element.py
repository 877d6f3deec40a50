"""One element of the ERLS model in global axes: the one writing of eqs. (16)-(19) per element.

Element e of link j carries constant local matrices (``mats[e]``: mass, stiffness, gyroscopic,
and the rotation derivative of the stiffness) and load integrals (``loads[e]``); in global axes
they act through the element rotation T(theta_j) = blockdiag(R, R),
R = [[c, s, 0], [-s, c, 0], [0, 0, 1]] with c, s the cosine and sine of the link's ERLS angle:

    M_e = T^T Me T,  K_e = T^T Ke T,  M_Ge = theta_j' T^T Ge T,  f_ge = T^T L R^T g.

Both the assembled matrices of :mod:`~model_builder.erls.kernels` (statics, modes, observer
gains) and the element-by-element residual of :mod:`~model_builder.erls.residual` (the time
step) are built from these functions: a product with a global vector (:func:`local`, the 6x6
product, :func:`scatter`), a rotated combination of the element's matrices (:func:`rotate`)
added into a global one (:func:`add_block`), the element's gravity load
(:func:`gravity_load`), and the sensitivities S = dr/dq, dS/dq of every DOF
(:func:`dof_sensitivities`, eqs. (3)-(5)).  The unrolled 6-tuples
keep the element products free of allocation; LLVM inlines these small functions into their
callers.
"""

from __future__ import annotations

from model_builder.erls.mesh import ROT, TX
from model_builder.jit import njit
from model_builder.kinematics import point_rates_trig


@njit
def local(g, ed, e, c, s):
    """T g_e: element e's global DOF values (0 where fixed, ``ed`` = elem_dofs) in its local
    axes, a 6-tuple."""
    v0 = g[ed[e, 0]] if ed[e, 0] >= 0 else 0.0
    v1 = g[ed[e, 1]] if ed[e, 1] >= 0 else 0.0
    v2 = g[ed[e, 2]] if ed[e, 2] >= 0 else 0.0
    v3 = g[ed[e, 3]] if ed[e, 3] >= 0 else 0.0
    v4 = g[ed[e, 4]] if ed[e, 4] >= 0 else 0.0
    v5 = g[ed[e, 5]] if ed[e, 5] >= 0 else 0.0
    return (c * v0 + s * v1, -s * v0 + c * v1, v2, c * v3 + s * v4, -s * v3 + c * v4, v5)


@njit
def scatter(out, ed, e, c, s, loc, weight):
    """out[dofs of element e] += weight * T^T loc for a local 6-tuple ``loc``."""
    vals = (c * loc[0] - s * loc[1], s * loc[0] + c * loc[1], loc[2],
            c * loc[3] - s * loc[4], s * loc[3] + c * loc[4], loc[5])
    for k in range(6):
        d = ed[e, k]
        if d >= 0:
            out[d] += weight * vals[k]


@njit
def _row(A, e, k, i, v):
    return (A[e, k, i, 0] * v[0] + A[e, k, i, 1] * v[1] + A[e, k, i, 2] * v[2]
            + A[e, k, i, 3] * v[3] + A[e, k, i, 4] * v[4] + A[e, k, i, 5] * v[5])


@njit
def _col(A, e, k, i, v):
    return (A[e, k, 0, i] * v[0] + A[e, k, 1, i] * v[1] + A[e, k, 2, i] * v[2]
            + A[e, k, 3, i] * v[3] + A[e, k, 4, i] * v[4] + A[e, k, 5, i] * v[5])


@njit
def matvec(A, e, k, v):
    """A[e, k] v for the local 6x6 matrices A[e, k] (``mats``) and a 6-tuple v."""
    return (_row(A, e, k, 0, v), _row(A, e, k, 1, v), _row(A, e, k, 2, v),
            _row(A, e, k, 3, v), _row(A, e, k, 4, v), _row(A, e, k, 5, v))


@njit
def matvec_t(A, e, k, v):
    """A[e, k]^T v for the local 6x6 matrices A[e, k] and a 6-tuple v."""
    return (_col(A, e, k, 0, v), _col(A, e, k, 1, v), _col(A, e, k, 2, v),
            _col(A, e, k, 3, v), _col(A, e, k, 4, v), _col(A, e, k, 5, v))


@njit
def gravity_load(L, e, k, c, s, gravity):
    """L[e, k] R^T g (local axes, a 6-tuple) for g = (0, -gravity): the element's weight
    (eq. 18) with ``k`` = LOAD, its theta-derivative with ``k`` = DLOAD."""
    gx, gy = -gravity * s, -gravity * c
    return (L[e, k, 0, 0] * gx + L[e, k, 0, 1] * gy, L[e, k, 1, 0] * gx + L[e, k, 1, 1] * gy,
            L[e, k, 2, 0] * gx + L[e, k, 2, 1] * gy, L[e, k, 3, 0] * gx + L[e, k, 3, 1] * gy,
            L[e, k, 4, 0] * gx + L[e, k, 4, 1] * gy, L[e, k, 5, 0] * gx + L[e, k, 5, 1] * gy)


@njit
def rotate(out, y, A, e, k0, coef, c, s):
    """out = T^T X T for the combination X = sum_m coef[m] A[e, k0 + m] (m = 0, 1, 2) of three
    consecutive local matrices of element e (``y`` a 6x6 scratch): ``k0`` = MASS with
    coefficients of MASS, STIFF, GYRO makes an iteration matrix, a single matrix is one
    coefficient.  Written out because the 6x6 products dominate the cost of an assembly."""
    c0, c1, c2 = coef
    for k in range(6):
        for o in (0, 3):
            x0 = c0 * A[e, k0, k, o] + c1 * A[e, k0 + 1, k, o] + c2 * A[e, k0 + 2, k, o]
            x1 = (c0 * A[e, k0, k, o + 1] + c1 * A[e, k0 + 1, k, o + 1]
                  + c2 * A[e, k0 + 2, k, o + 1])
            y[k, o] = x0 * c - x1 * s
            y[k, o + 1] = x0 * s + x1 * c
            y[k, o + 2] = (c0 * A[e, k0, k, o + 2] + c1 * A[e, k0 + 1, k, o + 2]
                           + c2 * A[e, k0 + 2, k, o + 2])
    for o in (0, 3):
        for j in range(6):
            out[o, j] = c * y[o, j] - s * y[o + 1, j]
            out[o + 1, j] = s * y[o, j] + c * y[o + 1, j]
            out[o + 2, j] = y[o + 2, j]


@njit
def add_block(out, blk, ed, e, z):
    """out[dofs, dofs] += blk on element e's DOFs.

    ``z = -1``: ``out`` is over the full elastic DOFs; ``z`` = the zeroed DOF: ``out`` is over
    the independent ones (``z`` skipped, the DOFs after it shifted down by one).
    """
    for i in range(6):
        di = ed[e, i]
        if di < 0 or di == z:
            continue
        row = di if z < 0 or di < z else di - 1
        for j in range(6):
            dj = ed[e, j]
            if dj >= 0 and dj != z:
                out[row, dj if z < 0 or dj < z else dj - 1] += blk[i, j]


@njit
def dof_sensitivities(geom, dof_link, dof_kind, dof_s, c, sn, d1, d2, S, dS):
    """S = dr/dq and dS/dq of every DOF into ``S``, ``dS`` (eqs. (3)-(5)): the link rate
    dtheta/dq and its q-derivative for a rotation, the point sensitivity of
    :func:`~model_builder.kinematics.point_rates_trig` for a translation."""
    l1, l2, l3, xd, yd = geom[0], geom[1], geom[2], geom[3], geom[4]
    for i in range(S.size):
        link, kind = dof_link[i], dof_kind[i]
        if kind == ROT:
            S[i], dS[i] = d1[link], d2[link]
            continue
        r = point_rates_trig(link, dof_s[i], l1, l2, l3, xd, yd, c, sn, d1, d2)
        if kind == TX:
            S[i], dS[i] = r[2], r[4]
        else:
            S[i], dS[i] = r[3], r[5]
