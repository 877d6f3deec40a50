"""The rig adapter over real UDP on 127.0.0.1, against a fake rig in a thread of the test.

Every socket is bound to 127.0.0.1; non-loopback addresses appear only in configuration that must
be refused before any socket exists (checked with ``socket.socket`` patched out).
"""

import ipaddress
import math
import os
import queue
import random
import select
import socket
import struct
import subprocess
import sys
import threading
import time
import zlib
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from load import judge_timing, run_queue_wait, schedstat, too_busy
from controller.config import load_controller_config
from controller.scheme import PaperController
from hil.adapter import (HOST_SILENCE_S, KEEPALIVE_INTERVAL_S, RESET_TIMEOUT_S, RigAdapter,
                         RigTimeoutError)
from hil.emulator_intake import CommandIntake
from hil.endpoints import AuthKey, ProtocolConfigError, parse_rig_url
import hil.link as link_module
from hil.link import LinkCounters, RigError, RigLink
from hil.replay import ReplayGuard
from hil.realtime import frozen_heap
from hil.protocol import (HOST_READS, REJECT_REASONS, Challenge, Command, CommandBits, Frame,
                          FrameStatus, Hello, Refuse, RefuseReason, Reject, decode, decode_frame,
                          encode, encode_frame)
from hil.session_keys import handshake_key, session_keys
from hil.signals import (adc_to_curvature, dac_to_torque, encoder_count, encoder_sectors,
                         load_signal_config, sectors_to_rad)
from model_builder.errors import ArgumentError, PlantStateError
from model_builder.plant import Plant
from model_builder.spec import DEFAULT_SPEC_PATH, load_spec
from controller.references import StepReference
from twin.lockstep.rig_run import run_lockstep
from twin.loop.configuration import load_configuration
from twin.loop.discrete import ControlLoop

SIGNALS = load_signal_config(DEFAULT_SPEC_PATH)
T = 2e-3
T_NS = 2_000_000
KEY = AuthKey(bytes(range(32)))
OTHER_KEY = AuthKey(bytes(range(1, 33)))
S = FrameStatus
C = CommandBits
# docs/protocol.md, sections 1.2 and 1.9: the frame's struct format and CRC layout text.
FRAME_FORMAT = "<2sBBBBIIQIhhhIiH"
FRAME_TEXT = (b"fourbar-rig/2 frame magic:2s version:B type:B incompat_flags:B compat_flags:B "
              b"session:I sequence:I clock_ns:Q encoder_count:I adc_c1:h adc_c3:h dac_code:h "
              b"command_sequence:I reference_sectors:i status:H")
DRIVE_WATCHDOG_TICKS = 10       # the drive watchdog: 20 ms (docs/protocol.md, section 7)
LOCKSTEP_WAIT_NS = 1_000_000_000
# The host watchdog's threshold where the watchdog is not under test.  The fake rig is a Python
# thread on a shared runner: stalls of 20-75 ms were measured on this 2-core machine under a load
# average of 4.5 (other jobs), over 1 s at 12 (the test's process waiting for a CPU 89 % of its
# runnable time), and the default 10 ms would take them for rig silence -- or, before the first
# frame, make the reset say hello, which a lockstep rig takes as the answer to its frame 0.
PATIENT_S = 10.0
PATIENT_RESET_S = 30.0
PATIENT_TICKS = 10**6
"""The fake rig's drive watchdog where it is not under test (ticks)."""
"""The reset's wait for the fake rig's first frame where that wait is not under test (s)."""


def code_for(sequence: int) -> int:
    """The DAC code the test's host loop commands for frame ``sequence`` (spans the range)."""
    return (sequence * 37) % 4001 - 2000


def observed_code(k: int) -> int:
    """The DAC code the fake rig's own controller applies at tick k (observe mode)."""
    return (k * 13) % 2001 - 1000


def rig_alpha_rad(k: int) -> float:
    """The fake rig's crank angle at tick k: swings across 0, so the 24-bit counter wraps."""
    return 0.05 * math.sin(0.05 * k)


