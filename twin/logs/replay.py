"""A run read back from its log: the recorded frames, the logged events, and the offline rerun.

The rerun feeds the recorded ``/rig/measurement`` frames (decoded sectors, alpha, C1, C3, the
applied torque, drive enabled) to a fresh lockstep twin and divergence monitor through the live
run's own per-frame code (:class:`~twin.lockstep.rig_run.LockstepWatch`: predict, correct, monitor,
accommodate), so on the same log and spec it raises the live run's events; with a changed spec
or ``[monitor]`` table it shows what that model or those thresholds would have said.

The rerun starts the twin at rest at the first logged frame, as the live run did: a log holds
the frame of the live run's reset (rig time 0) since this version; an older log starts one
frame later, where a control-mode run's drive was still disabled (the twin re-initialises at
every frame until it is enabled), so the difference is gone by the first tracked frame.

Times: one time base, the frames' rig time (their sequence number since the run's first frame,
times T); the monitor's events are on it too.
"""

from __future__ import annotations

import math
import re
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from hil.signals import DecodedSensors
from model_builder.engines import OBSERVER_MODELS
from model_builder.erls.shapes import link_shapes
from model_builder.errors import ArgumentError, SpecError
from model_builder.kinematics import FourBarGeometry
from model_builder.tables import read_toml
from twin.loop.configuration import (Configuration, MonitorSettings, load_configuration,
                                     lockstep_settings)
from twin.lockstep.events import Event
from twin.loop.experiments import Stop, never
from twin.logs.reader import RunLog
from twin.logs.topics import EVENT_TOPIC, FRAME_TOPIC, PLANT_TOPIC, RESIDUAL_TOPIC
from twin.lockstep.rig_run import LockstepWatch
from twin.view.feed import drawing_state
from twin.view.scene import LinkageFrame, decimate, rigid_frame

RESIDUAL_FIELDS = ("residual_alpha_sectors", "residual_c1_per_m", "residual_c3_per_m",
                   "torque_disturbance_nm")
# What the run logger writes for an event (twin.logs.run_log.RunLogger.event over log_event).
_EVENT_TEXT = re.compile(r"(?P<kind>\S+) on (?P<channel>\S+) at t = (?P<t>\S+) s: magnitude "
                         r"(?P<magnitude>\S+) \((?P<cause>[^)]*)\)(?:; (?P<where>[^;]*))?"
                         r"(?:; (?P<detail>.*))?$", re.DOTALL)


@dataclass(frozen=True)
class LoggedFrame:
    """One recorded rig frame, as the live run's twin got it.

    Attributes
    ----------
    t_s : float
        Rig time of the frame (s from the reset's frame).
    sequence : int
        The rig's frame number (a jump means frames lost on the wire).
    sensed : DecodedSensors
        Unwrapped sectors, alpha (rad), C1, C3 (1/m).
    applied_torque_nm : float
        The torque the frame says the drive applied over the tick that ended at it (N m).
    drive_enabled : bool
    reference_rad : float
        The reference angle at the frame (rad).
    """

    t_s: float
    sequence: int
    sensed: DecodedSensors
    applied_torque_nm: float
    drive_enabled: bool
    reference_rad: float


def logged_frames(log: RunLog) -> list[LoggedFrame]:
    """The frames a lockstep twin would get from a log, in order: the rig's
    (``/rig/measurement``), or a simulated plant's sensors (``twin step``: the
    ``/plant/measurement`` records with ``sensed_*`` fields; older ``twin step`` logs held them
    in ``/rig/measurement``); empty for a ``twin simulate`` log, which simulates no sensors."""
    out = []
    for m in log.on(FRAME_TOPIC):
        d = m.data
        out.append(LoggedFrame(float(d["t_s"]), int(d["seq"]), DecodedSensors(
            int(d["sensed_sectors"]), float(d["alpha_rad"]), float(d["c1_per_m"]),
            float(d["c3_per_m"])), float(d["applied_torque_nm"]), bool(d["drive_enabled"]),
            _number(d.get("reference_rad"))))
    if out:
        return out
    for m in log.on(PLANT_TOPIC):
        d = m.data
        if "sensed_sectors" not in d:
            return []
        out.append(LoggedFrame(float(d["t_s"]), int(d["k"]), DecodedSensors(
            int(d["sensed_sectors"]), float(d["sensed_alpha_rad"]),
            float(d["sensed_c1_per_m"]), float(d["sensed_c3_per_m"])),
            float(d["torque_nm"]), True, _number(d.get("reference_rad"))))
    return out


