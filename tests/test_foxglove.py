"""Foxglove live: the log's topics streamed by the SDK's WebSocket server, received by a client
that speaks the Foxglove protocol (subprotocol ``foxglove.sdk.v1``) as the Foxglove app does,
during real runs; loopback only; the layout file shipped for it."""

from __future__ import annotations

import json
import math
import re
import socket
import subprocess
import sys
import threading
import time

import foxglove.messages as fm
import numpy as np
import pytest

from cli_process import REPO, twin_command
from foxglove_client import SUBPROTOCOL, capture_live
from model_builder.kinematics import pose
from model_builder.spec import load_spec
from twin.logs.schemas import RunClock, SceneBody, record_schema, scene_update
from twin.logs.endpoint import Endpoint, claim
from twin.logs.writer import SCENE, McapLog, Topic

SPEC = load_spec()
CLOCK = RunClock()
MEASUREMENT = record_schema("fourbar.Test", "a test record", ("t_s", "alpha_rad"), ("k",))


def links(alpha_rad: float) -> tuple[np.ndarray, ...]:
    p = pose(SPEC.geometry, alpha_rad)
    return tuple(np.array(ends) for ends in ((p.a_m, p.b_m), (p.b_m, p.c_m), (p.d_m, p.c_m)))


def test_the_live_stream_carries_what_the_log_writes_decoded_by_its_advertised_schemas(tmp_path):
    """The same messages on the live stream and in the file, from one writer."""
    live = claim(Endpoint("127.0.0.1", 0))
    topics = (Topic("/m", "fourbar.Test", MEASUREMENT),
              Topic("/scene", "foxglove.SceneUpdate", fm.SceneUpdate, SCENE))
    with McapLog(tmp_path / "run.mcap", topics, live=live) as log:
        stop = threading.Event()

        def produce() -> None:
            k = 0
            while not stop.is_set():
                t = k * 0.01
                log.write("/m", {"k": k, "t_s": t, "alpha_rad": 0.1 * math.sin(t)}, CLOCK.t_ns(t))
                if k % 3 == 0:
                    body = SceneBody("twin", links(0.1 * math.sin(t)), (0, 0, 1, 1))
                    log.write("/scene", scene_update([body], CLOCK.t_ns(t)), CLOCK.t_ns(t))
                k += 1
                stop.wait(0.01)
        producer = threading.Thread(target=produce)
        producer.start()
        try:
            cap = capture_live(live.url, ("/m", "/scene"), at_least=5, timeout_s=30.0)
        finally:
            stop.set()
            producer.join()
    assert cap.subprotocol == SUBPROTOCOL
    assert cap.channels["/scene"]["schemaName"] == "foxglove.SceneUpdate"
    assert cap.channels["/scene"]["encoding"] == "protobuf"
    for log_time_ns, m in cap.messages["/m"]:
        assert log_time_ns == CLOCK.t_ns(m["t_s"])
        assert m["alpha_rad"] == pytest.approx(0.1 * math.sin(m["t_s"]), abs=1e-15)
    (entity,) = cap.messages["/scene"][0][1]["entities"]
    lengths = [math.dist((a["x"], a["y"]), (b["x"], b["y"])) for a, b in
               (line["points"] for line in entity["lines"])]
    g = SPEC.geometry
    np.testing.assert_allclose(lengths, [g.crank_m, g.coupler_m, g.follower_m], rtol=1e-12)


class LiveCommand:
    """``python -m twin.cli ARGV`` with ``--foxglove 127.0.0.1:0`` in a process of its own (its
    stderr in a file, so that it never waits on a reader); :meth:`url` is the address it
    printed; on exit it is waited for (killed after ``timeout_s``)."""

    def __init__(self, tmp_path, *argv: str, timeout_s: float = 240.0) -> None:
        self.timeout_s = timeout_s
        self.stderr_path = tmp_path / "stderr.txt"
        self._stderr = open(self.stderr_path, "w")
        self.proc = subprocess.Popen([sys.executable, "-m", "twin.cli", *argv, "--foxglove",
                                      "127.0.0.1:0", "--json"], cwd=REPO,
                                     stdout=subprocess.PIPE, stderr=self._stderr, text=True,
                                     start_new_session=True)
        self.out = ""

    def url(self) -> str:
        deadline = time.monotonic() + self.timeout_s
        while time.monotonic() < deadline and self.proc.poll() is None:
            found = re.search(r"Foxglove live stream: (ws://127\.0\.0\.1:\d+)",
                              self.stderr_path.read_text())
            if found:
                return found.group(1)
            time.sleep(0.05)
        raise AssertionError(f"no live-stream address printed: {self.stderr}")

    @property
    def stderr(self) -> str:
        return self.stderr_path.read_text()

    def __enter__(self) -> LiveCommand:
        return self

    def __exit__(self, *exc_info) -> None:
        try:
            self.out, _ = self.proc.communicate(timeout=self.timeout_s)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.communicate()
            self._stderr.close()


