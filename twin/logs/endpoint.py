"""Where the live Foxglove server listens: a loopback ``HOST:PORT``, checked and claimed.

Apart from :mod:`twin.logs.sinks` (which imports Foxglove's SDK) so that a command's parser
can check ``--foxglove`` without loading the SDK.  Loopback only: the Foxglove protocol has no
authentication, and a rig's data must not leave the machine unasked.
"""

from __future__ import annotations

import ipaddress
import socket
from dataclasses import dataclass

from model_builder.errors import ArgumentError

DEFAULT_HOST, DEFAULT_PORT = "127.0.0.1", 8765


@dataclass(frozen=True)
class Endpoint:
    """Where the live server listens: a loopback address and a TCP port (0: any free one)."""

    host: str = DEFAULT_HOST
    port: int = DEFAULT_PORT

    @property
    def url(self) -> str:
        """The address to give the Foxglove app (Open connection -> Foxglove WebSocket)."""
        return f"ws://{self.host}:{self.port}"


def parse_endpoint(text: str | None, argument: str = "--foxglove") -> Endpoint:
    """``HOST:PORT`` (or ``PORT``, or None for the default 127.0.0.1:8765) as an Endpoint.

    Raises
    ------
    ArgumentError
        Not ``HOST:PORT``, a port outside 0-65535, or a host outside 127.0.0.0/8 (or ``::1``):
        the stream is not authenticated, so it is served to this machine only.
    """
    if text is None:
        return Endpoint()
    host, sep, port_text = text.rpartition(":")
    if not sep:
        host, port_text = DEFAULT_HOST, text
    host = host.strip("[]") or DEFAULT_HOST
    if host == "localhost":
        host = DEFAULT_HOST
    try:
        port = int(port_text)
    except ValueError:
        raise ArgumentError(argument, f"expected HOST:PORT, e.g. 127.0.0.1:8765, got {text!r}"
                            ) from None
    if not 0 <= port <= 65535:
        raise ArgumentError(argument, f"expected a port in 0-65535, got {port}")
    try:
        loopback = ipaddress.ip_address(host).is_loopback
    except ValueError:
        loopback = False
    if not loopback:
        raise ArgumentError(argument, f"expected a loopback address (127.0.0.0/8 or ::1), got "
                                      f"{host!r}: the live stream has no authentication, so it "
                                      f"is served to this machine only")
    return Endpoint(host, port)


def claim(endpoint: Endpoint, argument: str = "--foxglove") -> Endpoint:
    """The endpoint with a free port chosen if it asked for port 0, checked to be free.

    The server itself binds later (in the process that logs); a port found free here is taken
    by it within a second, so the race with another program is only theoretical on a bench.

    Raises
    ------
    ArgumentError
        The port is in use.
    """
    family = socket.AF_INET6 if ":" in endpoint.host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as probe:
        try:
            probe.bind((endpoint.host, endpoint.port))
        except OSError as exc:
            raise ArgumentError(argument, f"{endpoint.host}:{endpoint.port} is not free "
                                          f"({exc.strerror}): another twin or bridge is "
                                          f"serving there; give another port, or 0 for any "
                                          f"free one") from None
        return Endpoint(endpoint.host, probe.getsockname()[1])
