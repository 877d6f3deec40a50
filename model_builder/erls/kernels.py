"""Compiled kernels of the ERLS model: element rotation and assembly, eq. (23), the sensors.

With ``v = S qdot + udot`` (eq. 3) and ``r'' = S qddot + S' qdot^2`` (eq. 5) the model is

    M (r'' + u'') + (2 M_G + beta M + gamma K) u' + K u = f_g + f        (21)
    S^T M (r'' + u'') + S^T (2 M_G + beta M) u' = S^T (f_g + f)           (22)

assembled in the matrix form (23).  The motor torque enters ``f`` on the crank rotation at A.
Every kernel is a pure function of the constant :class:`~model_builder.erls.mesh.ErlsArrays`
``a`` of a mesh and the state; they are compiled with numba so that the integrator runs one
compiled call per control tick.
"""

from __future__ import annotations

import math

import numpy as np

from model_builder.jit import njit
from model_builder.kinematics import closure_rates, point_rates


@njit
def rotate_add(out, x_loc, c, s, dofs, weight):
    """out[dofs, dofs] += weight * T^T x_loc T for the element rotation T(theta) (eqs. 16-19).

    T = blockdiag(R, R), R = [[c, s, 0], [-s, c, 0], [0, 0, 1]]; written out because the 6x6
    products dominate the cost of an assembly.
    """
    y = np.empty((6, 6))
    for k in range(6):
        for o in (0, 3):
            y[k, o] = x_loc[k, o] * c - x_loc[k, o + 1] * s
            y[k, o + 1] = x_loc[k, o] * s + x_loc[k, o + 1] * c
            y[k, o + 2] = x_loc[k, o + 2]
    for o in (0, 3):
        d0, d1, d2 = dofs[o], dofs[o + 1], dofs[o + 2]
        for j in range(6):
            dj = dofs[j]
            if dj < 0:
                continue
            if d0 >= 0:
                out[d0, dj] += weight * (c * y[o, j] - s * y[o + 1, j])
            if d1 >= 0:
                out[d1, dj] += weight * (s * y[o, j] + c * y[o + 1, j])
            if d2 >= 0:
                out[d2, dj] += weight * y[o + 2, j]


@njit
def rotate_add_vec(out, l_loc, c, s, dofs, weight, gx, gy):
    """out[dofs] += weight * T^T l_loc R^T g: an element's gravity vector (eq. 18)."""
    glx = c * gx + s * gy
    gly = -s * gx + c * gy
    for b in range(2):
        o = 3 * b
        fx = l_loc[o, 0] * glx + l_loc[o, 1] * gly
        fy = l_loc[o + 1, 0] * glx + l_loc[o + 1, 1] * gly
        fr = l_loc[o + 2, 0] * glx + l_loc[o + 2, 1] * gly
        vals = (c * fx - s * fy, s * fx + c * fy, fr)
        for k in range(3):
            d = dofs[o + k]
            if d >= 0:
                out[d] += weight * vals[k]


@njit
def sensitivity(a, q):
    """Link angles, rates, and S, dS/dq of every DOF (eqs. 3-5)."""
    l1, l2, l3, xd, yd, br = a.geom[0], a.geom[1], a.geom[2], a.geom[3], a.geom[4], a.geom[5]
    th, d1, d2 = closure_rates(q, l1, l2, l3, xd, yd, br)
    n = a.dof_link.size
    S = np.empty(n)
    dS = np.empty(n)
    for i in range(n):
        link = a.dof_link[i]
        if a.dof_kind[i] == 2:
            S[i] = d1[link]
            dS[i] = d2[link]
        else:
            r = point_rates(link, a.dof_s[i], l1, l2, l3, xd, yd, th, d1, d2)
            k = a.dof_kind[i]
            S[i] = r[2 + k]
            dS[i] = r[4 + k]
    return th, d1, S, dS


@njit
def assemble(a, q):
    """Global M, K, M_G per unit qdot, f_g, S and dS/dq at ERLS angle q (eqs. 16-19)."""
    th, d1, S, dS = sensitivity(a, q)
    n = S.size
    M = np.zeros((n, n))
    K = np.zeros((n, n))
    MG1 = np.zeros((n, n))
    fg = np.zeros(n)
    for e in range(a.elem_link.size):
        link = a.elem_link[e]
        c, s = math.cos(th[link]), math.sin(th[link])
        dofs = a.elem_dofs[e]
        rotate_add(M, a.mass_loc[e], c, s, dofs, 1.0)
        rotate_add(K, a.stiff_loc[e], c, s, dofs, 1.0)
        rotate_add(MG1, a.gyro_loc[e], c, s, dofs, d1[link])
        rotate_add_vec(fg, a.load_loc[e], c, s, dofs, 1.0, 0.0, -a.gravity)
    for i in range(n):
        M[i, i] += a.lump_mass[i]
        if a.dof_kind[i] == 1:
            fg[i] -= a.lump_mass[i] * a.gravity
    return M, K, MG1, fg, S, dS


