"""The lockstep run's MCAP log, written by a process of its own from a spool.

``twin run`` is paced by the rig: its loop must not share the interpreter with a writer thread
(:mod:`twin.lockstep.side_process` says why).  :class:`LockstepLog` turns each frame the host
read into a flat record of numbers -- the frame's fields and decoding, the twin's tick, the
command's terms, the host's wall clock, and 30 times a second the twin's ERLS state for the
scene -- and appends it to a spool beside the log (``run.spool/``, :mod:`twin.lockstep.spool`)
every :data:`BATCH_S`.  A child process follows the spool and writes ``run.mcap`` with a
:class:`~twin.logs.run_log.RunLogger` as a simulation does in process, at its own pace and a low
priority: it never drops a message (its writer holds it back instead), and however far behind
a busy machine leaves it, the run's close waits for it to finish, reporting its progress.

Every frame is accounted for (:class:`~twin.logs.account.FrameAccount`): the run counts the
frames it hands over, the child those it read and wrote, and the account goes into the log's
``frame_account`` metadata and the run's summary alike.  A run killed even by SIGKILL loses only
the frames of its last batch (at most :data:`BATCH_S`): the child reads the spool to its end and
closes the file whole, with the account it can give.

With ``--foxglove`` the same process serves the messages live (:mod:`twin.logs.sinks`); with
no file to write it is fed through the pipe alone, which drops rather than waits.

Times: the log's time axis starts at the host's wall clock when the run's first frame was read,
and every message is stamped with its frame's rig time on it (``RunClock``); the host's wall
clock when each frame was read is in its ``/rig/measurement`` message (``host_time_ns``).
"""

from __future__ import annotations

import shutil
from collections.abc import Callable, Iterator
from dataclasses import fields
from functools import partial
from operator import attrgetter
from pathlib import Path

from controller.scheme import TorqueTerms
from hil.protocol import Frame, FrameStatus
from hil.signals import DecodedSensors
from model_builder.erls.mesh import build_erls
from twin.lockstep.events import Event
from twin.lockstep.observer import TwinTick
from twin.lockstep.rig_run import FrameRecord
from twin.lockstep.side_process import SideProcess, SideWorker
from twin.logs.account import ACCOUNT_METADATA, CLOSED, RUN_KILLED, FrameAccount
from twin.logs.reader import LogFormatError, read_log
from twin.logs.run_log import SCENE_RATE_HZ, RunLogger, link_points
from twin.logs.schemas import RunClock
from twin.logs.endpoint import Endpoint
from twin.logs.writer import LogError
from twin.loop.configuration import Configuration
from twin.view.feed import drawing_state

BATCH_S = 0.05
"""Frames collected before a write to the spool: what a SIGKILL of the run may lose."""
LOG_NICENESS = 10
"""Added to the log's process's nice value: the loop and the rig first, the log after."""
FRAME_TOPIC = "/rig/measurement"
_FRAME_FIELDS = attrgetter(*(f.name for f in fields(Frame)[:8]))   # then the status, an int


class LockstepLog(SideWorker):
    """``run.mcap`` of a lockstep run, written by a side process from a spool (context manager).

    Parameters
    ----------
    path : Path or None
        The log; its spool is the folder beside it, ``path`` with the suffix ``.spool``.  None:
        no file, only the live stream.
    configuration : Configuration
        As for :class:`~twin.logs.run_log.RunLogger`; its observer mesh is the twin's, whose
        deformed links the scene draws.
    profile_text : str
        The rig profile's text.
    live : Endpoint, optional
        Stream the messages live to Foxglove from the same process.

    Attributes
    ----------
    account : FrameAccount or None
        What the log holds of the frames it was given (after :meth:`close`).
    """

    def __init__(self, path: Path | None, configuration: Configuration, *,
                 profile_text: str = "", live: Endpoint | None = None) -> None:
        self.path = None if path is None else Path(path)
        self._spool = None if self.path is None else self.path.with_suffix(".spool")
        super().__init__(SideProcess(_write_log, None if path is None else str(path),
                                     configuration, profile_text, live, name="run-log",
                                     spool=self._spool, batch_s=BATCH_S,
                                     niceness=LOG_NICENESS))
        self._next_scene_s = 0.0
        self._started = False
        self.seen = 0
        self.account: FrameAccount | None = None
        self._writer_failure = ""

    def lockstep_frame(self, rec: FrameRecord) -> None:
        """One frame the host read (a ``run_lockstep`` sink); the first one starts the log's
        time axis."""
        if not self._started:
            self._started = True
            self._process.post(("start", rec.host_ns - round(rec.t_s * 1e9)))
        self.seen += 1
        state = None
        if rec.t_s >= self._next_scene_s:
            self._next_scene_s = rec.t_s + 1.0 / SCENE_RATE_HZ
            state = drawing_state(rec.twin.plant)[1]
        self._process.post(("frame", frame_row(rec, state)))

    def event(self, event: Event) -> None:
        """A divergence event."""
        self._process.post(("event", event))

    def note(self, t_s: float, message: str, *, source: str) -> None:
        """Something that happened to the run at rig time ``t_s`` (s), for ``/twin/events``
        (a ``foxglove.Log`` WARNING from ``source``)."""
        self._process.post(("note", t_s, message, source))

    def close(self, progress: Callable[[float, float], None] | None = None) -> FrameAccount:
        """Let the process write what it was sent, close the file, and give the account
        (``progress(fraction, elapsed_s)`` now and then if that takes over a second)."""
        if self.account is not None:
            return self.account
        self._process.post(("end", self.seen))
        self._process.close(progress)
        if self._spool is not None:                 # a failed child's
            shutil.rmtree(self._spool, ignore_errors=True)
        result = self._process.result
        if result is None:                  # the process failed: what its file holds
            self.account = FrameAccount.of(self.seen, 0, _frames_in(self.path),
                                           process_failed=True)
        else:
            self._writer_failure = result["failure"]
            self.account = FrameAccount.of(self.seen, result["read"], result["logged"])
        return self.account

    @property
    def failure(self) -> str:
        """Why the log stopped taking frames: its process or its writer ("" while it works)."""
        return self._process.failure or self._writer_failure


