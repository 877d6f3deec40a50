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
import shutil
import signal
import socket
import subprocess
import sys
import time

import psutil
import pytest

from cli_process import REPO, twin_command
from hil.rig_profile import load_rig_profile, rig_spec_text
from load import judge_timing, run_queue_wait, run_too_busy, too_busy
from model_builder.spec import DEFAULT_SPEC_PATH
from model_builder.spec_text import edited_spec_text, text_sha256
from twin.logs.account import ACCOUNT_METADATA, FrameAccount
from twin.logs.reader import read_log
from twin.cli import main
from validation.paper import TABLE4_EXPERIMENTAL, TABLE4_NUMERICAL

T_S = 0.002
T_NS = 2_000_000
ONSET_S = 3.0
PATIENT_EXIT_S = 120.0
"""How long a killed run's children may take to finish and exit (the log's process first
writes what the spool holds: seconds behind on a busy machine)."""
TABLE4_OVERSHOOT_PCT = (TABLE4_EXPERIMENTAL.overshoot_pct, TABLE4_NUMERICAL.overshoot_pct + 1.0)
"""Where the emulated rig's first step overshoots: the model with a little motor friction, so
below the frictionless model's (Table 4: 12.84 %; 13.4 % for this ERLS, and a profile 1 %
stiffer) and above the prototype's 6.4 %, whose larger friction and simplifications section 6
of the paper blames."""


def lockstep(*argv: str, duration_s: float, timeout_s: float = 240.0) -> dict:
    """``twin run --json`` against the built-in emulator: its JSON object (exit status 0).

    A run the machine was too busy for can end early: an emulator held up for 2 s is a rig
    lost for good to the host (status ``rig-lost``, exit 1).  Then what the test would check
    of the whole run cannot be judged, and the test says so (skipped, with the run's own
    account of the load) after checking what holds of any run: its log whole and its frames
    accounted for."""
    done = twin_command("run", "--duration", f"{duration_s:g}", "--json", *argv,
                        timeout_s=timeout_s)
    assert "Traceback" not in done.stderr, done.stderr
    s = json.loads(done.stdout)
    busy = run_too_busy(s)
    if done.returncode == 1 and s["status"] == "rig-lost" and busy:
        assert s.get("log", {"complete": True})["complete"], s["log"]
        pytest.skip(f"not judged: the run ended rig-lost after {s['duration_s']:.3f} s of "
                    f"{duration_s:g} s ({s['message']}); the machine was too busy: {busy}")
    assert done.returncode == 0, (s["status"], s["message"], s.get("log"), done.stderr[-3000:])
    return s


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


@pytest.mark.parametrize("model", ["erls", pytest.param("erls-modal", marks=pytest.mark.slow)])
def test_a_nominal_run_raises_nothing_and_misses_no_frame(tmp_path, capsys, model):
    """Bounded model error raises nothing, with the full ERLS twin and with the modal one.  On
    loopback without a network fault every frame arrives (the emulator's clock slips rather
    than skip a frame when it overruns), so the host counts each of the run's ticks and none
    dropped, and its log holds every frame in order, those the host passed over to answer a
    newer one included, with an account the summary, the file and ``twin replay`` agree on.
    Every time in the report is a frame's rig time, exact.  The timing figures (late commands,
    compute percentiles) are measured by benchmarks/lockstep_runs.py, not asserted here."""
    s = lockstep("--seed", "11", "--model", model, "--out", str(tmp_path / "run"),
                 duration_s=6.0)
    assert s["twin_model"] == model
    log = read_log(tmp_path / "run" / "run.mcap", topics=("/rig/measurement",))
    sequences = [m.data["seq"] for m in log.on("/rig/measurement")]
    assert sequences == list(range(sequences[0], sequences[-1] + 1))
    assert sequences[0] == s["frames"]["first_sequence"]          # the run's first frame too
    assert s["status"] == "completed" and s["divergence_events"] == []
    # to 6 s of rig time, exactly k T (the frames the last read brought beyond it are the run's)
    assert s["duration_s"] == (sequences[-1] - sequences[0]) * T_NS / 1e9 >= 6.0
    assert s["frames"]["received"] - s["frames"]["before_start"] == len(sequences)
    assert len(sequences) >= round(6.0 / T_S) + 1
    assert s["frames"]["missing"] == 0 and s["frames"]["n_dropped"] == 0
    # every frame accounted for: seen (the link's frames), logged (the file's), lost by why
    account = s["log"]
    assert account["complete"] and account["lost"] == 0 and account["ended"] == "closed"
    assert account["seen"] == account["logged"] == len(sequences)
    assert FrameAccount.from_metadata(log.metadata[ACCOUNT_METADATA]).as_dict().items() <= \
        account.items()
    assert main(["replay", str(tmp_path / "run"), "--json"]) == 0
    replayed = json.loads(capsys.readouterr().out)
    assert replayed["frame_account"].items() <= account.items()
    # one time base: the rig time of frames, exact to the nanosecond (k T)
    times = [e["t_s"] for e in s["rig_events"]] + [w["t_s"] for w in s["warnings"]]
    assert all(round(t * 1e9) % round(T_S * 1e9) == 0 for t in times), times
    assert only_stalls(s)
    assert s["emulator"]["commands"]["rejected"] == dict.fromkeys(
        s["emulator"]["commands"]["rejected"], 0)
    # the step holds when the answers are on time: an answer later than the rig's window acts a
    # tick later, and a runner loaded past its cores (three busy processes on two: 18 %
    # overshoot) delays enough of them to change the loop, so that is judged only when the run
    # kept real time
    late = (s["late_commands"], s["commands_not_applied"], s["emulator"]["slips"])
    for side in ("rig_step", "twin_step"):
        judge_timing(TABLE4_OVERSHOOT_PCT[0] <= s[side]["overshoot_pct"]
                     <= TABLE4_OVERSHOOT_PCT[1], f"{side} overshoot {s[side]['overshoot_pct']:.2f}"
                     f" % outside {TABLE4_OVERSHOOT_PCT} (late, not applied, slips: {late})",
                     run_too_busy(s))
    # the twin is an observer of the rig: its step is the rig's to the noise of the gauges
    assert s["twin_step"]["overshoot_pct"] == pytest.approx(s["rig_step"]["overshoot_pct"],
                                                            abs=0.5)


