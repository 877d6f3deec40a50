"""The live meshcat view, drawn by a process of its own.

A drawing thread in the loop's process takes the interpreter's lock from the loop for
milliseconds at a time (:mod:`twin.lockstep.side_process`); :class:`ViewProcess` instead sends a
copy of the solid body's ERLS state, the rig's measured angle (if there is a rig) and the
residual colour to a child process, at most 30 times a second and dropped rather than queued
when the child is behind; events go the same way, never dropped.  The child keeps its own model
of the same spec and mesh, turns each state into frames through the element shape functions
and draws the newest on a :class:`~twin.view.live.LiveView` (whose meshcat server and
page it owns; the page's URL is printed on stderr).  Closing the pipe, or the parent's death,
stops it.
"""

from __future__ import annotations

from collections.abc import Iterator
from functools import partial

import numpy as np

from model_builder.erls.mesh import build_erls
from model_builder.erls.shapes import link_shapes
from model_builder.spec import LinkageSpec
from twin.lockstep.side_process import SideProcess, SideWorker
from twin.view.live import LiveView
from twin.view.scene import LinkageFrame, layout_for, rigid_frame
from twin.view.timeline import Legend, Marker


class ViewProcess(SideWorker):
    """A live view of an ERLS body of ``spec`` on ``mesh``, drawn by a side process (frames
    dropped, and counted in ``dropped``, while it is still drawing older ones; closing stops
    the view, its server and page).

    ``solid`` and ``colour_bar`` are the page's legend (:class:`~twin.view.timeline.Legend`).
    """

    def __init__(self, spec: LinkageSpec, mesh: tuple[int, int, int], *, solid: str,
                 colour_bar: bool) -> None:
        super().__init__(SideProcess(_draw, spec, tuple(mesh), solid, colour_bar,
                                     name="meshcat-view"))

    def offer(self, t_s: float, x: np.ndarray, residual: float | None,
              rig_alpha_rad: float | None) -> None:
        """The body's state ``x`` (a copy) and the rig's angle (None: no rig) at ``t_s``;
        never blocks."""
        self._process.post(("frame", t_s, x, residual, rig_alpha_rad), droppable=True)

    def mark(self, marker: Marker) -> None:
        """An event for the timeline; never blocks."""
        self._process.post(("event", marker))


def frames(model, x: np.ndarray, geometry, t_s: float, residual: float | None,
           rig_alpha_rad: float | None) -> tuple[LinkageFrame, LinkageFrame | None]:
    """The body's frame (its deformed links at the state ``x``) and the rig's rigid one."""
    rig = None if rig_alpha_rad is None else rigid_frame(geometry, rig_alpha_rad, t_s)
    return LinkageFrame(t_s, link_shapes(model, x), residual), rig


def _draw(messages: Iterator[tuple], spec: LinkageSpec, mesh: tuple[int, int, int],
          solid: str, colour_bar: bool) -> None:
    """The side process: the newest state drawn, the events marked, until the pipe closes."""
    model = build_erls(spec, mesh)
    layout = layout_for(spec.geometry, spec.alpha_range_rad)
    legend = Legend(layout.magnification, solid, colour_bar=colour_bar)
    with LiveView(layout, legend=legend) as view:
        for message in messages:
            if message[0] == "event":
                view.mark(message[1])
                continue
            _, t_s, x, residual, rig_alpha_rad = message
            view.offer(partial(frames, model, x, spec.geometry, t_s, residual, rig_alpha_rad))
