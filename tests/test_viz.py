"""The meshcat view: frames, framing and poses against geometry; the live view and the HTML
replay rendered in a real headless Chromium (loopback only) and checked pixel by pixel; the
timeline under the scene driven as a user drives it (the slider moved, a marker clicked, the
speed and loop set) and what the page then shows read back."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from urllib.parse import urlparse

import numpy as np
import psutil
import pytest
from PIL import Image

from chromium import WINDOW_PX, Page, screenshot
from model_builder.errors import ArgumentError
from model_builder.kinematics import FourBarGeometry, pose
from model_builder.spec import load_spec
from twin.view.export import export_html
from twin.view.live import LiveView
from twin.view import MAX_RATE_HZ
from twin.view.scene import (ALARM_RGB, BACKGROUND_RGB, NORMAL_RGB, WARNING_RGB, LinkageFrame,
                            NodePose, body_poses, decimate, drawn_points, ghost_matrix,
                            layout_for, residual_rgb, rigid_frame)
from twin.view.server import ViewerError
from twin.view.timeline import BAR_PX, GHOST_LABEL, PLANT_LABEL, TWIN_LABEL, Legend, Marker

SPEC = load_spec()
GEOM = SPEC.geometry
LAYOUT = layout_for(GEOM, SPEC.alpha_range_rad, deflection_m=1e-3)
T_S = 2e-3
# The scene fills the page above the timeline bar.
PANE_PX = (WINDOW_PX[0], WINDOW_PX[1] - BAR_PX)
# meshcat's control panel (dat.GUI "Open Controls"), top right, and the page's legend, top
# left (at most this big): not the scene.
GUI_ROWS, GUI_COLS = slice(0, 24), slice(WINDOW_PX[0] - 250, WINDOW_PX[0])
LEGEND_ROWS, LEGEND_COLS = slice(0, 140), slice(0, 400)
BACKGROUND = np.round(255 * np.array(BACKGROUND_RGB))


def bent_frame(alpha_rad: float, t_s: float, amp_m: float, residual: float | None = None,
               k: int = 9) -> LinkageFrame:
    """Rigid pose at alpha with a made-up bending: a half sine of ``amp_m`` (x link number)
    normal to each link, zero at the joints."""
    p = pose(GEOM, alpha_rad)
    links = []
    for i, (a, b) in enumerate(((p.a_m, p.b_m), (p.b_m, p.c_m), (p.d_m, p.c_m))):
        s = np.linspace(0.0, 1.0, k)[:, None]
        rigid = a + s * (b - a)
        normal = np.array([-(b - a)[1], (b - a)[0]]) / np.linalg.norm(b - a)
        links.append((rigid, rigid + amp_m * (i + 1) * np.sin(np.pi * s) * normal))
    return LinkageFrame(t_s, tuple(links), residual)


def to_pixels(points_m: np.ndarray, layout=LAYOUT, size=PANE_PX) -> np.ndarray:
    """Pinhole projection of plane points (m) by the camera the layout asks for: on the plane's
    normal through ``center_m`` at ``camera_distance_m``, vertical field of view ``fov_deg``."""
    w, h = size
    f_px = (h / 2) / math.tan(math.radians(layout.fov_deg) / 2)
    rel = (np.atleast_2d(points_m) - layout.center_m) / layout.camera_distance_m
    return np.column_stack([w / 2 + f_px * rel[:, 0], h / 2 - f_px * rel[:, 1]])


def pixel_box(lo_m, hi_m) -> tuple[int, int, int, int]:
    """(col0, col1, row0, row1) of the plane rectangle from ``lo_m`` to ``hi_m`` (m)."""
    (c0, r1), (c1, r0) = to_pixels(np.array([lo_m, hi_m]))
    return int(c0), int(np.ceil(c1)), int(r0), int(np.ceil(r1))


def load_rgb(png) -> np.ndarray:
    return np.asarray(Image.open(png).convert("RGB")).astype(int)


def scene_mask(img: np.ndarray) -> np.ndarray:
    """Pixels of the scene that differ from the empty background (meshcat's control panel,
    the legend and the timeline bar left out)."""
    mask = np.abs(img - BACKGROUND).max(axis=2) > 12
    mask[GUI_ROWS, GUI_COLS] = False
    mask[LEGEND_ROWS, LEGEND_COLS] = False
    mask[PANE_PX[1]:] = False
    return mask


def pixel(img: np.ndarray, xy: np.ndarray, half: int = 1) -> np.ndarray:
    """Mean colour of the (2 half + 1)^2 window at pixel ``xy``."""
    x, y = (int(round(v)) for v in xy)
    return img[y - half:y + half + 1, x - half:x + half + 1].reshape(-1, 3).mean(axis=0)


def assert_background_is_empty_colour(img: np.ndarray) -> None:
    values, counts = np.unique(img.reshape(-1, 3), axis=0, return_counts=True)
    mode = values[np.argmax(counts)]
    assert np.all(np.abs(mode - BACKGROUND) <= 3), mode


def assert_dead(pid: int, timeout_s: float = 10.0) -> None:
    """The process is gone (or a zombie nobody reaps: init in a container)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            if psutil.Process(pid).status() == psutil.STATUS_ZOMBIE:
                return
        except psutil.NoSuchProcess:
            return
        time.sleep(0.05)
    pytest.fail(f"process {pid} still running")


