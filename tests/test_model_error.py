"""The calibration's model-form error (twin/calibration/model_error.py, validation/model_form.py).

* the reported s.d. of every parameter is its statistical s.d. and its model-form s.d. in
  quadrature, the model-form one taken at the calibration's *own* Coulomb friction, for a
  hand-made fit (a linear problem whose statistical s.d. is known);
* a model-form term grows with the Coulomb friction as modelled (``constant + growth (Tc /
  0.05)^n``), never below its constant, and where the carried table has a growth, it grows;
* the maximum-likelihood fit of the form recovers a known growth from synthetic errors drawn
  from it, and a constant alone where the errors do not depend on the friction;
* the coverage count: a truth within 2 reported s.d. or not, on hand-made results;
* the report says when the rig's Coulomb friction lies beyond the range the terms were measured
  on (their growth extrapolated).
"""

from __future__ import annotations

import math
import tomllib
from types import SimpleNamespace

import numpy as np
import pytest

from model_builder.spec import DEFAULT_SPEC_PATH
from twin.calibration.fit import FitResult
from twin.calibration.identifiability import assess
from twin.calibration.model_error import (COULOMB_PATH, COULOMB_REFERENCE_NM,
                                          MEASURED_COULOMB_NM, MEASURED_ON, MODEL_FORM,
                                          ModelForm, model_form_std, with_model_error)
from twin.calibration.parameters import DEFAULT_PARAMETERS, fit_parameters
from twin.calibration.report import estimates, model_form_note
from validation.model_form import coverage, fit_form

DOCUMENT = tomllib.loads(DEFAULT_SPEC_PATH.read_text(encoding="utf-8"))
PARAMETERS = fit_parameters(DOCUMENT, DEFAULT_PARAMETERS)


def _hand_made_fit(x: np.ndarray, noise: float = 1.0) -> tuple[SimpleNamespace, FitResult]:
    """A fit of the default parameters on a linear problem: residuals of noise ``noise`` over 12
    segments, a Jacobian with independent columns (its statistical s.d. are those of
    ``assess``), the estimate at ``x``."""
    rng = np.random.default_rng(5)
    p = len(PARAMETERS)
    J = rng.normal(size=(600, p))
    r = noise * rng.normal(size=600)
    segments = np.repeat(np.arange(12), 50)
    names = tuple(q.name for q in PARAMETERS)
    after = assess(J, r, segments, names)
    fitted = np.array([q.path in MODEL_FORM for q in PARAMETERS])
    result = FitResult(x, fitted, r, r, after, after, "completed", "", 1, 0.0)
    return SimpleNamespace(parameters=PARAMETERS), result


@pytest.mark.parametrize("coulomb_nm", [0.005, 0.03, 0.05])
def test_reported_std_is_statistical_and_model_form_at_the_fits_own_coulomb(coulomb_nm):
    # The docs' rule (docs/calibration.md): std = hypot(std_statistical, std_model_form), the
    # model-form part at the Coulomb friction this calibration found -- not the spec's.
    coulomb = next(q for q in PARAMETERS if q.path == COULOMB_PATH)
    x = np.full(len(PARAMETERS), 0.01)
    x[PARAMETERS.index(coulomb)] = coulomb.x_of(coulomb_nm)
    problem, result = _hand_made_fit(x)
    rows = {row["path"]: row for row in estimates(problem, result)}
    assert rows[COULOMB_PATH]["estimate"] == pytest.approx(coulomb_nm, rel=1e-12)
    for q in PARAMETERS:
        row = rows[q.path]
        if q.path not in MODEL_FORM:
            continue
        model = model_form_std(q.path, row["estimate"], coulomb_nm)
        assert row["std_model_form"] == pytest.approx(model, rel=1e-12, abs=1e-300)
        assert row["std"] == pytest.approx(math.hypot(row["std_statistical"], model), rel=1e-12)
        assert row["std"] >= row["std_statistical"]
        # The statistical part is the linear problem's own: it does not know the friction.
        assert math.isfinite(row["std_statistical"]) and row["std_statistical"] > 0.0