def _number(value) -> float:
    """A logged number (``null`` is a NaN the log could not hold)."""
    return math.nan if value is None else float(value)


def topic_columns(log: RunLog, topic: str) -> dict[str, np.ndarray]:
    """The numeric fields of a flat-record topic as arrays (NaN for ``null``); empty if none."""
    rows = [m.data for m in log.on(topic)]
    if not rows:
        return {}
    names = [k for k, v in rows[0].items() if v is None or isinstance(v, (int, float))]
    return {k: np.array([_number(r.get(k)) for r in rows]) for k in names}


def sampling_time_s(log: RunLog) -> float:
    """T of the run (s): the logged controller's, else the frames' median period (NaN when the
    log holds neither: a file cut off before its first chunk)."""
    text = log.metadata.get("controller", {}).get("sampling_time_s")
    if text is not None:
        return float(text)
    summary = log.summaries.get(FRAME_TOPIC) or log.summaries.get(PLANT_TOPIC)
    return summary.median_period_s if summary is not None else math.nan


def frame_gaps(frames: Sequence[LoggedFrame]) -> dict:
    """Frames lost on the wire, from the rig's frame numbers: ``first``, ``last``, ``missing``
    (numbers skipped), ``largest_jump`` (1 when none was lost) and where it was (rig time, s)."""
    if not frames:
        return {"first": None, "last": None, "missing": 0, "largest_jump": None,
                "largest_jump_at_s": None}
    seq = np.array([f.sequence for f in frames], dtype=np.int64)
    jumps = np.diff(seq) if seq.size > 1 else np.ones(1, dtype=np.int64)
    k = int(np.argmax(jumps))
    return {"first": int(seq[0]), "last": int(seq[-1]),
            "missing": int(np.sum(jumps[jumps > 1] - 1)), "largest_jump": int(jumps[k]),
            "largest_jump_at_s": frames[k + 1].t_s if seq.size > 1 else None}


# --- events --------------------------------------------------------------------------------

MONITOR = "divergence monitor"
"""The ``name`` of the divergence monitor's ``/twin/events`` messages; other names are notes of
what happened to the run (the rig link, the host, the emulator)."""


def logged_events(log: RunLog) -> tuple[list[dict], list[dict]]:
    """The live run's divergence events and its notes, read back from ``/twin/events``.

    An event is ``{"t", "channel", "kind", "magnitude", "cause", "where", "detail"}``, a note
    ``{"t", "source", "message"}``; ``t`` is the rig time (s) of the message's stamp on the
    run's time axis, ``magnitude`` as written (4 significant digits).
    """
    start = log.metadata.get("run", {}).get("start_ns")
    events, notes = [], []
    for m in log.on(EVENT_TOPIC):
        text = m.data.get("message", "")
        parsed = _EVENT_TEXT.match(text) if m.data.get("name", MONITOR) == MONITOR else None
        t = ((m.log_time_ns - int(start)) / 1e9 if start
             else float(parsed["t"]) if parsed else math.nan)
        if parsed is None:
            notes.append({"t": t, "source": m.data.get("name", ""), "message": text})
            continue
        events.append({"t": t, "channel": parsed["channel"], "kind": parsed["kind"],
                       "magnitude": float(parsed["magnitude"]), "cause": parsed["cause"],
                       "where": parsed["where"] or "", "detail": parsed["detail"] or ""})
    return events, notes


