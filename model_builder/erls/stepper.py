"""The ERLS time step without assembly or allocation: eq. (23) element by element.

The Newton iteration of :mod:`model_builder.erls.integrator` needs the residual of eq. (23),

    r = F - Mhat xdd,   F = [f_in - gamma K ud - K u,  S^T f],
    f = f_g - M dS/dq qdot^2 - 2 qdot M_G1 ud - beta M ud + torque e_A,

which takes only products of the global M, K and M_G1 with a few vectors.  Each product is
formed element by element: the element's global DOFs rotated into its local axes
(T = blockdiag(R, R) of the link angle), the constant local 6x6 matrix applied, the result
rotated back and added (eqs. 16-19).  The global matrices are never assembled; the iteration
matrix J = Mhat + gp dR/dx' + bp dR/dx, once per step, is assembled into its band and q border
only (one rotated 6x6 per element: the combination (1 + gp beta) M + 2 gp qdot theta' G
+ (gp gamma + bp) K).  Every scratch array is preallocated (:func:`~model_builder.erls.packed.
work_arrays`).  The formulas are those of ``system`` and the former dense iteration matrix, so
trajectories agree with a dense implementation to round-off (``tests/test_fast_paths.py``).
"""

from __future__ import annotations

import math

import numpy as np

from model_builder.erls.kernels import sensors
from model_builder.erls.linalg import factor_bordered, solve_bordered
from model_builder.jit import njit
from model_builder.kinematics import closure_derivatives, closure_trig

# Rows of the vector work array.
(W_U, W_UD, W_WV, W_S, W_DS, W_KW, W_MDS, W_MS, W_AM, W_GUD, W_KV, W_GTS, W_R, W_XP, W_VP,
 W_XDD, W_XN, W_VN, W_Z) = range(19)
# Slots of the plant's result array: contraction rate, steps done, Newton iterations, success,
# alpha (rad), C1, C2, C3 (1/m) at the end of the interval, steps since the contraction rate was
# last measured.
A_RATE, A_DONE, A_ITER, A_OK, A_ALPHA, A_C1, A_C2, A_C3, A_RATE_AGE = range(9)
N_OUT = 9
# A step iterates at least twice, measuring the contraction rate its stop test relies on, when
# the rate was last measured this many steps ago (8 ms at the 0.5 ms step: the measured rate
# varies within 5e-9..8e-6 over the paper's step run, smoothly with the state).
RATE_AGE_STEPS = 16


@njit(inline="always")
def rotation_sensitivities(p, q, w):
    """Link angles and rates at ERLS angle q, and S, dS/dq of every DOF into w[W_S], w[W_DS].

    Returns ``(th, d1, c, s)``: link angles (rad), dtheta/dq, and their cosines and sines.
    The point sensitivities are those of :func:`~model_builder.kinematics.point_rates`.
    """
    g = p.geom
    l1 = g[0]
    th, c, s = closure_trig(q, g[0], g[1], g[2], g[3], g[4], g[5])
    d1, d2 = closure_derivatives(c, s, g[0], g[1], g[2])
    S, dS = w[W_S], w[W_DS]
    for i in range(p.n):
        link = p.dof_link[i]
        kind = p.dof_kind[i]
        wl, dw = d1[link], d2[link]
        if kind == 2:
            S[i] = wl
            dS[i] = dw
            continue
        if link == 1:
            sx0, sy0, dsx0, dsy0 = -l1 * s[0], l1 * c[0], -l1 * c[0], -l1 * s[0]
        else:
            sx0 = sy0 = dsx0 = dsy0 = 0.0
        r = p.dof_s[i] * g[link]
        cl, sl = c[link], s[link]
        if kind == 0:
            S[i] = sx0 - r * wl * sl
            dS[i] = dsx0 + r * (-dw * sl - wl * wl * cl)
        else:
            S[i] = sy0 + r * wl * cl
            dS[i] = dsy0 + r * (dw * cl - wl * wl * sl)
    return th, d1, c, s


