"""The calibration's model-form error measured on rigs of known truth, and checked on others.

Each result is one commissioned rig (:func:`validation.fault_campaign.model_error_task`, or a
campaign rig's ``calibration``): per parameter its estimate, truth and statistical standard
deviation.  :func:`model_form_table` fits, per parameter, the form of
:class:`twin.calibration.model_error.ModelForm`,

    error_i ~ N(0, std_statistical_i^2 + s_model(Tc_i)^2),
    s_model(Tc) = constant + growth * (Tc / COULOMB_REFERENCE_NM) ** exponent,

by maximum likelihood (``constant``, ``growth`` >= 0; Tc the rig's *estimated* Coulomb friction,
the number a lab has), the exponent among :data:`EXPONENTS` -- or none, a constant alone -- by
Akaike's criterion.  :func:`coverage` says on which rigs the truth lies within 2 reported s.d.
for given forms: on rigs other than those the forms were measured on, that is the check.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
from scipy.optimize import minimize

from twin.calibration.model_error import COULOMB_PATH, ModelForm

EXPONENTS = (1.0, 2.0, 4.0, 8.0)
"""The growths with the Coulomb friction tried: linear (the ringing's amplitude), quadratic (its
energy), and steeper (a regime that sets in near the top of the spread)."""
WITHIN_STD = 2.0


def errors_of(results: Sequence[Mapping], path: str) -> tuple[np.ndarray, np.ndarray,
                                                             np.ndarray]:
    """Over the rigs where ``path`` was fitted: its error and statistical s.d. (relative to the
    truth and to the estimate for a number with a scale of its own, in its unit for the
    friction) and the rig's estimated Coulomb friction (N m)."""
    relative = not path.startswith("motor.")
    rows = []
    for r in results:
        entries = {e["path"]: e for e in r["calibration"]}
        e = entries.get(path)
        if e is None or not e["fitted"]:
            continue
        error = (e["estimate"] - e["truth"]) / (e["truth"] if relative else 1.0)
        std = e["std_statistical"] / (abs(e["estimate"]) if relative else 1.0)
        rows.append((error, std, entries[COULOMB_PATH]["estimate"]))
    error, std, coulomb = (np.array(c, dtype=float) for c in zip(*rows)) if rows else (
        np.zeros(0), np.zeros(0), np.zeros(0))
    return error, std, coulomb


def _negative_log_likelihood(form: ModelForm, error: np.ndarray, std: np.ndarray,
                             coulomb: np.ndarray) -> float:
    variance = std ** 2 + np.array([form.size(c) for c in coulomb]) ** 2
    return 0.5 * float(np.sum(np.log(variance) + error ** 2 / variance))


def fit_form(kind: str, error: np.ndarray, std: np.ndarray, coulomb: np.ndarray
             ) -> tuple[ModelForm, float]:
    """The maximum-likelihood :class:`ModelForm` of these errors (see the module) and its
    Akaike criterion (2 n.l.l. + 2 k)."""
    scale = float(np.sqrt(np.mean(error ** 2 + std ** 2))) or 1.0
    best: tuple[float, ModelForm] | None = None
    for exponent in (None,) + EXPONENTS:
        def form_of(theta: np.ndarray, exponent=exponent) -> ModelForm:
            a, k = np.abs(theta) * scale
            return (ModelForm(kind, float(a)) if exponent is None
                    else ModelForm(kind, float(a), float(k), exponent))
        for start in ((1.0, 0.0), (0.0, 1.0), (0.5, 0.5)):
            found = minimize(lambda t: _negative_log_likelihood(form_of(t), error, std, coulomb),
                             np.array(start), method="Nelder-Mead",
                             options={"xatol": 1e-7, "fatol": 1e-10, "maxiter": 4000})
            criterion = 2.0 * found.fun + 2.0 * (1 if exponent is None else 2)
            if best is None or criterion < best[0] - 1e-9:
                best = (criterion, form_of(found.x))
    assert best is not None
    return best[1], best[0]


def model_form_table(results: Sequence[Mapping]) -> dict[str, dict]:
    """Per fitted parameter, the figures of its errors over ``results`` and its fitted
    :class:`ModelForm` (``constant``, ``growth``, ``exponent``; ``exponent`` None: a constant
    alone)."""
    paths = sorted({e["path"] for r in results for e in r["calibration"] if e["fitted"]})
    out = {}
    for path in paths:
        kind = "absolute" if path.startswith("motor.") else "relative"
        error, std, coulomb = errors_of(results, path)
        form, criterion = fit_form(kind, error, std, coulomb)
        out[path] = {"kind": kind, "n": int(error.size),
                     "error_rms": float(np.sqrt(np.mean(error ** 2))),
                     "error_mean": float(np.mean(error)),
                     "statistical_rms": float(np.sqrt(np.mean(std ** 2))),
                     "coulomb_nm_range": [float(coulomb.min()), float(coulomb.max())],
                     "constant": form.constant, "growth": form.growth,
                     "exponent": form.exponent if form.growth > 0.0 else None,
                     "akaike": criterion}
    return out


def forms_of(table: Mapping[str, Mapping]) -> dict[str, ModelForm]:
    """The :class:`ModelForm` of each row of :func:`model_form_table`."""
    return {path: ModelForm(row["kind"], row["constant"], row["growth"],
                            row["exponent"] if row["exponent"] is not None else 1.0)
            for path, row in table.items()}


def coverage(results: Sequence[Mapping], forms: Mapping[str, ModelForm]) -> dict[str, dict]:
    """Per fitted parameter: on how many of ``results`` the truth lies within 2 s.d. reported
    with ``forms`` (the statistical s.d. and the model-form one in quadrature), the largest
    error in those s.d., and the rigs beyond 2."""
    out: dict[str, dict] = {}
    for r in results:
        entries = {e["path"]: e for e in r["calibration"]}
        coulomb_nm = entries[COULOMB_PATH]["estimate"]
        for e in r["calibration"]:
            if not e["fitted"]:
                continue
            form = forms.get(e["path"], ModelForm("absolute", 0.0))
            size = form.size(coulomb_nm) * (abs(e["estimate"]) if form.kind == "relative"
                                            else 1.0)
            z = (e["estimate"] - e["truth"]) / math.hypot(e["std_statistical"], size)
            row = out.setdefault(e["name"], {"within_2_std": 0, "of": 0, "largest": 0.0,
                                             "beyond": []})
            row["of"] += 1
            row["within_2_std"] += abs(z) <= WITHIN_STD
            row["largest"] = max(row["largest"], abs(z))
            if abs(z) > WITHIN_STD:
                row["beyond"].append({"rig": r["index"], "seed": r.get("seed"),
                                      "error_in_std": z})
    return out


def leave_one_out(results: Sequence[Mapping]) -> dict[str, dict]:
    """:func:`coverage` of each rig with the forms measured on the *other* rigs: what a rig
    whose truth the table never saw would be told."""
    out: dict[str, dict] = {}
    for i, result in enumerate(results):
        forms = forms_of(model_form_table(list(results[:i]) + list(results[i + 1:])))
        for name, row in coverage([result], forms).items():
            entry = out.setdefault(name, {"within_2_std": 0, "of": 0, "largest": 0.0,
                                          "beyond": []})
            entry["of"] += row["of"]
            entry["within_2_std"] += row["within_2_std"]
            entry["largest"] = max(entry["largest"], row["largest"])
            entry["beyond"] += row["beyond"]
    return out
