"""What the MCAP log and the meshcat view cost the lockstep run, measured side by side.

``twin run`` on the built-in emulator (real processes, real UDP on 127.0.0.1), in three
configurations run in turn, ``--repeats`` times over: plain, with ``--out`` (every frame,
prediction, residual, command and event into run.mcap), and with ``--out --view`` (plus the live
meshcat feed).  Each run reports its per-frame compute (twin + monitor + log and view feeds,
``tick_compute_ms``) and its frame-to-command time; the ratios of the p99s to the plain run's
are the cost (goal: under 5 %).  Interleaving the configurations spreads the machine's drift
over all three.

Run: ``.venv/bin/python benchmarks/lockstep_logging.py [--duration S] [--repeats N] [--json]``
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

CONFIGURATIONS = {"plain": (), "out": ("--out", "{out}"), "out+view": ("--out", "{out}", "--view")}


def lockstep_run(duration_s: float, options: tuple[str, ...], seed: int) -> dict:
    """One ``twin run --json``: its summary."""
    with tempfile.TemporaryDirectory() as tmp:
        argv = [a.format(out=str(Path(tmp) / "run")) for a in options]
        done = subprocess.run([sys.executable, "-m", "twin.cli", "run", "--duration",
                               f"{duration_s:g}", "--seed", str(seed), "--json", *argv],
                              capture_output=True, text=True, timeout=duration_s + 300)
    if done.returncode != 0:
        raise SystemExit(f"twin run {' '.join(options)} failed:\n{done.stderr}")
    return json.loads(done.stdout)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=20.0, help="rig time per run, s")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    measured: dict[str, list[dict]] = {name: [] for name in CONFIGURATIONS}
    for k in range(args.repeats):
        for name, options in CONFIGURATIONS.items():
            print(f"run {k + 1}/{args.repeats}: {name}", file=sys.stderr, flush=True)
            s = lockstep_run(args.duration, options, seed=k)
            measured[name].append({"tick_p50_ms": s["tick_compute_ms"]["p50"],
                                   "tick_p99_ms": s["tick_compute_ms"]["p99"],
                                   "command_p99_ms": s["tick_compute_ms"]["host_command_p99"],
                                   "late_commands": s["late_commands"],
                                   "frames": s["frames"]["received"]})
    summary = {"duration_s": args.duration, "repeats": args.repeats, "configurations": {}}
    base = {key: float(np.median([m[key] for m in measured["plain"]]))
            for key in ("tick_p99_ms", "command_p99_ms")}
    for name, runs in measured.items():
        med = {key: float(np.median([m[key] for m in runs])) for key in runs[0]}
        med["tick_p99_ratio"] = med["tick_p99_ms"] / base["tick_p99_ms"]
        med["command_p99_ratio"] = med["command_p99_ms"] / base["command_p99_ms"]
        summary["configurations"][name] = {"median": med, "runs": runs}
    if args.json:
        print(json.dumps(summary))
        return
    print(f"lockstep runs of {args.duration:g} s, {args.repeats} of each, medians:")
    print(f"{'':<10}{'tick p50':>10}{'tick p99':>10}{'ratio':>8}{'cmd p99':>10}{'ratio':>8}"
          f"{'late':>6}")
    for name, c in summary["configurations"].items():
        m = c["median"]
        print(f"{name:<10}{m['tick_p50_ms']:>8.3f}ms{m['tick_p99_ms']:>8.3f}ms"
              f"{m['tick_p99_ratio']:>8.3f}{m['command_p99_ms']:>8.3f}ms"
              f"{m['command_p99_ratio']:>8.3f}{m['late_commands']:>6.0f}")


if __name__ == "__main__":
    main()
