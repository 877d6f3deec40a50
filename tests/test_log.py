"""The MCAP run log: round trip, drop policy, crash safety, cut-off and foreign files, shutdown."""

import io
import json
import math
import os
import signal
import subprocess
import sys
import threading

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.records import Schema

from load import judge_timing, run_queue_wait, too_busy
from twin.logs.writer import STATS_METADATA, LogError, McapLog, Topic
from twin.logs.decoding import MessageDecodeError, PlainDecoderFactory, decoder
from twin.logs.reader import LogFormatError, read_log
import foxglove.messages as fm

from twin.logs.schemas import (RunClock, SceneBody, event_text, log_event, record_schema,
                              scene_update, stamp)

T_S = 2e-3
CLOCK = RunClock(1_700_000_000_000_000_000)
RIG = record_schema("fourbar.RigMeasurement", "what the rig's cards read", (
    "t_s", "alpha_rad", "c1_per_m", "c3_per_m"), ("k", "encoder_count"))
TERMS = record_schema("fourbar.TorqueTerms", "the controller's torque terms", (
    "t_s", "total_nm", "gravity_nm"), ("k",))
TOPICS = (Topic("/rig/measurement", "fourbar.RigMeasurement", RIG),
          Topic("/controller/terms", "fourbar.TorqueTerms", TERMS),
          Topic("/events", "foxglove.Log", fm.Log),
          Topic("/scene", "foxglove.SceneUpdate", fm.SceneUpdate, "scene"))
PER_TICK = ("/rig/measurement", "/controller/terms")


def links_at(t_s: float) -> tuple[np.ndarray, ...]:
    """Three straight links of a toy linkage (m)."""
    s = np.linspace(0.0, 1.0, 5)[:, None]
    a, b, c = np.array([0.0, 0.0]), 0.3 * np.array([math.cos(t_s), math.sin(t_s)]), np.array(
        [0.5, 0.2])
    return (a + s * (b - a), b + s * (c - b), np.array([0.6, 0.0]) + s * (c - [0.6, 0.0]))


def write_ticks(log: McapLog, n_ticks: int) -> None:
    """Per-tick measurement and terms, an event every 100 ticks, a scene every 16."""
    for k in range(n_ticks):
        t = k * T_S
        t_ns = CLOCK.t_ns(t)
        log.write("/rig/measurement", {"k": k, "t_s": t, "alpha_rad": math.sin(t),
                                       "c1_per_m": float("nan") if k == 3 else 1e-3 * t,
                                       "c3_per_m": np.float64(-2e-3), "encoder_count": 7 * k},
                  t_ns)
        log.write("/controller/terms", {"k": np.int64(k), "t_s": t, "total_nm": 0.5,
                                        "gravity_nm": 0.4, "twin0_alpha_rad": 0.1}, t_ns)
        if k % 100 == 50:
            event = {"t": t, "channel": "c1", "kind": "residual", "magnitude": 3.5,
                     "cause": "gauge step"}
            log.write("/events", log_event(event, CLOCK, line=12), t_ns)
        if k % 16 == 0:
            bodies = [SceneBody("twin", links_at(t), (0.1, 0.4, 1.0, 1.0)),
                      SceneBody("rig", links_at(t + 0.1), (1.0, 0.3, 0.1, 0.8))]
            log.write("/scene", scene_update(bodies, t_ns), t_ns)


