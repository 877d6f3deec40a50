"""The host's end of the rig wire: :class:`RigLink`, one checked UDP socket talking to one rig.

docs/protocol.md, section 8.  A session is opened with the handshake of section 5
(:meth:`RigLink.begin_session`, :meth:`RigLink.send_hello`; the challenge is answered as it is
read); then frames in (every datagram checked: the source, the decoder of section 4 with the
session's rules and keys, the replay guard of section 6; refusals counted by reason, never
raised), commands out, numbered in the session from 1 (its answer is 0) and stamped with the
host's monotonic clock.  One thread uses a link.
"""

from __future__ import annotations

import select
import socket
import time
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass

from model_builder.errors import TwinError

from hil.endpoints import (AuthKey, Endpoint, ProtocolConfigError, check_endpoint, check_source,
                           parse_rig_url)
from hil.protocol import (HOST_READS, MAX_DATAGRAM_BYTES, REJECT_REASONS, Challenge, Command,
                          CommandBits, Frame, Refuse, Reject, decode, encode)
from hil.replay import ReplayGuard
from hil.session import HostHandshake

COMMAND_DEADLINE_S = 1e-3
"""How long after t_k the rig waits for the command of frame k; later ones are late (s)."""
HELLO_INTERVAL_S = 0.1
"""While waiting for a rig's first frame, the host says hello this often (s)."""
TICK_S = 2e-3
"""The rig's tick T (s): one frame, one command; a frame's clock moves T per sequence number."""

RECEIVE_BUFFER_BYTES = 1 << 20
"""Socket receive buffer both ends ask for (bytes): ~1000 queued datagrams; the kernel may
grant less (``net.core.rmem_max``)."""

_MAX_BATCH = 256                 # datagrams read between two deadline checks
_NS = 1_000_000_000
_LOOPBACK = {4: "127.0.0.1", 6: "[::1]"}
_ANY_ADDRESS = {4: "0.0.0.0", 6: "[::]"}


class RigError(TwinError):
    """The rig does not behave as configured (no frames, another mode, a closed link)."""


@dataclass(frozen=True)
class LinkCounters:
    """What a :class:`RigLink` saw and did since it was made.

    Attributes
    ----------
    received : int
        Valid frames (past every check and the replay guard), ``superseded`` ones included.
    superseded : int
        Valid frames not returned because a newer one arrived in the same drain (not lost).
    dropped : mapping of str to int
        Datagrams refused, by reason (every key of :data:`hil.protocol.REJECT_REASONS`).
    gaps, missing : int
        Jumps in the frames' sequence, and the sequence numbers they skipped (lost, or arrived
        later and dropped as ``out_of_order``).
    sent, send_errors : int
        Commands handed to the OS (hellos not included), and the commands and hellos it refused.
    last_drop : Reject or None
        The latest refusal, with its detail.
    hellos : int
        Hellos handed to the OS (:meth:`RigLink.send_hello`).
    challenges : int
        Valid challenges taken and answered (section 5.3; a failed send of the answer is in
        ``send_errors`` too).
    refusals : int
        Refusals of this host's hellos (the rig is ``busy``).
    keepalives : int
        Keepalive commands handed to the OS (:meth:`RigLink.send_keepalive`, not in ``sent``).
    """

    received: int
    superseded: int
    dropped: Mapping[str, int]
    gaps: int
    missing: int
    sent: int
    send_errors: int
    last_drop: Reject | None
    hellos: int = 0
    challenges: int = 0
    refusals: int = 0
    keepalives: int = 0

    @property
    def n_dropped(self) -> int:
        """Datagrams refused, every reason together."""
        return sum(self.dropped.values())