@njit(inline="always")
def evaluate(p, w, J, x, v, xdd, torque, jacobian, gp, bp):
    """Residual r = F - Mhat xdd of eq. (23) at (x, v) into w[W_R]; with ``jacobian`` also the
    iteration matrix J (band and border; zero elsewhere, as it stays).

    With a = [u'', q''] the residual is, on the elastic rows and on the q row,

        r_u = f_g + torque e_A - M wv - 2 qdot M_G1 ud - K (gamma ud + u),
        r_q = S^T (f_g + torque e_A - M wv - 2 qdot M_G1 ud),
        wv  = qdot^2 dS/dq + beta ud + u'' + q'' S,

    (S^T K = 0: the shape functions carry rigid motions exactly), three element products.
    """
    n = p.n
    m = n - 1
    z = p.dof_zero
    q, qd, aq = x[m], v[m], xdd[m]
    th, d1, c, s = rotation_sensitivities(p, q, w)
    u, ud, wv, kw = w[W_U], w[W_UD], w[W_WV], w[W_KW]
    S, dS = w[W_S], w[W_DS]
    for i in range(m):
        j = i if i < z else i + 1
        u[j] = x[i]
        ud[j] = v[i]
        wv[j] = xdd[i]
    u[z] = ud[z] = wv[z] = 0.0
    for i in range(n):
        wv[i] += qd * qd * dS[i] + p.beta * ud[i] + aq * S[i]
        kw[i] = p.gamma * ud[i] + u[i]
    am, kv = w[W_AM], w[W_KV]
    mds, ms, gud, gts = w[W_MDS], w[W_MS], w[W_GUD], w[W_GTS]
    for i in range(n):
        am[i] = kv[i] = 0.0
    bw = p.half_bandwidth
    cm = 1.0 + gp * p.beta
    ck = gp * p.gamma + bp
    # The rotated combination is the same for every element of a link (equal elements, one
    # rotation per link): computed when the link changes.
    y = np.empty((2, 6, 6)) if jacobian else np.empty((0, 0, 0))
    rotated_link = -1
    if jacobian:
        for i in range(n):
            mds[i] = ms[i] = gud[i] = gts[i] = 0.0
        for i in range(m):
            for j in range(max(0, i - bw), min(m, i + bw + 1)):
                J[i, j] = 0.0
    g = p.gravity
    ed, A, L = p.elem_dofs, p.mats, p.loads
    for e in range(p.elem_link.size):
        link = p.elem_link[e]
        ce, se, we = c[link], s[link], d1[link]
        vud = _local(ud, ed, e, ce, se)
        mw = _matvec(A, e, 0, _local(wv, ed, e, ce, se))
        gv = _matvec(A, e, 2, vud)
        cg = 2.0 * qd * we
        # Gravity (eq. 18): g = (0, -gravity) in the element's axes is (-g s, -g c).
        t = (mw[0] + cg * gv[0] + g * (L[e, 0, 0] * se + L[e, 0, 1] * ce),
             mw[1] + cg * gv[1] + g * (L[e, 1, 0] * se + L[e, 1, 1] * ce),
             mw[2] + cg * gv[2] + g * (L[e, 2, 0] * se + L[e, 2, 1] * ce),
             mw[3] + cg * gv[3] + g * (L[e, 3, 0] * se + L[e, 3, 1] * ce),
             mw[4] + cg * gv[4] + g * (L[e, 4, 0] * se + L[e, 4, 1] * ce),
             mw[5] + cg * gv[5] + g * (L[e, 5, 0] * se + L[e, 5, 1] * ce))
        _scatter(am, ed, e, ce, se, t, 1.0)
        _scatter(kv, ed, e, ce, se, _matvec(A, e, 1, _local(kw, ed, e, ce, se)), 1.0)
        if jacobian:
            vs = _local(S, ed, e, ce, se)
            _scatter(ms, ed, e, ce, se, _matvec(A, e, 0, vs), 1.0)
            _scatter(mds, ed, e, ce, se, _matvec(A, e, 0, _local(dS, ed, e, ce, se)), 1.0)
            _scatter(gud, ed, e, ce, se, gv, we)
            _scatter(gts, ed, e, ce, se, _matvec_t(A, e, 2, vs), we)
            if link != rotated_link or not p.uniform:
                _rotated(y[0], y[1], e, ce, se, A, cm, ck, gp * cg)
                rotated_link = link
            _add_block(J, y[1], ed, e, z)
    for i in range(n):
        lm = p.lump_mass[i]
        if lm != 0.0:
            am[i] += lm * wv[i]
            if p.dof_kind[i] == 1:
                am[i] += lm * g
            if jacobian:
                mds[i] += lm * dS[i]
                ms[i] += lm * S[i]
    am[p.dof_a] -= torque
    r = w[W_R]
    rq = 0.0
    for i in range(n):
        rq -= S[i] * am[i]
        if i != z:
            r[i if i < z else i - 1] = -am[i] - kv[i]
    r[m] = rq
    if jacobian:
        sms = scq = 0.0
        for i in range(n):
            sms += S[i] * ms[i]
            scq += S[i] * 2.0 * (qd * mds[i] + gud[i])
        for i in range(m):
            ii = i if i < z else i + 1
            J[i, i] += cm * p.lump_mass[ii]
            J[i, m] = ms[ii] + gp * 2.0 * (qd * mds[ii] + gud[ii])
            J[m, i] = ms[ii] * cm + gp * 2.0 * qd * gts[ii]
        J[m, m] = sms + gp * scq


