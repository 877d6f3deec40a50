"""The project's topics in a run's MCAP log, and the messages each loop writes to them.

Every command that runs a loop writes ``DIR/run.mcap`` (Foxglove opens it as it is) and, with
``--foxglove``, streams the same messages live (:mod:`twin.logs.sinks`).  A topic appears in the
file with its first message: a simulation (``twin step``, ``twin simulate``) has no rig, so its
log holds ``/plant/measurement``, ``/controller/command`` (``twin step``) and the scene; a
lockstep run (``twin run``) the rig's frames, the twin's prediction and residuals, the commands,
the scene and, if any were raised, the events.

=========================  ===========================  =========================================
topic                      schema                       one message
=========================  ===========================  =========================================
``/rig/measurement``       ``fourbar.RigMeasurement``   a frame as received: raw counter and ADC
                                                        codes, applied DAC code, status, decoded
                                                        SI values
``/plant/measurement``     ``fourbar.PlantMeasurement`` a simulated plant's true signals and, for
                                                        ``twin step``, what its simulated cards
                                                        read (``k``, codes, ``sensed_*``)
``/twin/prediction``       ``fourbar.TwinPrediction``   the twin's prediction of the frame
``/twin/residual``         ``fourbar.TwinResidual``     residuals, innovations and their scales
``/controller/command``    ``fourbar.ControllerCommand`` every term of the control law, the DAC
                                                        code, the delivered torque
``/twin/events``           ``foxglove.Log``             a divergence event
``/linkage/scene``         ``foxglove.SceneUpdate``     entities ``rig`` (its measured pose) and
                                                        ``twin`` (its deformed links), or
                                                        ``plant`` for a simulation; at most 30 Hz
=========================  ===========================  =========================================

Metadata records: ``run`` (command line, package version, start time), ``spec`` (the spec
file's text), ``controller`` (its parameters), ``rig_profile`` (the emulator's profile text,
when there is one).  Log and publish times are epoch nanoseconds of the run's time axis
(:class:`~twin.logs.schemas.RunClock`; the rig's clock where there is one).
"""

from __future__ import annotations

import sys
from dataclasses import asdict
from functools import partial
from pathlib import Path

import foxglove.messages as fm
import numpy as np

from controller.scheme import TorqueTerms
from hil.protocol import FrameStatus
from model_builder.erls.statics import measure
from model_builder.kinematics import pose
from model_builder.spec import LinkageSpec
from twin import package_version
from twin.loop.configuration import Configuration
from twin.lockstep.events import Event
from twin.lockstep.observer import TwinTick
from twin.logs.writer import SCENE, McapLog, Topic
from twin.logs.schemas import (RunClock, SceneBody, log_event, record_schema, scene_update,
                              timestamp)
from twin.logs.endpoint import Endpoint
from twin.loop.discrete import TickRecord

SCENE_RATE_HZ = 30.0
# Messages a simulation may have queued before it waits for the writer (~10 ms of writing).
SIMULATION_BACKLOG = 200
TWIN_COLOUR = (0.12, 0.47, 0.71, 1.0)
RIG_COLOUR = (0.5, 0.5, 0.5, 0.6)

RIG_FIELDS = ("t_s", "alpha_rad", "c1_per_m", "c3_per_m", "applied_torque_nm",
              "reference_rad")
RIG_INTEGERS = ("seq", "rig_clock_ns", "encoder_count", "adc_c1", "adc_c3", "dac_code",
                "command_seq", "status", "sensed_sectors", "drive_enabled")
PLANT_FIELDS = ("t_s", "alpha_rad", "c1_per_m", "c2_per_m", "c3_per_m", "torque_nm")
SENSOR_FIELDS = ("sensed_alpha_rad", "sensed_c1_per_m", "sensed_c3_per_m", "reference_rad")
SENSOR_INTEGERS = ("k", "encoder_count", "adc_c1", "adc_c3", "dac_code", "sensed_sectors")
PREDICTION_FIELDS = ("t_s", "predicted_sectors", "predicted_alpha_rad", "predicted_c1_per_m",
                     "predicted_c3_per_m", "twin_alpha_rad", "twin_c1_per_m", "twin_c2_per_m",
                     "twin_c3_per_m", "torque_disturbance_nm", "crank_hz", "coupler_hz",
                     "follower_hz")
RESIDUAL_FIELDS = ("t_s", "residual_alpha_sectors", "residual_c1_per_m", "residual_c3_per_m",
                   "innovation_alpha_sectors", "innovation_c1_per_m", "innovation_c3_per_m",
                   "std_alpha_sectors", "std_c1_per_m", "std_c3_per_m", "torque_disturbance_nm")
