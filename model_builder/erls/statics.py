"""Statics, linearisation, modes and energies of the ERLS model (pure functions of a mesh).

Everything here is a pure function of an :class:`~model_builder.erls.mesh.ErlsModel` and a state
``x = [u_in, q]``; the assembled matrices come from :mod:`model_builder.erls.kernels`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from model_builder import beam
from model_builder.erls.kernels import assemble, assemble_dq, system
from model_builder.erls.kernels import measure as measure_kernel
from model_builder.erls.mesh import STIFF, ErlsModel, pack_state, split_state
from model_builder.errors import ArgumentError, SolverError
from model_builder.kinematics import link_angles
from model_builder.modal import CRANK_CASES, ModalResult, solve_modes
from model_builder.rigid import gravity_potential_j


@dataclass(frozen=True)
class StaticState:
    """Static equilibrium: ERLS angle (rad), elastic displacements (full vector), torque (N m)."""

    q_rad: float
    u: np.ndarray
    torque_nm: float
    alpha_rad: float


def static_at_q(model: ErlsModel, q_rad: float) -> StaticState:
    """Static equilibrium with the ERLS at angle ``q_rad``: eqs. (21)-(22) without motion.

    The holding torque follows from eq. (22), tau = -S^T f_g / S_A (the rigid kinetostatic torque
    at q, exactly, since the shape functions carry rigid motions exactly); then K_in u_in = f_in.
    """
    a = model.arrays
    M, K, MG1, fg, S, dS = assemble(a, float(q_rad))
    torque = -(S @ fg) / S[a.dof_a]
    f = fg.copy()
    f[a.dof_a] += torque
    idx = model.independent
    u = np.zeros(model.n_dof)
    u[idx] = np.linalg.solve(K[np.ix_(idx, idx)], f[idx])
    return StaticState(float(q_rad), u, float(torque), float(q_rad + u[a.dof_a]))


def static_equilibrium(model: ErlsModel, alpha_rad: float, tol_rad: float = 1e-13,
                       max_iter: int = 50) -> StaticState:
    """Static equilibrium with the *measured* crank angle alpha = q + phi_A at ``alpha_rad``.

    Solves q + phi_A(q) = alpha by secant iteration on :func:`static_at_q`.

    Raises
    ------
    SolverError
        If the iteration does not converge (e.g. near a toggle position).
    """
    link_angles(model.spec.geometry, alpha_rad)
    q0, st0 = alpha_rad, static_at_q(model, alpha_rad)
    r0 = st0.alpha_rad - alpha_rad
    q1 = alpha_rad - r0
    for _ in range(max_iter):
        st1 = static_at_q(model, q1)
        r1 = st1.alpha_rad - alpha_rad
        if abs(r1) < tol_rad:
            return st1
        q0, q1, r0 = q1, q1 - r1 * (q1 - q0) / (r1 - r0), r1
    raise SolverError(f"static equilibrium at alpha = {math.degrees(alpha_rad):.3f} deg did not "
                      f"converge (residual {r1:.2e} rad)")


def system_matrices(model: ErlsModel, x: np.ndarray, xd: np.ndarray, torque_nm: float
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Mass matrix Mhat and right-hand side F of eq. (23) at state (x, xd) and motor torque."""
    out = system(model.arrays, np.asarray(x, float), np.asarray(xd, float), float(torque_nm))
    return out[0], out[1]


