"""The emulator's receiving side: the handshake, which host is its peer, which commands count.

docs/protocol.md, sections 5.4 and 10.2.  Pure state apart from the ``send`` callable it is given:
the caller hands in each datagram with its sender and arrival time (ns, any monotonic clock),
and the rig's clock (s) for the record of sessions.

- :class:`CommandIntake` checks every datagram with the decoder of section 4 and the rules of
  the session: a hello is answered with a challenge (:class:`~hil.session.RigHandshake`), or
  with a refusal (``busy``) while another host's session is live; an answer to a pending
  challenge opens a session (its sender becomes the peer, its stream starts a fresh replay
  guard); a command counts only from the peer, in the live session, past the replay guard of
  section 5.6.  Refusals are counted by reason and never raised.
- :func:`drive_requests`: one tick's input to the drive from the commands acting on it (the
  late ones received since the last tick, then the on-time answer; section 7, items 3 and 4).
"""

from __future__ import annotations

import secrets
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

from hil.endpoints import (AuthKey, Endpoint, ProtocolConfigError, check_endpoint, check_source,
                           parse_rig_url)
from hil.protocol import (ANSWER_TYPE, HELLO_TYPE, REJECT_REASONS, RIG_READS,
                          Answer, Command, CommandBits, Hello, MessageKey, RefuseReason, Reject,
                          decode)
from hil.replay import ReplayGuard
from hil.session import RigHandshake
from hil.session_keys import MacKey, SessionKeys

PEER_TIMEOUT_S = 0.5
"""A session whose peer has sent no valid datagram for this long (s) is no longer live: another
host's hello is then challenged instead of refused.  Longer than any stall of a live host (tens
of ms measured here) and than five of an observing host's keepalives, shorter than a host
process takes to restart."""

_NS = 1_000_000_000


@dataclass(frozen=True)
class Session:
    """A session opened: its peer, its id, when (``t_s``, the rig's clock, s since its start;
    0 for the session that started it), and whether the peer is the previous peer's address
    (a host that restarted, or opened a new session)."""

    peer: Endpoint
    session: int
    t_s: float
    restart: bool


@dataclass
class _Live:
    """The current session: its peer, id, keys, the replay guard of its commands, the peer's
    last valid datagram (ns)."""

    peer: Endpoint
    session: int
    keys: SessionKeys
    guard: ReplayGuard
    last_valid_ns: int


