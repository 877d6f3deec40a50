"""The host's end of the rig wire: :class:`RigLink`, one checked UDP socket talking to one rig.

docs/protocol.md, section 8.  Frames in (every datagram checked: the source, the decoder of
section 4, the replay guard of section 5; refusals counted by reason, never raised), commands
out, numbered from 0 and stamped with the host's monotonic clock.  A rig that learns its host
from the commands it receives (the emulator) is told where the host is by a *hello*
(:meth:`RigLink.send_hello`, section 7.1).  One thread uses a link.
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
from hil.protocol import (MAX_DATAGRAM_BYTES, REJECT_REASONS, Command, CommandBits, Frame,
                          Reject, decode_frame, encode_command)
from hil.replay import ReplayGuard

COMMAND_DEADLINE_S = 1e-3
"""How long after t_k the rig waits for the command of frame k; later ones are late (s)."""
HELLO_INTERVAL_S = 0.1
"""While waiting for a rig's first frame, the host says hello this often (s)."""
TICK_S = 2e-3
"""The rig's tick T (s): one frame, one command; a frame's clock moves T per sequence number."""

_RECEIVE_BUFFER_BYTES = 1 << 20  # ~ 1000 queued datagrams; the kernel may grant less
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
        Hello commands handed to the OS (:meth:`RigLink.send_hello`).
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
        Authenticate both directions (HMAC-SHA256); needed for any non-loopback address.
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
    is counted as ``source`` instead of being dropped unseen by the kernel.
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
        family = socket.AF_INET if self.rig.address.version == 4 else socket.AF_INET6
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _RECEIVE_BUFFER_BYTES)
            self._sock.bind(self.bind.sockaddr)
            self._sock.setblocking(False)
        except OSError as exc:
            self._sock.close()
            raise ProtocolConfigError(f"--bind {self.bind.url}: cannot bind ({exc.strerror})"
                                      ) from None
        self._buffer = bytearray(MAX_DATAGRAM_BYTES + 1)  # one more: a longer one is seen
        self._view = memoryview(self._buffer)
        self._guard = ReplayGuard(period_ns=round(tick_s * _NS))
        self._dropped = Counter(dict.fromkeys(REJECT_REASONS, 0))
        self._last_drop: Reject | None = None
        self._received = self._superseded = self._gaps = self._missing = 0
        self._passed_over: list[Frame] = []
        self._sent = self._send_errors = self._hellos = 0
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
                            self._hellos)

    @property
    def passed_over(self) -> tuple[Frame, ...]:
        """The valid frames the last :meth:`receive` read before the one it returned, oldest
        first: superseded for a control loop, still the rig's measurements."""
        return tuple(self._passed_over)

    def resync(self) -> None:
        """Take the next valid frame as the start of the rig's stream (a rig restart expected)."""
        self._guard.resync()

    def receive(self, timeout_s: float = 0.0) -> Frame | None:
        """The newest valid frame, waiting up to ``timeout_s`` (s) for one; None if none came.

        Everything queued is read (in batches, the deadline checked between them); each datagram
        is checked (source, then size ... range as docs/protocol.md section 4, then the replay
        guard) and refused ones are counted by reason, never raised.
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
            verdict = check_source(sender, self.rig) or decode_frame(self._view[:n], self.key)
            if isinstance(verdict, Frame):
                frame, verdict = verdict, self._guard.check(verdict.sequence, verdict.clock_ns)
            if isinstance(verdict, Reject):
                self._dropped[verdict.reason] += 1
                self._last_drop = verdict
                continue
            self._received += 1
            self._gaps += verdict.gap > 0
            self._missing += verdict.gap
            if newest is not None:
                self._superseded += 1
                self._passed_over.append(newest)
            newest, self._arrival_ns = frame, arrival_ns
        return newest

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

    def send_hello(self) -> Command | None:
        """Say hello: a command answering frame 0 with DAC code 0 and no bits (section 7.1).

        A rig that sends its frames to the host of the last valid command it received (the
        emulator) takes this host as its peer; any rig applies it as a zero-torque command
        that changes nothing on a disabled drive.  Counted in ``hellos``, not in ``sent``.
        None if the OS refused it.
        """
        command = self._send(0, 0, CommandBits(0))
        self._hellos += command is not None
        return command

    def _send(self, frame_sequence: int, dac_code: int, bits: CommandBits) -> Command | None:
        self._command_clock_ns = max(time.monotonic_ns(), self._command_clock_ns + 1)
        command = Command(self._sequence, self._command_clock_ns, frame_sequence, dac_code, bits)
        data = encode_command(command, self.key)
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