# ---- frames, colours, framing, poses ---------------------------------------------------------

GOOD = rigid_frame(GEOM, 0.3, 0.0, (3, 3, 3)).links


@pytest.mark.parametrize("links, residual, match", [
    (GOOD[:2], None, "expected 3"),
    ((GOOD[0], GOOD[1], (GOOD[2][0],)), None, "pair"),
    ((GOOD[0], GOOD[1], (GOOD[2][0], GOOD[2][0][:2])), None, r"deformed_m.*shape"),
    ((GOOD[0], GOOD[1], (GOOD[2][0][:1], GOOD[2][0][:1])), None, r"k >= 2"),
    ((GOOD[0], GOOD[1], (GOOD[2][0], np.full((3, 2), np.nan))), None, "finite"),
    (GOOD, -0.5, "residual"),
])
def test_frame_refuses_bad_input(links, residual, match):
    with pytest.raises(ArgumentError, match=match):
        LinkageFrame(0.0, links, residual)


def test_rigid_frame_runs_joint_to_joint_and_is_undeformed():
    alpha = math.radians(20)
    p = pose(GEOM, alpha)
    frame = rigid_frame(GEOM, alpha, 1.0, (4, 5, 6))
    assert frame.n_points == (4, 5, 6)
    for (rigid, deformed), (start, end) in zip(frame.links, ((p.a_m, p.b_m), (p.b_m, p.c_m),
                                                            (p.d_m, p.c_m))):
        np.testing.assert_allclose(rigid[[0, -1]], [start, end], atol=1e-15)
        np.testing.assert_array_equal(rigid, deformed)


def test_drawing_magnifies_only_the_deflection():
    frame = bent_frame(0.4, 0.0, 1e-3)
    for (rigid, deformed), drawn in zip(frame.links, drawn_points(frame, 50.0)):
        np.testing.assert_allclose(drawn - rigid, 50.0 * (deformed - rigid), atol=1e-14)


def test_residual_colour_runs_from_normal_through_warning_to_alarm_in_steps():
    assert residual_rgb(None) == NORMAL_RGB == residual_rgb(0.0)
    np.testing.assert_allclose(residual_rgb(1.0), WARNING_RGB)
    assert residual_rgb(2.0) == residual_rgb(7.0)
    np.testing.assert_allclose(residual_rgb(2.0), ALARM_RGB)
    assert residual_rgb(0.51) == residual_rgb(0.54)
    reds = [residual_rgb(x)[0] for x in np.linspace(0.0, 1.0, 11)]
    assert np.all(np.diff(reds) > 0)


def test_framing_keeps_the_whole_motion_in_view_and_fills_it():
    alphas = np.linspace(*SPEC.alpha_range_rad, 46)
    joints = np.array([getattr(pose(GEOM, a), j) for a in alphas for j in ("a_m", "b_m", "c_m",
                                                                           "d_m")])
    px = to_pixels(joints)
    w, h = PANE_PX
    assert px[:, 0].min() > 0.05 * w and px[:, 0].max() < 0.95 * w
    assert px[:, 1].min() > 0.05 * h and px[:, 1].max() < 0.95 * h
    assert np.ptp(px[:, 1]) > 0.7 * h
    # deflections up to the layout's 1 mm, drawn x50 either way, stay in view too
    bent = np.vstack([p for a in alphas for sign in (1, -1) for p in drawn_points(
        bent_frame(a, 0.0, sign * 1e-3 / 3), LAYOUT.magnification)])
    px = to_pixels(bent)
    assert px.min() > 0 and px[:, 0].max() < w and px[:, 1].max() < h


