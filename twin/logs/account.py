"""How many of a run's frames its log holds: one account for the log, the summary and the replay.

A lockstep run's host hands every frame it reads to the log (the first one, answered ones and
those passed over alike); the log's process writes each as a ``/rig/measurement`` message.  The
:class:`FrameAccount` says how many were *seen* (handed to the log), how many were *logged*
(written to the file) and why the rest were lost, by reason:

* ``spool``: the run could not write them to the spool its log's process reads (the disk
  refused);
* ``log-process``: the log's process failed or was killed before it wrote them;
* ``writer``: the MCAP writer failed (a full disk) before it wrote them.

The log's process writes the account into the file as the metadata record ``frame_account``
(strings, as MCAP metadata are), the run puts the same numbers into ``summary.json`` (``log``),
and ``twin replay`` prints them.  A log whose run was killed before it closed the log says so
(``ended``): the frames of its last batch, which never reached the spool, are counted nowhere.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

ACCOUNT_METADATA = "frame_account"
LOST_REASONS = ("spool", "log-process", "writer")
CLOSED = "closed"
"""``ended``: the run closed its log."""
RUN_KILLED = "run-killed"
"""``ended``: the run ended without closing its log (killed); its last batch is not counted."""


@dataclass(frozen=True)
class FrameAccount:
    """Frames seen by a run, logged by its log, and lost by reason.

    Attributes
    ----------
    seen : int
        Frames the run handed to its log (for a killed run: those its log's process read).
    logged : int
        Frames written to the log (``/rig/measurement`` messages).
    lost : mapping of str to int
        ``seen - logged`` by reason (keys of :data:`LOST_REASONS`), zeros left out.
    ended : str
        :data:`CLOSED` or :data:`RUN_KILLED`.
    """

    seen: int
    logged: int
    lost: Mapping[str, int] = field(default_factory=dict)
    ended: str = CLOSED

    def __post_init__(self) -> None:
        if sum(self.lost.values()) != self.seen - self.logged:
            raise ValueError(f"frame account: lost {dict(self.lost)} does not add up to seen "
                             f"{self.seen} - logged {self.logged}")

    @classmethod
    def of(cls, seen: int, read: int, logged: int, *, process_failed: bool = False,
           ended: str = CLOSED) -> FrameAccount:
        """The account of ``seen`` frames of which the log's process ``read`` and ``logged``
        some: the frames it never read were lost to the spool (or to the process, when it
        failed), those it read but did not log to the writer (or to the process)."""
        unread, unwritten = max(0, seen - read), read - logged
        lost = ({"log-process": unread + unwritten} if process_failed
                else {"spool": unread, "writer": unwritten})
        return cls(seen, logged, {k: v for k, v in lost.items() if v}, ended)

    @property
    def n_lost(self) -> int:
        return self.seen - self.logged

    @property
    def complete(self) -> bool:
        """Every frame seen is in the log, and the run closed it."""
        return self.n_lost == 0 and self.ended == CLOSED

    def as_dict(self) -> dict:
        """``summary.json``'s ``log`` entries."""
        return {"seen": self.seen, "logged": self.logged, "lost": self.n_lost,
                "lost_by_reason": dict(self.lost), "ended": self.ended,
                "complete": self.complete}

    def metadata(self) -> dict[str, str]:
        """The ``frame_account`` metadata record."""
        record = {"seen": str(self.seen), "logged": str(self.logged),
                  "lost": str(self.n_lost), "ended": self.ended}
        record.update({f"lost.{reason}": str(n) for reason, n in self.lost.items()})
        return record

    @classmethod
    def from_metadata(cls, record: Mapping[str, str]) -> FrameAccount:
        """The account a log's ``frame_account`` record holds."""
        lost = {k.removeprefix("lost."): int(v) for k, v in record.items()
                if k.startswith("lost.")}
        return cls(int(record["seen"]), int(record["logged"]), lost,
                   record.get("ended", CLOSED))

    @property
    def text(self) -> str:
        """One line for people."""
        reasons = ", ".join(f"{n} {reason}" for reason, n in self.lost.items())
        line = (f"frames seen {self.seen}, logged {self.logged}, lost {self.n_lost}"
                + (f" ({reasons})" if reasons else ""))
        if self.ended == RUN_KILLED:
            line += ("; the run was killed before it closed its log: the frames of its last "
                     "batch are not counted")
        return line