def test_the_hosts_spec_changes_the_twin_never_the_rig(tmp_path):
    """``twin run --spec`` is the twin's model: the emulator plays the rig of its profile (the
    profile's base spec and its differences), so a twin 3 % stiffer in the crank runs beside
    the same rig, and the report says which spec each ran (SHA-256 of each one's text)."""
    text = edited_spec_text(DEFAULT_SPEC_PATH.read_text(encoding="utf-8"),
                            {"links.crank.flexural_stiffness_nm2": 21.6 * 1.03}, "test")
    spec = tmp_path / "stiffer.toml"
    spec.write_text(text, encoding="utf-8")
    s = lockstep("--spec", str(spec), duration_s=0.5)
    assert s["twin_spec_sha256"] == text_sha256(text)
    assert s["emulator"]["rig_spec_sha256"] == text_sha256(rig_spec_text(load_rig_profile()))
    assert s["emulator"]["profile"] == "default"
    assert s["emulator"]["base_spec"] == str(DEFAULT_SPEC_PATH)
    done = twin_command("rig-emulator", "--spec", str(spec), "--duration", "1")
    assert done.returncode == 2 and "--spec: the emulated rig is described by its profile" \
        in done.stderr


FAULTS = [
    # fault, channel, cause, deadline after onset (s)
    ("gauge-bias=C3:+0.02", "C3", "sensor", 0.2),
    ("encoder-glitch=100", "alpha", "sensor", 0.2),
    ("torque-gain=-15%", "torque", "actuator", 0.5),
    ("follower-stiffness=-10%", "C3", "stiffness", 1.0),
    ("tip-mass=+0.05kg", None, "load", 1.0),
]


def _fast_fault(fault: str, cause: str, model: str) -> bool:
    """The fault runs of the fast suite: one per plant, one per sensor fault (the gauge's bias
    on the full twin, the encoder's glitch on the modal one); the rest run in ``make
    test-all``."""
    return cause == "sensor" and (model == "erls") == fault.startswith("gauge")


@pytest.mark.parametrize("fault, channel, cause, deadline_s, model", [
    pytest.param(*f, model, id=f"{f[0].split('=')[0]}-{model}",
                 marks=() if _fast_fault(f[0], f[2], model) else pytest.mark.slow)
    for model in ("erls", "erls-modal") for f in FAULTS])
