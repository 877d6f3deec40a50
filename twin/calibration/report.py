"""The calibration's report: each estimate with its uncertainty, correlations, what the logs do
not determine, the fit's residuals before and after (per channel, in its unit), as a JSON-ready
dict and as the command's human table."""

from __future__ import annotations

import math

import numpy as np

from twin.calibration.evaluate import CHANNEL_UNITS, CHANNELS, FitProblem, row_labels
from twin.calibration.fit import FitResult
from twin.calibration.logs import CalibrationData
from twin.calibration.model_error import (COULOMB_PATH, FIXED, MEASURED_COULOMB_NM, MEASURED_ON,
                                          NOT_OBSERVABLE, model_form_std, with_model_error)


def channel_rms(data: CalibrationData, r: np.ndarray) -> dict[str, float]:
    """RMS of measured minus twin per channel, in its unit (sectors, 1/m)."""
    _, channels = row_labels(data)
    return {name: float(np.sqrt(np.mean(r[channels == j] ** 2)) * data.noise[j])
            for j, name in enumerate(CHANNELS)}


def segment_rms(data: CalibrationData, r: np.ndarray) -> list[dict[str, float]]:
    """Per segment, the RMS of each channel (its unit)."""
    segments, channels = row_labels(data)
    out = []
    for s in data.segments:
        row = {"log": s.log, "t0_s": s.t0_s}
        for j, name in enumerate(CHANNELS):
            pick = (segments == s.index) & (channels == j)
            row[name] = float(np.sqrt(np.mean(r[pick] ** 2)) * data.noise[j])
        out.append(row)
    return out


def estimates(problem: FitProblem, result: FitResult) -> list[dict]:
    """One dict per requested parameter: start, estimate, uncertainty (1 s.d.: the statistical
    one, from the fit's Jacobian and the scatter between segments, with the twin's model-form
    error in quadrature, :mod:`twin.calibration.model_error`, at the calibration's own Coulomb
    friction), whether it was fitted, whether the gauges can see it, and why not."""
    out = []
    after = result.after
    coulomb_nm = calibrated_coulomb_nm(problem, result)
    for i, p in enumerate(problem.parameters):
        value = p.value(result.x[i])
        statistical = float(after.uncertainty_x[i] * p.scale)
        std = with_model_error(p.path, value, statistical, coulomb_nm)
        out.append({
            "name": p.name, "path": p.path, "start": p.start, "estimate": value,
            "change": (value / p.start - 1.0) if p.start else math.nan,
            "std": std if math.isfinite(std) else math.nan,
            "std_statistical": statistical if math.isfinite(statistical) else math.nan,
            "std_model_form": model_form_std(p.path, value, coulomb_nm),
            "std_jacobian": float(after.std_x[i] * p.scale),
            "std_between_segments": float(after.std_jackknife_x[i] * p.scale),
            "mesh_shift": (float(after.mesh_shift_x[i] * p.scale)
                           if after.mesh_shift_x is not None else math.nan),
            "relative_std": std / abs(value) if value and math.isfinite(std) else math.nan,
            "fitted": bool(result.fitted[i]),
            "not_observable": p.path in NOT_OBSERVABLE,
            "not_determined": result.before.reasons.get(p.name)
            or after.reasons.get(p.name, ""),
        })
    return out


def calibrated_coulomb_nm(problem: FitProblem, result: FitResult) -> float:
    """The Coulomb friction of the calibrated spec (N m): the estimate where the fit asked for
    it, else the base spec's."""
    for i, p in enumerate(problem.parameters):
        if p.path == COULOMB_PATH:
            return p.value(result.x[i])
    return problem.spec_at(np.zeros(len(problem.parameters))).motor_friction.coulomb_nm


def model_form_note(coulomb_nm: float) -> dict:
    """The report's ``model_form_error``: what the model-form terms were measured on, the
    Coulomb friction (N m) they were taken at, and whether it lies in the range measured."""
    lo, hi = MEASURED_COULOMB_NM
    return {"measured_on": MEASURED_ON, "coulomb_friction_nm": coulomb_nm,
            "coulomb_within_measured_range": lo <= coulomb_nm <= hi,
            "measured_coulomb_range_nm": [lo, hi]}


