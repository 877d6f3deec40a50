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
* d again: the drive friction the spec lacks or mis-states, ``-(dTc tanh(w / w_s) + db w)`` at
  the twin's crank rate w (``model_builder/friction.py``'s law at the spec's smoothing w_s):
  two more regressors, ``tanh(w / w_s)`` and ``w`` (rad/s), low-passed over
  :data:`FRICTION_LOWPASS_S`.

``expected = offset + slope * x`` (plus ``friction @ (tanh(w / w_s), w)`` for d), fitted by
least squares on the first seconds of a run (``[monitor] mismatch_s``: the lockstep reference
moves up and down and visits 45 deg and 0 deg by then): the angle and the gauges on the quiet
frames (no torque jump for :data:`QUIET_AFTER_S`), d on every frame (friction shows while the
crank moves).  The slopes *are* the mismatch: a gauge's curvature ratio is the link's EJ ratio
(the static bending moment is the load's), d's slope the difference of the torque the twin
lacks at its rest poses, and d's friction coefficients the friction's error.  A friction and a
drive's gain are told apart by what they follow: friction the sign and size of the crank's
rate, the same at either pose; a gain the applied torque, which changes sign within a move
(the drive accelerates, then brakes, while the rate keeps its sign) and holds the links at rest.
:func:`mismatches` turns them into parameters, each with its standard error; those beyond
``mismatch_tolerance`` (friction: half the torque threshold) make the one ``model-mismatch``
event of a run.  Afterwards the friction is part of every later frame's expected d: the same
friction at every move raises nothing, while a gain changed later leaves its share of the
applied torque in d, at rest as in a move.  After a fault the model is re-baselined on the
channel it changed (:meth:`ResidualModel.shift`, :meth:`ResidualModel.rescale`), so the
detectors stay armed on it.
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
FRICTION_LOWPASS_S = 0.02
"""Time constant of the friction regressors' low-pass (s): the observer's torque disturbance
follows a friction switching at a move's start within ~20 ms (rig 7 of the campaign, Coulomb
0.05 N m: d at -0.05 N m 20-40 ms after the rate turns), faster than :data:`LOWPASS_S`."""
MIN_SPREAD = (0.05, 1e-3, 5e-4, 0.05)
"""Least spread of each regressor over the fit's frames for a slope to be fitted (holding
torque N m, C1, C3 1/m, holding torque N m): below it, one pose was seen and only an offset is
learned."""
MIN_FRICTION_SPREAD = 1.0
"""Least spread of the low-passed ``tanh(w / w_s)`` over the fit's frames for the friction to
be fitted: moves of both signs (each reaches about +-1)."""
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
MODEL_FORM_FRICTION = (0.0, 3.7e-3)
"""The twin's own error in reading the drive friction's two coefficients from ``d`` over the
first seconds (Coulomb N m, viscous N m s/rad), carried as a standard deviation in quadrature
with the noise's: on the campaign's 20 rigs (seed 21, their nominal runs' first 2.8 s) the
Coulomb friction read within 2.4e-3 N m of the truth, within 1.1 of its standard errors (none
carried); the viscous coefficient scattered by 3.9e-3 rms (-7.5e-3 to +6.4e-3, both signs; the
truth 0-4.8e-4), 3.7e-3 beyond its standard errors: on two moves of one speed profile it trades
against the rest-torque slope and the links' dynamics.  So a viscous error is named only beyond
~1.1e-2 N m s/rad, twenty times the drawn spread; its fitted value still enters the expected
``d``."""
HAC_LAGS = 50
"""Lags (frames) over which the slopes' standard errors count the residuals' correlation
(Newey-West, Bartlett weights): twice the regressors' low-pass (:data:`LOWPASS_S`, 25 frames at
2 ms), beyond which the quiet residuals' autocorrelation is below 0.1 (measured on the issue's
rig: -0.6 at one frame, the encoder's and ADCs' quantisation, +-0.1 from 8 frames on)."""


class Regressors:
    """The low-passed quantities each residual's expected value is linear in (see the module):
    holding torque (N m), the twin's C1 and C3 (1/m), holding torque again, then the friction's
    ``tanh(w / w_s)`` and ``w`` (rad/s) at the twin's crank rate w.

    Parameters
    ----------
    tick_s : float
        T, the frame period (s).
    smoothing_rad_per_s : float
        w_s, the spec's friction smoothing (``[motor] friction_smoothing_rad_per_s``).
    """

    def __init__(self, tick_s: float, smoothing_rad_per_s: float = 0.2) -> None:
        self.tick_s = tick_s
        self.smoothing_rad_per_s = smoothing_rad_per_s
        self.decay = (math.exp(-tick_s / LOWPASS_S),) * 4 + (
            math.exp(-tick_s / FRICTION_LOWPASS_S),) * 2
        self.x = np.full(6, np.nan)
        self._alpha_rad = math.nan

    def update(self, applied_torque_nm: float, twin_c1: float, twin_c3: float,
               twin_alpha_rad: float = math.nan, n_ticks: int = 1) -> np.ndarray:
        """This frame's regressors (``n_ticks`` ticks after the last frame seen; the crank rate
        from the twin's crank angle then and now, zero on the first frame), a new array (the
        filter runs on floats: numpy operations a frame cost more than the rest of the
        update)."""
        rate = (twin_alpha_rad - self._alpha_rad) / (n_ticks * self.tick_s)
        self._alpha_rad = twin_alpha_rad
        if rate != rate:                                   # NaN: the first frame
            rate = 0.0
        now = (applied_torque_nm, twin_c1, twin_c3, applied_torque_nm,
               math.tanh(rate / self.smoothing_rad_per_s), rate)
        last = self.x.tolist()
        if last[0] == last[0]:                             # not the first frame
            decay = self.decay if n_ticks == 1 else [d ** n_ticks for d in self.decay]
            now = [d * x + (1.0 - d) * y for d, x, y in zip(decay, last, now)]
        self.x = np.array(now)
        return self.x.copy()


PATHS = {"crank_ej": "links.crank.flexural_stiffness_nm2",
         "follower_ej": "links.follower.flexural_stiffness_nm2",
         "coulomb_friction": "motor.coulomb_friction_nm",
         "viscous_friction": "motor.viscous_friction_nm_s_per_rad"}
"""The spec's field each mismatch points to (``twin calibrate`` fits them)."""
UNITS = {"coulomb_friction": "N m", "viscous_friction": "N m s/rad"}


@dataclass(frozen=True)
class Mismatch:
    """One thing the reference model says the twin's spec has wrong.

    Attributes
    ----------
    parameter : str
        ``crank_ej``, ``follower_ej`` (relative changes), ``coulomb_friction`` (N m),
        ``viscous_friction`` (N m s/rad) or ``rest_torque`` (N m).
    where : str
        The part: ``crank``, ``follower``, ``drive``.
    channel : str
        The residual that shows it.
    change : float
        A link's EJ: the rig's over the twin's, minus one (e.g. -0.043: the rig's follower EJ
        4.3 % below the twin's); a friction: the rig's minus the spec's (its unit); the rest
        torque: how much more torque the twin lacks at one rest pose than at the other (N m).
    std : float
        Its standard error.
    spec_value : float
        The spec's value of a friction (NaN for the others).
    """

    parameter: str
    where: str
    channel: str
    change: float
    std: float
    spec_value: float = math.nan

    @property
    def relative(self) -> bool:
        return self.parameter.endswith("_ej")

    @property
    def path(self) -> str | None:
        """The spec's field it points to (None for the rest torque, which several could
        explain)."""
        return PATHS.get(self.parameter)

    @property
    def key(self) -> str:
        """Its key in the event's ``estimate``."""
        if self.relative:
            return f"{self.parameter}_change"
        if self.parameter in UNITS:
            return self.path.removeprefix("motor.") + "_change"
        return f"{self.parameter}_nm"

    @property
    def text(self) -> str:
        if self.relative:
            name = self.parameter.removesuffix("_ej")
            return f"{name} EJ {self.change:+.1%} (+-{self.std:.1%})"
        if self.parameter in UNITS:
            unit = UNITS[self.parameter]
            return (f"{self.path} {self.change:+.3g} {unit} (+-{self.std:.2g}) against the "
                    f"spec's {self.spec_value:.3g}: the rig's drive friction about "
                    f"{self.spec_value + self.change:.3g} {unit}")
        return (f"the torque the twin lacks at rest differs by {self.change:+.3f} N m "
                f"(+-{self.std:.3f}) between the poses (the masses or the drive's gain)")


class ResidualModel:
    """Each residual's expected value, ``offset + slope * x`` and, for d, the friction's
    ``friction @ x[4:6]`` (see the module).

    Attributes
    ----------
    offset, slope : ndarray, shape (4,)
        Per residual (alpha sectors, C1, C3 1/m, torque N m), ``slope`` per unit of its
        regressor.
    slope_std : ndarray, shape (4,)
        Standard errors of the fitted slopes (NaN where no slope was fitted).
    spread : ndarray, shape (4,)
        The range of each regressor over the quiet frames fitted on.
    friction, friction_std : ndarray, shape (2,)
        d per unit of ``tanh(w / w_s)`` (N m: minus the Coulomb friction's error) and per rad/s
        of crank rate (N m s/rad: minus the viscous friction's error), and their standard
        errors (NaN where not fitted).
    peak_rate_rad_per_s : float
        The largest low-passed crank rate over the frames fitted on.
    fitted : bool
    """

    def __init__(self) -> None:
        self.offset = np.zeros(4)
        self.slope = np.zeros(4)
        self.slope_std = np.full(4, np.nan)
        self.spread = np.zeros(4)
        self.friction = np.zeros(2)
        self.friction_std = np.full(2, np.nan)
        self.peak_rate_rad_per_s = 0.0
        self.fitted = False

    def expected(self, x: np.ndarray) -> np.ndarray:
        """The residuals expected at regressors ``x`` (shape (6,), :class:`Regressors`)."""
        out = self.offset + self.slope * x[:4]
        out[3] += self.friction[0] * x[4] + self.friction[1] * x[5]
        return out

    def fit(self, residuals: np.ndarray, x: np.ndarray, quiet: np.ndarray) -> None:
        """Least squares of ``residuals`` (n, 4) against ``x`` (n, 6): the angle and the gauges
        on the ``quiet`` rows, d on every row with the friction's regressors when both signs
        of motion were seen (:data:`MIN_FRICTION_SPREAD`).  A channel whose regressor spans
        less than :data:`MIN_SPREAD` over the quiet rows gets no slope (an offset only: the
        median)."""
        self.fitted = True
        if quiet.sum() < 10:
            quiet = np.ones(len(residuals), bool)
        self.spread = np.ptp(x[quiet, :4], axis=0)
        for j in range(3):
            self._fit_channel(j, residuals, x[:, j:j + 1], quiet)
        moving = np.ptp(x[:, 4]) >= MIN_FRICTION_SPREAD
        columns = [3] if self.spread[3] >= MIN_SPREAD[3] else []
        if moving:
            self.peak_rate_rad_per_s = float(np.max(np.abs(x[:, 5])))
            coef, std = _least_squares(residuals[:, 3], x[:, columns + [4, 5]],
                                       np.ones(len(residuals), bool))
            self.offset[3] = coef[0]
            self.slope[3], self.slope_std[3] = ((coef[1], std[1]) if columns else (0.0, np.nan))
            self.friction, self.friction_std = coef[-2:], std[-2:]
        else:
            self._fit_channel(3, residuals, x[:, 3:4], quiet)

    def _fit_channel(self, j: int, residuals: np.ndarray, xj: np.ndarray, rows: np.ndarray
                     ) -> None:
        """Residual ``j`` on its one regressor ``xj`` (n, 1) over ``rows``."""
        if self.spread[j] < MIN_SPREAD[j]:
            self.offset[j], self.slope[j] = float(np.median(residuals[rows, j])), 0.0
            return
        coef, std = _least_squares(residuals[:, j], xj, rows)
        self.offset[j], self.slope[j], self.slope_std[j] = coef[0], coef[1], std[1]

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


def _least_squares(r: np.ndarray, x: np.ndarray, rows: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """``r`` on a constant and the columns of ``x`` (n, k) over ``rows`` (bool, n): the
    coefficients (k + 1,) and their standard errors (:func:`_sandwich`)."""
    A = np.column_stack([np.ones(int(rows.sum())), x[rows]])
    coef, *_ = np.linalg.lstsq(A, r[rows], rcond=None)
    scores = np.zeros((len(r), A.shape[1]))
    scores[rows] = A * (r[rows] - A @ coef)[:, None]
    return coef.astype(float), np.sqrt(np.diag(_sandwich(A, scores)))


def _sandwich(A: np.ndarray, scores: np.ndarray, lags: int = HAC_LAGS) -> np.ndarray:
    """The least-squares coefficients' covariance (A^T A)^-1 S (A^T A)^-1 with S the
    Newey-West (1987) long-run covariance of the ``scores`` (rows in time order, each frame's
    regressor row times its residual, zero on frames not fitted): the residuals' correlation
    over up to ``lags`` frames counted, with Bartlett weights 1 - k / (lags + 1).

    The quiet residuals are neither independent nor correlated alike from run to run: on the
    issue's rig the old count of one independent sample per 8 frames made the crank's EJ
    change +-2.2 %, while six runs of the same rig with other noise scattered by 0.18 % (the
    follower's: +-1.25 % stated, 0.34 % scattered); this estimate gives 0.2 % and 0.4 %."""
    n, k = scores.shape
    size = 1 << (2 * n - 1).bit_length()
    spectra = np.fft.rfft(scores, size, axis=0)
    weights = np.zeros(n)
    lag = np.arange(min(lags, n - 1) + 1)
    weights[lag] = 1.0 - lag / (lags + 1.0)
    S = np.empty((k, k))
    for a in range(k):
        for c in range(k):
            # sum_t scores[t + k, a] * scores[t, c] for every lag k >= 0 (and k <= 0 below).
            ahead = np.fft.irfft(spectra[:, a] * np.conj(spectra[:, c]), size)
            S[a, c] = weights @ ahead[:n] + weights[1:] @ ahead[size - n + 1:][::-1]
    inverse = np.linalg.inv(A.T @ A)
    return inverse @ S @ inverse


def mismatches(model: ResidualModel, tolerance: float, torque_nm: float,
               gauge_response: np.ndarray = np.ones(2),
               spec_friction: tuple[float, float] = (0.0, 0.0)) -> list[Mismatch]:
    """What the fitted model says the spec has wrong, beyond :data:`SIGNIFICANCE` standard
    errors: a link's EJ off by more than ``tolerance`` (relative), the largest first; then the
    drive's friction, where the torque its error makes (the Coulomb term, the viscous one at
    the window's fastest rate) is half ``torque_nm`` or more; then the rest torque if it
    differs between the poses by more than ``torque_nm``.

    A gauge's residual ``s * kappa_twin`` is the share ``gauge_response`` of its curvature
    error that the twin's filter leaves in it
    (:meth:`~twin.lockstep.observer.LockstepTwin.gauge_response`: C1 0.27, C3 1.16): the rig's
    curvature is (1 + s / response) times the twin's, its EJ 1 / (1 + s / response) times; its
    standard error is the slope's (:func:`_sandwich`) with the twin's own reading of a rig
    equal to its spec (:data:`MODEL_FORM_EJ`) in quadrature.  The friction's coefficients are
    minus its errors, their standard errors with :data:`MODEL_FORM_FRICTION` in quadrature
    (d is the torque the shaft gets beyond the DAC's: a rig with more friction than
    ``spec_friction``, (Coulomb N m, viscous N m s/rad), gives less).  The
    torque the twin lacks at rest, beyond the friction, is what a mass or a drive's gain
    changes from one pose to the other: not told apart here (``twin commission`` does), the
    report gives the difference in N m.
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
    for k, (parameter, scale) in enumerate((("coulomb_friction", 1.0),
                                            ("viscous_friction", model.peak_rate_rad_per_s))):
        change = -float(model.friction[k])
        std = math.hypot(float(model.friction_std[k]), MODEL_FORM_FRICTION[k])
        if (math.isfinite(std) and abs(change) * scale >= 0.5 * torque_nm
                and abs(change) >= SIGNIFICANCE * std):
            out.append(Mismatch(parameter, "drive", "torque", change, std,
                                float(spec_friction[k])))
    s, std = model.slope[3], model.slope_std[3]
    difference = float(s * model.spread[3])
    if math.isfinite(std) and abs(difference) >= torque_nm and abs(s) >= SIGNIFICANCE * std:
        out.append(Mismatch("rest_torque", "drive", "torque", difference,
                            float(std * model.spread[3])))
    return out