COMMAND_FIELDS = ("t_s", *TorqueTerms._fields, "torque_nm")

TOPICS = (
    Topic("/rig/measurement", "fourbar.RigMeasurement", record_schema(
        "fourbar.RigMeasurement", "A rig frame as received: raw codes and decoded SI values",
        RIG_FIELDS, RIG_INTEGERS)),
    Topic("/plant/measurement", "fourbar.PlantMeasurement", record_schema(
        "fourbar.PlantMeasurement", "A simulated plant's true signals (rad, 1/m, N m) and "
        "what its simulated cards read (codes; sensed_* decoded, rad, 1/m)",
        PLANT_FIELDS, optional_fields=SENSOR_FIELDS, optional_integer_fields=SENSOR_INTEGERS)),
    Topic("/twin/prediction", "fourbar.TwinPrediction", record_schema(
        "fourbar.TwinPrediction", "The lockstep twin's prediction of a frame",
        PREDICTION_FIELDS, ("tracking",))),
    Topic("/twin/residual", "fourbar.TwinResidual", record_schema(
        "fourbar.TwinResidual", "Measured minus predicted, like for like, and the innovations",
        RESIDUAL_FIELDS)),
    Topic("/controller/command", "fourbar.ControllerCommand", record_schema(
        "fourbar.ControllerCommand", "Every term of the control law of section 4.3 (sectors, "
        "N m), the DAC code and the torque it delivers", COMMAND_FIELDS, ("dac_code",))),
    Topic("/twin/events", "foxglove.Log", fm.Log),
    Topic("/linkage/scene", "foxglove.SceneUpdate", fm.SceneUpdate, priority=SCENE),
)
_KINDS = {"lockstep": ("/rig/measurement", "/twin/prediction", "/twin/residual",
                       "/controller/command", "/twin/events", "/linkage/scene"),
          "step": ("/plant/measurement", "/controller/command", "/linkage/scene"),
          "open_loop": ("/plant/measurement", "/linkage/scene")}


def topics_of(kind: str | None) -> tuple[Topic, ...]:
    """The topics a run of ``kind`` writes (``"lockstep"``, ``"step"``, ``"open_loop"``), or
    all of them (None): what the live stream advertises."""
    if kind is None:
        return TOPICS
    if kind not in _KINDS:
        raise ValueError(f"kind: expected one of {sorted(_KINDS)} or None, got {kind!r}")
    return tuple(t for t in TOPICS if t.name in _KINDS[kind])


