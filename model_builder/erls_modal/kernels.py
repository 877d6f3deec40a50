"""Compiled kernels of the modal ERLS twin: the reduced eq. (23), its time step, its sensors.

The state is ``x = [eta, q]`` -- the ``m_s`` slow elastic coordinates and the ERLS angle --
and its rate ``v``; the fast coordinates follow their loads statically and enter the sensors
only (eq. (M9) of ``docs/architecture.md``).  The coefficient rows of
:mod:`~model_builder.erls_modal.reduction` are interpolated between the two grid poses around
q once per step, at its start (:func:`freeze`): the matrices (stiffness, Coriolis, transport),
which change by a fraction of 1e-4 over a step, held; the load vectors and the mass's q column,
which carry the rigid dynamics, as their value and slope there, so that every stage reads
them at its own pose.  The reduced mass is the identity on the elastic block (the basis is M_uu-orthonormal)
bordered by its q row and column, so the accelerations come from a bordered solve in O(m_s)
after the right-hand side's O(m_s^2) (eq. (M8)).  Without axial modes and with the stiff static
shapes left to the fast block, the slow system is integrated by an explicit Runge-Kutta method
of order 4: the six-stage :data:`RK64_A`, :data:`RK64_B` (one step per 2 ms tick, the
default) or the classical four-stage one (two steps of 1 ms, the reference), eq. (M11).
"""

from __future__ import annotations

import math

import numpy as np

from model_builder.friction import friction_torque_k
from model_builder.jit import njit

# Rows of the work array: stage state x and v, stage accelerations, the sums of the stage
# rates and accelerations, the right-hand side, the mass's q column and q row of eq. (M8), a
# scratch vector, the fast coordinates, the matrices frozen over a step (flattened).
W_X, W_V, W_A, W_SV, W_SA, W_RHS, W_COL, W_MQ, W_Y, W_XI, W_FROZEN = range(11)
# ... then the stage rates and accelerations of the six-stage scheme (rows W_KV + i, W_KA + i).
W_KV, W_KA = 11, 17
N_WORK = 23
# Slots of the result of a tick: success, steps done, alpha (rad), C1, C2, C3 (1/m), the ERLS
# angle of the last good state (rad) and why a step failed (FAIL_*).
M_OK, M_DONE, M_ALPHA, M_C1, M_C2, M_C3, M_Q, M_WHY = range(8)
N_MODAL_OUT = 8
FAIL_NONE, FAIL_OFF_GRID, FAIL_NOT_FINITE = 0, 1, 2
# Slots of the settings array: grid start q0 (rad), grid step (rad), poses, m (all elastic
# coordinates), m_s (the slow ones), transport terms (1/0), Rayleigh beta (1/s) and gamma (s),
# largest Runge-Kutta step (s), friction Tc (N m), b (N m s/rad), w_s (rad/s), friction
# samples per interval, the Runge-Kutta scheme (SCHEME_*).
(S_Q0, S_DQ, S_POSES, S_M, S_MS, S_TRANSPORT, S_BETA, S_GAMMA, S_MAX_STEP, S_COULOMB,
 S_VISCOUS, S_SMOOTHING, S_DIVISIONS, S_SCHEME) = range(14)
N_SETTINGS = 14
SCHEME_RK4, SCHEME_RK64 = 0, 1
# The six-stage explicit Runge-Kutta method of order 4 (eq. (M11) of docs/architecture.md):
# the eight order conditions of order 4 hold, and its stability polynomial is the order-4
# Taylor polynomial plus 0.0061 z^5 + 0.000975 z^6, stable on the imaginary axis up to
# |z| = 4.61 (classical RK4: 2.83) -- the slow block's stiffest static shape at 2 ms is at
# 3.5 -- with a phase error of -0.11 % and an amplitude 0.99906 per step at w h = 0.92 (the
# crank mode at 2 ms; RK4 at 2 ms: -0.43 %, 0.99623).  Solved for by
# benchmarks/erls_modal_scheme.py; tests/test_erls_modal.py checks both properties.
RK64_A = np.array([
    [0.0, 0.0, 0.0, 0.0, 0.0],
    [0.4126475522849498, 0.0, 0.0, 0.0, 0.0],
    [-0.0456474780083382, 0.35178639451943794, 0.0, 0.0, 0.0],
    [0.13099554508634464, -0.04698356654356177, 0.3267793020947913, 0.0, 0.0],
    [0.05642347907632055, 0.28873954320840634, 0.11156379169131338, 0.35419773986360953, 0.0],
    [0.0862145553036964, 0.2707530287500344, 0.11940443837656094, 0.1681017885499174,
     0.2396565381486131]])
