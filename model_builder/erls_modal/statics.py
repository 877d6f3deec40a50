"""Statics, linearisation and modes of the modal ERLS twin (pure functions of its tables).

Everything here reads the same interpolated coefficient rows as the compiled step
(:func:`~model_builder.erls_modal.kernels.forces`), so the modes are those of the model that
runs, not of the full ERLS it was reduced from.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from model_builder.erls_modal.kernels import (N_WORK, S_DQ, S_M, S_MS, S_POSES, S_Q0, W_A,
                                              W_COL, W_FROZEN, W_MQ, W_RHS, W_XI, W_Y,
                                              accelerations, block_offsets, freeze, hermite,
                                              hermite_weights,
                                              load_vector, measure, pose_index, work_size)
from model_builder.errors import SolverError


@dataclass(frozen=True)
class ModalStatic:
    """Static equilibrium of the modal twin: its state ``x = [eta, q]`` (slow coordinates),
    the holding torque (N m) and the measured crank angle alpha (rad)."""

    x: np.ndarray
    torque_nm: float
    alpha_rad: float

    @property
    def q_rad(self) -> float:
        return float(self.x[-1])


def static_at_q(rows: np.ndarray, settings: np.ndarray, q_rad: float) -> ModalStatic:
    """Equilibrium at ERLS angle ``q_rad``: the q row of eq. (M6) at rest gives the torque
    (no stiffness on it), the slow elastic rows K_ss eta = a_s + tau b_s the coordinates (the
    fast ones follow statically in the sensors).

    Raises
    ------
    SolverError
        If ``q_rad`` is off the basis' grid.
    """
    m, ms = int(settings[S_M]), int(settings[S_MS])
    j, w = pose_index(settings, q_rad)
    if j < 0:
        raise off_grid(settings, q_rad)
    k, ks = block_offsets(m, ms)[5:7]
    gravity, torque_input = (np.array([load_vector(rows, settings, j, w, block, i)
                                       for i in range(ms + 1)]) for block in (0, 1))
    torque = -gravity[ms] / torque_input[ms]
    hw = hermite_weights(w, settings[S_DQ])
    stiffness = np.array([hermite(rows, j, hw, k + i, ks + i)
                          for i in range(ms * ms)]).reshape(ms, ms)
    eta = np.linalg.solve(stiffness, gravity[:ms] + torque * torque_input[:ms])
    x = np.append(eta, q_rad)
    alpha = sensors_at(rows, settings, x, np.zeros_like(x), torque)[0][0]
    return ModalStatic(x, float(torque), float(alpha))


def off_grid(settings: np.ndarray, q_rad: float) -> SolverError:
    """The error of a pose the basis does not cover."""
    lo = settings[S_Q0]
    hi = lo + (settings[S_POSES] - 1) * settings[S_DQ]
    return SolverError(f"the ERLS angle q = {math.degrees(q_rad):.2f} deg is outside the range "
                       f"the modal basis was built for, [{math.degrees(lo):.1f}, "
                       f"{math.degrees(hi):.1f}] deg (the spec's [operating_range] widened by "
                       f"its margin): widen [operating_range] or use --model erls")


def sensors_at(rows: np.ndarray, settings: np.ndarray, x: np.ndarray, v: np.ndarray,
               torque_nm: float) -> tuple[np.ndarray, np.ndarray]:
    """``[alpha (rad), C1, C2, C3 (1/m)]`` of the state (x, v) under ``torque_nm``, and the
    fast coordinates there (eq. (M9))."""
    x = np.asarray(x, float)
    j, w = pose_index(settings, float(x[-1]))
    if j < 0:
        raise off_grid(settings, float(x[-1]))
    work = work_array(settings)
    freeze(rows, settings, j, w, work[W_FROZEN])
    out = np.zeros(4)
    measure(rows, settings, work, x, np.asarray(v, float), float(torque_nm), out)
    return out, work[W_XI, :int(settings[S_M]) - int(settings[S_MS])].copy()


def work_array(settings: np.ndarray) -> np.ndarray:
    """A scratch array for the kernels of a model with these settings."""
    return np.zeros((N_WORK, work_size(int(settings[S_M]))))


def static_equilibrium(rows: np.ndarray, settings: np.ndarray, alpha_rad: float,
                       tol_rad: float = 1e-13, max_iter: int = 50) -> ModalStatic:
    """Equilibrium with the measured crank angle alpha = q + phi_A at ``alpha_rad`` (secant
    iteration on :func:`static_at_q`, as the full ERLS's).

    Raises
    ------
    SolverError
        If the iteration does not converge or leaves the grid.
    """
    q0, st0 = alpha_rad, static_at_q(rows, settings, alpha_rad)
    r0 = st0.alpha_rad - alpha_rad
    q1 = alpha_rad - r0
    for _ in range(max_iter):
        st1 = static_at_q(rows, settings, q1)
        r1 = st1.alpha_rad - alpha_rad
        if abs(r1) < tol_rad:
            return st1
        q0, q1, r0 = q1, q1 - r1 * (q1 - q0) / (r1 - r0), r1
    raise SolverError(f"static equilibrium at alpha = {math.degrees(alpha_rad):.3f} deg did not "
                      f"converge (residual {r1:.2e} rad)")


def mass_and_forces(rows: np.ndarray, settings: np.ndarray, x: np.ndarray, v: np.ndarray,
                    torque_nm: float) -> tuple[np.ndarray, np.ndarray]:
    """The mass matrix of the slow system (identity bordered by its q row and column) and its
    right-hand side, eq. (M8), at (x, v) under ``torque_nm``."""
    ms = int(settings[S_MS])
    x, v = np.asarray(x, float), np.asarray(v, float)
    j, w = pose_index(settings, float(x[-1]))
    if j < 0:
        raise off_grid(settings, float(x[-1]))
    work = work_array(settings)
    freeze(rows, settings, j, w, work[W_FROZEN])
    accelerations(rows, settings, work[W_FROZEN], x, v, float(torque_nm), work[W_A],
                  work[W_RHS], work[W_COL], work[W_MQ], work[W_Y])
    mass = np.eye(ms + 1)
    mass[:, ms] = work[W_COL, :ms + 1]
    mass[ms, :ms] = work[W_MQ, :ms]
    return mass, work[W_RHS, :ms + 1].copy()


def linearized(rows: np.ndarray, settings: np.ndarray, st: ModalStatic, h: float = 1e-7
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mass, damping and stiffness of the modal twin linearised about a static equilibrium,
    torque held (central differences of :func:`mass_and_forces`, as the step evaluates it)."""
    n = st.x.size
    zero = np.zeros(n)
    mass = mass_and_forces(rows, settings, st.x, zero, st.torque_nm)[0]
    stiffness, damping = np.zeros((n, n)), np.zeros((n, n))
    for k in range(n):
        e = np.zeros(n)
        e[k] = h
        stiffness[:, k] = -(mass_and_forces(rows, settings, st.x + e, zero, st.torque_nm)[1]
                            - mass_and_forces(rows, settings, st.x - e, zero,
                                              st.torque_nm)[1]) / (2 * h)
        damping[:, k] = -(mass_and_forces(rows, settings, st.x, e, st.torque_nm)[1]
                          - mass_and_forces(rows, settings, st.x, -e, st.torque_nm)[1]) / (2 * h)
    return mass, damping, stiffness