@njit
def assemble_dq(a, q):
    """d/dq of the global K and f_g at ERLS angle q (rotation of each element frame)."""
    th, d1, S, dS = sensitivity(a, q)
    n = S.size
    dK = np.zeros((n, n))
    dfg = np.zeros(n)
    for e in range(a.elem_link.size):
        link = a.elem_link[e]
        c, s = math.cos(th[link]), math.sin(th[link])
        dofs = a.elem_dofs[e]
        rotate_add(dK, a.dstiff_loc[e], c, s, dofs, d1[link])
        rotate_add_vec(dfg, a.dload_loc[e], c, s, dofs, d1[link], 0.0, -a.gravity)
    return dK, dfg


@njit
def system(a, x, xd, torque):
    """Mass matrix and right-hand side of eq. (23), plus the matrices the Jacobian reuses.

    ``x = [u_in, q]``, ``xd`` its rate.  Returns ``(Mhat, F, M, K, MG1, S, MdS, MGud)`` with the
    full-size products M dS/dq and M_G1 udot (the centripetal and Coriolis directions).
    """
    n = x.size
    z = a.dof_zero
    q, qd = x[n - 1], xd[n - 1]
    M, K, MG1, fg, S, dS = assemble(a, q)
    u = np.zeros(n)
    ud = np.zeros(n)
    for i in range(n - 1):
        j = i if i < z else i + 1
        u[j] = x[i]
        ud[j] = xd[i]
    # Every matrix-vector product in one pass over the rows.
    MdS = np.empty(n)
    MGud = np.empty(n)
    MS = np.empty(n)
    f = np.empty(n)
    fe = np.empty(n)
    for i in range(n):
        mds = mgud = mud = ms = kud = ku = 0.0
        for j in range(n):
            m = M[i, j]
            k = K[i, j]
            mds += m * dS[j]
            mud += m * ud[j]
            ms += m * S[j]
            mgud += MG1[i, j] * ud[j]
            kud += k * ud[j]
            ku += k * u[j]
        MdS[i], MGud[i], MS[i] = mds, mgud, ms
        # The forces without the second derivatives: the vector t of eq. (23).
        f[i] = fg[i] - mds * qd * qd - 2.0 * qd * mgud - a.beta * mud
        fe[i] = f[i] - a.gamma * kud - ku
    f[a.dof_a] += torque
    fe[a.dof_a] += torque
    Mhat = np.empty((n, n))
    F = np.empty(n)
    sms = 0.0
    sf = 0.0
    for i in range(n):
        sms += S[i] * MS[i]
        sf += S[i] * f[i]
    for i in range(n - 1):
        ii = i if i < z else i + 1
        for j in range(n - 1):
            jj = j if j < z else j + 1
            Mhat[i, j] = M[ii, jj]
        Mhat[i, n - 1] = MS[ii]
        Mhat[n - 1, i] = MS[ii]
        F[i] = fe[ii]
    Mhat[n - 1, n - 1] = sms
    F[n - 1] = sf
    return Mhat, F, M, K, MG1, S, MdS, MGud


@njit
def measure(a, gauge_elements, gauge_rows, points, x):
    """alpha (rad), C1..C3 (1/m) and the deformed drawing points (m) at ``x = [u_in, q]``."""
    n = x.size
    u = np.zeros(n)
    for i in range(n - 1):
        u[i if i < a.dof_zero else i + 1] = x[i]
    q = x[n - 1]
    alpha, c = sensors(a, gauge_elements, gauge_rows, q, u)
    return alpha, c, deformed_points(a, points, q, u)


@njit(inline="always")
def sensors(a, gauge_elements, gauge_rows, q, u):
    """Measured crank angle alpha = q + phi_A (rad) and gauge curvatures (1/m, eq. 11)."""
    l1, l2, l3, xd, yd, br = a.geom[0], a.geom[1], a.geom[2], a.geom[3], a.geom[4], a.geom[5]
    th = closure_rates(q, l1, l2, l3, xd, yd, br)[0]
    c = np.zeros(3)
    for j in range(3):
        count = 0
        for k in range(2):
            e = gauge_elements[j, k]
            if e < 0:
                continue
            count += 1
            ct, st = math.cos(th[a.elem_link[e]]), math.sin(th[a.elem_link[e]])
            for b in range(2):
                o = 3 * b
                dx, dy, dr = a.elem_dofs[e, o], a.elem_dofs[e, o + 1], a.elem_dofs[e, o + 2]
                ux = u[dx] if dx >= 0 else 0.0
                uy = u[dy] if dy >= 0 else 0.0
                c[j] += (gauge_rows[j, k, o + 1] * (-st * ux + ct * uy)
                         + gauge_rows[j, k, o + 2] * u[dr])
        c[j] /= count
    return q + u[a.dof_a], c


@njit
def deformed_points(a, points, q, u):
    """Deformed positions b = r + u (m) of the drawing points (rows of ``points``)."""
    l1, l2, l3, xd, yd, br = a.geom[0], a.geom[1], a.geom[2], a.geom[3], a.geom[4], a.geom[5]
    th, d1, d2 = closure_rates(q, l1, l2, l3, xd, yd, br)
    xy = np.empty((points.shape[0], 2))
    for k in range(points.shape[0]):
        link, dx, dy = int(points[k, 0]), int(points[k, 1]), int(points[k, 2])
        r = point_rates(link, points[k, 3], l1, l2, l3, xd, yd, th, d1, d2)
        xy[k, 0] = r[0] + (u[dx] if dx >= 0 else 0.0)
        xy[k, 1] = r[1] + (u[dy] if dy >= 0 else 0.0)
    return xy
