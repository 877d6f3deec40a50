"""Time integration of the ERLS model: eq. (23) by the generalized-alpha method.

Eq. (23) is integrated by the generalized-alpha method in the form of Arnold & Bruls (2007) for
M(x) x'' = F(x, x', t): the equations of motion hold exactly at every step end, the algorithmic
accelerations ``a`` carry the alpha_m / alpha_f weighting, second-order accuracy, and a spectral
radius ``rho_inf`` at infinite frequency damps the stiff axial modes the physics does not resolve.
Each step is solved by a modified Newton iteration on the true accelerations with the assembled
iteration matrix  J = Mhat + gamma' C_t + beta' K_t  (mass of eq. (23), velocity Jacobian of the
damping, Coriolis and centripetal terms, elastic stiffness K_in), factorised once per step.  The
dependence of the matrices on q is left out of J: it changes the rate of convergence by a factor
of order h^2 * (gravity stiffness) / (crank inertia) ~ 1e-4, not the converged solution.
"""

from __future__ import annotations

import numpy as np

from model_builder.erls.kernels import measure, system
from model_builder.erls.linalg import factor_bordered, solve_bordered
from model_builder.errors import ArgumentError
from model_builder.jit import njit

DEFAULT_RHO_INF = 0.9
# Contraction rate assumed before one is measured: forces a second iteration on the first step.
INITIAL_RATE = 0.5


def gen_alpha_coefficients(rho_inf: float) -> tuple[float, float, float, float]:
    """(alpha_m, alpha_f, gamma, beta) of the generalized-alpha method for spectral radius rho."""
    if not 0.0 <= rho_inf <= 1.0:
        raise ArgumentError("rho_inf", f"expected a spectral radius in [0, 1], got {rho_inf!r}")
    alpha_m = (2.0 * rho_inf - 1.0) / (rho_inf + 1.0)
    alpha_f = rho_inf / (rho_inf + 1.0)
    gamma = 0.5 + alpha_f - alpha_m
    return alpha_m, alpha_f, gamma, 0.25 * (gamma + 0.5) ** 2


@njit
def iteration_matrix(a, Mhat, M, K, MG1, S, MdS, MGud, qd, gp, bp):
    """J = Mhat + gp * dR/dx' + bp * dR/dx (q-dependence of the matrices left out).

    dR/dx' holds the damping and Coriolis matrix on the elastic velocities and, in the qdot
    column, the derivative of the centripetal and Coriolis forces, 2 qdot M dS/dq + 2 M_G1 udot.
    """
    n = Mhat.shape[0]
    z = a.dof_zero
    J = Mhat.copy()
    scq = 0.0
    for i in range(n):
        scq += S[i] * 2.0 * (qd * MdS[i] + MGud[i])
    for j in range(n - 1):
        jj = j if j < z else j + 1
        sc = 0.0
        for i in range(n):
            sc += S[i] * (2.0 * qd * MG1[i, jj] + a.beta * M[i, jj])
        J[n - 1, j] += gp * sc
    for i in range(n - 1):
        ii = i if i < z else i + 1
        for j in range(n - 1):
            jj = j if j < z else j + 1
            cu = 2.0 * qd * MG1[ii, jj] + a.beta * M[ii, jj] + a.gamma * K[ii, jj]
            J[i, j] += gp * cu + bp * K[ii, jj]
        J[i, n - 1] += gp * 2.0 * (qd * MdS[ii] + MGud[ii])
    J[n - 1, n - 1] += gp * scq
    return J


