"""What the MCAP log, the Foxglove live stream and the meshcat view cost the lockstep run,
measured side by side.

``twin run`` on the built-in emulator (real processes, real UDP on 127.0.0.1), in configurations
run in turn, ``--repeats`` times over: plain; ``--out`` (every frame, prediction, residual,
command and event into run.mcap); ``--out --foxglove`` (the same messages also on the live
stream, from the log's process) with a Foxglove client subscribed to every topic all run long;
``--foxglove`` alone with that client; ``--out --view`` (plus the live meshcat feed).  Each run
reports its per-frame compute (twin + monitor + log and view feeds, ``tick_compute_ms``) and its
frame-to-command time; the ratios of the p99s to the plain run's, and of ``out+foxglove`` to
``out``'s, are the costs (goal: under 5 %).  Interleaving the configurations spreads the
machine's drift over all of them.

Run: ``.venv/bin/python benchmarks/lockstep_logging.py [--duration S] [--repeats N]
[--configurations plain,out,out+foxglove,...] [--json]``
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from foxglove_client import capture_live  # noqa: E402  (the tests' Foxglove client)

FOXGLOVE = ("--foxglove", "127.0.0.1:0")
CONFIGURATIONS = {"plain": (), "out": ("--out", "{out}"),
                  "out+foxglove": ("--out", "{out}", *FOXGLOVE), "foxglove": FOXGLOVE,
                  "out+view": ("--out", "{out}", "--view")}
TOPICS = ("/rig/measurement", "/twin/prediction", "/twin/residual", "/controller/command",
          "/twin/events", "/linkage/scene")


def _subscribe_all(stderr_path: Path, proc: subprocess.Popen, duration_s: float,
                   received: dict, decode: bool) -> None:
    """Connect a Foxglove client once the run prints its address; take every topic."""
    while proc.poll() is None:
        found = re.search(r"(ws://127\.0\.0\.1:\d+)", stderr_path.read_text())
        if found:
            cap = capture_live(found.group(1), TOPICS, at_least=10**9,
                               timeout_s=duration_s + 120, decode=decode)
            received.update({t: len(m) for t, m in cap.messages.items()})
            return
        time.sleep(0.05)


def lockstep_run(duration_s: float, options: tuple[str, ...], seed: int, decode: bool = True
                 ) -> dict:
    """One ``twin run --json``: its summary (and, streaming live, what the client got)."""
    with tempfile.TemporaryDirectory() as tmp:
        argv = [a.format(out=str(Path(tmp) / "run")) for a in options]
        stderr_path = Path(tmp) / "stderr.txt"
        with open(stderr_path, "w") as stderr:
            proc = subprocess.Popen([sys.executable, "-m", "twin.cli", "run", "--duration",
                                     f"{duration_s:g}", "--seed", str(seed), "--json", *argv],
                                    stdout=subprocess.PIPE, stderr=stderr, text=True)
            received: dict = {}
            client = (threading.Thread(target=_subscribe_all,
                                       args=(stderr_path, proc, duration_s, received, decode))
                      if "--foxglove" in options else None)
            try:
                if client is not None:
                    client.start()
                out, _ = proc.communicate(timeout=duration_s + 300)
            finally:
                if proc.poll() is None:         # timed out or interrupted: not left running
                    proc.kill()
                    proc.communicate()
                if client is not None:
                    client.join()
        try:
            summary = json.loads(out)
        except json.JSONDecodeError:
            raise SystemExit(f"twin run {' '.join(options)} failed (exit {proc.returncode}):\n"
                             f"{stderr_path.read_text()}") from None
    if summary["status"] != "completed":      # kept: a run the load broke is a figure too
        print(f"twin run {' '.join(options)}: {summary['status']}: {summary['message']}",
              file=sys.stderr, flush=True)
    summary["live_received"] = received
    return summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=20.0, help="rig time per run, s")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--configurations", default=",".join(CONFIGURATIONS),
                        help="which, comma-separated (default: all); out+foxglove needs out, "
                             "the others plain")
    parser.add_argument("--raw-client", action="store_true",
                        help="the Foxglove client only counts what it receives (no decoding)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    names = args.configurations.split(",")
    unknown = sorted(set(names) - set(CONFIGURATIONS))
    if unknown or "plain" not in names or ("out+foxglove" in names and "out" not in names):
        parser.error(f"--configurations: expected plain and any of {sorted(CONFIGURATIONS)} "
                     f"(out with out+foxglove), got {args.configurations!r}")
    measured: dict[str, list[dict]] = {name: [] for name in CONFIGURATIONS if name in names}
    for k in range(args.repeats):
        for name in measured:
            options = CONFIGURATIONS[name]
            print(f"run {k + 1}/{args.repeats}: {name}", file=sys.stderr, flush=True)
            s = lockstep_run(args.duration, options, seed=k, decode=not args.raw_client)
            measured[name].append({"tick_p50_ms": s["tick_compute_ms"]["p50"],
                                   "tick_p99_ms": s["tick_compute_ms"]["p99"],
                                   "command_p99_ms": s["tick_compute_ms"]["host_command_p99"],
                                   "late_commands": s["late_commands"],
                                   "frames": s["frames"]["received"],
                                   "live_frames": s["live_received"].get("/rig/measurement", 0),
                                   "completed": s["status"] == "completed"})
    summary = {"duration_s": args.duration, "repeats": args.repeats, "configurations": {}}
    medians = {name: {key: float(np.median([m[key] for m in runs])) for key in runs[0]
                      if key != "completed"} for name, runs in measured.items()}
    for name, runs in measured.items():
        med = medians[name]
        base = medians["out" if name == "out+foxglove" else "plain"]
        med["against"] = "out" if name == "out+foxglove" else "plain"
        med["not_completed"] = sum(not m["completed"] for m in runs)
        med["tick_p99_ratio"] = med["tick_p99_ms"] / base["tick_p99_ms"]
        med["command_p99_ratio"] = med["command_p99_ms"] / base["command_p99_ms"]
        summary["configurations"][name] = {"median": med, "runs": runs}
    if args.json:
        print(json.dumps(summary))
        return
    print(f"lockstep runs of {args.duration:g} s, {args.repeats} of each, medians:")
    print(f"{'':<14}{'tick p50':>10}{'tick p99':>10}{'ratio':>8}{'cmd p99':>10}{'ratio':>8}"
          f"{'against':>9}{'late':>6}{'live frames':>12}{'broken':>7}")
    for name, c in summary["configurations"].items():
        m = c["median"]
        print(f"{name:<14}{m['tick_p50_ms']:>8.3f}ms{m['tick_p99_ms']:>8.3f}ms"
              f"{m['tick_p99_ratio']:>8.3f}{m['command_p99_ms']:>8.3f}ms"
              f"{m['command_p99_ratio']:>8.3f}{m['against']:>9}{m['late_commands']:>6.0f}"
              f"{m['live_frames']:>12.0f}{m['not_completed']:>7d}")


if __name__ == "__main__":
    main()
