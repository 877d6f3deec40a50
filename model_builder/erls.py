"""ERLS finite-element model of the flexible four-bar: eqs. (21)-(23) of [Trevisani 2003].

Unknowns: the elastic nodal displacements ``u`` (global axes: x, y in m, rotation in rad) measured
from the equivalent rigid-link system (ERLS), and the ERLS crank angle ``q`` (rad).  Joints B and C
are bearings: the links meeting there share the translation DOFs and keep their own rotations;
A and D are fixed pivots with free rotations.  The horizontal displacement at C is the DOF forced
to zero (section 3); ``x = [u_in, q]`` collects the independent unknowns.

With ``v = S qdot + udot`` (eq. 3) and ``r'' = S qddot + S' qdot^2`` (eq. 5) the model is

    M (r'' + u'') + (2 M_G + beta M + gamma K) u' + K u = f_g + f        (21)
    S^T M (r'' + u'') + S^T (2 M_G + beta M) u' = S^T (f_g + f)           (22)

assembled in the matrix form (23).  The motor torque enters ``f`` on the crank rotation at A.

Everything here is a pure function of an :class:`ErlsModel` (constant arrays built once from a
:class:`~model_builder.spec.LinkageSpec`) and the state; the compiled kernels take the same
arrays, so the integrator in :mod:`model_builder.erls_plant` runs without Python overhead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from model_builder import beam
from model_builder.errors import SolverError
from model_builder.kinematics import (_angle_rates, _point_rates, gravity_potential_j,
                                      link_angles)
from model_builder.modal import CRANK_CASES, ModalResult, solve_modes
from model_builder.spec import LinkageSpec

TX, TY, ROT = 0, 1, 2


class ErlsArrays(NamedTuple):
    """Constant arrays of one mesh, in the layout the compiled kernels read.

    ``n`` full elastic DOFs (including the zeroed one); ``ne`` elements.
    """

    elem_dofs: np.ndarray      # (ne, 6) int: global DOF of each local DOF, -1 where fixed
    elem_link: np.ndarray      # (ne,) int: 0 crank, 1 coupler, 2 follower
    mass_loc: np.ndarray       # (ne, 6, 6) consistent mass, local axes
    stiff_loc: np.ndarray      # (ne, 6, 6) stiffness, local axes
    gyro_loc: np.ndarray       # (ne, 6, 6) G - M J_HAT: M_G per unit link rate (eq. 19)
    dstiff_loc: np.ndarray     # (ne, 6, 6) J_HAT K - K J_HAT: dK/dtheta, local axes
    load_loc: np.ndarray       # (ne, 6, 2) integral rho A N^T dx
    dload_loc: np.ndarray      # (ne, 6, 2) J_HAT L - L J: d(load)/dtheta
    lump_mass: np.ndarray      # (n,) lumped masses (kg) and inertias (kg m^2) per DOF
    dof_link: np.ndarray       # (n,) int: link whose ERLS motion defines the DOF's r
    dof_kind: np.ndarray       # (n,) int: TX, TY or ROT
    dof_s: np.ndarray          # (n,) fraction of that link from its first joint
    geom: np.ndarray           # (6,) l1, l2, l3, xD, yD, branch
    gravity: float             # m/s^2 along -y
    dof_a: int                 # crank rotation at A (where the motor torque acts)
    dof_zero: int              # horizontal displacement at C (forced to zero)
    beta: float                # Rayleigh mass coefficient (1/s)
    gamma: float               # Rayleigh stiffness coefficient (s)
    half_bandwidth: int        # of the u_in block of every assembled matrix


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
    gauge_elements : ndarray of int, shape (3, 2)
        Element(s) holding gauges C1, C2, C3; a gauge on an interior node averages the curvature
        of its two neighbours, otherwise the second entry is -1.
    gauge_rows : ndarray, shape (3, 2, 6)
        Curvature rows B (eq. 11) of those elements at the gauge position.
    points : ndarray, shape (n_points, 4)
        Drawing points: link, x DOF, y DOF (-1 at a fixed pivot), fraction s along the link;
        grouped by link (see ``link_slices``).
    """

    spec: LinkageSpec
    mesh: tuple[int, int, int]
    arrays: ErlsArrays
    element_length_m: np.ndarray
    gauge_elements: np.ndarray
    gauge_rows: np.ndarray
    points: np.ndarray

    @property
    def link_slices(self) -> tuple[slice, slice, slice]:
        """Rows of ``points`` belonging to crank, coupler, follower."""
        ends = np.cumsum([0] + [m + 1 for m in self.mesh])
        return tuple(slice(int(ends[j]), int(ends[j + 1])) for j in range(3))

    @property
    def n_dof(self) -> int:
        """Number of full elastic DOFs (the zeroed one included)."""
        return self.arrays.lump_mass.size

    @property
    def independent(self) -> np.ndarray:
        """Indices of the elastic DOFs that are not forced to zero (``u_in``)."""
        return np.delete(np.arange(self.n_dof), self.arrays.dof_zero)


