"""The fit's last stage: the friction from the crank angle alone (twin/calibration/angle_friction.py).

On linear problems of the calibration's shape (rows of the crank angle and of a gauge, the
default parameters, the friction seen by both channels), where the answer is known:

* a model error in the gauge's rows that the friction can absorb biases the whole fit's friction
  by many s.d.; refitted on the angle it is back within 3 of its reported s.d. of the truth;
* the reported s.d. is what the estimate does over noise draws (the held numbers estimated
  again each draw): the angle's own part alone is too small by the held numbers' part, the
  propagated one matches the draws' spread.
"""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from model_builder.spec import DEFAULT_SPEC_PATH
from twin.calibration.angle_friction import FRICTION_PATHS, refit_friction_on_angle
from twin.calibration.parameters import DEFAULT_PARAMETERS, fit_parameters

PARAMETERS = fit_parameters(tomllib.loads(DEFAULT_SPEC_PATH.read_text(encoding="utf-8")),
                            DEFAULT_PARAMETERS)
P = len(PARAMETERS)
FRICTION = np.array([p.path in FRICTION_PATHS for p in PARAMETERS])
FITTED = np.array([p.name != "coupler_ej" for p in PARAMETERS])
ROWS_PER_SEGMENT = 60
SEGMENTS = 12


def _problem(seed: int, held_like_friction: bool = False):
    """A linear problem: r(x) = J x - y; per segment 30 angle rows and 30 gauge rows; on the
    angle rows the friction's columns are large, and with ``held_like_friction`` two held
    numbers (crank EJ, mass B) act much like them there, as on the crank's rigid motion."""
    rng = np.random.default_rng(seed)
    n = SEGMENTS * ROWS_PER_SEGMENT
    channels = np.tile(np.repeat([0, 1], ROWS_PER_SEGMENT // 2), SEGMENTS)
    segments = np.repeat(np.arange(SEGMENTS), ROWS_PER_SEGMENT)
    J = rng.normal(size=(n, P))
    angle = channels == 0
    names = [p.name for p in PARAMETERS]
    for name in ("coulomb", "viscous"):
        J[angle, names.index(name)] *= 3.0
    for held, like in (("crank_ej", "viscous"), ("mass_b", "coulomb")) * held_like_friction:
        J[angle, names.index(held)] = 2.0 * J[angle, names.index(like)] + J[angle,
                                                                           names.index(held)]
    J[:, ~FITTED] = 0.0
    return J, segments, channels


def _whole_fit(J: np.ndarray, y: np.ndarray) -> np.ndarray:
    x = np.zeros(P)
    x[FITTED] = np.linalg.lstsq(J[:, FITTED], y, rcond=None)[0]
    return x


def _stage(J, y, x, segments, channels):
    return refit_friction_on_angle(
        PARAMETERS, x, FITTED, segments, channels, lambda point: J @ point - y,
        lambda point, columns: J * columns, (np.full(P, -1e3), np.full(P, 1e3)), 0)


def test_angle_refit_removes_what_a_gauge_lends_to_the_friction():
    J, segments, channels = _problem(1)
    rng = np.random.default_rng(2)
    truth = np.where(FITTED, rng.normal(0.0, 0.5, P), 0.0)
    viscous = [p.name for p in PARAMETERS].index("viscous")
    # the gauge's model error: a pattern the viscous friction's column can absorb
    model_error = np.where(channels == 1, 2.0 * J[:, viscous], 0.0)
    y = J @ truth + rng.normal(size=J.shape[0]) + model_error
    whole = _whole_fit(J, y)
    stage = _stage(J, y, whole, segments, channels)
    assert stage is not None
    std = stage.std_x[viscous]
    assert abs(whole[viscous] - truth[viscous]) > 10.0 * std
    assert abs(stage.x[viscous] - truth[viscous]) < 3.0 * std
    assert np.array_equal(stage.x[~FRICTION], whole[~FRICTION])


def test_reported_std_matches_the_spread_over_noise_draws():
    # 300 draws: the sample s.d. of a normal estimate has a relative standard error of
    # 1/sqrt(2 * 300) = 4 %; 15 % is nearly four of them.
    J, segments, channels = _problem(3, held_like_friction=True)
    truth = np.where(FITTED, 0.3, 0.0)
    rng = np.random.default_rng(4)
    estimates, reported, angle_only = [], [], []
    for _ in range(300):
        y = J @ truth + rng.normal(size=J.shape[0])
        stage = _stage(J, y, _whole_fit(J, y), segments, channels)
        estimates.append(stage.x[FRICTION])
        reported.append(stage.std_x[FRICTION])
        angle_only.append(stage.std_angle_x[FRICTION])
    spread = np.std(np.array(estimates), axis=0, ddof=1)
    assert np.mean(reported, axis=0) == pytest.approx(spread, rel=0.15)
    # without the held numbers' part the s.d. would be too small here
    assert np.all(np.mean(angle_only, axis=0) < 0.85 * spread)


def test_no_friction_fitted_no_stage():
    J, segments, channels = _problem(5)
    fitted = FITTED & ~FRICTION
    out = refit_friction_on_angle(PARAMETERS, np.zeros(P), fitted, segments, channels,
                                  lambda point: J @ point, lambda point, columns: J * columns,
                                  (np.full(P, -1e3), np.full(P, 1e3)), 0)
    assert out is None
