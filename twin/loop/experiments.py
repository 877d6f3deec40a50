"""The experiments, run the same way for every caller (CLI, main job, validation, benchmarks).

* :func:`open_loop`: a plant from static equilibrium under its holding torque plus a torque
  programme, one zero-order-hold interval of T per tick, through the Plant protocol.
* :func:`run_step`: the paper's closed-loop step experiment (sections 5-6 of [Trevisani 2003]):
  equilibrium at alpha = 0 held by the gravity compensator, +45 deg step of the reference at
  t = 0.1 s, run to 1.5 s through the shared :class:`~twin.loop.discrete.ControlLoop`.

Every run ends with a ``status``: ``"completed"``, ``"failed"`` (a plant raised; ``message`` says
why, and everything up to the failure is kept) or ``"interrupted"`` (the caller's ``stop()``
returned true, e.g. on Ctrl-C).  Rows can be streamed to a ``sink`` as they are made, so that a
long run needs no memory for them (``keep=False``).  Wall times exclude JIT compilation:
:func:`warm_up` compiles the product path first and says how long that took.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from controller.references import BackAndForth, StepReference
from controller.scheme import PaperController
from hil.sensors import Sensors
from model_builder.engines import make_plant
from model_builder.errors import TwinError
from model_builder.plant import Plant
from model_builder.spec import load_spec
from twin.loop import compiled as compiled_loop
from twin.loop.configuration import Configuration
from twin.loop.discrete import ControlLoop, TickRecord, ticks_for

RUN_STATUSES = ("completed", "failed", "interrupted")
OPEN_LOOP_COLUMNS = ("t_s", "torque_nm", "alpha_rad", "c1_per_m", "c2_per_m", "c3_per_m")

Stop = Callable[[], bool]


def never() -> bool:
    """A stop() that never asks to stop."""
    return False


# --- torque programmes ----------------------------------------------------------------------

@dataclass(frozen=True)
class TorqueStep:
    """``torque_nm`` on top of the holding torque from ``step_time_s`` on."""

    torque_nm: float = 0.3
    step_time_s: float = 0.1

    def __call__(self, t_s: float) -> float:
        return self.torque_nm if t_s >= self.step_time_s - 1e-9 else 0.0


@dataclass(frozen=True)
class RockingTorque:
    """A sinusoid on top of the holding torque that rocks the crank about its equilibrium.

    extra(t) = A sin(2 pi f t + phi),  phi = -atan(2 pi f / lambda).

    Under a constant torque the equilibrium is a saddle with rigid rate ``lambda`` (1/s): a
    sinusoid started from rest excites the growing mode exp(lambda t) with a weight proportional
    to omega cos(phi) + lambda sin(phi), which this phase cancels, so the crank rocks about the
    equilibrium instead of drifting into a toggle position.  A stable equilibrium (``lambda`` NaN)
    takes phi = 0.
    """

    amplitude_nm: float = 0.2
    frequency_hz: float = 2.0
    rigid_rate_1_per_s: float = math.nan

    @property
    def phase_rad(self) -> float:
        if math.isnan(self.rigid_rate_1_per_s):
            return 0.0
        return -math.atan2(2.0 * math.pi * self.frequency_hz, self.rigid_rate_1_per_s)

    def __call__(self, t_s: float) -> float:
        """Torque (N m) on top of the holding torque at time ``t_s``."""
        return self.amplitude_nm * math.sin(2.0 * math.pi * self.frequency_hz * t_s
                                            + self.phase_rad)


# --- open loop --------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class OpenLoopRun:
    """One open-loop run.

    Attributes
    ----------
    engine : str
        The plant's name.
    rows : ndarray, shape (n, 6)
        Columns :data:`OPEN_LOOP_COLUMNS`: t (s), the torque (N m) held over the interval that
        ended at t (the holding torque on the first row, t = 0), alpha (rad), C1..C3 (1/m).
        Only the last row when the run was made with ``keep=False``.
    holding_torque_nm : float
    n_ticks : int
        Intervals completed.
    n_steps : int
        Integration steps the plant took.
    wall_time_s : float
        Wall time of the ticks (the reset excluded).
    status, message : str
        See the module docstring.
    """

    engine: str
    rows: np.ndarray
    holding_torque_nm: float
    n_ticks: int
    n_steps: int
    wall_time_s: float
    status: str
    message: str = ""

    @property
    def t_s(self) -> np.ndarray:
        return self.rows[:, 0]

    @property
    def signals(self) -> np.ndarray:
        """Columns alpha (rad), C1, C2, C3 (1/m)."""
        return self.rows[:, 2:]

    @property
    def t_end_s(self) -> float:
        return float(self.rows[-1, 0])


def open_loop(plant: Plant, extra_torque_nm: Callable[[float], float], duration_s: float,
              tick_s: float, *, alpha0_rad: float = 0.0,
              sink: Callable[[tuple[float, ...]], None] | None = None, keep: bool = True,
              stop: Stop = never, progress: Callable[[int, int], None] | None = None
              ) -> OpenLoopRun:
    """Run ``plant`` open loop from static equilibrium at ``alpha0_rad``.

    Each tick k holds ``holding + extra_torque_nm(k * tick_s)`` for ``tick_s``.

    Parameters
    ----------
    sink : callable, optional
        Called with every row (t = 0 first) as it is made.
    keep : bool
        Keep every row in the result (else only the last one).
    stop : callable
        Polled once per tick; when it returns true the run ends ``"interrupted"``.
    progress : callable, optional
        Called as ``progress(ticks_done, ticks_total)`` every 100 ticks and at the end.
    """
    m = plant.reset(alpha0_rad)
    hold = plant.holding_torque_nm
    n_ticks = max(1, round(duration_s / tick_s))
    row = (m.t_s, hold, m.alpha_rad, *m.curvatures_per_m)
    rows = [row]
    if sink is not None:
        sink(row)
    status, message, done = "completed", "", 0
    t0 = time.perf_counter()
    for k in range(n_ticks):
        if stop():
            status = "interrupted"
            break
        torque = hold + extra_torque_nm(k * tick_s)
        try:
            m = plant.advance(torque, tick_s)
        except TwinError as exc:
            status, message = "failed", str(exc)
            break
        row = (m.t_s, torque, m.alpha_rad, *m.curvatures_per_m)
        if keep:
            rows.append(row)
        else:
            rows[-1] = row
        if sink is not None:
            sink(row)
        done = k + 1
        if progress is not None and (done % 100 == 0 or done == n_ticks):
            progress(done, n_ticks)
    wall = time.perf_counter() - t0
    return OpenLoopRun(plant.name, np.array(rows, dtype=float), hold, done, plant.n_steps, wall,
                       status, message)


# --- the step experiment --------------------------------------------------------------------

@dataclass(frozen=True)
class StepExperiment:
    """The paper's step experiment (section 5): amplitude (deg), step instant and run length (s)."""

    amplitude_deg: float = 45.0
    step_time_s: float = 0.1
    duration_s: float = 1.5

    def reference(self) -> StepReference:
        """0 until the step, then the amplitude (rad)."""
        return StepReference(0.0, math.radians(self.amplitude_deg), self.step_time_s)


