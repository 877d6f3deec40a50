"""Tip and mid-link deflections of the links of an ERLS state (what a camera on the rig sees).

Every link is a beam from its first joint (crank A->B, coupler B->C, follower D->C) to its
second; ``v(x)`` is its transverse elastic displacement and ``phi(x)`` its elastic rotation,
measured from the ERLS (the rigid linkage at q, eqs. (8)-(11) of [Trevisani 2003]), positive
towards the link's counter-clockwise side.  Two numbers per link do not depend on how the
elastic field is split between the ERLS and the displacements:

* **tip deflection** ``v(L) - v(0) - L phi(0)``: the second end's distance from the tangent of
  the link at its first end, the deflection of a cantilever clamped there (for the crank, the
  tip B against the line of the measured hub angle alpha; for the follower, C against the line
  of the shaft at D, into which it is clamped);
* **mid-link deflection** ``v(L/2) - (v(0) + v(L)) / 2``: the midpoint's distance from the chord
  between the two ends, the bow of the link.

Both are linear in the nodal displacements with coefficients set by the mesh and the link's
angle: :func:`deflection_stations` gathers those once per mesh, the compiled
:func:`deflections_k` applies them to a state (a few hundred nanoseconds: an FMU computes them
every step), :func:`link_deflections` is its checked wrapper.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from model_builder.erls.mesh import ErlsModel
from model_builder.jit import njit
from model_builder.kinematics import closure_angles


@dataclass(frozen=True, eq=False)
class DeflectionStations:
    """Where each link's deflections are read in the state vector ``x = [u_in, q]``.

    Attributes
    ----------
    dofs : ndarray of int, shape (3, 4, 3)
        Per link, the indices into ``x`` of (x, y, rotation) of four nodes: the first end, the
        second end and the two nodes framing the midpoint (the same node twice when the
        midpoint is a node); -1 where the DOF is fixed or zeroed.
    mid_weights : ndarray, shape (3, 4)
        Per link, the cubic Hermite weights of ``v(L/2)`` on [v_a, phi_a, v_b, phi_b] of those
        two framing nodes (phi weights carry the element length).
    lengths_m : ndarray, shape (3,)
        Link lengths.
    """

    dofs: np.ndarray
    mid_weights: np.ndarray
    lengths_m: np.ndarray


def deflection_stations(model: ErlsModel) -> DeflectionStations:
    """The :class:`DeflectionStations` of a mesh."""
    position = np.full(model.n_dof, -1)
    position[model.independent] = np.arange(model.independent.size)
    elem_dofs = model.arrays.elem_dofs
    first = np.cumsum((0,) + model.mesh)
    dofs = np.full((3, 4, 3), -1)
    weights = np.zeros((3, 4))

    def node(element: int, end: int) -> np.ndarray:
        d = elem_dofs[element, 3 * end:3 * end + 3]
        return np.where(d >= 0, position[np.maximum(d, 0)], -1)

    for link, n_el in enumerate(model.mesh):
        e0, e1 = int(first[link]), int(first[link]) + n_el - 1
        dofs[link, 0], dofs[link, 1] = node(e0, 0), node(e1, 1)
        if n_el % 2 == 0:
            middle = e0 + n_el // 2
            dofs[link, 2] = dofs[link, 3] = node(middle, 0)
            weights[link] = (1.0, 0.0, 0.0, 0.0)
        else:
            middle = e0 + n_el // 2
            le = float(model.element_length_m[middle])
            dofs[link, 2], dofs[link, 3] = node(middle, 0), node(middle, 1)
            weights[link] = (0.5, le / 8.0, 0.5, -le / 8.0)
    lengths = np.array([lk.length_m for lk in model.spec.links])
    return DeflectionStations(dofs, weights, lengths)


def link_deflections(stations: DeflectionStations, model: ErlsModel, x: np.ndarray
                     ) -> np.ndarray:
    """Tip and mid-link deflections (m) of crank, coupler, follower: shape (3, 2).

    Parameters
    ----------
    stations : DeflectionStations
        Of ``model``'s mesh.
    model : ErlsModel
    x : ndarray
        The state ``[u_in, q]`` (m, rad).  NaN where the linkage cannot close at q.
    """
    out = np.empty((3, 2))
    deflections_k(stations.dofs, stations.mid_weights, stations.lengths_m,
                  model.arrays.geom, np.asarray(x, dtype=float), out)
    return out


@njit
def deflections_k(dofs, mid_weights, lengths, geom, x, out):
    """:func:`link_deflections` into ``out`` (3, 2) on the arrays of a
    :class:`DeflectionStations` and the mesh's geometry ``(l1, l2, l3, xD, yD, branch)``."""
    theta = closure_angles(x[-1], geom[0], geom[1], geom[2], geom[3], geom[4], geom[5])
    v = np.empty(4)
    phi = np.empty(4)
    for link in range(3):
        c, s = math.cos(theta[link]), math.sin(theta[link])
        for k in range(4):
            ix, iy, ir = dofs[link, k, 0], dofs[link, k, 1], dofs[link, k, 2]
            ux = x[ix] if ix >= 0 else 0.0
            uy = x[iy] if iy >= 0 else 0.0
            v[k] = -s * ux + c * uy
            phi[k] = x[ir] if ir >= 0 else 0.0
        w = mid_weights[link]
        mid = w[0] * v[2] + w[1] * phi[2] + w[2] * v[3] + w[3] * phi[3]
        out[link, 0] = v[1] - v[0] - lengths[link] * phi[0]
        out[link, 1] = mid - 0.5 * (v[0] + v[1])