def test_framing_follows_the_geometry_not_constants():
    big = FourBarGeometry(2 * GEOM.crank_m, 2 * GEOM.coupler_m, 2 * GEOM.follower_m,
                          tuple(2 * v for v in GEOM.pivot_d_m), GEOM.branch)
    scaled = layout_for(big, SPEC.alpha_range_rad, deflection_m=2e-3)
    for name in ("center_m", "half_width_m", "half_height_m", "tube_radius_m",
                 "camera_distance_m", "ghost_depth_m"):
        np.testing.assert_allclose(getattr(scaled, name), 2 * np.asarray(getattr(LAYOUT, name)),
                                   rtol=1e-12, atol=1e-15, err_msg=name)
    assert scaled.fov_deg == LAYOUT.fov_deg


def test_tube_poses_span_consecutive_drawn_points_in_both_encodings():
    frame = bent_frame(0.5, 0.0, 8e-4)
    nodes = body_poses(frame, LAYOUT, "twin")
    drawn = np.vstack([np.column_stack([p[:-1], p[1:]]) for p in drawn_points(frame, 50.0)])
    tubes = [n for n in nodes if not n.path.endswith(("/b", "/c"))]
    assert len(tubes) == len(drawn) == sum(k - 1 for k in frame.n_points)
    for node, seg in zip(tubes, drawn):
        start, end = seg[:2], seg[2:]
        m = node.matrix()
        half = 0.5 * LAYOUT.tube_radius_m / np.linalg.norm(end - start)
        np.testing.assert_allclose((m @ [0, -0.5, 0, 1])[:2], start - half * (end - start),
                                   atol=1e-12)
        np.testing.assert_allclose((m @ [0, 0.5, 0, 1])[:2], end + half * (end - start),
                                   atol=1e-12)
        x, y, z, w = node.quaternion_xyzw()
        rot = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w)],
                        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z)]])
        np.testing.assert_allclose(m[:2, :2] @ np.diag([1.0, 1.0 / node.stretch]), rot,
                                   atol=1e-12)


def test_ghost_behind_the_twin_projects_onto_the_same_pixels():
    points = np.array([[-0.3, 0.0], [0.2, 0.5], [0.35, 0.1]])
    ghost = (ghost_matrix(LAYOUT) @ np.column_stack([points, np.zeros(3), np.ones(3)]).T).T
    assert np.all(ghost[:, 2] < 0)
    depth = LAYOUT.camera_distance_m - ghost[:, 2]
    seen_as = LAYOUT.center_m + (ghost[:, :2] - LAYOUT.center_m) * (
        LAYOUT.camera_distance_m / depth)[:, None]
    np.testing.assert_allclose(seen_as, points, atol=1e-12)


def test_node_pose_matrix_is_a_rigid_motion_with_a_stretch():
    m = NodePose("x", (1.0, 2.0, 3.0), 0.7, 2.5).matrix()
    np.testing.assert_allclose(np.linalg.norm(m[:3, :3], axis=0), [1.0, 2.5, 1.0])
    np.testing.assert_allclose(m[:3, 3], [1.0, 2.0, 3.0])


def test_decimation_keeps_at_most_fps_per_second_and_the_latest_frame_of_each_slot():
    times = np.arange(500) * T_S
    keep = decimate(times, 30.0)
    duration = times[-1] - times[0]
    assert keep[0] == 0 and len(keep) <= 30.0 * duration + 1
    slots = np.arange(len(keep)) / 30.0
    assert np.all(times[keep] <= slots + 1e-9) and np.all(slots - times[keep] < T_S)
    sparse = np.array([0.0, 0.5, 0.51, 2.0])
    np.testing.assert_array_equal(decimate(sparse, 2.0), [0, 1, 2, 2, 3])
    for bad_times, fps in (([], 30.0), ([0.0, 1.0, 0.5], 30.0), ([0.0], 0.0)):
        with pytest.raises(ArgumentError):
            decimate(np.array(bad_times), fps)


# ---- the HTML replay, in a real browser --------------------------------------------------------

def _config(html: str) -> dict:
    """The timeline player's configuration embedded in an exported page."""
    found = re.search(r'<script id="twin-timeline-config" type="application/json">(.*?)</script>',
                      html, re.DOTALL)
    return json.loads(found.group(1))