@dataclass(frozen=True)
class EventMatch:
    """How a rerun's events compare with the logged ones.

    Attributes
    ----------
    matched : bool
        As many events, pairwise on the same channel with the same cause, at times within one
        tick (``tolerance_s``).
    n_logged, n_rerun : int
    tolerance_s : float
    pairs : tuple of dict
        Per pair in order: ``channel``, ``cause`` (logged / rerun), ``dt_s`` (rerun - logged,
        monitor time), ``same``.
    """

    matched: bool
    n_logged: int
    n_rerun: int
    tolerance_s: float
    pairs: tuple[dict, ...]

    def as_dict(self) -> dict:
        return asdict(self)


def match_events(logged: Sequence[dict], rerun: Sequence[Event], tick_s: float) -> EventMatch:
    """Pair the logged and rerun events in order and say whether they agree (one tick)."""
    tolerance = tick_s * (1.0 + 1e-6)
    pairs = []
    for a, b in zip(logged, rerun):
        dt = b.t - a["t"]
        same = (a.get("channel"), a.get("cause")) == (b.channel, b.cause) and abs(dt) <= tolerance
        pairs.append({"channel": [a.get("channel"), b.channel], "cause": [a.get("cause"), b.cause],
                      "kind": [a.get("kind"), b.kind], "dt_s": dt, "same": same})
    matched = len(logged) == len(rerun) and all(p["same"] for p in pairs)
    return EventMatch(matched, len(logged), len(rerun), tolerance, tuple(pairs))


# --- configuration -------------------------------------------------------------------------

def logged_configuration(log: RunLog, spec: Path | None = None, monitor: Path | None = None
                         ) -> Configuration:
    """The configuration to rerun a log with: the logged spec's text, or ``spec``.

    ``monitor``, a TOML file with a ``[monitor]`` table (and ``[monitor.observer]``), replaces
    the monitor and observer settings; the twin's engine is the one the log names (metadata
    ``observer``: ``twin run --model`` may have chosen it) unless that file names one.  A logged spec without
    ``[controller]`` or ``[signals]`` tables takes today's prototype's, as the live run did
    then.

    Raises
    ------
    SpecError
        A table of the spec or of ``monitor`` is wrong (naming the log for a logged spec).
    ArgumentError
        The log holds no spec and none was given.
    """
    if spec is not None:
        configuration = load_configuration(spec)
    else:
        logged = log.metadata.get("spec", {})
        if "text" not in logged:
            raise ArgumentError("--spec", f"{log.path} holds no spec (metadata 'spec'): give "
                                          f"the one it ran with")
        source = logged.get("source", "spec.toml")
        with tempfile.TemporaryDirectory(prefix="twin-replay-") as folder:
            path = Path(folder) / (Path(source).name or "spec.toml")
            path.write_text(logged["text"], encoding="utf-8")
            try:
                configuration = _named(load_configuration(path), str(path), source)
            except SpecError as exc:
                raise SpecError(exc.field, exc.problem,
                                f"{log.path}: the logged spec (from {source})") from None
    model = log.metadata.get("observer", {}).get("model", configuration.observer.model)
    if model not in OBSERVER_MODELS:
        raise SpecError("observer.model", f"expected one of {', '.join(OBSERVER_MODELS)}, "
                        f"got {model!r}", f"{log.path}: the logged metadata")
    if monitor is None:
        return replace(configuration, observer=replace(configuration.observer, model=model))
    data, source = read_toml(monitor)
    if "monitor" not in data:
        raise SpecError("monitor", "is missing (expected a table)", source)
    settings, observer = lockstep_settings(data, source)
    if "model" not in data["monitor"].get("observer", {}):
        observer = replace(observer, model=model)       # the twin the log ran, unless named
    return replace(configuration, monitor=settings, observer=observer)


def _named(configuration: Configuration, read_from: str, source: str) -> Configuration:
    """The configuration with the temporary file's name replaced by the logged source, so that
    it is the live run's to the letter (the twin's cached gain schedule is keyed on it)."""
    def renamed(part):
        return replace(part, source=source) if part.source == read_from else part
    return replace(configuration, linkage=renamed(configuration.linkage),
                   controller=renamed(configuration.controller),
                   signals=renamed(configuration.signals))


# --- the rerun -----------------------------------------------------------------------------

