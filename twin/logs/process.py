"""The lockstep run's MCAP log, written by a process of its own.

``twin run`` is paced by the rig: its loop must not share the interpreter with a writer thread
(:mod:`twin.lockstep.side_process` says why).  :class:`LockstepLog` sends each fresh frame -- the frame, its
decoding, the twin's tick, the command's terms, and 30 times a second a copy of the twin's ERLS
state for the scene -- to a child process in which a :class:`~twin.logs.run_log.RunLogger` writes
``run.mcap`` exactly as it does in process for a simulation.  A parent killed even by SIGKILL
closes the pipe, and the child then closes the file whole: only the frames of the last
:data:`BATCH_S`, not yet written to the pipe, are lost.
"""

from __future__ import annotations

from collections.abc import Iterator
from functools import partial
from pathlib import Path

from model_builder.erls.mesh import build_erls
from twin.loop.configuration import Configuration
from twin.lockstep.events import Event
from twin.logs.schemas import RunClock
from twin.lockstep.rig_run import FrameRecord
from twin.logs.run_log import SCENE_RATE_HZ, RunLogger, link_points
from twin.logs.sinks import Endpoint
from twin.lockstep.side_process import SideProcess

BATCH_S = 0.05
"""Frames collected before a write to the log's process (what a SIGKILL of the run may lose:
well inside issue 10's 100 ms)."""


class LockstepLog:
    """``run.mcap`` of a lockstep run, written by a side process (context manager).

    Parameters
    ----------
    path : Path or None
    configuration : Configuration
        As for :class:`~twin.logs.run_log.RunLogger`; its observer mesh is the twin's, whose deformed
        links the scene draws.
    profile_text : str
        The rig profile's text.
    live : Endpoint, optional
        Stream the messages live to Foxglove from the same process (no file if ``path`` is
        None).
    """

    def __init__(self, path: Path | None, configuration: Configuration, *,
                 profile_text: str = "", live: Endpoint | None = None) -> None:
        self.clock = RunClock()
        self._process = SideProcess(_write_log, None if path is None else str(path),
                                    configuration, profile_text, self.clock.start_ns, live,
                                    name="run-log", batch_s=BATCH_S)
        self._next_scene_s = 0.0
        self._process.expect_ready()

    @property
    def failure(self) -> str:
        """Why the log stopped taking messages ("" while it works); the run goes on without it."""
        return self._process.failure

    @property
    def dropped(self) -> int:
        """Messages the log could not take (its process fell behind by more than its backlog)."""
        return self._process.dropped

    def lockstep_frame(self, rec: FrameRecord) -> None:
        """One fresh frame of ``twin run`` (a ``run_lockstep`` sink)."""
        state = None
        if rec.t_s >= self._next_scene_s:
            self._next_scene_s = rec.t_s + 1.0 / SCENE_RATE_HZ
            state = rec.twin.plant.state[0]
        c = rec.command
        self._process.post(("frame", rec.t_s, rec.reference_rad, rec.frame, rec.sensed,
                    rec.applied_torque_nm, rec.tick,
                    None if c is None else (c.terms, c.dac_code, c.torque_nm), state))

    def event(self, event: Event) -> None:
        """A divergence event."""
        self._process.post(("event", event))

    def close(self) -> None:
        """Let the process write what it was sent and close the file."""
        self._process.close()

    def __enter__(self) -> LockstepLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _write_log(messages: Iterator[tuple], path: str | None, configuration: Configuration,
               profile_text: str, start_ns: int, live: Endpoint | None) -> None:
    """The side process: every message into the log (and the live stream), then the file
    closed."""
    model = build_erls(configuration.linkage, configuration.observer.mesh)
    with RunLogger(None if path is None else Path(path), configuration,
                   profile_text=profile_text, clock=RunClock(start_ns), real_time=True,
                   live=live, kind="lockstep") as log:
        for message in messages:
            if message[0] == "event":
                log.event(message[1])
                continue
            _, t_s, reference_rad, frame, sensed, applied_nm, tick, command, state = message
            log.rig_frame(t_s, frame, sensed, applied_nm, reference_rad)
            log.twin_tick(t_s, tick)
            if command is not None:
                log.command(t_s, *command)
            if state is not None:
                log.scene(t_s, sensed.alpha_rad, partial(link_points, model, state))
