"""Eq. (23) of [Trevisani 2003] projected on the pose basis: the coefficient tables of the twin.

Eq. (23) in ``x = [u_in, q]`` is linear in the elastic displacements for a given pose,

    Mhat(q) x'' = a(q) + tau b - q'^2 c(q) - (q' G(q) + C(q)) u' - Kbar(q) u        (M4)

(a: gravity; b: where the motor torque enters; c: the centripetal load M dS/dq; G: the
Coriolis and gyroscopic matrix 2 M_G1; C: Rayleigh damping; Kbar: the elastic stiffness, zero
on the q row since S^T K = 0).  With ``u_in = Phi(q) eta`` (:mod:`~model_builder.erls_modal.
basis`) and the test functions ``Pi = diag(Phi^T, 1)`` every term becomes a small matrix of q
alone times a polynomial in (eta, eta', q', q''), eqs. (M5)-(M7) of ``docs/architecture.md``.
:func:`reduce_model` tabulates those matrices on the pose grid, one row of floats per pose,
in the blocks :data:`BLOCKS` names, which the compiled kernels interpolate in q.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from scipy.interpolate import CubicSpline

from model_builder.erls.kernels import assemble
from model_builder.erls.kernels import measure as measure_kernel
from model_builder.erls.mesh import ErlsModel
from model_builder.erls_modal.kernels import block_offsets


class EquationParts(NamedTuple):
    """The terms of eq. (M4) at one pose (``n = n_in + 1`` rows, ``n_in`` elastic columns)."""

    mass: np.ndarray           # (n, n) Mhat
    gravity: np.ndarray        # (n,) a
    torque: np.ndarray         # (n,) b
    centripetal: np.ndarray    # (n,) c
    coriolis: np.ndarray       # (n, n_in) G
    damping: np.ndarray        # (n, n_in) C
    stiffness: np.ndarray      # (n, n_in) Kbar


def equation_parts(model: ErlsModel, q_rad: float) -> EquationParts:
    """The terms of eq. (23) at ERLS angle ``q_rad`` in the form (M4).

    The same sums as :func:`model_builder.erls.kernels.system` (whose F and Mhat they give back
    exactly for any state, ``tests/test_erls_modal.py``).
    """
    a = model.arrays
    idx = model.independent
    M, K, MG1, fg, S, dS = assemble(a, float(q_rad))
    MS, MdS = M @ S, M @ dS
    n = idx.size + 1
    mass = np.empty((n, n))
    mass[:-1, :-1] = M[np.ix_(idx, idx)]
    mass[:-1, -1] = mass[-1, :-1] = MS[idx]
    mass[-1, -1] = S @ MS
    e_a = np.zeros(S.size)
    e_a[a.dof_a] = 1.0
    stiffness = np.zeros((n, idx.size))
    stiffness[:-1] = K[np.ix_(idx, idx)]
    return EquationParts(
        mass, np.append(fg[idx], S @ fg), np.append(e_a[idx], S[a.dof_a]),
        np.append(MdS[idx], S @ MdS),
        np.vstack([2.0 * MG1[np.ix_(idx, idx)], 2.0 * (S @ MG1)[idx]]),
        np.vstack([a.beta * M[np.ix_(idx, idx)] + a.gamma * K[np.ix_(idx, idx)],
                   a.beta * MS[idx]]),
        stiffness)


BLOCKS = ("gravity", "torque", "centripetal", "mass_q", "slopes", "stiffness",
          "stiffness_slopes", "coriolis", "mass_eta", "transport_v", "transport_vv", "compliance",
          "sensors")
"""The coefficient blocks of a pose's row of floats, in order, for ``m`` elastic coordinates of
which the first ``m_s`` are slow; the ``r = m + 1`` equation rows are ordered slow rows, q row,
fast rows (the step reads the first ``m_s + 1``), eqs. (M5)-(M9):

* ``gravity, torque, centripetal, mass_q``: r-vectors, the projected a, b, c and the q column of
  the projected mass, and ``slopes``, their derivatives in q (4 r): these carry the rigid
  dynamics (the gravity stiffness is the slope of the gravity torque), so the kernels
  interpolate them by cubic Hermite polynomials, the rest linearly;
* ``stiffness``: m_s x m_s, the slow block of K_r (the fast block is not coupled to it), and
  ``stiffness_slopes``, its derivative in q: interpolated by Hermite polynomials too (a static
  shape's frequency changes by 2x over the grid; an error in its entries couples the slow
  shapes);