@njit
def _local(g, ed, e, c, s):
    """T g_e: element e's global DOF values (0 where fixed, ``ed`` = elem_dofs) in its local
    axes."""
    v0 = g[ed[e, 0]] if ed[e, 0] >= 0 else 0.0
    v1 = g[ed[e, 1]] if ed[e, 1] >= 0 else 0.0
    v2 = g[ed[e, 2]] if ed[e, 2] >= 0 else 0.0
    v3 = g[ed[e, 3]] if ed[e, 3] >= 0 else 0.0
    v4 = g[ed[e, 4]] if ed[e, 4] >= 0 else 0.0
    v5 = g[ed[e, 5]] if ed[e, 5] >= 0 else 0.0
    return (c * v0 + s * v1, -s * v0 + c * v1, v2, c * v3 + s * v4, -s * v3 + c * v4, v5)


@njit
def _row(A, e, k, i, v):
    return (A[e, k, i, 0] * v[0] + A[e, k, i, 1] * v[1] + A[e, k, i, 2] * v[2]
            + A[e, k, i, 3] * v[3] + A[e, k, i, 4] * v[4] + A[e, k, i, 5] * v[5])


@njit
def _col(A, e, k, i, v):
    return (A[e, k, 0, i] * v[0] + A[e, k, 1, i] * v[1] + A[e, k, 2, i] * v[2]
            + A[e, k, 3, i] * v[3] + A[e, k, 4, i] * v[4] + A[e, k, 5, i] * v[5])


@njit
def _matvec(A, e, k, v):
    """A[e, k] v for the 6x6 matrices A[e, k] and a 6-tuple v."""
    return (_row(A, e, k, 0, v), _row(A, e, k, 1, v), _row(A, e, k, 2, v),
            _row(A, e, k, 3, v), _row(A, e, k, 4, v), _row(A, e, k, 5, v))


@njit
def _matvec_t(A, e, k, v):
    """A[e, k]^T v for the 6x6 matrices A[e, k] and a 6-tuple v."""
    return (_col(A, e, k, 0, v), _col(A, e, k, 1, v), _col(A, e, k, 2, v),
            _col(A, e, k, 3, v), _col(A, e, k, 4, v), _col(A, e, k, 5, v))


@njit
def _scatter(out, ed, e, c, s, loc, weight):
    """out[dofs of element e] += weight * T^T loc."""
    vals = (c * loc[0] - s * loc[1], s * loc[0] + c * loc[1], loc[2],
            c * loc[3] - s * loc[4], s * loc[3] + c * loc[4], loc[5])
    for k in range(6):
        d = ed[e, k]
        if d >= 0:
            out[d] += weight * vals[k]


@njit
def _rotated(y, out, e, c, s, A, cm, ck, cg):
    """out = T^T (cm Me + ck Ke + cg Ge) T of element e (``A[e]`` = Me, Ke, Ge); ``y`` is a
    6x6 scratch.  T = blockdiag(R, R), R = [[c, s, 0], [-s, c, 0], [0, 0, 1]], written out as
    in :func:`~model_builder.erls.kernels.rotate_add`."""
    for k in range(6):
        for o in (0, 3):
            x0 = cm * A[e, 0, k, o] + ck * A[e, 1, k, o] + cg * A[e, 2, k, o]
            x1 = cm * A[e, 0, k, o + 1] + ck * A[e, 1, k, o + 1] + cg * A[e, 2, k, o + 1]
            y[k, o] = x0 * c - x1 * s
            y[k, o + 1] = x0 * s + x1 * c
            y[k, o + 2] = cm * A[e, 0, k, o + 2] + ck * A[e, 1, k, o + 2] + cg * A[e, 2, k, o + 2]
    for o in (0, 3):
        for j in range(6):
            out[o, j] = c * y[o, j] - s * y[o + 1, j]
            out[o + 1, j] = s * y[o, j] + c * y[o + 1, j]
            out[o + 2, j] = y[o + 2, j]


