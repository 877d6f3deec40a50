"""The topics of a run's log that its readers look up by name (cheap to import: a command's
parser names them)."""

FRAME_TOPIC = "/rig/measurement"
"""The rig's frames as the host read them (a lockstep run)."""
PLANT_TOPIC = "/plant/measurement"
"""A simulated plant's sensors (``twin step``, ``twin simulate``)."""
RESIDUAL_TOPIC = "/twin/residual"
"""The twin's residuals against the rig."""
EVENT_TOPIC = "/twin/events"
"""Divergence events, the rig link's events and the run's notes (``foxglove.Log``)."""
