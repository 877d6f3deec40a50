"""The picture of the bending four-bar, as data: frames, colours, framing, node poses.

The linkage lives in its own plane (x right, y up, gravity along -y, A at the origin).  The
scene node :data:`ROOT` maps that plane onto meshcat's world (z up) face on to the default
camera, with the centre of the motion at the world origin where the orbit controls look
(:func:`root_matrix`).  Each body (the twin, and the rig as a translucent ghost behind it) is a
chain of short tubes per link, drawn through ``rigid + magnification * (deformed - rigid)`` so
that millimetre deflections show; the page's legend says by how much.

Every node pose is a translation, a rotation about the plane's normal and a stretch along the
tube, so one pure function (:func:`body_poses`) feeds the page's player, live and in a replay
(:mod:`twin.view.timeline`).  Nothing here talks to meshcat.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from model_builder.errors import ArgumentError
from model_builder.kinematics import LINK_NAMES, FourBarGeometry, pose

ROOT = "fourbar"
TWIN, RIG = "twin", "rig"
BACKGROUND_RGB = (0.96, 0.96, 0.96)
NORMAL_RGB = (0.16, 0.38, 0.66)
WARNING_RGB = (0.98, 0.62, 0.05)
ALARM_RGB = (0.85, 0.08, 0.08)
RESIDUAL_STEP = 0.1
FOV_DEG = 30.0
_TUBE_PER_SPAN = 0.008  # drawn tube radius per largest extent of the motion
_HARDWARE_PER_RADIUS = 7.0  # bearings, pivots and ground bases reach this far (in radii)
_LEGEND_PER_SPAN = 0.06  # room above the motion for the page's legend


@dataclass(frozen=True)
class LinkageFrame:
    """One drawable state of one body (the twin or the rig).

    Attributes
    ----------
    t_s : float
        Time of the state (s).
    links : tuple of three (rigid_m, deformed_m) pairs
        Per link (crank A->B, coupler B->C, follower D->C), the same k >= 2 material points on the
        rigid-link pose and on the deformed link, arrays of shape (k, 2) in m, plane coordinates.
        A body known only by its crank angle (the rig) has ``deformed_m`` equal to ``rigid_m``.
    residual : float or None
        None when no divergence event is open; otherwise the event's residual over its alarm
        threshold (dimensionless, 1 = at the threshold), which colours the links.
    """

    t_s: float
    links: tuple[tuple[np.ndarray, np.ndarray], ...]
    residual: float | None = None

    def __post_init__(self) -> None:
        if len(self.links) != len(LINK_NAMES):
            raise ArgumentError("links", f"expected {len(LINK_NAMES)} (rigid_m, deformed_m) "
                                         f"pairs, got {len(self.links)}")
        checked = []
        for name, pair in zip(LINK_NAMES, self.links):
            if len(pair) != 2:
                raise ArgumentError(f"links[{name}]", f"expected a (rigid_m, deformed_m) pair, "
                                                      f"got {len(pair)} items")
            rigid, deformed = (np.array(a, dtype=float) for a in pair)
            if rigid.ndim != 2 or rigid.shape[1] != 2 or rigid.shape[0] < 2:
                raise ArgumentError(f"links[{name}].rigid_m",
                                    f"expected shape (k >= 2, 2), got {rigid.shape}")
            if deformed.shape != rigid.shape:
                raise ArgumentError(f"links[{name}].deformed_m",
                                    f"expected shape {rigid.shape}, got {deformed.shape}")
            if not (np.all(np.isfinite(rigid)) and np.all(np.isfinite(deformed))):
                raise ArgumentError(f"links[{name}]", "expected finite coordinates, got NaN/inf")
            rigid.flags.writeable = deformed.flags.writeable = False
            checked.append((rigid, deformed))
        object.__setattr__(self, "links", tuple(checked))
        if self.residual is not None and not (math.isfinite(self.residual) and self.residual >= 0):
            raise ArgumentError("residual", f"expected None or a finite value >= 0, "
                                            f"got {self.residual}")

    @property
    def n_points(self) -> tuple[int, ...]:
        """Number of material points per link (crank, coupler, follower)."""
        return tuple(rigid.shape[0] for rigid, _ in self.links)


def rigid_frame(geometry: FourBarGeometry, alpha_rad: float, t_s: float,
                n_points: tuple[int, int, int] = (2, 2, 2),
                residual: float | None = None) -> LinkageFrame:
    """The frame of a rigid linkage at crank angle ``alpha_rad`` (deformed = rigid).

    Points are evenly spaced from each link's first joint (A, B, D) to its second (B, C, C).
    """
    p = pose(geometry, alpha_rad)
    ends = ((p.a_m, p.b_m), (p.b_m, p.c_m), (p.d_m, p.c_m))
    links = []
    for (start, end), k in zip(ends, n_points):
        s = np.linspace(0.0, 1.0, k)[:, None]
        pts = start + s * (end - start)
        links.append((pts, pts))
    return LinkageFrame(float(t_s), tuple(links), residual)


def drawn_points(frame: LinkageFrame, magnification: float) -> tuple[np.ndarray, ...]:
    """Per link, ``rigid + magnification * (deformed - rigid)`` (m), shape (k, 2) each."""
    return tuple(r + magnification * (d - r) for r, d in frame.links)


def residual_rgb(residual: float | None) -> tuple[float, float, float]:
    """Colour of the twin's links: normal blue without an open event, then amber at the alarm
    threshold (residual 1) and red from twice the threshold on.

    Linear in between on steps of :data:`RESIDUAL_STEP`, so that a residual wandering inside a
    step does not redraw the links.
    """
    if residual is None:
        return NORMAL_RGB
    x = round(min(max(residual, 0.0), 2.0) / RESIDUAL_STEP) * RESIDUAL_STEP
    lo, hi, w = (NORMAL_RGB, WARNING_RGB, x) if x <= 1.0 else (WARNING_RGB, ALARM_RGB, x - 1.0)
    return tuple(a + w * (b - a) for a, b in zip(lo, hi))


@dataclass(frozen=True)
class SceneLayout:
    """Where things go: the view of the plane and the sizes of what is drawn (m, deg).

    Attributes
    ----------
    pivot_a_m, pivot_d_m : (float, float)
        Ground pivots in the plane.
    center_m : (float, float)
        Point of the plane at the centre of the view (the world origin of the scene).
    half_width_m, half_height_m : float
        Half extent of the plane region that must stay in view (motion, ground, legend).
    tube_radius_m : float
        Drawn radius of the links.
    magnification : float
        Factor on the elastic deflection (deformed - rigid) in the drawing.
    fov_deg, aspect, camera_distance_m : float
        Vertical field of view, the width / height ratio the framing assumes, and the distance of
        the camera from the plane so that the region fits (a wider window shows more around it).
    ghost_depth_m : float
        How far behind the twin's plane the rig's ghost is drawn.
    """

    pivot_a_m: tuple[float, float]
    pivot_d_m: tuple[float, float]
    center_m: tuple[float, float]
    half_width_m: float
    half_height_m: float
    tube_radius_m: float
    magnification: float
    fov_deg: float
    aspect: float
    camera_distance_m: float
    ghost_depth_m: float


def layout_for(geometry: FourBarGeometry, alpha_range_rad: tuple[float, float], *,
               magnification: float = 50.0, deflection_m: float = 1e-3,
               aspect: float = 4.0 / 3.0, n_samples: int = 91) -> SceneLayout:
    """Frame the linkage's motion over ``alpha_range_rad`` (rad) face on.

    The joints' bounding box over the motion, padded for the joint hardware and for an elastic
    deflection up to ``deflection_m`` (m) drawn ``magnification`` times, with room for the
    page's legend above, is fitted into a perspective view of :data:`FOV_DEG` vertical field of view
    at width / height ``aspect``.
    """
    if not (magnification > 0 and math.isfinite(magnification)):
        raise ArgumentError("magnification", f"expected a finite value > 0, got {magnification}")
    if not (deflection_m >= 0 and math.isfinite(deflection_m)):
        raise ArgumentError("deflection_m", f"expected a finite value >= 0, got {deflection_m}")
    if not aspect > 0:
        raise ArgumentError("aspect", f"expected a value > 0, got {aspect}")
    poses = [pose(geometry, a) for a in np.linspace(*alpha_range_rad, n_samples)]
    pts = np.array([p.b_m for p in poses] + [p.c_m for p in poses]
                   + [poses[0].a_m, poses[0].d_m])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    span = float(np.max(hi - lo))
    radius = _TUBE_PER_SPAN * span
    margin = _HARDWARE_PER_RADIUS * radius + magnification * deflection_m
    lo = lo - margin
    hi = hi + margin + np.array([0.0, _LEGEND_PER_SPAN * span])
    half_w, half_h = (hi - lo) / 2.0
    distance = max(half_h, half_w / aspect) / math.tan(math.radians(FOV_DEG) / 2.0)
    return SceneLayout(
        pivot_a_m=tuple(float(v) for v in poses[0].a_m),
        pivot_d_m=tuple(float(v) for v in poses[0].d_m),
        center_m=tuple(float(v) for v in (lo + hi) / 2.0),
        half_width_m=float(half_w), half_height_m=float(half_h), tube_radius_m=radius,
        magnification=float(magnification), fov_deg=FOV_DEG, aspect=float(aspect),
        camera_distance_m=float(distance), ghost_depth_m=4.0 * radius)


@dataclass(frozen=True)
class NodePose:
    """Pose of one scene node in its body's frame: ``T(position) Rz(angle) S(1, stretch, 1)``."""

    path: str
    position_m: tuple[float, float, float]
    angle_rad: float
    stretch: float = 1.0

    def matrix(self) -> np.ndarray:
        """The 4x4 homogeneous transform."""
        c, s = math.cos(self.angle_rad), math.sin(self.angle_rad)
        return np.array([[c, -s * self.stretch, 0.0, self.position_m[0]],
                         [s, c * self.stretch, 0.0, self.position_m[1]],
                         [0.0, 0.0, 1.0, self.position_m[2]],
                         [0.0, 0.0, 0.0, 1.0]])

    def quaternion_xyzw(self) -> list[float]:
        """The rotation as a three.js quaternion [x, y, z, w]."""
        return [0.0, 0.0, math.sin(self.angle_rad / 2.0), math.cos(self.angle_rad / 2.0)]


