"""The ERLS discretisation of a spec: DOF numbering, element matrices, gauges (section 3).

Unknowns: the elastic nodal displacements ``u`` (global axes: x, y in m, rotation in rad)
measured from the equivalent rigid-link system (ERLS), and the ERLS crank angle ``q`` (rad).
Joints B and C are bearings: the links meeting there share the translation DOFs and keep their
own rotations; A and D are fixed pivots with free rotations.  The horizontal displacement at C is
the DOF forced to zero (section 3); ``x = [u_in, q]`` collects the independent unknowns.

:func:`build_erls` computes, once per mesh, the constant arrays that the compiled kernels of
:mod:`model_builder.erls.kernels` read.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

import numpy as np

from model_builder import beam
from model_builder.link_mesh import check_mesh, gauge_stations
from model_builder.spec import LinkageSpec

TX, TY, ROT = 0, 1, 2
# The local element matrices of ErlsArrays.mats and the element loads of ErlsArrays.loads.
MASS, STIFF, GYRO, DSTIFF = range(4)
LOAD, DLOAD = range(2)


class ErlsArrays(NamedTuple):
    """The constants of one mesh that the compiled kernels read: the one declaration of them.

    :func:`model_builder.erls.packed.pack` lays these fields out in this order for the compiled
    step and :func:`~model_builder.erls.packed.unpack` views them again by name; the kernels of
    :mod:`~model_builder.erls.kernels` and :mod:`~model_builder.erls.residual` take either.
    ``n`` elastic DOFs (the zeroed one included), ``ne`` elements, ``np`` drawing points.
    """

    n: int                      # full elastic DOFs = size of x = [u_in, q]
    dof_a: int                  # crank rotation at A (where the motor torque acts)
    dof_zero: int               # horizontal displacement at C (forced to zero)
    half_bandwidth: int         # of the u_in block of every assembled matrix
    uniform: bool               # every element of a link has the same local matrices
    gravity: float              # m/s^2 along -y
    beta: float                 # Rayleigh mass coefficient (1/s)
    gamma: float                # Rayleigh stiffness coefficient (s)
    geom: np.ndarray            # (6,) l1, l2, l3, xD, yD, branch
    elem_dofs: np.ndarray       # (ne, 6) int: global DOF of each local DOF, -1 where fixed
    elem_link: np.ndarray       # (ne,) int: 0 crank, 1 coupler, 2 follower
    mats: np.ndarray            # (ne, 4, 6, 6) local axes: [MASS] consistent mass, [STIFF]
    #                             stiffness, [GYRO] G - M J_HAT (M_G per unit link rate, eq. 19),
    #                             [DSTIFF] J_HAT K - K J_HAT (dK/dtheta)
    loads: np.ndarray           # (ne, 2, 6, 2): [LOAD] integral rho A N^T dx, [DLOAD] its
    #                             theta-derivative J_HAT L - L J
    lump_mass: np.ndarray       # (n,) lumped masses (kg) and inertias (kg m^2) per DOF
    dof_link: np.ndarray        # (n,) int: link whose ERLS motion defines the DOF's r
    dof_kind: np.ndarray        # (n,) int: TX, TY or ROT
    dof_s: np.ndarray           # (n,) fraction of that link from its first joint
    gauge_elements: np.ndarray  # (3, 2) int: element(s) of gauges C1..C3, -1 if unused
    gauge_rows: np.ndarray      # (3, 2, 6) curvature rows B (eq. 11) at the gauge positions
    points: np.ndarray          # (np, 4) drawing points: link, x DOF, y DOF (-1 at a fixed
    #                             pivot), fraction s along the link


@dataclass(frozen=True)
class ErlsModel:
    """An assembled-once ERLS discretisation of a spec.

    Attributes
    ----------
    spec : LinkageSpec
    mesh : tuple of int
        Elements per link (crank, coupler, follower).
    arrays : ErlsArrays
        The constant arrays the kernels use.
    element_length_m : ndarray, shape (ne,)
    """

    spec: LinkageSpec
    mesh: tuple[int, int, int]
    arrays: ErlsArrays
    element_length_m: np.ndarray

    @property
    def gauge_elements(self) -> np.ndarray:
        """Element(s) holding gauges C1, C2, C3, shape (3, 2); a gauge on an interior node
        averages the curvature of its two neighbours, otherwise the second entry is -1."""
        return self.arrays.gauge_elements

    @property
    def gauge_rows(self) -> np.ndarray:
        """Curvature rows B (eq. 11) of those elements at the gauge position, shape (3, 2, 6)."""
        return self.arrays.gauge_rows

    @property
    def points(self) -> np.ndarray:
        """Drawing points, shape (n_points, 4): link, x DOF, y DOF (-1 at a fixed pivot),
        fraction s along the link; grouped by link (see ``link_slices``)."""
        return self.arrays.points

    @cached_property
    def link_slices(self) -> tuple[slice, slice, slice]:
        """Rows of ``points`` belonging to crank, coupler, follower."""
        ends = np.cumsum([0] + [m + 1 for m in self.mesh])
        return tuple(slice(int(ends[j]), int(ends[j + 1])) for j in range(3))

    @property
    def n_dof(self) -> int:
        """Number of full elastic DOFs (the zeroed one included) = size of x = [u_in, q]."""
        return self.arrays.n

    @cached_property
    def independent(self) -> np.ndarray:
        """Indices of the elastic DOFs that are not forced to zero (``u_in``)."""
        return np.delete(np.arange(self.n_dof), self.arrays.dof_zero)


def split_state(model: ErlsModel, x: np.ndarray) -> tuple[float, np.ndarray]:
    """``x = [u_in, q]`` -> ``(q, u)`` with ``u`` the full elastic vector (zeroed DOF = 0)."""
    u = np.zeros(model.n_dof)
    u[model.independent] = x[:-1]
    return float(x[-1]), u


def pack_state(model: ErlsModel, q: float, u: np.ndarray) -> np.ndarray:
    """Inverse of :func:`split_state`."""
    return np.append(u[model.independent], q)


def build_erls(spec: LinkageSpec, mesh: tuple[int, int, int] | None = None) -> ErlsModel:
    """Number the DOFs of a mesh and compute the element matrices (section 3).

    Raises
    ------
    ArgumentError
        If ``mesh`` is not three element counts in [1, 64].
    """
    mesh = check_mesh(mesh if mesh is not None else spec.erls_mesh)
    dofs = _number_dofs(mesh)
    node_dofs, joint_b, joint_c = dofs.node_dofs, dofs.joint_b, dofs.joint_c
    elem_dofs, elem_link, elem_len, points = [], [], [], []
    for link, n_el in enumerate(mesh):
        nodes = [node_dofs[link, k] for k in range(n_el + 1)]
        points.extend((link, nd[0], nd[1], k / n_el) for k, nd in enumerate(nodes))
        for k in range(n_el):
            elem_dofs.append(nodes[k] + nodes[k + 1])
            elem_link.append(link)
            elem_len.append(spec.links[link].length_m / n_el)
    rot_first = [node_dofs[link, 0][2] for link in range(3)]
    n = len(dofs.link)

    lump = np.zeros(n)
    lump[list(joint_b)] += spec.mass_b_kg
    lump[list(joint_c)] += spec.mass_c_kg
    lump[rot_first[0]] += spec.inertia_a_kgm2
    lump[rot_first[2]] += spec.inertia_d_kgm2

    mats, loads = [], []
    j2 = np.array([[0.0, -1.0], [1.0, 0.0]])
    for link, le in zip(elem_link, elem_len):
        lk = spec.links[link]
        m = beam.mass_matrix(le, lk.mass_per_length_kg_per_m)
        k = beam.stiffness_matrix(le, lk.flexural_stiffness_nm2, lk.axial_stiffness_n)
        ld = beam.load_matrix(le, lk.mass_per_length_kg_per_m)
        gyro = beam.rotation_inertia_matrix(le, lk.mass_per_length_kg_per_m) - m @ beam.J_HAT
        mats.append((m, k, gyro, beam.J_HAT @ k - k @ beam.J_HAT))
        loads.append((ld, beam.J_HAT @ ld - ld @ j2))
    mats, loads = np.array(mats), np.array(loads)
    elem_link = np.array(elem_link, np.int64)
    offsets = np.cumsum((0,) + mesh)
    gauge_elements = -np.ones((3, 2), dtype=np.int64)
    gauge_rows = np.zeros((3, 2, 6))
    for j in range(3):
        for k, (e, xi) in enumerate(gauge_stations(mesh[j], spec.gauge_fractions[j])):
            gauge_elements[j, k] = offsets[j] + e
            gauge_rows[j, k] = beam.curvature_row(xi, elem_len[offsets[j] + e])
    arrays = ErlsArrays(
        n=n, dof_a=rot_first[0], dof_zero=joint_c[0],
        half_bandwidth=_half_bandwidth(elem_dofs, joint_c[0]),
        uniform=_uniform(elem_link, mats), gravity=float(spec.gravity_m_per_s2),
        beta=float(spec.rayleigh_mass_1_per_s), gamma=float(spec.rayleigh_stiffness_s),
        geom=np.array(spec.geometry.params), elem_dofs=np.array(elem_dofs, dtype=np.int64),
        elem_link=elem_link, mats=mats, loads=loads, lump_mass=lump,
        dof_link=np.array(dofs.link, np.int64), dof_kind=np.array(dofs.kind, np.int64),
        dof_s=np.array(dofs.s), gauge_elements=gauge_elements, gauge_rows=gauge_rows,
        points=np.array(points, dtype=float))
    return ErlsModel(spec, mesh, arrays, np.array(elem_len))


def _uniform(elem_link: np.ndarray, mats: np.ndarray) -> bool:
    """Whether the elements of each link have identical mass, stiffness and gyroscopic matrices
    (links in order): the rotated combination of a link is then computed once per link."""
    same = [np.array_equal(mats[e, :3], mats[e - 1, :3])
            for e in range(1, elem_link.size) if elem_link[e] == elem_link[e - 1]]
    return bool(np.all(np.diff(elem_link) >= 0) and all(same))


@dataclass
class _Numbering:
    """DOFs being numbered: per DOF its link, kind and fraction s; per node its 3 DOFs."""

    link: list[int]
    kind: list[int]
    s: list[float]
    node_dofs: dict[tuple[int, int], tuple[int, int, int]]
    joint_b: tuple[int, int] = (-1, -1)
    joint_c: tuple[int, int] = (-1, -1)

    def new(self, link: int, kind: int, s: float) -> int:
        self.link.append(link)
        self.kind.append(kind)
        self.s.append(s)
        return len(self.link) - 1


def _number_dofs(mesh: tuple[int, int, int]) -> _Numbering:
    """Number the DOFs along the chain A -> B -> C -> D (the follower from C back to D).

    Every element then couples a contiguous window of DOFs, so the iteration matrix of the
    integrator is banded apart from the q row and column.
    """
    num = _Numbering([], [], [], {})
    chain = ([(0, k) for k in range(mesh[0] + 1)] + [(1, k) for k in range(mesh[1] + 1)]
             + [(2, k) for k in range(mesh[2], -1, -1)])
    joint_at = {(0, 0): "A", (0, mesh[0]): "B", (1, 0): "B", (1, mesh[1]): "C",
                (2, mesh[2]): "C", (2, 0): "D"}
    joint_trans = {"A": (-1, -1), "D": (-1, -1)}
    for link, k in chain:
        s = k / mesh[link]
        joint = joint_at.get((link, k))
        if joint is None:
            trans = (num.new(link, TX, s), num.new(link, TY, s))
            num.node_dofs[link, k] = (*trans, num.new(link, ROT, s))
            continue
        rot = num.new(link, ROT, s)
        if joint not in joint_trans:
            joint_trans[joint] = (num.new(link, TX, s), num.new(link, TY, s))
        num.node_dofs[link, k] = (*joint_trans[joint], rot)
    num.joint_b, num.joint_c = joint_trans["B"], joint_trans["C"]
    return num


def _half_bandwidth(elem_dofs: list[tuple[int, ...]], dof_zero: int) -> int:
    """Largest |i - j| between DOFs of one element, counted among the independent DOFs."""
    def pos(d: int) -> int:
        return d if d < dof_zero else d - 1
    return max(abs(pos(i) - pos(j)) for dofs in elem_dofs for i in dofs for j in dofs
               if i >= 0 and j >= 0 and dof_zero not in (i, j))