def test_a_lockstep_run_streams_its_frames_scene_and_residuals_live(tmp_path):
    """``twin run --foxglove 127.0.0.1:0``: a client subscribes while the run goes on and gets
    the rig's frames, the twin's residuals and the scene with the rig and the twin."""
    topics = ("/rig/measurement", "/twin/residual", "/linkage/scene")
    with LiveCommand(tmp_path, "run", "--duration", "5", "--out", str(tmp_path / "run")) as run:
        cap = capture_live(run.url(), topics, at_least=10, timeout_s=240.0)
    assert run.proc.returncode == 0, run.stderr[-3000:] + run.out[:3000]
    assert json.loads(run.out)["status"] == "completed"
    assert cap.subprotocol == SUBPROTOCOL and set(topics) <= set(cap.messages)
    frames = cap.messages["/rig/measurement"]
    assert len(frames) >= 10
    for _, m in frames:          # what the rig's cards read, decoded as the log holds it
        assert m["alpha_rad"] == pytest.approx(2 * math.pi * m["sensed_sectors"] / 2**14,
                                               abs=1e-12)
    ids = {e["id"] for _, scene in cap.messages["/linkage/scene"] for e in scene["entities"]}
    assert ids == {"rig", "twin"}
    assert {"residual_c3_per_m", "std_c3_per_m"} <= set(cap.messages["/twin/residual"][0][1])


@pytest.mark.slow
def test_a_simulation_streams_the_plant_alone(tmp_path):
    with LiveCommand(tmp_path, "simulate", "--duration", "4") as sim:    # at rest (a saddle)
        cap = capture_live(sim.url(), ("/plant/measurement", "/linkage/scene"), at_least=5,
                           timeout_s=240.0)
    assert sim.proc.returncode == 0, sim.stderr[-3000:] + sim.out[:3000]
    assert set(cap.channels) == {"/plant/measurement", "/linkage/scene"}   # no rig, no twin
    ids = {e["id"] for _, scene in cap.messages["/linkage/scene"] for e in scene["entities"]}
    assert ids == {"plant"}


@pytest.mark.parametrize("value, match", [
    ("10.1.2.3:8765", "loopback"),
    ("example.org:8765", "loopback"),
    ("127.0.0.1:70000", "0-65535"),
    ("127.0.0.1:port", "HOST:PORT"),
])
def test_an_address_off_loopback_or_malformed_is_refused(value, match):
    done = twin_command("simulate", "--foxglove", value, "--json")
    assert done.returncode == 2 and done.stdout == ""
    assert "--foxglove" in done.stderr and match in done.stderr


def test_a_taken_port_is_refused_before_anything_runs(tmp_path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        done = twin_command("step", "--foxglove", f"127.0.0.1:{port}", "--out",
                            str(tmp_path / "out"), "--json")
    assert done.returncode == 2 and "--foxglove" in done.stderr and "not free" in done.stderr
    assert not (tmp_path / "out").exists()


def _load_layout_module():
    import importlib.util
    spec = importlib.util.spec_from_file_location("foxglove_layout",
                                                  REPO / "docs" / "foxglove_layout.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _panels(node: dict):
    if node.get("type") == "panel":
        yield node
    for item in node.get("items", []):
        yield from _panels(item["content"])


def test_the_shipped_layout_is_the_generated_one_and_names_only_what_the_log_holds():
    """docs/foxglove-layout.json: the 3D panel on /linkage/scene, plots of alpha, C1, C3 rig vs
    twin and the residuals, the event log; every plotted path a field of a logged topic."""
    shipped = (REPO / "docs" / "foxglove-layout.json").read_text(encoding="utf-8")
    assert shipped == _load_layout_module().layout_text()
    from twin.logs.run_log import TOPICS
    fields = {t.name: set(t.schema["properties"]) for t in TOPICS if isinstance(t.schema, dict)}
    panels = list(_panels(json.loads(shipped)["content"]))
    kinds = [p["panelType"] for p in panels]
    assert kinds.count("ThreeDee") == 1 and kinds.count("Log") == 1 and kinds.count("Plot") == 5
    three_d = next(p for p in panels if p["panelType"] == "ThreeDee")
    assert set(three_d["config"]["topics"]) == {"/linkage/scene"}
    log = next(p for p in panels if p["panelType"] == "Log")
    assert log["config"]["topicToRender"] == "/twin/events"
    plotted = [s["value"] for p in panels if p["panelType"] == "Plot"
               for s in p["config"]["paths"]]
    for value in plotted:
        topic, field = value.split(".", 1)
        assert field in fields[topic], value
    for rig, twin in (("alpha_rad", "twin_alpha_rad"), ("c1_per_m", "twin_c1_per_m"),
                      ("c3_per_m", "twin_c3_per_m")):
        assert {f"/rig/measurement.{rig}", f"/twin/prediction.{twin}"} <= set(plotted)
    assert {"/twin/residual.residual_alpha_sectors", "/twin/residual.residual_c1_per_m",
            "/twin/residual.residual_c3_per_m"} <= set(plotted)
