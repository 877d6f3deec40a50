"""The rig emulator: an :class:`~hil.emulated_rig.EmulatedRig` on UDP, paced by the wall clock.

docs/protocol.md, section 10.  :class:`RigEmulator` binds one UDP socket and plays the rig's
side of the timing contract (section 7) at the rig's T = 2 ms, on ``time.perf_counter_ns``
deadlines t_k = t_0 + k T (never a sleep of T).  The rig's clock starts, t_0, when the first host
opens a session (the handshake, section 5): rig time, ``duration_s`` and the times of faults count
from there, so ``--fault X@3`` is 3 s into the host's run however long the emulator waited for
it.  Each tick k:

1. frame k goes out (clock t_k, sequence k, the cards' reading at t_k, the code the drive
   applied over the last tick and the command it came from, the status bits) to the host of the
   open session, through the run's network faults (:class:`~hil.emulator_outbox.FrameOutbox`);
2. control mode: the emulator waits 1 ms from sending frame k (t_k, or later when the emulator
   itself is late: its lateness never shortens the host's window) for the command answering
   frame k (:class:`~hil.emulator_intake.CommandIntake` checks every datagram); observe mode:
   it does not wait, and the commands received since the last tick act with their requests
   only;
3. ``rig.tick`` plays [t_k, t_k+1] with the commands received since the last tick, the
   on-time answer last (none: the drive holds its code and its watchdog counts);
4. until t_k+1 it keeps reading: commands that come now are late (counted) and act at the next
   tick, unless that tick's on-time answer supersedes them.

A tick that ends after t_k+1 is an overrun (counted).  Frame k+1 still goes out, late, if no more
than :data:`LATE_SEND_S` has passed since t_k+1 (the host can still answer it within the command
window); if more has, the schedule *slips*: t_0 moves on so that frame k+1 leaves now, late by
:data:`LATE_SEND_S`.  The clock the frames carry stays k T from the session's start: it is the
plant's time (a real rig's physics does not wait for its computer, so the emulator's schedule
waits for its physics instead).  The host sees consecutive frames, one of them late, never a gap
the plant did not live through; the slips and the wall time they took are counted.  Nothing on the wire makes
the emulator raise.  One thread, no threads started; :meth:`RigEmulator.close` closes the socket.
"""

from __future__ import annotations

import math
import select
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from controller.references import TIME_EPS_S
from model_builder.errors import PlantStateError, TwinError

from hil.emulated_rig import EmulatedRig, RigSample
from hil.emulator_intake import CommandIntake, drive_requests
from hil.emulator_outbox import FrameOutbox
from hil.endpoints import AuthKey, Endpoint, check_endpoint, parse_rig_url
from hil.link import COMMAND_DEADLINE_S, bound_socket
from hil.realtime import frozen_heap
from hil.protocol import (MAX_DATAGRAM_BYTES, Command, Frame, FrameStatus, check_signal_config,
                          encode)

LATE_SEND_S = 0.5e-3
"""After an overrun, a frame is still sent this late at most (s); later deadlines are skipped."""
COMPUTE_WINDOW = 1 << 15
"""Ticks kept for the compute-time percentiles (a ring buffer: the last ~65 s)."""
AWAIT_POLL_S = 0.05
"""How often ``stop()`` is asked while the emulator waits for its first host (s)."""

_NS = 1_000_000_000
_MAX_BATCH = 256                 # datagrams read between two clock checks


@dataclass(frozen=True)
class EmulatorSummary:
    """What a run of the emulator did (the ``twin rig-emulator`` summary).

    Attributes
    ----------
    status, message : str
        ``"completed"``, or ``"failed"`` when the plant failed (``message`` says why).
    stopped_by : str
        What ended the run: ``duration``, ``failure``, or the reason ``stop()`` gave (a signal,
        the parent).
    mode, url : str
        ``"control"`` or ``"observe"``; where the emulator listened.
    ticks, overruns, slips : int
        Ticks played, ticks that ended after their slot, overruns after which the clock slipped.
    slipped_s : float
        Wall time the rig's clock was held back by its slips (s).
    rig_time_s : float
        The rig's clock at the end (s since the session's start): ticks T.
    compute_ms : dict
        ``p50``, ``p99``, ``max`` (ms) of rig.tick + frame encoding + its send, over the last
        ``n`` ticks.
    frames : dict
        :class:`~hil.emulator_outbox.OutboxCounters` as a dict.
    commands : dict
        ``datagrams`` (every datagram received), ``accepted`` (valid commands: ``on_time`` +
        ``late`` in control mode, section 7 item 4; observe mode counts neither),
        ``challenges`` (hellos answered with one), ``rejected`` by reason: together with the
        sessions opened they add up to ``datagrams``; ``last_rejected``, the last refusal's
        reason and detail (e.g. ``version: protocol v1, this host speaks v2``) or None.
    sessions : list of dict
        Sessions opened: ``peer`` URL, ``session`` id, ``t_s`` the rig time of its first frame
        (0 for the first; never negative), ``restart``.
    faults : list of dict
        Every fault: its text, its time, when it acted (rig time, None if it did not).
    """

    status: str
    message: str
    stopped_by: str
    mode: str
    url: str
    ticks: int
    overruns: int
    slips: int
    slipped_s: float
    rig_time_s: float
    compute_ms: dict
    frames: dict
    commands: dict
    sessions: list
    faults: list

    def as_dict(self) -> dict:
        """Every field, for JSON."""
        return dict(vars(self))


