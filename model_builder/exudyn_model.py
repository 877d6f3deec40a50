"""The Exudyn engine: linearised modes (:func:`exudyn_modes`) and :class:`ExudynPlant`.

Both start from the static equilibrium of :mod:`model_builder.exudyn_system` with the crank
held at the measured angle alpha, exactly as the ERLS engine does, so that the two engines are
compared on the same footing (:mod:`validation.compare`).
"""

from __future__ import annotations

import math

import exudyn as exu
import numpy as np

from model_builder.beam import hermite
from model_builder.engines import CRANK_CASES
from model_builder.errors import ArgumentError, PlantStateError
from model_builder.exudyn_system import (ExudynLinkage, build_exudyn, linearize,
                                         node_coordinates, quiet, read_sensors, release_crank,
                                         simulation_settings, solve_static)
from model_builder.link_mesh import check_mesh
from model_builder.modal import ModalResult, solve_modes
from model_builder.plant import Measurement, SteppedPlant
from model_builder.spec import LinkageSpec

# The step every command runs Exudyn at, and `twin bench` measures: as the ERLS plant's, the
# largest candidate step with the first three response frequencies within 0.5 % of a converged one.
DEFAULT_STEP_S = 5e-4
# A step at which the response has converged (the frequencies within 0.03 % of 1/16 ms): the
# reference of `twin validate`.
REFERENCE_STEP_S = 1.25e-4
DEFAULT_RHO_INF = 0.9
DEFAULT_NEWTON_TOLERANCE = 1e-6
# Exudyn's linear solvers (exu.LinearSolverType names) and the default: Eigen's sparse LU on one
# thread.  Closed-loop step at 0.5 ms, best wall time of two side by side (load ~14 on 2 cores):
# 1,2,2 4.24 s sparse / 4.19 s dense; 2,3,3 4.67 / 7.83 s; 8,11,13 9.94 / 19.0 s.
LINEAR_SOLVERS = ("EXUdense", "EigenSparse")
DEFAULT_LINEAR_SOLVER = "EigenSparse"

# Three-point Gauss rule on [0, 1]: exact for the squared strains of a cubic element.
_GAUSS_XI = 0.5 + 0.5 * np.array([-math.sqrt(0.6), 0.0, math.sqrt(0.6)])
_GAUSS_W = 0.5 * np.array([5.0, 8.0, 5.0]) / 9.0


def exudyn_modes(spec: LinkageSpec, alpha_rad: float, crank: str = "free",
                 mesh: tuple[int, int, int] | None = None) -> ModalResult:
    """Linearised modes of the Exudyn model about its static equilibrium at ``alpha_rad``.

    ``crank="free"``: the motor torque stays at its holding value (one rigid saddle mode,
    reported as a rate); ``"locked"``: the rotation of hub A is held.  Mode shapes are sorted
    into links by the strain energy of each link (:func:`link_strain_shares`).
    """
    if crank not in CRANK_CASES:
        raise ArgumentError("crank", f"expected one of {CRANK_CASES}, got {crank!r}")
    lk = build_exudyn(spec, mesh, alpha_rad)
    torque = solve_static(lk)
    if crank == "free":
        release_crank(lk, torque)
    mass, _, stiffness, basis = linearize(lk.mbs)
    freqs, shapes, rate = solve_modes(mass, stiffness)
    shares = link_strain_shares(lk, basis @ shapes)
    return ModalResult("exudyn", float(alpha_rad), crank, freqs, shares, rate)


def link_strain_shares(lk: ExudynLinkage, shapes: np.ndarray) -> np.ndarray:
    """Share of each link in the linear strain energy of each mode (columns of ``shapes``).

    For a straight reference link with unit tangent t the linearised strains of an ANCF cable
    are the axial strain t . r' and the curvature t x r''; the energy of each element is
    1/2 int (EA eps^2 + EJ kappa^2) dx on cubic Hermite interpolation of the nodal
    ``[r, r']``.  Rigid motions of a link carry no energy.

    Returns
    -------
    ndarray, shape (n_modes, 3)
    """
    # xi-derivatives of the Hermite functions of [r0, le r0', r1, le r1'] (scaled below).
    _, d1, d2 = hermite(_GAUSS_XI)
    energy = np.zeros((shapes.shape[1], 3))
    for m in range(shapes.shape[1]):
        for j, coords in enumerate(node_coordinates(lk, shapes[:, m])):
            link = lk.spec.links[j]
            le = lk.element_length_m[j]
            t = lk.tangents[j]
            for e in range(coords.shape[0] - 1):
                nodal = np.array([coords[e, :2], coords[e, 2:], coords[e + 1, :2],
                                  coords[e + 1, 2:]])
                scale = np.array([1.0 / le, 1.0, 1.0 / le, 1.0])
                dr = (d1 * scale) @ nodal
                ddr = (d2 * scale / le) @ nodal
                eps = dr @ t
                kappa = t[0] * ddr[:, 1] - t[1] * ddr[:, 0]
                energy[m, j] += 0.5 * le * _GAUSS_W @ (link.axial_stiffness_n * eps ** 2
                                                       + link.flexural_stiffness_nm2 * kappa ** 2)
    return energy / energy.sum(axis=1, keepdims=True)


