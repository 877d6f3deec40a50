"""The one discrete loop and what runs on it: configuration, experiments, metrics, inputs, outputs.

:mod:`~twin.loop.configuration` reads a spec file once into a checked
:class:`~twin.loop.configuration.Configuration` (linkage, ``[controller]``, ``[signals]``,
``[monitor]``); :mod:`~twin.loop.discrete` is the shared 2 ms loop (measurement -> controller ->
saturation -> plant) that drives a simulation, the rig, or the rig with its twin, and
:mod:`~twin.loop.compiled` is the same loop compiled for a simulated plant;
:mod:`~twin.loop.experiments` holds the only drivers of a plant (open loop, the paper's step,
the compile warm-up) and :mod:`~twin.loop.metrics` the Table 4 features of their records;
:mod:`~twin.loop.torque_file` reads torque inputs, :mod:`~twin.loop.outputs` writes output folders
atomically and :mod:`~twin.loop.jsonio` the JSON they hold.  This room imports no other room.
"""
