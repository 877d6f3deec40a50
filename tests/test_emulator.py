"""The rig emulator process on real UDP (127.0.0.1 only), driven by the project's own host side.

Each process test starts ``python -m twin.cli rig-emulator --port 0`` as a subprocess, reads the
port from its ready line and talks to it with :class:`~hil.link.RigLink` and
:class:`~hil.adapter.RigAdapter`.  The emulator's wait for commands is measured against the wall
clock, so the host here must answer each frame within 1 ms: it does (p99 ~0.3-0.4 ms measured on
this 2-core machine), and the assertions on applied commands leave room for the few ticks a
loaded runner makes late.  The rules of the receiving and sending sides are also checked in
process, on their pure state.
"""

import ipaddress
import json
import math
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from contextlib import contextmanager

import pytest

from controller.scheme import PaperController
from hil.adapter import RigAdapter
from hil.emulated_rig import EmulatedRig
from controller.references import BackAndForth
from hil.emulator import RigEmulator
from hil.emulator_intake import PEER_TIMEOUT_S, drive_requests
from hil.emulator_outbox import FrameOutbox
from hil.faults import parse_faults
from hil.link import RigLink
from hil.protocol import Command, CommandBits, FrameStatus, encode_command
from hil.session import HostHandshake
from hil.realtime import frozen_heap
from hil.rig_profile import load_rig_profile
from hil.signals import adc_to_curvature, dac_to_torque, rad_to_sectors
from model_builder.errors import PlantStateError
from model_builder.rigid import gravity_torque_nm
from twin.loop.configuration import load_configuration
from twin.loop.experiments import PAPER_STEP, warm_up
from twin.loop.discrete import ControlLoop
from load import either, emulator_too_busy, judge_timing, run_queue_wait, schedstat, too_busy

CONFIGURATION = load_configuration()
SIGNALS = CONFIGURATION.signals
T = CONFIGURATION.sampling_time_s
T_NS = 2_000_000
S, C = FrameStatus, CommandBits
HOLD_NM = gravity_torque_nm(CONFIGURATION.linkage, 0.0)
# The paper's step reference, as the emulator's observe mode repeats it (docs/protocol.md 10).
REFERENCE = BackAndForth(0.0, math.radians(45.0), 0.1, 2.0)
STRANGER_SEQUENCE = 10**9   # a stranger's command numbers: far from any the host reaches here
START_TIMEOUT_S = 60.0      # interpreter + Exudyn import + rig build; ~1 s measured
STOP_BOUND_S = 1.0          # "exits within 1 s" of SIGINT / SIGTERM / its parent's death
PATIENT_S = 5.0             # a wait for frames that is not under test (s)
PATIENT_STOP_S = 30.0       # how long a stop may take before the test gives up (s)


# --- the process -----------------------------------------------------------------------------

def _command(*args: str) -> list[str]:
    return [sys.executable, "-m", "twin.cli", "rig-emulator", "--port", "0", "--json", *args]


