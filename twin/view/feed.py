"""Frames for the meshcat view from a running loop: the solid body's deformed links, the rig's
pose, the events.

:class:`ViewFeed` is called once per tick; at most 30 times per second of run time it takes a
copy of the solid body's ERLS state (the lockstep twin's, or a simulated plant's) and, in a
lockstep run, the rig's measured angle, and hands them to the live view, drawn by a process of
its own (:class:`~twin.view.process.ViewProcess`, which never blocks the loop), and/or keeps
them for an HTML export, whose :class:`~twin.view.scene.LinkageFrame` s (the body through the
element shape functions, :func:`model_builder.erls.shapes.link_shapes`, the rig as a rigid pose
at its measured angle) are built when the feed closes.  So the tick pays for a state copy 30
times a second, nothing else.  Divergence events colour the twin for a while and are marked on
the timeline.
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

import numpy as np

from model_builder.erls import ErlsModel, ErlsPlant
from model_builder.erls_modal import ModalErlsPlant
from model_builder.spec import LinkageSpec
from twin.view.export import export_html
from twin.view.process import ViewProcess, frames
from twin.view.scene import layout_for
from twin.view.timeline import PLANT_LABEL, TWIN_LABEL, Legend, Marker

FRAME_RATE_HZ = 30.0
RESIDUAL_SHOWN_S = 1.0          # how long an event colours the twin's links (s)
SOLIDS = {"twin": TWIN_LABEL, "plant": PLANT_LABEL}


def drawing_state(plant: ErlsPlant | ModalErlsPlant) -> tuple[ErlsModel, np.ndarray]:
    """The ERLS mesh a plant is drawn on and its state ``x = [u_in, q]`` there (a copy; the
    modal twin's through its basis, on the mesh it was reduced from)."""
    if isinstance(plant, ModalErlsPlant):
        return plant.model.erls, plant.full_state
    return plant.model, plant.state[0]


class ViewFeed:
    """Feed a live view and/or collect an animation (context manager).

    Parameters
    ----------
    spec : LinkageSpec
    mesh : tuple of int
        Elements per link of the ERLS body whose states :meth:`update` gets.
    live : bool
        Open a live meshcat view (its URL is printed on stderr).
    html : Path, optional
        Write the run's animation there when the feed closes.
    solid : str
        ``"twin"`` (a lockstep run: the twin beside the rig's ghost, coloured by the residual
        of an open event) or ``"plant"`` (a simulation: the plant alone).
    """

    def __init__(self, spec: LinkageSpec, mesh: tuple[int, int, int], *, live: bool = False,
                 html: Path | None = None, solid: str = "twin") -> None:
        if solid not in SOLIDS:
            raise ValueError(f"solid: expected one of {sorted(SOLIDS)}, got {solid!r}")
        self.spec = spec
        self.layout = layout_for(spec.geometry, spec.alpha_range_rad)
        self.legend = Legend(self.layout.magnification, SOLIDS[solid],
                             colour_bar=solid == "twin")
        self.html = html
        self.view = (ViewProcess(spec, mesh, solid=SOLIDS[solid],
                                 colour_bar=self.legend.colour_bar) if live else None)
        self._makers: list[partial] = []
        self._markers: list[Marker] = []
        self._next_s = 0.0
        self._event_until = -1.0

    def event(self, t_s: float, label: str = "divergence event") -> None:
        """A divergence event was raised at ``t_s``: colour the twin for a while, mark it."""
        self._event_until = t_s + RESIDUAL_SHOWN_S
        marker = Marker(t_s, label)
        self._markers.append(marker)
        if self.view is not None:
            self.view.mark(marker)

    def update(self, t_s: float, body: ErlsPlant | ModalErlsPlant,
               rig_alpha_rad: float | None = None) -> None:
        """One tick: when due, hand on a copy of the body's state (the frames are built
        elsewhere: by the view's process, or when the feed closes)."""
        if t_s < self._next_s:
            return
        self._next_s = t_s + 1.0 / FRAME_RATE_HZ
        residual = 2.0 if t_s <= self._event_until else None
        model, x = drawing_state(body)
        if self.view is not None:
            self.view.offer(t_s, x, residual, rig_alpha_rad)
        if self.html is not None:
            self._makers.append(partial(frames, model, x, self.spec.geometry, t_s,
                                        residual, rig_alpha_rad))

    def close(self) -> Path | None:
        """Stop the live view; write the animation (returns its path, if any)."""
        if self.view is not None:
            self.view.close()
            self.view = None
        if self.html is not None and self._makers:
            solid, rig = zip(*(make() for make in self._makers))
            ghost = list(rig) if rig[0] is not None else None
            return export_html(list(solid), self.html, self.layout, rig_frames=ghost,
                               legend=self.legend, markers=self._markers)
        return None

    def __enter__(self) -> ViewFeed:
        return self

    def __exit__(self, *exc: object) -> None:
        if self.view is not None:
            self.view.close()
            self.view = None