def build_erls(spec: LinkageSpec, mesh: tuple[int, int, int] | None = None) -> ErlsModel:
    """Number the DOFs of a mesh and compute the element matrices (section 3)."""
    mesh = tuple(mesh) if mesh is not None else spec.erls_mesh
    dof_link: list[int] = []
    dof_kind: list[int] = []
    dof_s: list[float] = []

    def new_dof(link: int, kind: int, s: float) -> int:
        dof_link.append(link)
        dof_kind.append(kind)
        dof_s.append(s)
        return len(dof_link) - 1

    # Number the DOFs along the chain A -> B -> C -> D (the follower from C back to D), so that
    # every element couples a contiguous window of DOFs: the iteration matrix of the integrator
    # is then banded apart from the q row and column.
    chain = ([(0, k) for k in range(mesh[0] + 1)] + [(1, k) for k in range(mesh[1] + 1)]
             + [(2, k) for k in range(mesh[2], -1, -1)])
    joint_at = {(0, 0): "A", (0, mesh[0]): "B", (1, 0): "B", (1, mesh[1]): "C",
                (2, mesh[2]): "C", (2, 0): "D"}
    joint_trans = {"A": (-1, -1), "D": (-1, -1)}
    node_dofs = {}
    for link, k in chain:
        s = k / mesh[link]
        joint = joint_at.get((link, k))
        if joint is None:
            trans = (new_dof(link, TX, s), new_dof(link, TY, s))
            node_dofs[link, k] = (*trans, new_dof(link, ROT, s))
            continue
        rot = new_dof(link, ROT, s)
        if joint not in joint_trans:
            joint_trans[joint] = (new_dof(link, TX, s), new_dof(link, TY, s))
        node_dofs[link, k] = (*joint_trans[joint], rot)
    joint_b, joint_c = joint_trans["B"], joint_trans["C"]
    elem_dofs, elem_link, elem_len = [], [], []
    points = []
    for link, n_el in enumerate(mesh):
        nodes = [node_dofs[link, k] for k in range(n_el + 1)]
        points.extend((link, nd[0], nd[1], k / n_el) for k, nd in enumerate(nodes))
        for k in range(n_el):
            elem_dofs.append(nodes[k] + nodes[k + 1])
            elem_link.append(link)
            elem_len.append(spec.links[link].length_m / n_el)
    rot_first = [node_dofs[link, 0][2] for link in range(3)]
    n = len(dof_link)

    lump = np.zeros(n)
    lump[list(joint_b)] += spec.mass_b_kg
    lump[list(joint_c)] += spec.mass_c_kg
    lump[rot_first[0]] += spec.inertia_a_kgm2
    lump[rot_first[2]] += spec.inertia_d_kgm2

    mass, stiff, gyro, dstiff, load, dload = [], [], [], [], [], []
    j2 = np.array([[0.0, -1.0], [1.0, 0.0]])
    for link, le in zip(elem_link, elem_len):
        lk = spec.links[link]
        m = beam.mass_matrix(le, lk.mass_per_length_kg_per_m)
        k = beam.stiffness_matrix(le, lk.flexural_stiffness_nm2, lk.axial_stiffness_n)
        ld = beam.load_matrix(le, lk.mass_per_length_kg_per_m)
        mass.append(m)
        stiff.append(k)
        gyro.append(beam.rotation_inertia_matrix(le, lk.mass_per_length_kg_per_m)
                    - m @ beam.J_HAT)
        dstiff.append(beam.J_HAT @ k - k @ beam.J_HAT)
        load.append(ld)
        dload.append(beam.J_HAT @ ld - ld @ j2)

    arrays = ErlsArrays(
        elem_dofs=np.array(elem_dofs, dtype=np.int64), elem_link=np.array(elem_link, np.int64),
        mass_loc=np.array(mass), stiff_loc=np.array(stiff), gyro_loc=np.array(gyro),
        dstiff_loc=np.array(dstiff), load_loc=np.array(load), dload_loc=np.array(dload),
        lump_mass=lump, dof_link=np.array(dof_link, np.int64),
        dof_kind=np.array(dof_kind, np.int64), dof_s=np.array(dof_s),
        geom=np.array(spec.geometry.params), gravity=float(spec.gravity_m_per_s2),
        dof_a=rot_first[0], dof_zero=joint_c[0],
        beta=float(spec.rayleigh_mass_1_per_s), gamma=float(spec.rayleigh_stiffness_s),
        half_bandwidth=_half_bandwidth(elem_dofs, joint_c[0]))
    offsets = np.cumsum((0,) + mesh)
    gauge_elements = -np.ones((3, 2), dtype=np.int64)
    gauge_rows = np.zeros((3, 2, 6))
    for j in range(3):
        for k, (e, xi) in enumerate(_gauge(mesh[j], spec.gauge_fractions[j])):
            gauge_elements[j, k] = offsets[j] + e
            gauge_rows[j, k] = beam.curvature_row(xi, elem_len[offsets[j] + e])
    return ErlsModel(spec, mesh, arrays, np.array(elem_len), gauge_elements, gauge_rows,
                     np.array(points, dtype=float))


