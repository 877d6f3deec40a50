"""A run's record for later: MCAP schemas, the writer, the reader, replay and rerun.

:mod:`~twin.logs.schemas` declares the channels and their JSON schemas (Foxglove's where one
exists); :mod:`~twin.logs.writer` writes MCAP crash-safely in chunks and
:mod:`~twin.logs.run_log` lays a run out on its channels; :mod:`~twin.logs.process` writes a
lockstep run's log from a side process; :mod:`~twin.logs.reader` reads a log back (also one cut
off by a crash) and :mod:`~twin.logs.replay` replays it, or reruns the twin and the monitor on
its frames.  Imports :mod:`twin.loop`, :mod:`twin.lockstep` and :mod:`twin.view`.
"""