class ExudynPlant(SteppedPlant):
    """The Exudyn model of a :class:`LinkageSpec` as a :class:`~model_builder.plant.Plant`.

    One generalized-alpha solver (``MainSolverImplicitSecondOrder``) is initialised at each
    reset and then advanced tick by tick (``SolveSteps`` up to the end of each interval), so a
    run is one continuous integration whatever the tick length.

    Parameters
    ----------
    spec : LinkageSpec
    mesh : tuple of int, optional
        ANCF elements per link; default ``spec.exudyn_mesh``.
    max_step_s : float
        Integration step (s); an interval that is not a multiple of it ends with a shorter step.
    rho_inf : float
        Spectral radius of the generalized-alpha method at infinite frequency.
    newton_tolerance : float
        Relative tolerance of Exudyn's (modified) Newton iteration.
    linear_solver : str
        Exudyn's linear solver for the Newton iteration, one of :data:`LINEAR_SOLVERS` (one
        thread either way).

    Attributes
    ----------
    status, message, t_s, n_steps
        See :class:`~model_builder.plant.Plant`.
    linkage : ExudynLinkage or None
        The Exudyn system of the current run.
    """

    name = "exudyn"

    def __init__(self, spec: LinkageSpec, mesh: tuple[int, int, int] | None = None, *,
                 max_step_s: float = DEFAULT_STEP_S, rho_inf: float = DEFAULT_RHO_INF,
                 newton_tolerance: float = DEFAULT_NEWTON_TOLERANCE,
                 linear_solver: str = DEFAULT_LINEAR_SOLVER) -> None:
        super().__init__()
        if not (math.isfinite(max_step_s) and max_step_s > 0.0):
            raise ArgumentError("max_step_s", f"expected a positive step (s), got {max_step_s!r}")
        if not 0.0 <= rho_inf <= 1.0:
            raise ArgumentError("rho_inf", f"expected a spectral radius in [0, 1], "
                                f"got {rho_inf!r}")
        if linear_solver not in LINEAR_SOLVERS:
            raise ArgumentError("linear_solver", f"expected one of {', '.join(LINEAR_SOLVERS)}, "
                                f"got {linear_solver!r}")
        self.spec = spec
        self.linear_solver = linear_solver
        self.mesh = check_mesh(mesh if mesh is not None else spec.exudyn_mesh)
        self.max_step_s = float(max_step_s)
        self.rho_inf = float(rho_inf)
        self.newton_tolerance = float(newton_tolerance)
        self.linkage: ExudynLinkage | None = None
        self._solver: exu.MainSolverImplicitSecondOrder | None = None
        self._settings = self._dynamic_settings()

    def _dynamic_settings(self) -> exu.SimulationSettings:
        settings = simulation_settings()
        ti = settings.timeIntegration
        ti.startTime = 0.0
        ti.endTime = self.max_step_s
        ti.numberOfSteps = 1
        # A failed Newton step is retried with a smaller step; the step size itself is constant.
        # (With adaptiveStep off, consecutive SolveSteps calls do not continue the integration
        # correctly in Exudyn 1.13.6.)
        ti.adaptiveStep = True
        ti.generalizedAlpha.spectralRadius = self.rho_inf
        ti.generalizedAlpha.computeInitialAccelerations = True
        ti.newton.useModifiedNewton = True
        ti.newton.relativeTolerance = self.newton_tolerance
        settings.linearSolver.solverType = getattr(exu.LinearSolverType, self.linear_solver)
        settings.parallel.numberOfThreads = 1
        return settings

    @property
    def integrator(self) -> dict:
        """The time integration of every tick: ``scheme``, ``rho_inf``, the step ``step_s``
        (s) and the ``linear_solver``."""
        return {"scheme": "generalized-alpha", "rho_inf": self.rho_inf,
                "step_s": self.max_step_s, "linear_solver": self.linear_solver}

    def _reset_impl(self, alpha0_rad: float) -> tuple[Measurement, float]:
        """A fresh Exudyn system built in the rigid pose at ``alpha0_rad``, brought to static
        equilibrium with the crank locked, released under the holding torque, and a new solver
        initialised from there."""
        self.linkage = self._solver = None
        lk = build_exudyn(self.spec, self.mesh, alpha0_rad)
        holding = solve_static(lk)
        release_crank(lk, holding)
        self.linkage = lk
        self._start_solver(0.0)
        return self._measurement(0.0), holding

    def _start_solver(self, t_s: float) -> None:
        """A new solver integrating from the system's initial state at time ``t_s`` (s), its
        accelerations computed consistent with the constraints active now."""
        ti = self._settings.timeIntegration
        ti.startTime, ti.endTime = t_s, t_s + self.max_step_s
        solver = exu.MainSolverImplicitSecondOrder()
        with quiet():
            solver.InitializeSolver(self.linkage.mbs, self._settings)
        self._solver = solver

    def _advance_impl(self, torque_nm: float, dt_s: float
                      ) -> tuple[Measurement | None, int, float, str]:
        lk, solver = self.linkage, self._solver
        lk.mbs.SetLoadParameter(lk.torque_load, "loadVector", [0.0, 0.0, torque_nm])
        solver.it.endTime = self.t_s + dt_s
        with quiet():
            ok = solver.SolveSteps(lk.mbs, self._settings)
        # The step index counts from 1 within each SolveSteps call.
        n_done = int(solver.it.currentStepIndex) - 1
        t_now = float(lk.mbs.systemData.GetTime())
        if not ok:
            return None, n_done, t_now - self.t_s, (
                f"Exudyn's Newton iteration failed in the interval ending at "
                f"t = {self.t_s + dt_s:.6f} s")
        return self._measurement(t_now), n_done, t_now - self.t_s, ""

    def set_bearing_mass(self, joint: str, mass_kg: float) -> None:
        """Set the lumped mass of bearing ``joint`` (``"B"`` or ``"C"``) to ``mass_kg`` mid-run.

        Weight and inertia both change from the next :meth:`advance`: the solver keeps the mass
        matrix it stored at initialisation, so it is recomputed here (``Assemble`` would restart
        the trajectory).

        Raises
        ------
        PlantStateError
            If the plant is not running.
        ArgumentError
            If ``joint`` is not B or C, or ``mass_kg`` is not a finite mass >= 0.
        """
        if self.status != "running":
            raise PlantStateError(f"exudyn plant is {self.status}: "
                                  f"{self.message or 'reset it first'}")
        if joint not in ("B", "C"):
            raise ArgumentError("joint", f"expected 'B' or 'C', got {joint!r}")
        if not (math.isfinite(mass_kg) and mass_kg >= 0.0):
            raise ArgumentError("mass_kg", f"expected a finite mass >= 0 (kg), got {mass_kg!r}")
        lk = self.linkage
        mbs = lk.mbs
        # The bearing's point mass sits on the coupler's end node at that joint.
        end = lk.link_nodes[1][0 if joint == "B" else -1]
        where = list(mbs.GetNodeParameter(end, "referenceCoordinates"))[:2]
        body = next(i for i in range(mbs.systemData.NumberOfObjects())
                    if mbs.GetObject(i)["objectType"] == "MassPoint2D"
                    and list(mbs.GetNodeParameter(mbs.GetObject(i)["nodeNumber"],
                                                  "referenceCoordinates")) == where)
        mbs.SetObjectParameter(body, "mass", float(mass_kg))
        with quiet():
            self._solver.ComputeMassMatrix(mbs)

    def set_crank_lock(self, engaged: bool) -> None:
        """Lock hub A where it is now (``engaged``), or release it, mid-run.

        The lock is the coordinate constraint on hub A's rotation of
        :func:`~model_builder.exudyn_system.build_exudyn`.  Switching it changes the system the
        integrator's state belongs to: generalized-alpha's algorithmic accelerations of the old
        constraint set, carried into the new one, pump energy into the linkage (measured: 30
        random lock cycles while the crank swung under gravity drove it to 2,072 rad/s and
        Exudyn's Newton iteration failed).  So the integration restarts here from the current
        state, with accelerations consistent with the new constraint set.

        Raises
        ------
        PlantStateError
            If the plant is not running.
        """
        if self.status != "running":
            raise PlantStateError(f"exudyn plant is {self.status}: "
                                  f"{self.message or 'reset it first'}")
        lk = self.linkage
        mbs, data = lk.mbs, lk.mbs.systemData
        if engaged:
            rotation = mbs.GetNodeOutput(lk.hub_a, exu.OutputVariableType.Coordinates)[2]
            mbs.SetObjectParameter(lk.lock, "offset", float(rotation))
        mbs.SetObjectParameter(lk.lock, "activeConnector", bool(engaged))
        current, initial = exu.ConfigurationType.Current, exu.ConfigurationType.Initial
        for get, put in ((data.GetODE2Coordinates, data.SetODE2Coordinates),
                         (data.GetODE2Coordinates_t, data.SetODE2Coordinates_t),
                         (data.GetAECoordinates, data.SetAECoordinates)):
            put(get(configuration=current), configuration=initial)
        self._start_solver(self.t_s)

    def measure(self) -> Measurement:
        """The sensors' view of the current state."""
        if self.linkage is None:
            raise PlantStateError("exudyn plant is unset: reset it first")
        return self._measurement(self.t_s)

    def _measurement(self, t_s: float) -> Measurement:
        alpha, c, points = read_sensors(self.linkage)
        return Measurement(t_s, alpha, float(c[0]), float(c[1]), float(c[2]), points)
