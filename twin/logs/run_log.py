"""The project's topics in a run's MCAP log, and the messages each loop writes to them.

Every command that runs a loop writes ``DIR/run.mcap`` (Foxglove opens it as it is):

=========================  ===========================  =========================================
topic                      schema                       one message
=========================  ===========================  =========================================
``/rig/measurement``       ``fourbar.RigMeasurement``   a frame as received: raw counter and ADC
                                                        codes, applied DAC code, status, decoded
                                                        SI values (the simulated signal chain's
                                                        frame for ``twin step``)
``/plant/measurement``     ``fourbar.PlantMeasurement`` a simulated plant's true signals
``/twin/prediction``       ``fourbar.TwinPrediction``   the twin's prediction of the frame
``/twin/residual``         ``fourbar.TwinResidual``     residuals, innovations and their scales
``/controller/command``    ``fourbar.ControllerCommand`` every term of the control law, the DAC
                                                        code, the delivered torque
``/twin/events``           ``foxglove.Log``             a divergence event
``/linkage/scene``         ``foxglove.SceneUpdate``     the twin's deformed links and the rig's
                                                        pose, at most 30 Hz
=========================  ===========================  =========================================

Metadata records: ``run`` (command line, package version, start time), ``spec`` (the spec
file's text), ``controller`` (its parameters), ``rig_profile`` (the emulator's profile text,
when there is one).  Log and publish times are epoch nanoseconds of the run's time axis
(:class:`~twin.logs.schemas.RunClock`; the rig's clock where there is one).
"""

from __future__ import annotations

import sys
from dataclasses import asdict, fields
from functools import partial
from pathlib import Path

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
from twin.logs.schemas import (LOG_SCHEMA, SCENE_UPDATE_SCHEMA, LogLevel, RunClock, SceneBody,
                              log_event, record_schema, scene_update, stamp)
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
PREDICTION_FIELDS = ("t_s", "predicted_sectors", "predicted_alpha_rad", "predicted_c1_per_m",
                     "predicted_c3_per_m", "twin_alpha_rad", "twin_c1_per_m", "twin_c2_per_m",
                     "twin_c3_per_m", "torque_disturbance_nm", "crank_hz", "coupler_hz",
                     "follower_hz")
RESIDUAL_FIELDS = ("t_s", "residual_alpha_sectors", "residual_c1_per_m", "residual_c3_per_m",
                   "innovation_alpha_sectors", "innovation_c1_per_m", "innovation_c3_per_m",
                   "std_alpha_sectors", "std_c1_per_m", "std_c3_per_m", "torque_disturbance_nm")
COMMAND_FIELDS = ("t_s", *(f.name for f in fields(TorqueTerms)), "torque_nm")

TOPICS = (
    Topic("/rig/measurement", "fourbar.RigMeasurement", record_schema(
        "fourbar.RigMeasurement", "A rig frame as received: raw codes and decoded SI values",
        RIG_FIELDS, RIG_INTEGERS)),
    Topic("/plant/measurement", "fourbar.PlantMeasurement", record_schema(
        "fourbar.PlantMeasurement", "A simulated plant's true signals (rad, 1/m, N m)",
        PLANT_FIELDS)),
    Topic("/twin/prediction", "fourbar.TwinPrediction", record_schema(
        "fourbar.TwinPrediction", "The lockstep twin's prediction of a frame",
        PREDICTION_FIELDS, ("tracking",))),
    Topic("/twin/residual", "fourbar.TwinResidual", record_schema(
        "fourbar.TwinResidual", "Measured minus predicted, like for like, and the innovations",
        RESIDUAL_FIELDS)),
    Topic("/controller/command", "fourbar.ControllerCommand", record_schema(
        "fourbar.ControllerCommand", "Every term of the control law of section 4.3 (sectors, "
        "N m), the DAC code and the torque it delivers", COMMAND_FIELDS, ("dac_code",))),
    Topic("/twin/events", "foxglove.Log", LOG_SCHEMA),
    Topic("/linkage/scene", "foxglove.SceneUpdate", SCENE_UPDATE_SCHEMA, priority=SCENE),
)