@njit
def _add_block(J, blk, ed, e, z):
    """J[dofs, dofs] += blk on element e's independent DOFs (the zeroed one skipped)."""
    for i in range(6):
        di = ed[e, i]
        if di < 0 or di == z:
            continue
        row = di if di < z else di - 1
        for j in range(6):
            dj = ed[e, j]
            if dj >= 0 and dj != z:
                J[row, dj if dj < z else dj - 1] += blk[i, j]


@njit(inline="always")
def gen_alpha_step(p, w, JL, z_vec, x, v, acc, xdd, torque, h, rate, min_iter):
    """One generalized-alpha step of eq. (23), in place on (x, v, acc, xdd) when it converges.

    The iteration matrix is assembled and factorised at the predicted state.  The iteration
    stops when the displacement error left, estimated as rate / (1 - rate) times the last
    correction with the contraction rate of the previous iteration (or step), is below the
    tolerance, after at least ``min_iter`` iterations.  Returns ``(n_iter, rate, ok)``; on
    failure the state is left as it was.
    """
    alpha_m, alpha_f, gam, bet = p.coef[0], p.coef[1], p.coef[2], p.coef[3]
    bp = h * h * bet * (1.0 - alpha_f) / (1.0 - alpha_m)
    gp = h * gam * (1.0 - alpha_f) / (1.0 - alpha_m)
    n = p.n
    J, LU = JL[0], JL[1]
    xp, vp, xn, vn, xdd_new, r = w[W_XP], w[W_VP], w[W_XN], w[W_VN], w[W_XDD], w[W_R]
    for i in range(n):
        xp[i] = x[i] + h * v[i] + h * h * (0.5 - bet) * acc[i]
        vp[i] = v[i] + h * (1.0 - gam) * acc[i]
        xdd_new[i] = xdd[i]
    norm_old = -1.0
    schur = 0.0
    piv = np.empty(0, dtype=np.int64)
    for it in range(p.max_iter):
        for i in range(n):
            a_new = ((1.0 - alpha_f) * xdd_new[i] + alpha_f * xdd[i] - alpha_m * acc[i]) \
                / (1.0 - alpha_m)
            xn[i] = xp[i] + h * h * bet * a_new
            vn[i] = vp[i] + h * gam * a_new
        evaluate(p, w, J, xn, vn, xdd_new, torque, it == 0, gp, bp)
        if it == 0:
            schur, piv = factor_bordered(J, LU, z_vec, p.half_bandwidth)
        solve_bordered(J, LU, z_vec, schur, piv, p.half_bandwidth, r)
        norm = 0.0
        for i in range(n):
            xdd_new[i] += r[i]
            norm = max(norm, abs(r[i]))
        norm *= bp
        if norm_old > 0.0:
            rate = norm / norm_old
        # A correction a thousand times below tolerance is round-off: its ratio to the previous
        # one says nothing about convergence.
        converged = norm < 1e-3 * p.tol or (rate < 1.0 and rate / (1.0 - rate) * norm < p.tol)
        if converged and it + 1 >= min_iter:
            for i in range(n):
                acc[i] = ((1.0 - alpha_f) * xdd_new[i] + alpha_f * xdd[i] - alpha_m * acc[i]) \
                    / (1.0 - alpha_m)
                x[i] = xp[i] + h * h * bet * acc[i]
                v[i] = vp[i] + h * gam * acc[i]
                xdd[i] = xdd_new[i]
            return it + 1, rate, True
        if rate >= 1.0 and not converged:
            return it + 1, 0.5, False
        norm_old = norm
    return p.max_iter, 0.5, False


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
    m = p.n - 1
    u = w[W_U]
    for i in range(m):
        u[i if i < p.dof_zero else i + 1] = x[i]
    u[p.dof_zero] = 0.0
    alpha, curv = sensors(p, p.gauge_elements, p.gauge_rows, x[m], u)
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