def test_each_fault_is_flagged_on_its_channel_with_its_cause(fault, channel, cause, deadline_s,
                                                             model):
    """Every fault of issue 9, on the full ERLS twin and on the modal one (``--model``)."""
    s = lockstep("--seed", "5", "--model", model, "--fault", f"{fault}@{ONSET_S}",
                 duration_s=ONSET_S + deadline_s + 0.3)
    # a loaded host's silences brake the drive, restart the twin and hold the detectors: an
    # event before the onset, or none after it, is then not judged
    onset_s = ONSET_S - s["frames"]["first_sequence"] * T_S
    events = [e for e in s["divergence_events"] if e["t"] > onset_s]
    judge_timing(len(events) == len(s["divergence_events"]), f"events before the onset of "
                 f"{fault}: {s['divergence_events'][:2]}", run_too_busy(s))
    if not events:
        judge_timing(False, f"{fault} not flagged by the end of the run", run_too_busy(s))
        return
    first = events[0]
    # the fault's time is the emulator's, from its session's start (frame 0); the run's time
    # starts at the first frame the host took, frame 0 or a tick or two later.  The fault acts
    # on the tick from its onset, so the first frame that shows it comes T after it; how soon
    # after that the monitor knows is judged when the run kept real time (a loaded host's
    # silences hold the detectors for 0.5 s after the drive was braked)
    assert onset_s + T_S / 2 <= first["t"]
    judge_timing(first["t"] <= onset_s + T_S + deadline_s, f"{fault} flagged "
                 f"{first['t'] - onset_s:.3f} s after its onset (deadline {deadline_s} s)",
                 run_too_busy(s))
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


@pytest.mark.parametrize("fault, counted", [
    ("packet-loss=5%", "lost"), pytest.param("delay=3ms", "delayed", marks=pytest.mark.slow)])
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
        assert s["commands_not_applied"] <= s["commands_sent"]
        judge_timing(s["commands_not_applied"] >= 0.9 * s["commands_sent"],
                     f"{s['commands_not_applied']} of {s['commands_sent']} answers seen not "
                     f"applied (>= 90 %)", run_too_busy(s))
        assert only_stalls(s), (s["rig_events"], s["emulator"]["slips"])  # the watchdog is fed


def test_a_silent_rig_gets_the_safe_state_and_the_run_resumes():
    s = lockstep("--seed", "2", "--fault", "silence@2.5", duration_s=4.0)
    assert s["status"] == "completed"
    events = s["rig_events"]
    [resumed] = [e for e in events if e["kind"] == "rig-resumed" and e["silence_s"] > 0.4]
    silent = events[events.index(resumed) - 1]
    assert silent["kind"] == "rig-silent" and only_stalls(s)
    # on the rig's time: the last frame before 2.5 s, the first at 3.0 s (the emulator's
    # session time, the run's from its first frame)
    start_s = s["frames"]["first_sequence"] * T_S
    assert silent["t_s"] == pytest.approx(2.5 - T_S - start_s, abs=1e-9)
    assert resumed["t_s"] == pytest.approx(3.0 - start_s, abs=1e-9)
    assert ["rig-silent" in w["message"] for w in s["warnings"]].count(True) >= 1
    # the host's watchdog: 10 ms without a frame, then zero torque and STOP, within the 20 ms
    # of the drive's own watchdog, which the STOPs feed: the drive is braked, never tripped
    assert 0.010 <= silent["silence_s"]
    judge_timing(silent["silence_s"] <= 0.020 and abs(resumed["silence_s"] - 0.5)
                 <= 0.02 + s["emulator"]["slipped_s"],
                 f"silence seen after {silent['silence_s'] * 1e3:.1f} ms (<= 20), lasted "
                 f"{resumed['silence_s']:.3f} s (0.5 s + slips)", run_too_busy(s))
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
    assert s["frames"]["received"] >= round(1.5 / T_S) + 1 and s["frames"]["missing"] == 0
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


def test_a_killed_run_leaves_a_whole_log_and_no_process_behind(tmp_path, capsys):
    """SIGKILL of ``twin run --out`` mid-run: its log's process reads the spool to its end and
    closes the file whole (every frame the run had written, the footer, an account that says
    the run was killed); the emulator sees its parent gone; nothing is left running.  What the
    log lost is the run's last batch: its last frame was read by the host at most 100 ms before
    the kill (judged unless the run's process was measured too busy for it)."""
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "twin.cli", "run", "--duration", "60",
                             "--out", str(out), "--json", "--progress"], cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        said = []
        for line in proc.stderr:                        # progress: "  t = 2 s" after 2 s
            said.append(line.strip())
            if line.strip() == "t = 2 s":
                break
        if proc.poll() is not None or "t = 2 s" not in said:
            proc.wait(PATIENT_EXIT_S)
            pytest.skip(f"not judged: the run ended before 2 s of rig time: {said[-3:]}")
        children = psutil.Process(proc.pid).children(recursive=True)
        assert len(children) >= 2                       # the emulator and the log's process
        busy = too_busy(run_queue_wait(proc.pid), "the run's process")
        killed_ns = time.time_ns()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        gone, alive = psutil.wait_procs(children, timeout=PATIENT_EXIT_S)
        assert alive == []
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.stderr.close()
    [part] = [p for p in out.parent.iterdir() if p.name.startswith(".")]   # never renamed
    assert not (part / "run.spool").exists()            # read to its end, then removed
    log = read_log(part / "run.mcap")
    assert not log.truncated
    frames = log.on("/rig/measurement")
    assert len(frames) >= 0.9 * 2.0 / T_S
    assert log.summaries["/rig/measurement"].n_missing == 0
    assert [m.data["seq"] for m in frames] == list(range(frames[0].data["seq"],
                                                         frames[-1].data["seq"] + 1))
    account = FrameAccount.from_metadata(log.metadata[ACCOUNT_METADATA])
    assert account.ended == "run-killed" and account.logged == account.seen == len(frames)
    lost_ms = (killed_ns - frames[-1].data["host_time_ns"]) / 1e6
    judge_timing(lost_ms <= 100.0, f"the log's last frame was read {lost_ms:.0f} ms before the "
                 f"kill (<= 100 ms)", busy)
    # the next command with the same --out, and twin replay of it, say where it is
    assert main(["replay", str(out), "--json"]) == 0
    err = capsys.readouterr().err
    assert f"{out} holds no run.mcap" in err and str(part / "run.mcap") in err
    again = twin_command("simulate", "--duration", "0.02", "--out", str(out), "--json")
    assert again.returncode == 0 and "did not finish" in again.stderr
    assert str(part) in again.stderr


