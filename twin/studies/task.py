"""The task of a study: (spec, parameters, seed) -> one result row, a pure function.

:func:`run_one` reads the spec text with the parameters set (:mod:`twin.studies.document`),
runs the experiment through :mod:`twin.loop.experiments` and measures it with :mod:`twin.loop.metrics`;
:func:`run_batch` does that for several runs (one Dask task) and adds each run's id, seed,
parameter values and the spec's hash.  Nothing here knows about Dask: a worker needs only the
installed package, and a serial loop over :func:`run_batch` gives the same rows bit for bit.

A run that cannot be made -- a sampled value the spec reader refuses, the ERLS singular pose, a
diverged solver, any :class:`~model_builder.errors.TwinError` -- is a row with status
``"failed"`` and the message, not an exception; an unexpected exception (a bug) is a row with
status ``"error"`` and the exception's type and text, so that one bad run never ends a study.
"""

from __future__ import annotations

import math
import time
import tomllib
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from model_builder.engines import compute_modes
from model_builder.errors import TwinError
from model_builder.kinematics import LINK_NAMES
from model_builder.modal import ModalResult
from twin.loop.configuration import Configuration
from twin.loop.experiments import StepRun, run_step
from twin.loop.metrics import step_run_features
from twin.studies.criteria import limit_cycle
from twin.studies.document import Number, configuration_from_text, toml_text, with_numbers
from twin.studies.plan import Experiment, RunSpec

ROW_STATUSES = ("ok", "failed", "error")
STEP_COLUMNS = ("overshoot_deg", "overshoot_pct", "settling_time_s", "rise_time_s",
                "response_time_s", "peak_torque_nm", "c1_decay_s", "c3_decay_s",
                "peak_demand_nm")
N_MODES = 3
MODE_COLUMNS = (*(f"mode_{k}_hz" for k in range(1, N_MODES + 1)),
                *(f"mode_{k}_share" for k in range(1, N_MODES + 1)),
                *(f"{name}_mode_hz" for name in LINK_NAMES), "rigid_rate_1_per_s")
MODE_LINK_COLUMNS = tuple(f"mode_{k}_link" for k in range(1, N_MODES + 1))
FLOAT_COLUMNS = (*STEP_COLUMNS, *MODE_COLUMNS, "t_end_s", "wall_time_s")
STRING_COLUMNS = ("status", "message", *MODE_LINK_COLUMNS)
BOOL_COLUMNS = ("limit_cycle",)
FEATURES = (*STEP_COLUMNS[:-1], "mode_1_hz", "mode_2_hz", "mode_3_hz")
"""The columns the figures and summaries show."""


def empty_result() -> dict[str, Any]:
    """A result with every measured column unknown (NaN, "", False)."""
    return {**{c: math.nan for c in FLOAT_COLUMNS}, **{c: "" for c in STRING_COLUMNS},
            "limit_cycle": False, "status": "ok"}


def configuration_with(spec_text: str, parameters: Mapping[str, Number]) -> Configuration:
    """The spec's text with the number at each dotted path replaced, read and checked."""
    return configuration_from_text(toml_text(with_numbers(tomllib.loads(spec_text),
                                                          parameters)),
                                   "the spec with the run's values")


def run_one(experiment: Experiment, spec_text: str, parameters: Mapping[str, Number],
            seed: int) -> dict[str, Any]:
    """One run of ``experiment`` on the spec with ``parameters`` set: its result columns.

    Parameters
    ----------
    experiment : Experiment
    spec_text : str
        The base spec's TOML text.
    parameters : mapping
        Dotted spec path -> value.
    seed : int
        The run's seed.  The simulated experiments are deterministic (the simulated signal
        chain has no noise) and draw nothing from it; it is part of the signature so that the
        row is a function of (spec, parameters, seed) whatever the experiment.

    Returns
    -------
    dict
        :data:`FLOAT_COLUMNS`, :data:`STRING_COLUMNS`, :data:`BOOL_COLUMNS`; times in s from
        the step, frequencies in Hz, torques in N m.
    """
    t0 = time.perf_counter()
    row = empty_result()
    try:
        configuration = configuration_with(spec_text, parameters)
        if experiment.modes or experiment.kind == "modes":
            row.update(mode_columns(compute_modes(
                experiment.engine, configuration.linkage,
                math.radians(experiment.modes_alpha_deg), experiment.crank, experiment.mesh)))
        if experiment.kind == "step":
            row.update(step_columns(run_step(configuration, engine=experiment.engine,
                                             mesh=experiment.mesh,
                                             vibration_control=experiment.vibration_control),
                                    configuration))
    except TwinError as exc:
        row["status"], row["message"] = "failed", str(exc)
    except Exception as exc:  # a bug in one run is that run's row (module docstring)
        row["status"], row["message"] = "error", f"{type(exc).__name__}: {exc}"
    row["wall_time_s"] = time.perf_counter() - t0
    return row


def mode_columns(result: ModalResult) -> dict[str, Any]:
    """The first :data:`N_MODES` frequencies, each one's dominant link and its strain-energy
    share, the lowest mode dominated by each link, and the rigid saddle rate."""
    out: dict[str, Any] = {}
    for k in range(N_MODES):
        if k < result.frequencies_hz.size:
            shares = result.link_shares[k]
            j = int(np.argmax(shares))
            out[f"mode_{k + 1}_hz"] = float(result.frequencies_hz[k])
            out[f"mode_{k + 1}_share"] = float(shares[j])
            out[f"mode_{k + 1}_link"] = LINK_NAMES[j]
    out.update({f"{name}_mode_hz": f for name, f in result.link_frequencies().items()})
    out["rigid_rate_1_per_s"] = float(result.rigid_rate_1_per_s)
    return out


def step_columns(run: StepRun, configuration: Configuration) -> dict[str, Any]:
    """Table 4 features, peak torque (delivered and asked for), curvature decays, limit cycle.

    A run that did not complete keeps only how far it got (``t_end_s``) and its message.
    """
    out: dict[str, Any] = {"t_end_s": run.records[-1].t_s if run.records else 0.0}
    if run.status != "completed":
        out["status"], out["message"] = "failed", run.message
        return out
    features = step_run_features(run)
    columns = run.columns()
    out.update(vars(features))
    out["peak_demand_nm"] = float(np.max(np.abs(columns["total_unlimited_nm"])))
    out["limit_cycle"] = limit_cycle(columns["t_s"], columns["alpha_rad"],
                                     configuration.signals.encoder_sectors_per_rev,
                                     features.c1_decay_s, features.c3_decay_s)
    return out


def run_batch(experiment: Experiment, spec_text: str, spec_sha256: str,
              runs: Sequence[RunSpec]) -> list[dict[str, Any]]:
    """The rows of several runs (one Dask task): id, seed, spec hash, parameters, results."""
    return [{"run_id": r.run_id, "seed": r.seed, "spec_sha256": spec_sha256, **r.values(),
             **run_one(experiment, spec_text, r.values(), r.seed)} for r in runs]
