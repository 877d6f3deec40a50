"""A meshcat server on loopback, in a process of its own, and clients that cannot hang.

meshcat-python 0.3.2 binds its zmq port on the host it is given (127.0.0.1 by default) but its
web port on every interface (tornado's ``listen(port)`` without an address).
:class:`MeshcatServer` runs meshcat's own server class with the web port bound to 127.0.0.1 as
well (``python -m twin.view.server``), stops it on every exit path, and the server stops by itself
when its owner dies (its stdin closes).  The clients speak meshcat's zmq protocol on sockets with
reply timeouts, so a dead server raises :class:`ViewerError` instead of blocking for ever.

The server also serves the timeline's page (:mod:`twin.view.timeline`) at ``/static/`` and
relays the timeline's own commands (:class:`TimelineCommand`): the bodies' nodes and legend
(the latest kept), the frames (the newest :data:`~twin.view.timeline.RECENT_S` seconds kept)
and the events, so that a page opened late still has the recent past to scrub.  meshcat's own
scene tree would keep every property ever set, for the life of the server.
"""

from __future__ import annotations

import collections
import functools
import os
import selectors
import subprocess
import sys
import tempfile
import time
import weakref
from collections.abc import Sequence

import meshcat
import tornado.routing
import tornado.web
import umsgpack
import zmq
from meshcat.servers.zmqserver import VIEWER_ROOT, VIEWER_HTML, ZMQWebSocketBridge

from model_builder.errors import TwinError
from twin.view.timeline import RECENT_S, with_timeline

LOOPBACK = "127.0.0.1"
REPLY_TIMEOUT_S = 5.0


class ViewerError(TwinError):
    """The meshcat server did not start, or stopped answering."""


TIMELINE_COMMANDS = ("twin_bodies", "twin_frame", "twin_event")


class TimelineCommand:
    """A command for the timeline's player, sent like meshcat's own (``window.send``)."""

    def __init__(self, kind: str, **fields) -> None:
        if kind not in TIMELINE_COMMANDS:
            raise ValueError(f"kind: expected one of {TIMELINE_COMMANDS}, got {kind!r}")
        self.kind, self.fields = kind, fields

    def lower(self) -> dict:
        return {"type": self.kind, "path": "", **self.fields}


class _TimelinePage(tornado.web.RequestHandler):
    """meshcat's viewer page with the timeline under the scene, in live mode."""

    def initialize(self, page: str) -> None:
        self.page = page

    def get(self, _index: str | None = None) -> None:
        self.set_header("Content-Type", "text/html; charset=utf-8")
        self.set_header("Cache-Control", "no-store")
        self.write(self.page)


class _LoopbackBridge(ZMQWebSocketBridge):
    """meshcat's zmq <-> websocket server with its web port bound to 127.0.0.1 only, the
    timeline's page, and its commands relayed and kept for pages that connect later."""

    def __init__(self, *args, **kwargs) -> None:
        self.timeline_bodies: bytes | None = None
        self.timeline_frames: collections.deque[tuple[float, bytes]] = collections.deque()
        self.timeline_events: collections.deque[tuple[float, bytes]] = collections.deque()
        super().__init__(*args, **kwargs)

    def make_app(self):
        with open(os.path.join(VIEWER_ROOT, VIEWER_HTML), encoding="utf-8") as f:
            page = with_timeline(f.read(), {"mode": "live", "recent_s": RECENT_S})
        app = super().make_app()
        app.wildcard_router.rules.insert(0, tornado.routing.Rule(
            tornado.routing.PathMatches(r"/static/(index\.html)?"), _TimelinePage,
            {"page": page}))
        app.listen = functools.partial(app.listen, address=LOOPBACK)
        return app

    def handle_zmq(self, frames):
        cmd = frames[0].decode("utf-8")
        if cmd not in TIMELINE_COMMANDS:
            return super().handle_zmq(frames)
        if len(frames) != 3:
            self.zmq_socket.send(b"error: expected 3 frames")
            return
        data = frames[2]
        if cmd == "twin_bodies":
            self.timeline_bodies = data
        else:
            kept = self.timeline_frames if cmd == "twin_frame" else self.timeline_events
            t_s = _timeline_time(cmd, data)
            kept.append((t_s, data))
            newest = self.timeline_frames[-1][0] if self.timeline_frames else t_s
            for queue in (self.timeline_frames, self.timeline_events):
                while queue and queue[0][0] < newest - RECENT_S:
                    queue.popleft()
        self.forward_to_websockets(frames)
        self.zmq_socket.send(b"ok")

    def send_scene(self, websocket) -> None:
        super().send_scene(websocket)
        if self.timeline_bodies is not None:
            websocket.write_message(self.timeline_bodies, binary=True)
        for queue in (self.timeline_frames, self.timeline_events):
            for _, data in queue:
                websocket.write_message(data, binary=True)


def _timeline_time(kind: str, data: bytes) -> float:
    """Run time (s) of a timeline frame or event."""
    message = umsgpack.unpackb(data)
    return float(message["frame" if kind == "twin_frame" else "event"]["t"])


