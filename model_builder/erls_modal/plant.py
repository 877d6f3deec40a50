"""The modal ERLS twin as a :class:`~model_builder.plant.Plant` the control loop drives.

The plant's input is the torque it is given plus the spec's motor friction at the hub's rate,
as the full ERLS plant's (:mod:`model_builder.erls.plant`); one compiled call per tick
(:func:`~model_builder.erls_modal.kernels.modal_tick`), which the compiled loop of
:mod:`twin.loop.compiled` and the lockstep twin call too.
"""

from __future__ import annotations

import math

import numpy as np

from model_builder.erls.statics import measure as measure_erls
from model_builder.erls_modal.kernels import (FAIL_OFF_GRID, M_ALPHA, M_C3, M_DONE, M_OK, M_Q,
                                              M_WHY, N_MODAL_OUT, S_COULOMB, S_DIVISIONS,
                                              S_SMOOTHING, S_VISCOUS, W_FROZEN, W_XI, freeze,
                                              measure, modal_tick, pose_index)
from model_builder.erls_modal.model import DEFAULT_SCHEME, ModalModel, build_modal
from model_builder.erls_modal.statics import off_grid, static_equilibrium, work_array
from model_builder.errors import ArgumentError
from model_builder.friction import sampling_divisions
from model_builder.plant import CompiledPlant, Measurement
from model_builder.spec import LinkageSpec