def segment_path(body: str, link: str, j: int) -> str:
    """Scene path of tube ``j`` of a link of a body."""
    return f"{ROOT}/{body}/{link}/{j:02d}"


def joint_path(body: str, joint: str) -> str:
    """Scene path of the moving bearing ``"b"`` or ``"c"`` of a body."""
    return f"{ROOT}/{body}/{joint}"


def body_poses(frame: LinkageFrame, layout: SceneLayout, body: str) -> list[NodePose]:
    """Poses of every moving node of a body: the tubes of each link, then bearings B and C.

    A tube of unit height along its local y runs between two consecutive drawn points.  The
    twin's opaque tubes are stretched by one tube radius more, so that they overlap at the
    bends; the rig's translucent ones are not (an overlap would show as a darker band).
    """
    out = []
    overlap_m = layout.tube_radius_m if body == TWIN else 0.0
    drawn = drawn_points(frame, layout.magnification)
    for name, pts in zip(LINK_NAMES, drawn):
        mid = (pts[1:] + pts[:-1]) / 2.0
        step = pts[1:] - pts[:-1]
        length = np.hypot(step[:, 0], step[:, 1]) + overlap_m
        angle = np.arctan2(step[:, 1], step[:, 0]) - math.pi / 2.0
        for j in range(len(mid)):
            out.append(NodePose(segment_path(body, name, j), (float(mid[j, 0]), float(mid[j, 1]),
                                0.0), float(angle[j]), float(length[j])))
    for joint, point in (("b", drawn[0][-1]), ("c", drawn[1][-1])):
        out.append(NodePose(joint_path(body, joint), (float(point[0]), float(point[1]), 0.0),
                            0.0))
    return out