@njit
def advance(a, x, v, acc, xdd, torque, h, n_sub, coef, tol, max_iter, rate):
    """``n_sub`` generalized-alpha steps of size h under a constant torque.

    The last step iterates at least twice so that the contraction rate the stop test relies on
    is measured afresh every call.  Returns ``(x, v, acc, xdd, n_done, n_iter, rate, ok)``; on
    failure the state is the last converged one and ``n_done`` the steps completed.
    """
    n_iter = 0
    for k in range(n_sub):
        x1, v1, acc1, xdd1, it, rate1, ok = gen_alpha_step(
            a, x, v, acc, xdd, torque, h, coef, tol, max_iter, rate, 2 if k == n_sub - 1 else 1)
        n_iter += it
        if not ok:
            return x, v, acc, xdd, k, n_iter, rate, False
        x, v, acc, xdd, rate = x1, v1, acc1, xdd1, rate1
    return x, v, acc, xdd, n_sub, n_iter, rate, True


@njit
def tick(a, gauge_elements, gauge_rows, points, x, v, acc, xdd, torque, h, n_sub, coef, tol,
          max_iter, rate):
    """:func:`advance`, then the sensors at the end: one compiled call per control tick."""
    x, v, acc, xdd, n_done, n_iter, rate, ok = advance(a, x, v, acc, xdd, torque, h, n_sub,
                                                        coef, tol, max_iter, rate)
    alpha, c, xy = measure(a, gauge_elements, gauge_rows, points, x)
    return x, v, acc, xdd, n_done, n_iter, rate, ok, alpha, c, xy


@njit
def gen_alpha_step(a, x, v, acc, xdd, torque, h, coef, tol, max_iter, rate, min_iter):
    """One generalized-alpha step of eq. (23).

    ``coef = (alpha_m, alpha_f, gamma, beta)``.  The iteration matrix is assembled and factorised
    at the predicted state.  The iteration stops when the displacement error left, estimated as
    rate / (1 - rate) times the last correction with the contraction rate of the previous
    iteration (or step), is below ``tol``, after at least ``min_iter`` iterations.  Returns
    ``(x, v, acc, xdd, n_iter, rate, ok)``.
    """
    alpha_m, alpha_f, gam, bet = coef
    bp = h * h * bet * (1.0 - alpha_f) / (1.0 - alpha_m)
    gp = h * gam * (1.0 - alpha_f) / (1.0 - alpha_m)
    bw = a.half_bandwidth
    xdd_new = xdd.copy()
    x_pred = x + h * v + h * h * (0.5 - bet) * acc
    v_pred = v + h * (1.0 - gam) * acc
    norm_old = -1.0
    for it in range(max_iter):
        acc_new = ((1.0 - alpha_f) * xdd_new + alpha_f * xdd - alpha_m * acc) / (1.0 - alpha_m)
        x_new = x_pred + h * h * bet * acc_new
        v_new = v_pred + h * gam * acc_new
        Mhat, F, M, K, MG1, S, MdS, MGud = system(a, x_new, v_new, torque)
        if it == 0:
            J = iteration_matrix(a, Mhat, M, K, MG1, S, MdS, MGud, v_new[-1], gp, bp)
            LU, piv, z, schur, banded = factor_bordered(J, bw)
        r = F.copy()
        for i in range(r.size):
            for j in range(r.size):
                r[i] -= Mhat[i, j] * xdd_new[j]
        delta = solve_bordered(J, LU, piv, z, schur, banded, bw, r)
        xdd_new += delta
        norm = bp * np.max(np.abs(delta))
        if norm_old > 0.0:
            rate = norm / norm_old
        # A correction a thousand times below tolerance is round-off: its ratio to the previous
        # one says nothing about convergence.
        converged = norm < 1e-3 * tol or (rate < 1.0 and rate / (1.0 - rate) * norm < tol)
        if converged and it + 1 >= min_iter:
            acc_new = ((1.0 - alpha_f) * xdd_new + alpha_f * xdd - alpha_m * acc) / (1.0 - alpha_m)
            return (x_pred + h * h * bet * acc_new, v_pred + h * gam * acc_new, acc_new,
                    xdd_new, it + 1, rate, True)
        if rate >= 1.0 and not converged:
            break
        norm_old = norm
    return x, v, acc, xdd, it + 1, 0.5, False
