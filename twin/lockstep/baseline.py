"""What the residuals are when nothing has changed: a reference model of each residual, and the
model mismatch it reveals.

A twin whose spec is not the rig's (uncalibrated: a link a few percent stiffer, more mass or
friction) leaves residuals that depend on the pose: a follower softer by 4 % bends 4 % more, so
C3's residual is about 0.04 times the twin's own C3, which changes from one rest pose to the
next.  Learned as one constant, it reads as a change -- a fault -- at the first move to another
pose.  So each residual's expected value is linear in the quantity whose error it carries:

* the crank angle (sectors) and the torque disturbance d (N m): the holding torque (the applied
  torque, low-passed), which a heavier rig or a drive's gain scales;
* C1 and C3 (1/m): the twin's own curvature at that gauge (low-passed), which a link's EJ error
  scales;

``expected = offset + slope * x``, fitted by least squares on the quiet frames (no torque jump
for :data:`QUIET_AFTER_S`) of the first seconds of a run (``[monitor] mismatch_s``: the
lockstep reference visits 45 deg and 0 deg by then).  The slopes *are* the mismatch: a gauge's
curvature ratio is the link's EJ ratio (the static bending moment is the load's), and d's slope
the difference of the torque the twin lacks at its rest poses.  :func:`mismatches` turns them
into parameters, each with its standard error; those beyond ``mismatch_tolerance`` make the one
``model-mismatch`` event of a run.  After a fault the model is re-baselined on the channel it changed
(:meth:`ResidualModel.shift`, :meth:`ResidualModel.rescale`), so the detectors stay armed on it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

RESIDUALS = ("alpha", "C1", "C3", "torque")
QUIET_AFTER_S = 0.3
"""A frame is quiet for the fit this long after the last torque jump (s): the links' ringing
has decayed (C3: ~0.2 s after the paper's step) and the crank is at rest."""
LOWPASS_S = 0.05
"""Time constant of the regressors' low-pass (s): the expected residual follows the pose, not
the twin's vibration, whose phase a mismatch of frequency scrambles."""
MIN_SPREAD = (0.05, 1e-3, 5e-4, 0.05)
"""Least spread of each regressor over the fit's frames for a slope to be fitted (holding
torque N m, C1, C3 1/m, holding torque N m): below it, one pose was seen and only an offset is
learned."""
SIGNIFICANCE = 3.0
"""A mismatch is reported when it exceeds this many of its standard errors (and the tolerance)."""
MODEL_FORM_EJ = {"crank_ej": 0.009, "follower_ej": 0.007}
"""The twin's own reading of a link's EJ change on a rig whose EJ is the spec's (relative), carried
as a standard deviation in quadrature with the noise's: the ERLS twin and its filter beside the
Exudyn emulator read the crank +0.88 % / +0.82 % and the follower -0.73 % / -0.70 % stiffer or
softer than they are (two runs of the lockstep reference, the issue's friction and noise), the
model-form error of :mod:`twin.calibration.model_error` seen through the residuals.  Without
it the default profile (crank +1.145 %, Table 2's) reads +1.9-2.0 % +- 0.3 %: a model mismatch
named for the engines' difference."""
HAC_LAGS = 50
"""Lags (frames) over which the slopes' standard errors count the residuals' correlation
(Newey-West, Bartlett weights): twice the regressors' low-pass (:data:`LOWPASS_S`, 25 frames at
2 ms), beyond which the quiet residuals' autocorrelation is below 0.1 (measured on the issue's
rig: -0.6 at one frame, the encoder's and ADCs' quantisation, +-0.1 from 8 frames on)."""


class Regressors:
    """The low-passed quantities each residual's expected value is linear in (see the module):
    holding torque (N m), the twin's C1 and C3 (1/m), holding torque again."""

    def __init__(self, tick_s: float) -> None:
        self.a = math.exp(-tick_s / LOWPASS_S)
        self.x = np.full(4, np.nan)

    def update(self, applied_torque_nm: float, twin_c1: float, twin_c3: float,
               n_ticks: int = 1) -> np.ndarray:
        """This frame's regressors (``n_ticks`` ticks after the last frame seen), a new array
        (the filter runs on floats: four numpy operations a frame cost more than the rest of
        the update)."""
        now = [applied_torque_nm, twin_c1, twin_c3, applied_torque_nm]
        last = self.x.tolist()
        if not any(map(math.isnan, last)):
            a = self.a ** n_ticks
            b = 1.0 - a
            now = [a * x + b * y for x, y in zip(last, now)]
        self.x = np.array(now)
        return self.x.copy()


@dataclass(frozen=True)
class Mismatch:
    """One thing the reference model says the twin's spec has wrong.

    Attributes
    ----------
    parameter : str
        ``crank_ej``, ``follower_ej`` (relative changes) or ``rest_torque`` (N m).
    where : str
        The part: ``crank``, ``follower``, ``drive``.
    channel : str
        The residual that shows it.
    change : float
        A link's EJ: the rig's over the twin's, minus one (e.g. -0.043: the rig's follower EJ
        4.3 % below the twin's); the rest torque: how much more torque the twin lacks at one
        rest pose than at the other (N m).
    std : float
        Its standard error.
    """

    parameter: str
    where: str
    channel: str
    change: float
    std: float

    @property
    def relative(self) -> bool:
        return self.parameter.endswith("_ej")

    @property
    def text(self) -> str:
        if self.relative:
            name = self.parameter.removesuffix("_ej")
            return f"{name} EJ {self.change:+.1%} (+-{self.std:.1%})"
        return (f"the torque the twin lacks at rest differs by {self.change:+.3f} N m "
                f"(+-{self.std:.3f}) between the poses (friction the spec lacks, the masses or "
                f"the drive's gain)")


class ResidualModel:
    """Each residual's expected value, ``offset + slope * x`` (see the module).

    Attributes
    ----------
    offset, slope : ndarray, shape (4,)
        Per residual (alpha sectors, C1, C3 1/m, torque N m), ``slope`` per unit of its
        regressor.
    slope_std : ndarray, shape (4,)
        Standard errors of the fitted slopes (NaN where no slope was fitted).
    spread : ndarray, shape (4,)
        The range of each regressor over the frames fitted on.
    fitted : bool
    """

    def __init__(self) -> None:
        self.offset = np.zeros(4)
        self.slope = np.zeros(4)
        self.slope_std = np.full(4, np.nan)
        self.spread = np.zeros(4)
        self.fitted = False

    def expected(self, x: np.ndarray) -> np.ndarray:
        """The residuals expected at regressors ``x``."""
        return self.offset + self.slope * x

    def fit(self, residuals: np.ndarray, x: np.ndarray, quiet: np.ndarray) -> None:
        """Least squares on the ``quiet`` rows of ``residuals`` (n, 4) against ``x`` (n, 4);
        a channel whose regressor spans less than :data:`MIN_SPREAD` gets an offset only (the
        median)."""
        self.fitted = True
        if quiet.sum() < 10:
            quiet = np.ones(len(residuals), bool)
        r, X = residuals[quiet], x[quiet]
        self.spread = np.ptp(X, axis=0)
        for j in range(4):
            xj, rj = X[:, j], r[:, j]
            if self.spread[j] < MIN_SPREAD[j]:
                self.offset[j], self.slope[j] = float(np.median(rj)), 0.0
                continue
            A = np.column_stack([np.ones_like(xj), xj])
            (b, s), *_ = np.linalg.lstsq(A, rj, rcond=None)
            self.offset[j], self.slope[j] = float(b), float(s)
            scores = np.zeros((len(residuals), 2))
            scores[quiet] = A * (rj - b - s * xj)[:, None]
            self.slope_std[j] = float(math.sqrt(_sandwich(A, scores)[1, 1]))

    def shift(self, j: int, delta: float) -> None:
        """Re-baseline residual ``j`` by a constant ``delta`` (its unit)."""
        self.offset[j] += delta

    def rescale(self, j: int, ej_factor: float, response: float = 1.0) -> None:
        """Re-baseline gauge ``j`` for its link's EJ multiplied by ``ej_factor``: the rig's
        curvature, (1 + slope / response) times the twin's (``response``: the share of a gauge
        error its residual keeps, the rest absorbed by the twin's filter), is divided by it at
        every pose."""
        true = self.slope[j] / response
        self.slope[j] = response * ((1.0 + true) / ej_factor - 1.0)


def _sandwich(A: np.ndarray, scores: np.ndarray, lags: int = HAC_LAGS) -> np.ndarray:
    """The least-squares coefficients' covariance (A^T A)^-1 S (A^T A)^-1 with S the
    Newey-West (1987) long-run covariance of the ``scores`` (rows in time order, each frame's
    regressor row times its residual, zero on frames not fitted): the residuals' correlation
    over up to ``lags`` frames counted, with Bartlett weights 1 - k / (lags + 1).

    The quiet residuals are neither independent nor correlated alike from run to run: on the
    issue's rig the old count of one independent sample per 8 frames made the crank's EJ
    change +-2.2 %, while six runs of the same rig with other noise scattered by 0.18 % (the
    follower's: +-1.25 % stated, 0.34 % scattered); this estimate gives 0.2 % and 0.4 %."""
    n = len(scores)
    size = 1 << (2 * n - 1).bit_length()
    spectra = np.fft.rfft(scores, size, axis=0)
    weights = np.zeros(n)
    k = np.arange(min(lags, n - 1) + 1)
    weights[k] = 1.0 - k / (lags + 1.0)
    S = np.empty((2, 2))
    for a in range(2):
        for c in range(2):
            # sum_t scores[t + k, a] * scores[t, c] for every lag k >= 0 (and k <= 0 below).
            ahead = np.fft.irfft(spectra[:, a] * np.conj(spectra[:, c]), size)
            S[a, c] = weights @ ahead[:n] + weights[1:] @ ahead[size - n + 1:][::-1]
    inverse = np.linalg.inv(A.T @ A)
    return inverse @ S @ inverse


def mismatches(model: ResidualModel, tolerance: float, torque_nm: float,
               gauge_response: np.ndarray = np.ones(2)) -> list[Mismatch]:
    """What the fitted model says the spec has wrong, beyond :data:`SIGNIFICANCE` standard
    errors: a link's EJ off by more than ``tolerance`` (relative), the largest first, then the
    rest torque if it differs between the poses by more than ``torque_nm``.

    A gauge's residual ``s * kappa_twin`` is the share ``gauge_response`` of its curvature
    error that the twin's filter leaves in it
    (:meth:`~twin.lockstep.observer.LockstepTwin.gauge_response`: C1 0.27, C3 1.16): the rig's
    curvature is (1 + s / response) times the twin's, its EJ 1 / (1 + s / response) times; its
    standard error is the slope's (:func:`_sandwich`) with the twin's own reading of a rig
    equal to its spec (:data:`MODEL_FORM_EJ`) in quadrature.  The torque disturbance at rest is the torque the
    twin lacks, which a mass, a drive's gain or a friction the spec lacks changes from one pose
    to the other; on the lockstep reference the pose and the direction it was reached from go
    together, so these are not told apart here (``twin commission`` does), and the report gives
    the difference in N m.
    """
    out = []
    for parameter, where, j in (("crank_ej", "crank", 1), ("follower_ej", "follower", 2)):
        response = gauge_response[j - 1]
        s, std = model.slope[j] / response, model.slope_std[j] / abs(response)
        if not math.isfinite(std) or s <= -1.0:
            continue
        change = 1.0 / (1.0 + s) - 1.0
        change_std = math.hypot(std / (1.0 + s) ** 2, MODEL_FORM_EJ[parameter])
        if abs(change) >= tolerance and abs(change) >= SIGNIFICANCE * change_std:
            out.append(Mismatch(parameter, where, RESIDUALS[j], float(change),
                                float(change_std)))
    out.sort(key=lambda m: -abs(m.change))
    s, std = model.slope[3], model.slope_std[3]
    difference = float(s * model.spread[3])
    if math.isfinite(std) and abs(difference) >= torque_nm and abs(s) >= SIGNIFICANCE * std:
        out.append(Mismatch("rest_torque", "drive", "torque", difference,
                            float(std * model.spread[3])))
    return out
