"""A run as a self-contained HTML replay of the meshcat view (three.js inlined, no network).

:func:`export_html` writes the page the meshcat server renders for the static scene and the
bodies (:mod:`twin.view.meshcat_view`), with the run's frames, decimated to at most
:data:`~twin.view.MAX_RATE_HZ` a second, embedded for the timeline's player
(:mod:`twin.view.timeline`); its server runs on 127.0.0.1 only (:mod:`twin.view.server`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

from model_builder.errors import ArgumentError
from twin.view import MAX_RATE_HZ
from twin.view.meshcat_view import build_body, build_static_scene, check_rate
from twin.view.scene import RIG, TWIN, LinkageFrame, SceneLayout, decimate
from twin.view.server import MeshcatServer
from twin.view.timeline import GHOST_LABEL, Legend, Marker, body_nodes, frame_payload, with_timeline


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
    fps = check_rate("fps", fps)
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
