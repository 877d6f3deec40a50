"""``twin run --out`` on a busy machine: every frame in its log, and what a SIGKILL loses.

Each run is a real ``twin run --duration S --out DIR --json`` on the built-in emulator, with
``--busy`` busy processes beside it (``benchmarks/busy.py``: one core's worth of pure CPU work
each, at nice 0, in the same session as the run, so that they compete with the run's children
as directly as the scheduler allows).

1. **Accounts** (``--runs``): per run, the summary's log account (frames seen, logged, lost by
   reason), the frames in ``run.mcap`` read back and its ``frame_account`` metadata, which must
   agree with the summary and with the frames the link received; the wait for the log at the
   end (``log.drain_s``) and the run's timing (per-frame compute p99, late commands, frames
   superseded, emulator slips).  Goal: every frame the host read in the log (or each lost one
   accounted for, <= 0.5 %), summary and log agreeing, in every run.
2. **Kills** (``--kills``): a run killed with SIGKILL at a random time (uniform in
   [2 s, duration - 2 s] after its first frame): its log's process finishes the file from the
   spool; the recovered log's last ``/rig/measurement`` was read by the host (``host_time_ns``)
   at most 100 ms before the kill (goal).
3. **Settings** (``--niceness``, ``--batch``): the same runs and kills with the log's process at
   other nice values and the loop's spool batch at other periods, to choose them by the figures.

Run: ``.venv/bin/python benchmarks/log_under_load.py [--busy 3] [--runs 10] [--kills 10]
[--duration 20] [--niceness 10] [--batch 0.05] [--json]``; ``uptime`` before and after says
what else loaded the machine.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from busy import busy  # noqa: E402  (the benchmarks' own helper)

REPO = Path(__file__).resolve().parents[1]
FRAME_TOPIC = "/rig/measurement"
LAUNCH = ("import sys; import twin.logs.process as p; p.LOG_NICENESS = int(sys.argv[1]); "
          "p.BATCH_S = float(sys.argv[2]); from twin.cli import main; "
          "sys.exit(main(sys.argv[3:]))")


def twin_run(niceness: int, batch_s: float, *argv: str) -> list[str]:
    """The command line of ``twin run ARGV`` with the log's niceness and batch set."""
    return [sys.executable, "-c", LAUNCH, str(niceness), repr(batch_s), "run", *argv]


def read_frames(path: Path) -> tuple[list[dict], dict | None, bool]:
    """The ``/rig/measurement`` messages of a log, its frame account record, and whether the
    file was cut off."""
    from twin.logs.account import ACCOUNT_METADATA
    from twin.logs.reader import read_log
    log = read_log(path, topics=(FRAME_TOPIC,))
    return [m.data for m in log.on(FRAME_TOPIC)], log.metadata.get(ACCOUNT_METADATA), \
        log.truncated


def account_run(duration_s: float, niceness: int, batch_s: float, seed: int) -> dict:
    """One complete run: its account, checked against the file."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        done = subprocess.run(twin_run(niceness, batch_s, "--duration", f"{duration_s:g}",
                                       "--seed", str(seed), "--out", str(out), "--json",
                                       "--allow-log-loss"),
                              cwd=REPO, capture_output=True, text=True,
                              timeout=duration_s * 20 + 600)
        if not done.stdout.strip():
            raise SystemExit(f"twin run failed ({done.returncode}):\n{done.stderr[-2000:]}")
        s = json.loads(done.stdout)            # a run that ended early still has its log
        frames, record, truncated = read_frames(out / "run.mcap")
    log = s["log"]
    sequences = [f["seq"] for f in frames]
    agree = (record is not None and int(record["seen"]) == log["seen"]
             and int(record["logged"]) == log["logged"] == len(frames)
             and log["seen"] == s["frames"]["received"] - s["frames"]["before_start"])
    return {"seed": seed, "status": s["status"], "duration_s": s["duration_s"],
            "seen": log["seen"], "logged": log["logged"], "lost": log["lost"],
            "lost_by_reason": log["lost_by_reason"], "in_file": len(frames),
            "in_order": sequences == sorted(sequences), "truncated": truncated,
            "agree": agree, "drain_s": log.get("drain_s"),
            "tick_p99_ms": s["tick_compute_ms"]["p99"],
            "command_p99_ms": s["tick_compute_ms"]["host_command_p99"],
            "late": s["late_commands"], "superseded": s["frames"]["superseded"],
            "received": s["frames"]["received"], "slips": s["emulator"].get("slips", 0),
            "too_busy": s["real_time"]["too_busy"]}


def kill_run(duration_s: float, niceness: int, batch_s: float, seed: int,
             rng: random.Random) -> dict:
    """One run killed with SIGKILL at a random time: the loss of its recovered log."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        proc = subprocess.Popen(twin_run(niceness, batch_s, "--duration", f"{duration_s:g}",
                                         "--seed", str(seed), "--out", str(out), "--json",
                                         "--progress"),
                                cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                text=True)
        kill_after_s = rng.uniform(2.0, duration_s - 2.0)
        killed_ns = None
        try:
            for line in proc.stderr:          # the run's clock starts with its first frame
                if line.strip() == "t = 0 s":
                    break
            time.sleep(kill_after_s)
            if proc.poll() is None:           # (a run may end early: a rig lost when the
                killed_ns = time.time_ns()    # machine held its emulator up for 2 s)
                os.kill(proc.pid, signal.SIGKILL)
            proc.wait(600)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            proc.stderr.close()
        partial = out.parent / f".run.partial-{proc.pid}"
        log_path = partial / "run.mcap" if partial.exists() else out / "run.mcap"
        deadline = time.monotonic() + 600.0    # the log's process finishes from the spool
        while (partial / "run.spool").exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        time.sleep(0.5)
        frames, record, truncated = read_frames(log_path)
    last_ns = frames[-1]["host_time_ns"] if frames else None
    return {"seed": seed, "killed_after_s": kill_after_s, "frames": len(frames),
            "truncated": truncated, "account": record, "killed": killed_ns is not None,
            "loss_ms": (killed_ns - last_ns) / 1e6 if None not in (last_ns, killed_ns)
            else None}