* ``coriolis, mass_eta, transport_v, transport_vv``: r x m_s (row by row), the coefficients
  of q' eta', q'' eta (in the mass's q column), q' eta and q'^2 eta over the slow
  coordinates;
* ``compliance``: the inverse of the fast block of K_r;
* ``sensors``: 4 x m, alpha - q and C1, C2, C3 per unit of each elastic coordinate.

The damping needs no block: in the M_uu-orthonormal basis it is beta I + gamma K_r on the
elastic rows and beta times the mass's q row on the q row.
:func:`~model_builder.erls_modal.kernels.block_offsets` gives where each block starts."""


def pose_row(model: ErlsModel, q_rad: float, phi: np.ndarray, phi_q: np.ndarray,
             phi_qq: np.ndarray, n_slow: int, transport: bool) -> np.ndarray:
    """The coefficient row of one pose (the blocks of :data:`BLOCKS`), eqs. (M5)-(M9).

    ``phi`` holds the slow columns first.  ``transport=False`` leaves out the terms of the
    basis' motion (Phi_q, Phi_qq: the mass coupling q'' Phi_q eta and the velocities and
    accelerations they add), the variant that ``docs/architecture.md`` measures against the
    transported basis.
    """
    parts = equation_parts(model, q_rad)
    m = phi.shape[1]
    ms = n_slow
    offsets = dict(zip((*BLOCKS, "size"), block_offsets(m, ms)))
    P, Pq, Pqq = (np.vstack([b, np.zeros((1, m))]) for b in (phi, phi_q, phi_qq))
    if not transport:
        Pq, Pqq = np.zeros_like(Pq), np.zeros_like(Pqq)
    e_q = np.zeros(P.shape[0])
    e_q[-1] = 1.0
    order = np.r_[0:ms, m, ms:m]                 # equation rows: slow, q, fast

    def project(v: np.ndarray) -> np.ndarray:
        """Pi v in the row order slow, q, fast (the elastic rows by Phi^T, the q row kept)."""
        return np.concatenate([phi.T @ v[:-1], v[-1:]], axis=0)[order]

    Mh = parts.mass
    A1 = project(Mh @ Pq)
    out = np.zeros(offsets["size"])

    def put(name: str, value: np.ndarray) -> None:
        out[offsets[name]:offsets[name] + value.size] = value.ravel()

    def columns(value: np.ndarray) -> np.ndarray:
        """An r x m block's slow columns."""
        return value[:, :ms]

    stiffness = phi.T @ parts.stiffness[:-1] @ phi
    put("gravity", project(parts.gravity))
    put("torque", project(parts.torque))
    put("centripetal", project(parts.centripetal))
    put("mass_q", project(Mh @ e_q))
    put("stiffness", stiffness[:ms, :ms])
    put("coriolis", columns(project(parts.coriolis @ phi) + 2.0 * A1))
    put("mass_eta", columns(A1))
    put("transport_v", columns(project(parts.damping @ Pq[:-1])))
    put("transport_vv", columns(project(parts.coriolis @ Pq[:-1]) + project(Mh @ Pqq)))
    put("compliance", np.linalg.inv(stiffness[ms:, ms:]) if ms < m else np.zeros(0))
    put("sensors", sensor_rows(model, q_rad, phi))
    return out


def sensor_rows(model: ErlsModel, q_rad: float, phi: np.ndarray) -> np.ndarray:
    """(4, m): alpha - q and C1, C2, C3 (1/m) per unit of each elastic coordinate at q (the
    sensors of eq. (11) are linear in u for a given pose)."""
    a_in = int(np.flatnonzero(model.independent == model.arrays.dof_a)[0])
    rows = np.zeros((4, phi.shape[1]))
    rows[0] = phi[a_in]
    for j in range(phi.shape[1]):
        x = np.append(phi[:, j], q_rad)
        _, c, _ = measure_kernel(model.arrays, model.gauge_elements, model.gauge_rows,
                                 model.points, x)
        rows[1:, j] = c
    return rows


def reduce_model(model: ErlsModel, grid: np.ndarray, phi: np.ndarray, phi_q: np.ndarray,
                 phi_qq: np.ndarray, n_slow: int, transport: bool) -> np.ndarray:
    """The coefficient rows of every pose of ``grid``, shape (poses, row size); the slopes of
    the load vectors and of the stiffness are those of a cubic spline through the poses."""
    rows = np.array([pose_row(model, float(q), phi[k], phi_q[k], phi_qq[k], n_slow, transport)
                     for k, q in enumerate(grid)])
    offsets = block_offsets(phi.shape[2], n_slow)
    for values, slopes in (("gravity", "slopes"), ("stiffness", "stiffness_slopes")):
        start, end = offsets[BLOCKS.index(values)], offsets[BLOCKS.index(slopes)]
        size = end - start
        rows[:, end:end + size] = CubicSpline(grid, rows[:, start:start + size],
                                              axis=0)(grid, 1)
    return rows
