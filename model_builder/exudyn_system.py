"""The flexible four-bar of a :class:`LinkageSpec` as an Exudyn multibody system.

An independent reference for the ERLS model (:mod:`model_builder.erls`): absolute nodal
coordinates instead of small displacements from a rigid-link system, so none of the ERLS
simplifications (eqs. (9), (10) and the neglected term of eq. (15) of [Trevisani 2003]) are made.

Model
-----
* Each link is a chain of ``ObjectANCFCable2D`` elements on ``NodePoint2DSlope1`` nodes
  ``[x, y, x', y']``, straight and stress-free in the rigid pose at crank angle ``alpha``
  (:func:`model_builder.kinematics.pose`), directed A->B, B->C, D->C so that the element's local
  +y (the side its ``CurvatureLocal`` counts positive) is the counter-clockwise side of the link,
  the sign convention of :class:`~model_builder.plant.Measurement`.
* Rigid hubs at A and D (``ObjectRigidBody2D``) carry the concentrated inertias, are pinned to
  ground at their centre and clamp the first node of crank and follower (position and slope
  direction).  Their mass is immaterial (the centre is fixed) and set to :data:`HUB_MASS_KG`.
* The bearings B and C are point masses (``ObjectMassPoint2D``, inertia neglected as in section
  3), pinned to the two link ends that meet there.
* Gravity acts on every element and point mass; the motor torque acts on hub A.
* Rayleigh damping: the stiffness-proportional term is material damping of the elements,
  ``bendingDamping = gamma EJ``, ``axialDamping = gamma EA`` (strain-rate damping, so it does
  not brake rigid motion).  The mass-proportional term of eq. (21) acts on elastic velocities
  only; the elements have no such term and it is left out: :mod:`validation.compare` measures
  on the ERLS model that it changes neither the modes nor the open-loop response measurably.
* A coordinate constraint on the rotation of hub A ("the lock") holds the crank for statics and
  the locked-crank modes; the measured crank angle alpha is the rotation of hub A.

Exudyn's own eigenvalue helpers linearise the equations of motion without the constraint-force
term lambda^T d2C/dq2 (a rigid pendulum comes out with zero stiffness), which here carries the
motor torque through the clamp of hub A.  :func:`linearize` therefore adds that term by central
differences of the constraint forces, the only part Exudyn does not differentiate itself.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass
from typing import Iterator

import exudyn as exu
import exudyn.itemInterface as eii
import numpy as np
import scipy.linalg

from model_builder.errors import SolverError
from model_builder.kinematics import pose
from model_builder.link_mesh import check_mesh, gauge_stations
from model_builder.spec import LinkageSpec, LinkSpec

HUB_MASS_KG = 0.01
# Static Newton: converged when the coordinate increments have dropped by this factor (a
# residual test cannot get below round-off times the element stiffness, ~1e-8 of the weight
# here and 1e-5 in the rigid-link limit).
STATIC_TOLERANCE = 1e-10
# Coordinate perturbation (m, or - for slopes) of the constraint-force differences in linearize.
FD_STEP = 1e-6

_CONFIG = exu.ConfigurationType
_OUT = exu.OutputVariableType


@contextlib.contextmanager
def quiet() -> Iterator[None]:
    """Keep Exudyn's console output off stdout while the block runs (failures are raised)."""
    previous = exu.config.printToConsole
    exu.config.printToConsole = False
    try:
        yield
    finally:
        exu.config.printToConsole = previous


@dataclass(frozen=True)
class Gauge:
    """A strain gauge: ``CurvatureLocal`` sensors on the element(s) it lies on.

    A gauge on a node between two elements averages both sides (cubic ANCF curvature jumps at
    nodes), as the ERLS model does.
    """

    elements: tuple[int, ...]
    local_x_m: tuple[float, ...]
    sensors: tuple[int, ...]