def ramp_run(duration_s: float = 1.0, residual_from_s: float = 0.5):
    """A made-up run: the crank from 0 to the top of the motion in 0.8 s, bending at 3 Hz, an
    event's residual from ``residual_from_s``; the rig 2 % ahead of the twin."""
    times = np.arange(0.0, duration_s + T_S / 2, T_S)
    alphas = SPEC.alpha_range_rad[1] * np.clip(times / 0.8, 0.0, 1.0)
    frames = [bent_frame(a, t, 4e-4 * math.sin(2 * math.pi * 3 * t),
                         None if t < residual_from_s else 2 * t) for t, a in zip(times, alphas)]
    rig = [rigid_frame(GEOM, 1.02 * a, t) for t, a in zip(times, alphas)]
    return times, alphas, frames, rig


def test_export_is_self_contained_decimated_and_draws_the_linkage(tmp_path):
    duration_s = 1.0
    _, _, frames, rig = ramp_run(duration_s)
    out = export_html(frames, tmp_path / "run.html", LAYOUT, rig_frames=rig)
    html = out.read_text()

    # self-contained: every command is a data: URL; no script, link or image from anywhere;
    # the only http(s) strings are XML namespace names (identifiers, never fetched)
    assert all(f.startswith("data:") for f in re.findall(r'fetch\("([^"]*)"', html))
    assert not re.search(r'(src|href)\s*=\s*["\']?\s*(https?:)?//', html)
    assert set(re.findall(r'https?://[^\s"\'<>)]+', html)) <= {"http://www.w3.org/1999/xhtml"}
    # decimated: at most 30 frames per second of run (+1), each posing every node of both bodies
    config = _config(html)
    shown = config["frames"]
    assert len(shown) <= MAX_RATE_HZ * duration_s + 1 and shown[0]["t"] == 0.0
    assert np.all(np.diff([f["t"] for f in shown]) > 0)
    for body in ("twin", "rig"):
        n_nodes = len(config["bodies"][body]["paths"])
        assert all(len(f["bodies"][body]) == 4 * n_nodes for f in shown)

    with Page(out.resolve().as_uri()) as page:
        page.settle(1.5)
        shot = page.shot(tmp_path / "run.png")
    assert {urlparse(u).scheme for u in shot.requested_urls} <= {"file", "data"}
    img = load_rgb(shot.png)
    assert_background_is_empty_colour(img)
    drawn = scene_mask(img)
    for pivot in (LAYOUT.pivot_a_m, LAYOUT.pivot_d_m):  # the ground is drawn where it is
        assert np.all(np.abs(pixel(img, to_pixels(np.array(pivot))[0]) - BACKGROUND) > 40)
    # the links: inside the box of every drawn point of the run, ink on a good share of it
    everything = np.vstack([p for f in frames + rig
                            for p in drawn_points(f, LAYOUT.magnification)])
    c0, c1, r0, r1 = pixel_box(everything.min(axis=0), everything.max(axis=0))
    assert drawn[r0:r1, c0:c1].mean() > 0.02
    # everything drawn stays in the framed region, and fills the view
    half = np.array([LAYOUT.half_width_m, LAYOUT.half_height_m])
    c0, c1, r0, r1 = pixel_box(LAYOUT.center_m - half, LAYOUT.center_m + half)
    rows, cols = np.nonzero(drawn)
    assert c0 - 2 <= cols.min() and cols.max() <= c1 + 2
    assert r0 - 2 <= rows.min() and rows.max() <= r1 + 2
    assert np.ptp(rows) > 0.6 * PANE_PX[1] and np.ptp(cols) > 0.5 * PANE_PX[0]


# ---- the timeline, driven in a real browser -------------------------------------------------

def crank_tip_px(frame: LinkageFrame) -> np.ndarray:
    """Where the twin's crank tip B is drawn (pixels)."""
    return to_pixels(drawn_points(frame, LAYOUT.magnification)[0][-1])[0]


def is_ink(img: np.ndarray, xy: np.ndarray) -> bool:
    """Something other than the background is drawn at pixel ``xy``."""
    return bool(np.abs(pixel(img, xy, 2) - BACKGROUND).max() > 40)


def move_slider(page: Page, t_s: float) -> str:
    """Drag the slider to ``t_s`` as a user does (value set, ``input`` fired); the readout."""
    page.evaluate(f"(() => {{ const s = document.getElementById('twin-slider'); "
                  f"s.value = '{t_s}'; s.dispatchEvent(new Event('input')); }})()")
    return page.evaluate("document.getElementById('twin-time').textContent")


