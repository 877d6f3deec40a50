"""Eq. (23) of [Trevisani 2003], written once: its residual element by element, and the
iteration matrices of the implicit integrators.

With ``v = S qdot + udot`` (eq. 3) and ``r'' = S qddot + S' qdot^2`` (eq. 5) the model is

    M (r'' + u'') + (2 M_G + beta M + gamma K) u' + K u = f_g + f        (21)
    S^T M (r'' + u'') + S^T (2 M_G + beta M) u' = S^T (f_g + f)           (22)

assembled in the matrix form (23), Mhat [u_in'', q''] = [t_in, S^T t], with the motor torque in
``f`` on the crank rotation at A.  :func:`evaluate` gives its residual r = F - Mhat a at a state
(x, x') and accelerations ``a = [u_in'', q'']``,

    r_u = f_g + torque e_A - M wv - 2 qdot M_G1 ud - K (gamma ud + u),
    r_q = S^T (f_g + torque e_A - M wv - 2 qdot M_G1 ud),
    wv  = qdot^2 dS/dq + beta ud + u'' + q'' S,

(S^T K = 0: the shape functions carry rigid motions exactly), by three element products
(:mod:`~model_builder.erls.element`), the global matrices never assembled; and, when asked,
iteration matrices m0 Mhat + g C_t + b K_t, with C_t = -dr/dx' and K_t = -dr/dx the velocity
Jacobian (damping, Coriolis and centripetal terms) and the elastic stiffness (the q-dependence
of the matrices left out), assembled into their band and q border only, one pass over the
elements per matrix (one rotated 6x6 per element, or per link when its elements are equal).
Everything else derives from it: the time step of :mod:`~model_builder.erls.stepper`, and
:func:`~model_builder.erls.kernels.system` (Mhat and F, hence statics, modes and the observer's
gains).
"""

from __future__ import annotations

import numpy as np

from model_builder.erls.element import (add_block, dof_sensitivities, gravity_load, local,
                                        matvec, matvec_t, rotate, scatter)
from model_builder.erls.mesh import GYRO, LOAD, MASS, STIFF
from model_builder.jit import njit
from model_builder.kinematics import closure_derivatives, closure_trig

# Rows of the vector work array that evaluate uses (the stepper's own rows follow).
W_U, W_UD, W_WV, W_S, W_DS, W_KW, W_MDS, W_MS, W_AM, W_GUD, W_KV, W_GTS, W_R = range(13)
N_RESIDUAL_VECTORS = 13