def _half_bandwidth(elem_dofs: list[tuple[int, ...]], dof_zero: int) -> int:
    """Largest |i - j| between DOFs of one element, counted among the independent DOFs."""
    def pos(d: int) -> int:
        return d if d < dof_zero else d - 1
    return max(abs(pos(i) - pos(j)) for dofs in elem_dofs for i in dofs for j in dofs
               if i >= 0 and j >= 0 and dof_zero not in (i, j))


def _gauge(n_el: int, fraction: float) -> list[tuple[int, float]]:
    """(element of the link, xi) of a gauge; on an interior node both neighbours are used."""
    pos = fraction * n_el
    k = round(pos)
    if abs(pos - k) < 1e-9 and 0 < k < n_el:
        return [(k - 1, 1.0), (k, 0.0)]
    e = min(int(pos), n_el - 1)
    return [(e, pos - e)]


# ---------------------------------------------------------------------------------------------
# Compiled kernels
# ---------------------------------------------------------------------------------------------

@njit(cache=True)
def _rotate_add(out, x_loc, c, s, dofs, weight):
    """out[dofs, dofs] += weight * T^T x_loc T for the element rotation T(theta) (eqs. 16-19).

    T = blockdiag(R, R), R = [[c, s, 0], [-s, c, 0], [0, 0, 1]]; written out because the 6x6
    products dominate the cost of an assembly.
    """
    y = np.empty((6, 6))
    for k in range(6):
        for o in (0, 3):
            y[k, o] = x_loc[k, o] * c - x_loc[k, o + 1] * s
            y[k, o + 1] = x_loc[k, o] * s + x_loc[k, o + 1] * c
            y[k, o + 2] = x_loc[k, o + 2]
    for o in (0, 3):
        d0, d1, d2 = dofs[o], dofs[o + 1], dofs[o + 2]
        for j in range(6):
            dj = dofs[j]
            if dj < 0:
                continue
            if d0 >= 0:
                out[d0, dj] += weight * (c * y[o, j] - s * y[o + 1, j])
            if d1 >= 0:
                out[d1, dj] += weight * (s * y[o, j] + c * y[o + 1, j])
            if d2 >= 0:
                out[d2, dj] += weight * y[o + 2, j]


