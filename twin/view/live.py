"""The live meshcat view beside a running loop: the solid body, the rig as a ghost, the timeline.

:class:`LiveView` takes frames from the 2 ms loop without blocking it: :meth:`LiveView.push`
only stores the newest frames, a worker thread sends at most
:data:`~twin.view.MAX_RATE_HZ` a second, each as one ``twin_frame`` command (the
page keeps the recent past for its slider, :mod:`twin.view.timeline`), through a meshcat server
on 127.0.0.1 only (:mod:`twin.view.server`).
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import replace

from twin.view import MAX_RATE_HZ
from twin.view.meshcat_view import build_body, build_static_scene, check_rate
from twin.view.scene import RIG, TWIN, LinkageFrame, SceneLayout
from twin.view.server import REPLY_TIMEOUT_S, MeshcatServer, TimelineCommand
from twin.view.timeline import GHOST_LABEL, Legend, Marker, body_nodes, frame_payload

_LOG = logging.getLogger(__name__)


class LiveView:
    """The live meshcat view of a running loop: the solid body (the twin or a simulated plant),
    the rig as a ghost when there is one, the timeline under them.

    Starts a :class:`~twin.view.server.MeshcatServer` on loopback, draws the static scene and
    prints the viewer's URL on stderr.  :meth:`push` only stores the newest frames; a worker
    thread sends them, starting sends at least 1 / ``max_rate_hz`` apart, each frame one
    command (the page keeps the recent past for its slider, :mod:`twin.view.timeline`).  The
    thread and the server stop on every exit path of the ``with`` block.  When drawing fails
    (the server gone) the thread stops and keeps the exception in :attr:`failure`; :meth:`push`
    goes on working.

    Parameters
    ----------
    layout : SceneLayout
        Framing and sizes, from :func:`twin.view.scene.layout_for`.
    legend : Legend, optional
        What the page says is drawn (default: the twin, no colour bar); its ghost line appears
        when a rig frame is drawn.
    max_rate_hz : float
        Upper bound on draws per second, at most :data:`MAX_RATE_HZ`.
    reply_timeout_s : float
        How long a draw command may wait for the server before the view gives up (s).
    """

    def __init__(self, layout: SceneLayout, *, legend: Legend | None = None,
                 max_rate_hz: float = MAX_RATE_HZ, reply_timeout_s: float = REPLY_TIMEOUT_S
                 ) -> None:
        self._layout = layout
        self._legend = legend if legend is not None else Legend(layout.magnification)
        self._markers: list[Marker] = []
        self._period_s = 1.0 / check_rate("max_rate_hz", max_rate_hz)
        self._join_timeout_s = 2.0 * reply_timeout_s
        self._lock = threading.Lock()
        self._fresh = threading.Event()
        self._closing = threading.Event()
        self._drawn = threading.Condition()
        self._pending: tuple[Callable[[], tuple], int] | None = None
        self._seq = self._drawn_seq = self.n_draws = 0
        self._built: dict[str, tuple[int, ...]] = {}
        self._nodes: dict[str, dict] = {}
        self.failure: BaseException | None = None
        self._server = MeshcatServer(reply_timeout_s=reply_timeout_s)
        try:
            self._vis = self._server.visualizer()
            build_static_scene(self._vis, layout)
            self._thread = threading.Thread(target=self._run, name="meshcat-live", daemon=True)
            self._thread.start()
        except BaseException:
            self._server.close()
            raise
        print(f"meshcat live view: {self.url}", file=sys.stderr)

    @property
    def url(self) -> str:
        """The viewer page, http://127.0.0.1:PORT/static/."""
        return self._server.web_url

    @property
    def server_pid(self) -> int:
        """Process id of the meshcat server."""
        return self._server.pid

    @property
    def thread(self) -> threading.Thread:
        """The drawing thread."""
        return self._thread

    def push(self, twin: LinkageFrame, rig: LinkageFrame | None = None) -> None:
        """Offer the newest twin frame (and rig frame); returns at once, never draws."""
        self.offer(lambda: (twin, rig))

    def offer(self, make: Callable[[], tuple[LinkageFrame, LinkageFrame | None]]) -> None:
        """Offer the newest frames unbuilt: ``make()`` returns (twin, rig) and is called on
        the drawing thread, only if these are still the newest when it draws (so it must read
        only data that no longer changes); returns at once."""
        with self._lock:
            self._seq += 1
            self._pending = (make, self._seq)
        self._fresh.set()

    def mark(self, marker: Marker) -> None:
        """An event for the timeline (sent with the next frame); returns at once."""
        with self._lock:
            self._markers.append(marker)

    def flush(self, timeout_s: float = 5.0) -> bool:
        """Wait until what was pushed so far is drawn; False on timeout or drawing failure."""
        with self._lock:
            target = self._seq
        with self._drawn:
            self._drawn.wait_for(lambda: self._drawn_seq >= target or self.failure is not None
                                 or not self._thread.is_alive(), timeout_s)
            return self._drawn_seq >= target

    def _run(self) -> None:
        next_draw_s = time.perf_counter()
        try:
            while True:
                self._fresh.wait()
                delay = next_draw_s - time.perf_counter()
                if self._closing.is_set() or (delay > 0 and self._closing.wait(delay)):
                    return
                with self._lock:
                    make, seq = self._pending
                    markers, self._markers = self._markers, []
                    self._fresh.clear()
                next_draw_s = time.perf_counter() + self._period_s
                self._draw(*make())
                for marker in markers:
                    self._vis.window.send(TimelineCommand("twin_event", event=marker.as_json()))
                with self._drawn:
                    self.n_draws += 1
                    self._drawn_seq = seq
                    self._drawn.notify_all()
        except Exception as exc:  # the view dies, the loop it watches goes on
            self.failure = exc
            _LOG.warning("meshcat live view stopped drawing: %s", exc)
            with self._drawn:
                self._drawn.notify_all()

    def _draw(self, twin: LinkageFrame, rig: LinkageFrame | None) -> None:
        """(Re)build a body when its points per link change (and tell the page its nodes and
        legend), then send the frame."""
        rebuilt = False
        for body, frame in ((TWIN, twin), (RIG, rig)):
            if frame is not None and self._built.get(body) != frame.n_points:
                build_body(self._vis, self._layout, body, frame.n_points)
                self._built[body] = frame.n_points
                self._nodes[body] = body_nodes(frame, self._layout, body)
                rebuilt = True
        if rebuilt:
            legend = replace(self._legend, ghost=GHOST_LABEL if RIG in self._built else None)
            self._vis.window.send(TimelineCommand("twin_bodies", bodies=self._nodes,
                                                  legend=legend.as_json()))
        self._vis.window.send(TimelineCommand("twin_frame",
                                              frame=frame_payload(twin, rig, self._layout)))

    def close(self) -> None:
        """Stop the drawing thread, then the server (idempotent)."""
        self._closing.set()
        self._fresh.set()
        self._thread.join(timeout=self._join_timeout_s)
        self._server.close()

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()
