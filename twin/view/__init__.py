"""Looking at the linkage: the scene's poses, the meshcat view (live and HTML), its server.

:mod:`~twin.view.scene` turns plant states into drawable poses (pure data);
:mod:`~twin.view.meshcat_view` draws them with meshcat, live beside a running loop or as a
self-contained HTML replay; :mod:`~twin.view.server` runs the meshcat server on loopback in a
process of its own; :mod:`~twin.view.process` and :mod:`~twin.view.feed` move the live view off
the 2 ms loop into a side process.  Imports :mod:`twin.loop` and :mod:`twin.lockstep` only.
"""
