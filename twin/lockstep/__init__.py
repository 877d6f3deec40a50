"""The twin beside a rig: the observer twin, its gains, the divergence monitor and the rig run.

:mod:`~twin.lockstep.observer` is the ERLS twin as a Kalman observer (predict each frame from
the torque the rig applied, correct with the measured one), its steady-state gains scheduled over
the pose in :mod:`~twin.lockstep.gains`; :mod:`~twin.lockstep.divergence` watches the
innovations with the detectors of :mod:`~twin.lockstep.detectors` and raises the
:class:`~twin.lockstep.events.Event` s of :mod:`~twin.lockstep.events`;
:mod:`~twin.lockstep.rig_run` runs the loop against a rig with the twin in lockstep;
:mod:`~twin.lockstep.emulator_process` starts the built-in rig emulator and
:mod:`~twin.lockstep.side_process` the children (log writer, live view) fed off the loop.
Imports only :mod:`twin.loop` of the other rooms.
"""