class CommandIntake:
    """The handshake, the live session and the counts of everything received.

    Parameters
    ----------
    key : AuthKey, optional
        Accept only datagrams authenticated with keys derived from this one.
    send : callable
        ``send(datagram, sockaddr) -> bool``: hands a challenge or a refusal to the OS.
    peer_timeout_s : float
        See :data:`PEER_TIMEOUT_S`.
    random_bytes : callable
        ``random_bytes(n)``: n fresh random bytes (nonces and session ids).

    Attributes
    ----------
    sessions : list of Session
        Every session opened, in order.
    n_datagrams, n_accepted : int
        Datagrams received, and valid commands among them.
    n_challenges : int
        Valid hellos answered with a challenge (a refused one is counted ``busy``).
    rejected : Counter
        Refused datagrams by reason (every key of :data:`hil.protocol.REJECT_REASONS`).
    last_reject : Reject or None
    """

    def __init__(self, key: AuthKey | None = None, *,
                 send: Callable[[bytes, tuple], bool],
                 peer_timeout_s: float = PEER_TIMEOUT_S,
                 random_bytes: Callable[[int], bytes] = secrets.token_bytes) -> None:
        self.key = key
        self.peer_timeout_ns = round(peer_timeout_s * _NS)
        self.handshake = RigHandshake(key, random_bytes=random_bytes)
        self.sessions: list[Session] = []
        self.n_datagrams = self.n_accepted = self.n_challenges = 0
        self.rejected = Counter(dict.fromkeys(REJECT_REASONS, 0))
        self.last_reject: Reject | None = None
        self._send = send
        self._live: _Live | None = None

    @property
    def peer(self) -> Endpoint | None:
        """Where frames go: the peer of the current session, the one opened last (None before
        the first)."""
        return self._live.peer if self._live is not None else None

    @property
    def session(self) -> int | None:
        """The current session's id (frames carry it)."""
        return self._live.session if self._live is not None else None

    @property
    def frame_key(self) -> MacKey | None:
        """The key of the current session's frames (rig -> host); None unkeyed or before one."""
        return self._live.keys.rig_to_host if self._live is not None else None

    def peer_active(self, now_ns: int) -> bool:
        """Whether the current session is live: its peer sent a valid datagram within the peer
        timeout."""
        return (self._live is not None
                and now_ns - self._live.last_valid_ns < self.peer_timeout_ns)

    def take(self, data: bytes | memoryview, sender: tuple, now_ns: int,
             rig_t_s: float = 0.0) -> Command | None:
        """The command in ``data`` from ``sender`` if it counts, else None (a refusal counted;
        a hello answered; an answer opening a session at rig time ``rig_t_s``)."""
        self.n_datagrams += 1
        msg = decode(data, RIG_READS, lambda msg_type, session: self._key_for(
            msg_type, session, sender, now_ns))
        if isinstance(msg, Reject):
            return self._refuse(msg)
        if isinstance(msg, Hello):
            return self._hello(msg, sender, now_ns)
        if isinstance(msg, Answer):
            return self._answer(msg, sender, now_ns, rig_t_s)
        verdict = self._live.guard.check(msg.sequence, msg.clock_ns)
        if isinstance(verdict, Reject):
            return self._refuse(verdict)
        self._live.last_valid_ns = now_ns
        self.n_accepted += 1
        return msg

    def _key_for(self, msg_type: int, session: int, sender: tuple, now_ns: int
                 ) -> MessageKey | Reject | None:
        if msg_type == HELLO_TYPE:
            try:
                check_endpoint(_endpoint(sender), self.key, purpose="send", argument="host")
            except ProtocolConfigError as exc:
                return Reject("source", str(exc))
            return self.handshake.hello_key(session)
        if msg_type == ANSWER_TYPE:
            return self.handshake.answer_key(session, sender, now_ns)
        live = self._live
        if live is None:
            return Reject("source", f"a command from {sender!r}: no session is open (a host "
                          "opens one with a hello)")
        stranger = check_source(sender, live.peer)
        if stranger is not None:
            return stranger
        if session != live.session:
            return Reject("session", f"a command of session {session:#010x}, the live one is "
                          f"{live.session:#010x}")
        return live.keys.host_to_rig

    def _hello(self, hello: Hello, sender: tuple, now_ns: int) -> None:
        if self._busy(sender, now_ns):
            self._send(self.handshake.refuse(hello, now_ns, RefuseReason.BUSY), sender)
            return self._refuse(Reject("busy", f"a hello from {sender!r} while the session "
                                       f"with {self._live.peer.url} is live"))
        taken = frozenset({self._live.session}) if self._live is not None else frozenset()
        self._send(self.handshake.challenge(hello, sender, now_ns, now_ns, taken), sender)
        self.n_challenges += 1
        return None

    def _answer(self, answer: Answer, sender: tuple, now_ns: int, rig_t_s: float) -> None:
        pending = self.handshake.complete(answer, sender)
        if isinstance(pending, Reject):
            return self._refuse(pending)
        if self._busy(sender, now_ns):
            return self._refuse(Reject("busy", f"an answer from {sender!r} while the session "
                                       f"with {self._live.peer.url} is live"))
        peer = _endpoint(sender)
        restart = self._live is not None and check_source(sender, self._live.peer) is None
        guard = ReplayGuard()
        guard.check(answer.sequence, answer.clock_ns)
        self._live = _Live(peer, pending.session, pending.keys, guard, now_ns)
        self.sessions.append(Session(peer, pending.session, rig_t_s, restart))
        return None

    def _busy(self, sender: tuple, now_ns: int) -> bool:
        """Whether another host's session is live (its peer heard within the timeout)."""
        return self.peer_active(now_ns) and check_source(sender, self._live.peer) is not None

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
