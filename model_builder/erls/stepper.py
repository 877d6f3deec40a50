"""The ERLS time step: the integrators of eq. (23) over preallocated arrays, and the tick.

Every step solves eq. (23) through its residual r = F - Mhat a and iteration matrices
(:func:`~model_builder.erls.residual.evaluate`, element by element: the global matrices are
never assembled) with a modified Newton iteration whose matrix J = Mhat + gp C_t + bp K_t is
assembled into its band and q border once per step and factorised by the bordered banded LU of
:mod:`~model_builder.erls.linalg`.  Every scratch array is preallocated (:func:`work_arrays`),
so a step allocates nothing but a 6x6 scratch per residual.  The generalized-alpha step of
:mod:`~model_builder.erls.integrator` is :func:`gen_alpha_step`; :func:`tick` advances a
zero-order-hold interval by the fewest equal steps not above the plant's largest step.
"""

from __future__ import annotations

import math

import numpy as np

from model_builder.erls.kernels import sensors
from model_builder.erls.linalg import factor_bordered, solve_bordered
from model_builder.erls.residual import N_RESIDUAL_VECTORS, W_R, W_U, evaluate
from model_builder.jit import njit

# Rows of the vector work array after those of the residual: the predicted state, the true
# accelerations being solved for, the iterate, the bordered solve's scratch.
W_XP, W_VP, W_XDD, W_XN, W_VN, W_Z = range(N_RESIDUAL_VECTORS, N_RESIDUAL_VECTORS + 6)
N_WORK_VECTORS = N_RESIDUAL_VECTORS + 6
# Slots of the matrix work array: the iteration matrix and its factors.
M_J, M_LU = 0, 1
N_WORK_MATRICES = 2
# Slots of the plant's result array: contraction rate, steps done, Newton iterations, success,
# alpha (rad), C1, C2, C3 (1/m) at the end of the interval, steps since the contraction rate was
# last measured.
A_RATE, A_DONE, A_ITER, A_OK, A_ALPHA, A_C1, A_C2, A_C3, A_RATE_AGE = range(9)
N_OUT = 9
# A step iterates at least twice, measuring the contraction rate its stop test relies on, when
# the rate was last measured this many steps ago (8 ms at the 0.5 ms step: the measured rate
# varies within 5e-9..8e-6 over the paper's step run, smoothly with the state).
RATE_AGE_STEPS = 16


def work_arrays(n: int) -> tuple[np.ndarray, np.ndarray]:
    """``(vectors, matrices)``: the scratch of a step of a model with ``n`` elastic DOFs, of
    shape (N_WORK_VECTORS, n) and (N_WORK_MATRICES, n, n); the matrices stay zero outside their
    band and border, so they are also the dense matrices."""
    return np.zeros((N_WORK_VECTORS, n)), np.zeros((N_WORK_MATRICES, n, n))


@njit(inline="always")
def gen_alpha_step(p, w, JL, z_vec, x, v, acc, xdd, torque, h, rate, min_iter):
    """One generalized-alpha step of eq. (23), in place on (x, v, acc, xdd) when it converges.

    The iteration matrix is assembled and factorised at the predicted state.  The iteration
    stops when the displacement error left, estimated as rate / (1 - rate) times the last
    correction with the contraction rate of the previous iteration (or step), is below the
    tolerance, after at least ``min_iter`` iterations; it fails when a correction is not
    smaller than the one before it.  Returns ``(n_iter, rate, ok)``; on
    failure the state is left as it was.
    """
    a, settings = p.a, p.s
    coef = settings.coef
    alpha_m, alpha_f, gam, bet = coef[0], coef[1], coef[2], coef[3]
    bp = h * h * bet * (1.0 - alpha_f) / (1.0 - alpha_m)
    gp = h * gam * (1.0 - alpha_f) / (1.0 - alpha_m)
    n = a.n
    J, LU = JL[M_J], JL[M_LU]
    xp, vp, xn, vn, xdd_new, r = w[W_XP], w[W_VP], w[W_XN], w[W_VN], w[W_XDD], w[W_R]
    for i in range(n):
        xp[i] = x[i] + h * v[i] + h * h * (0.5 - bet) * acc[i]
        vp[i] = v[i] + h * (1.0 - gam) * acc[i]
        xdd_new[i] = xdd[i]
    norm_old = -1.0
    schur = 0.0
    piv = np.empty(0, dtype=np.int64)
    for it in range(settings.max_iter):
        for i in range(n):
            a_new = ((1.0 - alpha_f) * xdd_new[i] + alpha_f * xdd[i] - alpha_m * acc[i]) \
                / (1.0 - alpha_m)
            xn[i] = xp[i] + h * h * bet * a_new
            vn[i] = vp[i] + h * gam * a_new
        evaluate(a, w, JL, xn, vn, xdd_new, torque, 1 if it == 0 else 0, (1.0, 0.0, 0.0),
                 (gp, 0.0, 0.0), (bp, 0.0, 0.0))
        if it == 0:
            schur, piv = factor_bordered(J, LU, z_vec, a.half_bandwidth)
        solve_bordered(J, LU, z_vec, schur, piv, a.half_bandwidth, r)
        norm = 0.0
        for i in range(n):
            xdd_new[i] += r[i]
            norm = max(norm, abs(r[i]))
        norm *= bp
        if norm_old > 0.0:
            rate = norm / norm_old
        # A correction a thousand times below tolerance is round-off: its ratio to the previous
        # one says nothing about convergence.
        converged = norm < 1e-3 * settings.tol or (rate < 1.0
                                                   and rate / (1.0 - rate) * norm < settings.tol)
        if converged and it + 1 >= min_iter:
            for i in range(n):
                acc[i] = ((1.0 - alpha_f) * xdd_new[i] + alpha_f * xdd[i] - alpha_m * acc[i]) \
                    / (1.0 - alpha_m)
                x[i] = xp[i] + h * h * bet * acc[i]
                v[i] = vp[i] + h * gam * acc[i]
                xdd[i] = xdd_new[i]
            return it + 1, rate, True
        # Diverging, judged on a rate this step measured: at its first iteration ``rate`` is the
        # previous step's, and at rest that is a ratio of two round-off corrections (1e-20 to
        # 1e-17 m), any value: 1.46 failed the first step of a 0.3 N m torque step at 62.5 us,
        # whose own iterations contract at 2e-8.
        if it > 0 and rate >= 1.0 and not converged:
            return it + 1, 0.5, False
        norm_old = norm
    return settings.max_iter, 0.5, False


