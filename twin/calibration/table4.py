"""Spec numbers that make the simulated step experiment reproduce a row of Table 4.

Section 6 of [Trevisani 2003] gives two reasons why the prototype's step (Table 4,
experimental: 6.4 % overshoot, 0.482 s settling, 0.186 s rise, 0.116 s response) overshoots
less than the model (12.84 %): the motor's simplified model (a constant torque-to-voltage
ratio; its inertia lumped at A) and the geometric and inertial simplifications behind the
different holding torques.  The fit varies chosen numbers of the *plant* -- by default the
motor's Coulomb and viscous friction of the ``[motor]`` table -- while the controller, its
gravity compensator included, stays the one built on the base spec, as the prototype's
controller was built on the paper's model.  The paper's step experiment
(:func:`twin.loop.experiments.run_step`, the ERLS plant of ``twin step``) is one task per point
(:func:`step_features`, on Dask or in this process); scipy's least squares drives the four
features to the row in relative terms, with forward differences of :data:`STEP` (the settling
time moves in jumps where the response's last excursion leaves the +-5 % band: small steps
would see those jumps).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from model_builder.engines import make_plant
from model_builder.errors import TwinError
from twin.calibration.evaluate import spec_with
from twin.calibration.parameters import (bounds_of, fit_parameters, interior_start, values_of,
                                         with_motor_paths)
from twin.calibration.spec_writer import checked_spec_text
from twin.loop.configuration import load_configuration
from twin.loop.experiments import Stop, never, run_step
from twin.loop.metrics import step_run_features
from twin.studies.document import configuration_from_text
from twin.studies.runner import Stopped, results_in_order

FEATURES = ("overshoot_pct", "settling_time_s", "rise_time_s", "response_time_s")
STEP = 0.1
MISSED = 10.0              # the relative error of a feature a run does not reach


def step_features(spec_text: str, paths: tuple[str, ...], values: Mapping[str, float],
                  engine: str = "erls") -> dict:
    """The paper's step on the ``engine`` plant (ERLS or modal ERLS) of the spec with
    ``values``, under the controller of the spec as given (one task): ``status`` and the
    Table 4 features (s from the step, %)."""
    configuration = configuration_from_text(spec_text, "the base spec")
    try:
        spec = spec_with(with_motor_paths(tomllib.loads(spec_text), paths), values,
                         "the base spec with the fitted values")
        run = run_step(configuration, plant=make_plant(engine, spec))
    except TwinError as exc:
        return {"status": "failed", "message": str(exc)}
    if run.status != "completed":
        return {"status": "failed", "message": run.message}
    return {"status": "ok", **vars(step_run_features(run))}


def _rows(client, spec_text: str, paths: tuple[str, ...], points: list[dict[str, float]],
          stop: Stop, engine: str) -> list[dict]:
    if client is None:
        return [step_features(spec_text, paths, values, engine) for values in points]
    return results_in_order(client, step_features,
                            [(spec_text, paths, values, engine) for values in points], stop)


def _residual(row: Mapping, targets: Mapping[str, float]) -> np.ndarray:
    if row.get("status") != "ok":
        return np.full(len(FEATURES), MISSED)
    values = np.array([row[k] for k in FEATURES], dtype=float)
    goal = np.array([targets[k] for k in FEATURES])
    return np.where(np.isfinite(values), values / goal - 1.0, MISSED)


def table4_fit(spec_path: Path | None, paths: tuple[str, ...], targets: Mapping[str, float],
               client=None, *, stop: Stop = never,
               progress: Callable[[str], None] | None = None, max_evaluations: int = 40,
               engine: str = "erls") -> dict:
    """Fit ``paths`` of the ``engine`` plant (spec default: the prototype) to the step features
    ``targets`` (``overshoot_pct``, ``settling_time_s``, ``rise_time_s``, ``response_time_s``).

    Returns a dict: ``status``, ``values`` (path -> fitted), ``start``, ``features_start`` and
    ``features`` (base spec, fit), ``targets``, ``relative_errors``, ``n_runs``, ``spec_text``
    (the base spec's text with the fitted numbers, comments kept).
    """
    text = load_configuration(spec_path).text
    parameters = fit_parameters(with_motor_paths(tomllib.loads(text), paths), paths)
    cache: dict[bytes, dict] = {}

    def rows_at(xs: list[np.ndarray]) -> list[dict]:
        if stop():
            raise Stopped
        todo = [x for x in xs if x.tobytes() not in cache]
        if todo:
            got = _rows(client, text, paths, [values_of(parameters, x) for x in todo], stop,
                        engine)
            cache.update({x.tobytes(): r for x, r in zip(todo, got)})
        return [cache[x.tobytes()] for x in xs]

    def fun(x: np.ndarray) -> np.ndarray:
        r = _residual(rows_at([x])[0], targets)
        if progress is not None:
            progress("table 4: relative errors " + ", ".join(f"{v:+.3f}" for v in r))
        return r

    def jac(x: np.ndarray) -> np.ndarray:
        points = [x] + [x + STEP * e for e in np.eye(x.size)]
        r0, *rs = [_residual(row, targets) for row in rows_at(points)]
        return np.column_stack([(r - r0) / STEP for r in rs])

    x0 = np.zeros(len(parameters))
    status = "completed"
    try:
        rows_at([x0])                        # the base spec's features, for the report
        bounds = bounds_of(parameters)
        result = least_squares(fun, interior_start(x0, bounds), jac=jac, bounds=bounds,
                               method="trf",
                               x_scale=1.0, ftol=1e-4, xtol=1e-4, max_nfev=max_evaluations)
        x, message = result.x, result.message
    except Stopped:
        status, message = "interrupted", "stopped on request; the best point so far is kept"
        seen = [np.frombuffer(k) for k in cache] or [x0]
        x = min(seen, key=lambda y: float(np.sum(_residual(cache.get(y.tobytes(), {}),
                                                           targets) ** 2)))
    start, end = cache.get(x0.tobytes(), {}), cache.get(x.tobytes(), {})
    values = values_of(parameters, x)
    errors = _residual(end, targets) if end else np.full(len(FEATURES), math.nan)
    return {"status": status, "message": message, "values": values,
            "start": {p.path: p.start for p in parameters},
            "features_start": {k: start.get(k, math.nan) for k in FEATURES},
            "features": {k: end.get(k, math.nan) for k in FEATURES},
            "targets": dict(targets),
            "relative_errors": dict(zip(FEATURES, errors.tolist())),
            "n_runs": len(cache),
            "spec_text": checked_spec_text(text, values, "twin calibrate --table4")}


def table4_table(outcome: dict) -> str:
    """The human table of :func:`table4_fit`."""
    lines = [f"{'parameter':<40}{'spec':>12}{'fitted':>12}"]
    for path, value in outcome["values"].items():
        lines.append(f"{path:<40}{outcome['start'][path]:>12.5g}{value:>12.5g}")
    lines.append(f"{'feature':<18}{'spec':>10}{'fitted':>10}{'target':>10}{'error':>9}")
    for k in FEATURES:
        err = outcome["relative_errors"][k]
        lines.append(f"{k:<18}{outcome['features_start'][k]:>10.4g}"
                     f"{outcome['features'][k]:>10.4g}{outcome['targets'][k]:>10.4g}"
                     f"{100 * err:>+8.1f}%")
    lines.append(f"{outcome['n_runs']} step runs, {outcome['status']}: {outcome['message']}")
    return "\n".join(lines)