RK64_B = np.array([0.1229222343115309, 0.1538924767260545, 0.12061516866644428,
                   0.26689334162410167, 0.09354226643366202, 0.24213451223820667])


@njit
def block_offsets(m, ms):
    """Start of each block of :data:`~model_builder.erls_modal.reduction.BLOCKS` in a pose's
    row for ``m`` elastic coordinates of which ``ms`` are slow, and the row's size."""
    r = m + 1
    g, b, c, mq = 0, r, 2 * r, 3 * r
    slopes = 4 * r
    k = 8 * r
    k_slopes = k + ms * ms
    cor = k_slopes + ms * ms
    a1 = cor + ms * r
    tv = a1 + ms * r
    tvv = tv + ms * r
    comp = tvv + ms * r
    sens = comp + (m - ms) * (m - ms)
    return g, b, c, mq, slopes, k, k_slopes, cor, a1, tv, tvv, comp, sens, sens + 4 * m


@njit
def work_size(m):
    """Length of a row of the work array for ``m`` elastic coordinates."""
    return 5 * (m + 1) * m + 8 * (m + 1) + 2


@njit
def pose_index(settings, q):
    """``(j, w)``: the row at ERLS angle q is (1 - w) row j + w row j + 1; j = -1 when q is
    off the grid (or not finite)."""
    s = (q - settings[S_Q0]) / settings[S_DQ]
    n = int(settings[S_POSES])
    if not (s >= 0.0 and s <= n - 1):
        return -1, 0.0
    j = min(int(s), n - 2)
    return j, s - j


@njit
def hermite_weights(w, h):
    """Weights of the cubic Hermite polynomial on a grid interval of ``h`` (rad) at fraction w:
    ``(a0, b0, a1, b1)``, the value being a0 v0 + b0 s0 + a1 v1 + b1 s1 for the two poses'
    values v and slopes s (per rad)."""
    w2 = w * w
    w3 = w2 * w
    return (2.0 * w3 - 3.0 * w2 + 1.0, h * (w3 - 2.0 * w2 + w), 3.0 * w2 - 2.0 * w3,
            h * (w3 - w2))


@njit
def hermite_slope_weights(w, h):
    """Weights of the q-derivative of :func:`hermite_weights`' polynomial (per rad)."""
    w2 = w * w
    return ((6.0 * w2 - 6.0 * w) / h, 3.0 * w2 - 4.0 * w + 1.0, (6.0 * w - 6.0 * w2) / h,
            3.0 * w2 - 2.0 * w)


@njit
def hermite(rows, j, hw, value, slope):
    """The entry at offset ``value`` of the rows (its slope at offset ``slope``) between poses j
    and j + 1, by the weights ``hw`` of :func:`hermite_weights`."""
    return (hw[0] * rows[j, value] + hw[1] * rows[j, slope] + hw[2] * rows[j + 1, value]
            + hw[3] * rows[j + 1, slope])


@njit
def load_vector(rows, settings, j, w, block, i):
    """Entry i of load vector ``block`` (0 gravity, 1 torque, 2 centripetal, 3 the mass's q
    column) at (j, w), by :func:`hermite`."""
    r = int(settings[S_M]) + 1
    return hermite(rows, j, hermite_weights(w, settings[S_DQ]), block * r + i,
                   (4 + block) * r + i)


