"""The model and the integrator settings packed into two flat arrays.

A compiled function called from Python pays for every argument it is handed (numba types each
one: ~3.6 us for the 20-field :class:`~model_builder.erls.mesh.ErlsArrays`, ~0.1 us per plain
array).  :func:`pack` therefore lays the fields of an :class:`ErlsArrays` and of the
integrator's :class:`~model_builder.erls.integrator.StepSettings` out in one float and one
int array once per plant, in the order those two declarations give, and compiled code views
them again as :class:`Packed` with :func:`unpack` (slices and reshapes, no copies).  The int
array starts with a table of every field's offset and shape (:data:`SLOT` ints per field), so
neither function writes the order of the fields again.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from model_builder.erls.integrator import StepSettings
from model_builder.erls.mesh import ErlsArrays, ErlsModel
from model_builder.jit import njit

# Per field of the table: offset into the float or int array, then up to four dimensions.
SLOT = 5
_FIELDS = (*ErlsArrays._fields, *StepSettings._fields)
# Position of each field in the table, by name (the order is the declarations' alone).
_AT = {name: k for k, name in enumerate(_FIELDS)}
A_N, A_DOF_A, A_DOF_ZERO = _AT["n"], _AT["dof_a"], _AT["dof_zero"]
A_HALF_BANDWIDTH, A_UNIFORM, A_GRAVITY = _AT["half_bandwidth"], _AT["uniform"], _AT["gravity"]
A_BETA, A_GAMMA, A_GEOM = _AT["beta"], _AT["gamma"], _AT["geom"]
A_ELEM_DOFS, A_ELEM_LINK, A_MATS = _AT["elem_dofs"], _AT["elem_link"], _AT["mats"]
A_LOADS, A_LUMP_MASS, A_DOF_LINK = _AT["loads"], _AT["lump_mass"], _AT["dof_link"]
A_DOF_KIND, A_DOF_S, A_GAUGE_ELEMENTS = _AT["dof_kind"], _AT["dof_s"], _AT["gauge_elements"]
A_GAUGE_ROWS, A_POINTS = _AT["gauge_rows"], _AT["points"]
S_METHOD, S_COEF, S_TOL, S_MAX_ITER = _AT["method"], _AT["coef"], _AT["tol"], _AT["max_iter"]


class Packed(NamedTuple):
    """The compiled step's view of :func:`pack`'s arrays: the model and the step settings."""

    a: ErlsArrays
    s: StepSettings


def pack(model: ErlsModel, settings: StepSettings) -> tuple[np.ndarray, np.ndarray]:
    """``(floats, ints)``: every field of ``model.arrays`` and ``settings``, in order."""
    table = np.zeros(SLOT * len(_FIELDS), dtype=np.int64)
    floats: list[np.ndarray] = []
    ints: list[np.ndarray] = [table]
    sizes = {"f": 0, "i": table.size}
    for k, value in enumerate((*model.arrays, *settings)):
        data = np.asarray(value)
        kind = "f" if data.dtype.kind == "f" else "i"
        table[SLOT * k] = sizes[kind]
        table[SLOT * k + 1:SLOT * k + 1 + data.ndim] = data.shape
        (floats if kind == "f" else ints).append(data.astype(float if kind == "f" else np.int64)
                                                 .ravel())
        sizes[kind] += data.size
    return (np.ascontiguousarray(np.concatenate(floats)),
            np.ascontiguousarray(np.concatenate(ints)))


@njit
def unpack(floats, ints):
    """The :class:`Packed` view of :func:`pack`'s arrays (no copies)."""
    a = ErlsArrays(
        n=_int(ints, A_N), dof_a=_int(ints, A_DOF_A), dof_zero=_int(ints, A_DOF_ZERO),
        half_bandwidth=_int(ints, A_HALF_BANDWIDTH), uniform=_int(ints, A_UNIFORM) != 0,
        gravity=_float(floats, ints, A_GRAVITY), beta=_float(floats, ints, A_BETA),
        gamma=_float(floats, ints, A_GAMMA), geom=_floats1(floats, ints, A_GEOM),
        elem_dofs=_ints2(ints, A_ELEM_DOFS), elem_link=_ints1(ints, A_ELEM_LINK),
        mats=_floats4(floats, ints, A_MATS), loads=_floats4(floats, ints, A_LOADS),
        lump_mass=_floats1(floats, ints, A_LUMP_MASS), dof_link=_ints1(ints, A_DOF_LINK),
        dof_kind=_ints1(ints, A_DOF_KIND), dof_s=_floats1(floats, ints, A_DOF_S),
        gauge_elements=_ints2(ints, A_GAUGE_ELEMENTS),
        gauge_rows=_floats3(floats, ints, A_GAUGE_ROWS), points=_floats2(floats, ints, A_POINTS))
    s = StepSettings(method=_int(ints, S_METHOD), coef=_floats1(floats, ints, S_COEF),
                     tol=_float(floats, ints, S_TOL), max_iter=_int(ints, S_MAX_ITER))
    return Packed(a=a, s=s)


@njit
def _int(ints, k):
    return ints[ints[SLOT * k]]


@njit
def _float(floats, ints, k):
    return floats[ints[SLOT * k]]


@njit
def _ints1(ints, k):
    o = ints[SLOT * k]
    return ints[o:o + ints[SLOT * k + 1]]


@njit
def _ints2(ints, k):
    o, d0, d1 = ints[SLOT * k], ints[SLOT * k + 1], ints[SLOT * k + 2]
    return ints[o:o + d0 * d1].reshape((d0, d1))


@njit
def _floats1(floats, ints, k):
    o = ints[SLOT * k]
    return floats[o:o + ints[SLOT * k + 1]]


@njit
def _floats2(floats, ints, k):
    o, d0, d1 = ints[SLOT * k], ints[SLOT * k + 1], ints[SLOT * k + 2]
    return floats[o:o + d0 * d1].reshape((d0, d1))


@njit
def _floats3(floats, ints, k):
    o, d0, d1, d2 = ints[SLOT * k], ints[SLOT * k + 1], ints[SLOT * k + 2], ints[SLOT * k + 3]
    return floats[o:o + d0 * d1 * d2].reshape((d0, d1, d2))


@njit
def _floats4(floats, ints, k):
    o, d0, d1 = ints[SLOT * k], ints[SLOT * k + 1], ints[SLOT * k + 2]
    d2, d3 = ints[SLOT * k + 3], ints[SLOT * k + 4]
    return floats[o:o + d0 * d1 * d2 * d3].reshape((d0, d1, d2, d3))