def test_round_trip_every_tick_in_order_and_valid_against_its_schema(tmp_path):
    path = tmp_path / "run.mcap"
    n_ticks = 600
    with McapLog(path, TOPICS, queue_capacity=10_000) as log:
        log.add_metadata("spec", {"toml": "[links.crank]\nlength_m = 0.3\n"})
        log.add_metadata("command", {"argv": "twin run --out runs/x", "version": "0.1.0"})
        write_ticks(log, n_ticks)
    assert log.dropped == dict.fromkeys(log.dropped, 0)

    # Every message valid against its schema: a record against its JSON Schema; a Foxglove
    # message parsed by the published descriptor the SDK ships (the file's schema is that
    # descriptor, byte for byte; the decoder refuses a message it does not read).
    by_topic: dict[str, list] = {}
    validators: dict[int, jsonschema.Draft202012Validator] = {}
    published = {"foxglove.SceneUpdate": fm.SceneUpdate.get_schema().data,
                 "foxglove.Log": fm.Log.get_schema().data}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[PlainDecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            if schema.encoding == "protobuf":
                assert schema.data == published[schema.name]
            else:
                if schema.id not in validators:
                    body = json.loads(schema.data)
                    jsonschema.Draft202012Validator.check_schema(body)
                    validators[schema.id] = jsonschema.Draft202012Validator(body)
                validators[schema.id].validate(decoded)
            by_topic.setdefault(channel.topic, []).append((schema.name, message, decoded))
    for topic in PER_TICK:
        rows = by_topic[topic]
        assert [d["k"] for _, _, d in rows] == list(range(n_ticks))
        assert [m.log_time for _, m, _ in rows] == [CLOCK.t_ns(k * T_S) for k in range(n_ticks)]
        assert all(m.publish_time == m.log_time for _, m, _ in rows)
    assert {name for name, _, _ in by_topic["/scene"]} == {"foxglove.SceneUpdate"}
    assert {name for name, _, _ in by_topic["/events"]} == {"foxglove.Log"}
    assert len(by_topic["/scene"]) == len(range(0, n_ticks, 16))
    assert len(by_topic["/events"]) == len(range(50, n_ticks, 100))
    assert by_topic["/rig/measurement"][3][2]["c1_per_m"] is None      # NaN logged as null

    run = read_log(path)
    assert not run.truncated and run.note == ""
    assert run.metadata["spec"]["toml"].startswith("[links.crank]")
    assert run.metadata["command"]["argv"] == "twin run --out runs/x"
    assert run.metadata[STATS_METADATA]["/rig/measurement.written"] == str(n_ticks)
    assert run.metadata[STATS_METADATA]["/scene.dropped"] == "0"
    rig = run.summaries["/rig/measurement"]
    assert (rig.n_messages, rig.n_missing, rig.schema_name) == (n_ticks, 0,
                                                                "fourbar.RigMeasurement")
    assert rig.rate_hz == pytest.approx(1 / T_S, rel=1e-9)
    assert rig.max_gap_s == pytest.approx(T_S, rel=1e-6)
    assert run.schemas["/scene"][0] == "foxglove.SceneUpdate"

    scene = run.on("/scene")[1].data
    assert [e["id"] for e in scene["entities"]] == ["twin", "rig"]
    assert scene["entities"][0]["timestamp"] == stamp(CLOCK.t_ns(16 * T_S))
    strip = scene["entities"][0]["lines"][1]
    assert strip["type"] == 0 and len(scene["entities"][0]["lines"]) == 3
    assert [[p["x"], p["y"], p["z"]] for p in strip["points"]] == [
        [x, y, 0.0] for x, y in links_at(16 * T_S)[1].tolist()]
    event = run.on("/events")[0].data
    assert event["level"] == fm.LogLevel.Warning.value and event["line"] == 12
    assert "residual on c1" in event["message"] and "gauge step" in event["message"]


class GatedStream(io.BytesIO):
    """An in-memory file whose flush stalls while ``gate`` is clear (a disk that stopped)."""

    def __init__(self) -> None:
        super().__init__()
        self.gate = threading.Event()
        self.gate.set()
        self.blocked = threading.Event()

    def flush(self) -> None:
        if not self.gate.is_set():
            self.blocked.set()
            self.gate.wait(10.0)
        super().flush()


def stalled_log(**limits) -> tuple[McapLog, GatedStream]:
    stream = GatedStream()
    marker = record_schema("fourbar.Marker", "a numbered test marker", (), ("i",))
    log = McapLog(stream, (Topic("/m", "fourbar.RigMeasurement", RIG),
                           Topic("/scene", "fourbar.Marker", marker, "scene")), **limits)
    stream.gate.clear()
    assert stream.blocked.wait(5.0), "the writer never reached its flush"
    return log, stream


def reopen(stream: GatedStream, tmp_path):
    path = tmp_path / "stalled.mcap"
    path.write_bytes(stream.getvalue())
    return read_log(path)


def tick(k: int) -> dict:
    return {"k": k, "encoder_count": k, "t_s": k * T_S, "alpha_rad": 0.0, "c1_per_m": 0.0,
            "c3_per_m": 0.0}


def test_full_queue_drops_oldest_scenes_first_and_never_a_measurement(tmp_path):
    log, stream = stalled_log(queue_capacity=10)
    try:
        t_ns = CLOCK.t_ns(0.0)
        for k in range(4):
            log.write("/m", tick(k), t_ns)
        for i in range(20):                 # 4 measurements + the 6 newest scenes fit
            log.write("/scene", {"i": i}, t_ns)
        assert log.dropped == {"/m": 0, "/scene": 14}
        for k in range(4, 7):               # each new measurement evicts the oldest scene
            log.write("/m", tick(k), t_ns)
        assert log.dropped == {"/m": 0, "/scene": 17}
        assert log.backlog == 10
    finally:
        stream.gate.set()
        log.close()
    run = reopen(stream, tmp_path)
    assert [m.data["k"] for m in run.on("/m")] == list(range(7))
    assert [m.data["i"] for m in run.on("/scene")] == [17, 18, 19]
    assert run.summaries["/scene"].n_missing == 17
    assert run.metadata[STATS_METADATA]["/scene.dropped"] == "17"


def test_measurements_past_the_hard_cap_are_refused_and_counted(tmp_path):
    log, stream = stalled_log(queue_capacity=4, measurement_cap=6)
    try:
        for k in range(10):
            log.write("/m", tick(k), CLOCK.t_ns(k * T_S))
        log.write("/scene", {"i": 0}, CLOCK.t_ns(0.0))
        assert log.dropped == {"/m": 4, "/scene": 1}
    finally:
        stream.gate.set()
        log.close()
    run = reopen(stream, tmp_path)
    assert [m.data["k"] for m in run.on("/m")] == list(range(6))
    assert run.summaries["/m"].n_missing == 4
    assert run.metadata[STATS_METADATA]["/m.dropped"] == "4"
    assert run.metadata[STATS_METADATA]["/m.enqueued"] == "10"


def test_close_writes_everything_queued_however_long_it_takes(tmp_path):
    """A disk stalled while 20,000 measurements queued up (40 s of a 500 Hz run): the close
    drains them all -- each drain pass is bounded by the flush interval, the close is not --
    and the log's own stats say so (before issue 19 a close wrote one flush interval's worth
    and the rest was neither written nor counted as dropped)."""
    log, stream = stalled_log(queue_capacity=4096, measurement_cap=65536)
    t_ns = CLOCK.t_ns(0.0)
    for k in range(20_000):
        log.write("/m", tick(k), t_ns)
    log.add_metadata("count", lambda: {"written": str(log.stats().written["/m"])})
    stream.gate.set()
    log.close()
    run = reopen(stream, tmp_path)
    assert [m.data["k"] for m in run.on("/m")] == list(range(20_000))
    stats = run.metadata[STATS_METADATA]
    assert (stats["/m.enqueued"], stats["/m.written"], stats["/m.dropped"],
            stats["/m.unwritten"]) == ("20000", "20000", "0", "0")
    # a metadata record made when the writer reaches it: every message before it written
    assert run.metadata["count"] == {"written": "20000"}


CHILD = """
import math, os, sys, time
import numpy as np
from twin.logs.writer import McapLog, Topic
import foxglove.messages as fm
from twin.logs.schemas import RunClock, SceneBody, record_schema, scene_update

path, rate_hz = sys.argv[1], float(sys.argv[2])
fields = [f"x{j}_rad" for j in range(25)]                    # ~750 bytes of JSON a message
schema = record_schema("fourbar.Test", "test record", fields, ["k"])
topics = [Topic(f"/m{i}", "fourbar.Test", schema) for i in range(5)]
topics.append(Topic("/scene", "foxglove.SceneUpdate", fm.SceneUpdate, "scene"))
clock, period_s, s = RunClock(), 1.0 / rate_hz, np.linspace(0.0, 0.3, 12)[:, None]
with McapLog(path, topics) as log:
    deadline, k = time.perf_counter(), 0
    while True:
        deadline += period_s
        while (left := deadline - time.perf_counter()) > 0:
            time.sleep(min(left, 2e-4))
        t = k * period_s
        for i in range(5):
            log.write(f"/m{i}", {"k": k, **{f: math.sin(t + j) for j, f in enumerate(fields)}},
                      clock.t_ns(t))
        if k % max(1, round(rate_hz / 30)) == 0:
            links = tuple(np.hstack([s * math.cos(t + j), s * math.sin(t + j)]) for j in range(3))
            log.write("/scene", scene_update([SceneBody("twin", links, (0, 0, 1, 1))],
                                             clock.t_ns(t)), clock.t_ns(t))
        os.write(1, b"%d\\n" % k)
        k += 1
"""


@pytest.mark.parametrize("rate_hz, run_s", [(500.0, 0.8), (20.0, 0.8)])
def test_sigkill_loses_at_most_the_last_100_ms(tmp_path, rate_hz, run_s):
    """The writer flushes every 50 ms, so a killed process loses at most ~100 ms -- if its
    writer thread gets a CPU when it needs one: on a machine too busy for that (measured by
    the child's run-queue wait) the loss is reported, not judged."""
    script, path = tmp_path / "child.py", tmp_path / "killed.mcap"
    script.write_text(CHILD)
    child = subprocess.Popen([sys.executable, str(script), str(path), str(rate_hz)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        last_enqueued = -1
        for line in child.stdout:
            last_enqueued = int(line)
            if last_enqueued >= rate_hz * run_s:
                break
        scheduling = run_queue_wait(child.pid)
        os.kill(child.pid, signal.SIGKILL)
        tail = child.stdout.read().split()
        child.wait(10.0)
        errors = child.stderr.read().decode()
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
        child.stdout.close()
        child.stderr.close()
    last_enqueued = int(tail[-1]) if tail else last_enqueued
    assert last_enqueued >= rate_hz * run_s, f"the child stopped before it was killed: {errors}"
    run = read_log(path)
    assert run.truncated and "cut off" in run.note
    recovered = [[m.data["k"] for m in run.on(f"/m{i}")] for i in range(5)]
    for ks in recovered:                    # every tick from the start up to the cut
        assert ks == list(range(len(ks)))
    last_recovered = min(len(ks) for ks in recovered) - 1
    lost_s = (last_enqueued - last_recovered) / rate_hz
    judge_timing(lost_s <= 0.100, f"a SIGKILL lost {lost_s * 1e3:.0f} ms of the log (<= 100 ms "
                 f"promised)", too_busy(scheduling, "the logging process"))


def complete_log_bytes(tmp_path) -> bytes:
    path = tmp_path / "whole.mcap"
    with McapLog(path, TOPICS, chunk_size_bytes=8192) as log:
        log.add_metadata("spec", {"toml": "x = 1"})
        write_ticks(log, 300)
    return path.read_bytes()


def test_a_cut_off_file_reads_up_to_its_cut_with_a_flag(tmp_path):
    whole = complete_log_bytes(tmp_path)
    full = read_log(tmp_path / "whole.mcap")
    ticks = [m.data["k"] for m in full.on("/rig/measurement")]
    for n_bytes in (len(whole) - 1, len(whole) - 8, len(whole) - 200, len(whole) // 2, 40, 8):
        cut = tmp_path / f"cut{n_bytes}.mcap"
        cut.write_bytes(whole[:n_bytes])
        run = read_log(cut)
        assert run.truncated and str(n_bytes) in run.note
        got = [m.data["k"] for m in run.on("/rig/measurement")]
        assert got == ticks[:len(got)]
        if "/rig/measurement" in run.summaries:
            assert run.summaries["/rig/measurement"].n_messages == len(got)
    assert len(read_log(tmp_path / f"cut{len(whole) // 2}.mcap").on("/rig/measurement")) > 0


@pytest.mark.parametrize("content, match", [
    (b"", "not an MCAP file"),
    (b"time,alpha\n0.0,0.1\n", "not an MCAP file"),
    (b"PK\x03\x04" + bytes(100), "not an MCAP file"),
])
def test_a_foreign_file_is_a_twin_error(tmp_path, content, match):
    path = tmp_path / "foreign.mcap"
    path.write_bytes(content)
    with pytest.raises(LogFormatError, match=match):
        read_log(path)


def test_a_corrupt_whole_chunk_is_a_twin_error(tmp_path):
    whole = bytearray(complete_log_bytes(tmp_path))
    middle = len(whole) // 2
    whole[middle:middle + 64] = bytes(64)
    path = tmp_path / "corrupt.mcap"
    path.write_bytes(bytes(whole))
    with pytest.raises(LogFormatError, match="corrupt"):
        read_log(path)


def writer_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name == "mcap-log-writer"]


@pytest.mark.parametrize("exc_type", [RuntimeError, KeyboardInterrupt])
def test_an_exception_in_the_block_still_finishes_the_file_and_joins(tmp_path, exc_type):
    path = tmp_path / "interrupted.mcap"
    with pytest.raises(exc_type), McapLog(path, TOPICS) as log:
        write_ticks(log, 50)
        raise exc_type("stop")
    assert writer_threads() == []
    run = read_log(path)
    assert not run.truncated and len(run.on("/rig/measurement")) == 50
    with pytest.raises(LogError, match="closed"):
        log.write("/rig/measurement", tick(50), CLOCK.t_ns(0.1))
    log.close()                             # a second close does nothing


class FullDisk(io.BytesIO):
    """A stream that refuses writes once ``full`` is set."""

    full = False

    def write(self, data) -> int:
        if self.full and data:
            raise OSError(28, "No space left on device")
        return super().write(data)


def test_a_failing_disk_is_reported_to_the_writer_and_at_close(tmp_path):
    stream = FullDisk()
    log = McapLog(stream, TOPICS, flush_interval_s=0.01)
    stream.full = True
    with pytest.raises(LogError, match="No space left"):
        for k in range(100_000):
            log.write("/rig/measurement", tick(k), CLOCK.t_ns(k * T_S))
            threading.Event().wait(1e-4)
    with pytest.raises(LogError, match="writer failed"):
        log.close()
    assert writer_threads() == []


@pytest.mark.parametrize("call, match", [
    (lambda log: log.write("/nope", {}, CLOCK.t_ns(0.0)), "not declared"),
    (lambda log: log.write("/rig/measurement", tick(0), 2_000_000), "epoch nanoseconds"),
    (lambda log: log.add_metadata("rig", {"gain": 3.0}), "expected str keys and values"),
    (lambda log: log.add_metadata(STATS_METADATA, {}), "already used"),
])
def test_misuse_is_refused_with_a_log_error(tmp_path, call, match):
    with McapLog(tmp_path / "x.mcap", TOPICS) as log, pytest.raises(LogError, match=match):
        call(log)


@pytest.mark.parametrize("kwargs, match", [
    ({"topics": TOPICS + TOPICS[:1]}, "distinct"),
    ({"topics": TOPICS, "queue_capacity": 10, "measurement_cap": 5}, "queue_capacity"),
    ({"topics": TOPICS, "flush_interval_s": 0.0}, "flush_interval_s"),
])
def test_bad_log_settings_are_refused(tmp_path, kwargs, match):
    with pytest.raises(LogError, match=match):
        McapLog(tmp_path / "x.mcap", **kwargs)


def test_run_clock_and_stamps():
    assert CLOCK.t_ns(0.0) == CLOCK.start_ns
    assert CLOCK.t_ns(1.5) - CLOCK.start_ns == 1_500_000_000
    assert CLOCK.t_s(CLOCK.t_ns(0.25)) == 0.25
    assert stamp(CLOCK.t_ns(1.5)) == {"sec": 1_700_000_001, "nsec": 500_000_000}
    with pytest.raises(ValueError, match="epoch"):
        RunClock(0)


def test_scene_and_event_helpers_refuse_bad_input():
    with pytest.raises(ValueError, match="shape"):
        scene_update([SceneBody("twin", (np.zeros((4, 3)),), (0, 0, 1, 1))], CLOCK.start_ns)
    with pytest.raises(ValueError, match="color_rgba"):
        scene_update([SceneBody("twin", links_at(0.0), (0, 0, 2, 1))], CLOCK.start_ns)


def broken(message: dict, path: tuple, value) -> dict:
    """A deep copy of ``message`` with the item at ``path`` replaced (or removed if None)."""
    out = json.loads(json.dumps(message))
    node = out
    for key in path[:-1]:
        node = node[key]
    if value is None:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return out


@pytest.mark.parametrize("message", [
    broken(tick(0), ("alpha_rad",), "0.1"),
    broken(tick(0), ("k",), None),
    broken(tick(0), ("k",), 0.5),
])
def test_a_record_schema_rejects_what_a_plot_could_not_read(message):
    jsonschema.Draft202012Validator(RIG).validate(tick(0))
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.Draft202012Validator(RIG).validate(message)


SCENE_BYTES = scene_update([SceneBody("twin", links_at(0.0), (0, 0, 1, 1))],
                           CLOCK.start_ns).encode()


@pytest.mark.parametrize("data", [
    SCENE_BYTES[:-3],                                    # cut inside a point
    SCENE_BYTES + bytes([0xF8, 0x06, 0x01]),            # field 111, which SceneUpdate lacks
    b"\xff" * 12,
])
def test_a_foxglove_message_that_its_published_schema_does_not_read_is_refused(data):
    schema = Schema(id=1, name="foxglove.SceneUpdate", encoding="protobuf",
                    data=fm.SceneUpdate.get_schema().data)
    decode = decoder(schema, "protobuf")
    assert [e["id"] for e in decode(SCENE_BYTES)["entities"]] == ["twin"]
    with pytest.raises(MessageDecodeError):
        decode(data)


def test_event_lines_need_every_field():
    assert event_text({"t": 0.25, "channel": "C3", "kind": "shift", "magnitude": 2e-4,
                       "cause": "stiffness"}) == ("shift on C3 at t = 0.2500 s: magnitude "
                                                  "0.0002 (stiffness)")
    with pytest.raises(ValueError, match="missing"):
        event_text({"t": 0.1, "channel": "c1"})