def test_a_rig_lost_for_good_ends_the_run_as_rig_lost(tmp_path):
    """The rig falls silent at 1 s and stays so: after [monitor] rig_lost_s (2 s) without a
    frame the run stops with status rig-lost, exit 1, its log closed whole, the reason said."""
    done = twin_command("run", "--duration", "30", "--fault", "silence=100s@1", "--json",
                        "--out", str(tmp_path / "run"), timeout_s=240.0)
    assert done.returncode == 1, done.stderr
    s = json.loads(done.stdout)
    assert s["status"] == "rig-lost" and "rig_lost_s = 2 s" in s["message"]
    assert "Traceback" not in done.stderr and "rig_lost_s" in done.stderr
    if s["duration_s"] < 0.9 and run_too_busy(s):
        pytest.skip(f"not judged: an emulator held up for 2 s was lost before the silence "
                    f"(at {s['duration_s']:.3f} s); the machine was too busy: "
                    f"{run_too_busy(s)}")
    silent = [e for e in s["rig_events"] if e["kind"] == "rig-silent"][-1]
    assert silent["t_s"] == pytest.approx(1.0 - T_S - s["frames"]["first_sequence"] * T_S,
                                          abs=1e-9)
    assert s["duration_s"] == silent["t_s"]              # no frame after the silence began
    assert s["log"]["complete"]
    log = read_log(tmp_path / "run" / "run.mcap", topics=("/twin/events",))
    assert not log.truncated and any("rig_lost_s" in m.data["message"]
                                     for m in log.on("/twin/events"))
    lost_after_s = s["rig_lost_after_s"]
    judge_timing(2.0 <= lost_after_s <= 2.1, f"the run ended {lost_after_s:.3f} s after the "
                 f"rig's last frame (2 s .. 2.1 s)", run_too_busy(s))
    assert lost_after_s >= 2.0


def test_a_fault_after_the_run_and_an_unwritable_file_are_refused_before_anything_runs(
        tmp_path, capsys):
    assert main(["run", "--duration", "2", "--fault", "tip-mass=+0.05kg@2"]) == 2
    err = capsys.readouterr().err
    assert "--fault" in err and "tip-mass=+0.05kg@2" in err and "--duration 2" in err
    assert main(["run", "--html", str(tmp_path / "absent" / "x.html")]) == 2
    assert "--html" in capsys.readouterr().err
    assert main(["run", "--html", str(tmp_path)]) == 2          # a folder, not a file
    assert "expected a file" in capsys.readouterr().err


def test_a_write_that_fails_at_the_end_keeps_everything_else(tmp_path):
    """--html into a folder that is gone when the run ends: status failed, exit 1, the failed
    file named, no traceback, and the --out folder with its log and summary kept."""
    pictures = tmp_path / "pictures"
    pictures.mkdir()
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "twin.cli", "run", "--duration", "1.5",
                             "--html", str(pictures / "run.html"), "--out", str(out), "--json",
                             "--progress"], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        for line in proc.stderr:
            if line.strip() == "t = 0 s":
                break
        shutil.rmtree(pictures)
        stdout, stderr = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    assert proc.returncode == 1, stderr
    assert "Traceback" not in stderr
    s = json.loads(stdout)
    assert s["status"] == "failed" and any("--html" in f for f in s["failures"])
    assert str(pictures / "run.html") in s["message"]
    assert json.loads((out / "summary.json").read_text())["status"] == "failed"
    assert read_log(out / "run.mcap", topics=()).summaries["/rig/measurement"].n_messages > 0
