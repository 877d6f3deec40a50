"""Compiled kernels of the ERLS model: assembled matrices, eq. (23) in matrix form, the sensors.

The global matrices of eqs. (16)-(19) are sums of the rotated element matrices of
:mod:`~model_builder.erls.element` (the ones the time step applies element by element); the
mass matrix and right-hand side of eq. (23) come from the residual of
:mod:`~model_builder.erls.residual` (:func:`system`), so eq. (23) is written once.  Every
kernel is a pure function of the constant :class:`~model_builder.erls.mesh.ErlsArrays` ``a`` of
a mesh and the state; they serve the statics, linearisation, modes, energies and the observer's
gains (:mod:`~model_builder.erls.statics`), and the sensors of every tick.
"""

from __future__ import annotations

import math

import numpy as np

from model_builder.erls.element import add_block, dof_sensitivities, gravity_load, rotate, scatter
from model_builder.erls.mesh import DLOAD, DSTIFF, GYRO, LOAD, MASS, STIFF, TY
from model_builder.erls.residual import N_RESIDUAL_VECTORS, W_R, evaluate
from model_builder.jit import njit
from model_builder.kinematics import closure_derivatives, closure_rates, closure_trig, point_rates


@njit
def sensitivity(a, q):
    """Link angles (rad), their rates dtheta/dq, and S, dS/dq of every DOF (eqs. 3-5)."""
    geom = a.geom
    th, c, s = closure_trig(q, geom[0], geom[1], geom[2], geom[3], geom[4], geom[5])
    d1, d2 = closure_derivatives(c, s, geom[0], geom[1], geom[2])
    S = np.empty(a.n)
    dS = np.empty(a.n)
    dof_sensitivities(geom, a.dof_link, a.dof_kind, a.dof_s, c, s, d1, d2, S, dS)
    return th, d1, S, dS


@njit
def _element_sum(a, th, weights, k):
    """sum_e weights[link] T^T mats[e, k] T over the full elastic DOFs (n x n)."""
    out = np.zeros((a.n, a.n))
    y = np.empty((2, 6, 6))
    k0 = min(k, DSTIFF - 2)
    for e in range(a.elem_link.size):
        link = a.elem_link[e]
        w = weights[link]
        coef = (w if k == k0 else 0.0, w if k == k0 + 1 else 0.0, w if k == k0 + 2 else 0.0)
        rotate(y[1], y[0], a.mats, e, k0, coef, math.cos(th[link]), math.sin(th[link]))
        add_block(out, y[1], a.elem_dofs, e, -1)
    return out


@njit
def _load_sum(a, th, weights, k):
    """sum_e weights[link] T^T loads[e, k] R^T g over the full elastic DOFs (n,)."""
    out = np.zeros(a.n)
    for e in range(a.elem_link.size):
        link = a.elem_link[e]
        c, s = math.cos(th[link]), math.sin(th[link])
        scatter(out, a.elem_dofs, e, c, s, gravity_load(a.loads, e, k, c, s, a.gravity),
                weights[link])
    return out


@njit
def assemble(a, q):
    """Global M, K, M_G per unit qdot, f_g, S and dS/dq at ERLS angle q (eqs. 16-19)."""
    th, d1, S, dS = sensitivity(a, q)
    ones = (1.0, 1.0, 1.0)
    M = _element_sum(a, th, ones, MASS)
    K = _element_sum(a, th, ones, STIFF)
    MG1 = _element_sum(a, th, d1, GYRO)
    fg = _load_sum(a, th, ones, LOAD)
    for i in range(a.n):
        M[i, i] += a.lump_mass[i]
        if a.dof_kind[i] == TY:
            fg[i] -= a.lump_mass[i] * a.gravity
    return M, K, MG1, fg, S, dS


@njit
def assemble_dq(a, q):
    """d/dq of the global K and f_g at ERLS angle q (rotation of each element frame)."""
    th, d1, S, dS = sensitivity(a, q)
    return _element_sum(a, th, d1, DSTIFF), _load_sum(a, th, d1, DLOAD)


@njit
def system(a, x, xd, torque):
    """Mass matrix Mhat and right-hand side F of eq. (23) at ``x = [u_in, q]``, its rate ``xd``
    and the motor torque (N m): the residual r = F - Mhat acc of
    :func:`~model_builder.erls.residual.evaluate` at zero accelerations, with its one iteration
    matrix m0 Mhat + g C_t + b K_t at m0 = 1, g = b = 0."""
    n = x.size
    w = np.zeros((N_RESIDUAL_VECTORS, n))
    J = np.zeros((1, n, n))
    evaluate(a, w, J, x, xd, np.zeros(n), torque, 1, (1.0, 0.0, 0.0), (0.0, 0.0, 0.0),
             (0.0, 0.0, 0.0))
    return J[0], w[W_R].copy()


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
