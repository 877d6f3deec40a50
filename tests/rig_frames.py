"""Frames of the emulated rig under the paper's controller, made in-process (no UDP:
:func:`twin.logs.unpaced.unpaced_frames`), and the lockstep twin + divergence monitor run over
them: what the monitor tests feed on."""

from __future__ import annotations

from hil.emulated_rig import EmulatedRig
from hil.faults import parse_faults
from hil.rig_profile import load_rig_profile
from twin.lockstep.events import Event
from twin.lockstep.rig_run import LockstepWatch
from twin.logs.replay import LoggedFrame
from twin.logs.unpaced import unpaced_frames
from twin.loop.configuration import load_configuration
from twin.loop.experiments import LOCKSTEP_REFERENCE

CONFIG = load_configuration()


def record(duration_s: float, faults: tuple[str, ...] = (), seed: int = 2003,
           stopped: tuple[float, float] | None = None, profile=None) -> list[LoggedFrame]:
    """Run the emulated rig (default profile unless ``profile``) in control mode under the
    paper's controller on the lockstep reference for ``duration_s``; ``stopped = (t0, t1)``:
    the host commands STOP from t0 (the drive's brake holds the crank) and enables the drive
    again at t1, as after a silence of the rig."""
    rig = EmulatedRig(CONFIG.linkage, profile or load_rig_profile(), CONFIG.signals,
                      faults=parse_faults(list(faults)), seed=seed)
    return unpaced_frames(CONFIG, rig, LOCKSTEP_REFERENCE, duration_s, stopped=stopped)


def watched(frames: list[LoggedFrame], configuration=CONFIG) -> LockstepWatch:
    """The lockstep twin and the monitor after recorded frames, as ``twin run`` runs them."""
    lockstep = LockstepWatch(configuration)
    lockstep.start(frames[0].sensed, frames[0].applied_torque_nm)
    for f in frames[1:]:
        lockstep.frame(f.sensed, f.applied_torque_nm, f.drive_enabled, f.t_s)
    return lockstep


def watch(frames: list[LoggedFrame], configuration=CONFIG) -> list[Event]:
    """The events of :func:`watched`."""
    return watched(frames, configuration).events
