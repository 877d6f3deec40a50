"""Replay protection of one datagram stream: a sliding sequence window and a clock rule.

docs/protocol.md, section 5.6 (after IPsec/DTLS anti-replay windows and MAVLink 2's signed
timestamps).  A stream is one sender's messages of one type; a receiver keeps one
:class:`ReplayGuard` per stream.  Pure state, no clocks: the clock compared is the sender's.
A stream whose sender numbers one message per period (the rig's frames: one per tick T) also
has its clock checked against its sequence: a message whose clock moved more than half a
period away from what its sequence number says is refused as ``clock-jump`` and changes
nothing, so that one wild clock neither ends a run nor makes every later message stale.
"""

from __future__ import annotations

from dataclasses import dataclass

from hil.protocol import Reject

REPLAY_WINDOW = 64
"""Sequence numbers remembered behind the newest accepted one."""

_SEQUENCE_SPAN = 2**32


@dataclass(frozen=True)
class Accepted:
    """A message the replay guard let through.

    ``gap``: sequence numbers skipped since the previous accepted one (lost, or to arrive later
    and be refused as ``out_of_order``); ``first``: the first since construction or resync.
    """

    gap: int
    first: bool = False


class ReplayGuard:
    """Anti-replay state of one stream: newest sequence and clock, and a window bitmap.

    Parameters
    ----------
    window : int
        How many sequence numbers behind the newest are remembered (64).
    period_ns : int, optional
        The sender's period per sequence number (ns), for a stream numbered one message per
        period; None: the clock need only increase.

    Notes
    -----
    docs/protocol.md, section 5.6.  Sequence numbers compare modulo 2^32; a newer one must carry a
    later clock, and with ``period_ns`` a clock within half a period of d periods after the
    newest for a sequence d ahead of it.  A sender that restarted is refused until the caller
    calls :meth:`resync`.
    """

    def __init__(self, window: int = REPLAY_WINDOW, period_ns: int | None = None) -> None:
        if not 1 <= window <= 2**16:
            raise ValueError(f"window must be in [1, 65536], got {window}")
        if period_ns is not None and not period_ns >= 2:
            raise ValueError(f"period_ns must be None or >= 2 ns, got {period_ns}")
        self.window = window
        self.period_ns = period_ns
        self.resync()

    @property
    def last_sequence(self) -> int | None:
        """The newest accepted sequence number (None before the first)."""
        return self._last_sequence

    def resync(self) -> None:
        """Forget the stream: the next message is accepted as its start."""
        self._last_sequence: int | None = None
        self._last_clock_ns = 0
        self._seen = 0

    def check(self, sequence: int, clock_ns: int) -> Accepted | Reject:
        """Accept or refuse (``duplicate``, ``stale``, ``out_of_order``, ``clock-jump``) the
        message."""
        last = self._last_sequence
        if last is None:
            self._last_sequence, self._last_clock_ns, self._seen = sequence, clock_ns, 1
            return Accepted(gap=0, first=True)
        ahead = (sequence - last) % _SEQUENCE_SPAN
        if 0 < ahead < _SEQUENCE_SPAN // 2:
            if clock_ns <= self._last_clock_ns:
                return Reject("stale", f"sequence {sequence} follows {last} but its clock "
                              f"{clock_ns} ns is not after {self._last_clock_ns} ns")
            if (self.period_ns is not None and 2 * abs(clock_ns - self._last_clock_ns
                                                       - ahead * self.period_ns)
                    > self.period_ns):
                return Reject("clock-jump", f"sequence {sequence} is {ahead} after {last} but "
                              f"its clock moved {clock_ns - self._last_clock_ns} ns, not "
                              f"{ahead} x {self.period_ns} ns")
            seen = (self._seen << ahead | 1) if ahead < self.window else 1
            self._seen = seen & ((1 << self.window) - 1)
            self._last_sequence, self._last_clock_ns = sequence, clock_ns
            return Accepted(gap=ahead - 1)
        behind = -ahead % _SEQUENCE_SPAN
        if behind >= self.window:
            return Reject("stale", f"sequence {sequence} is {behind} behind the newest {last} "
                          f"(window {self.window}); a restarted sender needs resync()")
        if self._seen >> behind & 1:
            return Reject("duplicate", f"sequence {sequence} was seen already")
        self._seen |= 1 << behind
        return Reject("out_of_order", f"sequence {sequence} came after {last}")