def shown_time(page: Page) -> float:
    """The time of the frame the player shows (after meshcat has rendered it)."""
    page.wait_for("twinTimeline.shown >= 0")
    page.settle(0.3)
    return page.evaluate("twinTimeline.frames[twinTimeline.shown].t")


def test_the_slider_shows_the_time_and_the_pose_of_that_instant(tmp_path):
    times, alphas, frames, rig = ramp_run()
    out = export_html(frames, tmp_path / "run.html", LAYOUT, rig_frames=rig,
                      legend=Legend(LAYOUT.magnification, TWIN_LABEL, colour_bar=True),
                      markers=[Marker(0.3, "C3 shift (stiffness)"), Marker(0.7, "alpha spike")])
    with Page(out.resolve().as_uri()) as page:
        assert page.evaluate("document.getElementById('twin-loop').checked") is True
        options = page.evaluate("[...document.querySelectorAll('#twin-speed option')]"
                                ".map(o => o.textContent)")
        assert options == ["\u00d70.1", "\u00d70.25", "\u00d71"]
        for t_s in (0.2, 0.62):
            readout = move_slider(page, t_s)
            assert readout == f"t = {t_s:.3f} s / 1.000 s"
            assert page.evaluate("twinTimeline.playing") is False
            frame_t = shown_time(page)
            assert t_s - 1 / MAX_RATE_HZ < frame_t <= t_s     # the latest frame not after it
            img = load_rgb(page.shot(tmp_path / f"at_{t_s}.png").png)
            shown = frames[int(np.argmin(np.abs(times - frame_t)))]
            other = frames[int(np.argmin(np.abs(times - (0.62 if t_s == 0.2 else 0.2))))]
            assert is_ink(img, crank_tip_px(shown))           # B where this instant has it
            assert not is_ink(img, crank_tip_px(other))       # not where the other one has it
        # a marker on the timeline jumps to its event
        page.evaluate("document.querySelectorAll('.twin-mark')[0].click()")
        assert page.evaluate("document.getElementById('twin-time').textContent") == \
            "t = 0.300 s / 1.000 s"
        assert page.evaluate("document.querySelectorAll('.twin-mark')[1].title") == \
            "alpha spike (t = 0.700 s)"


def test_speed_and_loop_run_the_clock_as_set(tmp_path):
    _, _, frames, _ = ramp_run()
    out = export_html(frames, tmp_path / "run.html", LAYOUT)
    with Page(out.resolve().as_uri()) as page:
        move_slider(page, 0.1)
        page.evaluate("(() => { const s = document.getElementById('twin-speed'); "
                      "s.value = '0.25'; s.dispatchEvent(new Event('change')); "
                      "document.getElementById('twin-play').click(); })()")
        t0, wall0 = page.evaluate("[twinTimeline.t, twinTimeline.lastWallS]")
        page.settle(1.0)
        t1, wall1 = page.evaluate("[twinTimeline.t, twinTimeline.lastWallS]")
        # the run's time advances a quarter of the page's clock (both read at the same tick)
        assert wall1 > wall0 and (t1 - t0) / (wall1 - wall0) == pytest.approx(0.25, rel=1e-6)
        # at the end it starts again (loop on by default)
        move_slider(page, 0.98)
        page.evaluate("(() => { const s = document.getElementById('twin-speed'); "
                      "s.value = '1'; s.dispatchEvent(new Event('change')); "
                      "document.getElementById('twin-play').click(); })()")
        page.wait_for("twinTimeline.t < 0.5", timeout_s=20.0)
        assert page.evaluate("twinTimeline.playing") is True


def test_no_blue_sky_before_the_scene_arrives(tmp_path):
    """The live page with no server behind it (nothing ever arrives): meshcat's own page shows
    its default blue sky; the timeline's page its own background, set before the first render."""
    from meshcat.servers.zmqserver import VIEWER_HTML, VIEWER_ROOT
    from twin.view.timeline import with_timeline
    index = (Path(VIEWER_ROOT) / VIEWER_HTML).read_text(encoding="utf-8")
    (tmp_path / "main.min.js").symlink_to(Path(VIEWER_ROOT) / "main.min.js")
    pages = {"meshcat": index, "timeline": with_timeline(index, {"mode": "live"})}
    sky = {}
    for name, text in pages.items():
        (tmp_path / f"{name}.html").write_text(text, encoding="utf-8")
        with Page((tmp_path / f"{name}.html").as_uri()) as page:
            page.settle(0.5)
            img = load_rgb(page.shot(tmp_path / f"{name}.png").png)[:PANE_PX[1]]
        sky[name] = np.mean(img[:, :, 2] - img[:, :, 0] > 40)        # blue well above red
    assert sky["meshcat"] > 0.9 and sky["timeline"] == 0.0


