"""``twin run``: the twin in lockstep with the built-in emulator, end to end.

Each test is a real ``python -m twin.cli run`` process that starts the emulator process and
talks to it over real UDP on 127.0.0.1, in real time.  The deadlines are those of issue 9: a
sensor fault flagged within 0.2 s of its onset, a drive gain within 0.5 s, a stiffness or mass
change within 1 s; bounded model error (the default profile against the spec) raises nothing.
Faults start at 3.0 s: after the monitor's first second of learning, past the step at 0.1 s and
the reversal at 2.1 s, before the next at 4.1 s.
"""

from __future__ import annotations

import ipaddress
import json
import os
import signal
import socket
import subprocess
import sys

import psutil
import pytest
from mcap.reader import make_reader

from cli_process import REPO, twin_command
from twin.logs.reader import read_log
from twin.cli import main
from validation.paper import TABLE4_EXPERIMENTAL, TABLE4_NUMERICAL

T_S = 0.002
ONSET_S = 3.0
TABLE4_OVERSHOOT_PCT = (TABLE4_EXPERIMENTAL.overshoot_pct, TABLE4_NUMERICAL.overshoot_pct + 1.0)
"""Where the emulated rig's first step overshoots: the model with a little motor friction, so
below the frictionless model's (Table 4: 12.84 %; 13.4 % for this ERLS, and a profile 1 %
stiffer) and above the prototype's 6.4 %, whose larger friction and simplifications section 6
of the paper blames."""


def lockstep(*argv: str, duration_s: float, timeout_s: float = 240.0) -> dict:
    """``twin run --json`` against the built-in emulator: its JSON object (exit status 0)."""
    done = twin_command("run", "--duration", f"{duration_s:g}", "--json", *argv,
                        timeout_s=timeout_s)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def only_stalls(summary: dict) -> bool:
    """Whether the rig's events are at most what a stalled process explains on a busy machine.

    A process held up for 10 ms (the emulator: its clock then slips) makes the host's watchdog
    see a silence, then a resume; the host held up for 20 ms leaves the drive without commands,
    and its watchdog trips once, to be cleared by the host.  A broken timing contract would
    instead trip the drive again every 20 ms after each clearing: hundreds of trips in a run.
    """
    kinds = [e["kind"] for e in summary["rig_events"]]
    silences = kinds.count("rig-silent") + kinds.count("rig-resumed")
    return (set(kinds) <= {"rig-silent", "rig-resumed", "drive-tripped"}
            and kinds.count("drive-tripped") <= 1
            and (silences == 0 or summary["emulator"]["slips"] > 0))


def test_a_nominal_run_raises_nothing_and_misses_no_frame(tmp_path):
    """Bounded model error raises nothing.  On loopback without a network fault every frame
    arrives (the emulator's clock slips rather than skip a frame when it overruns), so the
    host counts each of the run's ticks and none dropped, and its log holds every frame in
    order, those the host passed over to answer a newer one included.  The timing figures
    (late commands, compute percentiles) are measured by benchmarks/lockstep_runs.py, not
    asserted here."""
    s = lockstep("--seed", "11", "--out", str(tmp_path / "run"), duration_s=6.0)
    with open(tmp_path / "run" / "run.mcap", "rb") as f:
        sequences = [json.loads(message.data)["seq"] for _, _, message in
                     make_reader(f).iter_messages(topics=["/rig/measurement"])]
    assert sequences == list(range(sequences[0], sequences[-1] + 1))
    assert sequences[-1] - s["frames"]["first_sequence"] == round(6.0 / T_S)
    assert s["status"] == "completed" and s["divergence_events"] == []
    assert s["duration_s"] == pytest.approx(6.0, abs=2 * T_S)
    assert s["frames"]["received"] == round(6.0 / T_S) + 1
    assert s["frames"]["missing"] == 0 and s["frames"]["n_dropped"] == 0
    assert only_stalls(s)
    # the step holds when the answers are on time: an answer later than the rig's window acts a
    # tick later, and a runner loaded past its cores (three busy processes on two: 18 %
    # overshoot) delays enough of them to change the loop, so the message says how many
    late = (s["late_commands"], s["commands_not_applied"], s["emulator"]["slips"])
    for side in ("rig_step", "twin_step"):
        assert TABLE4_OVERSHOOT_PCT[0] <= s[side]["overshoot_pct"] <= TABLE4_OVERSHOOT_PCT[1], \
            (side, s[side]["overshoot_pct"], "late, not applied, slips", late)
    # the twin is an observer of the rig: its step is the rig's to the noise of the gauges
    assert s["twin_step"]["overshoot_pct"] == pytest.approx(s["rig_step"]["overshoot_pct"],
                                                            abs=0.5)
    assert s["emulator"]["commands"]["rejected"] == dict.fromkeys(
        s["emulator"]["commands"]["rejected"], 0)