PAPER_STEP = StepExperiment()
LOCKSTEP_REFERENCE = BackAndForth(0.0, math.radians(PAPER_STEP.amplitude_deg),
                                  PAPER_STEP.step_time_s, 2.0)
"""The lockstep run's reference: the paper's +45 deg step at 0.1 s, then back and forth every
2 s."""


@dataclass(frozen=True, eq=False)
class StepRun:
    """One run of the step experiment.

    Attributes
    ----------
    engine : str
        The plant's name.
    vibration_control : bool
        Whether Kc1, Kc3 were on.
    experiment : StepExperiment
    records : tuple of TickRecord
        Every tick from t = 0 (up to the failure or interruption, if any).
    n_detrend_samples : int
        The controller's detrending window (the curvature decay is measured with it).
    wall_time_s : float
        Wall time of the loop (reset and JIT compilation excluded).
    status, message : str
        See the module docstring.
    """

    engine: str
    vibration_control: bool
    experiment: StepExperiment
    records: tuple[TickRecord, ...]
    n_detrend_samples: int
    wall_time_s: float
    status: str = "completed"
    message: str = ""

    def columns(self) -> dict[str, np.ndarray]:
        """Every field of :meth:`TickRecord.as_row` as an array over the run."""
        return record_columns(self.records)


