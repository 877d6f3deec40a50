"""ERLS against Exudyn, and both against Table 2: modes, holding torques, mesh convergence.

Pure functions of a spec and the meshes to use; each returns frozen records that
:mod:`validation.report` turns into tables and figures.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from model_builder import erls
from model_builder.engines import CRANK_CASES
from model_builder.exudyn_model import exudyn_modes
from model_builder.exudyn_system import build_exudyn, solve_static
from model_builder.kinematics import LINK_NAMES
from model_builder.modal import ModalResult
from model_builder.rigid import gravity_torque_nm
from model_builder.spec import LinkageSpec
from validation.paper import TABLE2_NUMERICAL_HZ

PAPER_MESH = (1, 2, 2)
N_MODES = 3


# --- modes ------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ModeComparison:
    """First elastic frequencies (Hz) of every engine at one pose and crank case: ERLS on the
    paper's mesh, on the spec's default mesh (the twin's) and on a converged mesh; Exudyn."""

    alpha_deg: float
    crank: str
    erls_paper: ModalResult
    erls_default: ModalResult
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
                "erls_paper_mesh_hz": _hz(self.erls_paper),
                "erls_default_mesh_hz": _hz(self.erls_default), "erls_hz": _hz(self.erls),
                "exudyn_hz": _hz(self.exudyn), "rel_diff": [float(x) for x in self.rel_diff],
                "links": {"erls_paper_mesh": self.erls_paper.link_frequencies(),
                          "erls_default_mesh": self.erls_default.link_frequencies(),
                          "erls": self.erls.link_frequencies(),
                          "exudyn": self.exudyn.link_frequencies()},
                "rigid_rate_1_per_s": {"erls": _finite(self.erls.rigid_rate_1_per_s),
                                       "exudyn": _finite(self.exudyn.rigid_rate_1_per_s)}}


def _hz(result: ModalResult) -> list[float]:
    return [float(f) for f in result.frequencies_hz[:N_MODES]]


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def compare_modes(spec: LinkageSpec, angles_deg: tuple[float, ...],
                  erls_paper_mesh: tuple[int, int, int], erls_mesh: tuple[int, int, int],
                  exudyn_mesh: tuple[int, int, int]) -> list[ModeComparison]:
    """Modes of both engines at every angle and both crank cases (ERLS also on the spec's
    default mesh, ``spec.erls_mesh``)."""
    paper = erls.build_erls(spec, erls_paper_mesh)
    default = erls.build_erls(spec, spec.erls_mesh)
    converged = erls.build_erls(spec, erls_mesh)
    rows = []
    for alpha_deg in angles_deg:
        alpha = math.radians(alpha_deg)
        for crank in CRANK_CASES:
            rows.append(ModeComparison(alpha_deg, crank, erls.modes(paper, alpha, crank),
                                       erls.modes(default, alpha, crank),
                                       erls.modes(converged, alpha, crank),
                                       exudyn_modes(spec, alpha, crank, exudyn_mesh)))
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


def holding_torques(spec: LinkageSpec, angles_deg: tuple[float, ...],
                    erls_mesh: tuple[int, int, int], exudyn_mesh: tuple[int, int, int]
                    ) -> list[HoldingTorque]:
    """Holding torques of both engines against the rigid kinetostatic torque.

    The ERLS torque is exactly the kinetostatic torque at the ERLS angle q = alpha - phi_A
    (``erls_rigid_at_q_nm`` shows it); Exudyn's also feels the deflected mass positions.
    """
    model = erls.build_erls(spec, erls_mesh)
    out = []
    for alpha_deg in angles_deg:
        alpha = math.radians(alpha_deg)
        st = erls.static_equilibrium(model, alpha)
        torque = solve_static(build_exudyn(spec, exudyn_mesh, alpha))
        out.append(HoldingTorque(alpha_deg, st.torque_nm, torque, gravity_torque_nm(spec, alpha),
                                 gravity_torque_nm(spec, st.q_rad)))
    return out


# --- mesh convergence -------------------------------------------------------------------------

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


def mesh_convergence(spec: LinkageSpec, meshes: tuple[tuple[int, int, int], ...],
                     alpha_rad: float = 0.0) -> list[ConvergencePoint]:
    """First three frequencies, crank free, of both engines on every mesh."""
    out = []
    for mesh in meshes:
        for engine, result in (("erls", erls.modes(erls.build_erls(spec, mesh), alpha_rad)),
                               ("exudyn", exudyn_modes(spec, alpha_rad, "free", mesh))):
            out.append(ConvergencePoint(engine, mesh, result.frequencies_hz[:N_MODES].copy(),
                                        result.link_frequencies()))
    return out


def table2_rel_diff(result: ModalResult) -> dict[str, float]:
    """Relative difference of crank and follower frequencies from Table 2 (numerical)."""
    links = result.link_frequencies()
    return {name: (links[name] - TABLE2_NUMERICAL_HZ[name]) / TABLE2_NUMERICAL_HZ[name]
            for name in LINK_NAMES if name in TABLE2_NUMERICAL_HZ}