def test_the_legend_says_only_what_is_drawn(tmp_path):
    _, _, frames, rig = ramp_run()
    plant = export_html(frames, tmp_path / "plant.html", LAYOUT,
                        legend=Legend(LAYOUT.magnification, PLANT_LABEL))
    twin = export_html(frames, tmp_path / "twin.html", LAYOUT, rig_frames=rig,
                       legend=Legend(LAYOUT.magnification, TWIN_LABEL, colour_bar=True))
    read = ("[document.querySelector('.twin-legend-lines').textContent, "
            "document.getElementById('twin-colourbar').hidden, "
            "document.getElementById('twin-colourbar').textContent]")
    with Page(plant.resolve().as_uri()) as page:
        text, bar_hidden, _ = page.evaluate(read)
    assert text == f"deflection \u00d750\nsolid: {PLANT_LABEL}" and bar_hidden
    assert "rig" not in text and "ghost" not in text
    with Page(twin.resolve().as_uri()) as page:
        text, bar_hidden, bar = page.evaluate(read)
        img = load_rgb(page.shot(tmp_path / "legend.png").png)
    assert text == f"deflection \u00d750\nsolid: {TWIN_LABEL}\nghost: {GHOST_LABEL}"
    assert not bar_hidden and "alarm threshold" in bar and "1 (alarm)" in bar
    # the colour bar runs from the normal blue through amber to the alarm red
    ramp = np.flatnonzero(np.all(np.abs(img[:140, :400] - np.round(
        255 * np.array(WARNING_RGB))) <= 12, axis=2))
    assert ramp.size > 0


# ---- the live view, in a real browser -------------------------------------------------------

def _listening(pid: int) -> set[str]:
    return {c.laddr.ip for c in psutil.Process(pid).net_connections(kind="inet")
            if c.status == psutil.CONN_LISTEN}