@njit
def frozen_width(settings):
    """Columns of a row of the frozen matrix: stiffness, Coriolis (and the two transport
    blocks) over the slow coordinates."""
    return (4 if settings[S_TRANSPORT] != 0.0 else 2) * int(settings[S_MS])


@njit
def frozen_loads(settings):
    """Where the frozen matrices start in ``Z`` (after the pose and the load vectors)."""
    return 1 + 8 * (int(settings[S_MS]) + 1)


@njit
def freeze(rows, settings, j, w, Z):
    """What a step holds over its length, at its start (j, w), into ``Z``: the ERLS angle q0
    there; per dynamic row (slow rows, then the q row) the four load vectors' values and
    slopes at q0 (a step reads them as value + slope (q - q0): over 1 ms the pose moves by
    ~6e-3 rad, and that line is within (q - q0)^2 / 2 of the Hermite polynomial, eq. (M7));
    then the matrices over the slow coordinates row by row, ``[K, C, T_v, T_vv]`` (stiffness --
    zero on the q row --, Coriolis, the transport blocks when on), then the mass block
    ``A_1``."""
    m, ms = int(settings[S_M]), int(settings[S_MS])
    _, _, _, _, _, k, ks, cor, a1, tv, tvv, _, _, _ = block_offsets(m, ms)
    width = frozen_width(settings)
    n_blocks = width // ms
    h = settings[S_DQ]
    hw, hs = hermite_weights(w, h), hermite_slope_weights(w, h)
    r = m + 1
    Z[0] = settings[S_Q0] + (j + w) * h
    for d in range(ms + 1):
        for blk in range(4):
            o = 1 + 8 * d + 2 * blk
            Z[o] = hermite(rows, j, hw, blk * r + d, (4 + blk) * r + d)
            Z[o + 1] = hermite(rows, j, hs, blk * r + d, (4 + blk) * r + d)
    base = frozen_loads(settings)
    for d in range(ms + 1):
        o = base + d * width
        for jj in range(ms):
            # the stiffness by its Hermite polynomial: its entries change fastest with the
            # pose (a static shape's frequency by 2x over the grid), and an error in them
            # couples the slow shapes
            Z[o + jj] = 0.0 if d == ms else hermite(rows, j, hw, k + d * ms + jj,
                                                    ks + d * ms + jj)
        for blk in range(1, n_blocks):
            start = cor if blk == 1 else tv if blk == 2 else tvv
            for jj in range(ms):
                src = start + d * ms + jj
                Z[o + blk * ms + jj] = rows[j, src] + w * (rows[j + 1, src] - rows[j, src])
    if n_blocks == 4:
        base += (ms + 1) * width
        for i in range((ms + 1) * ms):
            Z[base + i] = rows[j, a1 + i] + w * (rows[j + 1, a1 + i] - rows[j, a1 + i])


