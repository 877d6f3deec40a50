"""ERLS against Exudyn in motion: open-loop NRMSE, damping ratios, the mass-proportional term.

Pure functions over :class:`~twin.loop.experiments.OpenLoopRun` records and linearised matrices.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import scipy.linalg

from model_builder import erls
from model_builder.errors import TwinError
from model_builder.exudyn_system import build_exudyn, linearize, release_crank, solve_static
from model_builder.modal import RIGID_CUTOFF_HZ
from model_builder.spec import LinkageSpec
from twin.loop.experiments import OpenLoopRun
from validation.engine_modes import N_MODES

SIGNALS = ("alpha", "C1", "C2", "C3")


class ComparisonError(TwinError):
    """Two results cannot be compared (e.g. traces sampled at different instants)."""


def nrmse(test: OpenLoopRun, reference: OpenLoopRun) -> dict[str, float]:
    """RMS of ``test - reference`` over the range of ``reference``, per signal (alpha, C1..C3)."""
    if test.t_s.shape != reference.t_s.shape or not np.allclose(test.t_s, reference.t_s):
        raise ComparisonError(f"the {test.engine} and {reference.engine} runs are not sampled "
                              f"at the same instants")
    diff = test.signals - reference.signals
    span = np.ptp(reference.signals, axis=0)
    return {name: float(np.sqrt(np.mean(diff[:, j] ** 2)) / span[j])
            for j, name in enumerate(SIGNALS)}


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


def mass_damping_effect(spec: LinkageSpec, erls_mesh: tuple[int, int, int],
                        exudyn_mesh: tuple[int, int, int], alpha_rad: float,
                        with_beta: OpenLoopRun, without_beta: OpenLoopRun) -> MassDampingEffect:
    """Measure the beta term (see :class:`MassDampingEffect`) from the two ERLS runs."""
    no_beta = replace(spec, rayleigh_mass_1_per_s=0.0)
    return MassDampingEffect(erls_damping(spec, erls_mesh, alpha_rad),
                             erls_damping(no_beta, erls_mesh, alpha_rad),
                             exudyn_damping(spec, exudyn_mesh, alpha_rad),
                             nrmse(without_beta, with_beta))


