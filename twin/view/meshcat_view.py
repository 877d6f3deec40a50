"""The meshcat view of the bending four-bar: live beside a running loop, and as an HTML replay.

The scene (built by :func:`build_static_scene` and :func:`build_body` from the poses of
:mod:`twin.view.scene`): the twin's links as tubes coloured by the residual of an open divergence
event, bearings at B and C, the ground with pivots A and D, the rig as a translucent ghost, and
a camera framing the motion face on.  Under it, on the page, the timeline of
:mod:`twin.view.timeline` (play / pause, time slider, speed, loop, event markers) with the
legend and the colour bar: it moves the nodes, so a replay and the live view draw the same way.

:class:`LiveView` takes frames from the 2 ms loop without blocking it: :meth:`LiveView.push`
only stores the newest frames, a worker thread sends at most :data:`MAX_RATE_HZ` a second, each
as one ``twin_frame`` command (the page keeps the recent past for its slider).
:func:`export_html` writes a self-contained replay of a run (three.js inlined, no network),
decimated to at most :data:`MAX_RATE_HZ` frames a second.  Both run their meshcat server on
127.0.0.1 only (:mod:`twin.view.server`).
"""

from __future__ import annotations

import logging
import math
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path

import meshcat.geometry as mg
import numpy as np

from model_builder.errors import ArgumentError
from model_builder.kinematics import LINK_NAMES
from twin.view.scene import (BACKGROUND_RGB, NORMAL_RGB, RIG, ROOT, TWIN, LinkageFrame,
                            NodePose, SceneLayout, decimate, ghost_matrix, joint_path,
                            root_matrix, segment_path)
from twin.view.server import REPLY_TIMEOUT_S, MeshcatServer, TimelineCommand
from twin.view.timeline import (GHOST_LABEL, Legend, Marker, body_nodes, frame_payload,
                               with_timeline)