@dataclass(frozen=True)
class ExudynLinkage:
    """Handles of one assembled Exudyn model of a spec (the system itself is mutable).

    Attributes
    ----------
    spec : LinkageSpec
    mesh : tuple of int
        ANCF elements on crank, coupler, follower.
    alpha_ref_rad : float
        Crank angle of the stress-free reference pose; the lock holds hub A there.
    system_container, mbs
        The Exudyn ``SystemContainer`` and its ``MainSystem``.
    link_nodes : tuple of tuple of int
        ANCF node numbers of each link, from its first joint (A, B, D).
    link_elements : tuple of tuple of int
        ANCF element numbers of each link, in the same order.
    element_length_m : tuple of float
        Element length of each link.
    tangents : tuple of ndarray
        Unit vector (2,) along each link in the reference pose.
    hub_a : int
        Node of hub A (its third coordinate is the crank rotation from ``alpha_ref_rad``).
    lock : int
        The coordinate constraint on hub A's rotation.
    torque_load : int
        The motor torque load on hub A.
    gauges : tuple of Gauge
        Gauges C1, C2, C3.
    """

    spec: LinkageSpec
    mesh: tuple[int, int, int]
    alpha_ref_rad: float
    system_container: exu.SystemContainer
    mbs: exu.MainSystem
    link_nodes: tuple[tuple[int, ...], ...]
    link_elements: tuple[tuple[int, ...], ...]
    element_length_m: tuple[float, float, float]
    tangents: tuple[np.ndarray, np.ndarray, np.ndarray]
    hub_a: int
    lock: int
    torque_load: int
    gauges: tuple[Gauge, Gauge, Gauge]


def build_exudyn(spec: LinkageSpec, mesh: tuple[int, int, int] | None = None,
                 alpha_rad: float = 0.0) -> ExudynLinkage:
    """Assemble the Exudyn model of ``spec``, stress-free in the rigid pose at ``alpha_rad``.

    The lock is active and the motor torque zero; call :func:`solve_static` next.

    Raises
    ------
    ArgumentError
        If ``mesh`` is not three element counts in [1, 64].
    AssemblyError
        If the rigid linkage cannot close at ``alpha_rad``.
    """
    mesh = check_mesh(mesh if mesh is not None else spec.exudyn_mesh)
    p = pose(spec.geometry, alpha_rad)
    sc = exu.SystemContainer()
    mbs = sc.AddSystem()
    ground = mbs.AddObject(eii.ObjectGround())
    ground_node = mbs.AddNode(eii.NodePointGround())
    gravity = [0.0, -spec.gravity_m_per_s2, 0.0]
    starts, ends = (p.a_m, p.b_m, p.d_m), (p.b_m, p.c_m, p.c_m)
    link_nodes, link_elements, lengths, tangents = [], [], [], []
    for link, n_el, start, end in zip(spec.links, mesh, starts, ends):
        nodes, elements = add_link(mbs, link, start, end, n_el, spec.rayleigh_stiffness_s,
                                   gravity)
        link_nodes.append(nodes)
        link_elements.append(elements)
        lengths.append(link.length_m / n_el)
        tangents.append((end - start) / link.length_m)
    hub_a = add_hub(mbs, ground, p.a_m, p.theta_rad[0], spec.inertia_a_kgm2, link_nodes[0][0])
    add_hub(mbs, ground, p.d_m, p.theta_rad[2], spec.inertia_d_kgm2, link_nodes[2][0])
    add_bearing(mbs, p.b_m, spec.mass_b_kg, gravity, link_nodes[0][-1], link_nodes[1][0])
    add_bearing(mbs, p.c_m, spec.mass_c_kg, gravity, link_nodes[1][-1], link_nodes[2][-1])
    torque_load = mbs.AddLoad(eii.LoadTorqueVector(
        markerNumber=mbs.AddMarker(eii.MarkerNodeRigid(nodeNumber=hub_a)),
        loadVector=[0.0, 0.0, 0.0]))
    lock = mbs.AddObject(eii.ObjectConnectorCoordinate(markerNumbers=[
        mbs.AddMarker(eii.MarkerNodeCoordinate(nodeNumber=ground_node, coordinate=0)),
        mbs.AddMarker(eii.MarkerNodeCoordinate(nodeNumber=hub_a, coordinate=2))]))
    gauges = tuple(_gauge(mbs, link_elements[j], lengths[j], mesh[j], spec.gauge_fractions[j])
                   for j in range(3))
    with quiet():
        mbs.Assemble()
    return ExudynLinkage(spec, mesh, float(alpha_rad), sc, mbs, tuple(link_nodes),
                         tuple(link_elements), tuple(lengths), tuple(tangents), hub_a, lock,
                         torque_load, gauges)


