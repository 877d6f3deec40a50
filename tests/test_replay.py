"""``twin replay``: real logs of real runs read back, the twin rerun over them, plots, animation.

The lockstep log of ``twin run`` (the built-in emulator, ~10 s) is in the slow group; the rest
runs on ``twin step`` and ``twin simulate`` logs and on in-process frames of the emulated rig.
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import foxglove.messages as fm
import jsonschema
import numpy as np
import pytest
from PIL import Image

from chromium import WINDOW_PX, screenshot
from cli_process import REPO, twin_command
from load import judge_timing, run_queue_wait, too_busy
from model_builder.kinematics import pose
from model_builder.spec import DEFAULT_SPEC_PATH, load_spec
from rig_frames import CONFIG, record, watch
from twin.cli import main
from twin.logs.reader import read_log
from twin.logs.replay import LoggedFrame, match_events, rerun
from twin.view.scene import BACKGROUND_RGB, layout_for
from twin.view.timeline import BAR_PX

T_S = CONFIG.sampling_time_s
PER_TICK_STEP_TOPICS = ("/plant/measurement", "/controller/command")
SPEC = load_spec()
LAYOUT = layout_for(SPEC.geometry, SPEC.alpha_range_rad)
BACKGROUND = np.round(255 * np.array(BACKGROUND_RGB))


def replay(capsys, *argv: str, expect: int = 0) -> tuple[dict, str]:
    """``twin replay ARGV --json`` in this process: its one JSON object and its stderr."""
    code = main(["replay", *argv, "--json"])
    captured = capsys.readouterr()
    assert code == expect, captured.err
    return json.loads(captured.out), captured.err


@pytest.fixture(scope="module")
def step_log(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("step") / "run"
    done = twin_command("step", "--out", str(out), "--json")
    assert done.returncode == 0, done.stderr
    return out


# --- the rerun is the live run's per-frame code -----------------------------------------------

def test_rerun_of_recorded_frames_raises_the_lockstep_loops_events():
    frames = record(4.0, ("gauge-bias=C3:+0.02@2.5",))
    live = watch(frames)
    assert [(e.channel, e.cause) for e in live][:1] == [("C3", "sensor")]
    # a log holds every frame the host read, as the rig adapter decoded them, the reset's
    # first (rig time 0); a log of an earlier version starts at the frame after it
    logged = [LoggedFrame(f.t_s, k, f.sensed, f.applied_torque_nm, f.drive_enabled, 0.0)
              for k, f in enumerate(frames)]
    for held in (logged, logged[1:]):
        again = rerun(held, CONFIG)
        assert again.status == "completed" and again.n_frames == len(held)
        match = match_events([e.as_dict() for e in live], again.events, T_S)
        assert match.matched, match.pairs
        for i, event in zip(again.event_frames, again.events):
            assert event.t == held[i].t_s      # one time base: the rig time of its frame


# --- what a log holds ---------------------------------------------------------------------------

def test_step_log_round_trip_every_tick_on_every_topic_and_schema_valid(step_log, capsys):
    with (step_log / "step_with_vibration_control.csv").open() as fh:
        ticks_s = [float(row["t_s"]) for row in csv.DictReader(fh)]
    log = read_log(step_log / "run.mcap")
    assert not log.truncated
    for topic in PER_TICK_STEP_TOPICS:
        assert [m.data["t_s"] for m in log.on(topic)] == ticks_s, topic
        stamps = [m.log_time_ns for m in log.on(topic)]
        assert stamps == sorted(stamps)
    assert [m.data["k"] for m in log.on("/plant/measurement")] == list(range(len(ticks_s)))
    # a simulation logs no rig: the plant's topics only, each with messages, one scene entity
    assert set(log.summaries) == {*PER_TICK_STEP_TOPICS, "/linkage/scene"}
    assert all(s.n_messages > 0 for s in log.summaries.values())
    assert {e["id"] for m in log.on("/linkage/scene") for e in m.data["entities"]} == {"plant"}
    # records valid against their JSON Schemas; the scene's schema Foxglove's own descriptor
    validators = {}
    for m in log.messages:
        if m.topic == "/linkage/scene":
            continue
        if m.topic not in validators:
            body = log.schemas[m.topic][1]
            jsonschema.Draft202012Validator.check_schema(body)
            validators[m.topic] = jsonschema.Draft202012Validator(body)
        validators[m.topic].validate(m.data)
    assert set(validators) == set(PER_TICK_STEP_TOPICS)
    scene_schema = log.schema_records["/linkage/scene"]
    assert (scene_schema.name, scene_schema.encoding) == ("foxglove.SceneUpdate", "protobuf")
    assert scene_schema.data == fm.SceneUpdate.get_schema().data

    summary, _ = replay(capsys, str(step_log / "run.mcap"))
    assert {"duration_s", "topics", "events", "truncated", "metadata"} <= set(summary)
    assert summary["duration_s"] == pytest.approx(ticks_s[-1] - ticks_s[0], abs=1e-9)
    assert summary["truncated"] is False and summary["events"] == []
    for topic in PER_TICK_STEP_TOPICS:
        t = summary["topics"][topic]
        assert (t["count"], t["missing"]) == (len(ticks_s), 0)
        assert t["rate_hz"] == pytest.approx(1 / T_S, rel=1e-9)
        assert t["max_gap_s"] == pytest.approx(T_S, rel=1e-6)
    assert summary["rig_frames"]["missing"] == 0
    assert summary["metadata"]["spec"]["source"] == str(DEFAULT_SPEC_PATH)
    assert " step --out " in summary["metadata"]["run"]["command_line"]
    assert summary["metadata"]["run"]["version"]


def test_a_folder_means_its_run_mcap_and_bad_files_are_clear_errors(step_log, capsys, tmp_path):
    by_folder, _ = replay(capsys, str(step_log))
    assert by_folder["topics"]["/plant/measurement"]["count"] > 0
    text = tmp_path / "notes.mcap"
    text.write_text("this is not a log\n")
    for path, message in ((text, "not an MCAP file"), (tmp_path / "absent.mcap", "no such file"),
                          (tmp_path, "no such file")):
        assert main(["replay", str(path), "--json"]) == 2
        captured = capsys.readouterr()
        assert captured.out == "" and message in captured.err


def test_a_log_cut_in_the_middle_replays_what_it_holds_with_a_warning(step_log, capsys,
                                                                       tmp_path):
    whole = (step_log / "run.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(whole[:len(whole) * 3 // 5])
    summary, err = replay(capsys, str(cut), "--rerun", "--plot", str(tmp_path / "cut.png"))
    assert summary["truncated"] is True and "warning" in err and "cut off" in err
    n = summary["topics"]["/plant/measurement"]["count"]
    assert 0 < n < len(read_log(step_log / "run.mcap").on("/plant/measurement"))
    assert summary["rerun"]["frames"] == n
    assert Image.open(tmp_path / "cut.png").size[0] > 0


# --- crash safety at the command level ------------------------------------------------------

def _rows_on_disk(path: Path) -> int:
    """Complete data rows of a streamed CSV as the disk holds them now."""
    try:
        return max(0, path.read_bytes().count(b"\n") - 1)
    except FileNotFoundError:
        return 0


@pytest.fixture(scope="module")
def killed_simulate(tmp_path_factory) -> tuple[Path, int, str | None]:
    """``twin simulate --duration 30 --out D`` killed with SIGKILL mid-run: its partial folder,
    how many ticks its streamed CSV had on disk 100 ms before the kill, and whether the process
    was too busy to keep a timing promise (its run-queue wait)."""
    out = tmp_path_factory.mktemp("killed") / "sim"
    proc = subprocess.Popen([sys.executable, "-m", "twin.cli", "simulate", "--duration", "30",
                             "--out", str(out), "--json"], cwd=REPO, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    partial = out.parent / f".sim.partial-{proc.pid}"
    seen: list[tuple[float, int]] = []            # (monotonic s, CSV rows on disk)
    try:
        deadline = time.monotonic() + 120.0
        armed_at = None
        while time.monotonic() < deadline and proc.poll() is None:
            seen.append((time.monotonic(), _rows_on_disk(partial / "simulate.csv")))
            if armed_at is None and seen[-1][1] >= 6000:
                armed_at = seen[-1][0]
            if armed_at is not None and seen[-1][0] - armed_at > 0.25:
                break
            time.sleep(0.01)
        assert proc.poll() is None, "the run ended before it could be killed"
        busy = too_busy(run_queue_wait(proc.pid), "the simulation")
        os.killpg(proc.pid, signal.SIGKILL)
        killed_at = time.monotonic()
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    written = max(n for t, n in seen if t <= killed_at - 0.100)
    assert written >= 6000
    return partial, written, busy


def test_a_killed_run_replays_up_to_its_cut_with_a_warning(killed_simulate, tmp_path):
    partial, _, _ = killed_simulate
    done = twin_command("replay", str(partial / "run.mcap"), "--json", "--plot",
                        str(tmp_path / "killed.png"))
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr
    assert re.search(r"warning: .*cut off", done.stderr)
    summary = json.loads(done.stdout)
    assert summary["truncated"] is True
    recovered = read_log(partial / "run.mcap").on("/plant/measurement")
    assert summary["topics"]["/plant/measurement"]["count"] == len(recovered) > 0
    # what was recovered is the run from its start, tick by tick, as the CSV beside it has it
    with (partial / "simulate.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    n = min(len(rows), len(recovered))
    assert n > 0
    for m, row in zip(recovered[:n], rows[:n]):
        assert (m.data["t_s"], m.data["alpha_rad"]) == (float(row["t_s"]), float(row["alpha_rad"]))
    ticks = np.array([m.data["t_s"] for m in recovered])
    np.testing.assert_allclose(ticks, np.arange(len(ticks)) * T_S, atol=1e-9)


def test_a_killed_run_loses_at_most_its_last_100_ms(killed_simulate):
    partial, written, busy = killed_simulate
    recovered = read_log(partial / "run.mcap").on("/plant/measurement")
    judge_timing(len(recovered) >= written, f"the log holds {len(recovered)} ticks, the CSV "
                 f"had {written} on disk 100 ms before the kill", busy)


# --- plots and the animation ----------------------------------------------------------------

def _pixels(points_m: np.ndarray) -> np.ndarray:
    """Where plane points (m) land in the window: a pinhole on the plane's normal through the
    layout's centre at its camera distance, with its vertical field of view."""
    w, h = WINDOW_PX[0], WINDOW_PX[1] - BAR_PX      # the scene's pane, above the timeline
    focal_px = (h / 2) / math.tan(math.radians(LAYOUT.fov_deg) / 2)
    rel = (np.atleast_2d(points_m) - LAYOUT.center_m) / LAYOUT.camera_distance_m
    return np.column_stack([w / 2 + focal_px * rel[:, 0], h / 2 - focal_px * rel[:, 1]])


