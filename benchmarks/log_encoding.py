"""What one lockstep frame costs the log, written the previous way and through Foxglove's SDK.

A frame of ``twin run`` is four records (the rig's frame, the twin's prediction and residuals,
the command: the records of ``tests/logs/run_7cedc72.mcap``, replayed in a loop) and, 30 times
a second, the scene (the rig's rigid pose and the twin's 2,3,3 deformed links).  Both ways build
the messages from the same data and write zstd MCAP chunks flushed every 25 frames (50 ms):

* ``mcap``: the previous version's -- JSON dictionaries for everything, the scene and the event
  log in the JSON form of Foxglove's schemas, through the ``mcap`` package's Python writer;
* ``sdk``: this version's (:class:`twin.logs.sinks.FoxgloveSinks`) -- JSON records, the scene as
  the SDK's ``foxglove.SceneUpdate`` (protobuf), through the SDK's MCAP writer.

Figures: CPU time per frame in this process (both ways interleaved, ``--repeats`` times; the
load of the machine moves them), and instructions per frame counted by callgrind (the
difference of two runs of different lengths, so start-up cancels; independent of the load).

Run: ``.venv/bin/python benchmarks/log_encoding.py [--frames N] [--repeats R] [--callgrind]``
"""

from __future__ import annotations

import argparse
import io
import json
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from model_builder.erls.mesh import build_erls, pack_state
from model_builder.erls.statics import static_equilibrium
from model_builder.kinematics import pose
from model_builder.spec import load_spec
from twin.logs.reader import read_log
from twin.logs.run_log import RIG_COLOUR, TOPICS, TWIN_COLOUR, link_points
from twin.logs.schemas import RunClock, SceneBody, encode_json, scene_update
from twin.logs.sinks import FoxgloveSinks

RECORDS = ("/rig/measurement", "/twin/prediction", "/twin/residual", "/controller/command")
LOG = Path(__file__).resolve().parents[1] / "tests" / "logs" / "run_7cedc72.mcap"
SCENE_EVERY = 17            # frames (30 Hz at 500 Hz)
FLUSH_EVERY = 25            # frames (50 ms)
CALLGRIND_FRAMES = (200, 800)   # the two run lengths whose difference callgrind counts


def frame_data() -> tuple[list[dict], tuple, tuple]:
    """The records of one frame per row, and the scene's rig and twin links."""
    log = read_log(LOG, topics=RECORDS)
    rows = [dict(zip(RECORDS, r)) for r in zip(*(
        [m.data for m in log.on(topic)] for topic in RECORDS))]
    spec = load_spec()
    model = build_erls(spec, (2, 3, 3))
    rest = static_equilibrium(model, 0.3)
    twin = tuple(link_points(model, pack_state(model, rest.q_rad, rest.u)))
    p = pose(spec.geometry, 0.3)
    rig = tuple(np.array(e) for e in ((p.a_m, p.b_m), (p.b_m, p.c_m), (p.d_m, p.c_m)))
    return rows, rig, twin