class RigLink:
    """One UDP socket talking to one rig: checked frames in, commands out, every drop counted.

    Parameters
    ----------
    rig : Endpoint or str
        The rig (``udp://IP:PORT``): where commands go, the only source frames are taken from.
    key : AuthKey, optional
        The shared key: every datagram authenticated (HMAC-SHA256 with the handshake's and the
        session's keys derived from it, docs/protocol.md 5.2); needed for any non-loopback
        address.
    bind : Endpoint or str, optional
        Local endpoint.  Default: port 0 (ephemeral) on the loopback address of the rig's IP
        version for a loopback rig, on the unspecified address otherwise.
    tick_s : float
        The rig's T (s): a frame whose clock is more than T/2 off ``T`` per sequence number
        since the newest accepted one is refused as ``clock-jump`` (section 5).

    Raises
    ------
    ProtocolConfigError
        A bad endpoint or one the loopback-or-key policy refuses (checked before any socket
        exists), mixed IP versions, or a failed bind.

    Notes
    -----
    The socket is not ``connect``-ed, so that a datagram from a stranger reaches the link and
    is counted as ``source`` instead of being dropped unseen by the kernel.  A session is
    opened by :meth:`begin_session`, :meth:`send_hello` and :meth:`receive` (which answers the
    rig's challenge); commands need one.
    """

    def __init__(self, rig: Endpoint | str, *, key: AuthKey | None = None,
                 bind: Endpoint | str | None = None, tick_s: float = TICK_S) -> None:
        self.rig = parse_rig_url(rig) if isinstance(rig, str) else rig
        if bind is None:
            hosts = _LOOPBACK if self.rig.is_loopback else _ANY_ADDRESS
            bind = f"udp://{hosts[self.rig.address.version]}:0"
        self.bind = parse_rig_url(bind, argument="--bind") if isinstance(bind, str) else bind
        check_endpoint(self.rig, key, purpose="send")
        check_endpoint(self.bind, key, purpose="bind", argument="--bind")
        if self.bind.address.version != self.rig.address.version:
            raise ProtocolConfigError(f"--bind {self.bind.url}: expected an IPv"
                                      f"{self.rig.address.version} address like --rig "
                                      f"{self.rig.url}")
        self.key = key
        self._sock = bound_socket(self.bind)
        self._buffer = bytearray(MAX_DATAGRAM_BYTES + 1)  # one more: a longer one is seen
        self._view = memoryview(self._buffer)
        self._handshake = HostHandshake(key)
        self._guard = ReplayGuard(period_ns=round(tick_s * _NS))
        self._dropped = Counter(dict.fromkeys(REJECT_REASONS, 0))
        self._last_drop: Reject | None = None
        self._received = self._superseded = self._gaps = self._missing = 0
        self._passed_over: list[Frame] = []
        self._sent = self._send_errors = self._hellos = 0
        self._challenges = self._refusals = self._keepalives = 0
        self._sequence = 0
        self._command_clock_ns = 0
        self._arrival_ns = 0

    @property
    def local(self) -> Endpoint:
        """The bound endpoint, with the port the OS chose."""
        host, port = self._sock.getsockname()[:2]
        text = f"[{host}]" if ":" in host else host
        return parse_rig_url(f"udp://{text}:{port}", argument="--bind")

    @property
    def arrival_ns(self) -> int:
        """Host monotonic clock (ns) when the frame last returned by :meth:`receive` was read."""
        return self._arrival_ns

    @property
    def counters(self) -> LinkCounters:
        """A snapshot of the counts."""
        return LinkCounters(self._received, self._superseded, dict(self._dropped), self._gaps,
                            self._missing, self._sent, self._send_errors, self._last_drop,
                            self._hellos, self._challenges, self._refusals, self._keepalives)

    @property
    def passed_over(self) -> tuple[Frame, ...]:
        """The valid frames the last :meth:`receive` read before the one it returned, oldest
        first: superseded for a control loop, still the rig's measurements."""
        return tuple(self._passed_over)

    @property
    def session(self) -> int | None:
        """The id of the session whose frames are taken (the challenge answered last)."""
        return self._handshake.session

    @property
    def established(self) -> bool:
        """Whether a frame of that session has arrived (the rig's confirmation)."""
        return self._handshake.established

    @property
    def refusal(self) -> Refuse | None:
        """The rig's last refusal of this opening's hellos (``busy``), None if none."""
        return self._handshake.refusal

    def begin_session(self) -> None:
        """Start opening a new session: a fresh nonce for the hellos; the previous session's
        frames are refused from now on (``session``), the first frame of the new one starts
        the replay guard's stream."""
        self._handshake.begin()
        self._guard.resync()

    def receive(self, timeout_s: float = 0.0) -> Frame | None:
        """The newest valid frame, waiting up to ``timeout_s`` (s) for one; None if none came.

        Everything queued is read (in batches, the deadline checked between them); each datagram
        is checked (source, then size ... range as docs/protocol.md section 4, then the replay
        guard) and refused ones are counted by reason, never raised.  A challenge to this
        opening's hello is answered at once, a refusal recorded (:attr:`refusal`).
        """
        if self._sock.fileno() < 0:
            raise RigError(f"the link to {self.rig.url} is closed")
        deadline_ns = time.monotonic_ns() + max(0, round(timeout_s * _NS))
        self._passed_over.clear()
        while True:
            frame = self._drain()
            remaining_ns = deadline_ns - time.monotonic_ns()
            if frame is not None or remaining_ns <= 0:
                return frame
            select.select((self._sock,), (), (), remaining_ns / _NS)

    def _drain(self) -> Frame | None:
        newest = None
        for _ in range(_MAX_BATCH):
            try:
                n, sender = self._sock.recvfrom_into(self._buffer)
            except BlockingIOError:
                break
            except OSError:  # an ICMP error some platforms report on UDP: not a datagram
                continue
            arrival_ns = time.monotonic_ns()
            verdict = check_source(sender, self.rig) or decode(
                self._view[:n], HOST_READS, self._handshake.key_for)
            if isinstance(verdict, Frame):
                frame, verdict = verdict, self._guard.check(verdict.sequence, verdict.clock_ns)
            elif isinstance(verdict, Challenge):
                verdict = self._answer(verdict)
            elif isinstance(verdict, Refuse):
                verdict = self._handshake.refused(verdict)
                self._refusals += verdict is None
            if isinstance(verdict, Reject):
                self._dropped[verdict.reason] += 1
                self._last_drop = verdict
                continue
            if verdict is None:
                continue
            self._handshake.confirm()
            self._received += 1
            self._gaps += verdict.gap > 0
            self._missing += verdict.gap
            if newest is not None:
                self._superseded += 1
                self._passed_over.append(newest)
            newest, self._arrival_ns = frame, arrival_ns
        return newest

    def _answer(self, challenge: Challenge) -> Reject | None:
        """Answer ``challenge``; its session's frames are taken from now on (section 5.3)."""
        answer = self._handshake.answer(challenge, self._next_clock_ns())
        if isinstance(answer, Reject):
            return answer
        self._guard.resync()
        self._sequence = 1
        self._challenges += 1
        try:
            self._sock.sendto(answer, self.rig.sockaddr)
        except OSError:
            self._send_errors += 1
        return None

    def send_command(self, frame_sequence: int, dac_code: int,
                     bits: CommandBits = CommandBits(0)) -> Command | None:
        """Send the command answering frame ``frame_sequence``; None if the OS refused it.

        Raises
        ------
        MessageRangeError
            If ``dac_code`` or ``bits`` is out of range.
        """
        command = self._send(frame_sequence, dac_code, CommandBits(bits))
        self._sent += command is not None
        return command

    def send_hello(self) -> bool:
        """Say hello (section 5.1) with this opening's nonce; False if the OS refused it.

        Counted in ``hellos``.  :meth:`begin_session` first.
        """
        data = self._handshake.hello(self._next_clock_ns())
        try:
            self._sock.sendto(data, self.rig.sockaddr)
        except OSError:
            self._send_errors += 1
            return False
        self._hellos += 1
        return True

    def send_keepalive(self, frame_sequence: int) -> Command | None:
        """Keep the session live without acting (observe mode, section 5.5): a command with DAC
        code 0 and no bits answering ``frame_sequence``.  Counted in ``keepalives``."""
        command = self._send(frame_sequence, 0, CommandBits(0))
        self._keepalives += command is not None
        return command

    def _next_clock_ns(self) -> int:
        """The host's monotonic clock, made strictly increasing over the link's datagrams."""
        self._command_clock_ns = max(time.monotonic_ns(), self._command_clock_ns + 1)
        return self._command_clock_ns

    def _send(self, frame_sequence: int, dac_code: int, bits: CommandBits) -> Command | None:
        session = self._handshake.session
        if session is None:
            raise RigError(f"no session with {self.rig.url}: a command needs an answered "
                           "challenge (begin_session, send_hello, receive)")
        command = Command(self._sequence, self._next_clock_ns(), frame_sequence, dac_code, bits,
                          session=session)
        data = encode(command, self._handshake.keys.host_to_rig)
        self._sequence = (self._sequence + 1) % 2**32
        try:
            self._sock.sendto(data, self.rig.sockaddr)
        except OSError:
            self._send_errors += 1
            return None
        return command

    def close(self) -> None:
        """Close the socket (idempotent)."""
        self._sock.close()

    def __enter__(self) -> RigLink:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


def bound_socket(bind: Endpoint) -> socket.socket:
    """A non-blocking UDP socket bound to ``bind``, its receive buffer asked to be
    :data:`RECEIVE_BUFFER_BYTES` (both ends of the link use one).

    Raises
    ------
    ProtocolConfigError
        If the bind fails (naming ``--bind`` and the endpoint).
    """
    family = socket.AF_INET if bind.address.version == 4 else socket.AF_INET6
    sock = socket.socket(family, socket.SOCK_DGRAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
        sock.bind(bind.sockaddr)
        sock.setblocking(False)
    except OSError as exc:
        sock.close()
        raise ProtocolConfigError(f"--bind {bind.url}: cannot bind ({exc.strerror})") from None
    return sock