def add_link(mbs: exu.MainSystem, link: LinkSpec, start: np.ndarray, end: np.ndarray,
             n_elements: int, gamma_s: float, gravity: list[float]
             ) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """A straight, stress-free chain of ANCF cable elements from ``start`` to ``end`` (m).

    Material damping ``gamma_s`` (s) is the stiffness-proportional Rayleigh term: bending and
    axial damping ``gamma EJ`` and ``gamma EA``.  Returns the node and element numbers.
    """
    tangent = (end - start) / link.length_m
    nodes = tuple(mbs.AddNode(eii.NodePoint2DSlope1(
        referenceCoordinates=[*(start + (k / n_elements) * (end - start)), *tangent]))
        for k in range(n_elements + 1))
    elements = []
    for k in range(n_elements):
        elem = mbs.AddObject(eii.ObjectANCFCable2D(
            nodeNumbers=[nodes[k], nodes[k + 1]], length=link.length_m / n_elements,
            massPerLength=link.mass_per_length_kg_per_m,
            bendingStiffness=link.flexural_stiffness_nm2,
            axialStiffness=link.axial_stiffness_n,
            bendingDamping=gamma_s * link.flexural_stiffness_nm2,
            axialDamping=gamma_s * link.axial_stiffness_n))
        _add_weight(mbs, elem, gravity)
        elements.append(elem)
    return nodes, tuple(elements)


def _add_weight(mbs: exu.MainSystem, body: int, gravity: list[float]) -> None:
    marker = mbs.AddMarker(eii.MarkerBodyMass(bodyNumber=body))
    mbs.AddLoad(eii.LoadMassProportional(markerNumber=marker, loadVector=gravity))


def add_hub(mbs: exu.MainSystem, ground: int, centre: np.ndarray, angle_rad: float,
            inertia_kgm2: float, clamped_node: int) -> int:
    """A hub pinned to ground at ``centre`` that clamps ``clamped_node``; returns its node."""
    node = mbs.AddNode(eii.NodeRigidBody2D(referenceCoordinates=[*centre, angle_rad]))
    body = mbs.AddObject(eii.ObjectRigidBody2D(nodeNumber=node, mass=HUB_MASS_KG,
                                               inertia=inertia_kgm2))
    pivot = mbs.AddMarker(eii.MarkerBodyPosition(bodyNumber=ground,
                                                 localPosition=[*centre, 0.0]))
    mbs.AddObject(eii.ObjectJointRevolute2D(markerNumbers=[
        pivot, mbs.AddMarker(eii.MarkerBodyPosition(bodyNumber=body))]))
    mbs.AddObject(eii.ObjectJointGeneric(
        markerNumbers=[mbs.AddMarker(eii.MarkerBodyRigid(bodyNumber=body)),
                       mbs.AddMarker(eii.MarkerNodeRigid(nodeNumber=clamped_node))],
        constrainedAxes=[1, 1, 0, 0, 0, 1]))
    return node


def add_bearing(mbs: exu.MainSystem, centre: np.ndarray, mass_kg: float,
                gravity: list[float], node_1: int, node_2: int) -> None:
    """A point mass at ``centre`` pinned to the ends ``node_1`` and ``node_2`` of two links."""
    node = mbs.AddNode(eii.NodePoint2D(referenceCoordinates=list(centre)))
    body = mbs.AddObject(eii.ObjectMassPoint2D(nodeNumber=node, mass=mass_kg))
    _add_weight(mbs, body, gravity)
    centre_marker = mbs.AddMarker(eii.MarkerNodePosition(nodeNumber=node))
    for end in (node_1, node_2):
        mbs.AddObject(eii.ObjectJointRevolute2D(markerNumbers=[
            mbs.AddMarker(eii.MarkerNodePosition(nodeNumber=end)), centre_marker]))