def test_model_form_grows_with_coulomb_as_modelled():
    form = ModelForm("relative", 0.01, 0.05, 4.0)
    frictions = np.linspace(0.0, 0.06, 25)
    sizes = np.array([form.size(c) for c in frictions])
    assert sizes[0] == pytest.approx(0.01)
    assert form.size(COULOMB_REFERENCE_NM) == pytest.approx(0.06)
    assert form.size(0.025) == pytest.approx(0.01 + 0.05 / 16)
    assert np.all(np.diff(sizes) > 0.0)
    # a negative friction (a fit that ran to its bound's other side) is no friction
    assert form.size(-0.01) == pytest.approx(0.01)
    # relative forms scale with the value, absolute ones do not
    for path, carried in MODEL_FORM.items():
        low, high = model_form_std(path, 2.0, 0.005), model_form_std(path, 2.0, 0.05)
        assert high >= low >= 0.0
        if carried.growth > 0.0:
            assert high > low
        if carried.kind == "relative":
            assert model_form_std(path, 4.0, 0.05) == pytest.approx(2.0 * high)
        else:
            assert model_form_std(path, 4.0, 0.05) == pytest.approx(high)
        assert with_model_error(path, 2.0, 0.0, 0.05) == pytest.approx(high)


def _synthetic(form: ModelForm, n: int, seed: int) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    coulomb = rng.uniform(0.005, 0.05, n)
    std = rng.uniform(0.5, 1.5, n)
    model = np.array([form.size(c) for c in coulomb])
    return rng.normal(0.0, np.hypot(std, model)), std, coulomb


def test_fit_form_recovers_a_known_growth():
    # 2000 rigs drawn from a known form.  Over 20 other seeds the fit gave s_model(0.05 N m)
    # 3.38 +- 0.12 (truth 3.4), s_model(0.03) 0.775 +- 0.031 (0.789), the constant 0.387 +-
    # 0.038 (0.4) and the exponent 4 every time: the tolerances are 3-4 of those spreads.
    truth = ModelForm("absolute", 0.4, 3.0, 4.0)
    error, std, coulomb = _synthetic(truth, 2000, 21)
    form, _ = fit_form("absolute", error, std, coulomb)
    assert form.exponent == 4.0
    assert form.size(0.05) == pytest.approx(truth.size(0.05), rel=0.12)
    assert form.size(0.03) == pytest.approx(truth.size(0.03), rel=0.15)
    assert form.constant == pytest.approx(truth.constant, abs=0.15)


def test_fit_form_keeps_a_constant_where_the_friction_does_not_matter():
    # Over 20 other seeds: the constant 0.984 +- 0.032, and what a growth the criterion kept
    # added across the spread 0.02 on average, 0.22 at most, against the constant's 1.
    truth = ModelForm("absolute", 1.0)
    error, std, coulomb = _synthetic(truth, 2000, 22)
    form, _ = fit_form("absolute", error, std, coulomb)
    assert form.constant == pytest.approx(1.0, abs=0.12)
    assert form.size(0.05) - form.size(0.005) < 0.35


def test_coverage_counts_the_truth_within_two_reported_std():
    def rig(index, coulomb_estimate, estimate):
        return {"index": index, "calibration": [
            {"name": "coulomb", "path": COULOMB_PATH, "fitted": True, "truth": 0.03,
             "estimate": coulomb_estimate, "std_statistical": 1e-4},
            {"name": "crank_ej", "path": "links.crank.flexural_stiffness_nm2", "fitted": True,
             "truth": 20.0, "estimate": estimate, "std_statistical": 0.02}]}
    forms = {COULOMB_PATH: ModelForm("absolute", 0.0, 1e-4, 2.0),
             "links.crank.flexural_stiffness_nm2": ModelForm("relative", 0.001)}
    # rig 0: crank EJ 0.03 off, reported s.d. hypot(0.02, 0.0201) = 0.0284 -> 1.06 s.d.;
    # Coulomb at the reference friction: hypot(1e-4, 1e-4 * (0.03/0.05)^2) = 1.06e-4.
    # rig 1: crank EJ 0.2 off (7 s.d.), Coulomb 4e-4 off (3.8 s.d.).
    out = coverage([rig(0, 0.03, 20.03), rig(1, 0.0304, 20.2)], forms)
    assert out["crank_ej"]["within_2_std"] == 1 and out["crank_ej"]["of"] == 2
    assert out["coulomb"]["within_2_std"] == 1
    assert [b["rig"] for b in out["crank_ej"]["beyond"]] == [1]
    z = 0.2 / math.hypot(0.02, 0.001 * 20.2)
    assert out["crank_ej"]["largest"] == pytest.approx(z)


def test_the_report_says_when_the_coulomb_friction_is_beyond_the_range_measured():
    lo, hi = MEASURED_COULOMB_NM
    inside, beyond = model_form_note(0.5 * (lo + hi)), model_form_note(2.0 * hi)
    assert inside["coulomb_within_measured_range"] and not beyond["coulomb_within_measured_range"]
    assert inside["measured_on"] == MEASURED_ON and beyond["coulomb_friction_nm"] == 2.0 * hi