def test_live_view_draws_the_newest_frames_and_listens_on_loopback_only(tmp_path):
    alpha = math.radians(25)
    twin = bent_frame(alpha, 1.0, 4e-4, residual=2.0)
    rig = rigid_frame(GEOM, alpha + math.radians(8), 1.0)
    with LiveView(LAYOUT) as view:
        pid = view.server_pid
        assert _listening(pid) == {"127.0.0.1"}
        view.push(bent_frame(0.0, 0.0, 0.0), rig)
        view.push(twin, rig)
        assert view.flush()
        shot = screenshot(view.url, tmp_path / "live.png")
        thread = view.thread
    assert_dead(pid)
    assert not thread.is_alive()
    urls = [urlparse(u) for u in shot.requested_urls]
    assert {u.scheme for u in urls} <= {"http", "ws", "data"}
    assert {u.hostname for u in urls if u.scheme != "data"} == {"127.0.0.1"}
    img = load_rgb(shot.png)
    assert_background_is_empty_colour(img)
    for pts in drawn_points(twin, LAYOUT.magnification):
        r, g, b = pixel(img, to_pixels(pts[len(pts) // 2])[0])
        assert r > b + 80 and r > g + 60, (r, g, b)  # alarm red: residual at 2x threshold
    twin_points = np.vstack(drawn_points(twin, LAYOUT.magnification))
    for rigid, _ in rig.links:
        # the point of the ghost's link farthest from the twin (which is drawn in front of it)
        along = rigid[0] + np.linspace(0.2, 0.8, 13)[:, None] * (rigid[-1] - rigid[0])
        gap = np.min(np.linalg.norm(along[:, None] - twin_points[None], axis=2), axis=1)
        assert gap.max() > 4 * LAYOUT.tube_radius_m
        r, g, b = pixel(img, to_pixels(along[np.argmax(gap)])[0])
        assert max(r, g, b) - min(r, g, b) < 20 and r < BACKGROUND[0] - 40, (r, g, b)  # ghost


def test_the_live_slider_scrubs_the_recent_past_and_returns_to_live(tmp_path):
    """Frames 1 s of run time apart over 40 s: the server keeps the newest 30 s for a page that
    opens late; the page follows the run, the slider takes it back to an instant of the recent
    past (its time and its pose), the live button forward again."""
    def frame(t_s):
        return bent_frame(math.radians(40.0) * t_s / 40.0, t_s, 0.0)
    with LiveView(LAYOUT) as view:
        for t_s in range(41):
            view.push(frame(float(t_s)))
            assert view.flush()
        with Page(view.url) as page:
            page.wait_for("twinTimeline.frames.length === 31")
            assert page.evaluate("[twinTimeline.start, twinTimeline.end]") == [10, 40]
            assert page.wait_for("document.getElementById('twin-time').textContent"
                                 ".endsWith('(live)')")
            assert move_slider(page, 12.0) == "t = 12.000 s / 40.000 s (-28.000 s from live)"
            assert shown_time(page) == 12.0
            img = load_rgb(page.shot(tmp_path / "past.png").png)
            assert is_ink(img, crank_tip_px(frame(12.0)))
            assert not is_ink(img, crank_tip_px(frame(40.0)))
            view.push(frame(41.0))
            assert view.flush()
            page.wait_for("twinTimeline.end === 41")
            assert page.evaluate("twinTimeline.t") == 12.0          # scrubbing holds its instant
            page.evaluate("document.getElementById('twin-live').click()")
            assert shown_time(page) == 41.0
            assert page.evaluate("twinTimeline.following") is True


@pytest.mark.parametrize("error", [RuntimeError, KeyboardInterrupt])
def test_live_view_stops_server_and_thread_when_the_block_raises(error):
    with pytest.raises(error):
        with LiveView(LAYOUT) as view:
            pid, thread = view.server_pid, view.thread
            view.push(bent_frame(0.2, 0.0, 1e-4))
            raise error("inside the view")
    assert_dead(pid)
    assert not thread.is_alive()


def test_server_stops_when_its_owner_is_killed():
    code = textwrap.dedent("""
        import time
        from model_builder.spec import load_spec
        from twin.view.live import LiveView
        from twin.view.scene import layout_for
        spec = load_spec()
        with LiveView(layout_for(spec.geometry, spec.alpha_range_rad)) as view:
            print(view.server_pid, flush=True)
            time.sleep(60)
    """)
    owner = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                             stderr=subprocess.DEVNULL, text=True)
    try:
        server_pid = int(owner.stdout.readline())
    finally:
        owner.send_signal(signal.SIGKILL)
        owner.wait()
        owner.stdout.close()
    assert_dead(server_pid)


def test_pushes_from_a_2ms_loop_never_wait_for_drawing():
    frames = [bent_frame(math.radians(45) * n / 1000, n * T_S, 3e-4) for n in range(1000)]
    with LiveView(LAYOUT) as view:
        start = time.perf_counter()
        deadline = start
        for frame in frames:
            view.push(frame)
            deadline += T_S
            time.sleep(max(0.0, deadline - time.perf_counter()))
        assert view.flush()
        draws, elapsed = view.n_draws, time.perf_counter() - start
    assert 1 <= draws <= MAX_RATE_HZ * elapsed + 1


def test_a_dead_server_stops_the_drawing_not_the_pushes():
    with LiveView(LAYOUT, reply_timeout_s=0.5) as view:
        view.push(bent_frame(0.1, 0.0, 0.0))
        assert view.flush()
        os.kill(view.server_pid, signal.SIGKILL)
        frame = bent_frame(0.2, 0.0, 0.0)
        n_before = view.n_draws
        for _ in range(50):
            view.push(frame)
        assert not view.flush(timeout_s=5.0)
        assert isinstance(view.failure, ViewerError)
        assert not view.thread.is_alive() and view.n_draws == n_before
        view.push(frame)


def test_rates_above_the_cap_are_refused(tmp_path):
    with pytest.raises(ArgumentError, match="max_rate_hz"):
        LiveView(LAYOUT, max_rate_hz=60.0)
    with pytest.raises(ArgumentError, match="fps"):
        export_html([bent_frame(0.0, 0.0, 0.0)], tmp_path / "x.html", LAYOUT, fps=120.0)
    with pytest.raises(ArgumentError, match="rig_frames"):
        export_html([bent_frame(0.0, 0.0, 0.0)], tmp_path / "x.html", LAYOUT, rig_frames=[])