@njit
def accelerations(rows, settings, Z, x, v, tau, acc, rhs, col, mqs, yv):
    """``acc = [eta'', q'']`` of the slow system at (x, v) under ``tau`` (N m), the matrices
    ``Z`` of :func:`freeze`: eqs. (M6)-(M8); the right-hand side, the mass's q column and its
    q row into ``rhs``, ``col`` and ``mqs``, ``yv`` scratch.  Returns False when q is off the
    grid."""
    ms = int(settings[S_MS])
    if pose_index(settings, x[ms])[0] < 0:
        return False
    beta, gamma = settings[S_BETA], settings[S_GAMMA]
    qd = v[ms]
    width = frozen_width(settings)
    transport = width == 4 * ms
    # The vector the frozen rows multiply: [eta + gamma eta' (stiffness and its Rayleigh
    # damping), q' eta' (Coriolis), q' eta, q'^2 eta (transport)].
    for jj in range(ms):
        yv[jj] = x[jj] + gamma * v[jj]
        yv[ms + jj] = qd * v[jj]
        if transport:
            yv[2 * ms + jj] = qd * x[jj]
            yv[3 * ms + jj] = qd * qd * x[jj]
    dq = x[ms] - Z[0]
    base = frozen_loads(settings)
    for d in range(ms + 1):
        dot = 0.0
        o = base + d * width
        for jj in range(width):
            dot += Z[o + jj] * yv[jj]
        f = 1 + 8 * d
        rhs[d] = (Z[f] + Z[f + 1] * dq + tau * (Z[f + 2] + Z[f + 3] * dq)
                  - qd * qd * (Z[f + 4] + Z[f + 5] * dq) - dot)
        col[d] = Z[f + 6] + Z[f + 7] * dq
    # The mass's q row is mq (the projected M S), its q column mq + A_1 eta.
    for i in range(ms):
        mqs[i] = col[i]
    if transport:
        base += (ms + 1) * width
        for d in range(ms + 1):
            for jj in range(ms):
                col[d] += Z[base + d * ms + jj] * x[jj]
    # Rayleigh damping in the M-orthonormal basis: beta eta' on the slow rows, beta (M S)^T u'
    # = beta mq . eta' on the q row.
    for i in range(ms):
        rhs[i] -= beta * v[i]
        rhs[ms] -= beta * mqs[i] * v[i]
    num, den = rhs[ms], col[ms]
    for i in range(ms):
        num -= mqs[i] * rhs[i]
        den -= mqs[i] * col[i]
    qdd = num / den
    for i in range(ms):
        acc[i] = rhs[i] - col[i] * qdd
    acc[ms] = qdd
    return True


@njit
def rk4_step(rows, settings, work, x, v, tau, h):
    """One classical Runge-Kutta step of size h (s) in place on (x, v); returns FAIL_NONE, or
    FAIL_OFF_GRID / FAIL_NOT_FINITE with the state unchanged."""
    r = x.size
    xs, vs, a, sv, sa = work[W_X], work[W_V], work[W_A], work[W_SV], work[W_SA]
    rhs, col, mqs, yv, Z = work[W_RHS], work[W_COL], work[W_MQ], work[W_Y], work[W_FROZEN]
    if not accelerations(rows, settings, Z, x, v, tau, a, rhs, col, mqs, yv):
        return FAIL_OFF_GRID
    for i in range(r):
        sv[i] = v[i]
        sa[i] = a[i]
        xs[i] = x[i] + 0.5 * h * v[i]
        vs[i] = v[i] + 0.5 * h * a[i]
    for stage in range(3):
        if not accelerations(rows, settings, Z, xs, vs, tau, a, rhs, col, mqs, yv):
            return FAIL_NOT_FINITE if not math.isfinite(xs[r - 1]) else FAIL_OFF_GRID
        weight = 1.0 if stage == 2 else 2.0     # stages 2, 3, 4 of the classical scheme
        step = 0.5 * h if stage == 0 else h
        for i in range(r):
            sv[i] += weight * vs[i]
            sa[i] += weight * a[i]
            xs[i] = x[i] + step * vs[i]
            vs[i] = v[i] + step * a[i]
    ok = True
    for i in range(r):
        x_new = x[i] + h / 6.0 * sv[i]
        v_new = v[i] + h / 6.0 * sa[i]
        ok = ok and math.isfinite(x_new) and math.isfinite(v_new)
        xs[i], vs[i] = x_new, v_new
    if not ok:
        return FAIL_NOT_FINITE
    for i in range(r):
        x[i], v[i] = xs[i], vs[i]
    return FAIL_NONE