def assert_self_contained_and_drawn(html: Path, png: Path, alphas_rad: np.ndarray) -> None:
    """No fetch but data: URLs, and a shot in which the linkage's region holds ink."""
    text = html.read_text()
    assert all(u.startswith("data:") for u in re.findall(r'fetch\("([^"]*)"', text))
    assert not re.search(r'(src|href)\s*=\s*["\']?\s*(https?:)?//', text)
    assert set(re.findall(r'https?://[^\s"\'<>)]+', text)) <= {"http://www.w3.org/1999/xhtml"}
    shot = screenshot(html.resolve().as_uri(), png)
    assert {u.split(":", 1)[0] for u in shot.requested_urls} <= {"file", "data"}
    img = np.asarray(Image.open(png).convert("RGB")).astype(int)
    values, counts = np.unique(img.reshape(-1, 3), axis=0, return_counts=True)
    assert np.all(np.abs(values[np.argmax(counts)] - BACKGROUND) <= 3)   # the page's background
    ink = np.abs(img - BACKGROUND).max(axis=2) > 12
    joints = []
    for a in np.linspace(alphas_rad.min(), alphas_rad.max(), 9):
        p = pose(SPEC.geometry, a)
        joints += [p.a_m, p.b_m, p.c_m, p.d_m]
    (c0, r1), (c1, r0) = _pixels(np.array([np.min(joints, axis=0), np.max(joints, axis=0)]))
    region = ink[int(r0):int(np.ceil(r1)), int(c0):int(np.ceil(c1))]
    assert region.mean() > 0.02
    for pivot in (LAYOUT.pivot_a_m, LAYOUT.pivot_d_m):             # the ground where it is
        col, row = np.round(_pixels(np.array(pivot))[0]).astype(int)
        assert ink[row - 2:row + 3, col - 2:col + 3].all()


