"""Where the rig link may go and with which key: ``udp://IP:PORT`` endpoints, the loopback-or-key
policy, the peer check, and the shared key from a 0600 regular file.

docs/protocol.md, section 6.  Everything here runs at configuration time, before any socket
exists (:func:`check_endpoint`), or on one received address (:func:`check_source`).  No DNS
lookup is ever made.
"""

from __future__ import annotations

import errno
import hashlib
import ipaddress
import os
import re
import stat
from dataclasses import dataclass
from pathlib import Path
from typing import Literal
from urllib.parse import urlsplit

from hil.protocol import ProtocolError, Reject
from hil.session_keys import KEY_BYTES, hkdf_sha256

class ProtocolConfigError(ProtocolError, ValueError):
    """A bad endpoint, key file or endpoint policy, found at configuration time (an input error:
    also a ``ValueError``)."""


# --- keys ----------------------------------------------------------------------------------------

class AuthKey:
    """The 32-byte key shared by host and rig.  Its ``repr`` shows a fingerprint, never the
    secret.

    It never authenticates a datagram itself: the handshake's and each session's MAC keys are
    derived from it (:meth:`derive`, :mod:`hil.session_keys`; docs/protocol.md, section 5.2).
    """

    __slots__ = ("_secret",)

    def __init__(self, secret: bytes) -> None:
        if not isinstance(secret, bytes) or len(secret) != KEY_BYTES:
            raise ValueError(f"expected a key of {KEY_BYTES} bytes")
        self._secret = secret

    @property
    def fingerprint(self) -> str:
        """16 hex digits of SHA-256 over a fixed prefix and the key, to compare two ends."""
        return hashlib.sha256(b"fourbar-rig key fingerprint\0" + self._secret).hexdigest()[:16]

    def derive(self, salt: bytes, info: bytes, length: int) -> bytes:
        """HKDF-SHA256 (RFC 5869) of this key with ``salt`` and ``info``: ``length`` bytes."""
        return hkdf_sha256(salt, self._secret, info, length)

    def __repr__(self) -> str:
        return f"AuthKey(fingerprint={self.fingerprint})"

    __str__ = __repr__


def load_key(path: str | Path, *, argument: str = "--key-file") -> AuthKey:
    """Read a key file: exactly 32 raw bytes, or 64 hex digits (surrounding whitespace ignored).

    Only a regular file is read: a FIFO, a device, a socket or a directory is refused at once,
    without waiting on it (docs/protocol.md, section 6).

    Raises
    ------
    ProtocolConfigError
        Naming ``argument`` and the path: unreadable, not a regular file, accessible by group or
        others (mode & 0o077, refused like ssh does), or not a key.  The content is never shown.
    """
    path = Path(path)
    where = f"{argument} {path}"
    try:
        # O_NONBLOCK: opening a FIFO for reading would otherwise wait for a writer, deaf to
        # every signal (the open is retried after each handler); a socket cannot be opened.
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY | os.O_CLOEXEC)
    except OSError as exc:
        if exc.errno == errno.ENXIO:
            raise ProtocolConfigError(f"{where}: expected a regular file, got a socket or a "
                                      "device without a driver") from None
        raise ProtocolConfigError(f"{where}: cannot read the key file ({exc.strerror})") from None
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise ProtocolConfigError(f"{where}: expected a regular file, got {_file_kind(mode)}")
        if mode & 0o077:
            raise ProtocolConfigError(
                f"{where}: permissions {stat.S_IMODE(mode):04o} are too open: a key file must"
                f" not be accessible by group or others (run: chmod 600 {path})")
        os.set_blocking(fd, True)
        with os.fdopen(fd, "rb") as file:        # the file object owns the descriptor now
            fd = -1
            raw = file.read(4 * KEY_BYTES)
    except OSError as exc:
        raise ProtocolConfigError(f"{where}: cannot read the key file ({exc.strerror})") from None
    finally:
        if fd >= 0:
            os.close(fd)
    if len(raw) == KEY_BYTES:
        return AuthKey(raw)
    text = raw.strip()
    if re.fullmatch(rb"[0-9a-fA-F]{%d}" % (2 * KEY_BYTES), text):
        return AuthKey(bytes.fromhex(text.decode("ascii")))
    raise ProtocolConfigError(f"{where}: expected {KEY_BYTES} raw bytes or {2 * KEY_BYTES}"
                              f" hexadecimal characters, got {len(raw)} bytes of something else")