def _gauge(mbs: exu.MainSystem, elements: tuple[int, ...], le: float, n_el: int,
           fraction: float) -> Gauge:
    """Curvature sensors of a gauge at ``fraction`` of a link of ``n_el`` elements."""
    on = tuple((elements[e], xi * le) for e, xi in gauge_stations(n_el, fraction))
    sensors = tuple(mbs.AddSensor(eii.SensorBody(
        bodyNumber=e, localPosition=[x, 0.0, 0.0], writeToFile=False,
        outputVariableType=_OUT.CurvatureLocal)) for e, x in on)
    return Gauge(tuple(e for e, _ in on), tuple(x for _, x in on), sensors)


def simulation_settings() -> exu.SimulationSettings:
    """Settings with every file output off (solution, sensors) and the solvers silent."""
    settings = exu.SimulationSettings()
    settings.solution.file.write = False
    settings.solution.sensors.active = False
    settings.timeIntegration.verboseMode = 0
    settings.staticSolver.verboseMode = 0
    settings.show.computationTime = False
    settings.show.statistics = False
    return settings


def solve_static(lk: ExudynLinkage) -> float:
    """Static equilibrium with the crank locked at ``alpha_ref_rad``; returns the torque (N m).

    The holding torque is the force of the lock with no motor torque applied.  The equilibrium
    becomes the initial state of the system (at rest), which the eigenvalue and time
    integration solvers start from.

    Raises
    ------
    SolverError
        If Newton's method does not converge.
    """
    mbs = lk.mbs
    mbs.SetObjectParameter(lk.lock, "activeConnector", True)
    mbs.SetLoadParameter(lk.torque_load, "loadVector", [0.0, 0.0, 0.0])
    settings = simulation_settings()
    newton = settings.staticSolver.newton
    newton.relativeTolerance = STATIC_TOLERANCE
    newton.absoluteTolerance = STATIC_TOLERANCE
    newton.useModifiedNewton = False
    newton.residualMode = 1
    with quiet():
        try:
            ok = mbs.SolveStatic(settings)
        except exu.SolverError:
            ok = False
    if not ok:
        raise SolverError(f"Exudyn static equilibrium at alpha = "
                          f"{math.degrees(lk.alpha_ref_rad):.3f} deg did not converge")
    torque = float(mbs.GetObjectOutput(lk.lock, _OUT.Force))
    state = mbs.systemData.GetSystemState(configuration=_CONFIG.Current)
    mbs.systemData.SetSystemState(state, configuration=_CONFIG.Initial)
    return torque


def release_crank(lk: ExudynLinkage, torque_nm: float) -> None:
    """Deactivate the lock and apply ``torque_nm`` on hub A (initial state unchanged otherwise).

    Applied with the holding torque after :func:`solve_static`, the initial state stays an
    equilibrium; the lock's multiplier is zeroed so that the initial state is consistent.
    """
    mbs = lk.mbs
    mbs.SetObjectParameter(lk.lock, "activeConnector", False)
    mbs.SetLoadParameter(lk.torque_load, "loadVector", [0.0, 0.0, float(torque_nm)])
    lam = np.array(mbs.systemData.GetAECoordinates(configuration=_CONFIG.Initial))
    lam[list(mbs.systemData.GetObjectLTGAE(lk.lock))] = 0.0
    mbs.systemData.SetAECoordinates(lam, configuration=_CONFIG.Initial)


