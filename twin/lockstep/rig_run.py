"""The lockstep experiment: the rig (or its emulator) driven at 500 Hz, the twin beside it.

In ``control`` mode the paper's controller runs here, in the shared
:class:`~twin.loop.discrete.ControlLoop`, on the frames the rig adapter hands it (the frames the rig's
cards read) and commands the rig's drive through the adapter.  In ``observe`` mode the rig runs
its own controller and the host only listens.  Either way, every fresh frame goes to the
lockstep twin (:class:`~twin.lockstep.observer.LockstepTwin`) with the torque the rig says it applied,
and the twin's residuals go to the divergence monitor (:class:`~twin.lockstep.divergence.DivergenceMonitor`),
whose sensor and drive diagnoses the twin then accommodates: per frame in one
:class:`LockstepWatch`, which the offline rerun of a run's log (:mod:`twin.logs.replay`) uses too.

The reference is the paper's +45 deg step at 0.1 s, then back and forth every 2 s
(:data:`twin.loop.experiments.LOCKSTEP_REFERENCE`).  The run ends after ``duration_s`` of rig
time, when ``stop()`` says so (Ctrl-C), or when the rig is lost for good (no valid frame for
``[monitor] rig_lost_s``: status ``rig-lost``); its record keeps every frame up to there.

One time base: a frame's time is its rig time, its sequence number since the run's first frame
(the reset's) times T, exact to the nanosecond whatever its clock field says; the twin's ticks,
the monitor's events and the adapter's events are on it, and each frame also carries the host's
wall clock when it was read (``FrameRecord.host_ns``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from controller.scheme import PaperController
from hil.adapter import RigAdapter
from hil.protocol import Frame, FrameStatus
from hil.realtime import frozen_heap
from hil.signals import DecodedSensors, decode_sensors, sectors_to_rad
from model_builder.errors import TwinError
from twin.loop.configuration import Configuration
from twin.lockstep.divergence import DivergenceMonitor
from twin.lockstep.events import Event
from twin.loop.experiments import LOCKSTEP_REFERENCE, Stop, never, warm_up
from twin.lockstep.observer import LockstepTwin, TwinTick
from twin.loop.discrete import ControlLoop, TickRecord

# Columns of the per-frame record (rig time, what the rig read, what the twin predicted).
FRAME_COLUMNS = ("t_s", "reference_rad", "rig_alpha_rad", "rig_c1_per_m", "rig_c3_per_m",
                 "applied_torque_nm", "command_torque_nm", "twin_alpha_rad", "twin_c1_per_m",
                 "twin_c3_per_m", "residual_alpha_sectors", "residual_c1_per_m",
                 "residual_c3_per_m", "torque_disturbance_nm", "tracking", "compute_us")


@dataclass(frozen=True, eq=False)
class FrameRecord:
    """What a sink gets per frame read, the run's first frame (the reset's) included: its rig
    time (s), the reference, the frame, its decoding, the applied torque (N m), the twin's tick,
    the loop's record of the command it answered (control mode; None for the first frame, for a
    frame the host passed over to answer a newer one and in observe mode), the twin itself (for
    drawing) and the host's wall clock when the frame was read (epoch ns)."""

    t_s: float
    reference_rad: float
    frame: Frame
    sensed: DecodedSensors
    applied_torque_nm: float
    tick: TwinTick
    command: TickRecord | None
    twin: LockstepTwin
    host_ns: int


@dataclass(eq=False)
class RigRun:
    """What a lockstep run saw.

    Attributes
    ----------
    mode : str
    rows : ndarray, shape (n, len(FRAME_COLUMNS))
        One row per frame read (the first, answered or passed over), in the rig's order.
    events : list of Event
        The divergence monitor's events.
    rig_events : list
        The adapter's events (rig silent / resumed, drive disabled).
    accommodations : list of str
        What the twin took in after a diagnosis.
    status, message : str
        ``completed``, ``failed``, ``interrupted`` or ``rig-lost``, and why.
    rig_lost_after_s : float or None
        For ``rig-lost``: how long the rig had been silent when the run ended (s, host time).
    """

    mode: str
    rows: np.ndarray
    events: list[Event]
    rig_events: list = field(default_factory=list)
    accommodations: list[str] = field(default_factory=list)
    status: str = "completed"
    message: str = ""
    monitor: DivergenceMonitor | None = None
    rig_lost_after_s: float | None = None

    def column(self, name: str) -> np.ndarray:
        return self.rows[:, FRAME_COLUMNS.index(name)]


