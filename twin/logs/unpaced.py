"""A rig played in this process, unpaced: the frames a lockstep run of it would have logged.

The emulated rig (:class:`hil.emulated_rig.EmulatedRig`, the Exudyn plant the emulator process
plays) under the paper's controller of a configuration, in control mode, tick after tick as
fast as the machine goes -- no UDP, no wall clock.  Each frame is what the host's adapter would
have decoded of it (:class:`~twin.logs.replay.LoggedFrame`: the rig's sectors, alpha, C1, C3,
the torque the drive applied over the tick that ended at it, drive enabled, the reference), so
the frames feed the lockstep twin and its monitor exactly as a log's do
(:func:`twin.logs.replay.rerun`) and calibrate like a ``twin run`` log's
(:class:`twin.calibration.logs.LoadedLog`).  The fault campaign and the commissioning's check
run on it (paced runs through the emulator process give the same events:
``benchmarks/fault_campaign.py --paced``).
"""

from __future__ import annotations

from collections.abc import Callable

from controller.scheme import PaperController
from hil.emulated_rig import EmulatedRig
from hil.signals import dac_to_torque, decode_sensors, rad_to_sectors, torque_to_dac
from twin.loop.configuration import Configuration
from twin.logs.replay import LoggedFrame


def unpaced_frames(configuration: Configuration, rig: EmulatedRig,
                   reference: Callable[[float], float], duration_s: float, *,
                   stopped: tuple[float, float] | None = None) -> list[LoggedFrame]:
    """``duration_s`` of ``rig`` under the paper's controller of ``configuration`` (its gains,
    its spec's gravity compensator, its signal chain) following ``reference`` (rad of rig
    time); the first frame is the reset's, with the drive disabled.

    ``stopped = (t0, t1)``: from t0 the host commands STOP (the drive's brake holds the crank)
    and at t1 enables the drive again, as after a silence of the rig.
    """
    signals, T = configuration.signals, configuration.sampling_time_s
    controller = PaperController(configuration.controller, configuration.linkage)
    sample = rig.reset(0.0)
    sensed = decode_sensors(sample.frame, 0, signals)
    controller.reset(rad_to_sectors(reference(0.0), signals), sensed.sectors, sensed.c1_per_m,
                     sensed.c3_per_m)
    frames = [LoggedFrame(0.0, 0, sensed, 0.0, False, reference(0.0))]
    for k in range(round(duration_s / T)):
        t = k * T
        terms = controller.step(rad_to_sectors(reference(t), signals), sensed.sectors,
                                sensed.alpha_rad, sensed.c1_per_m, sensed.c3_per_m)
        halted = stopped is not None and stopped[0] <= t < stopped[1]
        restart = stopped is not None and abs(t - stopped[1]) < T / 2
        sample = rig.tick(0 if halted else torque_to_dac(terms.total_nm, signals), k,
                          enable=k == 0 or restart, stop=halted, clear_trip=k == 0 or restart)
        sensed = decode_sensors(sample.frame, sensed.sectors, signals)
        frames.append(LoggedFrame(sample.t_s, sample.k, sensed,
                                  dac_to_torque(sample.dac_code, signals), sample.drive_enabled,
                                  reference(sample.t_s)))
    return frames
