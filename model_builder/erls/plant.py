"""The ERLS model of a spec as a :class:`~model_builder.plant.Plant` the control loop drives.

The plant's input is the motor torque it is given plus the spec's motor friction
(:mod:`model_builder.friction`) at the hub's rate at the start of the interval, held over it:
:func:`driven` is that input and the compiled tick in one, used by :meth:`ErlsPlant.advance`
and :meth:`ErlsPlant.advance_signals`, by the compiled loop of
:mod:`twin.loop.compiled` and by the lockstep twin's :func:`twin.lockstep.observer.observe_k`, so every loop
sees the friction the same way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from model_builder.erls.integrator import DEFAULT_RHO_INF, INITIAL_RATE, step_settings
from model_builder.erls.mesh import ErlsModel, build_erls, pack_state
from model_builder.erls.packed import pack, unpack
from model_builder.erls.statics import energies, measure, static_equilibrium
from model_builder.erls.stepper import (A_ALPHA, A_C3, A_DONE, A_ITER, A_OK, A_RATE,
                                        A_RATE_AGE, N_OUT, RATE_AGE_STEPS, tick, work_arrays)
from model_builder.errors import ArgumentError, AssemblyError
from model_builder.friction import friction_torque_k, sampling_divisions
from model_builder.jit import njit
from model_builder.kinematics import dx_c_dq
from model_builder.plant import CompiledPlant, Measurement
from model_builder.spec import LinkageSpec

# The step every command runs at, and `twin bench` measures: the largest of its candidate steps
# with the first three response frequencies within 0.5 % of a converged step, on 1,2,2 and on
# 2,3,3 (generalized-alpha's period error ~(omega h)^2 / 12 = 0.48 % for the crank mode).
DEFAULT_STEP_S = 5e-4
# Slots of the friction array of driven: Tc (N m), b (N m s/rad), w_s (rad/s), the
# friction samples per interval, the index of the hub's elastic rotation phi_A in x.
FR_COULOMB, FR_VISCOUS, FR_SMOOTHING, FR_DIVISIONS, FR_HUB = range(5)


@njit
def driven(floats, ints, st, w, JL, out, torque, dt, max_step, friction):
    """:func:`~model_builder.erls.stepper.tick` of the plant packed in ``floats``, ``ints``
    (:func:`~model_builder.erls.packed.pack`) under ``torque`` (N m) plus the shaft's
    friction, sampled ``friction[FR_DIVISIONS]`` times over ``dt`` at the hub's rate
    qdot + phidot_A; ``out[A_DONE]`` and ``out[A_ITER]`` count the whole interval.  Returns
    the mean friction torque over the interval (N m); without friction exactly ``tick``.

    The one compiled function that holds the step (its callers link it, not inline it: an
    inlined copy per caller costs minutes of compilation on a cold cache).  It takes the two
    packed arrays, not their unpacked view: passing that view of some twenty arrays to a
    function that is not inlined costs twice the instructions of unpacking it here.
    """
    p = unpack(floats, ints)
    frictionless = friction[FR_COULOMB] == 0.0 and friction[FR_VISCOUS] == 0.0
    n_div = 1 if frictionless else int(friction[FR_DIVISIONS])
    hub = int(friction[FR_HUB])
    q = st.shape[1] - 1
    done = 0.0
    iterations = 0.0
    total = 0.0
    for _ in range(n_div):
        tau = 0.0 if frictionless else friction_torque_k(
            st[1, q] + st[1, hub], friction[FR_COULOMB], friction[FR_VISCOUS],
            friction[FR_SMOOTHING])
        tick(p, st, w, JL, out, torque + tau, dt / n_div, max_step)
        done += out[A_DONE]
        iterations += out[A_ITER]
        total += tau
        if out[A_OK] != 1.0:
            break
    out[A_DONE] = done
    out[A_ITER] = iterations
    return total / n_div


class ErlsPlant(CompiledPlant):
    """The ERLS model of a :class:`LinkageSpec` (eqs. (21)-(23) of [Trevisani 2003]).

    Parameters
    ----------
    spec : LinkageSpec
    mesh : tuple of int, optional
        Elements per link; default ``spec.erls_mesh``.
    max_step_s : float
        Largest integration step (s); each ``advance`` uses the fewest equal steps not above it.
    rho_inf : float
        Spectral radius of the generalized-alpha method at infinite frequency.
    tol : float
        Newton tolerance on the displacement correction (m or rad).
    max_iter : int
        Newton iterations per step before the step is declared failed.
    link_points : bool
        Whether :meth:`advance` returns the deformed link points (for drawing) in its
        :class:`Measurement`; without them a tick builds no arrays (:meth:`measure` always
        has them).

    Attributes
    ----------
    status, message, t_s, n_steps
        See :class:`~model_builder.plant.Plant`.
    n_iterations : int
        Newton iterations since the last reset.
    friction_torque_nm : float
        Mean friction torque on the shaft over the last interval (N m; 0 without friction).
    """

    name = "erls"

    def __init__(self, spec: LinkageSpec, mesh: tuple[int, int, int] | None = None, *,
                 max_step_s: float = DEFAULT_STEP_S, rho_inf: float = DEFAULT_RHO_INF,
                 tol: float = 1e-10, max_iter: int = 8, link_points: bool = True) -> None:
        super().__init__()
        if not (math.isfinite(max_step_s) and max_step_s > 0.0):
            raise ArgumentError("max_step_s", f"expected a positive step (s), got {max_step_s!r}")
        self.model: ErlsModel = build_erls(spec, mesh)
        self.max_step_s = float(max_step_s)
        self.settings = step_settings(rho_inf, tol, max_iter)
        self.rho_inf = float(rho_inf)
        self.tol = float(tol)
        self.max_iter = int(max_iter)
        self.link_points = bool(link_points)
        self.n_iterations = 0
        self.packed = pack(self.model, self.settings)
        # The integrator's state rows x = [u_in, q], its rate, the algorithmic and the true
        # accelerations; the scratch of a step; the result of the last tick (A_* slots).
        self._st = np.zeros((4, self.model.n_dof))
        self._work, self._jl = work_arrays(self.model.n_dof)
        self._out = np.zeros(N_OUT)
        self._signal_slots = slice(A_ALPHA, A_C3 + 1)
        self._a_in = int(np.flatnonzero(self.model.independent == self.model.arrays.dof_a)[0])
        friction = spec.motor_friction
        self._friction = np.array([friction.coulomb_nm, friction.viscous_nm_s_per_rad,
                                   friction.smoothing_rad_per_s, 1.0, self._a_in])
        self._friction_dt_s = math.nan
        self.friction_torque_nm = 0.0

    @property
    def spec(self) -> LinkageSpec:
        return self.model.spec

    def _reset_impl(self, alpha0_rad: float) -> tuple[Measurement, float]:
        st = static_equilibrium(self.model, alpha0_rad)
        self._st[:] = 0.0
        self._st[0] = pack_state(self.model, st.q_rad, st.u)
        self._out[A_RATE] = INITIAL_RATE
        self._out[A_RATE_AGE] = RATE_AGE_STEPS
        self.n_iterations = 0
        self.friction_torque_nm = 0.0
        alpha, c, points = measure(self.model, self._st[0])
        return Measurement(0.0, alpha, float(c[0]), float(c[1]), float(c[2]), points), \
            st.torque_nm

    def _link_points(self) -> tuple:
        return tuple(measure(self.model, self._st[0])[2]) if self.link_points else ()

    def _integrate(self, torque_nm: float, dt_s: float) -> tuple[bool, int]:
        """The compiled tick: ``(success, steps done)``."""
        out = self._out
        self.friction_torque_nm = driven(
            self.packed[0], self.packed[1], self._st, self._work, self._jl, out, torque_nm,
            dt_s, self.max_step_s, self.friction_parameters(dt_s))
        self.n_iterations += int(out[A_ITER])
        return out[A_OK] == 1.0, int(out[A_DONE])

    def step_size(self, dt_s: float) -> float:
        """The generalized-alpha step (s) an interval of ``dt_s`` is cut into."""
        return dt_s / max(1, math.ceil(dt_s / self.max_step_s - 1e-9))

    def friction_parameters(self, dt_s: float) -> np.ndarray:
        """The friction array :func:`driven` takes for intervals of ``dt_s`` (FR_* slots:
        the spec's friction, its samples per interval, the hub's rotation DOF); the samples
        are worked out once per interval length, not every tick."""
        if dt_s != self._friction_dt_s:
            self._friction[FR_DIVISIONS] = sampling_divisions(
                self.spec.motor_friction, self.spec.inertia_a_kgm2, dt_s)
            self._friction_dt_s = dt_s
        return self._friction

    @property
    def integrator(self) -> dict:
        """The time integration of every tick: ``scheme``, its spectral radius at infinity
        ``rho_inf`` and the largest step ``step_s`` (s)."""
        return {"scheme": "generalized-alpha", "rho_inf": self.rho_inf,
                "step_s": self.max_step_s}

    def kernel_arrays(self) -> tuple:
        """``(floats, ints, state, work, jl, out, max_step_s)``: what a compiled loop hands
        :func:`driven` (with :meth:`friction_parameters`) to advance this plant in place (then
        :meth:`account` and, on a failed tick, :meth:`fail`)."""
        return (*self.packed, self._st, self._work, self._jl, self._out, self.max_step_s)

    def account(self, n_ticks: int, dt_s: float, n_steps: int, n_iterations: int) -> None:
        """Count ``n_ticks`` intervals of ``dt_s`` that a compiled loop advanced this plant by
        (``n_steps`` integration steps, ``n_iterations`` Newton iterations in all)."""
        self._check_running()
        self._record(n_steps, dt_s, n_intervals=n_ticks)
        self.n_iterations += n_iterations

    def _failure(self, n_done: int, h: float) -> str:
        t_fail = self.t_s + n_done * h
        return (f"Newton did not converge in {self.max_iter} iterations at t = {t_fail:.6f} s "
                f"(step {h:.2e} s){self._singularity_note()}")

    def _singularity_note(self) -> str:
        """Why a step may fail: the ERLS definition or the linkage near a singular pose."""
        q = float(self._st[0, -1])
        try:
            rate = dx_c_dq(self.spec.geometry, q)
        except AssemblyError:
            return f"; the linkage cannot assemble at q = {math.degrees(q):.2f} deg"
        # A fifth of the crank's length: at the 0.5 ms step Newton gives up from q ~ 144 deg on
        # the prototype, where |dx_C/dq| = 0.054 m/rad (0.15 of the crank; 0.31 m/rad at 120 deg).
        if abs(rate) < 0.2 * self.spec.crank.length_m:
            return (f"; at q = {math.degrees(q):.2f} deg dx_C/dq = {rate:.3f} m/rad: the ERLS "
                    f"(horizontal displacement at C zeroed) is close to singular")
        return ""

    @property
    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of ``x = [u_in, q]`` (m, rad) and its rate, the observer's view of the plant."""
        return self._st[0].copy(), self._st[1].copy()

    def set_state(self, x: np.ndarray, v: np.ndarray) -> None:
        """Move the running plant to the state ``(x, v)`` (an observer's small correction).

        The integrator's accelerations are kept: the next step's Newton iteration satisfies
        eq. (23) at its end whatever they are, and a correction of an observer is small.
        """
        self._check_running()
        x = np.asarray(x, dtype=float)
        v = np.asarray(v, dtype=float)
        shape = self._st[0].shape
        if x.shape != shape or v.shape != shape:
            raise ArgumentError("x, v", f"expected shape {shape}, got {x.shape}, {v.shape}")
        self._st[0] = x
        self._st[1] = v

    def add_to_state(self, dx: np.ndarray, dv: np.ndarray) -> None:
        """``set_state(x + dx, v + dv)`` in place, without copies (an observer's correction)."""
        self._check_running()
        self._st[0] += dx
        self._st[1] += dv

    @property
    def alpha_rad(self) -> float:
        """The measured crank angle alpha = q + phi_A of the current state (rad)."""
        x = self._st[0]
        return float(x[-1] + x[self._a_in])

    def measure(self) -> Measurement:
        """The sensors' view of the current state."""
        alpha, c, points = measure(self.model, self._st[0])
        return Measurement(self.t_s, alpha, float(c[0]), float(c[1]), float(c[2]), points)

    def energies(self) -> tuple[float, float, float]:
        """Kinetic, gravity, strain energy (J) of the current state (see statics.energies)."""
        return energies(self.model, self._st[0], self._st[1])

    def snapshot(self) -> PlantSnapshot:
        """Everything a later :meth:`restore` needs to continue exactly from here.

        The integrator's rows (state, rate, accelerations), the Newton contraction estimate and
        its age, the counters and the status: a restored plant takes the same steps, to the
        last bit, as this one would have (what an FMU's ``getFMUstate`` promises).
        """
        return PlantSnapshot(self._st.copy(), self._out.copy(), self.t_s, self.n_steps,
                             self.n_iterations, self.friction_torque_nm, self._holding,
                             self.status, self.message)

    def restore(self, snapshot: PlantSnapshot) -> None:
        """Put the plant back to a :meth:`snapshot` of a plant of the same mesh.

        The model's parameters stay this plant's own (a snapshot carried to a plant of other
        damping or friction continues the same motion under the new parameters).

        Raises
        ------
        ArgumentError
            If the snapshot is of another mesh.
        """
        if snapshot.integrator.shape != self._st.shape or snapshot.out.shape != self._out.shape:
            raise ArgumentError("snapshot", f"expected a snapshot of a plant with state shape "
                                f"{self._st.shape}, got {snapshot.integrator.shape}")
        self._st[:] = snapshot.integrator
        self._out[:] = snapshot.out
        self.t_s, self.n_steps = float(snapshot.t_s), int(snapshot.n_steps)
        self.n_iterations = int(snapshot.n_iterations)
        self.friction_torque_nm = float(snapshot.friction_torque_nm)
        self._holding = float(snapshot.holding_torque_nm)
        self.status, self.message = snapshot.status, snapshot.message


@dataclass(frozen=True, eq=False)
class PlantSnapshot:
    """A copy of an :class:`ErlsPlant`'s whole dynamic state (see :meth:`ErlsPlant.snapshot`).

    Attributes
    ----------
    integrator : ndarray, shape (4, n)
        State x = [u_in, q] (m, rad), its rate, the algorithmic and the true accelerations.
    out : ndarray
        The last tick's result slots, with the Newton contraction estimate and its age.
    t_s, n_steps, n_iterations, friction_torque_nm, holding_torque_nm, status, message
        The plant's attributes of the same names.
    """

    integrator: np.ndarray
    out: np.ndarray
    t_s: float
    n_steps: int
    n_iterations: int
    friction_torque_nm: float
    holding_torque_nm: float
    status: str
    message: str