FAULTS = [
    # fault, channel, cause, deadline after onset (s)
    ("gauge-bias=C3:+0.02", "C3", "sensor", 0.2),
    ("encoder-glitch=100", "alpha", "sensor", 0.2),
    ("torque-gain=-15%", "torque", "actuator", 0.5),
    ("follower-stiffness=-10%", "C3", "stiffness", 1.0),
    ("tip-mass=+0.05kg", None, "load", 1.0),
]


@pytest.mark.parametrize("fault, channel, cause, deadline_s", [
    pytest.param(*f, marks=() if f[2] == "sensor" else pytest.mark.slow) for f in FAULTS],
    ids=[f[0].split("=")[0] for f in FAULTS])
def test_each_fault_is_flagged_on_its_channel_with_its_cause(fault, channel, cause, deadline_s):
    s = lockstep("--seed", "5", "--fault", f"{fault}@{ONSET_S}",
                 duration_s=ONSET_S + deadline_s + 0.3)
    events = s["divergence_events"]
    assert events, "nothing flagged"
    first = events[0]
    # the fault's time is the emulator's, from its session's start (frame 0); the run's time
    # starts at the first frame the host took, a tick or two later
    onset_s = ONSET_S - s["frames"]["first_sequence"] * T_S
    assert onset_s - T_S / 2 <= first["t"] <= onset_s + deadline_s
    assert first["cause"] == cause
    if channel is not None:
        assert first["channel"] == channel
    # a diagnosed sensor offset is measured, and taken out of the twin
    if fault.startswith("gauge-bias"):
        assert first["estimate"]["offset"] == pytest.approx(0.02, rel=0.1)
    if fault.startswith("encoder-glitch"):
        assert first["estimate"]["offset"] == pytest.approx(100, abs=1)
    if cause == "sensor":
        assert s["accommodations"]
    if fault.startswith("torque-gain"):
        assert first["estimate"]["torque_gain"] == pytest.approx(0.85, abs=0.05)


@pytest.mark.parametrize("fault, counted", [("packet-loss=5%", "lost"), ("delay=3ms", "delayed")])
def test_a_lossy_or_slow_link_is_counted_and_raises_nothing(fault, counted):
    s = lockstep("--seed", "3", "--fault", fault, duration_s=4.0)
    assert s["status"] == "completed" and s["divergence_events"] == []
    frames = s["emulator"]["frames"]
    if counted == "lost":
        # 5 % of the frames sent, to three binomial sigma
        sent = frames["sent"] + frames["lost"]
        sigma = (sent * 0.05 * 0.95) ** 0.5
        assert abs(frames["lost"] - 0.05 * sent) <= 3 * sigma
        assert s["frames"]["missing"] == pytest.approx(frames["lost"], abs=2)
    else:
        # every frame comes 3 ms late, so every answer misses the rig's 1 ms window: counted
        # by the rig (late: every command; the answer that opened the session is not one,
        # docs/protocol.md 10.5) and by the host (the frame after an answered one names an
        # older command), and played a tick later
        commands = s["emulator"]["commands"]
        assert frames["delayed"] == frames["sent"] + frames["queued"]
        assert commands["on_time"] == 0 and commands["late"] == commands["accepted"]
        # the host's own account of the same, judged on the frame after each answer when that
        # frame follows it directly (a superseded frame in a drain is not answered, not judged)
        assert 0.9 * s["commands_sent"] <= s["commands_not_applied"] <= s["commands_sent"]
        assert only_stalls(s), (s["rig_events"], s["emulator"]["slips"])  # the watchdog is fed