def root_matrix(layout: SceneLayout) -> np.ndarray:
    """Plane -> meshcat world: centre of the view to the origin, plane y to world z (up)."""
    cx, cy = layout.center_m
    return np.array([[1.0, 0.0, 0.0, -cx],
                     [0.0, 0.0, -1.0, 0.0],
                     [0.0, 1.0, 0.0, -cy],
                     [0.0, 0.0, 0.0, 1.0]])


def ghost_matrix(layout: SceneLayout) -> np.ndarray:
    """The rig's frame: behind the twin by ``ghost_depth_m``, scaled about the view's centre so
    that from the default camera it projects exactly where the same pose of the twin would."""
    k = (layout.camera_distance_m + layout.ghost_depth_m) / layout.camera_distance_m
    cx, cy = layout.center_m
    return np.array([[k, 0.0, 0.0, (1.0 - k) * cx],
                     [0.0, k, 0.0, (1.0 - k) * cy],
                     [0.0, 0.0, k, -layout.ghost_depth_m],
                     [0.0, 0.0, 0.0, 1.0]])


def decimate(times_s: np.ndarray, fps: float) -> np.ndarray:
    """Indices of the frames shown at ``fps``: for each slot t0 + n / fps up to the last time,
    the latest frame not after it.  At most ``fps * duration + 1`` indices."""
    times_s = np.asarray(times_s, dtype=float)
    if times_s.ndim != 1 or times_s.size == 0 or np.any(np.diff(times_s) < 0):
        raise ArgumentError("frames", "expected at least one frame, in time order")
    if not fps > 0:
        raise ArgumentError("fps", f"expected a value > 0, got {fps}")
    n_slots = int(math.floor((times_s[-1] - times_s[0]) * fps + 1e-9)) + 1
    slots = times_s[0] + np.arange(n_slots) / fps
    return np.searchsorted(times_s, slots + 1e-9, side="right") - 1
