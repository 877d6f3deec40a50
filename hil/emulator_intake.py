"""The emulator's receiving side: which host is its peer, and which of its commands count.

docs/protocol.md, section 10.  Pure state, no sockets and no clocks: the caller hands in each
datagram with its sender and arrival time (ns, any monotonic clock).

- :class:`CommandIntake` checks every datagram: ``source`` (from the peer of the open session),
  the decoder of section 4, the replay guard of section 5.  Refusals are counted by reason and
  never raised.  A command from elsewhere may *open a session* (make its sender the peer and
  resynchronise the guard) only when no session is open or the peer has sent no valid command
  for :data:`PEER_TIMEOUT_S`, and only if it is a hello or carries ``CLEAR_TRIP``
  (:func:`opens_session`).  The same rule lets a host that restarted on the same address, its
  sequence numbers back near 0, resynchronise the guard.
- :func:`drive_requests`: one tick's input to the drive from the commands acting on it (the
  late ones received since the last tick, then the on-time answer; section 7, items 3 and 4).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

from hil.endpoints import (AuthKey, Endpoint, ProtocolConfigError, check_endpoint, check_source,
                           parse_rig_url)
from hil.protocol import REJECT_REASONS, Command, CommandBits, Reject, decode_command
from hil.replay import ReplayGuard

PEER_TIMEOUT_S = 0.5
"""A peer without a valid command for this long (s) may be replaced by a host that opens a
session.  Longer than any stall of a live host (tens of ms measured here), shorter than a host
process takes to restart."""

_NS = 1_000_000_000


def opens_session(command: Command) -> bool:
    """Whether ``command`` may open a session: a hello (it answers frame 0 with DAC code 0 and
    no bits, :meth:`hil.link.RigLink.send_hello`) or a command with ``CLEAR_TRIP``."""
    hello = (command.frame_sequence == 0 and command.dac_code == 0
             and command.command_bits == CommandBits(0))
    return hello or CommandBits.CLEAR_TRIP in command.command_bits


@dataclass(frozen=True)
class Session:
    """A host taken as the peer: its endpoint, when (ns, the caller's clock), and whether it
    is the previous peer's own address (a restart: the guard was resynchronised)."""

    peer: Endpoint
    t_ns: int
    restart: bool


class CommandIntake:
    """The peer, its command stream's replay guard, and the counts of everything received.

    Parameters
    ----------
    key : AuthKey, optional
        Accept only commands authenticated with this key.
    peer_timeout_s : float
        See :data:`PEER_TIMEOUT_S`.

    Attributes
    ----------
    peer : Endpoint or None
        Where frames go: the host of the open session.
    sessions : list of Session
        Every session opened, in order.
    n_datagrams, n_accepted : int
        Datagrams received, and valid commands among them.
    rejected : Counter
        Refused datagrams by reason (every key of :data:`hil.protocol.REJECT_REASONS`).
    last_reject : Reject or None
    """

    def __init__(self, key: AuthKey | None = None, *,
                 peer_timeout_s: float = PEER_TIMEOUT_S) -> None:
        self.key = key
        self.peer_timeout_ns = round(peer_timeout_s * _NS)
        self.peer: Endpoint | None = None
        self.sessions: list[Session] = []
        self.n_datagrams = self.n_accepted = 0
        self.rejected = Counter(dict.fromkeys(REJECT_REASONS, 0))
        self.last_reject: Reject | None = None
        self._guard = ReplayGuard()
        self._last_valid_ns: int | None = None

    def peer_active(self, now_ns: int) -> bool:
        """Whether the peer sent a valid command within the peer timeout."""
        return (self._last_valid_ns is not None
                and now_ns - self._last_valid_ns < self.peer_timeout_ns)

    def take(self, data: bytes | memoryview, sender: tuple, now_ns: int) -> Command | None:
        """The command in ``data`` from ``sender`` if it counts, else None (refusal counted)."""
        self.n_datagrams += 1
        from_peer = self.peer is not None and check_source(sender, self.peer) is None
        open_to_new = not self.peer_active(now_ns)
        if not from_peer and not open_to_new:
            return self._refuse(check_source(sender, self.peer))
        command = decode_command(data, self.key)
        if isinstance(command, Reject):
            return self._refuse(command)
        if from_peer:
            verdict = self._guard.check(command.sequence, command.clock_ns)
            if isinstance(verdict, Reject):
                if not (open_to_new and opens_session(command)):
                    return self._refuse(verdict)
                self._open(self.peer, command, now_ns, restart=True)
        elif not opens_session(command):
            return self._refuse(Reject("source", f"from {sender!r}: no session open to it; a "
                                       "host opens one with a hello or CLEAR_TRIP"))
        else:
            try:
                peer = _endpoint(sender)
                check_endpoint(peer, self.key, purpose="send", argument="peer")
            except ProtocolConfigError as exc:
                return self._refuse(Reject("source", str(exc)))
            self._open(peer, command, now_ns, restart=False)
        self._last_valid_ns = now_ns
        self.n_accepted += 1
        return command

    def _open(self, peer: Endpoint, command: Command, now_ns: int, restart: bool) -> None:
        self.peer = peer
        self._guard.resync()
        self._guard.check(command.sequence, command.clock_ns)
        self.sessions.append(Session(peer, now_ns, restart))

    def _refuse(self, reject: Reject) -> None:
        self.rejected[reject.reason] += 1
        self.last_reject = reject
        return None


def _endpoint(sender: tuple) -> Endpoint:
    """The endpoint of a ``recvfrom`` address (IPv4 or IPv6)."""
    host, port = sender[0], sender[1]
    text = f"[{host}]" if ":" in host else host
    return parse_rig_url(f"udp://{text}:{port}", argument="peer")


@dataclass(frozen=True)
class DriveInput:
    """One tick's input to the drive: the code, its command's sequence, the requests."""

    dac_code: int
    command_seq: int | None
    enable: bool
    stop: bool
    clear_trip: bool


def drive_requests(commands: list[Command], *, enable: bool = False) -> DriveInput | None:
    """The drive's input for a tick from the commands acting on it, in arrival order.

    The code and sequence are the last command's (the on-time answer, when there is one, comes
    last); ``CLEAR_TRIP`` accumulates; of ``ENABLE`` and ``STOP`` the later one holds.
    ``enable`` adds the rig's own enable request before the commands (observe mode's start).
    None when there is nothing to act on.
    """
    if not commands and not enable:
        return None
    stop = clear = False
    for command in commands:
        bits = command.command_bits
        clear |= CommandBits.CLEAR_TRIP in bits
        if CommandBits.STOP in bits:
            stop, enable = True, False
        elif CommandBits.ENABLE in bits:
            stop, enable = False, True
    last = commands[-1] if commands else None
    return DriveInput(last.dac_code if last else 0, last.sequence if last else None,
                      enable, stop, clear)