def fixed_numbers(problem: FitProblem) -> dict[str, dict]:
    """The friction law's numbers the fit holds at the spec's value, with the reason
    (:data:`~twin.calibration.model_error.FIXED`)."""
    spec = problem.spec_at(np.zeros(len(problem.parameters)))
    values = {"motor.friction_smoothing_rad_per_s": spec.motor_friction.smoothing_rad_per_s}
    return {path: {"value": float(values[path]), "fitted": False, "reason": reason}
            for path, reason in FIXED.items()}


def report(problem: FitProblem, result: FitResult) -> dict:
    """The JSON-ready report of a calibration."""
    data = problem.data
    return {
        "status": result.status, "message": result.message,
        "parameters": estimates(problem, result),
        "fixed": fixed_numbers(problem),
        "model_form_error": model_form_note(calibrated_coulomb_nm(problem, result)),
        "identifiability": {"before": result.before.as_dict(),
                            "after": result.after.as_dict()},
        "residual_rms": {"before": channel_rms(data, result.residuals_start),
                         "after": channel_rms(data, result.residuals_end),
                         "units": dict(zip(CHANNELS, CHANNEL_UNITS))},
        "segments": {"before": segment_rms(data, result.residuals_start),
                     "after": segment_rms(data, result.residuals_end)},
        "frame_noise": dict(zip(CHANNELS, data.noise.tolist())),
        "channel_noise_scale": dict(zip(CHANNELS, np.asarray(result.channel_scale).tolist())),
        "logs": list(data.logs),
        "twin": {"model": problem.model, "mesh": list(problem.mesh),
                 "max_step_s": problem.max_step_s},
        "n_evaluations": result.n_evaluations, "wall_time_s": result.wall_time_s,
    }


def report_table(summary: dict) -> str:
    """The human table of :func:`report`."""
    lines = [f"{'parameter':<20}{'spec':>12}{'calibrated':>12}{'+- 1 s.d.':>11}{'change':>9}"]
    for p in summary["parameters"]:
        change = f"{100 * p['change']:+.2f}%" if math.isfinite(p["change"]) else "-"
        std = f"{p['std']:.3g}" if p["fitted"] and math.isfinite(p["std"]) else "-"
        lines.append(f"{p['name']:<20}{p['start']:>12.5g}{p['estimate']:>12.5g}{std:>11}"
                     f"{change:>9}")
        if not p["fitted"]:
            lines.append(f"    not fitted: {p['not_determined']}")
    for path, fixed in summary.get("fixed", {}).items():
        lines.append(f"{path.split('.')[-1]:<20}{fixed['value']:>12.5g}{'fixed':>12}")
        lines.append(f"    {fixed['reason']}")
    note = summary.get("model_form_error", {})
    if note and not note.get("coulomb_within_measured_range", True):
        lo, hi = note["measured_coulomb_range_nm"]
        lines.append(f"the model-form s.d. was measured on rigs of {lo:g}-{hi:g} N m Coulomb "
                     f"friction; at this rig's {note['coulomb_friction_nm']:.4g} N m it is "
                     "extrapolated")
    ident = summary["identifiability"]["after"]
    lines.append(f"collinearity index {ident['collinearity_index']:.3g}, residual / noise "
                 f"(Birge ratio) {ident['birge_ratio']:.3g}")
    scaled = {k: v for k, v in summary.get("channel_noise_scale", {}).items() if v != 1.0}
    if scaled:
        lines.append("weighted by their misfit at the optimum (noise x): " + ", ".join(
            f"{k} x{v:.2f}" for k, v in scaled.items()))
    strong = _strong_correlations(ident["correlation"])
    if strong:
        lines.append("correlations beyond 0.9: " + ", ".join(strong))
    before, after = summary["residual_rms"]["before"], summary["residual_rms"]["after"]
    units = summary["residual_rms"]["units"]
    lines.append("fit residual RMS (rig - twin)    before       after")
    for name in CHANNELS:
        lines.append(f"  {name:<5} ({units[name]:<7})          {before[name]:>11.4g} "
                     f"{after[name]:>11.4g}")
    return "\n".join(lines)


def _strong_correlations(correlation: dict) -> list[str]:
    names = list(correlation)
    out = []
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            c = correlation[a][b]
            if c is not None and abs(c) > 0.9:
                out.append(f"{a}/{b} {c:+.3f}")
    return out
