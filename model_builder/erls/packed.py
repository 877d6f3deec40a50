"""The ERLS model and integrator settings packed into two flat arrays, and the work arrays.

A compiled function called from Python pays for every argument it is handed (numba types each
one: ~3.6 us for the 19-field :class:`~model_builder.erls.mesh.ErlsArrays`, ~0.1 us per plain
array).  :func:`pack` therefore flattens everything the time integration reads into one float
and one int array once per plant; compiled code rebuilds the named view :class:`Packed` from
them with :func:`unpack` (slices and reshapes, no copies).  :func:`work_arrays` preallocates
every scratch array a step needs, so a Newton iteration allocates nothing.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from model_builder.erls.mesh import ErlsModel
from model_builder.jit import njit

# Header slots of the int array.
I_N, I_NE, I_DOF_A, I_DOF_ZERO, I_BW, I_MAX_ITER, I_NP, I_UNIFORM = range(8)
I_HEADER = 8
# Header slots of the float array: geometry (6), gravity, Rayleigh beta and gamma, the
# generalized-alpha coefficients (alpha_m, alpha_f, gamma, beta), the Newton tolerance.
F_GEOM, F_GRAVITY, F_BETA, F_GAMMA, F_COEF, F_TOL = 0, 6, 7, 8, 9, 13
F_HEADER = 16
# Rows of the vector work array (see stepper.py for their use).
N_WORK_VECTORS = 19


class Packed(NamedTuple):
    """Named views of the packed arrays (compiled side); field names match ErlsArrays where the
    meaning is the same, so the sensor kernels of :mod:`model_builder.erls.kernels` accept it."""

    n: int                     # full elastic DOFs + 1 = size of x = [u_in, q]
    dof_a: int
    dof_zero: int
    half_bandwidth: int
    max_iter: int
    uniform: bool              # every element of a link has the same local matrices
    geom: np.ndarray           # (6,) l1, l2, l3, xD, yD, branch
    gravity: float
    beta: float
    gamma: float
    coef: np.ndarray           # (4,) alpha_m, alpha_f, gamma, beta of the generalized-alpha
    tol: float
    elem_dofs: np.ndarray      # (ne, 6)
    elem_link: np.ndarray      # (ne,)
    dof_link: np.ndarray       # (n,)
    dof_kind: np.ndarray       # (n,)
    gauge_elements: np.ndarray  # (3, 2)
    point_dofs: np.ndarray     # (np, 3) link, x DOF, y DOF of the drawing points
    mats: np.ndarray           # (ne, 3, 6, 6) mass, stiffness, gyroscopic (local axes)
    loads: np.ndarray          # (ne, 6, 2)
    lump_mass: np.ndarray      # (n,)
    dof_s: np.ndarray          # (n,)
    gauge_rows: np.ndarray     # (3, 2, 6)
    points: np.ndarray         # (np, 4) as ErlsModel.points


def pack(model: ErlsModel, coefficients: tuple[float, float, float, float], tol: float,
         max_iter: int) -> tuple[np.ndarray, np.ndarray]:
    """``(floats, ints)``: the model, the generalized-alpha coefficients and Newton settings."""
    a = model.arrays
    n, ne, n_points = a.lump_mass.size, a.elem_link.size, model.points.shape[0]
    head_i = np.zeros(I_HEADER, dtype=np.int64)
    head_i[[I_N, I_NE, I_DOF_A, I_DOF_ZERO, I_BW, I_MAX_ITER, I_NP, I_UNIFORM]] = (
        n, ne, a.dof_a, a.dof_zero, a.half_bandwidth, max_iter, n_points, _uniform(a))
    ints = np.concatenate([head_i, a.elem_dofs.ravel(), a.elem_link, a.dof_link, a.dof_kind,
                           model.gauge_elements.ravel(),
                           model.points[:, :3].astype(np.int64).ravel()])
    head_f = np.zeros(F_HEADER)
    head_f[F_GEOM:F_GEOM + 6] = a.geom
    head_f[[F_GRAVITY, F_BETA, F_GAMMA, F_TOL]] = a.gravity, a.beta, a.gamma, tol
    head_f[F_COEF:F_COEF + 4] = coefficients
    mats = np.stack([a.mass_loc, a.stiff_loc, a.gyro_loc], axis=1)
    floats = np.concatenate([head_f, mats.ravel(), a.load_loc.ravel(), a.lump_mass, a.dof_s,
                             model.gauge_rows.ravel(), model.points.ravel()])
    return np.ascontiguousarray(floats), np.ascontiguousarray(ints, dtype=np.int64)


@njit
def unpack(floats, ints):
    """The :class:`Packed` view of :func:`pack`'s arrays (no copies)."""
    n, ne, n_points = ints[I_N], ints[I_NE], ints[I_NP]
    k = I_HEADER
    elem_dofs = ints[k:k + 6 * ne].reshape((ne, 6))
    k += 6 * ne
    elem_link = ints[k:k + ne]
    k += ne
    dof_link = ints[k:k + n]
    k += n
    dof_kind = ints[k:k + n]
    k += n
    gauge_elements = ints[k:k + 6].reshape((3, 2))
    k += 6
    point_dofs = ints[k:k + 3 * n_points].reshape((n_points, 3))
    j = F_HEADER
    mats = floats[j:j + 108 * ne].reshape((ne, 3, 6, 6))
    j += 108 * ne
    loads = floats[j:j + 12 * ne].reshape((ne, 6, 2))
    j += 12 * ne
    lump = floats[j:j + n]
    j += n
    dof_s = floats[j:j + n]
    j += n
    gauge_rows = floats[j:j + 36].reshape((3, 2, 6))
    j += 36
    points = floats[j:j + 4 * n_points].reshape((n_points, 4))
    return Packed(n, ints[I_DOF_A], ints[I_DOF_ZERO], ints[I_BW], ints[I_MAX_ITER],
                  ints[I_UNIFORM] != 0,
                  floats[F_GEOM:F_GEOM + 6], floats[F_GRAVITY], floats[F_BETA], floats[F_GAMMA],
                  floats[F_COEF:F_COEF + 4], floats[F_TOL], elem_dofs, elem_link, dof_link,
                  dof_kind, gauge_elements, point_dofs, mats, loads, lump, dof_s, gauge_rows,
                  points)


def _uniform(a) -> bool:
    """Whether the elements of each link have identical local matrices (links in order)."""
    links = a.elem_link
    same = [np.array_equal(a.mass_loc[e], a.mass_loc[e - 1])
            and np.array_equal(a.stiff_loc[e], a.stiff_loc[e - 1])
            and np.array_equal(a.gyro_loc[e], a.gyro_loc[e - 1])
            for e in range(1, links.size) if links[e] == links[e - 1]]
    return bool(np.all(np.diff(links) >= 0) and all(same))


def work_arrays(model: ErlsModel) -> tuple[np.ndarray, np.ndarray]:
    """``(vectors, matrices)``: scratch of shape (N_WORK_VECTORS, n) and (2, n, n) (J and its
    factors); J stays zero outside its band and border, so it is also the dense matrix."""
    n = model.n_dof
    return np.zeros((N_WORK_VECTORS, n)), np.zeros((2, n, n))
