"""What load a real-time test ran under, and a verdict that says so when it cannot judge.

A test of real-time behaviour asserts what must hold on any machine (accounting identities, safe
states, order, causes) as usual.  A *timing* promise (a loss of at most 100 ms, a silence seen
within 20 ms) holds only if the processes that keep it get a CPU when they need one; on a busy
machine they wait in the scheduler's run queue instead.  Linux counts that wait per thread
(``/proc/PID/task/TID/schedstat``: time on a CPU, time runnable but waiting for one), so a test
measures the load it ran under as the share of its processes' runnable time spent waiting
(:func:`run_queue_wait`), or as the run's own account of it (``twin run``'s ``real_time``
report: emulator slips, superseded frames, late commands).  :func:`judge_timing` then asserts
the promise, or -- when it failed and the machine was measured too busy to keep it -- says so in
the test's output (an :class:`UnjudgedTiming` warning, listed by pytest's warnings summary)
instead of failing or passing blindly.  A quiet-machine check of each such promise lives in
``benchmarks/``.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass
from pathlib import Path

from validation.lockstep_report import SLIP_SHARE

BUSY_WAIT_SHARE = 0.10
"""A process whose threads spent more than this share of their runnable time waiting for a CPU
was held up enough to break a promise of tens of milliseconds: too busy to judge one."""


class UnjudgedTiming(UserWarning):
    """A timing promise that failed on a machine measured too busy to keep it."""


@dataclass(frozen=True)
class SchedStat:
    """Time a process's threads spent on a CPU and waiting for one (ns), summed."""

    on_cpu_ns: int
    waiting_ns: int

    def __sub__(self, other: SchedStat) -> SchedStat:
        return SchedStat(self.on_cpu_ns - other.on_cpu_ns, self.waiting_ns - other.waiting_ns)

    @property
    def wait_share(self) -> float:
        """Share of the runnable time spent waiting for a CPU (0 when nothing ran)."""
        total = self.on_cpu_ns + self.waiting_ns
        return self.waiting_ns / total if total else 0.0


def schedstat(pid: int) -> SchedStat:
    """The summed ``schedstat`` of ``pid``'s threads now (zeros for a process that is gone)."""
    on_cpu = waiting = 0
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            fields = (task / "schedstat").read_text().split()
        except OSError:
            continue
        on_cpu, waiting = on_cpu + int(fields[0]), waiting + int(fields[1])
    return SchedStat(on_cpu, waiting)


def run_queue_wait(pid: int, since: SchedStat | None = None) -> SchedStat:
    """``pid``'s scheduling since ``since`` (a :func:`schedstat` reading; default: its life)."""
    now = schedstat(pid)
    return now - since if since is not None else now


def load_text() -> str:
    """The machine's load average now, for messages."""
    one, five, _ = os.getloadavg()
    return f"load average {one:.1f} / {five:.1f} (1 / 5 min) on {os.cpu_count()} cores"


def too_busy(stat: SchedStat, who: str) -> str | None:
    """Why ``who`` was too busy to keep a timing promise (its run-queue wait), or None."""
    if stat.wait_share <= BUSY_WAIT_SHARE:
        return None
    return (f"{who} waited for a CPU {stat.wait_share:.0%} of its runnable time "
            f"({stat.waiting_ns / 1e6:.0f} ms; {load_text()})")


def emulator_too_busy(summary: dict) -> str | None:
    """Why the rig emulator was too busy for real time (its slips and overruns beyond the
    share ``twin run`` reports, :data:`validation.lockstep_report.SLIP_SHARE`), or None."""
    ticks = summary.get("ticks", 0)
    worst = max(summary.get("slips", 0), summary.get("overruns", 0))
    if not ticks or worst <= SLIP_SHARE * ticks:
        return None
    return (f"the emulator slipped {summary.get('slips', 0)} and overran "
            f"{summary.get('overruns', 0)} of {ticks} ticks ({load_text()})")


def run_too_busy(summary: dict) -> str | None:
    """Why a ``twin run`` was too busy for real time, by its own ``real_time`` report."""
    report = summary["real_time"]
    if not report["too_busy"]:
        return None
    return "; ".join(f["what"] + ": " + f["text"] for f in report["findings"]) + \
        f" ({load_text()})"


def either(*reasons: str | None) -> str | None:
    """The reasons given, joined (None if none)."""
    given = [r for r in reasons if r]
    return "; ".join(given) if given else None


def judge_timing(kept: bool, promise: str, busy: str | None) -> None:
    """Assert a timing promise, unless it failed on a machine measured too busy to keep it.

    Parameters
    ----------
    kept : bool
        Whether the promise held.
    promise : str
        What was promised and what was measured (the failure message).
    busy : str or None
        Why the machine was too busy (:func:`too_busy`, a run's ``real_time`` findings), or
        None when it was not.
    """
    if kept:
        return
    if busy is None:
        raise AssertionError(promise)
    warnings.warn(UnjudgedTiming(f"not judged: {promise}; the machine was too busy: {busy}"),
                  stacklevel=2)
