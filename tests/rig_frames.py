"""Frames of the emulated rig under the paper's controller, made in-process (no UDP), and the
lockstep twin + divergence monitor run over them: what the monitor tests feed on."""

from __future__ import annotations

from dataclasses import dataclass

from controller.scheme import PaperController
from hil.emulated_rig import EmulatedRig
from hil.faults import parse_faults
from hil.rig_profile import load_rig_profile
from hil.signals import DecodedSensors, dac_to_torque, decode_sensors, rad_to_sectors, torque_to_dac
from twin.loop.configuration import load_configuration
from twin.lockstep.events import Event
from twin.lockstep.rig_run import LockstepWatch
from twin.loop.experiments import LOCKSTEP_REFERENCE

CONFIG = load_configuration()


@dataclass(frozen=True)
class RecordedFrame:
    """What the host decoded of one rig frame, and what the frame said the drive did."""

    t_s: float
    sensed: DecodedSensors
    applied_torque_nm: float
    drive_enabled: bool


def record(duration_s: float, faults: tuple[str, ...] = (), seed: int = 2003,
           stopped: tuple[float, float] | None = None) -> list[RecordedFrame]:
    """Run the emulated rig in control mode under the paper's controller for ``duration_s``;
    ``stopped = (t0, t1)``: the host commands STOP from t0 (the drive's brake holds the crank)
    and enables the drive again at t1, as after a silence of the rig."""
    spec, signals, T = CONFIG.linkage, CONFIG.signals, CONFIG.sampling_time_s
    rig = EmulatedRig(spec, load_rig_profile(), signals, faults=parse_faults(list(faults)),
                      seed=seed)
    reference = LOCKSTEP_REFERENCE
    controller = PaperController(CONFIG.controller, spec)
    sample = rig.reset(0.0)
    sensed = decode_sensors(sample.frame, 0, signals)
    controller.reset(0.0, sensed.sectors, sensed.c1_per_m, sensed.c3_per_m)
    frames = [RecordedFrame(0.0, sensed, 0.0, False)]
    for k in range(round(duration_s / T)):
        terms = controller.step(rad_to_sectors(reference(k * T), signals), sensed.sectors,
                                sensed.alpha_rad, sensed.c1_per_m, sensed.c3_per_m)
        t = k * T
        halted = stopped is not None and stopped[0] <= t < stopped[1]
        restart = stopped is not None and abs(t - stopped[1]) < T / 2
        sample = rig.tick(0 if halted else torque_to_dac(terms.total_nm, signals), k,
                          enable=k == 0 or restart, stop=halted, clear_trip=k == 0 or restart)
        sensed = decode_sensors(sample.frame, sensed.sectors, signals)
        frames.append(RecordedFrame(sample.t_s, sensed, dac_to_torque(sample.dac_code, signals),
                                    sample.drive_enabled))
    return frames


def watched(frames: list[RecordedFrame]) -> LockstepWatch:
    """The lockstep twin and the monitor after recorded frames, as ``twin run`` runs them."""
    lockstep = LockstepWatch(CONFIG)
    lockstep.start(frames[0].sensed, frames[0].applied_torque_nm)
    for f in frames[1:]:
        lockstep.frame(f.sensed, f.applied_torque_nm, f.drive_enabled, f.t_s)
    return lockstep


def watch(frames: list[RecordedFrame]) -> list[Event]:
    """The events of :func:`watched`."""
    return watched(frames).events
