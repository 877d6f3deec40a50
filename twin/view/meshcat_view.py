"""The bending four-bar drawn with meshcat: the scene, its bodies, their poses and tracks.

The scene (built by :func:`build_static_scene` and :func:`build_body` from the poses of
:mod:`twin.view.scene`): the twin's links as tubes coloured by the residual of an open divergence
event, bearings at B and C, the ground with pivots A and D, the rig as a translucent ghost, a
caption with the deflection magnification, and a camera framing the motion face on.
:func:`draw_body` poses a body at one frame (the live view, :mod:`twin.view.live`);
:func:`add_body_tracks` keys a run's frames into an animation (the HTML replay,
:mod:`twin.view.export`).  Both show at most :data:`MAX_RATE_HZ` frames a second.
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence

import meshcat.geometry as mg
import numpy as np
from meshcat.animation import Animation
from PIL import Image, ImageDraw, ImageFont

from model_builder.errors import ArgumentError
from model_builder.kinematics import LINK_NAMES
from twin.view.scene import (BACKGROUND_RGB, NORMAL_RGB, RIG, ROOT, TWIN, LinkageFrame,
                            NodePose, SceneLayout, body_poses, colour_keys, ghost_matrix,
                            joint_path, root_matrix, segment_path)

MAX_RATE_HZ = 30.0
_GHOST_RGB = (0.25, 0.25, 0.28)
_GHOST_OPACITY = 0.35
_BEARING_RGB = (0.50, 0.52, 0.56)
_GROUND_RGB = (0.30, 0.30, 0.32)
_LABEL_PX_PER_M = 2000.0
_AXIS_Y_TO_Z = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0],
                         [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


def _material(rgb: Sequence[float], opacity: float = 1.0) -> mg.MeshPhongMaterial:
    r, g, b = (int(round(255 * min(max(c, 0.0), 1.0))) for c in rgb)
    return mg.MeshPhongMaterial(color=(r << 16) | (g << 8) | b, opacity=opacity,
                                transparent=opacity < 1.0)


def _translation(x: float, y: float, z: float) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = (x, y, z)
    return m


def _label_png(text: str, height_px: int) -> tuple[bytes, float]:
    """The caption rendered dark on the background colour: PNG bytes and width / height."""
    font = ImageFont.load_default(size=int(height_px * 0.7))
    left, top, right, bottom = font.getbbox(text)
    img = Image.new("RGB", (right - left + height_px, height_px),
                    tuple(int(round(255 * c)) for c in BACKGROUND_RGB))
    ImageDraw.Draw(img).text((height_px // 2 - left, (height_px - (bottom - top)) // 2 - top),
                             text, fill=(20, 20, 20), font=font)
    buf = io.BytesIO()
    img.save(buf, format="PNG")
    return buf.getvalue(), img.width / img.height


def build_static_scene(vis, layout: SceneLayout) -> None:
    """Camera, uniform background, the ground with pivots A and D, and the caption.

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
    height_m = 0.05 * layout.half_height_m
    png, ratio = _label_png(layout.label_text, int(height_m * _LABEL_PX_PER_M))
    width_m = height_m * ratio
    label = vis[f"{ROOT}/label"]
    label.set_object(mg.Box([width_m, height_m, 1e-4]),
                     mg.MeshBasicMaterial(map=mg.ImageTexture(image=mg.PngImage(png))))
    cx, cy = layout.center_m
    label.set_transform(_translation(cx - layout.half_width_m + width_m / 2 + height_m / 2,
                                     cy + layout.half_height_m - height_m, 0.0))


def build_links(vis, layout: SceneLayout, body: str, n_points: Sequence[int],
                rgb: Sequence[float] = NORMAL_RGB) -> None:
    """(Re)create the tubes of a body's links for ``n_points`` per link.

    The twin's tubes take colour ``rgb``; the rig's are the ghost.  Re-creating a tube keeps its
    pose (the pose is on the tube's node, the mesh on its child) and replaces the server's copy,
    where a ``color`` property would pile up for the life of the server.
    """
    mat = _material(_GHOST_RGB, _GHOST_OPACITY) if body == RIG else _material(rgb)
    for name, k in zip(LINK_NAMES, n_points):
        for j in range(k - 1):
            vis[segment_path(body, name, j)].set_object(mg.Cylinder(1.0, layout.tube_radius_m),
                                                        mat)


def build_body(vis, layout: SceneLayout, body: str, n_points: Sequence[int],
               rgb: Sequence[float] = NORMAL_RGB) -> None:
    """All nodes of one body (``TWIN`` or ``RIG``): tubes (:func:`build_links`), bearings.

    Deletes what the body had, so it can be rebuilt when the number of points changes.
    """
    vis[f"{ROOT}/{body}"].delete()
    ghost = body == RIG
    vis[f"{ROOT}/{body}"].set_transform(ghost_matrix(layout) if ghost else np.eye(4))
    build_links(vis, layout, body, n_points, rgb)
    bearing = _material(_GHOST_RGB, _GHOST_OPACITY) if ghost else _material(_BEARING_RGB)
    r = layout.tube_radius_m
    for joint in ("b", "c"):
        housing = vis[f"{joint_path(body, joint)}/housing"]
        housing.set_object(mg.Cylinder(3.0 * r, 2.0 * r), bearing)
        housing.set_transform(_AXIS_Y_TO_Z)


def draw_body(vis, layout: SceneLayout, frame: LinkageFrame, body: str) -> None:
    """Pose every moving node of a body at ``frame``."""
    for node in body_poses(frame, layout, body):
        vis[node.path].set_transform(node.matrix())


def add_body_tracks(anim: Animation, vis, layout: SceneLayout,
                    frames: Sequence[LinkageFrame], body: str) -> None:
    """Key ``frames[n]`` of one body at animation frame n: position / quaternion / scale of
    every moving node and, for the twin, the tubes' colour where :func:`colour_keys` says."""
    for n, frame in enumerate(frames):
        with anim.at_frame(vis, n) as at:
            for node in body_poses(frame, layout, body):
                track = at[node.path]
                track.set_property("position", "vector3", list(node.position_m))
                track.set_property("quaternion", "quaternion", node.quaternion_xyzw())
                track.set_property("scale", "vector3", [1.0, node.stretch, 1.0])
    for n, rgb in colour_keys(frames) if body == TWIN else ():
        with anim.at_frame(vis, n) as at:
            for name, k in zip(LINK_NAMES, frames[n].n_points):
                for j in range(k - 1):
                    at[f"{segment_path(TWIN, name, j)}/<object>"].set_property(
                        "material.color", "color", list(rgb))


def check_rate(name: str, rate_hz: float) -> float:
    """``rate_hz`` as a float, refused outside (0, :data:`MAX_RATE_HZ`] (naming ``name``)."""
    if not 0 < rate_hz <= MAX_RATE_HZ:
        raise ArgumentError(name, f"expected a rate in (0, {MAX_RATE_HZ:g}] Hz, got {rate_hz}")
    return float(rate_hz)
