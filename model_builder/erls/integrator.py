"""Time integration of the ERLS model: eq. (23) by the generalized-alpha method.

Eq. (23) is integrated by the generalized-alpha method in the form of Arnold & Bruls (2007) for
M(x) x'' = F(x, x', t): the equations of motion hold exactly at every step end, the algorithmic
accelerations ``a`` carry the alpha_m / alpha_f weighting, second-order accuracy, and a spectral
radius ``rho_inf`` at infinite frequency damps the stiff axial modes the physics does not resolve.
Each step is solved by a modified Newton iteration on the true accelerations with the assembled
iteration matrix  J = Mhat + gamma' C_t + beta' K_t  (mass of eq. (23), velocity Jacobian of the
damping, Coriolis and centripetal terms, elastic stiffness K_in), factorised once per step.  The
dependence of the matrices on q is left out of J: it changes the rate of convergence by a factor
of order h^2 * (gravity stiffness) / (crank inertia) ~ 1e-4, not the converged solution.

This module holds the method's coefficients and the :class:`StepSettings` the compiled step
reads; the compiled step, element by element over preallocated arrays, is
:mod:`model_builder.erls.stepper`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from model_builder.errors import ArgumentError

DEFAULT_RHO_INF = 0.9
# Contraction rate assumed before one is measured: forces a second iteration on the first step.
INITIAL_RATE = 0.5
# The methods of StepSettings.method.
GENERALIZED_ALPHA = 0


class StepSettings(NamedTuple):
    """What the compiled step reads besides the model: the method, its coefficients and the
    Newton iteration's settings (packed beside the model by :mod:`model_builder.erls.packed`)."""

    method: int                 # GENERALIZED_ALPHA
    coef: np.ndarray            # generalized-alpha: alpha_m, alpha_f, gamma, beta
    tol: float                  # Newton tolerance on the displacement correction (m or rad)
    max_iter: int               # Newton iterations per step before the step fails


def step_settings(rho_inf: float, tol: float, max_iter: int) -> StepSettings:
    """The generalized-alpha method of spectral radius ``rho_inf`` with these Newton settings."""
    return StepSettings(GENERALIZED_ALPHA, np.array(gen_alpha_coefficients(rho_inf)),
                        float(tol), int(max_iter))


def gen_alpha_coefficients(rho_inf: float) -> tuple[float, float, float, float]:
    """(alpha_m, alpha_f, gamma, beta) of the generalized-alpha method for spectral radius rho."""
    if not 0.0 <= rho_inf <= 1.0:
        raise ArgumentError("rho_inf", f"expected a spectral radius in [0, 1], got {rho_inf!r}")
    alpha_m = (2.0 * rho_inf - 1.0) / (rho_inf + 1.0)
    alpha_f = rho_inf / (rho_inf + 1.0)
    gamma = 0.5 + alpha_f - alpha_m
    return alpha_m, alpha_f, gamma, 0.25 * (gamma + 0.5) ** 2
