"""The controller's laws as compiled pure step functions over preallocated state (section 4.3).

Written once, called by the Python classes of :mod:`controller.position`,
:mod:`controller.vibration` and :mod:`controller.scheme` (the rig's loop) and by the compiled
simulation loop (:mod:`twin.loop.compiled`).  Parameters and state are flat float arrays laid out
by :func:`controller_parameters` and :func:`controller_state`; every law reads its slice.

Parameter slots (:data:`P_*`): gains, filter coefficients, bounds, the gravity compensator's
linkage (geometry, gravity and the weight points of :func:`model_builder.rigid.weight_points`).
State slots (:data:`S_*`): last error, filter memory, integral sum, then the two detrending
windows, each ``[next index, n samples]``.
"""

from __future__ import annotations

import numpy as np

from model_builder.jit import njit
from model_builder.kinematics import closure_derivatives, closure_trig, point_rates_trig
from model_builder.rigid import weight_points
from model_builder.spec import LinkageSpec

(P_KP, P_KD, P_DB, P_DA, P_S1, P_LIMIT_STATE, P_KI, P_S2, P_S3, P_KC1, P_KC3, P_N, P_TORQUE_LIMIT,
 P_GRAVITY) = range(14)
P_GEOM = 14                 # 6 slots: l1, l2, l3, xD, yD, branch
P_WEIGHTS = 20              # 3 slots per weight point: link, fraction s, mass (kg)
S_E, S_Y, S_SUM = 0, 1, 2
S_WINDOWS = 3
# Slots of the controller's output: the fields of controller.scheme.TorqueTerms, in order.
N_TERMS = 16


@njit
def clip(x, limit):
    """``x`` limited to [-limit, limit]."""
    return -limit if x < -limit else limit if x > limit else x


@njit
def derivative_step(b, a, bound, limit_state, e, state):
    """D(s) = s / (1 + s Tc) of eq. (24) discretised as y_k = b (e_k - e_{k-1}) + a y_{k-1},
    limited to +-S1 (eq. 26).  ``state = [e_{k-1}, y_{k-1}]`` (sectors, sectors/s) is updated;
    with ``limit_state`` the limited value is remembered.  Returns (unlimited, limited)."""
    y = b * (e - state[0]) + a * state[1]
    limited = clip(y, bound)
    state[1] = limited if limit_state else y
    state[0] = e
    return y, limited


@njit
def integral_step(gain, s2, s3, e, state):
    """Eqs. (29)-(31): the sum (``state[0]``, sectors) of errors limited to +-S2, kept within
    +-S3; returns M_i = gain * sum (N m)."""
    state[0] = clip(state[0] + clip(e, s2), s3)
    return gain * state[0]


@njit
def detrend_step(window, c):
    """Cbar = c - mean of the n previous samples; ``window = [next index, n samples]``."""
    n = window.size - 1
    total = 0.0
    for k in range(n):
        total += window[1 + k]
    detrended = c - total / n
    k = int(window[0])
    window[1 + k] = c
    window[0] = (k + 1) % n
    return detrended


@njit
def detrend_reset(window, c):
    """Fill the window with a constant past ``c`` (1/m)."""
    window[0] = 0.0
    window[1:] = c


@njit
def gravity_torque(params, alpha):
    """Rigid kinetostatic holding torque (N m) at crank angle ``alpha`` (section 4.3.1): the
    weight points' g * sum(m dy/dq); NaN where the linkage cannot close.  The link angles'
    cosines and sines are taken once for every point (six of the loop's trigonometric calls
    per point otherwise: most of the controller's time)."""
    g = params[P_GEOM:P_GEOM + 6]
    _, c, sn = closure_trig(alpha, g[0], g[1], g[2], g[3], g[4], g[5])
    d1, d2 = closure_derivatives(c, sn, g[0], g[1], g[2])
    total = 0.0
    k = P_WEIGHTS
    while k + 2 < params.size:
        r = point_rates_trig(int(params[k]), params[k + 1], g[0], g[1], g[2], g[3], g[4], c,
                             sn, d1, d2)
        total += params[k + 2] * r[3]
        k += 3
    return params[P_GRAVITY] * total