class LockstepWatch:
    """The lockstep twin and the divergence monitor over a run's fresh frames, one at a time.

    What the live run (:func:`run_lockstep`) and its offline rerun (:mod:`twin.logs.replay`) both do
    per frame, so that the two raise the same events on the same frames: the twin predicts the
    frame and is corrected by it (but not by a channel the monitor will call a spike: its gate),
    the monitor reads the twin's residuals, and the twin takes in every sensor offset or drive
    gain the monitor diagnoses, and every correction of an offset it confirms, before the next
    frame.

    Parameters
    ----------
    configuration : Configuration
        The linkage, signal chain, T, observer and monitor settings.

    Attributes
    ----------
    twin : LockstepTwin
    monitor : DivergenceMonitor
    events : list of Event
        Every event raised so far, in order.
    accommodations : list of str
        What the twin took in after a diagnosis (``"t = ... s: ..."``).
    """

    def __init__(self, configuration: Configuration) -> None:
        T = configuration.sampling_time_s
        self.twin = LockstepTwin(configuration.linkage, configuration.signals, T,
                                 configuration.observer)
        self.twin.warm_up(DecodedSensors(0, 0.0, 0.0, 0.0), 0.0)
        self.monitor = DivergenceMonitor(configuration.monitor, T,
                                         self.twin.gauge_response(0.0),
                                         configuration.linkage.motor_friction)
        self.events: list[Event] = []
        self.accommodations: list[str] = []
        self._n_corrections = 0

    def start(self, first: DecodedSensors, applied_torque_nm: float) -> TwinTick:
        """Put the twin at rest at the first frame's crank angle (the frame of the reset)."""
        return self.twin.reset(first, applied_torque_nm)

    def frame(self, sensed: DecodedSensors, applied_torque_nm: float, drive_enabled: bool,
              t_s: float | None = None) -> tuple[TwinTick, list[Event]]:
        """One fresh frame: the twin's tick and the events raised on it (already taken in).

        ``applied_torque_nm`` is the torque the frame says the drive applied (N m) over the
        tick that ended at it; ``t_s`` the frame's rig time (s since the first frame).
        """
        self.twin.set_gate(*self.monitor.spike_gate())
        tick = self.twin.step(sensed, applied_torque_nm, drive_enabled, t_s)
        events = self.monitor.update(tick, sensed.c1_per_m, sensed.c3_per_m)
        for event in events:
            note = self.twin.accommodate(event)
            if note:
                self.accommodations.append(f"t = {event.t:.3f} s: {note}")
        while len(self.monitor.corrections) > self._n_corrections:
            correction = self.monitor.corrections[self._n_corrections]
            self._n_corrections += 1
            self.accommodations.append(f"t = {correction.t:.3f} s: "
                                       + self.twin.correct_offset(correction))
        self.events += events
        return tick, events