@dataclass(frozen=True)
class Rerun:
    """What a fresh twin and monitor made of the recorded frames.

    Attributes
    ----------
    events : tuple of Event
    event_frames : tuple of int
        Index of the frame that raised each event.
    accommodations : tuple of str
    n_frames : int
        Frames fed (fewer than recorded when stopped).
    status : str
        ``completed`` or ``interrupted``.
    residuals : ndarray, shape (n_frames, 4)
        Per frame the residuals alpha (sectors), C1, C3 (1/m) and the torque disturbance (N m).
    twin_frames, rig_frames : tuple of LinkageFrame
        The twin's deformed links and the rig's measured pose, decimated (empty unless asked).
    wall_time_s : float
    """

    events: tuple[Event, ...]
    event_frames: tuple[int, ...]
    accommodations: tuple[str, ...]
    n_frames: int
    status: str
    residuals: np.ndarray
    twin_frames: tuple[LinkageFrame, ...]
    rig_frames: tuple[LinkageFrame, ...]
    wall_time_s: float


def rerun(frames: Sequence[LoggedFrame], configuration: Configuration, *,
          animate_fps: float | None = None, stop: Stop = never,
          progress: Callable[[int], None] | None = None) -> Rerun:
    """Feed recorded frames to a fresh lockstep twin and divergence monitor.

    Parameters
    ----------
    frames : sequence of LoggedFrame
        The fresh frames of a run, in order.
    configuration : Configuration
    animate_fps : float, optional
        Also keep the twin's and the rig's drawings at this rate (:func:`twin.view.scene.decimate`
        of the frames' rig times), the twin coloured by :func:`event_residual` while an event is
        open.
    stop : callable
        Polled every frame; True ends the rerun (``interrupted``).
    progress : callable, optional
        Called with the number of frames fed, now and then.
    """
    if not frames:
        raise ArgumentError("--rerun", "the log holds no rig frames (/rig/measurement) to "
                                       "rerun the twin on")
    start = time.perf_counter()
    watch = LockstepWatch(configuration)
    first = watch.start(frames[0].sensed, frames[0].applied_torque_nm)
    reset_logged = frames[0].t_s == 0.0          # the live run's first frame (since issue 19)
    keep = (decimate(np.array([f.t_s for f in frames]), animate_fps) if animate_fps
            else np.empty(0, dtype=int))
    drawn: dict[int, tuple[LinkageFrame, LinkageFrame]] = {}
    wanted = set(keep.tolist())
    hold_s = configuration.monitor.hold_s
    open_events: list[tuple[float, Event]] = []
    event_frames: list[int] = []
    residuals = np.empty((len(frames), 4))
    status, n = "completed", 0
    for i, f in enumerate(frames):
        if stop():
            status = "interrupted"
            break
        tick, events = ((first, []) if i == 0 and reset_logged else
                        watch.frame(f.sensed, f.applied_torque_nm, f.drive_enabled, f.t_s))
        residuals[i] = (*tick.residual, tick.torque_disturbance_nm)
        event_frames += [i] * len(events)
        open_events = [(t, e) for t, e in open_events if f.t_s < t + hold_s]
        open_events += [(f.t_s, e) for e in events]
        if i in wanted:
            level = max((event_residual(e, residuals[:i + 1], watch.monitor.learned,
                                        configuration.monitor) for _, e in open_events),
                        default=None)
            drawn[i] = (LinkageFrame(f.t_s, link_shapes(*drawing_state(watch.twin.plant)), level),
                        rigid_frame(configuration.linkage.geometry, f.sensed.alpha_rad, f.t_s))
        n = i + 1
        if progress is not None and n % 500 == 0:
            progress(n)
    shown = [drawn[i] for i in keep if i in drawn]
    return Rerun(tuple(watch.events), tuple(event_frames), tuple(watch.accommodations), n,
                 status, residuals[:n], tuple(t for t, _ in shown), tuple(r for _, r in shown),
                 time.perf_counter() - start)