class FakeRig:
    """A rig in a thread: one frame per tick from its own clock, a drive, a record of commands.

    Its datagrams in go through the project's rig side of the handshake
    (:class:`~hil.emulator_intake.CommandIntake`): it ticks from the moment a host opened a
    session, and sends its frames to that host, in that session, with its key.

    The drive follows docs/protocol.md: ENABLE / STOP / CLEAR_TRIP, the code of the newest valid
    command applied while enabled, and a watchdog that trips after 20 ms without a valid command,
    counted in ticks (10) so that a stall of the test's thread is not taken for host silence.
    In ``lockstep`` the rig also waits (up to 1 s) for the command answering its last frame
    before it sends the next: a stall of a loaded test runner then delays the exchange instead of
    making the host skip frames, and the delay is measured (:meth:`latency_ns`), not hidden.

    ``clocks``: tick -> function of t_k giving the clock that tick's frame carries instead (a
    rig whose clock jumps).
    ``watchdog_ticks``: the drive's watchdog (patient where it is not under test: a loaded
    test process can hold the host's thread up past 1 s, the lockstep wait).
    ``silent``: ticks whose frame is not sent and whose commands do not reach the drive (the
    link is down both ways; the commands are still recorded for the test).  ``withhold_every``:
    every n-th frame is held back and queued in ``withheld`` once its successor is out (for the
    fuzzer to send late: a reordered frame).
    """

    def __init__(self, *, key=None, observe=False, lockstep=True, silent=range(0),
                 withhold_every=0, watchdog_ticks=DRIVE_WATCHDOG_TICKS, clocks=None):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.intake = CommandIntake(key, send=lambda data, to: self.sock.sendto(data, to) > 0)
        self._count(0)     # the signal chain's first call imports numpy.ma (>1 s on a loaded
        #                    runner): here, not in the rig's thread while the host waits
        self.url = f"udp://127.0.0.1:{self.sock.getsockname()[1]}"
        self.key, self.observe, self.lockstep = key, observe, lockstep
        self.silent, self.withhold_every = silent, withhold_every
        self.watchdog_ticks = watchdog_ticks
        self.clocks = clocks or {}
        self.sent = []              # (monotonic ns, Frame) of every frame sent, in order
        self.commands = []          # (monotonic ns, Command, reached the drive)
        self.bad_commands = 0
        self.recent = deque(maxlen=256)   # datagrams of sent frames
        self.withheld = queue.SimpleQueue()
        self.ticks = threading.Semaphore(0)
        self.error = None
        self._stop = threading.Event()
        self._thread = None
        self._answered = -1
        self.enabled = observe
        self.tripped = False
        self._code, self._applied, self._starving = 0, None, 0

    def start(self) -> "FakeRig":
        self._thread = threading.Thread(target=self._run, name="fake-rig", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self.sock.close()
        assert self.error is None, self.error

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def latency_ns(self) -> dict:
        """Per frame sequence: first answering command's arrival minus the frame's send (ns)."""
        sent = {f.sequence: t for t, f in self.sent}
        out = {}
        for t, c, _ in self.commands:
            if c.frame_sequence in sent and c.frame_sequence not in out:
                out[c.frame_sequence] = t - sent[c.frame_sequence]
        return out

    def _run(self) -> None:
        try:
            self._ticks()
        except BaseException as exc:  # reported by close(), not lost in the thread
            self.error = exc

    @property
    def frame_key(self):
        return self.intake.frame_key

    def _ticks(self) -> None:
        while self.intake.session is None:              # the host opens the session
            if self._stop.is_set():
                return
            self._serve(time.monotonic_ns() + 5_000_000, True)
        # the frames carry the rig's tick times t_k = t_0 + k T (docs/protocol.md, section 7),
        # whatever the thread's own lateness (a late frame is late, its clock is t_k)
        t0_ns = t_ns = time.monotonic_ns()
        held = None
        for k in range(10**9):
            if self._stop.is_set():
                return
            up = k not in self.silent
            self._starving += 1
            if self.enabled and not self.observe and self._starving > self.watchdog_ticks:
                self.enabled, self.tripped = False, True
            sent = False
            if up:
                clock_ns = self.clocks.get(k, lambda t: t)(t0_ns + k * T_NS)
                data = encode(self._frame(k, clock_ns), self.frame_key)
                if self.withhold_every and k % self.withhold_every == self.withhold_every - 1:
                    held = data
                else:
                    sent_ns = time.monotonic_ns()   # before: sendto lets the host run
                    self.sock.sendto(data, self.intake.peer.sockaddr)
                    self.sent.append((sent_ns, decode_frame(data, self.frame_key)))
                    self.recent.append(data)
                    if held is not None:
                        self.withheld.put(held)
                        held = None
                    self.ticks.release()
                    sent = True
            self._serve(t_ns + T_NS, up)
            if sent and self.lockstep:
                self._serve(time.monotonic_ns() + LOCKSTEP_WAIT_NS, up, answering=k)
            t_ns = max(t_ns + T_NS, time.monotonic_ns())

    def _frame(self, k: int, clock_ns: int) -> Frame:
        status = S.EMULATOR | (S.DRIVE_ENABLED if self.enabled else 0) | (
            S.WATCHDOG_TRIPPED if self.tripped else 0)
        session = self.intake.session
        if self.observe:
            return Frame(k, clock_ns, self._count(k), k % 2001 - 1000, -(k % 1001),
                         observed_code(k), 0, 100 + k, status | S.OBSERVE_MODE, session=session)
        applied = self.enabled and self._applied is not None
        return Frame(k, clock_ns, self._count(k), k % 2001 - 1000, -(k % 1001),
                     self._code if self.enabled else 0, self._applied if applied else 0, 0,
                     status | (S.COMMAND_APPLIED if applied else 0), session=session)

    @staticmethod
    def _count(k: int) -> int:
        return encoder_count(encoder_sectors(rig_alpha_rad(k), SIGNALS), SIGNALS)

    def _serve(self, until_ns: int, up: bool, answering: int | None = None) -> None:
        """Take commands until ``until_ns``, or until the one answering frame ``answering``."""
        while not self._stop.is_set():
            if answering is not None and self._answered >= answering:
                return
            remaining_ns = until_ns - time.monotonic_ns()
            if remaining_ns <= 0:
                return
            readable, _, _ = select.select((self.sock,), (), (),
                                           min(remaining_ns, 5_000_000) / 1e9)
            if not readable:
                continue
            data, sender = self.sock.recvfrom(256)
            now = time.monotonic_ns()
            refused = sum(self.intake.rejected.values())
            command = self.intake.take(data, sender, now)
            if command is None:
                self.bad_commands += sum(self.intake.rejected.values()) - refused
                continue
            self.commands.append((now, command, up))
            if up:
                self._answered = max(self._answered, command.frame_sequence)
                self._apply(command)

    def _apply(self, command) -> None:
        bits = command.command_bits
        if C.CLEAR_TRIP in bits:
            self.tripped = False
        if C.STOP in bits:
            self.enabled = False
        elif C.ENABLE in bits and not self.tripped:
            self.enabled = True
        self._code, self._applied, self._starving = command.dac_code, command.sequence, 0


def start(rig: FakeRig, **adapter_options):
    """A link and an adapter talking to ``rig``, and the rig started towards the link (the
    reset's wait for the first frame made generous: a thread of a loaded test process may
    take seconds to send it, and the wait is not under test)."""
    link = RigLink(rig.url, key=adapter_options.pop("key", None))
    adapter_options.setdefault("reset_timeout_s", PATIENT_RESET_S)
    adapter = RigAdapter(link, SIGNALS, **adapter_options)
    rig.start()
    return link, adapter


def drive(adapter: RigAdapter, until, max_ticks: int = 3000) -> list:
    """The test's host loop: reset, then command code_for(frame) each tick until ``until()``.

    Returns (fresh, frame sequence) of every advance.
    """
    adapter.reset(0.0)
    seen = []
    for _ in range(max_ticks):
        if until():
            break
        adapter.advance(dac_to_torque(code_for(adapter.frame.sequence), SIGNALS), T)
        seen.append((adapter.frame_is_fresh, adapter.frame.sequence))
    return seen


def answers(rig: FakeRig) -> list:
    """The commands that reached the rig's drive, without the hellos of a reset that waited
    for the first frame (numbered first in the host's stream: frame 0, code 0, no bits)."""
    up = [c for _, c, up in rig.commands if up]
    hellos = 0
    while hellos < len(up) and (up[hellos].frame_sequence, up[hellos].dac_code,
                                up[hellos].command_bits) == (0, 0, C(0)):
        hellos += 1
    return up[hellos:] if hellos < len(up) else up


# --- control mode --------------------------------------------------------------------------------

def test_control_mode_answers_every_frame_with_the_commanded_code():
    with FakeRig(watchdog_ticks=PATIENT_TICKS) as rig, RigLink(rig.url) as link:
        adapter = RigAdapter(link, SIGNALS, silence_s=PATIENT_S, reset_timeout_s=PATIENT_RESET_S)
        assert isinstance(adapter, Plant)
        # the heap frozen as the host's paced loop runs it (hil.realtime), from before the rig's
        # first frame: the lockstep rig waits 1 s for each answer before it sends its next
        # frame, and neither the collection before the freeze (0.2-1 s of the suite's heap) nor
        # a compile of the signal chain (the adapter warms it when built) may fall between the
        # reset and the first answer -- frame 1 would show the drive still disabled, and the
        # host would rightly repeat its ENABLE
        with frozen_heap():
            rig.start()
            m0 = adapter.reset(0.0)
            first = adapter.frame
            assert adapter.holding_torque_nm == 0.0      # drive disabled until the first command
            assert m0.t_s == 0.0 and adapter.frame_is_fresh
            measurements = [(adapter.frame, m0)]
            for _ in range(250):
                code = code_for(adapter.frame.sequence)
                m = adapter.advance(dac_to_torque(code, SIGNALS), T)
                measurements.append((adapter.frame, m))
        counters = link.counters
    sent = [f.sequence for _, f in rig.sent]
    taken = [f.sequence for f, _ in measurements]
    assert taken == list(range(first.sequence, first.sequence + 251))
    assert taken == sent[sent.index(first.sequence):][:251]
    commands = answers(rig)
    assert [c.frame_sequence for c in commands] == taken[:-1]        # one per frame, in order
    assert [c.dac_code for c in commands] == [code_for(s) for s in taken[:-1]]
    assert commands[0].command_bits == C.ENABLE | C.CLEAR_TRIP
    assert all(c.command_bits == C(0) for c in commands[1:]), [
        (c.frame_sequence, c.command_bits) for c in commands[1:] if c.command_bits != C(0)]
    assert counters.n_dropped == 0 and counters.gaps == 0 and counters.sent == 250
    for (frame, m), command in zip(measurements[1:], commands):
        # the rig applied the command answering the previous frame, and says so
        assert S.COMMAND_APPLIED in frame.status and frame.command_sequence == command.sequence
        assert frame.dac_code == command.dac_code
        assert m.alpha_rad == sectors_to_rad(encoder_sectors(rig_alpha_rad(frame.sequence),
                                                             SIGNALS), SIGNALS)
        assert m.c1_per_m == adc_to_curvature(frame.adc_c1, 1, SIGNALS)
        assert m.c3_per_m == adc_to_curvature(frame.adc_c3, 3, SIGNALS)
        assert math.isnan(m.c2_per_m)
        assert m.t_s == (frame.clock_ns - first.clock_ns) / 1e9
    assert adapter.applied_torque_nm == dac_to_torque(commands[-1].dac_code, SIGNALS)
    assert adapter.n_steps == 250 and adapter.t_s == pytest.approx(m.t_s, abs=1e-12)
    timing = adapter.timing
    assert timing.n_commands == 250 and timing.n_window == 250
    assert timing.compute_p50_us <= timing.compute_p99_us <= timing.compute_max_us
    assert adapter.events == ()
    assert math.isnan(adapter.sensors.drive_alpha_rad)


def test_the_adapter_compiles_its_signal_chain_when_built_not_at_the_first_frame():
    """Built, the adapter has its host-side kernels compiled (in a fresh process, so nothing
    else compiled them): cold, they took 0.74-0.98 s at the rig's first frame (a real drive's
    20 ms watchdog trips on such a first answer; a lockstep rig ticks on without it)."""
    code = ("from hil.adapter import RigAdapter\n"
            "from hil.link import RigLink\n"
            "from hil import signals as s\n"
            "from model_builder.spec_text import DEFAULT_SPEC_PATH\n"
            "kernels = (s.unwrap_count_k, s.adc_to_curvature_k, s.torque_to_dac_k, "
            "s.dac_to_torque_k)\n"
            "before = [len(k.signatures) for k in kernels]\n"
            "with RigLink('udp://127.0.0.1:9') as link:\n"
            "    RigAdapter(link, s.load_signal_config(DEFAULT_SPEC_PATH))\n"
            "print(before, [len(k.signatures) for k in kernels])\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=True).stdout
    assert out.split() == "[0, 0, 0, 0] [1, 1, 1, 1]".split(), out


def test_the_control_loop_runs_on_the_adapter():
    """The shared loop, unchanged: plant = the adapter, sensors = its cards' frames."""
    spec = load_spec()
    controller = PaperController(load_controller_config(DEFAULT_SPEC_PATH), spec)
    with FakeRig(watchdog_ticks=PATIENT_TICKS) as rig:
        link, adapter = start(rig, silence_s=PATIENT_S)
        with link:
            loop = ControlLoop(adapter, controller, SIGNALS, StepReference(0.0, 0.1, 0.02),
                               sensors=adapter.sensors)
            loop.reset(0.0)
            records = loop.run(40)
    by_sequence = {f.sequence: f for _, f in rig.sent}
    commands = answers(rig)
    assert len(commands) == 40
    for record, command in zip(records, commands):
        frame = by_sequence[command.frame_sequence]
        assert (record.frame.encoder_count, record.frame.adc_c1, record.frame.adc_c3) == (
            frame.encoder_count, frame.adc_c1, frame.adc_c3)
        assert record.dac_code == command.dac_code
        assert math.isnan(record.drive_alpha_rad)
    assert loop.status == "running"


# --- the link on its own -------------------------------------------------------------------------

SESSION = 0x5EED0001


def _frame(k, clock_ns=None, **changes):
    fields = dict(sequence=k, clock_ns=1_000 + k * T_NS if clock_ns is None else clock_ns,
                  encoder_count=k, adc_c1=0, adc_c3=0, dac_code=0, command_sequence=0,
                  reference_sectors=0, status=S(0), session=SESSION) | changes
    return Frame(**fields)


def open_by_hand(link: RigLink, rig: socket.socket, session: int = SESSION) -> tuple:
    """The rig's side of an unkeyed handshake, written from docs/protocol.md 5.1: the host's
    hello read, a challenge of ``session`` sent, the host's answer read.  The host's address."""
    link.begin_session()
    link.send_hello()
    data, host = rig.recvfrom(256)
    hello = decode(data, {3}, lambda msg_type, s: None)
    assert isinstance(hello, Hello), hello
    rig.sendto(encode(Challenge(0, 1, hello.host_nonce, bytes(16), session=session)), host)
    assert link.receive(0.5) is None                  # the challenge is taken and answered
    answer, _ = rig.recvfrom(256)
    assert answer[3] == 5 and answer[6:10] == session.to_bytes(4, "little")
    return host


def test_link_drain_returns_the_newest_and_counts_the_rest():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rig, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger:
        rig.bind(("127.0.0.1", 0))
        stranger.bind(("127.0.0.1", 0))
        with RigLink(f"udp://127.0.0.1:{rig.getsockname()[1]}") as link:
            assert link.receive(0.0) is None
            host = open_by_hand(link, rig)
            assert link.counters.challenges == 1 and link.session == SESSION
            for k in (0, 1, 2):
                rig.sendto(encode_frame(_frame(k)), host)
            assert link.receive(0.5).sequence == 2
            assert link.counters.received == 3 and link.counters.superseded == 2
            assert [f.sequence for f in link.passed_over] == [0, 1]   # still measurements
            for data in (encode_frame(_frame(6)), encode_frame(_frame(4)),
                         encode_frame(_frame(6)), b"junk", encode_frame(_frame(7, clock_ns=1)),
                         encode_frame(_frame(9, session=SESSION + 1)),
                         encode(Challenge(1, 2, bytes(16), bytes(16), session=SESSION + 1)),
                         encode(Refuse(2, 3, bytes(16), RefuseReason.BUSY))):
                rig.sendto(data, host)
            stranger.sendto(encode_frame(_frame(8)), host)
            assert link.receive(0.5).sequence == 6
            time.sleep(0.05)                      # let every datagram reach the socket
            assert link.receive(0.0) is None
            counters = link.counters
    assert (counters.gaps, counters.missing) == (1, 3)       # 3, 4, 5 skipped after 2
    # another session's frame; a challenge and a refusal once the session is established
    expected = dict.fromkeys(REJECT_REASONS, 0) | {"out_of_order": 1, "duplicate": 1,
                                                    "size": 1, "stale": 1, "source": 1,
                                                    "session": 3}
    assert counters.dropped == expected and counters.n_dropped == 8
    assert counters.challenges == 1 and counters.refusals == 0
    assert counters.last_drop.reason == "source"


def test_receive_waits_its_timeout_and_no_longer(monkeypatch):
    """On a quiet socket ``receive(t)`` waits until its deadline and returns None.  Checked on a
    fake clock that the wait advances (the wall clock is not measured): the waits add up to t,
    and ``receive(0)`` does not wait."""
    clock_ns, waits_s = [10**12], []

    def wait(readable, writable, errors, timeout_s):
        waits_s.append(timeout_s)
        clock_ns[0] += round(timeout_s * 1e9)
        return [], [], []

    with RigLink("udp://127.0.0.1:9") as link:
        monkeypatch.setattr(link_module, "time", SimpleNamespace(monotonic_ns=lambda: clock_ns[0]))
        monkeypatch.setattr(link_module, "select", SimpleNamespace(select=wait))
        assert link.receive(0.02) is None
        assert waits_s == [pytest.approx(0.02, abs=1e-9)]
        assert link.receive(0.0) is None and len(waits_s) == 1
    with pytest.raises(RigError, match="closed"):
        link.receive(0.0)


# --- a rig whose clock jumps ----------------------------------------------------------------------

# One frame each with its clock 1 s ahead, 2^40 ns ahead, and at 2^63 ns (issue 20): each is
# refused as clock-jump, counted, and changes nothing (the frames after it are not stale).
CLOCK_JUMPS = {40: lambda t: t + 10**9, 41: lambda t: t + 2**40, 42: lambda t: 2**63}


def test_a_clock_more_than_half_a_period_from_its_sequence_is_refused_and_changes_nothing():
    guard = ReplayGuard(period_ns=T_NS)
    assert guard.check(10, 5 * T_NS).first
    assert guard.check(11, 6 * T_NS + T_NS // 2).gap == 0     # half a period off: that tick
    late = guard.check(12, 7 * T_NS + T_NS + 1)               # a period and more after it
    assert isinstance(late, Reject) and late.reason == "clock-jump"
    assert guard.check(12, 7 * T_NS + T_NS // 2).gap == 0      # nothing was changed by it
    assert guard.check(15, 10 * T_NS + T_NS // 2).gap == 2     # frames lost: a gap
    slow = guard.check(17, 11 * T_NS)                          # 2 ahead, its clock 1 T on
    assert isinstance(slow, Reject) and slow.reason == "clock-jump"
    unruled = ReplayGuard()                                   # commands: any later clock
    assert unruled.check(1, 1).first and unruled.check(3, 10**18).gap == 1


def test_a_frame_whose_clock_jumps_is_dropped_and_counted_and_the_loop_goes_on():
    with FakeRig(clocks=CLOCK_JUMPS, watchdog_ticks=PATIENT_TICKS) as rig:
        link, adapter = start(rig, silence_s=PATIENT_S)
        with link:
            seen = drive(adapter, lambda: adapter.frame.sequence >= 120)
            counters = link.counters
    taken = [sequence for fresh, sequence in seen if fresh]
    assert counters.dropped["clock-jump"] == 3 and counters.n_dropped == 3
    assert not {40, 41, 42} & set(taken) and {39, 43} <= set(taken)
    assert (counters.gaps, counters.missing) == (1, 3)
    assert adapter.frame.sequence >= 120                      # the loop went on
    assert adapter.t_s == (adapter.frame.sequence - adapter.first_sequence) * T_NS / 1e9
    assert adapter.events == ()


def test_the_lockstep_run_goes_on_to_its_duration_past_clock_jumps():
    """Before issue 20 the run's time was the frames' clock: one frame at 2^63 ns ended a run
    as completed at 9.2e9 s.  Its time is the frames' sequence now, and such a frame is
    dropped: the run goes on to its duration."""
    configuration = load_configuration()
    with FakeRig(clocks=CLOCK_JUMPS, watchdog_ticks=PATIENT_TICKS) as rig:
        link, adapter = start(rig, silence_s=PATIENT_S)
        with link:
            run = run_lockstep(configuration, adapter, duration_s=0.4)
            counters = link.counters
    assert run.status == "completed" and counters.dropped["clock-jump"] == 3
    t = run.column("t_s")
    assert t[-1] >= 0.4 and t[-1] == (adapter.frame.sequence - adapter.first_sequence) * T_NS / 1e9
    # every frame read is in the record, but those the reset passed over to start from the
    # newest (the fake rig streams before the host reads)
    assert len(t) == counters.received - adapter.before_start
    assert np.all(np.diff(t) > 0)


# --- fuzz ----------------------------------------------------------------------------------------

# A generous bound on the time from a genuine frame's send to its answer's arrival at the rig.
# The rig's contract is 1 ms; but the host loop, the fake rig and the fuzzer are three Python
# threads on one GIL, on a runner whose other load is not ours, and single stalls of 20-75 ms
# were measured here under a load average of 4.5.  0.25 s is over 3x the worst stall seen and
# still a small part of the run: a drain that fell behind the flood (10,000 datagrams, ~0.2 s of
# decoding) or a frame left unanswered (the rig waits 1 s for it) exceeds it.
ANSWER_BOUND_NS = 250_000_000
N_FUZZ = 10_000
FUZZ_BATCH = 40
FUZZ_OUTSTANDING = 400
"""Datagrams the fuzzer lets the host leave unread before it throws more: well under what the
link's receive buffer holds (~1000, :data:`hil.link.RECEIVE_BUFFER_BYTES`).  A batch per frame
with no such bound overran the buffer when a loaded machine held the host's thread up (a
``make test`` at load 5: 9,065 counted of 10,029 thrown); the kernel drops those before the
host can count them, and this test is of the host's count, not of the kernel's buffer."""


def forge(payload, *, sequence, key, session, clock_ns=1):
    """A frame datagram built by hand from the document (any field values), MAC and CRC right."""
    body = struct.pack(FRAME_FORMAT, b"FB", 2, 1, 1 if key is not None else 0, 0, session,
                       sequence, clock_ns, *payload)
    if key is not None:
        body += key.mac(body)
    return body + struct.pack("<I", zlib.crc32(body, zlib.crc32(FRAME_TEXT)))


OUT_OF_RANGE = [
    (2**24, 0, 0, 0, 0, 0, 0), (5, 2048, 0, 0, 0, 0, 0), (5, 0, -2049, 0, 0, 0, 0),
    (5, 0, 0, 7, 0, 0, 0),                                    # torque with the drive disabled
    (5, 0, 0, 0, 0, 0, 1 << 9), (5, 0, 0, 0, 0, 3, 0),        # reserved bit; stray reference
    (5, 0, 0, 0, 4, 0, 0),                                    # a command named, none applied
]


class Fuzzer:
    """Throws malformed, replayed, reordered and foreign datagrams at the host: a thread.

    One batch per genuine frame.  Every datagram's fate is predicted: the reason of section 4 of
    docs/protocol.md for a host with an established session (computed here with the session's
    keys and the host's rules written from the document; datagrams that would be taken are
    never sent), ``source`` for the foreign socket, and one of duplicate/stale/out_of_order for
    copies of genuine frames.  ``counted()`` is how many the host has dropped so far: the fuzzer
    keeps at most :data:`FUZZ_OUTSTANDING` of its datagrams unread.
    """

    KINDS = ("random", "truncated", "flipped", "bad_mac", "unauthenticated", "range",
             "replayed", "reordered", "foreign", "old_session", "handshake")

    def __init__(self, rig: FakeRig, target: tuple, key, seed: int,
                 counted: Callable[[], int]) -> None:
        self.rig, self.target, self.key, self.counted = rig, target, key, counted
        self.other_key = session_keys(OTHER_KEY if key is not None else KEY, bytes(16),
                                      bytes(16)).rig_to_host
        self.rng = random.Random(seed)
        self.foreign = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.foreign.bind(("127.0.0.1", 0))
        self.expected = Counter()
        self.by_kind = Counter()
        self.thrown = 0
        self.done = threading.Event()
        self.error = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="fuzzer", daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.foreign.close()
        assert self.error is None, self.error

    def _run(self) -> None:
        try:
            while self.thrown < N_FUZZ and not self._stop.is_set():
                if self.thrown - self.counted() > FUZZ_OUTSTANDING - FUZZ_BATCH:
                    self._stop.wait(0.002)
                elif self.rig.ticks.acquire(timeout=0.05) and self.rig.recent:
                    for _ in range(FUZZ_BATCH):
                        self._throw(self.rng.choice(self.KINDS))
        except BaseException as exc:  # reported by the test, not lost in the thread
            self.error = exc
        finally:
            self.done.set()

    def _key_for(self, msg_type: int, session: int):
        """The host's session rules of docs/protocol.md section 4, once established."""
        if msg_type == 1 and session == self.rig.intake.session:
            return self.rig.frame_key
        return Reject("session", "not the session's frame")

    def _throw(self, kind: str) -> None:
        rng, genuine = self.rng, self.rig.recent[-1]
        session = self.rig.intake.session
        sock, data, fate = self.rig.sock, None, None
        if kind == "reordered":
            try:
                data, fate = self.rig.withheld.get_nowait(), "guard"
            except queue.Empty:
                kind = "replayed"
        if kind == "replayed":
            data, fate = rng.choice(self.rig.recent), "guard"
        elif kind == "foreign":
            sock, data, fate = self.foreign, genuine, "source"
        elif kind == "random":
            data = rng.randbytes(rng.randrange(0, 160))
        elif kind == "truncated":
            data = genuine[:rng.randrange(0, len(genuine))]
        elif kind == "flipped":
            bad = bytearray(genuine)
            for _ in range(rng.randint(1, 3)):
                bad[rng.randrange(len(bad))] ^= 1 << rng.randrange(8)
            data = bytes(bad)
        elif kind == "bad_mac":     # keyed host: another key; keyless host: any MAC at all
            data = encode_frame(_frame(rng.randrange(2**32), encoder_count=5, session=session),
                                self.other_key)
        elif kind == "unauthenticated" and self.key is not None:
            data = encode_frame(_frame(rng.randrange(2**32), encoder_count=5, session=session))
        elif kind == "range":
            data = forge(rng.choice(OUT_OF_RANGE), sequence=rng.randrange(2**32),
                         key=self.rig.frame_key, session=session)
        elif kind == "old_session":
            other = session ^ 1 << rng.randrange(32)
            data = encode_frame(_frame(rng.randrange(2**32), encoder_count=5, session=other),
                                self.rig.frame_key)
        elif kind == "handshake":   # a challenge or a refusal after the session's first frame
            data = encode(rng.choice([Challenge(0, 1, bytes(16), bytes(16), session=session),
                                      Refuse(0, 1, bytes(16), RefuseReason.BUSY)]),
                          handshake_key(self.key))
        if data is None:
            return
        if fate is None:
            verdict = decode(data, HOST_READS, self._key_for)
            if not isinstance(verdict, Reject):
                return
            fate = verdict.reason
        sock.sendto(data, self.target)
        self.expected[fate] += 1
        self.by_kind[kind] += 1
        self.thrown += 1


@pytest.mark.parametrize("key", [None, KEY], ids=["plain", "keyed"])
def test_fuzz_is_counted_by_reason_and_never_disturbs_the_loop(key):
    scheduling = schedstat(os.getpid())
    with FakeRig(key=key, withhold_every=25, watchdog_ticks=PATIENT_TICKS) as rig:
        link, adapter = start(rig, key=key, silence_s=PATIENT_S)
        with link, Fuzzer(rig, link.local.sockaddr, key, seed=947,
                               counted=lambda: link.counters.n_dropped) as fuzzer:
            extra = iter(range(10))
            drive(adapter, lambda: fuzzer.done.is_set() and next(extra, None) is None)
            rig.close()
            while link.receive(0.05) is not None:   # what is still queued
                pass
            counters = link.counters
    assert fuzzer.thrown >= N_FUZZ and set(fuzzer.by_kind) >= set(Fuzzer.KINDS) - (
        {"unauthenticated"} if key is None else set())
    dropped = counters.dropped
    assert counters.n_dropped == fuzzer.thrown                       # every one counted, once
    guard = ("duplicate", "stale", "out_of_order")
    assert sum(dropped[r] for r in guard) == fuzzer.expected["guard"]
    for reason in set(REJECT_REASONS) - set(guard):
        assert dropped[reason] == fuzzer.expected[reason], reason
    assert dropped["out_of_order"] > 0 and dropped["duplicate"] > 0
    sent = [f.sequence for _, f in rig.sent]
    assert counters.received == len(sent) and counters.superseded <= 10
    assert counters.gaps == counters.missing == len([s for s in sent if s % 25 == 0 and s])
    commands = answers(rig)
    answered = [c.frame_sequence for c in commands]
    assert answered == sent[:len(answered)] and len(answered) >= len(sent) - 12
    assert [c.dac_code for c in commands] == [code_for(s) for s in answered]
    assert rig.bad_commands == 0 and adapter.events == ()
    latency = sorted(rig.latency_ns().values())
    assert len(latency) == len(answered)
    judge_timing(latency[-1] <= ANSWER_BOUND_NS, f"the slowest answer took "
                 f"{latency[-1] / 1e6:.0f} ms (<= {ANSWER_BOUND_NS / 1e6:.0f} ms)",
                 too_busy(run_queue_wait(os.getpid(), scheduling), "the test's process"))


# --- host watchdog -------------------------------------------------------------------------------

class ScriptedLink:
    """A link on a virtual clock (ns): frames arrive at scripted times; ``receive`` jumps there.

    It offers what :class:`RigAdapter` uses of a :class:`RigLink`, so that the watchdog's timing
    is checked exactly, free of the scheduler.
    """

    def __init__(self, arrivals) -> None:
        self.rig = parse_rig_url("udp://127.0.0.1:9")
        self.now_ns = self.arrival_ns = 0
        self.passed_over = ()
        self.sent, self.hellos, self.keepalives = [], [], []
        self.refusal = None
        self._arrivals = deque(arrivals)
        self.counters = LinkCounters(0, 0, dict.fromkeys(REJECT_REASONS, 0), 0, 0, 0, 0, None)

    def clock_ns(self) -> int:
        return self.now_ns

    def begin_session(self) -> None:
        pass

    def send_hello(self) -> bool:
        self.hellos.append(self.now_ns)
        return True

    def send_keepalive(self, frame_sequence):
        self.keepalives.append((self.now_ns, frame_sequence))

    def receive(self, timeout_s: float):
        deadline_ns = self.now_ns + round(timeout_s * 1e9)
        newest = None
        while self._arrivals and self._arrivals[0][0] <= max(self.now_ns, deadline_ns):
            self.arrival_ns, newest = self._arrivals.popleft()
            # the rig names the newest command it had as the one its code came from
            newest = replace(newest, command_sequence=max(len(self.sent) - 1, 0))
            if self.arrival_ns > self.now_ns:
                self.now_ns = self.arrival_ns
                break
        if newest is None:
            self.now_ns = max(self.now_ns, deadline_ns)
        return newest

    def send_command(self, frame_sequence, dac_code, bits=C(0)):
        self.sent.append((self.now_ns, frame_sequence, dac_code, C(bits)))
        return Command(len(self.sent) - 1, self.now_ns, frame_sequence, dac_code, C(bits))


def _scripted(mode: str):
    """Frames 0-19 every T, 25 ticks (50 ms) of silence, then 45-69, each arriving 50 µs after
    its tick.  In control mode the drive is disabled at 0 (before the first command), tripped at
    45 (its watchdog, during the silence), enabled again from 46, disabled without a trip at 60.
    """
    base = S.OBSERVE_MODE | S.DRIVE_ENABLED if mode == "observe" else S.DRIVE_ENABLED
    frames = []
    for k in [*range(20), *range(45, 70)]:
        status = (base if mode == "observe" else S.WATCHDOG_TRIPPED if k == 45 else
                  S(0) if k == 0 or k >= 60 else base)
        code = 100 if S.DRIVE_ENABLED in status else 0
        frames.append((k * T_NS + 50_000, _frame(k, clock_ns=k * T_NS, dac_code=code,
                                                status=status)))
    return frames


@pytest.mark.parametrize("mode", ["control", "observe"])
def test_watchdog_timing_on_a_virtual_clock(mode):
    link = ScriptedLink(_scripted(mode))
    adapter = RigAdapter(link, SIGNALS, mode=mode, clock_ns=link.clock_ns)
    adapter.reset(0.0)
    with pytest.raises(ArgumentError, match="dt_s.*rig's tick 0.002 s"):
        adapter.advance(0.0, 1e-3)
    ticks = []
    while adapter.frame.sequence < 69:
        link.now_ns += 300_000 if adapter.frame.sequence != 50 else 1_500_000   # host compute
        m = adapter.advance(1.0, T)
        ticks.append((link.now_ns, adapter.frame_is_fresh, adapter.frame.sequence, m.t_s))
    last_ns = 19 * T_NS + 50_000
    stale = [t for t in ticks if not t[1]]
    assert [t[0] - last_ns for t in stale] == [10_000_000 + i * T_NS for i in range(21)]
    assert all(t[2] == 19 and t[3] == 19 * T for t in stale)       # the last measurement, held
    kinds = [(e.kind, e.frame_sequence) for e in adapter.events]
    silent, resumed = adapter.events[:2]
    # one time base: the rig time of the frame (19 T, the last before the silence), the host's
    # time beside it (10 ms after frame 19 arrived 50 us after its tick)
    assert silent.silence_s == HOST_SILENCE_S and silent.t_s == 19 * T_NS / 1e9
    assert silent.host_t_s == pytest.approx(0.048)
    assert resumed.silence_s == pytest.approx(26 * T, abs=1e-12)
    assert resumed.t_s == 45 * T_NS / 1e9
    assert link.hellos == [0]                          # the reset says hello at once
    if mode == "observe":
        assert kinds == [("rig-silent", 19), ("rig-resumed", 45)] and link.sent == []
        # a keepalive at the first tick 100 ms or more after the reset's frame: frame 50's,
        # whose host compute took 1.5 ms
        assert link.keepalives == [(50 * T_NS + 50_000 + 1_500_000, 50)]
        assert KEEPALIVE_INTERVAL_S == 0.1
        return
    assert link.keepalives == []
    assert kinds == [("rig-silent", 19), ("rig-resumed", 45), ("drive-tripped", 45),
                     ("drive-disabled", 60)]
    by_frame = {}
    for t_ns, sequence, code, bits in link.sent:
        by_frame.setdefault(sequence, []).append((t_ns, code, bits))
    zeros = by_frame[19][1:]
    assert [t - last_ns for t, _, _ in zeros] == [10_000_000 + i * T_NS for i in range(21)]
    assert all(code == 0 and bits == C.STOP for _, code, bits in zeros)     # the safe state
    answer = {s: v[0] for s, v in by_frame.items()}
    assert answer[0][2] == C.ENABLE | C.CLEAR_TRIP and answer[1][2] == C(0)
    assert answer[45][2] == C.ENABLE | C.CLEAR_TRIP and answer[46][2] == C(0)
    assert all(answer[k][2] == C(0) for k in range(60, 69))   # disabled by someone else: left so
    assert answer[45][1] == round(1.0 / SIGNALS.torque_lsb_nm)
    timing = adapter.timing
    assert timing.n_commands == 44 and timing.late_commands == 1
    assert timing.compute_p50_us == pytest.approx(300.0) and timing.compute_max_us == 1500.0


def test_watchdog_over_udp_zero_torque_then_resume():
    with FakeRig(silent=range(100, 125)) as rig:
        link, adapter = start(rig)
        with link:
            seen = drive(adapter, lambda: adapter.frame.sequence >= 150)
    events = adapter.events
    silent = next(e for e in events if e.kind == "rig-silent" and e.frame_sequence == 99)
    resumed = next(e for e in events if e.kind == "rig-resumed" and e.frame_sequence == 125)
    assert silent.silence_s >= HOST_SILENCE_S
    assert resumed.t_s - silent.t_s == pytest.approx(26 * T)     # rig time: 25 frames lost
    assert any(e.kind == "drive-tripped" and e.frame_sequence == 125 for e in events)
    assert (False, 99) in seen                                   # advance came back while silent
    sent_ns = {f.sequence: t for t, f in rig.sent}
    down = [c for _, c, up in rig.commands if not up]
    assert down and all(c.frame_sequence == 99 and c.dac_code == 0 and c.command_bits == C.STOP
                        for c in down)
    assert sent_ns[99] + 10_000_000 <= down[0].clock_ns < sent_ns[125]
    assert all(b.clock_ns - a.clock_ns >= 0.9 * T_NS for a, b in zip(down, down[1:]))
    after = [c for c in answers(rig) if c.frame_sequence >= 125]
    assert [c.frame_sequence for c in after] == list(range(125, 125 + len(after)))
    assert [c.dac_code for c in after] == [code_for(c.frame_sequence) for c in after]
    assert after[0].command_bits == C.ENABLE | C.CLEAR_TRIP
    frames_after = [f for _, f in rig.sent if f.sequence > 125]
    assert frames_after and all(S.DRIVE_ENABLED in f.status for f in frames_after)


# --- keys, endpoints, modes ----------------------------------------------------------------------

@pytest.mark.parametrize("rig_key, host_key, reason", [
    (OTHER_KEY, KEY, "auth"), (KEY, None, "unauthenticated"), (None, KEY, "auth")])
def test_a_host_without_the_rigs_key_opens_no_session(rig_key, host_key, reason):
    """The rig answers no hello it cannot verify (section 5.4): the host hears nothing, and says
    how many hellos went unanswered."""
    with FakeRig(key=rig_key, lockstep=False) as rig:
        link, adapter = start(rig, key=host_key, reset_timeout_s=0.25)
        with link:
            with pytest.raises(RigTimeoutError, match=(
                    r"^no frame from udp://127\.0\.0\.1:\d+ within 0\.25 s \(3 hellos "
                    r"unanswered: is the rig there, speaking protocol v2, with the same key")):
                adapter.reset(0.0)
            rig.close()
            counters = link.counters
    assert adapter.status == "failed"
    assert rig.intake.rejected[reason] == sum(rig.intake.rejected.values()) == counters.hellos
    assert rig.sent == [] and rig.intake.sessions == []
    assert counters.received == counters.n_dropped == counters.sent == 0


def test_non_loopback_is_refused_before_any_socket_exists(monkeypatch):
    made = []

    class NoSocket(Exception):
        pass

    def no_socket(*args, **kwargs):
        made.append(args)
        raise NoSocket

    far = str(ipaddress.IPv4Address(10 << 24 | 5))       # never sent to: no socket can exist
    monkeypatch.setattr(socket, "socket", no_socket)
    with pytest.raises(ProtocolConfigError,
                       match=rf"^--rig udp://{far}:9000: .*not a loopback.*needs --key-file$"):
        RigLink(f"udp://{far}:9000")
    with pytest.raises(ProtocolConfigError, match=rf"^--bind udp://{far}:0: .*needs --key-file"):
        RigLink("udp://127.0.0.1:9000", bind=f"udp://{far}:0")
    with pytest.raises(ProtocolConfigError, match="^--bind .*expected an IPv4 address"):
        RigLink("udp://127.0.0.1:9000", bind="udp://[::1]:0")
    with pytest.raises(ProtocolConfigError, match="not an IP address"):
        RigLink("udp://rig.example.org:9000")
    assert made == []
    with pytest.raises(NoSocket):            # with a key the policy lets it through
        RigLink(f"udp://{far}:9000", key=KEY)
    assert made == [(socket.AF_INET, socket.SOCK_DGRAM)]


def test_reset_without_a_rig_says_where_it_listened():
    assert RESET_TIMEOUT_S == 2.0
    with RigLink("udp://127.0.0.1:9") as link:
        adapter = RigAdapter(link, SIGNALS, reset_timeout_s=0.05)
        with pytest.raises(RigTimeoutError,
                           match=r"^no frame from udp://127\.0\.0\.1:9 within 0\.05 s \(1 hello "
                                 r"unanswered: is the rig there, speaking protocol v2, with the "
                                 r"same key\?\)$"):
            adapter.reset(0.0)
        with pytest.raises(PlantStateError, match="rig plant is failed: reset failed: no frame"):
            adapter.advance(0.0, T)


@pytest.mark.parametrize("observing, mode, match", [(True, "control", "use observe mode"),
                                                    (False, "observe", "use control mode")])
def test_the_adapter_mode_must_be_the_rigs(observing, mode, match):
    with FakeRig(observe=observing, lockstep=False) as rig:
        link, adapter = start(rig, mode=mode)
        with link, pytest.raises(RigError, match=match):
            adapter.reset(0.0)
    assert rig.commands == []


def test_observe_mode_listens_and_takes_the_torque_from_the_frames():
    with FakeRig(observe=True, lockstep=False) as rig:
        link, adapter = start(rig, mode="observe", silence_s=PATIENT_S)
        with link:
            adapter.reset(0.0)
            assert adapter.holding_torque_nm == dac_to_torque(
                observed_code(adapter.frame.sequence), SIGNALS)
            for _ in range(50):
                adapter.advance(5.0, T)                   # the host's torque: ignored
                assert adapter.applied_torque_nm == dac_to_torque(
                    observed_code(adapter.frame.sequence), SIGNALS) != 5.0
                assert adapter.frame.reference_sectors == 100 + adapter.frame.sequence
            counters = link.counters
    # the host's only commands are its keepalives: DAC 0, no bits, every 100 ms at least
    assert counters.sent == 0 and adapter.timing.n_commands == 0
    assert [(c.dac_code, c.command_bits) for _, c, _ in rig.commands] == [(0, C(0))] * len(
        rig.commands) and len(rig.commands) == counters.keepalives
