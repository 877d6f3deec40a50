"""The ERLS model of a spec as a :class:`~model_builder.plant.Plant` the control loop drives."""

from __future__ import annotations

import math

import numpy as np

from model_builder.erls.integrator import (DEFAULT_RHO_INF, INITIAL_RATE, gen_alpha_coefficients,
                                           tick)
from model_builder.erls.mesh import ErlsModel, build_erls, pack_state
from model_builder.erls.statics import energies, measure, static_equilibrium
from model_builder.errors import ArgumentError, AssemblyError, PlantStateError
from model_builder.kinematics import dx_c_dq
from model_builder.plant import Measurement, SteppedPlant
from model_builder.spec import LinkageSpec

DEFAULT_STEP_S = 2.5e-4


class ErlsPlant(SteppedPlant):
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

    Attributes
    ----------
    status, message, t_s, n_steps
        See :class:`~model_builder.plant.Plant`.
    n_iterations : int
        Newton iterations since the last reset.
    """

    name = "erls"

    def __init__(self, spec: LinkageSpec, mesh: tuple[int, int, int] | None = None, *,
                 max_step_s: float = DEFAULT_STEP_S, rho_inf: float = DEFAULT_RHO_INF,
                 tol: float = 1e-10, max_iter: int = 8) -> None:
        super().__init__()
        if not (math.isfinite(max_step_s) and max_step_s > 0.0):
            raise ArgumentError("max_step_s", f"expected a positive step (s), got {max_step_s!r}")
        self.model: ErlsModel = build_erls(spec, mesh)
        self.max_step_s = float(max_step_s)
        self.coefficients = gen_alpha_coefficients(rho_inf)
        self.tol = float(tol)
        self.max_iter = int(max_iter)
        self.n_iterations = 0
        self._rate = INITIAL_RATE
        n = self.model.n_dof
        self._x, self._v, self._acc, self._xdd = (np.zeros(n) for _ in range(4))
        self._a_in = int(np.flatnonzero(self.model.independent == self.model.arrays.dof_a)[0])

    @property
    def spec(self) -> LinkageSpec:
        return self.model.spec

    def _reset_impl(self, alpha0_rad: float) -> tuple[Measurement, float]:
        st = static_equilibrium(self.model, alpha0_rad)
        self._x = pack_state(self.model, st.q_rad, st.u)
        self._v, self._acc, self._xdd = (np.zeros_like(self._x) for _ in range(3))
        self._rate = INITIAL_RATE
        self.n_iterations = 0
        alpha, c, points = measure(self.model, self._x)
        return Measurement(0.0, alpha, float(c[0]), float(c[1]), float(c[2]), points), \
            st.torque_nm

    def _advance_impl(self, torque_nm: float, dt_s: float
                      ) -> tuple[Measurement | None, int, float, str]:
        n_sub = max(1, math.ceil(dt_s / self.max_step_s - 1e-9))
        h = dt_s / n_sub
        md = self.model
        (self._x, self._v, self._acc, self._xdd, n_done, n_iter, self._rate, ok, alpha, c,
         xy) = tick(md.arrays, md.gauge_elements, md.gauge_rows, md.points, self._x, self._v,
                    self._acc, self._xdd, torque_nm, h, n_sub, self.coefficients, self.tol,
                    self.max_iter, self._rate)
        self.n_iterations += n_iter
        if not ok:
            t_fail = self.t_s + n_done * h
            return None, n_done, n_done * h, (
                f"Newton did not converge in {self.max_iter} iterations at t = {t_fail:.6f} s "
                f"(step {h:.2e} s){self._singularity_note()}")
        m = Measurement(self.t_s + dt_s, float(alpha), float(c[0]), float(c[1]), float(c[2]),
                        tuple(xy[sl] for sl in md.link_slices))
        return m, n_done, dt_s, ""

    def _singularity_note(self) -> str:
        """Why a step may fail: the ERLS definition or the linkage near a singular pose."""
        q = float(self._x[-1])
        try:
            rate = dx_c_dq(self.spec.geometry, q)
        except AssemblyError:
            return f"; the linkage cannot assemble at q = {math.degrees(q):.2f} deg"
        if abs(rate) < 0.1 * self.spec.crank.length_m:
            return (f"; at q = {math.degrees(q):.2f} deg dx_C/dq = {rate:.3f} m/rad: the ERLS "
                    f"(horizontal displacement at C zeroed) is close to singular")
        return ""

    @property
    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of ``x = [u_in, q]`` (m, rad) and its rate, the observer's view of the plant."""
        return self._x.copy(), self._v.copy()

    def set_state(self, x: np.ndarray, v: np.ndarray) -> None:
        """Move the running plant to the state ``(x, v)`` (an observer's small correction).

        The integrator's accelerations are kept: the next step's Newton iteration satisfies
        eq. (23) at its end whatever they are, and a correction of an observer is small.
        """
        if self.status != "running":
            raise PlantStateError(f"erls plant is {self.status}: {self.message or 'reset it first'}")
        x = np.asarray(x, dtype=float)
        v = np.asarray(v, dtype=float)
        if x.shape != self._x.shape or v.shape != self._v.shape:
            raise ArgumentError("x, v", f"expected shape {self._x.shape}, got {x.shape}, {v.shape}")
        self._x, self._v = x.copy(), v.copy()

    @property
    def alpha_rad(self) -> float:
        """The measured crank angle alpha = q + phi_A of the current state (rad)."""
        return float(self._x[-1] + self._x[self._a_in])

    def measure(self) -> Measurement:
        """The sensors' view of the current state."""
        alpha, c, points = measure(self.model, self._x)
        return Measurement(self.t_s, alpha, float(c[0]), float(c[1]), float(c[2]), points)

    def energies(self) -> tuple[float, float, float]:
        """Kinetic, gravity, strain energy (J) of the current state (see statics.energies)."""
        return energies(self.model, self._x, self._v)