class RigEmulator:
    """An emulated rig on UDP: frames out every T, commands in, the timing contract kept.

    Parameters
    ----------
    rig : EmulatedRig
        The rig to play (its ``onboard`` controller, if any, means observe mode); its
        ``faults`` give the network faults too.
    bind : Endpoint or str
        Where to listen (``udp://127.0.0.1:0``: an ephemeral loopback port).
    key : AuthKey, optional
        Authenticate both directions; needed to bind outside loopback.
    seed : int, optional
        Seed of the packet-loss draws; default the rig's seed.
    alpha0_rad : float
        Crank angle of the rig's rest at the start (rad).

    Raises
    ------
    ProtocolConfigError
        A bad bind endpoint, one the loopback-or-key policy refuses (before any socket
        exists), or a failed bind.
    SpecError
        A signal chain the protocol cannot carry.
    """

    def __init__(self, rig: EmulatedRig, *, bind: Endpoint | str = "udp://127.0.0.1:0",
                 key: AuthKey | None = None, seed: int | None = None,
                 alpha0_rad: float = 0.0) -> None:
        check_signal_config(rig.signals)
        self.bind = parse_rig_url(bind, argument="--bind") if isinstance(bind, str) else bind
        check_endpoint(self.bind, key, purpose="bind", argument="--bind")
        self.rig, self.key, self.alpha0_rad = rig, key, alpha0_rad
        self.mode = "observe" if rig.onboard is not None else "control"
        self.tick_ns = round(rig.tick_s * _NS)
        self._deadline_ns = round(COMMAND_DEADLINE_S * _NS)
        self._late_send_ns = round(LATE_SEND_S * _NS)
        self._sock = bound_socket(self.bind)   # the host's receive buffer (1 MiB asked)
        self._buffer = bytearray(MAX_DATAGRAM_BYTES + 1)  # one more: a longer one is seen
        self._view = memoryview(self._buffer)
        self.intake = CommandIntake(key, send=self._sendto)
        self.outbox = FrameOutbox(rig.faults, rig.seed if seed is None else int(seed),
                                  self._sendto)
        self._compute_ns: deque[int] = deque(maxlen=COMPUTE_WINDOW)
        self._on_time = self._late = 0
        self._t0_ns = self._epoch_ns = 0     # the schedule's t_0 (moved by slips), the clock's
        self._window_ns = 0                  # when the current frame's command window opened
        self._next_k = 0                     # the tick of the next frame to send
        self._ran = False

    @property
    def local(self) -> Endpoint:
        """The bound endpoint, with the port the OS chose."""
        host, port = self._sock.getsockname()[:2]
        text = f"[{host}]" if ":" in host else host
        return parse_rig_url(f"udp://{text}:{port}", argument="--bind")

    def run(self, *, duration_s: float | None = None,
            stop: Callable[[], str | None] = lambda: None) -> EmulatorSummary:
        """Reset the rig, wait for the first host, then play ticks until ``duration_s`` of rig
        time or ``stop()`` gives a reason (checked every tick, and every
        :data:`AWAIT_POLL_S` while waiting); the summary of the run.

        A plant failure ends the run with status ``"failed"``; it does not raise.  An emulator
        runs once (its counts are the run's).

        Raises
        ------
        PlantStateError
            If the emulator is closed or has run already.
        TwinError
            If the rig's reset fails (its static equilibrium).
        """
        if self._sock.fileno() < 0 or self._ran:
            raise PlantStateError(f"the emulator at {self.bind.url} "
                                  + ("is closed" if self._ran is False else "has run already"))
        self._ran = True
        self.rig.warm_up(self.alpha0_rad)
        sample = self.rig.reset(self.alpha0_rad)
        with frozen_heap():
            return self._play(sample, duration_s, stop)

    def _play(self, sample: RigSample, duration_s: float | None,
              stop: Callable[[], str | None]) -> EmulatorSummary:
        """:meth:`run` from the wait for the first host: the paced ticks."""
        status, message, stopped_by = "completed", "", "duration"
        k = overruns = slips = slipped_ns = 0
        pending: list[Command] = []
        reason = self._await_host(stop)
        if reason:
            return self._summary(status, message, reason, overruns, slips, 0.0)
        self._t0_ns = self._epoch_ns = t0 = time.perf_counter_ns()
        datagram = self._frame(0, sample)
        while True:
            reason = reason or stop()
            if reason or (duration_s is not None
                          and k * self.rig.tick_s >= duration_s - TIME_EPS_S):
                stopped_by = reason or "duration"
                break
            t_k = t0 + k * self.tick_ns
            started = time.perf_counter_ns()
            # The frame leaves the rig at t_k, or now when the emulator is late: the command
            # window (and a network fault's delay) runs from then, so the emulator's lateness
            # neither shortens the host's window nor hides in the network's delay.
            self._window_ns = max(t_k, started)
            self.outbox.submit(datagram, self.intake.peer.sockaddr, k * self.rig.tick_s,
                               self._window_ns)
            self.outbox.flush(self._window_ns)
            send_ns = time.perf_counter_ns() - started
            if self.mode == "control":
                self._serve(self._window_ns + self._deadline_ns, pending, answering=k,
                            sample=sample)
            else:  # observe mode: no answer expected
                self._serve(time.perf_counter_ns(), pending, answering=None, sample=sample)
            started = time.perf_counter_ns()
            inputs = drive_requests(pending, enable=self.mode == "observe" and k == 0)
            pending = []
            try:
                sample = (self.rig.tick() if inputs is None else self.rig.tick(
                    inputs.dac_code, inputs.command_seq, inputs.enable, stop=inputs.stop,
                    clear_trip=inputs.clear_trip))
            except TwinError as exc:
                status, message, stopped_by = "failed", str(exc), "failure"
                break
            next_k = self._next_k = k + 1
            now = time.perf_counter_ns()
            if now > t0 + next_k * self.tick_ns:
                overruns += 1
                behind_ns = now - self._late_send_ns - (t0 + next_k * self.tick_ns)
                if behind_ns > 0:
                    slips, slipped_ns = slips + 1, slipped_ns + behind_ns
                    self._t0_ns = t0 = t0 + behind_ns
            datagram = self._frame(next_k, sample)
            self._compute_ns.append(time.perf_counter_ns() - started + send_ns)
            self._serve(t0 + next_k * self.tick_ns, pending, answering=None, sample=sample)
            k = next_k
        return self._summary(status, message, stopped_by, overruns, slips, slipped_ns / _NS)

    def _await_host(self, stop: Callable[[], str | None]) -> str | None:
        """Take datagrams until an answer opens a session (its first frame is frame 0), or
        until ``stop()`` gives a reason, which is returned."""
        while self.intake.session is None:
            reason = stop()
            if reason:
                return reason
            select.select((self._sock,), (), (), AWAIT_POLL_S)
            for _ in range(_MAX_BATCH):
                try:
                    n, sender = self._sock.recvfrom_into(self._buffer)
                except BlockingIOError:
                    break
                except OSError:
                    continue
                self.intake.take(self._view[:n], sender, time.perf_counter_ns())
                if self.intake.session is not None:
                    break
        return None

    def _serve(self, until_ns: int, pending: list[Command], *, answering: int | None,
               sample: RigSample) -> None:
        """Read commands and send due frames until ``until_ns``, or until the on-time answer
        of frame ``answering`` arrives.  Commands that act on the next tick go to ``pending``.
        """
        while True:
            if self._read(pending, answering, sample):
                return
            now = time.perf_counter_ns()
            self.outbox.flush(now)
            if now >= until_ns:
                return
            due = self.outbox.next_due_ns
            wake = until_ns if due is None else min(until_ns, due)
            # select(2) takes a timeval (µs); epoll and poll round timeouts up to whole ms.
            select.select((self._sock,), (), (), max(0, wake - now) / _NS)

    def _read(self, pending: list[Command], answering: int | None, sample: RigSample) -> bool:
        """Take what is queued on the socket; True once the on-time answer came."""
        for _ in range(_MAX_BATCH):
            try:
                n, sender = self._sock.recvfrom_into(self._buffer)
            except BlockingIOError:
                return False
            except OSError:  # an ICMP error some platforms report on UDP: not a datagram
                continue
            now = time.perf_counter_ns()
            command = self.intake.take(self._view[:n], sender, now, self._next_k * self.rig.tick_s)
            if command is None:
                continue
            if self.mode == "observe":   # requests only, at the next tick: neither on time nor late
                pending.append(command)
                continue
            if (answering is not None and command.frame_sequence == answering % 2**32
                    and now <= self._window_ns + self._deadline_ns):
                self._on_time += 1
                pending.append(command)
                return True
            # Late (after the tick's deadline) or answering an older frame: it acts at the next
            # tick all the same, as a DAC holds the newest code it was given (section 7, item 4).
            self._late += 1
            pending.append(command)
        return False

    def _frame(self, k: int, sample: RigSample) -> bytes:
        """The datagram of frame k: clock t_k, the cards' reading of ``sample``, its status.

        In observe mode the reference is the onboard controller's at the reading's time, the
        one it uses for the next tick's code.
        """
        status = FrameStatus.EMULATOR
        applied = sample.command_applied and sample.command_seq is not None
        for bit, on in ((FrameStatus.DRIVE_ENABLED, sample.drive_enabled),
                        (FrameStatus.WATCHDOG_TRIPPED, sample.watchdog_tripped),
                        (FrameStatus.OBSERVE_MODE, sample.observe_mode),
                        (FrameStatus.COMMAND_APPLIED, applied),
                        (FrameStatus.FAULT_INJECTED, sample.fault_injected
                         or self.outbox.fault_started(k * self.rig.tick_s))):
            if on:
                status |= bit
        onboard = self.rig.onboard
        reference = round(onboard.reference_sectors(sample.t_s)) if onboard is not None else 0
        frame = Frame(k % 2**32, self._epoch_ns + k * self.tick_ns, sample.frame.encoder_count,
                      sample.frame.adc_c1, sample.frame.adc_c3, sample.dac_code,
                      sample.command_seq % 2**32 if applied else 0, reference, status,
                      session=self.intake.session)
        return encode(frame, self.intake.frame_key)

    def _sendto(self, datagram: bytes, peer: tuple) -> bool:
        try:
            self._sock.sendto(datagram, peer)
        except OSError:
            return False
        return True

    def _summary(self, status: str, message: str, stopped_by: str, overruns: int, slips: int,
                 slipped_s: float) -> EmulatorSummary:
        ms = np.array(self._compute_ns, dtype=float) * 1e-6
        p50, p99, top = np.percentile(ms, [50, 99, 100]) if ms.size else [math.nan] * 3
        intake, T = self.intake, self.rig.tick_s
        commands = {"datagrams": intake.n_datagrams, "accepted": intake.n_accepted,
                    "on_time": self._on_time, "late": self._late,
                    "challenges": intake.n_challenges,
                    "rejected": dict(intake.rejected),
                    "last_rejected": (f"{intake.last_reject.reason}: {intake.last_reject.detail}"
                                      if intake.last_reject is not None else None)}
        sessions = [{"peer": s.peer.url, "session": s.session, "t_s": s.t_s,
                     "restart": s.restart} for s in intake.sessions]
        return EmulatorSummary(
            status, message, stopped_by, self.mode, self.local.url, self.rig.k, overruns,
            slips, slipped_s, self.rig.k * T,
            {"p50": float(p50), "p99": float(p99), "max": float(top), "n": int(ms.size)},
            vars(self.outbox.counters), commands, sessions, self._fault_report())

    def _fault_report(self) -> list[dict]:
        """Every fault as written, its time, and when it acted (rig time, s; None if not)."""
        T, faults = self.rig.tick_s, self.rig.faults
        last_tick_s = (self.rig.k - 1) * T
        report = []
        for fault in faults.physical:
            acted_s = math.ceil(fault.at_s / T - 1e-6) * T
            report.append({"fault": fault.text, "at_s": fault.at_s,
                           "acted_s": acted_s if acted_s <= last_tick_s + TIME_EPS_S else None})
        for kind in ("packet_loss", "delay", "silence"):
            fault = getattr(faults, kind)
            if fault is not None:
                entry = {"fault": fault.text, "at_s": fault.at_s,
                         "acted_s": self.outbox.first_acted_s(kind)}
                if kind == "silence":
                    entry["until_s"] = fault.until_s
                report.append(entry)
        return report

    def close(self) -> None:
        """Close the socket (idempotent)."""
        self._sock.close()

    def __enter__(self) -> RigEmulator:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
