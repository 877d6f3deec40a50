"""The timing promises the test suite judges only when the machine keeps real time, measured.

A test of real-time behaviour asserts what holds on any machine and *judges* its timing
promises only when the load it measured leaves them keepable (``tests/load.py``); this is the
quiet-machine check of the same promises, each repeated ``--repeats`` times, with the machine's
load average beside the figures (run it with nothing else running, or with ``--busy N`` to see
how the promises fare beside N busy processes):

1. **a silent rig** (``twin run --fault silence@2.5``): the host sees the silence within the
   drive's 20 ms (its watchdog: 10 ms), and the silence lasts 0.5 s (+ the emulator's slips);
2. **a rig lost for good** (``--fault silence=100s@1``): the run ends ``rig-lost`` within
   ``[monitor] rig_lost_s`` + 0.1 s of the last frame;
3. **the emulator stops** within 1 s of SIGINT, SIGTERM and of its parent's death;
4. **a killed log**: see ``benchmarks/log_under_load.py --busy 0`` (the recovered log ends at most
   100 ms before the kill); the lockstep figures (late commands, detection delays, answers not
   applied, the first step's overshoot) are ``benchmarks/lockstep_runs.py``'s.

Run: ``.venv/bin/python benchmarks/timing_promises.py [--repeats 5] [--busy 0] [--json]``
"""

from __future__ import annotations

import argparse
import json
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from busy import busy  # noqa: E402  (the benchmarks' own helper)

REPO = Path(__file__).resolve().parents[1]
STOP_BOUND_S = 1.0
READY_TIMEOUT_S = 120.0


def twin(*argv: str, timeout_s: float = 600.0) -> tuple[int, dict]:
    """``twin ARGV --json``: its exit status and summary."""
    done = subprocess.run([sys.executable, "-m", "twin.cli", *argv, "--json"], cwd=REPO,
                          capture_output=True, text=True, timeout=timeout_s)
    return done.returncode, json.loads(done.stdout) if done.stdout.strip() else {}


def silent_rig() -> dict:
    code, s = twin("run", "--duration", "4", "--fault", "silence@2.5", "--seed", "2")
    events = s.get("rig_events", [])
    resumed = [e for e in events if e["kind"] == "rig-resumed" and e["silence_s"] > 0.4]
    if code != 0 or not resumed:
        return {"ok": False, "status": s.get("status"), "events": len(events)}
    silent = events[events.index(resumed[0]) - 1]
    slipped = s["emulator"]["slipped_s"]
    return {"seen_after_ms": silent["silence_s"] * 1e3, "lasted_s": resumed[0]["silence_s"],
            "slipped_s": slipped, "too_busy": s["real_time"]["too_busy"],
            "ok": silent["silence_s"] <= 0.020
            and abs(resumed[0]["silence_s"] - 0.5) <= 0.02 + slipped}


def rig_lost() -> dict:
    code, s = twin("run", "--duration", "30", "--fault", "silence=100s@1", "--seed", "2")
    after = s.get("rig_lost_after_s")
    return {"status": s.get("status"), "exit": code, "lost_after_s": after,
            "too_busy": s.get("real_time", {}).get("too_busy"),
            "ok": s.get("status") == "rig-lost" and after is not None and after <= 2.1}


def emulator_stop(how: str) -> dict:
    """Seconds from SIGINT / SIGTERM (or the parent's death) to the emulator's exit."""
    argv = [sys.executable, "-m", "twin.cli", "rig-emulator", "--port", "0", "--json",
            "--duration", "60"]
    if how == "parent":
        wrapper = ("import subprocess, sys; p = subprocess.Popen(sys.argv[1:]); "
                   "print(p.pid, flush=True); p.wait()")
        parent = subprocess.Popen([sys.executable, "-c", wrapper, *argv], cwd=REPO,
                                  stdout=subprocess.PIPE, text=True)
        pid = int(parent.stdout.readline())
        time.sleep(5.0)                                 # past its start-up
        started = time.monotonic()
        parent.kill()
        parent.wait()
        while _alive(pid) and time.monotonic() - started < 60.0:
            time.sleep(0.005)
        parent.stdout.close()
    else:
        proc = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.PIPE,
                                stderr=subprocess.DEVNULL, text=True)
        readable, _, _ = select.select((proc.stdout,), (), (), READY_TIMEOUT_S)
        if not readable:
            proc.kill()
            return {"how": how, "ok": False, "stop_s": None}
        proc.stdout.readline()
        started = time.monotonic()
        proc.send_signal(signal.SIGINT if how == "SIGINT" else signal.SIGTERM)
        proc.communicate(timeout=60.0)
    stop_s = time.monotonic() - started
    return {"how": how, "stop_s": stop_s, "ok": stop_s <= STOP_BOUND_S}


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--busy", type=int, default=0)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    load_before = os.getloadavg()
    results: dict[str, list[dict]] = {"silent_rig": [], "rig_lost": [], "emulator_stop": []}
    with busy(args.busy):
        for k in range(args.repeats):
            print(f"repeat {k + 1}/{args.repeats}", file=sys.stderr, flush=True)
            results["silent_rig"].append(silent_rig())
            results["rig_lost"].append(rig_lost())
            for how in ("SIGINT", "SIGTERM", "parent"):
                results["emulator_stop"].append(emulator_stop(how))
    summary = {"busy": args.busy, "load_before": load_before, "load_after": os.getloadavg(),
               "cores": os.cpu_count(), "results": results,
               "kept": {name: f"{sum(r['ok'] for r in runs)}/{len(runs)}"
                        for name, runs in results.items()}}
    if args.json:
        print(json.dumps(summary))
        return
    print(f"{args.busy} busy processes; load average {load_before[0]:.1f} before, "
          f"{summary['load_after'][0]:.1f} after, on {os.cpu_count()} cores")
    for name, runs in results.items():
        print(f"{name}: kept {summary['kept'][name]}")
        for r in runs:
            print("   " + ", ".join(f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}"
                                    for k, v in r.items()))


if __name__ == "__main__":
    main()