class RunLogger:
    """``DIR/run.mcap`` of one run: the topics above, the metadata, a decimated scene.

    Parameters
    ----------
    path : Path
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
    """

    def __init__(self, path: Path, configuration: Configuration, *, profile_text: str = "",
                 clock: RunClock | None = None, real_time: bool = False) -> None:
        self.clock = clock if clock is not None else RunClock()
        self.spec: LinkageSpec = configuration.linkage
        self.log = (McapLog(path, TOPICS) if real_time else
                    McapLog(path, TOPICS, max_backlog=SIMULATION_BACKLOG, flush_interval_s=0.02))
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
        t_ns = self.clock.t_ns(t_s)
        self.log.write(topic, message, t_ns, t_ns)

    # --- the loop's records -----------------------------------------------------------------

    def tick_record(self, rec: TickRecord) -> None:
        """One tick of the shared loop on a simulated plant (``twin step``)."""
        self._write("/rig/measurement", partial(_simulated_rig_message, rec), rec.t_s)
        self._write("/plant/measurement", partial(_plant_message, rec), rec.t_s)
        self.command(rec.t_s, rec.terms, rec.dac_code, rec.torque_nm)
        p = rec.plant
        self.scene(rec.t_s, p.alpha_rad, lambda: p.link_points_m)

    def open_loop_row(self, row: tuple[float, ...]) -> None:
        """One row of an open-loop run (``twin simulate``): t, torque, alpha, C1, C2, C3."""
        t, torque, alpha, c1, c2, c3 = row
        self._write("/plant/measurement", {"t_s": t, "alpha_rad": alpha, "c1_per_m": c1,
                                           "c2_per_m": c2, "c3_per_m": c3,
                                           "torque_nm": torque}, t)
        self.scene(t, alpha)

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
        message = log_event(event.as_dict(), self.clock, level=LogLevel.WARNING,
                            name="divergence monitor")
        message["message"] += f"; {event.where}; {event.detail}"
        self._write("/twin/events", message, event.t)

    def note(self, t_s: float, text: str, *, name: str,
             level: LogLevel = LogLevel.WARNING) -> None:
        """Something that happened to the run at ``t_s`` (a silence, a slipping rig, a machine
        too busy for real time), from ``name``: a ``foxglove.Log`` on ``/twin/events``."""
        self._write("/twin/events", {"timestamp": stamp(self.clock.t_ns(t_s)),
                                     "level": int(level), "message": text, "name": name,
                                     "file": "", "line": 0}, t_s)

    def scene(self, t_s: float, rig_alpha_rad: float, twin_links=None) -> None:
        """The rig's rigid pose at its measured angle and (``twin_links()``: per-link points,
        m) the twin's deformed links, at most 30 Hz; built on the writer thread, so
        ``twin_links`` must read only data that no longer changes."""
        if t_s < self._next_scene_s:
            return
        self._next_scene_s = t_s + 1.0 / SCENE_RATE_HZ
        self._write("/linkage/scene", partial(_scene_message, self.spec, self.clock, t_s,
                                              rig_alpha_rad, twin_links), t_s)


# --- the messages, built on the log's writer thread ----------------------------------------------

def _simulated_rig_message(rec: TickRecord) -> dict:
    f, s = rec.frame, rec.sensed
    return {"t_s": rec.t_s, "seq": rec.k, "rig_clock_ns": round(rec.t_s * 1e9),
            "encoder_count": f.encoder_count, "adc_c1": f.adc_c1, "adc_c3": f.adc_c3,
            "dac_code": rec.dac_code, "command_seq": rec.k, "status": 1, "drive_enabled": 1,
            "sensed_sectors": s.sectors, "alpha_rad": s.alpha_rad, "c1_per_m": s.c1_per_m,
            "c3_per_m": s.c3_per_m, "applied_torque_nm": rec.torque_nm,
            "reference_rad": rec.reference_rad}


def _plant_message(rec: TickRecord) -> dict:
    p = rec.plant
    return {"t_s": rec.t_s, "alpha_rad": p.alpha_rad, "c1_per_m": p.c1_per_m,
            "c2_per_m": p.c2_per_m, "c3_per_m": p.c3_per_m, "torque_nm": rec.torque_nm}


def _command_message(t_s: float, terms: TorqueTerms, dac_code: int, torque_nm: float) -> dict:
    return {"t_s": t_s, **asdict(terms), "dac_code": dac_code, "torque_nm": torque_nm}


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


def _scene_message(spec: LinkageSpec, clock: RunClock, t_s: float, rig_alpha_rad: float,
                   twin_links) -> dict:
    p = pose(spec.geometry, rig_alpha_rad)
    rig_links = tuple(np.array(ends) for ends in ((p.a_m, p.b_m), (p.b_m, p.c_m),
                                                  (p.d_m, p.c_m)))
    bodies = [SceneBody("rig", rig_links, RIG_COLOUR, 0.003)]
    if twin_links is not None:
        bodies.append(SceneBody("twin", tuple(twin_links()), TWIN_COLOUR))
    return scene_update(bodies, clock.t_ns(t_s))