@contextmanager
def emulator(*args: str):
    """A running emulator process and its URL; killed (by pid) if the test leaves it running."""
    proc = subprocess.Popen(_command(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        yield proc, _ready_url(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate()


def _ready_url(proc) -> str:
    readable, _, _ = select.select((proc.stdout,), (), (), START_TIMEOUT_S)
    line = proc.stdout.readline() if readable else ""
    if not line.startswith("ready udp://127.0.0.1:"):
        proc.kill()
        _, err = proc.communicate()
        pytest.fail(f"no ready line from the emulator (got {line!r}); stderr:\n{err}")
    return line.split()[1]


def finish(proc, *, signum: int | None = None, timeout_s: float = 30.0) -> tuple[dict, str]:
    """Wait for the process to end (after ``signum``, if given): its JSON summary, stderr.

    Sent a signal, it must exit within :data:`STOP_BOUND_S`: judged unless the emulator was
    measured too busy for it (its run-queue wait before the signal)."""
    busy = too_busy(run_queue_wait(proc.pid), "the emulator") if signum is not None else None
    stopping = time.monotonic()
    if signum is not None:
        proc.send_signal(signum)
    out, err = proc.communicate(timeout=timeout_s)
    if signum is not None:
        stop_s = time.monotonic() - stopping
        judge_timing(stop_s <= STOP_BOUND_S, f"the emulator took {stop_s:.2f} s to exit after "
                     f"{signal.Signals(signum).name} (<= {STOP_BOUND_S:g} s)", busy)
    assert proc.returncode == 0, err
    assert "Traceback" not in err, err
    [line] = out.splitlines()            # after the ready line: the summary, one JSON line
    return json.loads(line), err


class RecordingLink(RigLink):
    """A :class:`RigLink` that keeps every command it sent (hellos apart)."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.commands: list[Command] = []

    def send_command(self, frame_sequence, dac_code, bits=C(0)):
        command = super().send_command(frame_sequence, dac_code, bits)
        if command is not None:
            self.commands.append(command)
        return command


def stranger_command(k: int, frame_sequence: int, bits: C, session: int) -> bytes:
    return encode_command(Command(STRANGER_SEQUENCE + k, time.monotonic_ns(), frame_sequence,
                                  -1234, bits, session=session))


def stranger_hello() -> bytes:
    handshake = HostHandshake()
    handshake.begin()
    return handshake.hello(time.monotonic_ns())


def adds_up(commands: dict, sessions: list) -> bool:
    """The summary's count identity (docs/protocol.md 10.5)."""
    return commands["datagrams"] == (commands["accepted"] + commands["challenges"]
                                     + len(sessions) + sum(commands["rejected"].values()))


def echoes(frames: list, commands: list[Command]) -> tuple[int, int]:
    """(frames that follow an answered frame, those naming that answer as applied, code too)."""
    answer = {c.frame_sequence: c for c in commands}
    following = applied = 0
    for previous, frame in zip(frames, frames[1:]):
        if frame.sequence != previous.sequence + 1 or previous.sequence not in answer:
            continue
        following += 1
        c = answer[previous.sequence]
        applied += (S.COMMAND_APPLIED in frame.status and frame.command_sequence == c.sequence
                    and frame.dac_code == c.dac_code)
    return following, applied


# --- control mode ------------------------------------------------------------------------------

def test_the_paper_controller_steps_the_emulated_rig_and_strangers_change_nothing():
    warm_up(CONFIGURATION)       # as the host does before it connects: nothing compiles in the loop
    scheduling = schedstat(os.getpid())
    with emulator("--duration", "2") as (proc, url), RecordingLink(url) as link, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger:
        stranger.bind(("127.0.0.1", 0))
        rig = link.rig.sockaddr
        adapter = RigAdapter(link, SIGNALS)
        loop = ControlLoop(adapter, PaperController(CONFIGURATION.controller,
                                                    CONFIGURATION.linkage),
                           SIGNALS, PAPER_STEP.reference(), sensors=adapter.sensors)
        # The heap frozen as the host's paced loop runs it, from before the reset: the full
        # collection that precedes the freeze can outlast the drive's 20 ms watchdog, and
        # between the reset and the first answer it would trip the drive.
        with frozen_heap():
            loop.reset(0.0)
            frames, records, n_stranger, n_hellos = [adapter.frame], [], 0, 0
            passed_over, stale_ticks = 0, 0
            for k in range(750):                                    # 1.5 s
                records.append(loop.tick())
                if adapter.frame_is_fresh:
                    frames.append(adapter.frame)
                    passed_over += len(adapter.passed_over)
                else:
                    stale_ticks += 1
                if adapter.frame.sequence >= 750:
                    continue         # the strangers only while the rig has 0.5 s to read them
                if k % 20 == 5:      # another host's hello: refused, busy
                    stranger.sendto(stranger_hello(), rig)
                    n_hellos += 1
                elif k % 20 == 15:   # a command of the live session from another port
                    stranger.sendto(stranger_command(n_stranger, adapter.frame.sequence,
                                                     C.ENABLE | C.CLEAR_TRIP, link.session), rig)
                    n_stranger += 1
        timing, host_url, counters = adapter.timing, link.local.url, link.counters
        summary, _ = finish(proc)
        stranger.settimeout(5.0)
        refusal = stranger.recv(256)
    # the loop is locked to the rig: a tick runs on the newest frame, and every frame the rig
    # sent until then was ticked on, passed over while the host computed, or counted missing
    # (how often a loaded runner makes the host pass over frames is measured by
    # benchmarks/lockstep_runs.py, not asserted); a tick without a fresh frame is a silence,
    # logged as one; the rig's clock advances exactly T per sequence
    span = frames[-1].sequence - frames[0].sequence + 1
    assert len(frames) + passed_over + counters.missing == span, (len(frames), passed_over,
                                                                 counters)
    silences = [e for e in adapter.events if e.kind == "rig-silent"]
    assert (stale_ticks == 0) == (not silences), (stale_ticks, adapter.events[:4])
    assert all(b.clock_ns - a.clock_ns == (b.sequence - a.sequence) * T_NS
               for a, b in zip(frames, frames[1:]))
    assert all(S.EMULATOR in f.status and S.FAULT_INJECTED not in f.status for f in frames)
    # the rig follows the step: at rest before it, within Table 4's +-5 % band 1.4 s after --
    # when the host's answers were on time (a host held up answers late, and its silences brake
    # the drive: the loop it runs is then another one)
    busy = either(too_busy(run_queue_wait(os.getpid(), scheduling), "the host's process"),
                  emulator_too_busy(summary))
    alpha_deg = [math.degrees(r.plant.alpha_rad) for r in records]
    assert max(abs(a) for a in alpha_deg[:50]) < 0.5
    judge_timing(max(alpha_deg) > 45.0 and all(abs(a - 45.0) < 0.05 * 45.0
                                               for a in alpha_deg[-50:]),
                 f"the step: peak {max(alpha_deg):.2f} deg, last 50 ticks in "
                 f"[{min(alpha_deg[-50:]):.2f}, {max(alpha_deg[-50:]):.2f}] deg (45 +- 5 %)",
                 busy)
    # the host's commands are applied, and said so: the frame after an answer names it when
    # the answer came within the rig's window (99.7-100 % of them on this machine when it is
    # quiet, 99.5-99.7 % with three busy processes on its two cores; the share over long runs
    # is measured by benchmarks/lockstep_runs.py), and the host counts the rest
    assert link.commands[0].command_bits == C.ENABLE | C.CLEAR_TRIP
    following, applied = echoes(frames, link.commands)
    judge_timing(following >= 0.9 * len(frames) and applied >= 0.9 * following,
                 f"{following} of {len(frames)} frames follow an answer, {applied} name it as "
                 f"applied (>= 90 % each)", busy)
    assert 0 < timing.commands_not_applied + applied <= timing.n_commands
    # every applied code is the code of a command of the host; the stranger only counted
    sent = {c.sequence: c.dac_code for c in link.commands}
    assert all(sent[f.command_sequence] == f.dac_code for f in frames
               if S.COMMAND_APPLIED in f.status)
    rejected = summary["commands"]["rejected"]
    assert (rejected["source"], rejected["busy"]) == (n_stranger, n_hellos), rejected
    assert refusal[3] == 6                                    # the refusal it got back
    assert summary["commands"]["accepted"] == len(link.commands)
    assert summary["commands"]["accepted"] == (summary["commands"]["on_time"]
                                               + summary["commands"]["late"])
    assert adds_up(summary["commands"], summary["sessions"])
    assert [(s["peer"], s["t_s"]) for s in summary["sessions"]] == [(host_url, 0.0)]
    assert summary["status"] == "completed" and summary["stopped_by"] == "duration"
    assert summary["ticks"] == 1000 and summary["rig_time_s"] == pytest.approx(2.0)
    assert summary["compute_ms"]["n"] == summary["ticks"]


def test_a_restarted_host_takes_the_rig_over_after_the_peer_timeout():
    scheduling = schedstat(os.getpid())
    shares = []
    with emulator("--duration", "3") as (proc, url):
        for host in range(2):
            with RecordingLink(url) as link:
                adapter = RigAdapter(link, SIGNALS)
                adapter.reset(0.0)
                first = adapter.frame
                frames = [first]
                for _ in range(100):
                    adapter.advance(HOLD_NM, T)
                    frames.append(adapter.frame)
                host_url = link.local.url
            shares.append(echoes(frames, link.commands))
            if host == 1:   # the first host stopped answering: the drive tripped meanwhile
                assert S.WATCHDOG_TRIPPED in first.status
                assert [e.kind for e in adapter.events][:1] == ["drive-tripped"]
                # refused as busy until the first host had been quiet for the peer timeout
                assert link.counters.refusals >= math.floor(PEER_TIMEOUT_S / 0.1) - 1
        summary, _ = finish(proc)
    first, second = summary["sessions"]
    assert second["peer"] == host_url and not second["restart"]
    assert first["t_s"] == 0.0 and second["t_s"] > 0.0
    # rig time: the wall time between the sessions, less what the rig's clock slipped
    assert second["t_s"] - first["t_s"] >= 100 * T + PEER_TIMEOUT_S - summary["slipped_s"]
    assert summary["commands"]["rejected"]["busy"] == link.counters.refusals
    assert adds_up(summary["commands"], summary["sessions"])
    # each host drove the rig: the frames after its answers name them as applied (a host held
    # up past the rig's 1 ms window answers late, a frame it passed over is not answered)
    busy = either(too_busy(run_queue_wait(os.getpid(), scheduling), "the host's process"),
                  emulator_too_busy(summary))
    for following, applied in shares:
        judge_timing(following >= 90 and applied >= 0.9 * following,
                     f"{applied} of {following} frames after an answer name it as applied "
                     f"(>= 90 of 100 frames, >= 90 %)", busy)


# --- network faults ----------------------------------------------------------------------------

def test_packet_loss_and_delay_as_the_host_sees_them():
    onset_s = 0.8
    scheduling = schedstat(os.getpid())
    with emulator("--duration", "1.7", "--seed", "11", "--fault", "packet-loss=10%",
                  "--fault", f"delay=3ms@{onset_s}") as (proc, url), RigLink(url) as link:
        link.begin_session()
        frame, deadline_s = None, time.monotonic() + START_TIMEOUT_S
        while frame is None and time.monotonic() < deadline_s:   # the handshake (5.3)
            link.send_hello()
            frame = link.receive(0.1)
        offsets = {}           # rig time (s) -> host arrival - rig clock (ns, constant epoch)
        while True:
            # patient: a loaded emulator is held up for whole seconds (its clock then slips);
            # the stream ends with the emulator's 1.7 s of rig time
            frame = frame or link.receive(PATIENT_S)
            if frame is None or frame.sequence * T > 1.6:
                break
            assert S.FAULT_INJECTED in frame.status
            offsets[frame.sequence * T] = link.arrival_ns - frame.clock_ns
            frame = None
        counters = link.counters
        summary, _ = finish(proc)
    n = counters.received + counters.missing
    lost = counters.missing / n
    # binomial: 10 % of ~700 frames has a standard deviation of 1.1 %; 4 of them (the
    # emulator's clock slips after an overrun instead of skipping frames: no other gaps)
    assert lost == pytest.approx(0.10, abs=4 * math.sqrt(0.1 * 0.9 / n))
    frames = summary["frames"]
    assert frames["lost"] / (frames["lost"] + frames["sent"]) == pytest.approx(
        0.10, abs=4 * math.sqrt(0.1 * 0.9 / frames["sent"]))
    before = sorted(v for t, v in offsets.items() if t < onset_s - 0.05)
    after = sorted(v for t, v in offsets.items() if t >= onset_s + 0.05)
    delay_ms = (after[len(after) // 2] - before[len(before) // 2]) * 1e-6
    # medians: scheduling jitter ~0.1-0.3 ms; a slip of the rig's clock moves the epoch
    judge_timing(abs(delay_ms - 3.0) <= 0.5 + summary["slipped_s"] * 1e3,
                 f"the frames came {delay_ms:.2f} ms later after the delay fault (3 +- 0.5 ms "
                 f"+ the emulator's {summary['slipped_s'] * 1e3:.1f} ms of slips)",
                 either(too_busy(run_queue_wait(os.getpid(), scheduling), "the host's process"),
                        emulator_too_busy(summary)))
    acted = {f["fault"]: f["acted_s"] for f in summary["faults"]}
    assert onset_s <= acted[f"delay=3ms@{onset_s}"] < onset_s + 10 * T


def test_silence_the_host_commands_the_safe_state_and_the_rig_resumes():
    frames = {}
    scheduling = schedstat(os.getpid())
    with emulator("--fault", "silence@0.5", "--duration", "30") as (proc, url), \
            RecordingLink(url) as link:
        adapter = RigAdapter(link, SIGNALS)
        adapter.reset(0.0)
        while adapter.frame.sequence * T < 1.2:
            adapter.advance(HOLD_NM, T)
            frames[adapter.frame.sequence] = adapter.frame
        summary, err = finish(proc, signum=signal.SIGINT, timeout_s=PATIENT_STOP_S)
    busy = either(too_busy(run_queue_wait(os.getpid(), scheduling), "the host's process"),
                  emulator_too_busy(summary))
    # the silence: no frame from 0.5 s to 1.0 s of rig time (frames 249 and 500 the last
    # before and the first after it), the host's safe state answering the last frame before it;
    # the host ticks on the newest frame it reads: 249 and 500 unless it was held up past the
    # next frame
    silent = [e for e in adapter.events if e.kind == "rig-silent"
              and e.frame_sequence < round(0.5 / T)][-1]
    resumed = next(e for e in adapter.events if e.kind == "rig-resumed"
                   and e.frame_sequence >= round(1.0 / T))
    first_frame = adapter.first_sequence             # on the rig's time, from the first frame
    assert (silent.t_s, resumed.t_s) == ((silent.frame_sequence - first_frame) * T_NS / 1e9,
                                         (resumed.frame_sequence - first_frame) * T_NS / 1e9)
    judge_timing((silent.frame_sequence, resumed.frame_sequence) == (249, 500),
                 f"the host's silence between frames {silent.frame_sequence} and "
                 f"{resumed.frame_sequence} (249 and 500; events "
                 f"{[(e.kind, e.frame_sequence) for e in adapter.events]})", busy)
    stops = [c for c in link.commands if c.frame_sequence == silent.frame_sequence][1:]
    assert stops and all(c.dac_code == 0 and c.command_bits == C.STOP for c in stops)
    after = [c for c in link.commands if c.frame_sequence >= resumed.frame_sequence]
    assert after[0].command_bits == C.ENABLE | C.CLEAR_TRIP
    assert S.DRIVE_ENABLED in adapter.frame.status             # enabled again, by the host
    assert summary["frames"]["silenced"] == 250
    assert summary["commands"]["late"] >= len(stops) - 5
    assert summary["stopped_by"] == "SIGINT"
    [silence] = summary["faults"]
    assert (silence["at_s"], silence["until_s"]) == (0.5, 1.0)
    # on the wall clock: the silence lasted 0.5 s (and what the emulator's clock slipped
    # meanwhile); the host saw it within the drive's 20 ms and sent the safe state every tick,
    # so the drive was disabled by the STOPs, braked, its watchdog fed -- never tripped
    judge_timing(abs(resumed.silence_s - 0.5) <= 0.05 + summary["slipped_s"],
                 f"a silence of 0.5 s lasted {resumed.silence_s:.3f} s on the host's clock "
                 f"(the emulator slipped {summary['slipped_s']:.3f} s)", busy)
    judge_timing(silent.silence_s <= 0.020 and len(stops) >= 0.4 / T,
                 f"the host saw the silence after {silent.silence_s * 1e3:.1f} ms (<= 20) "
                 f"and sent {len(stops)} STOPs ({0.4 / T:.0f} or more)", busy)
    back = frames[resumed.frame_sequence]
    judge_timing(S.DRIVE_ENABLED not in back.status and S.WATCHDOG_TRIPPED not in back.status
                 and not {"drive-tripped", "drive-disabled"} & {e.kind for e in adapter.events},
                 f"the drive after the silence: {back.status!r}, host events "
                 f"{[e.kind for e in adapter.events]}", busy)


# --- observe mode --------------------------------------------------------------------------------

def test_observe_mode_the_host_listens_to_the_rigs_own_controller():
    fault_s = 0.3
    with emulator("--mode", "observe", "--fault", f"torque-gain=-10%@{fault_s}") as (proc, url), \
            RigLink(url) as link:
        adapter = RigAdapter(link, SIGNALS, mode="observe")
        adapter.reset(0.0)
        frames = [adapter.frame]
        for _ in range(300):
            adapter.advance(0.0, T)
            frames.append(adapter.frame)
        counters = link.counters
        summary, _ = finish(proc, signum=signal.SIGTERM, timeout_s=PATIENT_STOP_S)
    assert counters.sent == 0 and counters.hellos >= 1            # the host only listened
    assert counters.keepalives >= 300 * T / 0.1 - 1               # and kept its session live
    # the rig enables its drive itself at tick 0: frame 0 is read before, every later one after
    assert S.DRIVE_ENABLED not in frames[0].status
    for f in frames:
        assert S.OBSERVE_MODE in f.status and (S.DRIVE_ENABLED in f.status or f.sequence == 0)
        assert S.COMMAND_APPLIED not in f.status and f.command_sequence == 0
        # the reference at the frame's time; a physical fault from the tick starting at 0.3 s,
        # so from frame 151 (the rig's clock is its plant's time)
        t_s = f.sequence * T
        assert f.reference_sectors == round(rad_to_sectors(REFERENCE(t_s), SIGNALS))
        assert (S.FAULT_INJECTED in f.status) == (t_s > fault_s + T / 2)
    # the rig's own controller: before the step, the gravity holding torque, then the step's
    # (from frame 2: frame 1 reports tick 0, when the drive was enabled and had no code yet)
    before = [f for f in frames if 2 <= f.sequence and f.sequence * T < REFERENCE.first_step_s]
    assert [f.dac_code for f in frames[:2]] == [0, 0]
    assert before and all(abs(dac_to_torque(f.dac_code, SIGNALS) - HOLD_NM)
                          <= rest_torque_tolerance_nm() for f in before)
    assert len({f.dac_code for f in frames}) > 10
    assert adapter.applied_torque_nm == dac_to_torque(frames[-1].dac_code, SIGNALS)
    assert summary["mode"] == "observe" and summary["stopped_by"] == "SIGTERM"
    assert summary["commands"]["accepted"] == counters.keepalives
    assert summary["commands"]["on_time"] == summary["commands"]["late"] == 0
    assert adds_up(summary["commands"], summary["sessions"])
    assert summary["faults"] == [{"fault": f"torque-gain=-10%@{fault_s}", "at_s": fault_s,
                                  "acted_s": pytest.approx(fault_s, abs=1e-12)}]


def rest_torque_tolerance_nm() -> float:
    """How far the controller's torque at rest may be from the gravity holding torque (N m).

    At rest its position terms are nil and its gravity compensator is the rigid kinetostatics
    (``gravity_torque_nm``); what is left is the vibration control acting on the gauges' noise
    (4 standard deviations of Kc1 n1 and Kc3 n3, the profile's noise; detrending adds 1/35 of
    the variance, neglected), one ADC step on each gauge through its gain, one DAC step.
    """
    gains, profile = CONFIGURATION.controller, load_rig_profile()
    n1, n3 = profile.gauge_noise_per_m
    lsb1, lsb3 = (adc_to_curvature(1, ch, SIGNALS) - adc_to_curvature(0, ch, SIGNALS)
                  for ch in (1, 3))
    return (4.0 * math.hypot(gains.kc1_nm2 * n1, gains.kc3_nm2 * n3)
            + gains.kc1_nm2 * abs(lsb1) + gains.kc3_nm2 * abs(lsb3) + SIGNALS.torque_lsb_nm)


# --- process life --------------------------------------------------------------------------------

def _gone(pid: int) -> bool:
    """Whether ``pid`` has exited (no such process, or a zombie not reaped yet)."""
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().rsplit(")", 1)[1].split()[0] in ("Z", "X")
    except FileNotFoundError:
        return True


# The parent: starts the emulator, prints its pid, waits.  "inherit": the emulator writes to the
# test's pipe (its summary is read); "pipe": to a pipe the parent owns, gone with the parent.
PARENT_CODE = ("import subprocess, sys; out = subprocess.PIPE if sys.argv[1] == 'pipe' else None; "
               "p = subprocess.Popen(sys.argv[3:], stdout=out, stderr=open(sys.argv[2], 'w')); "
               "print(p.pid, flush=True); print(p.stdout.readline().decode().strip() if out "
               "else '', flush=True); p.wait()")


@pytest.mark.parametrize("stdout", ["inherit", "pipe"])
def test_the_emulator_exits_when_its_parent_dies(stdout, tmp_path):
    err = tmp_path / "stderr.txt"
    parent = subprocess.Popen([sys.executable, "-c", PARENT_CODE, stdout, str(err),
                               *_command("--duration", "30")], stdout=subprocess.PIPE, text=True)
    pid = None
    try:
        lines = []
        while not any(line.startswith("ready udp://127.0.0.1:") for line in lines):
            readable, _, _ = select.select((parent.stdout,), (), (), START_TIMEOUT_S)
            assert readable and parent.poll() is None, f"the emulator did not start: {lines}"
            lines.append(parent.stdout.readline())
        pid = int(lines[0])
        assert not _gone(pid)
        busy = too_busy(run_queue_wait(pid), "the emulator")
        parent.kill()
        parent.wait()
        killed = time.monotonic()
        while not _gone(pid) and time.monotonic() < killed + PATIENT_STOP_S:
            time.sleep(0.01)
        assert _gone(pid)
        gone_s = time.monotonic() - killed
        judge_timing(gone_s <= STOP_BOUND_S, f"the emulator took {gone_s:.2f} s to exit after "
                     f"its parent died (<= {STOP_BOUND_S:g} s)", busy)
        assert "Traceback" not in err.read_text()
        if stdout == "inherit":
            summary = json.loads(parent.stdout.read().splitlines()[-1])
            assert summary["stopped_by"] == "parent-exited"
    finally:
        if pid is not None and not _gone(pid):
            os.kill(pid, signal.SIGKILL)
        if parent.poll() is None:
            parent.kill()
        parent.communicate()


def test_an_emulator_in_process_starts_its_clock_with_its_host_runs_once_and_stops():
    rig = EmulatedRig(CONFIGURATION.linkage, load_rig_profile(), SIGNALS)
    with RigEmulator(rig) as emu:
        assert emu.local.is_loopback and emu.local.port != 0
        # no host: it waits, its clock not started, until asked to stop
        asked = iter([None] * 3 + ["asked"])
        waited = emu.run(duration_s=0.05, stop=lambda: next(asked))
        assert (waited.stopped_by, waited.ticks, waited.rig_time_s) == ("asked", 0, 0.0)
        assert waited.sessions == []
    with RigEmulator(rig) as emu, RigLink(emu.local.url) as link:
        result = {}
        player = threading.Thread(target=lambda: result.update(s=emu.run(duration_s=0.05)))
        player.start()
        adapter = RigAdapter(link, SIGNALS, silence_s=1.0)
        adapter.reset(0.0)           # the handshake, in this thread; the emulator in its own
        player.join(timeout=60)
        summary = result["s"]
        assert summary.ticks == 25 == round(summary.rig_time_s / T)
        assert summary.frames["sent"] == summary.ticks and len(summary.sessions) == 1
        assert summary.sessions[0]["t_s"] == 0.0 and summary.sessions[0]["session"] == link.session
        with pytest.raises(PlantStateError, match="has run already"):
            emu.run()
    closed = RigEmulator(rig)
    closed.close()
    with pytest.raises(PlantStateError, match="is closed"):
        closed.run()


def test_non_loopback_without_a_key_is_refused_before_any_socket(capsys, monkeypatch):
    from twin.cli import main
    made = []
    monkeypatch.setattr(socket, "socket", lambda *a, **k: made.append(a))
    # a private address, built from its integer and never bound or sent to
    host = str(ipaddress.IPv4Address((10 << 24) + 5))
    assert main(["rig-emulator", "--bind", f"udp://{host}:9000", "--duration", "1"]) == 2
    assert f"--bind udp://{host}:9000: {host} is not a loopback address" in \
        capsys.readouterr().err
    assert made == []


# --- the receiving side's rules, in process (the handshake: tests/test_session.py) ------------

HOST = ("127.0.0.1", 40001)
MS = 1_000_000


def _cmd(sequence, code=0, bits=C(0)):
    return Command(sequence, sequence, 0, code, bits)


def test_how_one_ticks_commands_merge():
    stop, clear = _cmd(1, 0, C.STOP), _cmd(2, 0, C.CLEAR_TRIP)
    assert drive_requests([]) is None
    merged = drive_requests([stop, clear, _cmd(3, 700, C.ENABLE)])
    assert (merged.dac_code, merged.command_seq, merged.enable, merged.stop,
            merged.clear_trip) == (700, 3, True, False, True)
    assert drive_requests([_cmd(3, 700, C.ENABLE), stop]).stop
    first = drive_requests([], enable=True)
    assert (first.dac_code, first.command_seq, first.enable) == (0, None, True)


# --- the sending side's faults, in process --------------------------------------------------------

def _outbox(faults: str, seed: int = 3):
    sent = []
    return FrameOutbox(parse_faults(faults), seed, lambda d, p: sent.append(d) or True), sent


def test_silence_withholds_its_window_and_delay_holds_frames_back():
    outbox, sent = _outbox("silence=10ms@0.004,delay=3ms@0.02")
    for k in range(20):
        t_ns = k * T_NS
        outbox.submit(bytes([k]), HOST, k * T, t_ns)
        outbox.flush(t_ns)
    # 2-6 silenced (t in [4, 14) ms); from 20 ms each frame goes 3 ms after its tick
    assert [d[0] for d in sent] == [0, 1, 7, 8, 9, *range(10, 18)]
    assert outbox.counters.silenced == 5 and outbox.counters.delayed == 10
    assert outbox.next_due_ns == 18 * T_NS + 3 * MS
    outbox.flush(19 * T_NS + 3 * MS)
    assert [d[0] for d in sent][-2:] == [18, 19] and outbox.next_due_ns is None
    assert not outbox.fault_started(0.0) and outbox.fault_started(0.004)
    assert outbox.first_acted_s("silence") == 0.004


def test_packet_loss_is_seeded():
    def lost(seed):
        outbox, sent = _outbox("packet-loss=30%", seed)
        for k in range(1000):
            outbox.submit(bytes([k % 256]), HOST, k * T, k * T_NS)
        return outbox.counters.lost

    assert lost(5) == lost(5) != lost(6)
    assert lost(5) == pytest.approx(300, abs=4 * math.sqrt(1000 * 0.3 * 0.7))