class RunLogger:
    """``DIR/run.mcap`` of one run (and/or its live stream): the topics above, the metadata, a
    decimated scene.

    Parameters
    ----------
    path : Path or None
        The log file; None for the live stream alone.
    configuration : Configuration
        Its spec text and controller go into the metadata.
    profile_text : str, optional
        The rig profile's text.
    clock : RunClock, optional
        The run's time axis on the epoch (default: now).
    real_time : bool
        A loop paced by a rig (never waits on the log) or a simulation, which runs faster than
        the disk can take its messages and is held back instead (``McapLog(max_backlog=...)``),
        so that a killed simulation loses no more than its last flush interval either.
    live : Endpoint, optional
        Stream every message live to Foxglove there too (a free loopback port:
        :func:`twin.logs.sinks.claim`).
    kind : str, optional
        What the run is (:func:`topics_of`): only its topics are declared, so that the live
        stream advertises no topic the run never writes (default: all).
    """

    def __init__(self, path: Path | None, configuration: Configuration, *,
                 profile_text: str = "", clock: RunClock | None = None, real_time: bool = False,
                 live: Endpoint | None = None, kind: str | None = None) -> None:
        self.clock = clock if clock is not None else RunClock()
        self.spec: LinkageSpec = configuration.linkage
        topics = topics_of(kind)
        self.log = (McapLog(path, topics, live=live) if real_time else
                    McapLog(path, topics, max_backlog=SIMULATION_BACKLOG, flush_interval_s=0.02,
                            live=live))
        self._next_scene_s = 0.0
        self.log.add_metadata("run", {"command_line": " ".join(sys.argv),
                                      "version": package_version(),
                                      "start_ns": str(self.clock.start_ns)})
        self.log.add_metadata("spec", {"source": configuration.linkage.source,
                                       "text": configuration.text})
        self.log.add_metadata("controller", {k: str(v) for k, v in
                                             asdict(configuration.controller).items()})
        self.log.add_metadata("observer", {"model": configuration.observer.model})
        if profile_text:
            self.log.add_metadata("rig_profile", {"text": profile_text})

    def close(self) -> None:
        self.log.close()

    def __enter__(self) -> RunLogger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _write(self, topic: str, message, t_s: float) -> None:
        """Enqueue a message, or the function of immutable data that builds it (called on the
        log's writer thread, so the loop does not pay for the dictionary)."""
        self.log.write(topic, message, self.clock.t_ns(t_s))

    # --- the loop's records -----------------------------------------------------------------

    def tick_record(self, rec: TickRecord) -> None:
        """One tick of the shared loop on a simulated plant (``twin step``)."""
        self._write("/plant/measurement", partial(_plant_message, rec), rec.t_s)
        self.command(rec.t_s, rec.terms, rec.dac_code, rec.torque_nm)
        p = rec.plant
        self.plant_scene(rec.t_s, p.alpha_rad, lambda: p.link_points_m)

    def open_loop_row(self, row: tuple[float, ...], plant_links=None) -> None:
        """One row of an open-loop run (``twin simulate``): t, torque, alpha, C1, C2, C3; and
        (``plant_links()``, as for :meth:`plant_scene`) the plant's deformed links."""
        t, torque, alpha, c1, c2, c3 = row
        self._write("/plant/measurement", {"t_s": t, "alpha_rad": alpha, "c1_per_m": c1,
                                           "c2_per_m": c2, "c3_per_m": c3,
                                           "torque_nm": torque}, t)
        self.plant_scene(t, alpha, plant_links)

    def command(self, t_s: float, terms: TorqueTerms, dac_code: int, torque_nm: float) -> None:
        self._write("/controller/command",
                    partial(_command_message, t_s, terms, dac_code, torque_nm), t_s)

    def rig_frame(self, t_s: float, frame, sensed, applied_torque_nm: float,
                  reference_rad: float, host_time_ns: int | None = None) -> None:
        """A frame received from the rig (``twin run``) at rig time ``t_s``; ``host_time_ns``:
        the host's wall clock when it read the frame (epoch ns)."""
        self._write("/rig/measurement", partial(_rig_message, t_s, frame, sensed,
                                                applied_torque_nm, reference_rad,
                                                host_time_ns), t_s)

    def twin_tick(self, t_s: float, tick: TwinTick) -> None:
        """The twin's prediction and residuals of the frame at ``t_s``."""
        self._write("/twin/prediction", partial(_prediction_message, t_s, tick), t_s)
        self._write("/twin/residual", partial(_residual_message, t_s, tick), t_s)

    def event(self, event: Event) -> None:
        """A divergence event, as a ``foxglove.Log`` warning."""
        self._write("/twin/events", log_event(event.as_dict(), self.clock,
                                              name="divergence monitor",
                                              details=(event.where, event.detail)), event.t)

    def note(self, t_s: float, text: str, *, name: str,
             level: fm.LogLevel = fm.LogLevel.Warning) -> None:
        """Something that happened to the run at ``t_s`` (a silence, a slipping rig, a machine
        too busy for real time), from ``name``: a ``foxglove.Log`` on ``/twin/events``."""
        self._write("/twin/events", fm.Log(timestamp=timestamp(self.clock.t_ns(t_s)),
                                           level=level, message=text, name=name), t_s)

    def scene(self, t_s: float, rig_alpha_rad: float, twin_links=None) -> None:
        """The rig's rigid pose at its measured angle and (``twin_links()``: per-link points,
        m) the twin's deformed links, at most 30 Hz; built on the writer thread, so
        ``twin_links`` must read only data that no longer changes."""
        if t_s < self._next_scene_s:
            return
        self._next_scene_s = t_s + 1.0 / SCENE_RATE_HZ
        self._write("/linkage/scene", partial(_scene_message, self.spec, self.clock, t_s,
                                              rig_alpha_rad, twin_links), t_s)

    def plant_scene(self, t_s: float, alpha_rad: float, plant_links=None) -> None:
        """A simulated plant's deformed links (``plant_links()``, per-link points, m; without
        them the rigid linkage at its angle), at most 30 Hz, as the entity ``plant``."""
        if t_s < self._next_scene_s:
            return
        self._next_scene_s = t_s + 1.0 / SCENE_RATE_HZ
        self._write("/linkage/scene", partial(_plant_scene_message, self.spec, self.clock, t_s,
                                              alpha_rad, plant_links), t_s)


# --- the messages, built on the log's writer thread ----------------------------------------------