@njit
def controller_step(params, state, reference_sectors, measured_sectors, alpha_rad, c1, c3, out):
    """One sample of the scheme of Fig. 4: every torque term into ``out`` (TorqueTerms order).

    Returns the limited total torque (N m); NaN when the gravity compensator's linkage cannot
    close at the measured angle.
    """
    n = int(params[P_N])
    e = reference_sectors - measured_sectors
    rate, limited = derivative_step(params[P_DB], params[P_DA], params[P_S1],
                                    params[P_LIMIT_STATE] != 0.0, e, state[S_E:S_Y + 1])
    m_p = params[P_KP] * e                                          # eq. (27)
    m_d = params[P_KD] * limited                                    # eq. (25)
    m_i = integral_step(params[P_KI], params[P_S2], params[P_S3], e, state[S_SUM:S_SUM + 1])
    m_g = gravity_torque(params, alpha_rad)
    cbar1 = detrend_step(state[S_WINDOWS:S_WINDOWS + n + 1], c1)
    cbar3 = detrend_step(state[S_WINDOWS + n + 1:S_WINDOWS + 2 * n + 2], c3)
    m_c1 = params[P_KC1] * cbar1                                    # eq. (32)
    m_c3 = params[P_KC3] * cbar3
    total = m_p + m_d + m_i + m_g + m_c1 + m_c3
    limited_total = clip(total, params[P_TORQUE_LIMIT])
    terms = (reference_sectors, measured_sectors, e, rate, limited, state[S_SUM], cbar1, cbar3,
             m_p, m_d, m_i, m_g, m_c1, m_c3, total, limited_total)
    for k in range(N_TERMS):
        out[k] = terms[k]
    return limited_total


@njit
def controller_reset(params, state, reference_sectors, measured_sectors, c1, c3):
    """At rest: constant error, empty integral, constant past curvatures."""
    n = int(params[P_N])
    state[S_E] = reference_sectors - measured_sectors
    state[S_Y] = 0.0
    state[S_SUM] = 0.0
    detrend_reset(state[S_WINDOWS:S_WINDOWS + n + 1], c1)
    detrend_reset(state[S_WINDOWS + n + 1:S_WINDOWS + 2 * n + 2], c3)


def derivative_coefficients(tc_s: float, sampling_time_s: float, method: str
                            ) -> tuple[float, float]:
    """(b, a) of y_k = b (e_k - e_{k-1}) + a y_{k-1}: Tustin's rule or the backward difference."""
    T, tc = sampling_time_s, tc_s
    if method == "tustin":
        return 2.0 / (T + 2.0 * tc), (2.0 * tc - T) / (T + 2.0 * tc)
    return 1.0 / (T + tc), tc / (T + tc)


def gravity_parameters(spec: LinkageSpec) -> np.ndarray:
    """The gravity compensator's slots of the parameter array: gravity, geometry, weights."""
    weights = [v for link, s, mass in weight_points(spec) for v in (float(link), s, mass)]
    return np.array([spec.gravity_m_per_s2, *spec.geometry.params, *weights])


def controller_parameters(config, spec: LinkageSpec) -> np.ndarray:
    """The parameter array of a :class:`~controller.config.ControllerConfig` and a linkage."""
    c = config
    b, a = derivative_coefficients(c.tc_s, c.sampling_time_s, c.derivative_discretisation)
    gain_i = c.ki_nm_per_sector_s * c.sampling_time_s if c.integral_reading == "eq29" \
        else c.ki_nm_per_sector_s
    head = [c.kp_nm_per_sector, c.kd_nm_s_per_sector, b, a, c.s1_sectors_per_s,
            1.0 if c.derivative_limit == "state" else 0.0, gain_i, c.s2_sectors, c.s3_sectors,
            c.vibration_sign_c1 * c.kc1_nm2, c.vibration_sign_c3 * c.kc3_nm2,
            float(c.n_detrend_samples), c.torque_limit_nm]
    return np.concatenate([head, gravity_parameters(spec)])


def controller_state(n_detrend_samples: int) -> np.ndarray:
    """A zeroed state array for a detrending window of ``n_detrend_samples``."""
    return np.zeros(S_WINDOWS + 2 * (n_detrend_samples + 1))