@njit(cache=True)
def _rotate_add_vec(out, l_loc, c, s, dofs, weight, gx, gy):
    """out[dofs] += weight * T^T l_loc R^T g: an element's gravity vector (eq. 18)."""
    glx = c * gx + s * gy
    gly = -s * gx + c * gy
    for b in range(2):
        o = 3 * b
        fx = l_loc[o, 0] * glx + l_loc[o, 1] * gly
        fy = l_loc[o + 1, 0] * glx + l_loc[o + 1, 1] * gly
        fr = l_loc[o + 2, 0] * glx + l_loc[o + 2, 1] * gly
        vals = (c * fx - s * fy, s * fx + c * fy, fr)
        for k in range(3):
            d = dofs[o + k]
            if d >= 0:
                out[d] += weight * vals[k]


@njit(cache=True)
def _sensitivity(a, q):
    """Link angles, rates, and S, dS/dq of every DOF (eqs. 3-5)."""
    l1, l2, l3, xd, yd, br = a.geom[0], a.geom[1], a.geom[2], a.geom[3], a.geom[4], a.geom[5]
    th, d1, d2 = _angle_rates(q, l1, l2, l3, xd, yd, br)
    n = a.dof_link.size
    S = np.empty(n)
    dS = np.empty(n)
    for i in range(n):
        link = a.dof_link[i]
        if a.dof_kind[i] == 2:
            S[i] = d1[link]
            dS[i] = d2[link]
        else:
            r = _point_rates(link, a.dof_s[i], l1, l2, l3, xd, yd, th, d1, d2)
            k = a.dof_kind[i]
            S[i] = r[2 + k]
            dS[i] = r[4 + k]
    return th, d1, S, dS


@njit(cache=True)
def _assemble(a, q):
    """Global M, K, M_G per unit qdot, f_g, S and dS/dq at ERLS angle q (eqs. 16-19)."""
    th, d1, S, dS = _sensitivity(a, q)
    n = S.size
    M = np.zeros((n, n))
    K = np.zeros((n, n))
    MG1 = np.zeros((n, n))
    fg = np.zeros(n)
    for e in range(a.elem_link.size):
        link = a.elem_link[e]
        c, s = math.cos(th[link]), math.sin(th[link])
        dofs = a.elem_dofs[e]
        _rotate_add(M, a.mass_loc[e], c, s, dofs, 1.0)
        _rotate_add(K, a.stiff_loc[e], c, s, dofs, 1.0)
        _rotate_add(MG1, a.gyro_loc[e], c, s, dofs, d1[link])
        _rotate_add_vec(fg, a.load_loc[e], c, s, dofs, 1.0, 0.0, -a.gravity)
    for i in range(n):
        M[i, i] += a.lump_mass[i]
        if a.dof_kind[i] == 1:
            fg[i] -= a.lump_mass[i] * a.gravity
    return M, K, MG1, fg, S, dS


@njit(cache=True)
def _assemble_dq(a, q):
    """d/dq of the global K and f_g at ERLS angle q (rotation of each element frame)."""
    th, d1, S, dS = _sensitivity(a, q)
    n = S.size
    dK = np.zeros((n, n))
    dfg = np.zeros(n)
    for e in range(a.elem_link.size):
        link = a.elem_link[e]
        c, s = math.cos(th[link]), math.sin(th[link])
        dofs = a.elem_dofs[e]
        _rotate_add(dK, a.dstiff_loc[e], c, s, dofs, d1[link])
        _rotate_add_vec(dfg, a.dload_loc[e], c, s, dofs, d1[link], 0.0, -a.gravity)
    return dK, dfg