def _frames_in(path: Path | None) -> int:
    """Frames a log holds, read back (0 when there is no readable file)."""
    if path is None:
        return 0
    try:
        return read_log(path, topics=()).summaries[FRAME_TOPIC].n_messages
    except (OSError, LogFormatError, KeyError):
        return 0


def frame_row(rec: FrameRecord, state) -> tuple:
    """A frame record as plain numbers (cheap to pickle and to read back: no objects)."""
    f, s, c = rec.frame, rec.sensed, rec.command
    return (rec.t_s, rec.reference_rad, rec.host_ns, _FRAME_FIELDS(f), int(f.status),
            (s.sectors, s.alpha_rad, s.c1_per_m, s.c3_per_m), rec.applied_torque_nm,
            tuple(rec.tick),
            None if c is None else (tuple(c.terms), c.dac_code, c.torque_nm), state)


def _write_log(messages: Iterator[tuple], path: str | None, configuration: Configuration,
               profile_text: str, live: Endpoint | None) -> dict:
    """The side process: every message into the log (and the live stream), then the account
    and the file closed.

    Returns ``{"read", "logged", "failure"}``: frames read from the spool and written to the
    file, and why the writer stopped ("" if it did not).
    """
    model = build_erls(configuration.linkage, configuration.observer.mesh)
    log: RunLogger | None = None
    read, seen, failure = 0, None, ""

    def opened(start_ns: int | None) -> RunLogger:
        clock = RunClock(start_ns) if start_ns is not None else RunClock()
        return RunLogger(None if path is None else Path(path), configuration,
                         profile_text=profile_text, clock=clock, live=live, kind="lockstep")

    for message in messages:
        kind = message[0]
        if kind == "end":
            seen = message[1]
            continue
        read += kind == "frame"
        if failure:
            continue
        try:
            if log is None:
                log = opened(message[1] if kind == "start" else None)
            if kind == "frame":
                _log_frame(log, model, message[1])
            elif kind == "event":
                log.event(message[1])
            elif kind == "note":
                log.note(message[1], message[2], name=message[3])
        except LogError as exc:
            failure = str(exc)
    try:
        log = log or opened(None)
        if not failure:
            ended = CLOSED if seen is not None else RUN_KILLED
            log.log.add_metadata(ACCOUNT_METADATA, partial(
                _account_record, log, read if seen is None else seen, read, ended))
        log.close()
    except LogError as exc:
        failure = failure or str(exc)
    logged = log.log.stats().written.get(FRAME_TOPIC, 0)
    return {"read": read, "logged": logged, "failure": failure}


def _account_record(log: RunLogger, seen: int, read: int, ended: str) -> dict[str, str]:
    """The ``frame_account`` record, made when the writer reaches it (every frame before it
    written)."""
    logged = log.log.stats().written.get(FRAME_TOPIC, 0)
    return FrameAccount.of(seen, read, logged, ended=ended).metadata()


def _log_frame(log: RunLogger, model, row: tuple) -> None:
    t_s, reference_rad, host_ns, f, status, s, applied_nm, tick, command, state = row
    frame = Frame(*f, FrameStatus(status))
    sensed = DecodedSensors(*s)
    log.rig_frame(t_s, frame, sensed, applied_nm, reference_rad, host_time_ns=host_ns)
    log.twin_tick(t_s, TwinTick(*tick))
    if command is not None:
        terms, dac_code, torque_nm = command
        log.command(t_s, TorqueTerms(*terms), dac_code, torque_nm)
    if state is not None:
        log.scene(t_s, sensed.alpha_rad, partial(link_points, model, state))