def linearized(model: ErlsModel, st: StaticState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mass, damping and stiffness of eq. (23) linearised about a static equilibrium.

    Returns ``(Mhat, C, Klin)`` in the coordinates ``x = [u_in, q]`` with the torque held at its
    static value.  Velocity-squared and Coriolis terms vanish to first order; the q-column of the
    stiffness carries the rotation of K and f_g with the ERLS and the gravity stiffness of eq. (22).
    """
    a = model.arrays
    idx = model.independent
    n = model.n_dof
    M, K, MG1, fg, S, dS = assemble(a, st.q_rad)
    dK, dfg = assemble_dq(a, st.q_rad)
    f = fg.copy()
    f[a.dof_a] += st.torque_nm
    x = pack_state(model, st.q_rad, st.u)
    Mhat = system_matrices(model, x, np.zeros(n), st.torque_nm)[0]
    Klin = np.zeros((n, n))
    Klin[:-1, :-1] = K[np.ix_(idx, idx)]
    Klin[:-1, -1] = -(dfg - dK @ st.u)[idx]
    Klin[-1, -1] = -(dS @ f + S @ dfg)
    C = np.zeros((n, n))
    Cfull = a.beta * M + a.gamma * K
    C[:-1, :-1] = Cfull[np.ix_(idx, idx)]
    C[-1, :-1] = (S @ (a.beta * M))[idx]
    return Mhat, C, Klin


def measure(model: ErlsModel, x: np.ndarray) -> tuple[float, np.ndarray, tuple[np.ndarray, ...]]:
    """What the sensors see at ``x = [u_in, q]``.

    Returns the crank angle alpha = q + phi_A (rad), the curvatures C1, C2, C3 (1/m, eq. 11) at
    the gauges, and the deformed node positions b = r + u (m) along each link.
    """
    alpha, c, xy = measure_kernel(model.arrays, model.gauge_elements, model.gauge_rows, model.points,
                            np.asarray(x, dtype=float))
    return float(alpha), c, tuple(xy[sl] for sl in model.link_slices)


def energies(model: ErlsModel, x: np.ndarray, xd: np.ndarray) -> tuple[float, float, float]:
    """Kinetic, gravity and strain energy (J) of the ERLS model at state (x, xd).

    Kinetic ½ v^T M v with v = S qdot + udot (the velocity of eq. (3) plus the elastic one);
    gravity -f_g . (r + u) with the rigid part from the kinetostatic potential; strain ½ u^T K u.
    These are the energies consistent with eqs. (21)-(22) up to the terms the ERLS neglects.
    """
    a = model.arrays
    q, u = split_state(model, x)
    qd, ud = split_state(model, xd)
    M, K, MG1, fg, S, dS = assemble(a, q)
    v = S * qd + ud
    kinetic = 0.5 * v @ M @ v
    strain = 0.5 * u @ K @ u
    gravity = gravity_potential_j(model.spec, q) - fg @ u
    return float(kinetic), float(gravity), float(strain)


def modes(model: ErlsModel, alpha_rad: float, crank: str = "free") -> ModalResult:
    """Linearised modes about the static equilibrium at measured crank angle ``alpha_rad``.

    ``crank="free"``: the motor torque stays at its holding value (the controlled case; one rigid
    saddle mode appears and is reported as a rate).  ``crank="locked"``: alpha = q + phi_A held,
    the torque becoming the reaction; the constraint is eliminated by q = alpha - phi_A.
    """
    if crank not in CRANK_CASES:
        raise ArgumentError("crank", f"expected one of {CRANK_CASES}, got {crank!r}")
    st = static_equilibrium(model, alpha_rad)
    Mhat, _, Klin = linearized(model, st)
    n = model.n_dof
    if crank == "locked":
        # x = P y, y = u_in: q = -phi_A (the torque reaction is along [e_A, 1], P^T removes it).
        a_in = int(np.flatnonzero(model.independent == model.arrays.dof_a)[0])
        P = np.zeros((n, n - 1))
        P[:-1, :] = np.eye(n - 1)
        P[-1, a_in] = -1.0
        Mhat, Klin = P.T @ Mhat @ P, P.T @ Klin @ P
    freqs, shapes, rate = solve_modes(Mhat, Klin)
    if crank == "locked":
        shapes = P @ shapes
    shares = link_strain_shares(model, st.q_rad, shapes)
    return ModalResult("erls", float(alpha_rad), crank, freqs, shares, rate)


def stiffness_ratio(model: ErlsModel, alpha_rad: float) -> float:
    """Largest over smallest |eigenvalue| of M^-1 K linearised at ``alpha_rad`` (crank free).

    The smallest is the rigid saddle mode's (rate^2), the largest an axial mode's: the ratio is
    how many digits the modes and the time integration need to resolve both.
    """
    Mhat, _, Klin = linearized(model, static_equilibrium(model, alpha_rad))
    lam = np.abs(np.linalg.eigvals(np.linalg.solve(Mhat, Klin)))
    return float(lam.max() / max(lam.min(), np.finfo(float).tiny))


def link_strain_shares(model: ErlsModel, q_rad: float, shapes: np.ndarray) -> np.ndarray:
    """Strain-energy share of each link for each mode shape (columns of ``shapes``, x-coords)."""
    a = model.arrays
    th = link_angles(model.spec.geometry, q_rad)
    shares = np.zeros((shapes.shape[1], 3))
    for m in range(shapes.shape[1]):
        u = split_state(model, shapes[:, m])[1]
        for e, dofs in enumerate(a.elem_dofs):
            ue = np.where(dofs >= 0, u[np.maximum(dofs, 0)], 0.0)
            ul = beam.rotation_to_local(th[a.elem_link[e]]) @ ue
            shares[m, a.elem_link[e]] += 0.5 * ul @ a.mats[e, STIFF] @ ul
    return shares / shares.sum(axis=1, keepdims=True)