MAX_RATE_HZ = 30.0
_GHOST_RGB = (0.25, 0.25, 0.28)
_GHOST_OPACITY = 0.35
_BEARING_RGB = (0.50, 0.52, 0.56)
_GROUND_RGB = (0.30, 0.30, 0.32)
_AXIS_Y_TO_Z = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0],
                         [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
_LOG = logging.getLogger(__name__)


def _material(rgb: Sequence[float], opacity: float = 1.0) -> mg.MeshPhongMaterial:
    r, g, b = (int(round(255 * min(max(c, 0.0), 1.0))) for c in rgb)
    return mg.MeshPhongMaterial(color=(r << 16) | (g << 8) | b, opacity=opacity,
                                transparent=opacity < 1.0)


def _translation(x: float, y: float, z: float) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = (x, y, z)
    return m


def build_static_scene(vis, layout: SceneLayout) -> None:
    """Camera, uniform background, the ground with pivots A and D.

    ``vis`` is a ``meshcat.Visualizer`` (from :meth:`MeshcatServer.visualizer`).
    """
    vis["/Grid"].set_property("visible", False)
    vis["/Axes"].set_property("visible", False)
    vis["/Background"].set_property("top_color", list(BACKGROUND_RGB))
    vis["/Background"].set_property("bottom_color", list(BACKGROUND_RGB))
    camera = vis["/Cameras/default/rotated/<object>"]
    camera.set_property("fov", layout.fov_deg)
    camera.set_property("position", [0.0, 0.0, layout.camera_distance_m])
    vis[ROOT].set_transform(root_matrix(layout))
    r, mid_z = layout.tube_radius_m, -layout.ghost_depth_m / 2.0
    (xa, ya), (xd, yd) = layout.pivot_a_m, layout.pivot_d_m
    ground = _material(_GROUND_RGB)
    bar = NodePose(f"{ROOT}/ground/bar", ((xa + xd) / 2, (ya + yd) / 2, mid_z),
                   math.atan2(ya - yd, xa - xd) - math.pi / 2, math.hypot(xa - xd, ya - yd))
    vis[bar.path].set_object(mg.Cylinder(1.0, 0.6 * r), ground)
    vis[bar.path].set_transform(bar.matrix())
    shaft = 4.0 * r + layout.ghost_depth_m
    for name, (x, y) in (("a", (xa, ya)), ("d", (xd, yd))):
        vis[f"{ROOT}/ground/{name}"].set_object(mg.Cylinder(shaft, 1.8 * r), ground)
        vis[f"{ROOT}/ground/{name}"].set_transform(_translation(x, y, mid_z) @ _AXIS_Y_TO_Z)
        vis[f"{ROOT}/ground/{name}_base"].set_object(mg.Box([8.0 * r, 5.0 * r, shaft]), ground)
        vis[f"{ROOT}/ground/{name}_base"].set_transform(_translation(x, y - 4.0 * r, mid_z))


def build_body(vis, layout: SceneLayout, body: str, n_points: Sequence[int]) -> None:
    """All nodes of one body (``TWIN`` or ``RIG``): a tube per pair of drawn points, bearings.

    Deletes what the body had, so it can be rebuilt when the number of points changes.  The
    twin's tubes start in the normal colour; the page's player colours them by the residual.
    """
    vis[f"{ROOT}/{body}"].delete()
    ghost = body == RIG
    vis[f"{ROOT}/{body}"].set_transform(ghost_matrix(layout) if ghost else np.eye(4))
    tube = _material(_GHOST_RGB, _GHOST_OPACITY) if ghost else _material(NORMAL_RGB)
    for name, k in zip(LINK_NAMES, n_points):
        for j in range(k - 1):
            vis[segment_path(body, name, j)].set_object(mg.Cylinder(1.0, layout.tube_radius_m),
                                                        tube)
    bearing = _material(_GHOST_RGB, _GHOST_OPACITY) if ghost else _material(_BEARING_RGB)
    r = layout.tube_radius_m
    for joint in ("b", "c"):
        housing = vis[f"{joint_path(body, joint)}/housing"]
        housing.set_object(mg.Cylinder(3.0 * r, 2.0 * r), bearing)
        housing.set_transform(_AXIS_Y_TO_Z)


def _check_rate(name: str, rate_hz: float) -> float:
    if not 0 < rate_hz <= MAX_RATE_HZ:
        raise ArgumentError(name, f"expected a rate in (0, {MAX_RATE_HZ:g}] Hz, got {rate_hz}")
    return float(rate_hz)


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
        self._period_s = 1.0 / _check_rate("max_rate_hz", max_rate_hz)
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


def export_html(frames: Sequence[LinkageFrame], path: str | Path, layout: SceneLayout, *,
                rig_frames: Sequence[LinkageFrame] | None = None, fps: float = MAX_RATE_HZ,
                legend: Legend | None = None, markers: Sequence[Marker] = ()) -> Path:
    """Write a self-contained meshcat replay of a run (three.js inlined, no network) with the
    timeline under the scene (:mod:`twin.view.timeline`).

    Parameters
    ----------
    frames : sequence of LinkageFrame
        The solid body, in time order, at any rate, all with the same points per link; shown at
        ``fps`` (:func:`twin.view.scene.decimate`).  The page shows the first frame, then
        plays, in a loop.
    path : str or Path
        The HTML file to write.
    layout : SceneLayout
        Framing and sizes.
    rig_frames : sequence of LinkageFrame, optional
        The rig, one per twin frame, all with the same points per link, drawn as the ghost.
    fps : float
        Replay frame rate (Hz), at most :data:`MAX_RATE_HZ`.
    legend : Legend, optional
        What the page says is drawn (default: the twin, no colour bar); its ghost line is
        there exactly when ``rig_frames`` are.
    markers : sequence of Marker
        Events on the timeline.

    Returns
    -------
    Path
        The file written.
    """
    frames = list(frames)
    fps = _check_rate("fps", fps)
    if not frames or any(f.n_points != frames[0].n_points for f in frames):
        raise ArgumentError("frames", "expected at least one frame, all with the same points "
                                      "per link")
    if rig_frames is not None and (len(rig_frames) != len(frames) or any(
            f.n_points != rig_frames[0].n_points for f in rig_frames)):
        raise ArgumentError("rig_frames", f"expected {len(frames)} frames (one per twin frame), "
                                          f"all with the same points per link")
    keep = decimate([f.t_s for f in frames], fps)
    rig = [rig_frames[i] for i in keep] if rig_frames is not None else [None] * len(keep)
    shown = [frames[i] for i in keep]
    legend = replace(legend if legend is not None else Legend(layout.magnification),
                     ghost=GHOST_LABEL if rig_frames is not None else None)
    bodies = {TWIN: body_nodes(shown[0], layout, TWIN)}
    with MeshcatServer() as server:
        vis = server.visualizer()
        build_static_scene(vis, layout)
        build_body(vis, layout, TWIN, shown[0].n_points)
        if rig_frames is not None:
            build_body(vis, layout, RIG, rig[0].n_points)
            bodies[RIG] = body_nodes(rig[0], layout, RIG)
        html = vis.static_html()
    config = {"mode": "replay", "bodies": bodies, "legend": legend.as_json(),
              "frames": [frame_payload(t, r, layout) for t, r in zip(shown, rig)],
              "events": [m.as_json() for m in markers]}
    out = Path(path)
    out.write_text(with_timeline(html, config), encoding="utf-8")
    return out