def _file_kind(mode: int) -> str:
    """What a non-regular file is, for a message."""
    for test, kind in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return kind
    return "a special file"


# --- endpoints -----------------------------------------------------------------------------------

IPAddress = ipaddress.IPv4Address | ipaddress.IPv6Address


@dataclass(frozen=True)
class Endpoint:
    """A UDP endpoint from ``udp://HOST:PORT``: ``url`` as given, the IP ``address``, ``port``."""

    url: str
    address: IPAddress
    port: int

    @property
    def is_loopback(self) -> bool:
        """Whether the address is IPv4 or IPv6 loopback (127.0.0.0/8, IPv4-mapped or not)."""
        return _plain(self.address).is_loopback

    @property
    def sockaddr(self) -> tuple[str, int]:
        """(host, port) for the socket calls."""
        return str(self.address), self.port


def _plain(address: IPAddress) -> IPAddress:
    mapped = getattr(address, "ipv4_mapped", None)
    return mapped if mapped is not None else address


def parse_rig_url(url: str, *, argument: str = "--rig") -> Endpoint:
    """Parse ``udp://HOST:PORT``; HOST is an IP literal ([...] for IPv6) or ``localhost``.

    No DNS lookup is ever made: other host names are refused.

    Raises
    ------
    ProtocolConfigError
        Naming ``argument`` and ``url``.
    """
    where = f"{argument} {url}"
    form = "expected udp://HOST:PORT with HOST an IP address"
    if not isinstance(url, str) or not url.isprintable() or " " in url:
        raise ProtocolConfigError(f"{argument} {url!r}: {form}")
    try:
        parts = urlsplit(url)
        port = parts.port
    except ValueError as exc:
        raise ProtocolConfigError(f"{where}: {form} ({exc})") from None
    if parts.scheme != "udp":
        raise ProtocolConfigError(f"{where}: {form}, got scheme {parts.scheme or 'none'!r}")
    if parts.username or parts.password or parts.path or parts.query or parts.fragment:
        raise ProtocolConfigError(f"{where}: {form} and nothing else")
    host = parts.hostname
    if not host or port is None:
        raise ProtocolConfigError(f"{where}: {form}, got no {'host' if not host else 'port'}")
    if host == "localhost":
        return Endpoint(url, ipaddress.IPv4Address("127.0.0.1"), port)
    try:
        address = ipaddress.ip_address(host)
    except ValueError:
        raise ProtocolConfigError(f"{where}: {host!r} is not an IP address; give an IP address"
                                  " (e.g. 127.0.0.1): host names are not looked up") from None
    return Endpoint(url, address, port)


def check_endpoint(endpoint: Endpoint, key: AuthKey | None, *,
                   purpose: Literal["bind", "send"], argument: str = "--rig",
                   key_argument: str = "--key-file") -> None:
    """Refuse, before any socket exists, what the link must not do.

    Unauthenticated datagrams stay on loopback: binding to or sending to any other address needs
    a key.  Sending needs a port and a specified address.

    Raises
    ------
    ProtocolConfigError
        Naming ``argument`` and the endpoint, and ``key_argument`` when a key is missing.
    """
    if purpose not in ("bind", "send"):
        raise ValueError(f"purpose must be 'bind' or 'send', got {purpose!r}")
    where = f"{argument} {endpoint.url}"
    if purpose == "send" and endpoint.port == 0:
        raise ProtocolConfigError(f"{where}: cannot send to port 0; give the peer's port")
    if purpose == "send" and endpoint.address.is_unspecified:
        raise ProtocolConfigError(f"{where}: cannot send to the unspecified address "
                                  f"{endpoint.address}; give the peer's IP address")
    if key is None and not endpoint.is_loopback:
        verb = "binding to" if purpose == "bind" else "sending to"
        raise ProtocolConfigError(
            f"{where}: {endpoint.address} is not a loopback address; "
            f"{verb} it needs authenticated datagrams: needs {key_argument}")


def check_source(sender: tuple, peer: Endpoint) -> Reject | None:
    """A ``source`` reject when ``sender`` (a ``recvfrom`` address) is not ``peer``, else None."""
    try:
        address = _plain(ipaddress.ip_address(sender[0]))
        port = sender[1]
    except (ValueError, TypeError, IndexError):
        address, port = None, None
    if address == _plain(peer.address) and port == peer.port:
        return None
    return Reject("source", f"from {sender!r}, expected {peer.sockaddr}")