@njit(cache=True)
def _system(a, x, xd, torque):
    """Mass matrix and right-hand side of eq. (23), plus the matrices the Jacobian reuses.

    ``x = [u_in, q]``, ``xd`` its rate.  Returns ``(Mhat, F, M, K, MG1, S, MdS, MGud)`` with the
    full-size products M dS/dq and M_G1 udot (the centripetal and Coriolis directions).
    """
    n = x.size
    z = a.dof_zero
    q, qd = x[n - 1], xd[n - 1]
    M, K, MG1, fg, S, dS = _assemble(a, q)
    u = np.zeros(n)
    ud = np.zeros(n)
    for i in range(n - 1):
        j = i if i < z else i + 1
        u[j] = x[i]
        ud[j] = xd[i]
    # Every matrix-vector product in one pass over the rows.
    MdS = np.empty(n)
    MGud = np.empty(n)
    MS = np.empty(n)
    f = np.empty(n)
    fe = np.empty(n)
    for i in range(n):
        mds = mgud = mud = ms = kud = ku = 0.0
        for j in range(n):
            m = M[i, j]
            k = K[i, j]
            mds += m * dS[j]
            mud += m * ud[j]
            ms += m * S[j]
            mgud += MG1[i, j] * ud[j]
            kud += k * ud[j]
            ku += k * u[j]
        MdS[i], MGud[i], MS[i] = mds, mgud, ms
        # The forces without the second derivatives: the vector t of eq. (23).
        f[i] = fg[i] - mds * qd * qd - 2.0 * qd * mgud - a.beta * mud
        fe[i] = f[i] - a.gamma * kud - ku
    f[a.dof_a] += torque
    fe[a.dof_a] += torque
    Mhat = np.empty((n, n))
    F = np.empty(n)
    sms = 0.0
    sf = 0.0
    for i in range(n):
        sms += S[i] * MS[i]
        sf += S[i] * f[i]
    for i in range(n - 1):
        ii = i if i < z else i + 1
        for j in range(n - 1):
            jj = j if j < z else j + 1
            Mhat[i, j] = M[ii, jj]
        Mhat[i, n - 1] = MS[ii]
        Mhat[n - 1, i] = MS[ii]
        F[i] = fe[ii]
    Mhat[n - 1, n - 1] = sms
    F[n - 1] = sf
    return Mhat, F, M, K, MG1, S, MdS, MGud


# ---------------------------------------------------------------------------------------------
# Public pure functions
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class StaticState:
    """Static equilibrium: ERLS angle (rad), elastic displacements (full vector), torque (N m)."""

    q_rad: float
    u: np.ndarray
    torque_nm: float
    alpha_rad: float


def split_state(model: ErlsModel, x: np.ndarray) -> tuple[float, np.ndarray]:
    """``x = [u_in, q]`` -> ``(q, u)`` with ``u`` the full elastic vector (zeroed DOF = 0)."""
    u = np.zeros(model.n_dof)
    u[model.independent] = x[:-1]
    return float(x[-1]), u


def pack_state(model: ErlsModel, q: float, u: np.ndarray) -> np.ndarray:
    """Inverse of :func:`split_state`."""
    return np.append(u[model.independent], q)


def static_at_q(model: ErlsModel, q_rad: float) -> StaticState:
    """Static equilibrium with the ERLS at angle ``q_rad``: eqs. (21)-(22) without motion.

    The holding torque follows from eq. (22), tau = -S^T f_g / S_A (the rigid kinetostatic torque
    at q, exactly, since the shape functions carry rigid motions exactly); then K_in u_in = f_in.
    """
    a = model.arrays
    M, K, MG1, fg, S, dS = _assemble(a, float(q_rad))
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
    out = _system(model.arrays, np.asarray(x, float), np.asarray(xd, float), float(torque_nm))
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
    M, K, MG1, fg, S, dS = _assemble(a, st.q_rad)
    dK, dfg = _assemble_dq(a, st.q_rad)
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
    alpha, c, xy = _measure(model.arrays, model.gauge_elements, model.gauge_rows, model.points,
                            np.asarray(x, dtype=float))
    return float(alpha), c, tuple(xy[sl] for sl in model.link_slices)