def _serve() -> None:
    """Entry of the server process: announce the two URLs on stdout, then serve until stdin
    closes (the parent closed it or died: no server outlives its owner)."""
    bridge = _LoopbackBridge(host=LOOPBACK)
    print(f"zmq_url={bridge.zmq_url}", flush=True)
    print(f"web_url={bridge.web_url}", flush=True)
    sys.stdout = sys.stderr

    def on_stdin(fd: int, events: int) -> None:
        if not os.read(fd, 4096):
            bridge.ioloop.stop()

    bridge.ioloop.add_handler(sys.stdin.fileno(), on_stdin, bridge.ioloop.READ)
    bridge.run()


class _Window:
    """Client of meshcat's zmq protocol on one REQ socket, with reply timeouts.

    Stands in for ``meshcat.visualizer.ViewerWindow``, which waits for ever on a dead server and
    prints to stdout.
    """

    def __init__(self, context: zmq.Context, zmq_url: str, web_url: str,
                 timeout_ms: int) -> None:
        self.zmq_url, self.web_url = zmq_url, web_url
        self.socket = context.socket(zmq.REQ)
        for option, value in ((zmq.LINGER, 0), (zmq.RCVTIMEO, timeout_ms),
                              (zmq.SNDTIMEO, timeout_ms)):
            self.socket.setsockopt(option, value)
        self.socket.connect(zmq_url)

    def _request(self, frames: list[bytes]) -> bytes:
        try:
            self.socket.send_multipart(frames)
            return self.socket.recv()
        except zmq.Again as exc:
            raise ViewerError(f"the meshcat server at {self.zmq_url} did not answer") from exc

    def send(self, command) -> None:
        data = command.lower()
        reply = self._request([data["type"].encode(), data["path"].encode(),
                               umsgpack.packb(data)])
        if reply != b"ok":
            raise ViewerError(f"the meshcat server refused {data['type']}: {reply!r}")

    def get_scene(self) -> str:
        return self._request([b"get_scene"]).decode("utf-8")


def _stop(proc: subprocess.Popen, windows: list[_Window], context: zmq.Context,
          files: Sequence) -> None:
    """Close the client sockets, stop the server process (TERM, then KILL), close its files."""
    for window in windows:
        window.socket.close(linger=0)
    context.term()
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    for f in files:
        f.close()


class MeshcatServer:
    """A meshcat server process listening on 127.0.0.1 only, and its clients.

    Use as a context manager (or call :meth:`close`); the process is also stopped when the
    object is collected and at interpreter exit.

    Parameters
    ----------
    reply_timeout_s : float
        How long a client waits for the server to acknowledge a command (s).
    start_timeout_s : float
        How long the server may take to announce its URLs (s).
    """

    def __init__(self, reply_timeout_s: float = REPLY_TIMEOUT_S,
                 start_timeout_s: float = 30.0) -> None:
        self._timeout_ms = int(reply_timeout_s * 1000)
        self._stderr = tempfile.TemporaryFile()
        self._proc = subprocess.Popen(
            [sys.executable, "-u", "-m", "twin.view.server"], stdin=subprocess.PIPE,
            stdout=subprocess.PIPE, stderr=self._stderr, start_new_session=True)
        self._context = zmq.Context()
        self._windows: list[_Window] = []
        self._finalizer = weakref.finalize(self, _stop, self._proc, self._windows,
                                           self._context,
                                           (self._proc.stdin, self._proc.stdout, self._stderr))
        try:
            self.zmq_url, self.web_url = self._read_urls(start_timeout_s)
        except BaseException:
            self.close()
            raise

    def _read_urls(self, timeout_s: float) -> tuple[str, str]:
        deadline = time.monotonic() + timeout_s
        fd = self._proc.stdout.fileno()
        text = b""
        with selectors.DefaultSelector() as selector:
            selector.register(fd, selectors.EVENT_READ)
            while text.count(b"\n") < 2:
                remaining = deadline - time.monotonic()
                if remaining <= 0 or not selector.select(remaining):
                    raise ViewerError(f"the meshcat server did not start within {timeout_s} s")
                chunk = os.read(fd, 4096)
                if not chunk:
                    self._stderr.seek(0)
                    tail = self._stderr.read().decode(errors="replace").strip()[-2000:]
                    raise ViewerError(f"the meshcat server exited at start: {tail}")
                text += chunk
        urls = dict(line.split("=", 1) for line in text.decode().splitlines()[:2])
        return urls["zmq_url"], urls["web_url"]

    @property
    def pid(self) -> int:
        """Process id of the server."""
        return self._proc.pid

    def visualizer(self) -> meshcat.Visualizer:
        """A new client (one socket: use it from one thread at a time)."""
        window = _Window(self._context, self.zmq_url, self.web_url, self._timeout_ms)
        self._windows.append(window)
        return meshcat.Visualizer(window=window)

    def close(self) -> None:
        """Stop the server process and close the clients (idempotent)."""
        self._finalizer()

    def __enter__(self) -> MeshcatServer:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()


if __name__ == "__main__":
    _serve()