@njit(inline="always")
def evaluate(a, w, J, x, v, acc, torque, n_mat, m0, g, b):
    """Residual r = F - Mhat acc of eq. (23) at (x, v) into w[W_R]; and the iteration matrices
    J[k] = m0[k] Mhat + g[k] C_t + b[k] K_t for k < ``n_mat`` (band and border; zero elsewhere,
    as they stay).

    ``a`` is the model's :class:`~model_builder.erls.mesh.ErlsArrays`, ``w`` the work vectors
    (rows W_*), ``x = [u_in, q]`` (m, rad), ``v`` its rate, ``acc`` the accelerations, the
    torque on the crank in N m; ``m0``, ``g``, ``b`` are 3-tuples.  Returns nothing.
    """
    n = a.n
    m = n - 1
    z = a.dof_zero
    q, qd, aq = x[m], v[m], acc[m]
    geom = a.geom
    th, c, s = closure_trig(q, geom[0], geom[1], geom[2], geom[3], geom[4], geom[5])
    d1, d2 = closure_derivatives(c, s, geom[0], geom[1], geom[2])
    S, dS = w[W_S], w[W_DS]
    dof_sensitivities(geom, a.dof_link, a.dof_kind, a.dof_s, c, s, d1, d2, S, dS)
    u, ud, wv, kw = w[W_U], w[W_UD], w[W_WV], w[W_KW]
    for i in range(m):
        j = i if i < z else i + 1
        u[j] = x[i]
        ud[j] = v[i]
        wv[j] = acc[i]
    u[z] = ud[z] = wv[z] = 0.0
    for i in range(n):
        wv[i] += qd * qd * dS[i] + a.beta * ud[i] + aq * S[i]
        kw[i] = a.gamma * ud[i] + u[i]
    am, kv = w[W_AM], w[W_KV]
    mds, ms, gud, gts = w[W_MDS], w[W_MS], w[W_GUD], w[W_GTS]
    for i in range(n):
        am[i] = kv[i] = 0.0
    if n_mat > 0:
        for i in range(n):
            mds[i] = ms[i] = gud[i] = gts[i] = 0.0
    gravity = a.gravity
    ed, A, L = a.elem_dofs, a.mats, a.loads
    for e in range(a.elem_link.size):
        link = a.elem_link[e]
        ce, se, we = c[link], s[link], d1[link]
        vud = local(ud, ed, e, ce, se)
        mw = matvec(A, e, MASS, local(wv, ed, e, ce, se))
        gv = matvec(A, e, GYRO, vud)
        fg = gravity_load(L, e, LOAD, ce, se, gravity)
        cg = 2.0 * qd * we
        t = (mw[0] + cg * gv[0] - fg[0], mw[1] + cg * gv[1] - fg[1],
             mw[2] + cg * gv[2] - fg[2], mw[3] + cg * gv[3] - fg[3],
             mw[4] + cg * gv[4] - fg[4], mw[5] + cg * gv[5] - fg[5])
        scatter(am, ed, e, ce, se, t, 1.0)
        scatter(kv, ed, e, ce, se, matvec(A, e, STIFF, local(kw, ed, e, ce, se)), 1.0)
        if n_mat > 0:
            vs = local(S, ed, e, ce, se)
            scatter(ms, ed, e, ce, se, matvec(A, e, MASS, vs), 1.0)
            scatter(mds, ed, e, ce, se, matvec(A, e, MASS, local(dS, ed, e, ce, se)), 1.0)
            scatter(gud, ed, e, ce, se, gv, we)
            scatter(gts, ed, e, ce, se, matvec_t(A, e, GYRO, vs), we)
    for i in range(n):
        lm = a.lump_mass[i]
        if lm != 0.0:
            am[i] += lm * wv[i]
            if a.dof_kind[i] == 1:
                am[i] += lm * gravity
            if n_mat > 0:
                mds[i] += lm * dS[i]
                ms[i] += lm * S[i]
    am[a.dof_a] -= torque
    r = w[W_R]
    rq = 0.0
    for i in range(n):
        rq -= S[i] * am[i]
        if i != z:
            r[i if i < z else i - 1] = -am[i] - kv[i]
    r[m] = rq
    if n_mat > 0:
        sms = scq = 0.0
        for i in range(n):
            sms += S[i] * ms[i]
            scq += S[i] * 2.0 * (qd * mds[i] + gud[i])
    y = np.empty((2, 6, 6))
    for k in range(n_mat):
        Jk, mk, gk = J[k], m0[k], g[k]
        cm = mk + gk * a.beta
        ck = gk * a.gamma + b[k]
        bw = a.half_bandwidth
        for i in range(m):
            for j in range(max(0, i - bw), min(m, i + bw + 1)):
                Jk[i, j] = 0.0
        # The rotated combination is the same for every element of a link (equal elements,
        # one rotation per link): computed when the link changes.
        rotated_link = -1
        for e in range(a.elem_link.size):
            link = a.elem_link[e]
            if link != rotated_link or not a.uniform:
                rotate(y[1], y[0], A, e, MASS, (cm, ck, gk * 2.0 * qd * d1[link]), c[link],
                       s[link])
                rotated_link = link
            add_block(Jk, y[1], ed, e, z)
        for i in range(m):
            ii = i if i < z else i + 1
            Jk[i, i] += cm * a.lump_mass[ii]
            Jk[i, m] = mk * ms[ii] + gk * 2.0 * (qd * mds[ii] + gud[ii])
            Jk[m, i] = ms[ii] * cm + gk * 2.0 * qd * gts[ii]
        Jk[m, m] = mk * sms + gk * scq
