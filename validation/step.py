"""The paper's step experiment (sections 5-6 of [Trevisani 2003]) run through the shared loop.

Static equilibrium at alpha = 0 held by the gravity compensator, +45 deg step of the reference
at t = 0.1 s, run to 1.5 s; the features of Table 4 from the record.
"""

from __future__ import annotations

import csv
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controller.config import ControllerConfig
from controller.scheme import PaperController
from hil.sensors import Sensors
from hil.signals import SignalConfig
from model_builder.engines import make_plant
from model_builder.plant import Plant
from model_builder.spec import LinkageSpec
from twin.loop import ControlLoop, StepReference, TickRecord, ticks_for
from validation.metrics import StepResponseFeatures, response_features
from validation.paper import STEP_AMPLITUDE_DEG, STEP_DURATION_S, STEP_TIME_S


@dataclass(frozen=True, eq=False)
class StepRun:
    """One run of the step experiment.

    Attributes
    ----------
    engine : str
        The plant's name.
    vibration_control : bool
        Whether Kc1, Kc3 were on.
    records : tuple of TickRecord
        Every tick, t = 0 .. 1.5 s.
    features : StepResponseFeatures
        Table 4 features, from the plant's true crank angle and curvatures.
    wall_time_s : float
        Wall time of the loop (reset excluded).
    """

    engine: str
    vibration_control: bool
    records: tuple[TickRecord, ...]
    features: StepResponseFeatures
    wall_time_s: float

    def columns(self) -> dict[str, np.ndarray]:
        """Every field of :meth:`TickRecord.as_row` as an array over the run."""
        return record_columns(self.records)

    def summary(self) -> dict[str, float]:
        """The ``twin step --json`` object."""
        return {**vars(self.features), "wall_time_s": self.wall_time_s}


def step_reference() -> StepReference:
    """The experiment's reference: 0 until 0.1 s, then +45 deg."""
    return StepReference(0.0, math.radians(STEP_AMPLITUDE_DEG), STEP_TIME_S)


def run_step(spec: LinkageSpec, controller_config: ControllerConfig, signals: SignalConfig, *,
             engine: str = "erls", mesh: tuple[int, int, int] | None = None,
             vibration_control: bool = True, plant: Plant | None = None,
             sensors: Sensors | None = None) -> StepRun:
    """Run the step experiment on a fresh plant of ``engine`` (or on ``plant``).

    Parameters
    ----------
    spec : LinkageSpec
        The linkage (also the controller's gravity compensator).
    controller_config : ControllerConfig
        Gains and interpretation choices; ``vibration_control=False`` zeroes Kc1 and Kc3.
    signals : SignalConfig
        The sensor and actuator chain.
    engine, mesh
        Which plant :func:`~model_builder.engines.make_plant` builds, when ``plant`` is None.
    sensors : Sensors, optional
        The frames' source; default: the simulated signal chain on the plant.
    """
    cfg = controller_config if vibration_control else controller_config.without_vibration_control()
    plant = plant if plant is not None else make_plant(engine, spec, mesh)
    reference = step_reference()
    loop = ControlLoop(plant, PaperController(cfg, spec), signals, reference, sensors=sensors)
    loop.reset(reference.initial_rad)
    n_ticks = ticks_for(STEP_DURATION_S, cfg.sampling_time_s)
    t0 = time.perf_counter()
    records = tuple(loop.run(n_ticks))
    wall = time.perf_counter() - t0
    cols = record_columns(records)
    features = response_features(cols["t_s"], cols["alpha_rad"], cols["c1_per_m"],
                                 cols["c3_per_m"], cols["torque_nm"], reference.step_time_s,
                                 reference.initial_rad, reference.final_rad,
                                 cfg.n_detrend_samples)
    return StepRun(plant.name, vibration_control, records, features, wall)


def record_columns(records: tuple[TickRecord, ...]) -> dict[str, np.ndarray]:
    """Every field of :meth:`TickRecord.as_row` as an array over the records."""
    rows = [r.as_row() for r in records]
    return {key: np.array([row[key] for row in rows], dtype=float) for key in rows[0]}


def write_csv(run: StepRun, path: Path) -> Path:
    """The tick record of a run as CSV, one row per tick, columns of :meth:`TickRecord.as_row`."""
    rows = [r.as_row() for r in run.records]
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return path
