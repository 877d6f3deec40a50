"""Frames for the meshcat view from a running loop: the twin's deformed links, the rig's pose.

:class:`ViewFeed` is called once per tick; at most 30 times per second of run time it builds a
:class:`~twin.viz_scene.LinkageFrame` of the twin (its ERLS state through the element shape
functions, :func:`model_builder.erls.shapes.link_shapes`) and of the rig (rigid pose at its
measured angle), pushes them to a live view (which never blocks the loop) and/or keeps them for
an HTML export at the end.  Frames are built only when due, so the tick pays for them 30 times
a second, not 500.
"""

from __future__ import annotations

from pathlib import Path

from model_builder.erls import ErlsPlant
from model_builder.erls.shapes import link_shapes
from model_builder.spec import LinkageSpec
from twin.viz import LiveView, export_html
from twin.viz_scene import LinkageFrame, layout_for, rigid_frame

FRAME_RATE_HZ = 30.0
RESIDUAL_SHOWN_S = 1.0          # how long an event colours the twin's links (s)


class ViewFeed:
    """Feed a live view and/or collect an animation (context manager).

    Parameters
    ----------
    spec : LinkageSpec
    live : bool
        Open a live meshcat view (its URL is printed on stderr).
    html : Path, optional
        Write the run's animation there when the feed closes.
    """

    def __init__(self, spec: LinkageSpec, *, live: bool = False, html: Path | None = None
                 ) -> None:
        self.spec = spec
        self.layout = layout_for(spec.geometry, spec.alpha_range_rad)
        self.html = html
        self.view = LiveView(self.layout) if live else None
        self.frames: list[LinkageFrame] = []
        self.rig_frames: list[LinkageFrame] = []
        self._next_s = 0.0
        self._event_until = -1.0

    def event(self, t_s: float) -> None:
        """A divergence event was raised at ``t_s``: colour the twin for a while."""
        self._event_until = t_s + RESIDUAL_SHOWN_S

    def update(self, t_s: float, twin: ErlsPlant, rig_alpha_rad: float) -> None:
        """One tick: build and hand on the frames when they are due."""
        if t_s < self._next_s:
            return
        self._next_s = t_s + 1.0 / FRAME_RATE_HZ
        residual = 2.0 if t_s <= self._event_until else None
        x, _ = twin.state
        shapes = link_shapes(twin.model, x)
        frame = LinkageFrame(t_s, shapes, residual)
        rig = rigid_frame(self.spec.geometry, rig_alpha_rad, t_s)
        if self.view is not None:
            self.view.push(frame, rig)
        if self.html is not None:
            self.frames.append(frame)
            self.rig_frames.append(rig)

    def close(self) -> Path | None:
        """Stop the live view; write the animation (returns its path, if any)."""
        if self.view is not None:
            self.view.close()
            self.view = None
        if self.html is not None and self.frames:
            return export_html(self.frames, self.html, self.layout, rig_frames=self.rig_frames)
        return None

    def __enter__(self) -> ViewFeed:
        return self

    def __exit__(self, *exc: object) -> None:
        if self.view is not None:
            self.view.close()
            self.view = None