def record_columns(records: tuple[TickRecord, ...]) -> dict[str, np.ndarray]:
    """Every field of :meth:`TickRecord.as_row` as an array over the records."""
    rows = [r.as_row() for r in records]
    return {key: np.array([row[key] for row in rows], dtype=float) for key in rows[0]}


def run_step(configuration: Configuration, *, engine: str = "erls",
             mesh: tuple[int, int, int] | None = None, vibration_control: bool = True,
             experiment: StepExperiment = PAPER_STEP, plant: Plant | None = None,
             sensors: Sensors | None = None, sink: Callable[[TickRecord], None] | None = None,
             stop: Stop = never, compiled: bool = True) -> StepRun:
    """Run the step experiment on a fresh plant of ``engine`` (or on ``plant``).

    ``vibration_control=False`` zeroes Kc1 and Kc3 (the paper's comparison case); ``sensors``
    replaces the simulated signal chain on the plant.  An ERLS plant on the simulated chain
    without a ``sink`` runs in the compiled loop (:mod:`twin.loop.compiled`, the same ticks) unless
    ``compiled`` is false; ``wall_time_s`` is then the compiled loop's.
    """
    warm_up(configuration, plant.name if plant is not None else engine)
    gains = configuration.controller
    if not vibration_control:
        gains = gains.without_vibration_control()
    plant = plant if plant is not None else make_plant(engine, configuration.linkage, mesh)
    reference = experiment.reference()
    loop = ControlLoop(plant, PaperController(gains, configuration.linkage),
                       configuration.signals, reference, sensors=sensors, sink=sink)
    loop.reset(reference.initial_rad)
    n_ticks = ticks_for(experiment.duration_s, gains.sampling_time_s)
    if compiled and sink is None and compiled_loop.compilable(loop):
        t0 = time.perf_counter()
        rows, status, message = compiled_loop.run(loop, n_ticks, stop)
        wall = time.perf_counter() - t0
        return StepRun(plant.name, vibration_control, experiment, compiled_loop.records(rows),
                       gains.n_detrend_samples, wall, status, message)
    records: list[TickRecord] = []
    status, message = "completed", ""
    t0 = time.perf_counter()
    for _ in range(n_ticks):
        if stop():
            status = "interrupted"
            break
        try:
            records.append(loop.tick())
        except TwinError as exc:
            status, message = "failed", str(exc)
            break
    wall = time.perf_counter() - t0
    return StepRun(plant.name, vibration_control, experiment, tuple(records),
                   gains.n_detrend_samples, wall, status, message)


# --- JIT warm-up ------------------------------------------------------------------------------

_WARM: set[str] = set()


def warm_up(configuration: Configuration, engine: str = "erls") -> float:
    """Compile the product path of ``engine`` (its plant, the signal chain, the controller, the
    compiled loop) once per process.

    Runs a few ticks of the control loop on a coarse model (the compiled kernels depend on
    neither the mesh nor the linkage): the spec's with one element per link for the ERLS, the
    prototype's on that mesh with one mode for the modal ERLS twin (any linkage compiles the
    same code; the prototype's reduction is known to build); Exudyn compiles nothing of its
    own, so it warms the ERLS path the loop shares.  Returns the seconds it took (0 when the
    path was already compiled in this process).
    """
    engine = "erls-modal" if engine == "erls-modal" else "erls"
    if engine in _WARM:
        return 0.0
    t0 = time.perf_counter()
    linkage = load_spec() if engine == "erls-modal" else configuration.linkage
    coarse = replace(linkage, erls_mesh=(1, 1, 1), erls_modal_modes=1)
    plant = make_plant(engine, coarse)
    loop = ControlLoop(plant, PaperController(configuration.controller, configuration.linkage),
                       configuration.signals, PAPER_STEP.reference())
    loop.reset(0.0)
    loop.tick()
    loop.reset(0.0)
    compiled_loop.run(loop, 2)
    _WARM.add(engine)
    return time.perf_counter() - t0