def run_lockstep(configuration: Configuration, adapter: RigAdapter, *, duration_s: float,
                 reference: Callable[[float], float] = LOCKSTEP_REFERENCE,
                 sink: Callable[[FrameRecord], None] | None = None,
                 on_event: Callable[[Event], None] | None = None, stop: Stop = never,
                 progress: Callable[[float], None] | None = None) -> RigRun:
    """Run the rig behind ``adapter`` for ``duration_s`` of rig time with the twin in lockstep.

    In control mode each frame's command goes out first; the twin and the monitor then work on
    that frame while the rig integrates the next tick (the adapter's ``while_waiting``), so
    they add nothing to the frame-to-command latency.  A host that fell behind answers the
    newest frame only, but the twin, the monitor and ``sink`` get every frame it read, in
    order.  ``sink`` gets a :class:`FrameRecord` per frame as it is made (it must not block);
    ``on_event`` every monitor event; ``progress`` the rig time now and then.  A rig silent
    for ``configuration.monitor.rig_lost_s`` ends the run as ``rig-lost``.
    """
    spec, signals, T = configuration.linkage, configuration.signals, configuration.sampling_time_s
    rig_lost_s = configuration.monitor.rig_lost_s
    warm_up(configuration)
    watch = LockstepWatch(configuration)
    control = adapter.mode == "control"
    state = {"sectors": 0, "seq": None, "record": None, "next_note": 0.0}
    rows: list[tuple] = []
    wall_offset_ns = time.time_ns() - time.monotonic_ns()   # the link stamps on monotonic_ns

    def on_frame() -> None:
        """The lockstep work on the adapter's current frame (each frame once), after the frames
        the host passed over to answer it (the twin and the log see every frame)."""
        frame = adapter.frame
        if frame.sequence == state["seq"]:
            return
        for older in adapter.passed_over:
            lockstep(older, None)
        lockstep(frame, state["record"])

    def lockstep(frame: Frame, record: TickRecord | None) -> None:
        """Twin and monitor on one frame; ``record``: the loop's tick that answered it (None:
        passed over, or observe mode)."""
        state["seq"] = frame.sequence
        start = time.perf_counter()
        sensed = decode_sensors(adapter.sensor_frame_of(frame), state["sectors"], signals)
        state["sectors"] = sensed.sectors
        t = adapter.rig_time_s(frame)
        applied = adapter.applied_torque_of(frame)
        enabled = FrameStatus.DRIVE_ENABLED in frame.status
        tick, events = watch.frame(sensed, applied, enabled, t)
        for event in events if on_event is not None else ():
            on_event(event)
        keep(frame, sensed, t, applied, tick, record, start)

    def keep(frame: Frame, sensed: DecodedSensors, t: float, applied: float, tick: TwinTick,
             record: TickRecord | None, start: float) -> None:
        """The frame's record to the sink and its row."""
        ref = (reference(t) if control else sectors_to_rad(frame.reference_sectors, signals))
        if sink is not None:
            sink(FrameRecord(t, ref, frame, sensed, applied, tick, record, watch.twin,
                             adapter.arrival_ns + wall_offset_ns))
        compute_us = (time.perf_counter() - start) * 1e6      # twin, monitor, log and view
        rows.append((t, ref, sensed.alpha_rad, sensed.c1_per_m, sensed.c3_per_m, applied,
                     record.torque_nm if record else math.nan,
                     tick.twin_alpha_rad, tick.twin_c1_per_m, tick.twin_c3_per_m,
                     *tick.residual, tick.torque_disturbance_nm, float(tick.tracking),
                     compute_us))
        if progress is not None and t >= state["next_note"]:
            progress(t)
            state["next_note"] = t + 1.0

    with frozen_heap():
        if control:
            loop = ControlLoop(adapter, PaperController(configuration.controller, spec), signals,
                               reference, sensors=adapter.sensors,
                               sink=lambda rec: state.__setitem__("record", rec), rig_clock=True)
            loop.reset(0.0)
        else:
            adapter.reset(0.0)
        start = time.perf_counter()
        first = decode_sensors(adapter.sensor_frame, 0, signals)
        state["sectors"], state["seq"] = first.sectors, adapter.frame.sequence
        keep(adapter.frame, first, 0.0, adapter.applied_torque_nm,
             watch.start(first, adapter.applied_torque_nm), None, start)
        adapter.while_waiting = on_frame
        run = RigRun(adapter.mode, np.empty((0, len(FRAME_COLUMNS))), watch.events,
                     accommodations=watch.accommodations, monitor=watch.monitor)
        try:
            while adapter.t_s < duration_s:
                if stop():
                    run.status = "interrupted"
                    break
                silent_s = adapter.silent_for_s
                if silent_s >= rig_lost_s:
                    run.status, run.rig_lost_after_s = "rig-lost", silent_s
                    run.message = (f"no valid frame from the rig for {silent_s:.3f} s "
                                   f"([monitor] rig_lost_s = {rig_lost_s:g} s): the run ends")
                    break
                if control:
                    loop.tick()
                else:
                    adapter.advance(0.0, T)
            if adapter.frame_is_fresh:
                on_frame()                       # the last frame, which no command answers
        except TwinError as exc:
            run.status, run.message = "failed", str(exc)
        finally:
            adapter.while_waiting = None
    run.rows = np.array(rows) if rows else np.empty((0, len(FRAME_COLUMNS)))
    run.rig_events = list(adapter.events)
    return run
