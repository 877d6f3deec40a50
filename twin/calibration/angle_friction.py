"""The drive's friction from the crank angle alone: the fit's last stage.

The friction acts on the crank's rigid motion under the delivered torque, which the encoder
reads; the curvature channels see it only through the vibrations a move leaves.  Fitted on
every channel, Coulomb and viscous friction also absorb what the twin cannot explain in C1 (the
two engines' crank vibration, rung by the Coulomb switching at every swing of the hub, ~2 noise
units RMS at the true numbers): even with each channel weighted by its own misfit
(:func:`twin.calibration.fit.channel_scales`) the viscous friction came out +33 to +44 % (and
-33 %) on the campaign's drawn rigs that missed 25 %.  So after the whole fit, Coulomb and
viscous friction are fitted again on the crank angle's residuals alone, every other number held
at its estimate (measured in docs/calibration.md: the viscous friction within 25 % on more of
the campaign's rigs).

Their uncertainty is the angle's own and the held numbers' propagated: with ``J_z`` and
``J_h`` the angle rows' sensitivities to the friction and to the held numbers,

    cov(z) = s_a^2 (J_z^T J_z)^-1 + G cov(h) G^T,   G = -(J_z^T J_z)^-1 J_z^T J_h,

``s_a`` the angle's residual RMS in its noise units, ``cov(h)`` the held numbers' covariance from
the whole weighted problem (the first-order change of the refit under a change of the held
numbers; their estimate and the angle's noise are taken as independent).  The scatter between
segments (:func:`twin.calibration.identifiability.jackknife_std` of the angle's problem) gets
the same propagated part, so the report's larger-of-the-two rule applies to it as to the rest.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from twin.calibration.identifiability import jackknife_std
from twin.calibration.parameters import FitParameter, interior_start

FRICTION_PATHS = ("motor.coulomb_friction_nm", "motor.viscous_friction_nm_s_per_rad")
ANGLE = 0
"""The crank angle's channel in the residual rows (:func:`twin.calibration.evaluate.row_labels`)."""
MAX_EVALUATIONS = 20


@dataclass(frozen=True, eq=False)
class AngleFriction:
    """The friction refitted on the crank angle.

    Attributes
    ----------
    x : ndarray
        Every coordinate, the friction's refitted.
    friction : ndarray of bool
        The coordinates refitted.
    std_x : ndarray
        Their standard deviation in x (NaN elsewhere): the angle's own and the held numbers'.
    std_jackknife_x : ndarray
        From the scatter between segments, with the held numbers' part (NaN elsewhere).
    std_angle_x : ndarray
        The angle's own part alone, from the Jacobian (NaN elsewhere).
    """

    x: np.ndarray
    friction: np.ndarray
    std_x: np.ndarray
    std_jackknife_x: np.ndarray
    std_angle_x: np.ndarray


def refit_friction_on_angle(parameters: tuple[FitParameter, ...], x: np.ndarray,
                            fitted: np.ndarray, segments: np.ndarray, channels: np.ndarray,
                            residuals: Callable[[np.ndarray], np.ndarray],
                            jacobian: Callable[[np.ndarray, np.ndarray], np.ndarray],
                            bounds: tuple[np.ndarray, np.ndarray], n_nuisance: int
                            ) -> AngleFriction | None:
    """The friction among ``fitted`` fitted again on the angle rows (see the module).

    ``segments``, ``channels``: each residual row's (:func:`twin.calibration.evaluate.row_labels`);
    ``residuals(x)``: the weighted residual vector; ``jacobian(x, columns)``: its forward
    differences (all rows, one column per parameter, zero where not in ``columns``);
    ``n_nuisance``: the unknowns the residuals have eliminated.  None when no friction was
    fitted.
    """
    friction = fitted & np.array([p.path in FRICTION_PATHS for p in parameters])
    if not friction.any():
        return None
    angle = channels == ANGLE
    held = fitted & ~friction
    lo, hi = bounds
    box = (lo[friction], hi[friction])

    def at(z: np.ndarray) -> np.ndarray:
        out = x.copy()
        out[friction] = z
        return out

    found = least_squares(lambda z: residuals(at(z))[angle], interior_start(x[friction], box),
                          jac=lambda z: jacobian(at(z), friction)[angle][:, friction],
                          bounds=box, method="trf", x_scale=1.0, ftol=1e-8, xtol=1e-8,
                          max_nfev=MAX_EVALUATIONS)
    x_new = at(found.x)
    J = jacobian(x_new, fitted)
    r = residuals(x_new)
    n_z = int(friction.sum())
    s2_angle = float(r[angle] @ r[angle]) / max(1, int(angle.sum()) - n_z)
    normal = np.linalg.inv(J[angle][:, friction].T @ J[angle][:, friction])
    cov_angle = s2_angle * normal
    propagated = np.zeros((n_z, n_z))
    if held.any():
        s2 = float(r @ r) / max(1, r.size - n_nuisance - int(fitted.sum()))
        cov_fitted = s2 * np.linalg.inv(J[:, fitted].T @ J[:, fitted])
        keep = held[fitted]
        cov_held = cov_fitted[np.ix_(keep, keep)]
        G = -normal @ J[angle][:, friction].T @ J[angle][:, held]
        propagated = G @ cov_held @ G.T
    jackknife = jackknife_std(J[angle][:, friction], r[angle], segments[angle])
    std_x, std_jackknife_x, std_angle_x = (np.full(x.size, np.nan) for _ in range(3))
    std_x[friction] = np.sqrt(np.diag(cov_angle + propagated))
    std_jackknife_x[friction] = np.sqrt(jackknife ** 2 + np.diag(propagated))
    std_angle_x[friction] = np.sqrt(np.diag(cov_angle))
    return AngleFriction(x_new, friction, std_x, std_jackknife_x, std_angle_x)
