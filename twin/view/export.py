"""A run as a self-contained HTML replay of the meshcat view (three.js inlined, no network).

:func:`export_html` keys the run's frames, decimated to at most
:data:`~twin.view.meshcat_view.MAX_RATE_HZ` a second, into one meshcat animation
(:func:`~twin.view.meshcat_view.add_body_tracks`) and writes the page the server renders, its
server on 127.0.0.1 only (:mod:`twin.view.server`).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from meshcat.animation import Animation
from meshcat.commands import SetAnimation

from model_builder.errors import ArgumentError
from twin.view.meshcat_view import (MAX_RATE_HZ, add_body_tracks, build_body,
                                    build_static_scene, check_rate, draw_body)
from twin.view.scene import RIG, ROOT, TWIN, LinkageFrame, SceneLayout, decimate, residual_rgb
from twin.view.server import MeshcatServer


class _SetAnimationAfterScene(SetAnimation):
    """meshcat's ``set_animation``, filed by the server under a node after the scene.

    The server writes the static HTML in the order of its scene tree and files an animation at
    the root, i.e. before every object: the page then binds the tracks to placeholders, and the
    tracks on a mesh's material (the residual colour) are lost.  The viewer ignores the path.
    """

    def lower(self):
        return {**super().lower(), "path": f"/meshcat/{ROOT}_animation"}



def export_html(frames: Sequence[LinkageFrame], path: str | Path, layout: SceneLayout, *,
                rig_frames: Sequence[LinkageFrame] | None = None,
                fps: float = MAX_RATE_HZ) -> Path:
    """Write a self-contained meshcat replay of a run (three.js inlined, no network).

    Parameters
    ----------
    frames : sequence of LinkageFrame
        The twin, in time order, at any rate, all with the same points per link; shown at
        ``fps`` (:func:`twin.view.scene.decimate`).  The page shows the first frame, then plays.
    path : str or Path
        The HTML file to write.
    layout : SceneLayout
        Framing and sizes.
    rig_frames : sequence of LinkageFrame, optional
        The rig, one per twin frame, all with the same points per link, drawn as the ghost.
    fps : float
        Replay frame rate (Hz), at most :data:`MAX_RATE_HZ`.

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
    bodies = [(TWIN, [frames[i] for i in keep])]
    if rig_frames is not None:
        bodies.append((RIG, [rig_frames[i] for i in keep]))
    with MeshcatServer() as server:
        vis = server.visualizer()
        build_static_scene(vis, layout)
        anim = Animation(default_framerate=fps)
        for body, shown in bodies:
            build_body(vis, layout, body, shown[0].n_points, residual_rgb(shown[0].residual))
            draw_body(vis, layout, shown[0], body)
            add_body_tracks(anim, vis, layout, shown, body)
        vis.window.send(_SetAnimationAfterScene(anim, play=True, repetitions=1))
        html = vis.static_html()
    out = Path(path)
    out.write_text(html, encoding="utf-8")
    return out