def test_plot_and_animation_of_a_step_log(step_log, capsys, tmp_path):
    summary, _ = replay(capsys, str(step_log), "--plot", str(tmp_path / "step.png"), "--html",
                        str(tmp_path / "step.html"))
    assert summary["plot"] == str(tmp_path / "step.png") and "rerun" not in summary
    width, height = Image.open(tmp_path / "step.png").size
    assert width > 800 and height > 600
    alphas = np.array([m.data["alpha_rad"] for m in read_log(step_log / "run.mcap")
                       .on("/plant/measurement")])
    assert_self_contained_and_drawn(tmp_path / "step.html", tmp_path / "step_shot.png", alphas)


# --- the lockstep log of twin run (slow: the emulator runs in real time) ---------------------

@pytest.fixture(scope="module")
def lockstep_log(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("lockstep") / "run"
    done = twin_command("run", "--duration", "4", "--fault", "gauge-bias=C3:+0.02@2.5",
                        "--out", str(out), "--json", timeout_s=300.0)
    assert done.returncode == 0, done.stderr
    return out


@pytest.mark.slow
def test_rerun_of_a_lockstep_log_reproduces_the_live_events(lockstep_log, capsys):
    live = json.loads((lockstep_log / "events.json").read_text())
    assert live and live[0]["channel"] == "C3"
    summary, _ = replay(capsys, str(lockstep_log / "run.mcap"), "--rerun")
    rerun_events = summary["rerun_events"]
    assert [(e["channel"], e["cause"]) for e in rerun_events] == [
        (e["channel"], e["cause"]) for e in live]
    for a, b in zip(live, rerun_events):
        assert abs(a["t"] - b["t"]) <= T_S * (1 + 1e-6)
    assert summary["rerun_match"]["matched"]
    assert [(e["channel"], e["cause"]) for e in summary["events"]] == [
        (e["channel"], e["cause"]) for e in live]
    # the same code on the same frames: the logged residuals to the last bit
    d = summary["rerun"]["residual_max_abs_difference"]
    assert d["alpha_sectors"] == 0.0
    assert max(d["c1_per_m"], d["c3_per_m"], d["torque_nm"]) <= 1e-12
    assert summary["rerun"]["frames"] == summary["topics"]["/rig/measurement"]["count"]


@pytest.mark.slow
def test_changed_monitor_thresholds_change_the_rerun_events(lockstep_log, capsys, tmp_path):
    deaf = tmp_path / "deaf.toml"
    deaf.write_text("[monitor]\nspike_sigma = 1000.0\n")
    text = DEFAULT_SPEC_PATH.read_text(encoding="utf-8")
    spec = tmp_path / "deaf_spec.toml"
    spec.write_text(re.sub(r"(?m)^spike_sigma = [0-9.]+", "spike_sigma = 1000.0", text))
    for option, path in (("--monitor", deaf), ("--spec", spec)):
        summary, _ = replay(capsys, str(lockstep_log), option, str(path))
        assert "spike" not in {e["kind"] for e in summary["rerun_events"]}, option
        assert "spike" in {e["kind"] for e in summary["events"]}
        assert summary["rerun_match"]["matched"] is False


@pytest.mark.slow
def test_plot_and_animation_of_a_lockstep_log(lockstep_log, capsys, tmp_path):
    summary, _ = replay(capsys, str(lockstep_log), "--plot", str(tmp_path / "run.png"),
                        "--html", str(tmp_path / "run.html"))
    assert summary["rerun_match"]["matched"]
    assert Image.open(tmp_path / "run.png").size[1] > 1000         # seven panels
    alphas = np.array([m.data["alpha_rad"] for m in read_log(lockstep_log / "run.mcap")
                       .on("/rig/measurement")])
    assert_self_contained_and_drawn(tmp_path / "run.html", tmp_path / "run_shot.png", alphas)


# --- logs written by earlier versions -------------------------------------------------------

OLD_LOGS = Path(__file__).parent / "logs"
"""Logs written by version 7cedc72 (JSON scene and events, a twin step log with a simulated
/rig/measurement and empty channels registered), cut to a few hundred messages by rewriting
their records unchanged: ``step_7cedc72.mcap`` the first 0.4 s of ``twin step --out``,
``run_7cedc72.mcap`` 1.5-1.8 s of ``twin run --fault follower-stiffness=-10%@1.5 --out`` (one
event)."""


def test_a_step_log_of_the_previous_format_replays_and_calibrates(capsys, tmp_path):
    from twin.calibration.logs import load_log
    path = OLD_LOGS / "step_7cedc72.mcap"
    log = read_log(path)
    for m in log.messages:          # still valid against the JSON Schemas the file holds
        jsonschema.Draft202012Validator(log.schemas[m.topic][1]).validate(m.data)
    summary, _ = replay(capsys, str(path), "--plot", str(tmp_path / "old.png"), "--html",
                        str(tmp_path / "old.html"))
    assert summary["topics"]["/rig/measurement"]["count"] == 201
    assert summary["rig_frames"]["missing"] == 0 and summary["events"] == []
    assert Image.open(tmp_path / "old.png").size[0] > 800
    alphas = np.array([m.data["alpha_rad"] for m in log.on("/plant/measurement")])
    assert_self_contained_and_drawn(tmp_path / "old.html", tmp_path / "old_shot.png", alphas)
    loaded = load_log(path)
    assert len(loaded.frames) == 201 and loaded.torque_lag == 0     # a simulated loop's log


def test_a_lockstep_log_of_the_previous_format_reads_its_events(capsys, tmp_path):
    summary, _ = replay(capsys, str(OLD_LOGS / "run_7cedc72.mcap"), "--plot",
                        str(tmp_path / "old.png"))
    (event,) = summary["events"]
    assert (event["channel"], event["kind"], event["cause"]) == ("C3", "shift", "stiffness")
    assert event["t"] == pytest.approx(1.678, abs=1e-3)
    assert summary["topics"]["/twin/prediction"]["count"] == 151
    assert Image.open(tmp_path / "old.png").size[1] > 1000


# --- what replay.png marks ------------------------------------------------------------------

def test_an_event_the_rerun_raised_again_is_marked_once():
    from validation.run_figures import EventMark, merge_events
    marks = [EventMark(1.680, "C3 shift (stiffness)"), EventMark(1.681, "C3 shift (stiffness)",
                                                                 True),
             EventMark(2.5, "alpha spike (sensor)"), EventMark(3.0, "torque (actuator)", True)]
    merged = merge_events(marks)
    assert [(m.t_s, m.by) for m in merged] == [(1.680, "logged and rerun"), (2.5, "logged"),
                                               (3.0, "rerun")]


def test_the_fault_comes_from_the_command_line_and_stops_from_the_drive_bits():
    from validation.run_figures import injected_faults, stopped_spans
    log = read_log(OLD_LOGS / "run_7cedc72.mcap")
    assert injected_faults(log) == [(1.5, "follower-stiffness=-10%@1.5")]
    t = np.arange(10) * T_S
    enabled = np.array([0, 0, 1, 1, 1, 0, 1, 1, 0, 0])
    spans = stopped_spans({"t_s": t, "drive_enabled": enabled})
    np.testing.assert_allclose(spans, [(-0.5 * T_S, 1.5 * T_S), (4.5 * T_S, 5.5 * T_S),
                                       (7.5 * T_S, 9.5 * T_S)], atol=1e-12)


def test_the_rolling_rms_of_whole_sector_flicker_is_its_level():
    """+-1 sector alternating: raw a barcode, RMS exactly 1; a step to 3: RMS 3 a window on."""
    from validation.run_figures import rolling_rms
    t = np.arange(1000) * T_S
    flicker = np.where(np.arange(1000) % 2, 1.0, -1.0)
    np.testing.assert_allclose(rolling_rms(t, flicker, 0.1), 1.0, rtol=1e-12)
    step = np.where(t < 1.0, 0.0, 3.0)
    rms = rolling_rms(t, step, 0.1)
    assert rms[t < 1.0].max() == 0.0 and np.allclose(rms[t >= 1.1], 3.0)