def event_residual(event: Event, residuals: np.ndarray, learned, settings: MonitorSettings
                   ) -> float:
    """How far the event's channel is now, over the level the monitor alarms at (1 = at it).

    ``residuals`` are the rows (alpha sectors, C1, C3 1/m, torque disturbance N m) of the frames
    so far, the last one now; ``learned`` is the monitor's
    :attr:`~twin.lockstep.divergence.DivergenceMonitor.learned`.  A spike: this frame's residual from its
    baseline over ``spike_sigma`` noise levels.  A shift on alpha, C1 or C3: the residual
    averaged over the monitor's ``average_ticks`` frames, over three noise levels of that
    average (where the monitor confirms a shift).  A torque event: the disturbance from its
    baseline over ``torque_threshold_nm``.  A frequency event: its relative shift over
    ``frequency_tolerance`` (it has no per-frame residual).
    """
    if event.kind == "frequency":
        return abs(event.magnitude) / settings.frequency_tolerance
    j = ("alpha", "C1", "C3", "torque").index(event.channel)
    if j == 3:
        return abs(residuals[-1, 3] - learned.baseline[3]) / settings.torque_threshold_nm
    if event.kind == "spike":
        return abs(residuals[-1, j] - learned.baseline[j]) / (settings.spike_sigma
                                                              * learned.sigma[j])
    n = settings.average_ticks[j]
    mean = float(np.mean(residuals[-n:, j])) - learned.baseline[j]
    return abs(mean) / (3.0 * learned.sigma[j] * learned.averaged_sigma[j])


def residual_differences(rerun_result: Rerun, log: RunLog) -> dict[str, float]:
    """Largest |rerun - logged| of each residual over the frames both hold (NaN if none)."""
    logged = log.on(RESIDUAL_TOPIC)
    n = min(len(logged), rerun_result.n_frames)
    names = ("alpha_sectors", "c1_per_m", "c3_per_m", "torque_nm")
    if n == 0:
        return dict.fromkeys(names, math.nan)
    recorded = np.array([[_number(m.data[k]) for k in RESIDUAL_FIELDS] for m in logged[:n]])
    diff = np.abs(rerun_result.residuals[:n] - recorded)
    return {name: float(np.nanmax(diff[:, j])) for j, name in enumerate(names)}


# --- drawings of a log without a twin -----------------------------------------------------

def plant_frames(log: RunLog, geometry: FourBarGeometry, fps: float) -> list[LinkageFrame]:
    """Drawings of a simulated plant's log (``twin step``, ``twin simulate``): no twin to rerun.

    The plant's deformed links come from the ``/linkage/scene`` entity ``plant`` (``twin`` in
    older logs; its nodal positions), drawn bent about each link's chord (the rigid line through
    its end nodes: the transverse deflection is magnified, the joints' own small displacements
    are not).  A log without the plant's points shows the rigid linkage at the plant's angle.
    """
    scenes = [(m.log_time_ns, m.data) for m in log.on("/linkage/scene")]
    start = int(log.metadata.get("run", {}).get("start_ns", 0))
    plant = [(t, e) for t, d in scenes for e in d.get("entities", [])
             if e.get("id") in ("plant", "twin")
             and all(len(line["points"]) > 2 for line in e["lines"])]
    if plant:
        solid = []
        for t_ns, entity in plant:
            points = [np.array([[p["x"], p["y"]] for p in line["points"]])
                      for line in entity["lines"]]
            solid.append(LinkageFrame((t_ns - start) / 1e9, tuple(
                (_chord(p), p) for p in points)))
        return solid
    source = topic_columns(log, PLANT_TOPIC) or topic_columns(log, FRAME_TOPIC)
    if not source:
        raise ArgumentError("--html", f"{log.path} holds no frames to draw")
    keep = decimate(source["t_s"], fps)
    return [rigid_frame(geometry, source["alpha_rad"][i], source["t_s"][i]) for i in keep]


def _chord(points: np.ndarray) -> np.ndarray:
    """Each point projected on the line through the first and the last (m), shape (k, 2)."""
    a, b = points[0], points[-1]
    e = (b - a) / np.linalg.norm(b - a)
    return a + np.outer((points - a) @ e, e)
