"""One calibration from logs to files: the problem, the fit, the calibrated spec, the report,
the figures, and the lockstep twin's residuals on the same logs before and after.

:func:`prepare` reads the base spec and the logs into a
:class:`~twin.calibration.evaluate.FitProblem`; :func:`twin.calibration.fit.fit` fits it (the
caller chooses where the twin runs: Dask or this process); :func:`finish` turns the result into
the calibrated spec's text and the report, and :func:`write_outputs` writes them with the
figures.  :func:`lockstep_residuals` reruns the logs' frames through the lockstep twin and its
monitor (:func:`twin.logs.replay.rerun`, the live run's own per-frame code) on a configuration.
"""

from __future__ import annotations

import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from twin.calibration.evaluate import FitProblem, fitted_signals, with_start_basis
from twin.calibration.figures import figure_files
from twin.calibration.fit import FitResult
from twin.calibration.logs import DEFAULT_HORIZON_S, LoadedLog, calibration_data, load_log
from twin.calibration.parameters import DEFAULT_PARAMETERS, fit_parameters, with_motor_paths
from twin.calibration.report import report
from twin.calibration.spec_writer import checked_spec_text
from twin.loop.configuration import Configuration, load_configuration
from twin.loop.jsonio import dumps
from twin.logs.replay import rerun
from twin.studies.document import configuration_from_text

LOCKSTEP_CHANNELS = ("alpha_sectors", "c1_per_m", "c3_per_m", "torque_disturbance_nm")


@dataclass(frozen=True, eq=False)
class Prepared:
    """A calibration ready to fit: the problem, the base configuration and its text, the logs."""

    problem: FitProblem
    configuration: Configuration
    logs: tuple[LoadedLog, ...]


def prepare(log_paths: Sequence[Path], spec_path: Path | None = None,
            parameters: tuple[str, ...] = DEFAULT_PARAMETERS,
            horizon_s: float = DEFAULT_HORIZON_S, model: str | None = None) -> Prepared:
    """Read the base spec (default: the prototype) and the logs.

    The twin is the lockstep twin's plant of the base spec (``[monitor.observer]`` model, mesh
    and step; ``model`` replaces its engine); each segment's start sensitivities are computed
    on it (:func:`~twin.calibration.evaluate.with_start_basis`).  Raises what
    :func:`~twin.calibration.logs.load_log`, :func:`~twin.calibration.logs.calibration_data` and
    :func:`~twin.calibration.parameters.fit_parameters` raise.
    """
    configuration = load_configuration(spec_path)
    if model is not None:
        configuration = replace(configuration,
                                observer=replace(configuration.observer, model=model))
    return prepare_loaded(tuple(load_log(p, spec_path) for p in log_paths), configuration,
                          parameters, horizon_s)


def prepare_loaded(logs: Sequence[LoadedLog], configuration: Configuration,
                   parameters: tuple[str, ...] = DEFAULT_PARAMETERS,
                   horizon_s: float = DEFAULT_HORIZON_S) -> Prepared:
    """:func:`prepare` on logs already read (or made: an unpaced run's frames) and the base
    configuration, whose ``[monitor.observer]`` names the twin's engine."""
    document = with_motor_paths(tomllib.loads(configuration.text), parameters)
    data = calibration_data(logs, horizon_s)
    problem = with_start_basis(FitProblem(document, configuration.linkage.source,
                                          fit_parameters(document, parameters), data,
                                          configuration.observer.mesh,
                                          configuration.observer.max_step_s,
                                          model=configuration.observer.model))
    return Prepared(problem, configuration, tuple(logs))


def calibrated_values(problem: FitProblem, result: FitResult) -> dict[str, float]:
    """The fitted numbers by path (only those fitted)."""
    return {p.path: p.value(result.x[i]) for i, p in enumerate(problem.parameters)
            if result.fitted[i]}


def finish(prepared: Prepared, result: FitResult, note: str = "twin calibrate"
           ) -> tuple[str, dict]:
    """The calibrated spec's text (the base text, only the fitted numbers changed) and the
    report."""
    values = calibrated_values(prepared.problem, result)
    text = checked_spec_text(prepared.configuration.text, values, note)
    return text, report(prepared.problem, result)


def lockstep_residuals(logs: Sequence[LoadedLog], configuration: Configuration) -> dict:
    """RMS of the lockstep twin's residuals over every log's frames on ``configuration``:
    alpha (sectors), C1, C3 (1/m) and the torque disturbance's spread (N m), and its events."""
    rows, events = [], []
    for log in logs:
        result = rerun(log.frames, configuration)
        rows.append(result.residuals)
        events += [f"{Path(log.path).name}: {e.kind} on {e.channel} at {e.t:.3f} s "
                   f"({e.cause})" for e in result.events]
    residuals = np.concatenate(rows)
    rms = np.sqrt(np.nanmean(residuals[:, :3] ** 2, axis=0))
    torque = residuals[:, 3]
    spread = float(np.nanstd(torque))
    out = {name: float(v) for name, v in zip(LOCKSTEP_CHANNELS, rms)}
    out["torque_disturbance_nm"] = spread
    out["torque_disturbance_mean_nm"] = float(np.nanmean(torque))
    out["events"] = events
    return out


def compare_lockstep(prepared: Prepared, calibrated_text: str) -> dict:
    """:func:`lockstep_residuals` on the base spec and on the calibrated one."""
    calibrated = configuration_from_text(calibrated_text, "<calibrated spec>")
    calibrated = replace(calibrated, observer=prepared.configuration.observer)
    return {"before": lockstep_residuals(prepared.logs, prepared.configuration),
            "after": lockstep_residuals(prepared.logs, calibrated)}


def write_outputs(folder: Path, prepared: Prepared, result: FitResult, text: str,
                  summary: dict) -> list[Path]:
    """``calibrated.toml``, ``report.json`` and the figures into ``folder``; ``summary`` gets
    each segment's estimated start (``segment_starts``: the change from the measured angle,
    sectors, and the rigid rate, sectors/s) on the base spec and the calibrated one."""
    problem = prepared.problem
    before, starts_before = fitted_signals(problem, np.zeros(len(problem.parameters)))
    after, starts_after = fitted_signals(problem, result.x)
    summary["segment_starts"] = [
        {"log": s.log, "t0_s": s.t0_s,
         "before": {"angle_sectors": float(b[0]), "rate_sectors_per_s": float(b[1])},
         "after": {"angle_sectors": float(a[0]), "rate_sectors_per_s": float(a[1])}}
        for s, b, a in zip(problem.data.segments, starts_before, starts_after)]
    spec_path = folder / "calibrated.toml"
    spec_path.write_text(text, encoding="utf-8")
    report_path = folder / "report.json"
    report_path.write_text(dumps(summary, indent=2) + "\n", encoding="utf-8")
    return [spec_path, report_path,
            *figure_files(problem.data, before, after, summary, folder / "figures")]