def _json_scene(rig, twin, t_ns: int) -> dict:
    """The scene as the previous version wrote it: the JSON form of foxglove.SceneUpdate."""
    ts = {"sec": t_ns // 10**9, "nsec": t_ns % 10**9}
    pose0 = {"position": {"x": 0.0, "y": 0.0, "z": 0.0},
             "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}
    entities = []
    for name, links, rgba, width in (("rig", rig, RIG_COLOUR, 0.003),
                                     ("twin", twin, TWIN_COLOUR, 0.004)):
        colour = dict(zip("rgba", rgba))
        entities.append({
            "timestamp": ts, "frame_id": "world", "id": name, "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": False, "metadata": [],
            "lines": [{"type": 0, "pose": pose0, "thickness": width, "scale_invariant": False,
                       "points": [{"x": x, "y": y, "z": 0.0} for x, y in p.tolist()],
                       "color": colour, "colors": [], "indices": []} for p in links],
            "spheres": [], "cubes": [], "arrows": [], "cylinders": [], "triangles": [],
            "texts": [], "models": []})
    return {"deletions": [], "entities": entities}


def run_mcap(rows, rig, twin, n_frames: int) -> float:
    """The previous way; CPU s per frame."""
    writer = Writer(io.BytesIO(), chunk_size=256 * 1024, compression=CompressionType.ZSTD)
    writer.start(profile="fourbar-twin")
    ids = {}
    for topic in (*RECORDS, "/linkage/scene"):
        sid = writer.register_schema(topic, SchemaEncoding.JSONSchema, b"{}")
        ids[topic] = writer.register_channel(topic, MessageEncoding.JSON, sid)
    clock = RunClock()
    start = time.process_time()
    for k in range(n_frames):
        row, t_ns = rows[k % len(rows)], clock.t_ns(k * 2e-3)
        for topic in RECORDS:
            writer.add_message(ids[topic], log_time=t_ns, publish_time=t_ns,
                               data=encode_json(row[topic]), sequence=k)
        if k % SCENE_EVERY == 0:
            writer.add_message(ids["/linkage/scene"], log_time=t_ns, publish_time=t_ns,
                               data=encode_json(_json_scene(rig, twin, t_ns)), sequence=k)
        if k % FLUSH_EVERY == 0:
            writer.flush()
    writer.finish()
    return (time.process_time() - start) / n_frames


def run_sdk(rows, rig, twin, n_frames: int) -> float:
    """This version's way; CPU s per frame."""
    index = {t.name: i for i, t in enumerate(TOPICS)}
    sinks = FoxgloveSinks(io.BytesIO(), [t.channel for t in TOPICS],
                          chunk_size_bytes=256 * 1024, profile="fourbar-twin")
    clock = RunClock()
    start = time.process_time()
    for k in range(n_frames):
        row, t_ns = rows[k % len(rows)], clock.t_ns(k * 2e-3)
        for topic in RECORDS:
            sinks.write(index[topic], encode_json(row[topic]), t_ns)
        if k % SCENE_EVERY == 0:
            scene = scene_update([SceneBody("rig", rig, RIG_COLOUR, 0.003),
                                  SceneBody("twin", twin, TWIN_COLOUR)], t_ns)
            sinks.write(index["/linkage/scene"], scene.encode(), t_ns)
        if k % FLUSH_EVERY == 0:
            sinks.flush()
    sinks.close()
    return (time.process_time() - start) / n_frames


WAYS = {"mcap": run_mcap, "sdk": run_sdk}


def instructions(way: str, n_frames: int) -> int:
    """Instructions callgrind counts for ``--way WAY --frames N`` (a process of its own)."""
    done = subprocess.run(["valgrind", "--tool=callgrind", "--callgrind-out-file=/dev/null",
                           sys.executable, __file__, "--way", way, "--frames", str(n_frames)],
                          capture_output=True, text=True, check=True)
    return int(re.search(r"Collected : (\d+)", done.stderr).group(1))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=5000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--callgrind", action="store_true",
                        help="also count instructions per frame (valgrind; a few minutes)")
    parser.add_argument("--way", choices=sorted(WAYS), help=argparse.SUPPRESS)
    args = parser.parse_args()
    data = frame_data()
    if args.way:                         # one run, for callgrind
        WAYS[args.way](*data, args.frames)
        return
    cpu = {way: [] for way in WAYS}
    for _ in range(args.repeats):
        for way, run in WAYS.items():
            cpu[way].append(run(*data, args.frames))
    summary = {way: {"cpu_us_per_frame_median": 1e6 * float(np.median(v)),
                     "cpu_us_per_frame": [1e6 * x for x in v]} for way, v in cpu.items()}
    if args.callgrind:
        if shutil.which("valgrind") is None:
            raise SystemExit("--callgrind: valgrind is not installed")
        for way in WAYS:
            n1, n2 = CALLGRIND_FRAMES
            per_frame = (instructions(way, n2) - instructions(way, n1)) / (n2 - n1)
            summary[way]["instructions_per_frame"] = per_frame
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