@njit(inline="always")
def advance_state(p, w, JL, st, torque, h, n_sub, rate, age):
    """``n_sub`` generalized-alpha steps of size h under a constant torque, in place on the state
    rows ``st = [x, v, acc, xdd]``.

    ``rate`` is the last measured contraction rate, ``age`` the steps since it was measured; a
    step iterates at least twice when ``age`` has reached :data:`RATE_AGE_STEPS`, so the rate
    the stop test relies on is never older than that.  Returns ``(n_done, n_iter, rate, age,
    ok)``; on failure the state is the last converged one and ``n_done`` the steps completed.
    """
    n_iter = 0
    z_vec = w[W_Z]
    x, v, acc, xdd = st[0], st[1], st[2], st[3]
    for k in range(n_sub):
        it, rate1, ok = gen_alpha_step(p, w, JL, z_vec, x, v, acc, xdd, torque, h, rate,
                                       2 if age >= RATE_AGE_STEPS else 1)
        n_iter += it
        if not ok:
            return k, n_iter, rate, age, False
        rate = rate1
        age = 0 if it >= 2 else age + 1
    return n_sub, n_iter, rate, age, True


@njit(inline="always")
def read_sensors(p, w, x, out):
    """alpha (rad) and C1..C3 (1/m) at ``x = [u_in, q]`` into out[0:4]."""
    a = p.a
    m = a.n - 1
    u = w[W_U]
    for i in range(m):
        u[i if i < a.dof_zero else i + 1] = x[i]
    u[a.dof_zero] = 0.0
    alpha, curv = sensors(a, a.gauge_elements, a.gauge_rows, x[m], u)
    out[0] = alpha
    out[1], out[2], out[3] = curv[0], curv[1], curv[2]


@njit(inline="always")
def tick(p, st, w, JL, out, torque, dt, max_step):
    """One zero-order-hold interval ``dt`` of the plant ``p`` (:class:`~model_builder.erls.
    packed.Packed`): the fewest equal steps not above ``max_step``, then the sensors.

    ``out`` (:data:`N_OUT` slots) holds the contraction rate and its age on entry and every A_*
    slot on return.  Inlined into :func:`~model_builder.erls.plant.driven`, the one compiled
    function that holds the step: a call that passes the unpacked view costs ~0.4 us in
    reference counting alone.
    """
    n_sub = max(1, math.ceil(dt / max_step - 1e-9))
    h = dt / n_sub
    n_done, n_iter, rate, age, ok = advance_state(p, w, JL, st, torque, h, n_sub, out[A_RATE],
                                                  out[A_RATE_AGE])
    out[A_RATE], out[A_RATE_AGE] = rate, age
    out[A_DONE], out[A_ITER], out[A_OK] = n_done, n_iter, 1.0 if ok else 0.0
    if ok:
        read_sensors(p, w, st[0], out[A_ALPHA:])
