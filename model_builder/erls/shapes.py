"""The deformed links of an ERLS state, drawn with the elements' own shape functions.

For drawing (the meshcat view, the log's scene): points along every element, on the rigid-link
pose (the ERLS at q) and displaced by the element's interpolated elastic field
``R(theta)^T N(xi) T(theta) u_e`` (eqs. (8)-(11)), so a bent link is drawn as the model bends it,
not as straight segments between nodes.
"""

from __future__ import annotations

import math

import numpy as np

from model_builder import beam
from model_builder.erls.mesh import ErlsModel, split_state
from model_builder.kinematics import angle_rates, point_rates


def link_shapes(model: ErlsModel, x: np.ndarray, points_per_element: int = 4
                ) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """Per link (crank, coupler, follower): ``(rigid_m, deformed_m)``, each of shape (k, 2).

    ``rigid_m`` are points of the ERLS pose at q, ``deformed_m`` the same material points with
    the elastic displacement of the state ``x = [u_in, q]`` added (m).
    """
    q, u = split_state(model, x)
    geom = model.spec.geometry
    th, d1, d2 = angle_rates(geom, q)
    l1, l2, l3, xd, yd, _ = geom.params
    a = model.arrays
    xis = np.linspace(0.0, 1.0, points_per_element + 1)
    out = []
    for link, n_el in enumerate(model.mesh):
        first = int(np.cumsum((0,) + model.mesh)[link])
        c, s = math.cos(th[link]), math.sin(th[link])
        to_global = np.array([[c, -s], [s, c]])
        rigid, deformed = [], []
        for e in range(first, first + n_el):
            dofs = a.elem_dofs[e]
            ue = np.where(dofs >= 0, u[np.maximum(dofs, 0)], 0.0)
            local = beam.rotation_to_local(th[link]) @ ue
            le = float(model.element_length_m[e])
            for xi in xis[:-1] if e < first + n_el - 1 else xis:
                frac = ((e - first) + xi) / n_el
                r = point_rates(link, frac, l1, l2, l3, xd, yd, th, d1, d2)
                p = np.array([r[0], r[1]])
                rigid.append(p)
                deformed.append(p + to_global @ (beam.shape_functions(xi, le) @ local))
        out.append((np.array(rigid), np.array(deformed)))
    return tuple(out)