@njit
def rk64_step(rows, settings, work, x, v, tau, h):
    """One step of size h (s) of the six-stage scheme :data:`RK64_A`, :data:`RK64_B` in place
    on (x, v); returns as :func:`rk4_step`."""
    r = x.size
    xs, vs = work[W_X], work[W_V]
    rhs, col, mqs, yv, Z = work[W_RHS], work[W_COL], work[W_MQ], work[W_Y], work[W_FROZEN]
    for stage in range(6):
        for i in range(r):
            dx, dv = 0.0, 0.0
            for j in range(stage):
                dx += RK64_A[stage, j] * work[W_KV + j, i]
                dv += RK64_A[stage, j] * work[W_KA + j, i]
            xs[i] = x[i] + h * dx
            vs[i] = v[i] + h * dv
            work[W_KV + stage, i] = vs[i]
        if not accelerations(rows, settings, Z, xs, vs, tau, work[W_KA + stage], rhs, col, mqs,
                             yv):
            if stage == 0:
                return FAIL_OFF_GRID
            return FAIL_NOT_FINITE if not math.isfinite(xs[r - 1]) else FAIL_OFF_GRID
    ok = True
    for i in range(r):
        dx, dv = 0.0, 0.0
        for j in range(6):
            dx += RK64_B[j] * work[W_KV + j, i]
            dv += RK64_B[j] * work[W_KA + j, i]
        x_new = x[i] + h * dx
        v_new = v[i] + h * dv
        ok = ok and math.isfinite(x_new) and math.isfinite(v_new)
        xs[i], vs[i] = x_new, v_new
    if not ok:
        return FAIL_NOT_FINITE
    for i in range(r):
        x[i], v[i] = xs[i], vs[i]
    return FAIL_NONE


@njit
def fast_coordinates(rows, settings, x, v, qdd, tau, xi):
    """The fast coordinates following their loads statically (eq. (M9)) into ``xi[:m - m_s]``:
    K_ff xi = f_f(x, v, tau) - (mass's q column) q''.  False when q is off the grid."""
    m, ms = int(settings[S_M]), int(settings[S_MS])
    nf = m - ms
    j, w = pose_index(settings, x[ms])
    if j < 0:
        return False
    _, _, _, _, _, _, _, cor, a1, tv, tvv, comp, _, _ = block_offsets(m, ms)
    qd = v[ms]
    transport = settings[S_TRANSPORT] != 0.0
    hw = hermite_weights(w, settings[S_DQ])
    r = m + 1
    for f in range(nf):
        i = ms + 1 + f
        force = (hermite(rows, j, hw, i, 4 * r + i) + tau * hermite(rows, j, hw, r + i, 5 * r + i)
                 - qd * qd * hermite(rows, j, hw, 2 * r + i, 6 * r + i)
                 - hermite(rows, j, hw, 3 * r + i, 7 * r + i) * qdd)
        for jj in range(ms):
            o = i * ms + jj
            c = rows[j, cor + o] + w * (rows[j + 1, cor + o] - rows[j, cor + o])
            force -= qd * c * v[jj]
            if transport:
                t_v = rows[j, tv + o] + w * (rows[j + 1, tv + o] - rows[j, tv + o])
                t_vv = rows[j, tvv + o] + w * (rows[j + 1, tvv + o] - rows[j, tvv + o])
                a_1 = rows[j, a1 + o] + w * (rows[j + 1, a1 + o] - rows[j, a1 + o])
                force -= (qd * (t_v + qd * t_vv) + a_1 * qdd) * x[jj]
        xi[nf + f] = force
    for f in range(nf):
        s = 0.0
        for ff in range(nf):
            o = comp + f * nf + ff
            s += (rows[j, o] + w * (rows[j + 1, o] - rows[j, o])) * xi[nf + ff]
        xi[f] = s
    return True


@njit
def sensor_values(rows, settings, x, xi, out):
    """alpha (rad) and C1, C2, C3 (1/m) of the slow state x and the fast coordinates xi into
    out[0:4]; False when q is off the grid."""
    m, ms = int(settings[S_M]), int(settings[S_MS])
    j, w = pose_index(settings, x[ms])
    if j < 0:
        return False
    sens = block_offsets(m, ms)[12]
    t0, t1 = rows[j], rows[j + 1]
    for k in range(4):
        out[k] = 0.0
    for k in range(4):
        for i in range(m):
            o = sens + k * m + i
            out[k] += (t0[o] + w * (t1[o] - t0[o])) * (x[i] if i < ms else xi[i - ms])
    out[0] += x[ms]
    return True


