"""Where a lockstep frame's time goes: controller, lockstep twin and divergence monitor per frame,
before and after the monitor's fit, and what the slowest frames are made of.

The frames are the paper's step run on the full ERLS (as ``twin bench``'s ``tick_us``) but for
``--duration`` seconds (default 4 s), so that the monitor's reference model is fitted
(``mismatch_s`` = 2.8 s on the prototype's spec) and the frames after the fit are timed too.
Each pass has a fresh twin, monitor and controller, under :func:`hil.realtime.frozen_heap` as
the host's paced loop runs.  Reported per part: p50 and p99 (us) over the frames before the
fit and after it; the frame total's p50/p99/max; the garbage collections that ran during the
timed frames (their number and longest pause) and whether the slowest 1 % are the same frames
in every pass (code: the same work each pass) or scattered (the OS: preemption by other work).

Before/after comparisons are run interleaved, alternating two source trees in separate
processes on the same machine state (the numbers of one process are not comparable with
another run's at a different load)::

    for i in 1 2 3; do
      PYTHONPATH=/tmp/before .venv/bin/python benchmarks/lockstep_tick.py --json
      .venv/bin/python benchmarks/lockstep_tick.py --json
    done

Run: ``.venv/bin/python benchmarks/lockstep_tick.py [--model erls|erls-modal] [--passes N]
[--duration S] [--json]`` (run it from outside the work tree when PYTHONPATH names another).
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import time
from dataclasses import replace

import numpy as np

from hil.realtime import frozen_heap
from twin.cli.bench import fresh_lockstep
from twin.loop.configuration import load_configuration
from twin.loop.experiments import PAPER_STEP, run_step

PARTS = ("controller", "twin", "monitor", "total")


class GcWatch:
    """The collections (and their pauses, s) that run while it is on."""

    def __init__(self) -> None:
        self.pauses: list[float] = []
        self._start = 0.0
        self.on = False

    def __call__(self, phase: str, info: dict) -> None:
        if not self.on:
            return
        if phase == "start":
            self._start = time.perf_counter()
        else:
            self.pauses.append(time.perf_counter() - self._start)


def time_frames(configuration, frames, passes: int, watch: GcWatch) -> np.ndarray:
    """Seconds per part (:data:`PARTS`) per frame, shape (passes, frames - 1, 4)."""
    schedule = None
    out = np.zeros((passes, len(frames) - 1, len(PARTS)))
    for p in range(passes):
        twin, monitor, controller = fresh_lockstep(configuration, frames[0], schedule)
        schedule = twin.schedule
        with frozen_heap():
            watch.on = True
            for i, (prev, rec) in enumerate(zip(frames, frames[1:])):
                s = rec.sensed
                t0 = time.perf_counter()
                controller.step(rec.terms.reference_sectors, s.sectors, s.alpha_rad,
                                s.c1_per_m, s.c3_per_m)
                t1 = time.perf_counter()
                tick = twin.step(s, prev.torque_nm, True)
                t2 = time.perf_counter()
                monitor.update(tick, s.c1_per_m, s.c3_per_m)
                t3 = time.perf_counter()
                out[p, i] = (t1 - t0, t2 - t1, t3 - t2, t3 - t0)
            watch.on = False
    return out


def summary(seconds: np.ndarray, fit_frame: int) -> dict:
    """p50/p99 (us) per part before and after the fit, the totals, and the slowest frames'
    recurrence across passes."""
    us = 1e6 * seconds
    result: dict = {}
    for name, sl in (("before_fit", slice(0, fit_frame)), ("after_fit", slice(fit_frame, None))):
        part = us[:, sl]
        result[name] = {k: {"p50": round(float(np.percentile(part[..., j], 50)), 2),
                            "p99": round(float(np.percentile(part[..., j], 99)), 2)}
                        for j, k in enumerate(PARTS)}
    total = us[..., 3]
    slow = total > np.percentile(total, 99)
    per_pass = [set(np.flatnonzero(row).tolist()) for row in slow]
    common = set.intersection(*per_pass) if per_pass else set()
    result["total"] = {"p50": round(float(np.percentile(total, 50)), 2),
                       "p99": round(float(np.percentile(total, 99)), 2),
                       "max": round(float(total.max()), 1)}
    result["slowest_1pct"] = {"frames_per_pass": [len(s) for s in per_pass],
                              "in_every_pass": sorted(common)}
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", choices=("erls", "erls-modal"), default="erls-modal")
    parser.add_argument("--passes", type=int, default=4)
    parser.add_argument("--duration", type=float, default=4.0, help="seconds of frames")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    base = load_configuration()
    configuration = replace(base, observer=replace(base.observer, model=args.model))
    experiment = replace(PAPER_STEP, duration_s=args.duration)
    frames = run_step(configuration, engine="erls", compiled=False,
                      experiment=experiment).records
    fit_frame = int(round(configuration.monitor.mismatch_s / configuration.sampling_time_s))
    watch = GcWatch()
    gc.callbacks.append(watch)
    seconds = time_frames(configuration, frames, args.passes, watch)
    result = {"model": args.model, "frames": len(frames) - 1, "passes": args.passes,
              "load_average": os.getloadavg()[0], **summary(seconds, fit_frame),
              "gc": {"collections": len(watch.pauses),
                     "longest_us": round(1e6 * max(watch.pauses, default=0.0), 1)}}
    if args.json:
        print(json.dumps(result))
        return
    for name in ("before_fit", "after_fit"):
        print(name, "  ".join(f"{k} {v['p50']:.1f}/{v['p99']:.1f}"
                               for k, v in result[name].items()), "us (p50/p99)")
    t = result["total"]
    print(f"total p50 {t['p50']:.1f} us, p99 {t['p99']:.1f} us, max {t['max']:.0f} us; "
          f"gc {result['gc']}; slowest 1 % in every pass: {result['slowest_1pct']}; "
          f"load {result['load_average']:.1f}")


if __name__ == "__main__":
    main()