def linearize(mbs: exu.MainSystem) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Mass and tangent stiffness about the initial state, reduced to the constraint manifold.

    Returns ``(M, C, K, N)``: ``N`` (n_ode2, n_free) spans the null space of the active
    constraint Jacobian, ``M = N^T M_q N``, ``C = N^T D_q N`` (material damping) and
    ``K = N^T (K_q + d(C_q^T lambda)/dq) N`` with ``K_q`` the tangent stiffness Exudyn
    assembles (elements, loads) and the constraint-force term added by central differences
    with the multipliers of the initial state held fixed.  ``K`` is not symmetric in general.

    The initial state must come from Exudyn's static solver (:func:`solve_static`): its
    dynamic solver stores the multipliers with the opposite sign.
    """
    settings = simulation_settings()
    solver = exu.MainSolverStatic()
    with quiet():
        solver.InitializeSolver(mbs, settings)
        n2 = solver.GetODE2size()
        solver.ComputeMassMatrix(mbs)
        mass = np.array(solver.GetSystemMassMatrix())[:n2, :n2]
        stiffness = _jacobian(solver, mbs, -1.0, 0.0, with_constraints=False)[:n2, :n2]
        damping = _jacobian(solver, mbs, 0.0, -1.0, with_constraints=False)[:n2, :n2]
        cq = _jacobian(solver, mbs, 0.0, 0.0, with_constraints=True)[n2:, :n2]
        q0 = np.array(mbs.systemData.GetODE2Coordinates(configuration=_CONFIG.Current))
        for j in range(n2):
            forces = []
            for sign in (1.0, -1.0):
                q = q0.copy()
                q[j] += sign * FD_STEP
                mbs.systemData.SetODE2Coordinates(q, configuration=_CONFIG.Current)
                solver.ComputeNewtonResidual(mbs, settings)
                residual = np.array(solver.GetSystemResidual())[:n2]
                solver.ComputeODE2RHS(mbs)
                forces.append(residual - np.array(solver.GetSystemResidual())[:n2])
            stiffness[:, j] -= (forces[0] - forces[1]) / (2.0 * FD_STEP)
        mbs.systemData.SetODE2Coordinates(q0, configuration=_CONFIG.Current)
        solver.FinalizeSolver(mbs, settings)
    active = np.linalg.norm(cq, axis=1) > 0.0
    basis = scipy.linalg.null_space(cq[active])
    return (basis.T @ mass @ basis, basis.T @ damping @ basis, basis.T @ stiffness @ basis,
            basis)


def _jacobian(solver: exu.MainSolverStatic, mbs: exu.MainSystem, k_factor: float,
              d_factor: float, with_constraints: bool) -> np.ndarray:
    """A fresh system Jacobian: ``k_factor`` d(RHS)/dq + ``d_factor`` d(RHS)/dq' (+ C_q)."""
    solver.ComputeJacobianODE2RHS(mbs, scalarFactor_ODE2=k_factor, scalarFactor_ODE2_t=d_factor,
                                  scalarFactor_ODE1=0.0)
    if with_constraints:
        solver.ComputeJacobianAE(mbs, scalarFactor_ODE2=1.0, scalarFactor_ODE2_t=0.0,
                                 scalarFactor_ODE1=0.0, velocityLevel=False)
    return np.array(solver.GetSystemJacobian())


def node_coordinates(lk: ExudynLinkage, vector: np.ndarray) -> list[np.ndarray]:
    """Per link, the (n_nodes, 4) block ``[x, y, x', y']`` of an ODE2-coordinate vector."""
    out = []
    for nodes in lk.link_nodes:
        idx = [lk.mbs.GetNodeODE2Index(n) for n in nodes]
        out.append(np.array([vector[i:i + 4] for i in idx]))
    return out


def read_sensors(lk: ExudynLinkage) -> tuple[float, np.ndarray, tuple[np.ndarray, ...]]:
    """Crank angle alpha (rad), curvatures C1..C3 (1/m) and link node positions (m), now."""
    mbs = lk.mbs
    alpha = lk.alpha_ref_rad + float(mbs.GetNodeOutput(lk.hub_a, _OUT.Coordinates)[2])
    c = np.array([np.mean([mbs.GetSensorValues(s) for s in g.sensors]) for g in lk.gauges])
    points = tuple(np.array([mbs.GetNodeOutput(n, _OUT.Position)[:2] for n in nodes])
                   for nodes in lk.link_nodes)
    return alpha, c, points
