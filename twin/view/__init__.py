"""Looking at the linkage: the scene's poses, meshcat drawing, the live view, the HTML replay.

:mod:`~twin.view.scene` turns plant states into drawable poses (pure data);
:mod:`~twin.view.meshcat_view` draws them with meshcat (the scene and its bodies);
:mod:`~twin.view.timeline` is the page's player under the scene (controls, legend, colour bar);
:mod:`~twin.view.live` is the live view beside a running loop and :mod:`~twin.view.export` the
self-contained HTML replay of a run; :mod:`~twin.view.server` runs
the meshcat server on loopback in a process of its own; :mod:`~twin.view.process` and
:mod:`~twin.view.feed` move the live view off the 2 ms loop into a side process.  Imports
:mod:`twin.loop` and :mod:`twin.lockstep` only.
"""

MAX_RATE_HZ = 30.0
"""The most frames a second a view draws (live or in an HTML replay)."""
