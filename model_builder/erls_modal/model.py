"""The modal ERLS twin of a spec, built once: its pose grid, basis, coefficient tables, modes.

:func:`build_modal` reduces the full ERLS of a mesh (:func:`model_builder.erls.build_erls`) on
the basis of :mod:`~model_builder.erls_modal.basis`, tabulated on a grid of ERLS angles that
covers the spec's operating range widened by a margin.  The compiled step
(:mod:`~model_builder.erls_modal.kernels`) reads the tables; a crank that leaves the grid fails
the step with a message that names the range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from model_builder.engines import CRANK_CASES
from model_builder.erls.mesh import ErlsModel, build_erls
from model_builder.erls.statics import link_strain_shares
from model_builder.erls_modal.basis import pose_bases, pose_grid
from model_builder.erls_modal.kernels import (N_SETTINGS, S_BETA, S_DQ, S_GAMMA, S_M,
                                              S_MAX_STEP, S_MS, S_POSES, S_Q0, S_SCHEME,
                                              S_TRANSPORT, SCHEME_RK4, SCHEME_RK64,
                                              load_vector, pose_index)
from model_builder.erls_modal.reduction import reduce_model
from model_builder.erls_modal.statics import linearized, sensors_at, static_equilibrium
from model_builder.errors import ArgumentError
from model_builder.modal import ModalResult, solve_modes
from model_builder.spec import LinkageSpec

GRID_STEP_DEG = 2.0
GRID_MARGIN_DEG = 30.0


@dataclass(frozen=True)
class Scheme:
    """An explicit Runge-Kutta scheme of the slow block (:mod:`~model_builder.erls_modal.kernels`).

    Attributes
    ----------
    name : str
    code : int
        Its ``SCHEME_*`` code in the kernels' settings.
    default_step_s : float
        Its largest step when none is asked for (s).
    limit : float
        The largest w h the slow block is kept below: its stability limit for undamped
        oscillations less ~12 % (the q coupling and damping move the eigenvalues a little).
    """

    name: str
    code: int
    default_step_s: float
    limit: float


# The six-stage scheme (stable to w h = 4.61) at one step per 2 ms tick, the default; the
# classical RK4 (stable to w h = 2.83) at 1 ms, the reference.
SCHEMES = {"rk6-4": Scheme("rk6-4", SCHEME_RK64, 2e-3, 4.0),
           "rk4": Scheme("rk4", SCHEME_RK4, 1e-3, 2.5)}
DEFAULT_SCHEME = "rk6-4"


@dataclass(frozen=True, eq=False)
class ModalModel:
    """The modal ERLS twin of a spec on one mesh.

    Attributes
    ----------
    erls : ErlsModel
        The full ERLS it is reduced from.
    n_modes : int
        Vibration modes in the basis (the four static shapes come on top).
    n_slow : int
        Columns of the basis the step integrates (the rest follow statically, eq. (M9)).
    max_step_s : float
        The largest Runge-Kutta step (s): the one asked for, or less when a static shape had to
        stay in the slow block (:func:`~model_builder.erls_modal.basis.slow_count`).
    scheme : Scheme
        The Runge-Kutta scheme of the slow block.
    transport : bool
        Whether the terms of the basis' motion with the pose are in the equations.
    grid : ndarray, shape (p,)
        The ERLS angles (rad, uniform) the basis and tables are computed at.
    phi : ndarray, shape (p, n_in, m)
        The basis at each pose (m = n_modes + 4 columns).
    rows : ndarray, shape (p, row size)
        The coefficient rows of each pose (:data:`~model_builder.erls_modal.reduction.BLOCKS`).
    margin_deg : float
        How far the grid reaches beyond the spec's operating range (deg, where the ERLS is
        regular).
    """

    erls: ErlsModel
    n_modes: int
    n_slow: int
    max_step_s: float
    scheme: Scheme
    transport: bool
    grid: np.ndarray
    phi: np.ndarray
    rows: np.ndarray
    margin_deg: float

    @property
    def spec(self) -> LinkageSpec:
        return self.erls.spec

    @property
    def mesh(self) -> tuple[int, int, int]:
        return self.erls.mesh

    @property
    def m(self) -> int:
        """Elastic coordinates: the modes and the static shapes."""
        return self.phi.shape[2]

    @property
    def q_range_rad(self) -> tuple[float, float]:
        """The ERLS angles the tables cover (rad)."""
        return float(self.grid[0]), float(self.grid[-1])

    def settings(self) -> np.ndarray:
        """The settings array of the kernels with the grid, m and the transport flag filled in
        (the plant adds its steps per tick and friction)."""
        s = np.zeros(N_SETTINGS)
        s[S_Q0], s[S_DQ], s[S_POSES] = self.grid[0], self.grid[1] - self.grid[0], self.grid.size
        s[S_M], s[S_MS], s[S_TRANSPORT] = self.m, self.n_slow, float(self.transport)
        s[S_BETA], s[S_GAMMA] = self.spec.rayleigh_mass_1_per_s, self.spec.rayleigh_stiffness_s
        s[S_MAX_STEP] = self.max_step_s
        s[S_SCHEME] = self.scheme.code
        return s

    def basis_at(self, q_rad: float) -> np.ndarray:
        """Phi at ERLS angle ``q_rad`` (n_in x m), interpolated linearly as the tables are."""
        step = self.grid[1] - self.grid[0]
        j = min(max(int(math.floor((q_rad - self.grid[0]) / step)), 0), self.grid.size - 2)
        w = (q_rad - self.grid[j]) / step
        return (1.0 - w) * self.phi[j] + w * self.phi[j + 1]

    def full_state(self, x: np.ndarray, xi: np.ndarray | None = None) -> np.ndarray:
        """``[u_in, q]`` of the full ERLS for the slow state ``x = [eta, q]`` and the fast
        coordinates ``xi`` (u_in = Phi [eta, xi]; ``xi`` None: zero)."""
        q = float(x[-1])
        phi = self.basis_at(q)
        coords = np.zeros(self.m)
        coords[:self.n_slow] = x[:-1]
        if xi is not None:
            coords[self.n_slow:] = xi
        return np.append(phi @ coords, q)


def build_modal(spec: LinkageSpec, mesh: tuple[int, int, int] | None = None,
                n_modes: int | None = None, *, max_step_s: float | None = None,
                scheme: str = DEFAULT_SCHEME, transport: bool = False,
                grid_step_deg: float = GRID_STEP_DEG,
                margin_deg: float = GRID_MARGIN_DEG) -> ModalModel:
    """Reduce the ERLS of ``spec`` on ``mesh`` (default: the spec's ERLS mesh) to ``n_modes``
    modes (default: the spec's ``erls_modal_modes``) plus the static shapes of
    :data:`~model_builder.erls_modal.basis.STATIC_LOADS`, the shapes above what a step of
    ``max_step_s`` (default: the scheme's) of the Runge-Kutta ``scheme`` resolves following
    statically (eq. (M9)): :data:`SCHEMES`, ``rk6-4`` (six stages, one step per 2 ms tick,
    eq. (M11): the default) or ``rk4`` (the classical, 1 ms: the reference).  ``transport``
    adds the terms of the basis' motion with the pose (eq. (M10)):
    they change no measured figure by more than 0.04 % and cost a third more per step, so
    they are off unless asked for (``docs/architecture.md``, "The modal ERLS twin").

    Raises
    ------
    ArgumentError
        If the mesh, the mode count or the grid is not usable.
    SpecError
        If the ERLS is singular within the operating range, or a kept mode nearly coincides
        with the first one left out.
    """
    if not (math.isfinite(grid_step_deg) and 0.0 < grid_step_deg <= 10.0):
        raise ArgumentError("grid_step_deg", f"expected a step in (0, 10] deg, got "
                            f"{grid_step_deg!r}")
    if scheme not in SCHEMES:
        raise ArgumentError("scheme", f"expected one of {tuple(SCHEMES)}, got {scheme!r}")
    rk = SCHEMES[scheme]
    if max_step_s is None:
        max_step_s = rk.default_step_s
    if not (math.isfinite(max_step_s) and 0.0 < max_step_s <= 0.1):
        raise ArgumentError("max_step_s", f"expected a step in (0, 0.1] s, got {max_step_s!r}")
    if n_modes is None:
        n_modes = spec.erls_modal_modes
    erls = build_erls(spec, mesh)
    grid = pose_grid(erls, math.radians(margin_deg), math.radians(grid_step_deg))
    slow_limit_hz = rk.limit / (2.0 * math.pi * max_step_s)
    phi, phi_q, phi_qq, n_slow, slow_top_hz = pose_bases(erls, grid, int(n_modes),
                                                         slow_limit_hz)
    step = min(float(max_step_s), rk.limit / (2.0 * math.pi * slow_top_hz))
    rows = reduce_model(erls, grid, phi, phi_q, phi_qq, n_slow, transport)
    return ModalModel(erls, int(n_modes), n_slow, step, rk, bool(transport), grid, phi, rows,
                      float(margin_deg))


def modal_modes(model: ModalModel, alpha_rad: float, crank: str = "free") -> ModalResult:
    """Modes of the modal twin linearised about its static equilibrium at ``alpha_rad``, as
    :func:`model_builder.erls.modes` for the full ERLS (crank free: torque held; locked:
    alpha held, the torque the reaction)."""
    if crank not in CRANK_CASES:
        raise ArgumentError("crank", f"expected one of {CRANK_CASES}, got {crank!r}")
    rows, settings = model.rows, model.settings()
    st = static_equilibrium(rows, settings, alpha_rad)
    mass, _, stiffness = linearized(rows, settings, st)
    if crank == "locked":
        # alpha = q + phi_A(q) eta held: motions in the null space of d alpha / dx; the torque's
        # reaction acts along the generalised force b of eq. (M6), which the test space removes.
        c = _alpha_gradient(model, st.x, st.torque_nm)
        b = _torque_direction(model, st.q_rad)
        P = _null_space(c)
        Q = _null_space(b)
        mass, stiffness = Q.T @ mass @ P, Q.T @ stiffness @ P
    freqs, shapes, rate = solve_modes(mass, stiffness)
    if crank == "locked":
        shapes = P @ shapes
    full = np.array([_full_shape(model, st.x, shapes[:, k])
                     for k in range(shapes.shape[1])]).T
    shares = link_strain_shares(model.erls, st.q_rad, full) if full.size else np.zeros((0, 3))
    return ModalResult("erls-modal", float(alpha_rad), crank, freqs, shares, rate)


def _alpha_gradient(model: ModalModel, x: np.ndarray, torque_nm: float, h: float = 1e-7
                    ) -> np.ndarray:
    """d alpha / dx at rest at x (central differences of the sensors, as the step reads them)."""
    settings = model.settings()
    zero = np.zeros(x.size)
    out = np.zeros(x.size)
    for k in range(x.size):
        e = np.zeros(x.size)
        e[k] = h
        out[k] = (sensors_at(model.rows, settings, x + e, zero, torque_nm)[0][0]
                  - sensors_at(model.rows, settings, x - e, zero, torque_nm)[0][0]) / (2 * h)
    return out


def _torque_direction(model: ModalModel, q_rad: float) -> np.ndarray:
    """The projected torque input b_r of eq. (M6) at q (slow rows and the q row)."""
    settings = model.settings()
    j, w = pose_index(settings, q_rad)
    return np.array([load_vector(model.rows, settings, j, w, 1, i)
                     for i in range(model.n_slow + 1)])


def _null_space(v: np.ndarray) -> np.ndarray:
    """Orthonormal basis of the vectors orthogonal to ``v`` (columns)."""
    _, _, vt = np.linalg.svd(v[None, :])
    return vt[1:].T


def _full_shape(model: ModalModel, x: np.ndarray, dx: np.ndarray, h: float = 1e-6
                ) -> np.ndarray:
    """The full ERLS displacement ``[du_in, dq]`` of a modal displacement ``dx`` at x."""
    scale = h / max(np.abs(dx).max(), 1e-300)
    return (model.full_state(x + scale * dx) - model.full_state(x - scale * dx)) / (2 * scale)