def measure(args, niceness: int, batch_s: float, rng: random.Random) -> dict:
    runs, kills = [], []
    for k in range(args.runs):
        print(f"  nice {niceness}, batch {batch_s:g} s: run {k + 1}/{args.runs}",
              file=sys.stderr, flush=True)
        runs.append(account_run(args.duration, niceness, batch_s, seed=k))
    for k in range(args.kills):
        print(f"  nice {niceness}, batch {batch_s:g} s: kill {k + 1}/{args.kills}",
              file=sys.stderr, flush=True)
        kills.append(kill_run(args.duration, niceness, batch_s, seed=100 + k, rng=rng))
    losses = [k["loss_ms"] for k in kills if k["loss_ms"] is not None]
    return {"niceness": niceness, "batch_s": batch_s, "runs": runs, "kills": kills,
            "complete_runs": sum(r["lost"] == 0 and r["agree"] for r in runs),
            "worst_lost_share": max((r["lost"] / r["seen"] for r in runs if r["seen"]),
                                    default=0.0),
            "worst_loss_ms": max(losses, default=None),
            "median_tick_p99_ms": float(np.median([r["tick_p99_ms"] for r in runs]))
            if runs else None,
            "median_drain_s": float(np.median([r["drain_s"] for r in runs])) if runs else None}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--busy", type=int, default=3, help="busy processes beside the runs")
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--kills", type=int, default=10)
    parser.add_argument("--duration", type=float, default=20.0, help="rig time per run, s")
    parser.add_argument("--niceness", type=int, nargs="+", default=None,
                        help="the log process's nice values to measure (default: the product's)")
    parser.add_argument("--batch", type=float, nargs="+", default=None,
                        help="spool batch periods to measure, s (default: the product's)")
    parser.add_argument("--seed", type=int, default=19)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    from twin.logs.process import BATCH_S, LOG_NICENESS
    rng = random.Random(args.seed)
    load_before = os.getloadavg()
    results = []
    with busy(args.busy):
        for niceness in args.niceness or [LOG_NICENESS]:
            for batch_s in args.batch or [BATCH_S]:
                results.append(measure(args, niceness, batch_s, rng))
    summary = {"busy": args.busy, "duration_s": args.duration, "load_before": load_before,
               "load_after": os.getloadavg(), "cores": os.cpu_count(), "settings": results}
    if args.json:
        print(json.dumps(summary))
        return
    print(f"{args.busy} busy processes; load average before {load_before[0]:.1f}, after "
          f"{summary['load_after'][0]:.1f} on {os.cpu_count()} cores")
    print(f"{'nice':>5}{'batch s':>9}{'complete':>10}{'worst lost':>12}{'worst kill':>12}"
          f"{'tick p99':>10}{'drain s':>9}")
    for r in results:
        worst = r["worst_loss_ms"]
        print(f"{r['niceness']:>5}{r['batch_s']:>9.3f}{r['complete_runs']:>6}/{len(r['runs']):<3}"
              f"{r['worst_lost_share']:>12.2%}"
              f"{(f'{worst:.0f} ms' if worst is not None else '-'):>12}"
              f"{(r['median_tick_p99_ms'] or float('nan')):>8.3f}ms"
              f"{(r['median_drain_s'] or float('nan')):>9.2f}")
        for run in r["runs"]:
            print(f"      run: {run['status']} at {run['duration_s']:.3f} s, seen {run['seen']},"
                  f" logged {run['logged']} (file {run['in_file']}), agree {run['agree']}, "
                  f"drain {run['drain_s']:.2f} s, slips {run['slips']}")
        for k in r["kills"]:
            print(f"      kill after {k['killed_after_s']:.1f} s"
                  f"{'' if k['killed'] else ' (the run had ended)'}: {k['frames']} frames, loss "
                  f"{k['loss_ms'] if k['loss_ms'] is None else round(k['loss_ms'])} ms, "
                  f"{'cut off' if k['truncated'] else 'whole'}")


if __name__ == "__main__":
    main()
