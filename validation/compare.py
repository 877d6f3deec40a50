"""ERLS against Exudyn: modes, holding torques, open-loop response, mesh convergence.

The ERLS model (the paper's formulation, :mod:`model_builder.erls`) is checked against the
independent Exudyn model (:mod:`model_builder.exudyn_system`) of the same
:class:`~model_builder.spec.LinkageSpec`:

* linearised modes at alpha = 0, 22.5, 45 deg, crank free and locked: ERLS on the paper's mesh
  and on a converged mesh, Exudyn, and Table 2 of [Trevisani 2003];
* static holding torques of both engines and the rigid kinetostatic torque;
* open loop from the static equilibrium at alpha = 0: holding torque plus a 0.3 N m step at
  t = 0.1 s, 0.6 s of 2 ms ticks through the Plant protocol; NRMSE of ERLS against Exudyn;
* mesh convergence of the first three frequencies of both engines;
* the mass-proportional Rayleigh term, which Exudyn's elements lack, measured on the ERLS model.

Everything is a pure function of the spec and a :class:`ValidationConfig`;
:mod:`validation.report` turns a :class:`Validation` into tables, plots and files.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np
import scipy.linalg

from model_builder import erls
from model_builder.erls_plant import ErlsPlant
from model_builder.errors import TwinError
from model_builder.exudyn_model import DEFAULT_STEP_S as EXUDYN_STEP_S
from model_builder.exudyn_model import ExudynPlant, exudyn_modes
from model_builder.exudyn_system import build_exudyn, linearize, release_crank, solve_static
from model_builder.kinematics import LINK_NAMES, gravity_torque_nm
from model_builder.modal import CRANK_CASES, RIGID_CUTOFF_HZ, ModalResult
from model_builder.plant import Plant
from model_builder.spec import LinkageSpec
from validation.paper import TABLE2_EXPERIMENTAL_HZ, TABLE2_NUMERICAL_HZ

PAPER_MESH = (1, 2, 2)
N_MODES = 3
SIGNALS = ("alpha", "C1", "C2", "C3")


class ComparisonError(TwinError):
    """Two results cannot be compared (e.g. traces sampled at different instants)."""


@dataclass(frozen=True)
class OpenLoopCase:
    """The open-loop experiment: torque = holding + ``step_torque_nm`` from ``step_time_s``."""

    alpha0_rad: float = 0.0
    step_time_s: float = 0.1
    step_torque_nm: float = 0.3
    duration_s: float = 0.6
    tick_s: float = 2e-3

    def extra_torque_nm(self, t_s: float) -> float:
        """Torque on top of the holding torque in the tick starting at ``t_s``."""
        return self.step_torque_nm if t_s >= self.step_time_s - 1e-9 else 0.0


@dataclass(frozen=True)
class ValidationConfig:
    """Meshes and step sizes of one validation run.

    ``erls_mesh`` is the converged ERLS mesh the engines are compared on; the open loop runs
    both engines at step sizes at which their own responses are converged, and once more with
    the ERLS production settings (``spec.erls_mesh``, its default step) for information.
    """

    erls_paper_mesh: tuple[int, int, int]
    erls_mesh: tuple[int, int, int]
    exudyn_mesh: tuple[int, int, int]
    erls_step_s: float
    exudyn_step_s: float
    angles_deg: tuple[float, ...]
    convergence_meshes: tuple[tuple[int, int, int], ...]
    quick: bool
    open_loop: OpenLoopCase = OpenLoopCase()


def full_config(spec: LinkageSpec) -> ValidationConfig:
    """The reference run: converged meshes and steps."""
    return ValidationConfig(PAPER_MESH, (12, 16, 16), spec.exudyn_mesh, 1.25e-4, EXUDYN_STEP_S,
                            (0.0, 22.5, 45.0),
                            ((1, 2, 2), (2, 3, 3), (3, 4, 5), (4, 6, 6), (6, 8, 9), (8, 11, 13),
                             (12, 16, 18), (24, 32, 36)), quick=False)


def quick_config(spec: LinkageSpec) -> ValidationConfig:
    """Coarse meshes and steps for the default test suite (a few seconds)."""
    return ValidationConfig(PAPER_MESH, (4, 6, 6), (3, 4, 5), 2.5e-4, 2.5e-4, (0.0, 22.5, 45.0),
                            ((1, 2, 2), (2, 3, 3), (4, 6, 6)), quick=True)


# --- modes ------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ModeComparison:
    """First elastic frequencies (Hz) of every engine at one pose and crank case."""

    alpha_deg: float
    crank: str
    erls_paper: ModalResult
    erls: ModalResult
    exudyn: ModalResult

    @property
    def rel_diff(self) -> np.ndarray:
        """(f_ERLS - f_Exudyn) / f_Exudyn of the first three modes (ERLS converged mesh)."""
        f_e = self.erls.frequencies_hz[:N_MODES]
        f_x = self.exudyn.frequencies_hz[:N_MODES]
        return (f_e - f_x) / f_x

    def as_json(self) -> dict:
        return {"alpha_deg": self.alpha_deg, "crank": self.crank,
                "erls_paper_mesh_hz": _hz(self.erls_paper), "erls_hz": _hz(self.erls),
                "exudyn_hz": _hz(self.exudyn), "rel_diff": [float(x) for x in self.rel_diff],
                "links": {"erls_paper_mesh": self.erls_paper.link_frequencies(),
                          "erls": self.erls.link_frequencies(),
                          "exudyn": self.exudyn.link_frequencies()},
                "rigid_rate_1_per_s": {"erls": _finite(self.erls.rigid_rate_1_per_s),
                                       "exudyn": _finite(self.exudyn.rigid_rate_1_per_s)}}


def _hz(result: ModalResult) -> list[float]:
    return [float(f) for f in result.frequencies_hz[:N_MODES]]


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def compare_modes(spec: LinkageSpec, config: ValidationConfig) -> list[ModeComparison]:
    """Modes of both engines at every angle of ``config`` and both crank cases."""
    paper = erls.build_erls(spec, config.erls_paper_mesh)
    converged = erls.build_erls(spec, config.erls_mesh)
    rows = []
    for alpha_deg in config.angles_deg:
        alpha = math.radians(alpha_deg)
        for crank in CRANK_CASES:
            rows.append(ModeComparison(alpha_deg, crank, erls.modes(paper, alpha, crank),
                                       erls.modes(converged, alpha, crank),
                                       exudyn_modes(spec, alpha, crank, config.exudyn_mesh)))
    return rows


def max_mode_rel_diff(rows: list[ModeComparison]) -> float:
    return float(max(np.max(np.abs(r.rel_diff)) for r in rows))


# --- statics ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class HoldingTorque:
    """Static motor torque (N m) holding the crank at ``alpha_deg`` under gravity."""

    alpha_deg: float
    erls_nm: float
    exudyn_nm: float
    kinetostatic_nm: float
    erls_rigid_at_q_nm: float

    def as_json(self) -> dict:
        return {"alpha_deg": self.alpha_deg, "erls_nm": self.erls_nm,
                "exudyn_nm": self.exudyn_nm, "kinetostatic_nm": self.kinetostatic_nm,
                "kinetostatic_at_erls_q_nm": self.erls_rigid_at_q_nm}


def holding_torques(spec: LinkageSpec, config: ValidationConfig) -> list[HoldingTorque]:
    """Holding torques of both engines against the rigid kinetostatic torque.

    The ERLS torque is exactly the kinetostatic torque at the ERLS angle q = alpha - phi_A
    (``erls_rigid_at_q_nm`` shows it); Exudyn's also feels the deflected mass positions.
    """
    model = erls.build_erls(spec, config.erls_mesh)
    out = []
    for alpha_deg in config.angles_deg:
        alpha = math.radians(alpha_deg)
        st = erls.static_equilibrium(model, alpha)
        torque = solve_static(build_exudyn(spec, config.exudyn_mesh, alpha))
        out.append(HoldingTorque(alpha_deg, st.torque_nm, torque, gravity_torque_nm(spec, alpha),
                                 gravity_torque_nm(spec, st.q_rad)))
    return out


# --- open loop --------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class Trace:
    """Sensor signals of one open-loop run, one row per tick (t = 0 included).

    ``signals`` has columns alpha (rad), C1, C2, C3 (1/m).
    """

    engine: str
    label: str
    t_s: np.ndarray
    signals: np.ndarray
    holding_torque_nm: float
    wall_time_s: float
    n_steps: int

    @property
    def wall_per_simulated_s(self) -> float:
        return self.wall_time_s / float(self.t_s[-1])


def open_loop(plant: Plant, case: OpenLoopCase, label: str = "") -> Trace:
    """Run ``case`` on ``plant`` through the Plant protocol (reset, then one advance per tick)."""
    m = plant.reset(case.alpha0_rad)
    hold = plant.holding_torque_nm
    rows = [(m.t_s, m.alpha_rad, *m.curvatures_per_m)]
    n_ticks = round(case.duration_s / case.tick_s)
    t0 = time.perf_counter()
    for k in range(n_ticks):
        m = plant.advance(hold + case.extra_torque_nm(k * case.tick_s), case.tick_s)
        rows.append((m.t_s, m.alpha_rad, *m.curvatures_per_m))
    wall = time.perf_counter() - t0
    data = np.array(rows)
    return Trace(plant.name, label or plant.name, data[:, 0], data[:, 1:], hold, wall,
                 int(getattr(plant, "n_steps", n_ticks)))


def nrmse(test: Trace, reference: Trace) -> dict[str, float]:
    """RMS of ``test - reference`` over the range of ``reference``, per signal (alpha, C1..C3)."""
    if test.t_s.shape != reference.t_s.shape or not np.allclose(test.t_s, reference.t_s):
        raise ComparisonError(f"traces {test.label!r} and {reference.label!r} are not sampled "
                              f"at the same instants")
    diff = test.signals - reference.signals
    span = np.ptp(reference.signals, axis=0)
    return {name: float(np.sqrt(np.mean(diff[:, j] ** 2)) / span[j])
            for j, name in enumerate(SIGNALS)}


# --- damping ----------------------------------------------------------------------------------

def damping_ratios(mass: np.ndarray, damping: np.ndarray, stiffness: np.ndarray,
                   n_modes: int = N_MODES) -> np.ndarray:
    """Damping ratios of the lowest ``n_modes`` elastic modes of M x'' + C x' + K x = 0.

    From the complex eigenvalues lambda of the first-order form: zeta = -Re(lambda)/|lambda|,
    modes ordered by |Im(lambda)|, those below the rigid cutoff (1 Hz) skipped.
    """
    n = mass.shape[0]
    a = np.block([[np.zeros((n, n)), np.eye(n)],
                  [-np.linalg.solve(mass, stiffness), -np.linalg.solve(mass, damping)]])
    lam = scipy.linalg.eigvals(a)
    lam = lam[lam.imag > 2.0 * math.pi * RIGID_CUTOFF_HZ]
    lam = lam[np.argsort(lam.imag)][:n_modes]
    return -lam.real / np.abs(lam)


def erls_damping(spec: LinkageSpec, mesh: tuple[int, int, int], alpha_rad: float) -> np.ndarray:
    """ERLS damping ratios of the first modes, crank free, about the static equilibrium."""
    model = erls.build_erls(spec, mesh)
    mass, damp, stiff = erls.linearized(model, erls.static_equilibrium(model, alpha_rad))
    return damping_ratios(mass, damp, stiff)


def exudyn_damping(spec: LinkageSpec, mesh: tuple[int, int, int], alpha_rad: float
                   ) -> np.ndarray:
    """Exudyn damping ratios of the first modes, crank free (material damping only)."""
    lk = build_exudyn(spec, mesh, alpha_rad)
    release_crank(lk, solve_static(lk))
    mass, damp, stiff, _ = linearize(lk.mbs)
    return damping_ratios(mass, damp, stiff)


@dataclass(frozen=True)
class MassDampingEffect:
    """What the mass-proportional Rayleigh term beta of eq. (21) does, measured on the ERLS.

    Damping ratios of the first three modes (crank free, alpha = 0) with and without beta, the
    Exudyn ones (which have none), and the open-loop NRMSE of ERLS without beta against ERLS
    with it.
    """

    zeta_erls: np.ndarray
    zeta_erls_no_beta: np.ndarray
    zeta_exudyn: np.ndarray
    open_loop_nrmse: dict[str, float]

    def as_json(self) -> dict:
        return {"zeta_erls": self.zeta_erls.tolist(),
                "zeta_erls_without_beta": self.zeta_erls_no_beta.tolist(),
                "zeta_exudyn": self.zeta_exudyn.tolist(),
                "open_loop_nrmse_without_beta": self.open_loop_nrmse}


def mass_damping_effect(spec: LinkageSpec, config: ValidationConfig, with_beta: Trace
                        ) -> MassDampingEffect:
    """Measure the beta term (see :class:`MassDampingEffect`); ``with_beta`` is the ERLS run."""
    no_beta = replace(spec, rayleigh_mass_1_per_s=0.0)
    alpha = config.open_loop.alpha0_rad
    trace = open_loop(ErlsPlant(no_beta, config.erls_mesh, max_step_s=config.erls_step_s),
                      config.open_loop, "erls without beta")
    return MassDampingEffect(erls_damping(spec, config.erls_mesh, alpha),
                             erls_damping(no_beta, config.erls_mesh, alpha),
                             exudyn_damping(spec, config.exudyn_mesh, alpha),
                             nrmse(trace, with_beta))


# --- mesh convergence ---------------------------------------------------------------------------

@dataclass(frozen=True)
class ConvergencePoint:
    """First frequencies (Hz, crank free) of one engine on one mesh."""

    engine: str
    mesh: tuple[int, int, int]
    frequencies_hz: np.ndarray
    links: dict[str, float]

    def as_json(self) -> dict:
        return {"engine": self.engine, "mesh": list(self.mesh),
                "frequencies_hz": [float(f) for f in self.frequencies_hz],
                "links": self.links}


def mesh_convergence(spec: LinkageSpec, config: ValidationConfig, alpha_rad: float = 0.0
                     ) -> list[ConvergencePoint]:
    """First three frequencies, crank free, of both engines on every convergence mesh."""
    out = []
    for mesh in config.convergence_meshes:
        for engine, result in (("erls", erls.modes(erls.build_erls(spec, mesh), alpha_rad)),
                               ("exudyn", exudyn_modes(spec, alpha_rad, "free", mesh))):
            out.append(ConvergencePoint(engine, mesh, result.frequencies_hz[:N_MODES].copy(),
                                        result.link_frequencies()))
    return out


# --- everything ---------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class Validation:
    """One complete ERLS-vs-Exudyn validation (see the module docstring)."""

    spec: LinkageSpec
    config: ValidationConfig
    modes: list[ModeComparison]
    holding: list[HoldingTorque]
    erls_trace: Trace
    exudyn_trace: Trace
    erls_default_trace: Trace
    mass_damping: MassDampingEffect
    convergence: list[ConvergencePoint]
    wall_time_s: float

    @property
    def open_loop_nrmse(self) -> dict[str, float]:
        return nrmse(self.erls_trace, self.exudyn_trace)

    @property
    def default_open_loop_nrmse(self) -> dict[str, float]:
        return nrmse(self.erls_default_trace, self.exudyn_trace)

    def summary_json(self) -> dict:
        """The ``twin validate --json`` object."""
        return {"max_mode_rel_diff": max_mode_rel_diff(self.modes),
                "open_loop_nrmse": self.open_loop_nrmse,
                "modes": [r.as_json() for r in self.modes],
                "paper_table2": {"numerical_hz": dict(TABLE2_NUMERICAL_HZ),
                                 "experimental_hz": dict(TABLE2_EXPERIMENTAL_HZ)}}

    def as_json(self) -> dict:
        """Everything, for ``validation.json``."""
        c = self.config
        traces = {t.label: {"engine": t.engine, "wall_time_s": t.wall_time_s,
                            "wall_per_simulated_s": t.wall_per_simulated_s,
                            "n_steps": t.n_steps, "holding_torque_nm": t.holding_torque_nm}
                  for t in (self.erls_trace, self.exudyn_trace, self.erls_default_trace)}
        return {**self.summary_json(),
                "config": {"quick": c.quick, "erls_paper_mesh": list(c.erls_paper_mesh),
                           "erls_mesh": list(c.erls_mesh), "exudyn_mesh": list(c.exudyn_mesh),
                           "erls_step_s": c.erls_step_s, "exudyn_step_s": c.exudyn_step_s,
                           "erls_default_mesh": list(self.spec.erls_mesh),
                           "open_loop": vars(c.open_loop)},
                "open_loop_nrmse_erls_defaults": self.default_open_loop_nrmse,
                "runs": traces,
                "holding_torques": [h.as_json() for h in self.holding],
                "mass_proportional_damping": self.mass_damping.as_json(),
                "mesh_convergence": [p.as_json() for p in self.convergence],
                "wall_time_s": self.wall_time_s}


def validate(spec: LinkageSpec, quick: bool = False,
             progress: Callable[[str], None] | None = None) -> Validation:
    """Run the whole comparison (``quick``: coarse meshes and steps, for the test suite)."""
    say = progress or (lambda _message: None)
    config = quick_config(spec) if quick else full_config(spec)
    t0 = time.perf_counter()
    say(f"modes at {', '.join(f'{a:g}' for a in config.angles_deg)} deg, crank free and locked")
    modes = compare_modes(spec, config)
    say("holding torques")
    holding = holding_torques(spec, config)
    say(f"open loop: ERLS mesh {config.erls_mesh}, Exudyn mesh {config.exudyn_mesh}")
    case = config.open_loop
    erls_trace = open_loop(ErlsPlant(spec, config.erls_mesh, max_step_s=config.erls_step_s),
                           case, "erls")
    exudyn_trace = open_loop(ExudynPlant(spec, config.exudyn_mesh,
                                         max_step_s=config.exudyn_step_s), case, "exudyn")
    default_trace = open_loop(ErlsPlant(spec), case, "erls defaults")
    say("mass-proportional damping on the ERLS")
    beta = mass_damping_effect(spec, config, erls_trace)
    say(f"mesh convergence on {len(config.convergence_meshes)} meshes")
    convergence = mesh_convergence(spec, config)
    return Validation(spec, config, modes, holding, erls_trace, exudyn_trace, default_trace, beta,
                      convergence, time.perf_counter() - t0)


def table2_rel_diff(result: ModalResult) -> dict[str, float]:
    """Relative difference of crank and follower frequencies from Table 2 (numerical)."""
    links = result.link_frequencies()
    return {name: (links[name] - TABLE2_NUMERICAL_HZ[name]) / TABLE2_NUMERICAL_HZ[name]
            for name in LINK_NAMES if name in TABLE2_NUMERICAL_HZ}