def test_a_silent_rig_gets_the_safe_state_and_the_run_resumes():
    s = lockstep("--seed", "2", "--fault", "silence@2.5", duration_s=4.0)
    assert s["status"] == "completed"
    events = s["rig_events"]
    [resumed] = [e for e in events if e["kind"] == "rig-resumed" and e["silence_s"] > 0.4]
    silent = events[events.index(resumed) - 1]
    assert silent["kind"] == "rig-silent" and only_stalls(s)
    # the host's watchdog: 10 ms without a frame, then zero torque and STOP, within the 20 ms
    # of the drive's own watchdog, which the STOPs feed: the drive is braked, never tripped
    assert 0.010 <= silent["silence_s"] <= 0.020
    assert resumed["silence_s"] == pytest.approx(0.5, abs=0.02 + s["emulator"]["slipped_s"])
    assert s["emulator"]["frames"]["silenced"] == pytest.approx(0.5 / T_S, abs=2)
    # the run goes on after the silence: frames again to the end, nothing flagged
    assert s["duration_s"] == pytest.approx(4.0, abs=2 * T_S)
    assert s["divergence_events"] == []


def test_a_keyed_run_on_loopback_authenticates_both_ways(tmp_path):
    key = tmp_path / "rig.key"
    key.write_text("5a" * 32 + "\n")
    key.chmod(0o600)
    s = lockstep("--key-file", str(key), duration_s=1.5)
    assert s["status"] == "completed" and s["frames"]["n_dropped"] == 0
    assert s["frames"]["received"] == round(1.5 / T_S) + 1 and s["frames"]["missing"] == 0
    assert s["emulator"]["commands"]["rejected"] == dict.fromkeys(
        s["emulator"]["commands"]["rejected"], 0)


def test_off_loopback_without_a_key_is_refused_before_any_socket(monkeypatch, capsys):
    opened = []

    def no_socket(*args, **kwargs):
        opened.append(args)
        raise AssertionError("a socket was opened")

    monkeypatch.setattr(socket, "socket", no_socket)
    # an address of the documentation range (RFC 5737), built from its integer, never sent to
    host = str(ipaddress.IPv4Address(0xC0000200 + 7))
    assert main(["run", "--rig", f"udp://{host}:5005", "--duration", "1"]) == 2
    err = capsys.readouterr().err
    assert host in err and "--key-file" in err and "loopback" in err
    assert opened == []


def test_a_killed_run_leaves_a_whole_log_and_no_process_behind(tmp_path):
    """SIGKILL of ``twin run --out`` mid-run: its log's process sees the pipe close and closes
    the file whole (every frame sent so far, the footer written); the emulator sees its parent
    gone; nothing is left running."""
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "twin.cli", "run", "--duration", "60",
                             "--out", str(out), "--json", "--progress"], cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        for line in proc.stderr:                        # progress: "  t = 2 s" after 2 s
            if line.strip() == "t = 2 s":
                break
        children = psutil.Process(proc.pid).children(recursive=True)
        assert len(children) >= 2                       # the emulator and the log's process
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        gone, alive = psutil.wait_procs(children, timeout=10)
        assert alive == []
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.stderr.close()
    [part] = [p for p in out.parent.iterdir() if p.name.startswith(".")]   # never renamed
    log = read_log(part / "run.mcap")
    assert not log.truncated
    assert log.summaries["/rig/measurement"].n_messages >= 0.9 * 2.0 / T_S
    assert log.summaries["/rig/measurement"].n_missing == 0
