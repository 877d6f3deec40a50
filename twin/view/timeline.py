"""The timeline page of the meshcat view: what its player is given, and the page around meshcat.

Both the exported replay (a self-contained HTML file) and the live view's page carry the same
player (``assets/timeline.js``) under the scene: play / pause, a slider with the time in s,
speed x0.1 / x0.25 / x1, loop (on by default in a replay), event markers on the slider that
jump to the event, and a legend that says only what is drawn -- the solid body, the rig's
ghost when there is one, and, when the twin is coloured by the residual, a colour bar with its
units.  The page sets its own background before meshcat's first render, so no blue sky shows
while the scene loads.

The player applies frames; it computes nothing.  A frame (:func:`frame_payload`) holds, per
body, the pose of every scene node from :func:`twin.view.scene.body_poses` -- the same pure
function the scene is built on -- and the twin's colour from
:func:`twin.view.scene.residual_rgb`.  A replay embeds its frames; the live view sends each as a
``twin_frame`` command through the meshcat server (:mod:`twin.view.server`), which keeps the
newest :data:`RECENT_S` seconds for a page that connects late.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from importlib import resources
from typing import Any

from twin.view.scene import (ALARM_RGB, BACKGROUND_RGB, NORMAL_RGB, RIG, TWIN, WARNING_RGB,
                            LinkageFrame, SceneLayout, body_poses, residual_rgb)

RECENT_S = 30.0
"""Seconds of the live view's past that its page (and the server, for a late page) keeps."""
BAR_PX = 58
"""Height of the timeline bar under the scene (CSS pixels)."""
TWIN_LABEL = "twin (ERLS observer, its deformed links)"
PLANT_LABEL = "plant (ERLS simulation, its deformed links)"
GHOST_LABEL = "rig (rigid, at its measured crank angle)"
VIEWER_ROOT = "meshcat"
_VIEWER_LINE = 'var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));'
_PANE = '<div id="meshcat-pane">'


@dataclass(frozen=True)
class Marker:
    """An event on the timeline: run time (s) and what it was."""

    t_s: float
    label: str

    def as_json(self) -> dict[str, Any]:
        return {"t": round(float(self.t_s), 6), "label": self.label}


@dataclass(frozen=True)
class Legend:
    """What the page says is drawn: the magnification, the solid body, the ghost (None: no rig
    drawn), and whether the solid is coloured by the residual (a colour bar)."""

    magnification: float
    solid: str = TWIN_LABEL
    ghost: str | None = None
    colour_bar: bool = False

    def as_json(self) -> dict[str, Any]:
        return {"magnification": f"{self.magnification:g}", "solid": self.solid,
                "ghost": self.ghost, "colour_bar": self.colour_bar}


def body_nodes(frame: LinkageFrame, layout: SceneLayout, body: str) -> dict[str, Any]:
    """The viewer's paths of a body's nodes in the order of :func:`frame_payload` (meshcat-python
    puts the scene under ``meshcat/``), and how many of them (the tubes, first) take the
    residual colour."""
    paths = [f"{VIEWER_ROOT}/{node.path}" for node in body_poses(frame, layout, body)]
    return {"paths": paths, "coloured": sum(k - 1 for k in frame.n_points)}


def _poses(frame: LinkageFrame, layout: SceneLayout, body: str) -> list[float]:
    """x, y (m), angle (rad), stretch of every node, rounded to what a screen can show."""
    out: list[float] = []
    for node in body_poses(frame, layout, body):
        x, y, _ = node.position_m
        out += [round(x, 6), round(y, 6), round(node.angle_rad, 5), round(node.stretch, 5)]
    return out


def frame_payload(twin: LinkageFrame, rig: LinkageFrame | None, layout: SceneLayout
                  ) -> dict[str, Any]:
    """One frame for the player: its time (s), the twin's colour and every node's pose."""
    bodies = {TWIN: _poses(twin, layout, TWIN)}
    if rig is not None:
        bodies[RIG] = _poses(rig, layout, RIG)
    return {"t": round(float(twin.t_s), 6),
            "rgb": [round(c, 4) for c in residual_rgb(twin.residual)], "bodies": bodies}


def _asset(name: str) -> str:
    return resources.files("twin.view").joinpath("assets", name).read_text(encoding="utf-8")


def _rgb(rgb) -> str:
    return "rgb({}, {}, {})".format(*(int(round(255 * c)) for c in rgb))


def _style() -> str:
    """The stylesheet, with the scene's own colours."""
    colours = (f":root {{ --twin-bg: {_rgb(BACKGROUND_RGB)}; --twin-bar: {BAR_PX}px; }}\n"
               f"#twin-colourbar .twin-ramp {{ background: linear-gradient(to right, "
               f"{_rgb(NORMAL_RGB)}, {_rgb(WARNING_RGB)} 50%, {_rgb(ALARM_RGB)}); }}\n")
    return f"<style>\n{_asset('timeline.css')}{colours}</style>\n"


def _script_json(value: Any) -> str:
    """JSON that is safe inside a <script> element."""
    return json.dumps(value, separators=(",", ":")).replace("</", "<\\/")


def with_timeline(page: str, config: dict[str, Any]) -> str:
    """A meshcat page (its static HTML, or its index page) with the timeline under the scene.

    ``config`` is the player's: ``mode`` (``"replay"`` or ``"live"``) and, for a replay,
    ``bodies``, ``legend``, ``frames`` and ``events``; the background is added here.

    Raises
    ------
    ValueError
        The page is not the meshcat page this was written against (its viewer line or pane
        is missing).
    """
    if page.count(_VIEWER_LINE) != 1 or page.count(_PANE) != 1:
        raise ValueError("not a meshcat 0.3 page: its viewer line or pane is missing")
    config = {**config, "background": list(BACKGROUND_RGB)}
    head = (f"{_style()}{_asset('timeline.html')}"
            f'<script id="twin-timeline-config" type="application/json">'
            f"{_script_json(config)}</script>\n<script>\n{_asset('timeline.js')}</script>\n")
    page = page.replace(_PANE, head + _PANE)
    return page.replace(_VIEWER_LINE, _VIEWER_LINE + "\nTwinTimeline.install(viewer);")
