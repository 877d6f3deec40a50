"""Planar two-node Euler-Bernoulli beam element (6 DOF), in its local frame.

Local nodal DOFs ``[u1, v1, phi1, u2, v2, phi2]``: axial and transverse displacement (m) and
rotation (rad) at each end; ``x`` runs from node 1 to node 2 over the length ``L``.  Axial
displacement is interpolated linearly, transverse displacement by cubic Hermite polynomials, so the
element represents rigid-body motions exactly (the completeness that eqs. (9)-(10) of
[Trevisani 2003] rely on).  All matrices are pure functions of the element's properties.
"""

from __future__ import annotations

import numpy as np

# 4-point Gauss-Legendre rule on [0, 1]: exact for the degree-6 products N^T N.
_G = np.polynomial.legendre.leggauss(4)
GAUSS_XI = 0.5 * (_G[0] + 1.0)
GAUSS_W = 0.5 * _G[1]

# Which local DOFs a rotation of the element frame acts on (the translational pairs).
J_HAT = np.zeros((6, 6))
J_HAT[0, 1], J_HAT[1, 0], J_HAT[3, 4], J_HAT[4, 3] = -1.0, 1.0, -1.0, 1.0


def hermite(xi) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The cubic Hermite functions on xi in [0, 1] and their first and second xi-derivatives.

    ``w(xi) = H1 w0 + H2 L w0' + H3 w1 + H4 L w1'`` interpolates a field and its x-slope at the
    two ends of an element of length L; each returned array has the four functions on its last
    axis (``xi`` may be a scalar or an array).
    """
    xi = np.asarray(xi, dtype=float)[..., None]
    one = np.ones_like(xi)
    h = np.concatenate([1.0 - 3.0 * xi**2 + 2.0 * xi**3, xi - 2.0 * xi**2 + xi**3,
                        3.0 * xi**2 - 2.0 * xi**3, xi**3 - xi**2], axis=-1)
    d1 = np.concatenate([6.0 * xi**2 - 6.0 * xi, 1.0 - 4.0 * xi + 3.0 * xi**2,
                         6.0 * xi - 6.0 * xi**2, 3.0 * xi**2 - 2.0 * xi], axis=-1)
    d2 = np.concatenate([12.0 * xi - 6.0, 6.0 * xi - 4.0, 6.0 - 12.0 * xi, 6.0 * xi - 2.0 * one],
                        axis=-1)
    return h, d1, d2


# Local DOFs of the transverse field [v1, phi1, v2, phi2] and the length power of each Hermite
# function's coefficient (phi is a slope: its function carries one factor L).
_BENDING_DOFS = [1, 2, 4, 5]
_SLOPE_POWER = np.array([0.0, 1.0, 0.0, 1.0])


def shape_functions(xi: float, length_m: float) -> np.ndarray:
    """Shape function matrix N (2x6): rows give (axial, transverse) displacement at x = xi L."""
    n = np.zeros((2, 6))
    n[0, 0], n[0, 3] = 1.0 - xi, xi
    n[1, _BENDING_DOFS] = hermite(xi)[0] * length_m**_SLOPE_POWER
    return n


def curvature_row(xi: float, length_m: float) -> np.ndarray:
    """Curvature-displacement row B (1/m per DOF, shape (6,)): kappa = d2v/dx2 = B . u_local.

    The bending part of eq. (11); kappa > 0 when the beam bends towards its local +y side
    (counter-clockwise from the element axis).
    """
    b = np.zeros(6)
    b[_BENDING_DOFS] = hermite(xi)[2] * length_m ** (_SLOPE_POWER - 2.0)
    return b


def _axial_strain_row(length_m: float) -> np.ndarray:
    b = np.zeros(6)
    b[0], b[3] = -1.0 / length_m, 1.0 / length_m
    return b


def mass_matrix(length_m: float, mass_per_length_kg_per_m: float) -> np.ndarray:
    """Consistent mass matrix (6x6, kg / kg m / kg m^2): integral of rho A N^T N dx (eq. 16)."""
    m = np.zeros((6, 6))
    for xi, w in zip(GAUSS_XI, GAUSS_W):
        n = shape_functions(xi, length_m)
        m += w * n.T @ n
    return mass_per_length_kg_per_m * length_m * m


def stiffness_matrix(length_m: float, flexural_stiffness_nm2: float,
                     axial_stiffness_n: float) -> np.ndarray:
    """Stiffness matrix (6x6): integral of B^T D B dx with D = diag(EA, EJ) (eq. 17)."""
    ba = _axial_strain_row(length_m)
    k = axial_stiffness_n * length_m * np.outer(ba, ba)
    for xi, w in zip(GAUSS_XI, GAUSS_W):
        bb = curvature_row(xi, length_m)
        k += w * length_m * flexural_stiffness_nm2 * np.outer(bb, bb)
    return k


def rotation_inertia_matrix(length_m: float, mass_per_length_kg_per_m: float) -> np.ndarray:
    """Antisymmetric matrix G = integral of rho A N^T J N dx (6x6, kg), J = [[0,-1],[1,0]].

    With the element frame turning at rate omega, the Coriolis matrix of eq. (19) is
    ``M_G = omega * T^T (G - M J_HAT) T`` (R^T dR/dt = omega J, dT/dt = -omega J_HAT T).
    """
    j = np.array([[0.0, -1.0], [1.0, 0.0]])
    g = np.zeros((6, 6))
    for xi, w in zip(GAUSS_XI, GAUSS_W):
        n = shape_functions(xi, length_m)
        g += w * n.T @ j @ n
    return mass_per_length_kg_per_m * length_m * g


def load_matrix(length_m: float, mass_per_length_kg_per_m: float) -> np.ndarray:
    """Integral of rho A N^T dx (6x2, kg / kg m): nodal loads from a uniform acceleration field.

    ``load_matrix(...) @ g_local`` is the element's gravity vector of eq. (18) in local axes.
    """
    acc = np.zeros((6, 2))
    for xi, w in zip(GAUSS_XI, GAUSS_W):
        acc += w * shape_functions(xi, length_m).T
    return mass_per_length_kg_per_m * length_m * acc


def rotation_to_local(theta_rad: float) -> np.ndarray:
    """T (6x6): global nodal DOFs -> local ones for an element at angle ``theta_rad`` (eq. 8)."""
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    r = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    t = np.zeros((6, 6))
    t[:3, :3] = r
    t[3:, 3:] = r
    return t