@njit
def measure(rows, settings, work, x, v, tau, out):
    """The sensors at (x, v) under ``tau`` (N m) into out[0:4]: the fast coordinates from the
    slow system's accelerations there (its matrices as last frozen in ``work``: call
    :func:`freeze` first, or let a step do it).  False when q is off the grid."""
    ms = int(settings[S_MS])
    Z, a, xi = work[W_FROZEN], work[W_A], work[W_XI]
    if not accelerations(rows, settings, Z, x, v, tau, a, work[W_RHS], work[W_COL],
                         work[W_MQ], work[W_Y]):
        return False
    fast_coordinates(rows, settings, x, v, a[ms], tau, xi)
    return sensor_values(rows, settings, x, xi, out)


@njit
def hub_rate(rows, settings, x, v):
    """The hub's rate (rad/s), d/dt (q + phi_A(q) eta) over the slow coordinates: the rate
    friction acts at."""
    m, ms = int(settings[S_M]), int(settings[S_MS])
    j, w = pose_index(settings, x[ms])
    if j < 0:
        return v[ms]
    sens = block_offsets(m, ms)[12]
    t0, t1 = rows[j], rows[j + 1]
    rate = v[ms]
    for i in range(ms):
        o = sens + i
        row = t0[o] + w * (t1[o] - t0[o])
        slope = (t1[o] - t0[o]) / settings[S_DQ]
        rate += row * v[i] + slope * v[ms] * x[i]
    return rate


@njit
def modal_tick(rows, settings, st, work, out, torque, dt):
    """One zero-order-hold interval ``dt`` (s) under ``torque`` (N m) plus the shaft's
    friction, in place on the state rows ``st = [x, v]``; the sensors at its end into ``out``
    (M_* slots).

    The fewest equal steps of the scheme ``settings[S_SCHEME]`` not above
    ``settings[S_MAX_STEP]`` per friction sample
    (``settings[S_DIVISIONS]`` samples, each held over its part of the interval at the hub's
    rate at its start).  Returns the mean friction torque over the interval (N m).  On a
    failed step ``out[M_OK]`` is 0, ``out[M_DONE]`` the steps completed, ``out[M_Q]`` the
    ERLS angle of the last good state, which it is left at, and ``out[M_WHY]`` why.
    """
    x, v = st[0], st[1]
    frictionless = settings[S_COULOMB] == 0.0 and settings[S_VISCOUS] == 0.0
    n_div = 1 if frictionless else int(settings[S_DIVISIONS])
    per_div = max(1, int(math.ceil(dt / (n_div * settings[S_MAX_STEP]) - 1e-9)))
    h = dt / (n_div * per_div)
    total = 0.0
    done = 0
    out[M_OK], out[M_WHY] = 1.0, FAIL_NONE
    tau = 0.0
    for _ in range(n_div):
        tau = 0.0
        if not frictionless:
            tau = friction_torque_k(hub_rate(rows, settings, x, v), settings[S_COULOMB],
                                    settings[S_VISCOUS], settings[S_SMOOTHING])
        total += tau
        j, w = pose_index(settings, x[x.size - 1])
        if j < 0:
            out[M_OK], out[M_WHY], out[M_DONE], out[M_Q] = 0.0, FAIL_OFF_GRID, done, x[-1]
            return total / n_div
        freeze(rows, settings, j, w, work[W_FROZEN])
        for _ in range(per_div):
            if settings[S_SCHEME] == SCHEME_RK64:
                why = rk64_step(rows, settings, work, x, v, torque + tau, h)
            else:
                why = rk4_step(rows, settings, work, x, v, torque + tau, h)
            if why != FAIL_NONE:
                out[M_OK], out[M_WHY] = 0.0, why
                out[M_DONE] = done
                out[M_Q] = x[x.size - 1]
                return total / n_div
            done += 1
    out[M_DONE] = done
    out[M_Q] = x[x.size - 1]
    if not measure(rows, settings, work, x, v, torque + tau, out[M_ALPHA:]):
        out[M_OK], out[M_WHY] = 0.0, FAIL_OFF_GRID
    return total / n_div