def _plant_message(rec: TickRecord) -> dict:
    p, f, s = rec.plant, rec.frame, rec.sensed
    return {"t_s": rec.t_s, "alpha_rad": p.alpha_rad, "c1_per_m": p.c1_per_m,
            "c2_per_m": p.c2_per_m, "c3_per_m": p.c3_per_m, "torque_nm": rec.torque_nm,
            "k": rec.k, "encoder_count": f.encoder_count, "adc_c1": f.adc_c1,
            "adc_c3": f.adc_c3, "dac_code": rec.dac_code, "sensed_sectors": s.sectors,
            "sensed_alpha_rad": s.alpha_rad, "sensed_c1_per_m": s.c1_per_m,
            "sensed_c3_per_m": s.c3_per_m, "reference_rad": rec.reference_rad}


def _command_message(t_s: float, terms: TorqueTerms, dac_code: int, torque_nm: float) -> dict:
    return {"t_s": t_s, **terms._asdict(), "dac_code": dac_code, "torque_nm": torque_nm}


def _rig_message(t_s: float, frame, sensed, applied_torque_nm: float,
                 reference_rad: float, host_time_ns: int | None = None) -> dict:
    extra = {} if host_time_ns is None else {"host_time_ns": host_time_ns}
    return {**extra, "t_s": t_s, "seq": frame.sequence, "rig_clock_ns": frame.clock_ns,
            "encoder_count": frame.encoder_count, "adc_c1": frame.adc_c1,
            "adc_c3": frame.adc_c3, "dac_code": frame.dac_code,
            "command_seq": frame.command_sequence, "status": int(frame.status),
            "drive_enabled": int(FrameStatus.DRIVE_ENABLED in frame.status),
            "sensed_sectors": sensed.sectors, "alpha_rad": sensed.alpha_rad,
            "c1_per_m": sensed.c1_per_m, "c3_per_m": sensed.c3_per_m,
            "applied_torque_nm": applied_torque_nm, "reference_rad": reference_rad}


def _prediction_message(t_s: float, tick: TwinTick) -> dict:
    return {"t_s": t_s, "predicted_sectors": tick.predicted_sectors,
            "predicted_alpha_rad": tick.predicted[0], "predicted_c1_per_m": tick.predicted[1],
            "predicted_c3_per_m": tick.predicted[2], "twin_alpha_rad": tick.twin_alpha_rad,
            "twin_c1_per_m": tick.twin_c1_per_m, "twin_c2_per_m": tick.twin_c2_per_m,
            "twin_c3_per_m": tick.twin_c3_per_m,
            "torque_disturbance_nm": tick.torque_disturbance_nm,
            "crank_hz": tick.link_frequencies_hz[0], "coupler_hz": tick.link_frequencies_hz[1],
            "follower_hz": tick.link_frequencies_hz[2], "tracking": int(tick.tracking)}


def _residual_message(t_s: float, tick: TwinTick) -> dict:
    r, nu, sd = tick.residual, tick.innovation, tick.innovation_std
    return {"t_s": t_s, "residual_alpha_sectors": r[0], "residual_c1_per_m": r[1],
            "residual_c3_per_m": r[2], "innovation_alpha_sectors": nu[0],
            "innovation_c1_per_m": nu[1], "innovation_c3_per_m": nu[2],
            "std_alpha_sectors": sd[0], "std_c1_per_m": sd[1], "std_c3_per_m": sd[2],
            "torque_disturbance_nm": tick.torque_disturbance_nm}


def link_points(model, x: np.ndarray) -> tuple[np.ndarray, ...]:
    """The deformed points (m) of each ERLS link at the state ``x`` (a copy)."""
    return measure(model, x)[2]


def _rigid_links(spec: LinkageSpec, alpha_rad: float) -> tuple[np.ndarray, ...]:
    p = pose(spec.geometry, alpha_rad)
    return tuple(np.array(ends) for ends in ((p.a_m, p.b_m), (p.b_m, p.c_m), (p.d_m, p.c_m)))


def _scene_message(spec: LinkageSpec, clock: RunClock, t_s: float, rig_alpha_rad: float,
                   twin_links) -> fm.SceneUpdate:
    bodies = [SceneBody("rig", _rigid_links(spec, rig_alpha_rad), RIG_COLOUR, 0.003)]
    if twin_links is not None:
        bodies.append(SceneBody("twin", tuple(twin_links()), TWIN_COLOUR))
    return scene_update(bodies, clock.t_ns(t_s))


def _plant_scene_message(spec: LinkageSpec, clock: RunClock, t_s: float, alpha_rad: float,
                         plant_links) -> fm.SceneUpdate:
    links = tuple(plant_links()) if plant_links is not None else _rigid_links(spec, alpha_rad)
    return scene_update([SceneBody("plant", links, TWIN_COLOUR)], clock.t_ns(t_s))