@njit(cache=True)
def _measure(a, gauge_elements, gauge_rows, points, x):
    n = x.size
    u = np.zeros(n)
    for i in range(n - 1):
        u[i if i < a.dof_zero else i + 1] = x[i]
    q = x[n - 1]
    alpha, c = _sensors(a, gauge_elements, gauge_rows, q, u)
    return alpha, c, _points(a, points, q, u)


@njit(cache=True)
def _sensors(a, gauge_elements, gauge_rows, q, u):
    l1, l2, l3, xd, yd, br = a.geom[0], a.geom[1], a.geom[2], a.geom[3], a.geom[4], a.geom[5]
    th = _angle_rates(q, l1, l2, l3, xd, yd, br)[0]
    c = np.zeros(3)
    for j in range(3):
        count = 0
        for k in range(2):
            e = gauge_elements[j, k]
            if e < 0:
                continue
            count += 1
            ct, st = math.cos(th[a.elem_link[e]]), math.sin(th[a.elem_link[e]])
            for b in range(2):
                o = 3 * b
                dx, dy, dr = a.elem_dofs[e, o], a.elem_dofs[e, o + 1], a.elem_dofs[e, o + 2]
                ux = u[dx] if dx >= 0 else 0.0
                uy = u[dy] if dy >= 0 else 0.0
                c[j] += (gauge_rows[j, k, o + 1] * (-st * ux + ct * uy)
                         + gauge_rows[j, k, o + 2] * u[dr])
        c[j] /= count
    return q + u[a.dof_a], c


@njit(cache=True)
def _points(a, points, q, u):
    l1, l2, l3, xd, yd, br = a.geom[0], a.geom[1], a.geom[2], a.geom[3], a.geom[4], a.geom[5]
    th, d1, d2 = _angle_rates(q, l1, l2, l3, xd, yd, br)
    xy = np.empty((points.shape[0], 2))
    for k in range(points.shape[0]):
        link, dx, dy = int(points[k, 0]), int(points[k, 1]), int(points[k, 2])
        r = _point_rates(link, points[k, 3], l1, l2, l3, xd, yd, th, d1, d2)
        xy[k, 0] = r[0] + (u[dx] if dx >= 0 else 0.0)
        xy[k, 1] = r[1] + (u[dy] if dy >= 0 else 0.0)
    return xy


def energies(model: ErlsModel, x: np.ndarray, xd: np.ndarray) -> tuple[float, float, float]:
    """Kinetic, gravity and strain energy (J) of the ERLS model at state (x, xd).

    Kinetic ½ v^T M v with v = S qdot + udot (the velocity of eq. (3) plus the elastic one);
    gravity -f_g . (r + u) with the rigid part from the kinetostatic potential; strain ½ u^T K u.
    These are the energies consistent with eqs. (21)-(22) up to the terms the ERLS neglects.
    """
    a = model.arrays
    q, u = split_state(model, x)
    qd, ud = split_state(model, xd)
    M, K, MG1, fg, S, dS = _assemble(a, q)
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
        raise ValueError(f"crank must be one of {CRANK_CASES}, got {crank!r}")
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
    shares = _link_strain_shares(model, st.q_rad, shapes)
    return ModalResult("erls", float(alpha_rad), crank, freqs, shares, rate)


def _link_strain_shares(model: ErlsModel, q_rad: float, shapes: np.ndarray) -> np.ndarray:
    """Strain-energy share of each link for each mode shape (columns of ``shapes``, x-coords)."""
    a = model.arrays
    th = link_angles(model.spec.geometry, q_rad)
    shares = np.zeros((shapes.shape[1], 3))
    for m in range(shapes.shape[1]):
        u = split_state(model, shapes[:, m])[1]
        for e, dofs in enumerate(a.elem_dofs):
            ue = np.where(dofs >= 0, u[np.maximum(dofs, 0)], 0.0)
            ul = beam.rotation_to_local(th[a.elem_link[e]]) @ ue
            shares[m, a.elem_link[e]] += 0.5 * ul @ a.stiff_loc[e] @ ul
    return shares / shares.sum(axis=1, keepdims=True)