class ModalErlsPlant(CompiledPlant):
    """The modal ERLS twin of a :class:`LinkageSpec` (eqs. (M1)-(M9) of
    ``docs/architecture.md``: eq. (23) of [Trevisani 2003] on a pose-scheduled basis).

    Parameters
    ----------
    spec : LinkageSpec
    mesh : tuple of int, optional
        Elements per link of the full ERLS it is reduced from; default ``spec.erls_mesh``.
    n_modes : int, optional
        Vibration modes of the basis (four static shapes come on top); default
        ``spec.erls_modal_modes``.
    max_step_s : float, optional
        Largest Runge-Kutta step (s; default: the scheme's); each ``advance`` takes the fewest
        equal steps not above it.  It also decides which static shapes the step integrates and
        which follow statically.
    scheme : str
        The slow block's Runge-Kutta scheme: ``rk6-4`` (six stages, one 2 ms step per tick,
        the default) or ``rk4`` (the classical, 1 ms: the reference).
    model : ModalModel, optional
        An already built reduction of ``spec`` (then ``mesh``, ``n_modes``, ``max_step_s`` and
        ``scheme`` are its own).
    link_points : bool
        Whether :meth:`advance` returns the deformed link points (for drawing).

    Attributes
    ----------
    status, message, t_s, n_steps
        See :class:`~model_builder.plant.Plant`.
    friction_torque_nm : float
        Mean friction torque on the shaft over the last interval (N m).
    """

    name = "erls-modal"

    def __init__(self, spec: LinkageSpec, mesh: tuple[int, int, int] | None = None, *,
                 n_modes: int | None = None, max_step_s: float | None = None,
                 scheme: str = DEFAULT_SCHEME, model: ModalModel | None = None,
                 link_points: bool = True) -> None:
        super().__init__()
        self.model = model if model is not None else build_modal(
            spec, mesh, n_modes, max_step_s=max_step_s, scheme=scheme)
        self.link_points = bool(link_points)
        self._settings = self.model.settings()
        friction = spec.motor_friction
        self._settings[S_COULOMB] = friction.coulomb_nm
        self._settings[S_VISCOUS] = friction.viscous_nm_s_per_rad
        self._settings[S_SMOOTHING] = friction.smoothing_rad_per_s
        self._settings[S_DIVISIONS] = 1.0
        self._friction_dt_s = math.nan
        n = self.model.n_slow + 1
        self._st = np.zeros((2, n))
        self._work = work_array(self._settings)
        self._out = np.zeros(N_MODAL_OUT)
        self._signal_slots = slice(M_ALPHA, M_C3 + 1)
        self._torque = 0.0
        self.friction_torque_nm = 0.0

    @property
    def spec(self) -> LinkageSpec:
        return self.model.spec

    @property
    def rows(self) -> np.ndarray:
        """The coefficient rows the step reads."""
        return self.model.rows

    def settings(self, dt_s: float) -> np.ndarray:
        """The kernels' settings for intervals of ``dt_s``: the model's, the spec's friction
        and its samples per interval (worked out once per interval length)."""
        if dt_s != self._friction_dt_s:
            self._settings[S_DIVISIONS] = sampling_divisions(
                self.spec.motor_friction, self.spec.inertia_a_kgm2, dt_s)
            self._friction_dt_s = dt_s
        return self._settings

    def _reset_impl(self, alpha0_rad: float) -> tuple[Measurement, float]:
        st = static_equilibrium(self.model.rows, self._settings, alpha0_rad)
        self._st[:] = 0.0
        self._st[0] = st.x
        self._torque = st.torque_nm
        self.friction_torque_nm = 0.0
        return self.measure(0.0), st.torque_nm

    def _link_points(self) -> tuple:
        return self._points(self._full()) if self.link_points else ()

    def _integrate(self, torque_nm: float, dt_s: float) -> tuple[bool, int]:
        """The compiled tick: ``(success, steps done)``."""
        settings = self.settings(dt_s)
        self.friction_torque_nm = modal_tick(self.model.rows, settings, self._st, self._work,
                                       self._out, torque_nm, dt_s)
        self._torque = torque_nm + self.friction_torque_nm
        return self._out[M_OK] == 1.0, int(self._out[M_DONE])

    def step_size(self, dt_s: float) -> float:
        """The Runge-Kutta step (s) an interval of ``dt_s`` is cut into."""
        n_div = int(self._settings[S_DIVISIONS])
        per = max(1, math.ceil(dt_s / (n_div * self.model.max_step_s) - 1e-9))
        return dt_s / (n_div * per)

    @property
    def integrator(self) -> dict:
        """The time integration of every tick: the slow block's Runge-Kutta ``scheme`` and
        its largest step ``step_s`` (s)."""
        return {"scheme": self.model.scheme.name, "step_s": self.model.max_step_s}

    def kernel_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(rows, state, work, out)``: what a compiled loop hands
        :func:`~model_builder.erls_modal.kernels.modal_tick` (with :meth:`settings`) to advance this
        plant in place (then :meth:`account` and, on a failed tick, :meth:`fail`)."""
        return self.model.rows, self._st, self._work, self._out

    def account(self, n_ticks: int, dt_s: float, n_steps: int, torque_nm: float) -> None:
        """Count ``n_ticks`` intervals of ``dt_s`` that a compiled loop advanced this plant by
        (the last under ``torque_nm``)."""
        self._check_running()
        self._record(n_steps, dt_s, n_intervals=n_ticks)
        self._torque = torque_nm

    def _failure(self, n_done: int, h: float) -> str:
        t_fail = self.t_s + n_done * h
        lo, hi = (math.degrees(v) for v in self.model.q_range_rad)
        if self._out[M_WHY] == FAIL_OFF_GRID:
            why = (f"the crank left the range its modal basis was built for, ERLS angle "
                   f"[{lo:.1f}, {hi:.1f}] deg (the spec's [operating_range] widened by "
                   f"{self.model.margin_deg:g} deg; last at {math.degrees(self._out[M_Q]):.2f} "
                   f"deg): widen [operating_range] or use --model erls")
        else:
            why = "the state is no longer finite"
        return f"erls-modal step failed at t = {t_fail:.6f} s (step {h:.2e} s): {why}"

    def measure(self, t_s: float | None = None) -> Measurement:
        """The sensors' view of the current state (the fast coordinates at their static
        response to the loads under the last torque)."""
        x, v = self._st
        j, w = pose_index(self._settings, float(x[-1]))
        out = np.zeros(4)
        if j < 0:
            raise off_grid(self._settings, float(x[-1]))
        freeze(self.model.rows, self._settings, j, w, self._work[W_FROZEN])
        measure(self.model.rows, self._settings, self._work, x, v, self._torque, out)
        return Measurement(self.t_s if t_s is None else t_s, float(out[0]), float(out[1]),
                           float(out[2]), float(out[3]), self._points(self._full()))

    def _full(self) -> np.ndarray:
        """``x = [u_in, q]`` of the full ERLS the state stands for, the fast coordinates as the
        last sensor reading left them."""
        return self.model.full_state(self._st[0], self._work[W_XI, :self.model.m
                                                             - self.model.n_slow])

    def _points(self, full: np.ndarray) -> tuple[np.ndarray, ...]:
        """The deformed node positions of the full ERLS mesh (m), for drawing."""
        return measure_erls(self.model.erls, full)[2]

    @property
    def full_state(self) -> np.ndarray:
        """``x = [u_in, q]`` of the full ERLS the current state stands for (the fast
        coordinates at their static response to the loads), for drawing."""
        return self._full().copy()

    @property
    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of ``x = [eta, q]`` (slow coordinates, rad) and its rate, the observer's
        view of the plant."""
        return self._st[0].copy(), self._st[1].copy()

    def set_state(self, x: np.ndarray, v: np.ndarray) -> None:
        """Move the running plant to the state ``(x, v)`` (an observer's correction)."""
        self._check_running()
        x = np.asarray(x, dtype=float)
        v = np.asarray(v, dtype=float)
        shape = self._st[0].shape
        if x.shape != shape or v.shape != shape:
            raise ArgumentError("x, v", f"expected shape {shape}, got {x.shape}, {v.shape}")
        self._st[0] = x
        self._st[1] = v

    @property
    def alpha_rad(self) -> float:
        """The measured crank angle alpha of the current state (rad)."""
        return self.measure().alpha_rad
