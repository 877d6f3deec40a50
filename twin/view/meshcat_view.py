"""The bending four-bar drawn with meshcat: the scene and its bodies.

The scene (built by :func:`build_static_scene` and :func:`build_body` from the poses of
:mod:`twin.view.scene`): the twin's links as tubes coloured by the residual of an open divergence
event, bearings at B and C, the ground with pivots A and D, the rig as a translucent ghost, and
a camera framing the motion face on.  Under it, on the page, the timeline of
:mod:`twin.view.timeline` (play / pause, time slider, speed, loop, event markers) with the
legend and the colour bar moves the nodes, so the live view (:mod:`twin.view.live`) and the HTML
replay (:mod:`twin.view.export`) draw the same way, at most :data:`twin.view.MAX_RATE_HZ` frames a
second.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import meshcat.geometry as mg
import numpy as np

from model_builder.errors import ArgumentError
from model_builder.kinematics import LINK_NAMES
from twin.view import MAX_RATE_HZ
from twin.view.scene import (BACKGROUND_RGB, NORMAL_RGB, RIG, ROOT, NodePose, SceneLayout,
                            ghost_matrix, joint_path, root_matrix, segment_path)

_GHOST_RGB = (0.25, 0.25, 0.28)
_GHOST_OPACITY = 0.35
_BEARING_RGB = (0.50, 0.52, 0.56)
_GROUND_RGB = (0.30, 0.30, 0.32)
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


def check_rate(name: str, rate_hz: float) -> float:
    """``rate_hz`` as a float, refused outside (0, :data:`MAX_RATE_HZ`] (naming ``name``)."""
    if not 0 < rate_hz <= MAX_RATE_HZ:
        raise ArgumentError(name, f"expected a rate in (0, {MAX_RATE_HZ:g}] Hz, got {rate_hz}")
    return float(rate_hz)
