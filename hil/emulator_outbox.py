"""The emulator's sending side: frames to the peer through the network faults of a run.

docs/protocol.md, section 10.  :class:`FrameOutbox` takes each tick's frame datagram with the
tick's rig time and applies, in this order, the network faults of the run's
:class:`~hil.faults.FaultPlan`:

1. ``silence``: from its time, for its duration, no frame is sent (counted ``silenced``);
2. ``packet-loss``: from its time, each frame is dropped with its probability (``lost``),
   drawn from a generator seeded by the run's seed, so the same seed loses the same frames of
   the same sequence of submissions;
3. ``delay``: from its time, a frame is queued and sent ``delay_s`` after its tick.

Frames wait in a queue ordered by due time (a frame without delay is due at its tick) and go out
when the caller flushes; the caller wakes at :attr:`FrameOutbox.next_due_ns`.  Pure state apart
from the ``send`` callable it is given; times are the caller's (ns, any monotonic clock).
"""

from __future__ import annotations

import random
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from hil.faults import FaultPlan

_TIME_EPS_S = 1e-9


@dataclass(frozen=True)
class OutboxCounters:
    """Frames offered to the outbox, by fate.

    Attributes
    ----------
    sent, send_errors : int
        Handed to the OS, and refused by it.
    silenced, lost : int
        Withheld by the ``silence`` fault, dropped by the ``packet-loss`` fault.
    delayed : int
        Sent late by the ``delay`` fault (counted when queued).
    queued : int
        Still waiting in the queue.
    """

    sent: int
    send_errors: int
    silenced: int
    lost: int
    delayed: int
    queued: int


class FrameOutbox:
    """Frames out to the peer, through the run's network faults.

    Parameters
    ----------
    faults : FaultPlan
        Only its ``silence``, ``packet_loss`` and ``delay`` act here.
    seed : int
        Seed of the packet-loss draws.
    send : callable
        ``send(datagram, sockaddr) -> bool``: hands one datagram to the OS, False if refused.
    """

    def __init__(self, faults: FaultPlan, seed: int,
                 send: Callable[[bytes, tuple], bool]) -> None:
        self.faults = faults
        self._send = send
        self._rng = random.Random(seed)
        self._queue: deque[tuple[int, bytes, tuple]] = deque()
        self._delay_ns = (round(faults.delay.delay_s * 1e9) if faults.delay is not None else 0)
        self._counts = dict.fromkeys(("sent", "send_errors", "silenced", "lost", "delayed"), 0)
        self._first_s: dict[str, float] = {}

    @property
    def counters(self) -> OutboxCounters:
        return OutboxCounters(**self._counts, queued=len(self._queue))

    @property
    def next_due_ns(self) -> int | None:
        """When the next queued frame is due (ns), None if none is queued."""
        return self._queue[0][0] if self._queue else None

    def first_acted_s(self, kind: str) -> float | None:
        """Rig time (s) of the first frame the fault ``kind`` (``silence``, ``packet_loss``,
        ``delay``) acted on, None if it has not acted."""
        return self._first_s.get(kind)

    def fault_started(self, t_s: float) -> bool:
        """Whether a network fault of the run has started by rig time ``t_s`` (s)."""
        return any(f is not None and t_s >= f.at_s - _TIME_EPS_S
                   for f in (self.faults.silence, self.faults.packet_loss, self.faults.delay))

    def submit(self, datagram: bytes, peer: tuple, t_s: float, t_ns: int) -> None:
        """Offer the frame of the tick at rig time ``t_s`` (s), leaving the rig at ``t_ns``
        (ns, the emulator's ``perf_counter_ns``; a delay counts from then), to ``peer`` (a
        socket address)."""
        silence, loss, delay = self.faults.silence, self.faults.packet_loss, self.faults.delay
        if silence is not None and silence.at_s - _TIME_EPS_S <= t_s < silence.until_s - \
                _TIME_EPS_S:
            self._acted("silence", "silenced", t_s)
            return
        if loss is not None and t_s >= loss.at_s - _TIME_EPS_S \
                and self._rng.random() < loss.fraction:
            self._acted("packet_loss", "lost", t_s)
            return
        due_ns = t_ns
        if delay is not None and t_s >= delay.at_s - _TIME_EPS_S:
            self._acted("delay", "delayed", t_s)
            due_ns += self._delay_ns
        self._queue.append((due_ns, datagram, peer))

    def flush(self, now_ns: int) -> None:
        """Send every queued frame due by ``now_ns``."""
        queue = self._queue
        while queue and queue[0][0] <= now_ns:
            _, datagram, peer = queue.popleft()
            self._counts["sent" if self._send(datagram, peer) else "send_errors"] += 1

    def _acted(self, kind: str, count: str, t_s: float) -> None:
        self._counts[count] += 1
        self._first_s.setdefault(kind, t_s)
